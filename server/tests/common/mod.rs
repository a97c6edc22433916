//! What the coordinator's in-process tests share: a coordinator over a real SQLite
//! file, requests through its router, and the files and results a worker would send.
#![allow(dead_code, unused_imports)] // each test file uses its own part of these

pub use axum::body::Body;
pub use axum::http::{Request, StatusCode};
pub use http_body_util::BodyExt;
use serde_json::{json, Value};
pub use server::{AppState, Config};
pub use sha2::Digest;
pub use tower::ServiceExt;

pub struct Coord {
    pub state: AppState,
    pub app: axum::Router,
    pub dir: std::path::PathBuf,
}

pub async fn coord(name: &str, lease_s: f64) -> Coord {
    let dir = std::env::temp_dir().join(format!("bouncemap-proto-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = Config {
        data_dir: dir.clone(),
        lease_s,
        reap_every_s: 0.05,
        public_names: vec!["coordinator".into()],
        ..Default::default()
    };
    let state = AppState::open(cfg).await.unwrap();
    let app = server::router(state.clone());
    Coord { state, app, dir }
}

pub struct Resp {
    pub code: u16,
    pub body: Vec<u8>,
}

impl Resp {
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or(Value::Null)
    }
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).to_string()
    }
}

impl Coord {
    pub async fn call(&self, method: &str, path: &str, headers: &[(&str, &str)], body: Vec<u8>) -> Resp {
        let mut r = Request::builder().method(method).uri(path).header("host", "127.0.0.1:8470");
        for (k, v) in headers {
            r = r.header(*k, *v);
        }
        let resp = self.app.clone().oneshot(r.body(Body::from(body)).unwrap()).await.unwrap();
        let code = resp.status().as_u16();
        let body = resp.into_body().collect().await.unwrap().to_bytes().to_vec();
        Resp { code, body }
    }
    pub async fn post(&self, path: &str, body: &Value) -> Resp {
        self.call("POST", path, &[("content-type", "application/json")], body.to_string().into_bytes()).await
    }
    pub async fn get(&self, path: &str) -> Resp {
        self.call("GET", path, &[], Vec::new()).await
    }
    pub async fn put(&self, path: &str, bytes: Vec<u8>) -> Resp {
        self.call("PUT", path, &[], bytes).await
    }
    pub async fn claim(&self) -> Option<Value> {
        let r = self
            .post(
                "/api/v1/claim",
                &json!({"worker": "t", "capabilities": {"backends": ["cpu"], "precisions": ["f64"]}, "wait_s": 0}),
            )
            .await;
        (r.code == 200).then(|| r.json())
    }
    pub async fn scalar(&self, sql: &str) -> i64 {
        sqlx::query_scalar::<_, i64>(sql).fetch_one(self.state.read_pool()).await.unwrap()
    }
    /// Every table's row count: a refused request must leave these as they were.
    pub async fn fingerprint(&self) -> Vec<i64> {
        let mut v = Vec::new();
        for t in ["sweeps", "jobs", "attempts", "artifacts", "job_deps", "sweep_jobs"] {
            v.push(self.scalar(&format!("SELECT COUNT(*) FROM {t}")).await);
        }
        v.push(self.scalar("SELECT COUNT(*) FROM jobs WHERE state = 'succeeded'").await);
        v.push(self.scalar("SELECT COALESCE(SUM(LENGTH(COALESCE(result, ''))), 0) FROM jobs").await);
        v
    }
    pub fn files_in(&self, sub: &str) -> usize {
        std::fs::read_dir(self.dir.join(sub)).map(|d| d.count()).unwrap_or(0)
    }
}

pub fn sha(b: &[u8]) -> String {
    format!("{:x}", sha2::Sha256::digest(b))
}

