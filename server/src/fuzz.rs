//! Random request bodies against the coordinator in process (issue 13, "Fuzzing"):
//! valid bodies of every worker-protocol route and of the sweep route, mutated at the
//! JSON level (values replaced by extreme numbers, wrong types, deep nesting; keys
//! dropped or added) and at the byte level (flips, cuts, insertions). Each case checks
//! that the answer is not a server error and that a refusal changed nothing in the
//! database. `cargo test` runs a few hundred cases; `bouncemap bench fuzz` many more.

use crate::AppState;
use axum::body::Body;
use axum::http::Request;
use serde_json::{json, Value};
use tower::ServiceExt;

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct FuzzStats {
    pub cases: u64,
    pub accepted: u64,
    pub refused: u64,
    pub server_errors: u64,
    /// Refusals after which the database differed: must be 0.
    pub changed_on_refusal: u64,
    /// The first refusals that changed the database: route and status.
    pub changed: Vec<String>,
    /// Per route: (cases, refused).
    pub routes: std::collections::BTreeMap<String, (u64, u64)>,
}

/// Xorshift64, seeded: the fuzzers' source of choices (here and in `bench fuzz`).
pub struct Rng(pub u64);
impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n.max(1)
    }
}

fn wild(r: &mut Rng) -> Value {
    match r.below(12) {
        0 => json!(null),
        1 => json!(-1),
        2 => json!(1e308),
        3 => json!(-0.0),
        4 => json!(u64::MAX),
        5 => json!(i64::MIN),
        6 => json!("x".repeat(r.below(300) as usize)),
        7 => json!([1, 2, 3]),
        8 => json!({"a": {"b": {"c": [null]}}}),
        9 => json!(true),
        10 => json!(1e-320),
        _ => json!(r.below(1000) as f64 * 0.37),
    }
}

/// Replace, drop or add somewhere in the JSON tree.
fn mutate_json(v: &mut Value, r: &mut Rng, depth: u32) {
    match v {
        Value::Object(m) if !m.is_empty() && depth < 6 => {
            let keys: Vec<String> = m.keys().cloned().collect();
            let k = &keys[r.below(keys.len() as u64) as usize];
            match r.below(5) {
                0 => {
                    m.remove(k);
                }
                1 => {
                    m.insert(format!("unknown_{}", r.below(9)), wild(r));
                }
                2 => {
                    m.insert(k.clone(), wild(r));
                }
                _ => mutate_json(m.get_mut(k).unwrap(), r, depth + 1),
            }
        }
        Value::Array(a) if !a.is_empty() && depth < 6 => {
            let k = r.below(a.len() as u64) as usize;
            if r.below(3) == 0 {
                a.remove(k);
            } else {
                mutate_json(&mut a[k], r, depth + 1)
            }
        }
        _ => *v = wild(r),
    }
}

fn mutate_bytes(b: &mut Vec<u8>, r: &mut Rng) {
    for _ in 0..1 + r.below(4) {
        if b.is_empty() {
            b.push(r.next_u64() as u8);
            continue;
        }
        let k = r.below(b.len() as u64) as usize;
        match r.below(3) {
            0 => b[k] = r.next_u64() as u8,
            1 => b.truncate(k),
            _ => b.insert(k, r.next_u64() as u8),
        }
    }
}

async fn fingerprint(st: &AppState) -> Vec<i64> {
    let mut v = Vec::new();
    for q in [
        "SELECT COUNT(*) FROM sweeps",
        "SELECT COUNT(*) FROM jobs",
        "SELECT COUNT(*) FROM attempts",
        "SELECT COUNT(*) FROM artifacts",
        "SELECT COUNT(*) FROM attempts WHERE ended_at IS NULL",
        "SELECT COUNT(*) FROM jobs WHERE state = 'leased'",
        "SELECT COUNT(*) FROM jobs WHERE state = 'succeeded'",
        "SELECT COALESCE(SUM(LENGTH(COALESCE(result, '')) + LENGTH(COALESCE(checkpoint, ''))), 0) FROM jobs",
    ] {
        v.push(sqlx::query_scalar::<_, i64>(q).fetch_one(&st.read).await.unwrap_or(-1));
    }
    v
}

async fn relapse(st: &AppState, job: i64, token: &str) {
    let t = crate::now();
    let _ = sqlx::query(
        "UPDATE jobs SET state = 'leased', lease_token = ?, lease_expires_at = ?, result = NULL, gamma = NULL,
         gamma2 = NULL, outcome = NULL WHERE id = ?",
    )
    .bind(token)
    .bind(t + 3600.0)
    .bind(job)
    .execute(&st.db)
    .await;
    let _ = sqlx::query("UPDATE attempts SET ended_at = NULL, outcome = NULL WHERE token = ?")
        .bind(token)
        .execute(&st.db)
        .await;
}