pub fn aggregate_file(n: usize) -> Vec<u8> {
    let header = wire::aggfile::Header {
        monomer_radius_m: 6e-7,
        monomers: 0,
        contacts: 0,
        provenance: json!({"method": "test", "seed": 1, "diameter_um": 1.0, "parameters": {}}),
        material: None,
    };
    let pos: Vec<[f64; 3]> = (0..n).map(|k| [k as f64 * 1.2e-6, 0.0, 0.0]).collect();
    let contacts: Vec<(u32, u32)> = (1..n as u32).map(|k| (k - 1, k)).collect();
    wire::aggfile::to_bytes(&header, &pos, &contacts)
}

pub fn tiny_spec() -> Value {
    json!({"name": "t", "aggregate": {"kind": "cpe", "diameter_um": 6},
           "filling_factors": [0.3], "velocities_m_s": [0.5], "orientation": "aligned"})
}

pub fn ledger_rows(n: usize) -> Vec<Value> {
    (0..n)
        .map(|k| {
            json!({"step": k * 100, "time_s": k as f64 * 3e-8, "e_kin": 1e-15 / (1.0 + k as f64), "e_rot": 0.0,
                   "u_normal": 1e-17, "u_roll": 0.0, "u_slide": 0.0, "u_twist": 0.0, "diss_damping": 1e-18 * k as f64,
                   "diss_contact": 0.0, "diss_rolling": 0.0, "diss_sliding": 0.0, "diss_twisting": 0.0,
                   "e_total": 1.1e-15, "contacts": 3})
        })
        .collect()
}

pub fn collision_result(gamma: f64, ledger: Vec<Value>, ledger_artifact: Option<String>) -> Value {
    let rows = if ledger_artifact.is_some() { 10_000 } else { ledger.len() };
    let mut r = json!({"kind": "collision", "gamma": gamma, "gamma2": 0.5, "outcome": "bouncing", "fragments": 2,
        "restitution": 0.3, "coordination_number_before": 2.0, "coordination_number_after": 2.1,
        "stop_reason": "max_time", "steps": 1_000_000, "simulated_time_s": 3e-4, "wall_time_s": 12.5,
        "monomers": 90, "impact_energy_j": 1e-15, "energy_error_rel": 1e-9, "resumed_from_step": null,
        "ledger": ledger, "ledger_rows": rows, "provenance": wire::Provenance::synthetic(3e-10)});
    if let Some(h) = ledger_artifact {
        r["ledger_artifact"] = json!(h);
    }
    r
}

/// Submit the tiny sweep and finish its two aggregates: the collision is claimable.
pub async fn collision_ready(c: &Coord) -> i64 {
    collision_ready_seeded(c, 1).await
}

/// The same with other samples (aggregates are shared between sweeps by recipe).
pub async fn collision_ready_seeded(c: &Coord, seed: u64) -> i64 {
    let mut spec = tiny_spec();
    spec["seed"] = json!(seed);
    collision_ready_of(c, &spec).await
}

/// The collision job of this one-cell sweep, its aggregates built.
pub async fn collision_ready_of(c: &Coord, spec: &Value) -> i64 {
    let r = c.post("/api/v1/sweeps", spec).await;
    assert_eq!(r.code, 201, "{}", r.text());
    let sweep = r.json()["id"].as_i64().unwrap();
    for k in 0..2 {
        let cl = c.claim().await.expect("an aggregate job");
        assert_eq!(cl["spec"]["kind"], "aggregate");
        let file = aggregate_file(3 + k);
        let h = sha(&file);
        assert_eq!(c.put(&format!("/api/v1/artifacts/{h}"), file).await.code, 201);
        let done = c
            .post(
                &format!("/api/v1/jobs/{}/complete", cl["job_id"]),
                &json!({"token": cl["lease_token"], "result": {"kind": "aggregate", "artifact": h, "summary": {}}}),
            )
            .await;
        assert_eq!(done.code, 200, "{}", done.text());
    }
    c.scalar(&format!("SELECT id FROM jobs WHERE kind = 'collision' AND sweep_id = {sweep}")).await
}