/// `cases` mutated requests, seeded. `job` is a leased collision job and `token` its lease.
pub async fn run(st: &AppState, app: &axum::Router, job: i64, token: &str, cases: u64, seed: u64) -> FuzzStats {
    let mut r = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let spec = json!({"name": "fuzz", "aggregate": {"kind": "cpe", "diameter_um": 6},
        "filling_factors": {"from": 0.25, "to": 0.4, "count": 2}, "velocities_m_s": [0.5, 1.0],
        "orientations": 2, "kernel": {"dt_s": 3e-10, "precision": "f64", "backend": "cpu"}, "max_time_s": 1e-5});
    let progress = json!({"steps": 10, "max_steps": 100, "simulated_time_s": 3e-9, "eta_s": 1.0, "e_kin_j": 1e-15,
        "e_total_j": 1e-15, "contacts": 3, "wall_time_s": 0.1});
    let result = json!({"kind": "collision", "gamma": 0.6, "gamma2": 0.5, "outcome": "bouncing", "fragments": 2,
        "restitution": 0.2, "coordination_number_before": 2.0, "coordination_number_after": 2.0,
        "stop_reason": "separated", "steps": 1000, "simulated_time_s": 3e-7, "wall_time_s": 1.0, "monomers": 90,
        "impact_energy_j": 1e-15, "energy_error_rel": 1e-9, "resumed_from_step": null,
        "ledger": [{"step": 0, "time_s": 0.0, "e_kin": 1e-15}],
        "provenance": wire::Provenance::synthetic(3e-10)});
    let checkpoint = json!({"version": 1, "step": 100, "state": {"particles": {}}, "ledger": []});
    let agg = {
        let h = wire::aggfile::Header {
            monomer_radius_m: 6e-7,
            monomers: 0,
            contacts: 0,
            provenance: json!({}),
            material: None,
        };
        wire::aggfile::to_bytes(&h, &[[0.0; 3], [1.2e-6, 0.0, 0.0]], &[(0, 1)])
    };
    let mut stats = FuzzStats::default();
    let mut before = fingerprint(st).await;
    for _ in 0..cases {
        let route = stats.cases % 9; // every route equally often
        let (method, path, base): (&str, String, Vec<u8>) = match route {
            0 => ("POST", "/api/v1/sweeps".into(), spec.to_string().into_bytes()),
            1 => (
                "POST",
                "/api/v1/claim".into(),
                json!({"worker": "fuzz", "capabilities": {"backends": ["gpu"], "precisions": ["f32"]}, "wait_s": 0})
                    .to_string()
                    .into_bytes(),
            ),
            2 => (
                "POST",
                format!("/api/v1/jobs/{job}/heartbeat"),
                json!({"token": token, "progress": progress}).to_string().into_bytes(),
            ),
            3 => (
                "POST",
                format!("/api/v1/jobs/{job}/complete"),
                json!({"token": token, "result": result}).to_string().into_bytes(),
            ),
            4 => (
                "POST",
                format!("/api/v1/jobs/{job}/fail"),
                json!({"token": token, "error": "x", "permanent": false}).to_string().into_bytes(),
            ),
            5 => ("POST", format!("/api/v1/jobs/{job}/release"), json!({"token": token}).to_string().into_bytes()),
            6 => (
                "PUT",
                format!("/api/v1/jobs/{job}/checkpoint?token={token}&step=100"),
                checkpoint.to_string().into_bytes(),
            ),
            7 => ("PUT", String::new(), agg.clone()),
            _ => ("POST", "/api/v1/sweeps".into(), spec.to_string().into_bytes()),
        };
        let body = if route == 7 || r.below(3) == 0 {
            let mut b = base;
            mutate_bytes(&mut b, &mut r);
            b
        } else {
            let mut v: Value = serde_json::from_slice(&base).unwrap();
            for _ in 0..1 + r.below(3) {
                mutate_json(&mut v, &mut r, 0);
            }
            if route == 1 && v.get("wait_s").is_some() {
                v["wait_s"] = json!(0); // a long poll would only make the run slow
            }
            v.to_string().into_bytes()
        };
        // Artifacts are named by their hash: a mutated file under its own hash.
        let path = if route == 7 {
            use sha2::Digest;
            format!("/api/v1/artifacts/{:x}", sha2::Sha256::digest(&body))
        } else {
            path
        };
        let req = Request::builder()
            .method(method)
            .uri(&path)
            .header("host", "127.0.0.1")
            .header("content-type", "application/json")
            .body(Body::from(body))
            .unwrap();
        let code = match app.clone().oneshot(req).await {
            Ok(resp) => resp.status().as_u16(),
            Err(_) => 599,
        };
        stats.cases += 1;
        let name = path.split('?').next().unwrap_or("").replace(&job.to_string(), "{id}");
        let name = if route == 7 { "/api/v1/artifacts/{hash}".to_string() } else { name };
        let e = stats.routes.entry(format!("{method} {name}")).or_default();
        e.0 += 1;
        let after = fingerprint(st).await;
        if code >= 500 {
            stats.server_errors += 1;
            tracing::error!("fuzz: {method} {path} answered {code}");
        } else if code >= 400 {
            stats.refused += 1;
            e.1 += 1;
            if after != before {
                stats.changed_on_refusal += 1;
                if stats.changed.len() < 10 {
                    stats.changed.push(format!("{method} {path} -> {code}"));
                }
                tracing::error!("fuzz: {method} {path} was refused ({code}) but changed the database");
            }
        } else {
            stats.accepted += 1;
            if (3..=5).contains(&route) {
                // The job was completed, failed or handed back: lease it again under the
                // same token, so the next bodies reach the handlers past the lease check.
                relapse(st, job, token).await;
            }
        }
        before = fingerprint(st).await;
    }
    stats
}
