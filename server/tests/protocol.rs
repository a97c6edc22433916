//! The coordinator in process (the router over a real SQLite file), for what issue 13
//! found: big results, late results, crafted uploads, cost bounds, exact idempotency,
//! loopback hardening, fenced checkpoints, cancelled attempts, shutdown with a stream
//! open, retention, and random bodies. Each test fails on the code before that issue.

mod common;
use common::*;
use serde_json::{json, Value};
use std::time::Duration;

/// 1. A result with a 10⁴-row ledger (a 10⁶-step collision; 4 MB inline, over the old
/// 1 MiB limit) is recorded; the stored result keeps only scalars; the ledger is served
/// downsampled and whole as CSV. The worker's way (ledger as an artifact) too.
#[tokio::test]
async fn big_results_are_recorded_and_their_ledger_served() {
    let c = coord("big", 60.0).await;
    let job = collision_ready(&c).await;
    let cl = c.claim().await.unwrap();
    assert_eq!(cl["job_id"].as_i64(), Some(job));
    let body = json!({"token": cl["lease_token"], "result": collision_result(0.7, ledger_rows(10_000), None)});
    assert!(body.to_string().len() > 2 << 20, "the body is larger than the old limit");
    let r = c.post(&format!("/api/v1/jobs/{job}/complete"), &body).await;
    assert_eq!((r.code, r.json()["status"].as_str()), (200, Some("recorded")), "{}", r.text());
    let stored = c.scalar(&format!("SELECT LENGTH(result) FROM jobs WHERE id = {job}")).await;
    assert!(stored < 4000, "the stored result holds scalars only: {stored} bytes");
    let l = c.get(&format!("/api/v1/jobs/{job}/ledger?points=500")).await.json();
    assert_eq!(l["rows"], 10_000);
    let pts = l["points"].as_array().unwrap();
    assert!(pts.len() <= 501 && pts.len() >= 400, "{}", pts.len());
    assert_eq!(pts[0]["step"], 0);
    assert_eq!(pts.last().unwrap()["step"], 999_900, "the last row is kept");
    let csv = c.get(&format!("/api/v1/jobs/{job}/ledger.csv")).await.text();
    assert_eq!(csv.lines().count(), 10_001, "a header and every row");
    assert!(csv.lines().next().unwrap().contains("e_kin"));
    // A repeat of the same (big) report is idempotent.
    let r = c.post(&format!("/api/v1/jobs/{job}/complete"), &body).await;
    assert_eq!(r.json()["status"], "already_recorded", "{}", r.text());

    // The worker's way: the ledger uploaded as a validated artifact.
    let c = coord("big-art", 60.0).await;
    let job = collision_ready(&c).await;
    let cl = c.claim().await.unwrap();
    let gz = wire::ledger::encode(&ledger_rows(10_000));
    let h = sha(&gz);
    let missing = c
        .post(
            &format!("/api/v1/jobs/{job}/complete"),
            &json!({"token": cl["lease_token"], "result": collision_result(0.7, vec![], Some(h.clone()))}),
        )
        .await;
    assert!(missing.code == 400 && missing.text().contains("not uploaded"), "{}", missing.text());
    let not_gzip = b"not a ledger".to_vec();
    let r = c.put(&format!("/api/v1/artifacts/{}?kind=ledger", sha(&not_gzip)), not_gzip).await;
    assert_eq!(r.code, 400, "{}", r.text());
    assert_eq!(c.put(&format!("/api/v1/artifacts/{h}?kind=ledger"), gz).await.code, 201);
    // Its frames: refused when not uploaded or not consistent, served once recorded.
    let frame = |contacts: Vec<(usize, usize)>| {
        let pos = [[0.0, 0.0, 0.0], [1.2e-6, 0.0, 0.0], [4e-6, 0.0, 0.0]];
        wire::frames::Frame::new("end", 900, 3e-7, pos.into_iter(), None, contacts.into_iter())
    };
    let frames = wire::frames::Frames::new(0.6e-6, 3, Some(2), vec![frame(vec![(0, 1)])]);
    let fz = frames.encode();
    let mut result = collision_result(0.7, vec![], Some(h));
    result["ledger_rows"] = json!(0); // a result may say anything: the stored count holds
    result["frames_artifact"] = json!(sha(&fz));
    let complete = json!({"token": cl["lease_token"], "result": result});
    let missing = c.post(&format!("/api/v1/jobs/{job}/complete"), &complete).await;
    assert!(missing.code == 400 && missing.text().contains("frames"), "{}", missing.text());
    let mut bad = frames.clone();
    bad.frames[0].fragment = vec![0, 0, 0]; // not the contact graph's components
    let bz = bad.encode();
    let r = c.put(&format!("/api/v1/artifacts/{}?kind=frames", sha(&bz)), bz).await;
    assert!(r.code == 400 && r.text().contains("components"), "{}", r.text());
    assert_eq!(c.put(&format!("/api/v1/artifacts/{}?kind=frames", sha(&fz)), fz).await.code, 201);
    let r = c.post(&format!("/api/v1/jobs/{job}/complete"), &complete).await;
    assert_eq!(r.json()["status"], "recorded", "{}", r.text());
    assert_eq!(c.get(&format!("/api/v1/jobs/{job}/frames")).await.json(), serde_json::to_value(&frames).unwrap());
    let xyz = c.get(&format!("/api/v1/jobs/{job}/frames.extxyz")).await.text();
    assert!(xyz.starts_with("3\nProperties=") && xyz.lines().count() == 5, "{xyz}");
    assert_eq!(c.get(&format!("/api/v1/jobs/{job}/ledger?points=2000")).await.json()["rows"], 10_000);
    // Issue 28, 3: the count was taken once, at upload (the result says 0 rows: a read
    // used to count the whole artifact again for every request).
    assert_eq!(result["ledger_rows"], 0);
    let ledger_hash = result["ledger_artifact"].as_str().unwrap().to_string();
    assert_eq!(c.scalar(&format!("SELECT rows FROM artifacts WHERE hash = '{ledger_hash}'")).await, 10_000);
    // ... and its page points were stored beside it (at most 4096 of 10,000 rows): a read
    // of fewer points never opens the ledger itself, which we hide to prove it.
    let art = c.dir.join("artifacts").join(&ledger_hash);
    let beside = c.dir.join("artifacts").join(format!("{ledger_hash}.points"));
    assert!(beside.exists(), "the points stored beside the ledger");
    let whole = std::fs::read(&art).unwrap();
    std::fs::write(&art, b"").unwrap();
    let l = c.get(&format!("/api/v1/jobs/{job}/ledger?points=2000")).await.json();
    let pts = l["points"].as_array().unwrap();
    assert_eq!(l["rows"], 10_000);
    assert!((1000..=2000).contains(&pts.len()), "{} points", pts.len());
    assert_eq!((pts[0]["step"].as_u64(), pts.last().unwrap()["step"].as_u64()), (Some(0), Some(999_900)));
    let steps: Vec<u64> = pts.iter().map(|p| p["step"].as_u64().unwrap()).collect();
    let gaps: std::collections::BTreeSet<u64> = steps.windows(2).map(|w| w[1] - w[0]).collect();
    assert!(gaps.len() <= 2, "evenly strided (but for the last gap): {gaps:?}");
    std::fs::write(&art, whole).unwrap();
    // More points than were stored: the ledger itself is read.
    let l = c.get(&format!("/api/v1/jobs/{job}/ledger?points=6000")).await.json();
    assert!(l["points"].as_array().unwrap().len() > 4096, "{}", l["points"].as_array().unwrap().len());
    // Reads never carry ledgers.
    let sweep = c.scalar("SELECT id FROM sweeps").await;
    let map = c.get(&format!("/api/v1/sweeps/{sweep}/map")).await;
    assert!(map.body.len() < 4000 && !map.text().contains("e_kin"), "{} bytes", map.body.len());
    let csv = c.get(&format!("/api/v1/sweeps/{sweep}/results.csv")).await.text();
    let row = csv.lines().nth(1).unwrap();
    assert!(row.contains(",max_time,0.3,2,1000000,0.0003,12.5,90,1e-9"), "{row}");
}

/// Issue 28: the budgets do not refuse what a real collision needs. A 30 µm pair run for
/// 10⁶ steps with a ledger row every step (the densest record a scene may ask for) has a
/// 10⁶-row ledger: it is uploaded, validated, counted, its points stored, and served for
/// the page (from the stored points) and whole as CSV.
#[tokio::test]
async fn a_ledger_of_a_million_rows_goes_through() {
    use std::io::Write;
    const ROWS: u64 = 1_000_000;
    let c = coord("million", 600.0).await;
    let job = collision_ready(&c).await;
    let cl = c.claim().await.unwrap();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    for k in 0..ROWS {
        writeln!(
            gz,
            "{{\"step\":{k},\"time_s\":{:e},\"e_kin\":{:e},\"e_rot\":0.0,\"u_normal\":1e-17,\"u_roll\":0.0,\"u_slide\":0.0,\
             \"u_twist\":0.0,\"diss_damping\":{:e},\"diss_contact\":0.0,\"diss_rolling\":0.0,\"diss_sliding\":0.0,\
             \"diss_twisting\":0.0,\"e_total\":1.1e-15,\"contacts\":3}}",
            k as f64 * 3e-10,
            1e-15 / (1.0 + k as f64),
            1e-21 * k as f64
        )
        .unwrap();
    }
    let gz = gz.finish().unwrap();
    let h = sha(&gz);
    let r = c.put(&format!("/api/v1/artifacts/{h}?kind=ledger"), gz).await;
    assert_eq!(r.code, 201, "{}", r.text());
    let mut result = collision_result(0.7, vec![], Some(h.clone()));
    result["ledger_rows"] = json!(ROWS);
    let done =
        c.post(&format!("/api/v1/jobs/{job}/complete"), &json!({"token": cl["lease_token"], "result": result})).await;
    assert_eq!(done.json()["status"], "recorded", "{}", done.text());
    assert_eq!(c.scalar(&format!("SELECT rows FROM artifacts WHERE hash = '{h}'")).await, ROWS as i64);
    let l = c.get(&format!("/api/v1/jobs/{job}/ledger")).await.json();
    let pts = l["points"].as_array().unwrap();
    assert_eq!(l["rows"], ROWS);
    assert!((1000..=2000).contains(&pts.len()), "{} points", pts.len());
    assert_eq!(pts.last().unwrap()["step"], ROWS - 1, "the last row is kept");
    let csv = c.get(&format!("/api/v1/jobs/{job}/ledger.csv")).await;
    assert_eq!(csv.code, 200);
    let lines = csv.body.iter().filter(|&&b| b == b'\n').count() as u64;
    assert_eq!(lines, ROWS + 1, "a header and every row");
}

/// Issue 28: a ledger is bounded by its own job, not only by the artifact limit of 10⁷
/// rows: a job of at most 2,000 steps records at most 22 rows (the start, one every 100
/// steps, the stop). More, uploaded or inline, is refused naming the bound; the rows a
/// run of the job can make are recorded.
#[tokio::test]
async fn a_ledger_longer_than_its_job_can_record_is_refused() {
    let c = coord("ledger-bound", 60.0).await;
    let mut spec = tiny_spec();
    spec["max_time_s"] = json!(3e-7);
    spec["max_steps_per_collision"] = json!(2000);
    let job = collision_ready_of(&c, &spec).await;
    let cl = c.claim().await.unwrap();
    assert_eq!(cl["spec"]["max_steps"], 2000);
    let complete = |result: Value| {
        let body = json!({"token": cl["lease_token"], "result": result});
        let c = &c;
        async move { c.post(&format!("/api/v1/jobs/{job}/complete"), &body).await }
    };
    // A result of a run of 2,000 steps (the helper's says 10⁶).
    let collision_result = |gamma, ledger, artifact| {
        let mut r = collision_result(gamma, ledger, artifact);
        r["steps"] = json!(2000);
        r
    };
    let gz = wire::ledger::encode(&ledger_rows(23));
    let h = sha(&gz);
    assert_eq!(c.put(&format!("/api/v1/artifacts/{h}?kind=ledger"), gz).await.code, 201);
    let r = complete(collision_result(0.7, vec![], Some(h))).await;
    assert_eq!(r.code, 400, "{}", r.text());
    assert!(r.text().contains("23 rows, more than this job can record: 22"), "{}", r.text());
    assert!(r.text().contains("2001 steps, a row every 100 steps"), "{}", r.text());
    let r = complete(collision_result(0.7, ledger_rows(23), None)).await;
    assert!(r.code == 400 && r.text().contains("more than this job can record: 22"), "{}", r.text());
    let mut too_long = collision_result(0.7, ledger_rows(22), None);
    too_long["steps"] = json!(2002);
    let r = complete(too_long.clone()).await;
    assert!(r.code == 400 && r.text().contains("result.steps: 2002, more than"), "{}", r.text());
    assert_eq!(c.scalar(&format!("SELECT COUNT(*) FROM jobs WHERE id = {job} AND state = 'leased'")).await, 1);
    too_long["steps"] = json!(2001);
    let r = complete(too_long).await;
    assert_eq!(r.json()["status"], "recorded", "{}", r.text());
}

/// Issue 28: the stored artifacts have a quota; an upload past it is refused (507, which
/// a worker retries later) and stores nothing.
#[tokio::test]
async fn uploads_past_the_artifact_quota_are_refused() {
    let (a, b) = (aggregate_file(3), aggregate_file(4));
    let dir = std::env::temp_dir().join(format!("bouncemap-proto-quota-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = Config { data_dir: dir.clone(), artifact_quota_bytes: a.len() as u64 + 10, ..Default::default() };
    let state = AppState::open(cfg).await.unwrap();
    let c = Coord { state: state.clone(), app: server::router(state), dir };
    assert_eq!(c.put(&format!("/api/v1/artifacts/{}", sha(&a)), a.clone()).await.code, 201);
    let r = c.put(&format!("/api/v1/artifacts/{}", sha(&b)), b).await;
    assert!(r.code == 507 && r.text().contains("quota") && r.text().contains("at most 10"), "{} {}", r.code, r.text());
    assert_eq!(c.scalar("SELECT COUNT(*) FROM artifacts").await, 1, "nothing more stored");
    assert_eq!(c.files_in("artifacts"), 1, "no file left behind");
}

/// 2. Late results: a lease that lapsed while no one took the job is renewed by the
/// next heartbeat; a result from a lapsed attempt is accepted while the job has not
/// succeeded (the re-attempt hears "stop"); after another success it is superseded.
#[tokio::test]
async fn late_results_are_accepted_or_superseded_never_lost() {
    let c = &coord("late", 0.3).await;
    let _reaper = server::spawn_reaper(c.state.clone());
    c.state.insert_noop_jobs(2).await.unwrap();
    let a = c.claim().await.unwrap();
    let id = a["job_id"].as_i64().unwrap();
    let hb = |tok: Value| async move { c.post(&format!("/api/v1/jobs/{id}/heartbeat"), &json!({"token": tok})).await };
    tokio::time::sleep(Duration::from_millis(700)).await; // the lease lapses and is reaped
    assert_eq!(c.scalar(&format!("SELECT COUNT(*) FROM jobs WHERE id = {id} AND state = 'queued'")).await, 1);
    let r = hb(a["lease_token"].clone()).await;
    assert_eq!((r.code, r.json()["cancel"].as_bool()), (200, Some(false)), "renewed: {}", r.text());
    assert_eq!(c.scalar(&format!("SELECT COUNT(*) FROM jobs WHERE id = {id} AND state = 'leased'")).await, 1);

    // Lapsed again, and this time another worker takes it.
    tokio::time::sleep(Duration::from_millis(700)).await;
    let b = c.claim().await.unwrap();
    assert_eq!(b["job_id"].as_i64(), Some(id), "the same job, re-attempted");
    assert_eq!(hb(a["lease_token"].clone()).await.code, 409, "someone else holds it now");
    let done = |tok: Value| async move {
        c.post(&format!("/api/v1/jobs/{id}/complete"), &json!({"token": tok, "result": {"kind": "noop"}})).await
    };
    // A's late result is accepted: nobody succeeded since.
    let r = done(a["lease_token"].clone()).await;
    assert_eq!(r.json()["status"], "recorded", "{}", r.text());
    // B hears "stop" on its next heartbeat, and its own result is superseded.
    let r = hb(b["lease_token"].clone()).await;
    assert_eq!((r.code, r.json()["cancel"].as_bool()), (200, Some(true)), "{}", r.text());
    let r = done(b["lease_token"].clone()).await;
    assert_eq!(r.json()["status"], "superseded", "{}", r.text());
    assert_eq!(done(b["lease_token"].clone()).await.json()["status"], "superseded", "idempotent too");
    assert_eq!(c.state.max_successes_per_job().await.unwrap(), 1);
    let outcomes: Vec<(i64, Option<String>)> =
        sqlx::query_as(&format!("SELECT number, outcome FROM attempts WHERE job_id = {id} ORDER BY id"))
            .fetch_all(c.state.read_pool())
            .await
            .unwrap();
    assert_eq!(outcomes, vec![(1, Some("succeeded".into())), (2, Some("superseded".into()))]);
    // An unknown token is still refused.
    assert_eq!(done(json!("not-an-attempt")).await.code, 409);
}

/// 3. A crafted aggregate (the 200-byte file claiming 2^60 monomers), a truncated
/// file, files of coincident monomers or another radius, and a body that does not hash
/// to its name are refused with 400; nothing is stored.
#[tokio::test]
async fn crafted_uploads_are_refused_and_change_nothing() {
    let c = coord("crafted", 60.0).await;
    let before = (c.fingerprint().await, c.files_in("artifacts"));
    let mut crafted = wire::aggfile::MAGIC.to_vec();
    let h = json!({"monomer_radius_m": 6e-7, "monomers": 1u64 << 60, "contacts": 5, "provenance": {}}).to_string();
    crafted.extend_from_slice(&1u32.to_le_bytes());
    crafted.extend_from_slice(&(h.len() as u32).to_le_bytes());
    crafted.extend_from_slice(h.as_bytes());
    crafted.resize(200, 0);
    let good = aggregate_file(4);
    for (what, bytes) in
        [("crafted", crafted), ("truncated", good[..good.len() - 9].to_vec()), ("text", b"{}".to_vec())]
    {
        let r = c.put(&format!("/api/v1/artifacts/{}", sha(&bytes)), bytes).await;
        assert_eq!(r.code, 400, "{what}: {}", r.text());
        assert!(r.text().contains("not a valid aggregate file"), "{what}: {}", r.text());
    }
    // Well-formed files that are not physical aggregates (issue 27): two monomers at
    // one place, and a monomer radius of 1e-300 m; refused naming the problem.
    let header = |r: f64| wire::aggfile::Header {
        monomer_radius_m: r,
        monomers: 0,
        contacts: 0,
        provenance: json!({"method": "test", "seed": 1, "diameter_um": 1.0, "parameters": {}}),
        material: None,
    };
    let coincident = wire::aggfile::to_bytes(&header(6e-7), &[[0.0; 3], [2e-6, 0.0, 0.0], [0.0; 3]], &[]);
    let tiny = wire::aggfile::to_bytes(&header(1e-300), &[[0.0; 3], [1.2e-6, 0.0, 0.0]], &[(0, 1)]);
    // A file that records ice (issue 42) is checked against ice's radius, and a material
    // out of range is named.
    let pair = [[0.0; 3], [1.2e-6, 0.0, 0.0]];
    let ice_sized_as_silicate = wire::aggfile::to_bytes(
        &wire::aggfile::Header { material: Some(wire::provenance::Material::ice()), ..header(6e-7) },
        &pair,
        &[(0, 1)],
    );
    let bad = wire::provenance::Material { poisson_ratio: 0.7, ..wire::provenance::Material::ice() };
    let bad_material =
        wire::aggfile::to_bytes(&wire::aggfile::Header { material: Some(bad), ..header(1e-7) }, &pair, &[(0, 1)]);
    for (bytes, says) in [
        (coincident, "monomers 0 and 2 are 0.0000e0 m apart"),
        (tiny, "monomer_radius_m = 1e-300"),
        (ice_sized_as_silicate, "is not the material's radius 1e-7"),
        (bad_material, "material.poisson_ratio"),
    ] {
        let r = c.put(&format!("/api/v1/artifacts/{}", sha(&bytes)), bytes).await;
        assert_eq!(r.code, 400, "{}", r.text());
        assert!(r.text().contains(says), "{}", r.text());
    }
    let r = c.put(&format!("/api/v1/artifacts/{}", "0".repeat(64)), good.clone()).await;
    assert_eq!(r.code, 400);
    assert_eq!((c.fingerprint().await, c.files_in("artifacts")), before, "nothing stored");
    assert_eq!(c.put(&format!("/api/v1/artifacts/{}", sha(&good)), good).await.code, 201);
}

/// 6. Work that never ends is refused up front, naming the field, the estimate and the limit.
#[tokio::test]
async fn endless_cells_are_refused_with_the_estimate() {
    let c = coord("cost", 60.0).await;
    let mut spec = tiny_spec();
    spec["aggregate"]["diameter_um"] = json!(30);
    spec["velocities_m_s"] = json!([1.0, 1e-6]);
    let r = c.post("/api/v1/sweeps", &spec).await;
    let t = r.text();
    assert!(
        r.code == 400 && t.contains("velocities_m_s[1]") && t.contains("4.00e11 steps") && t.contains("1.0e8"),
        "{t}"
    );
    spec["max_steps_per_collision"] = json!(1_000_000_000_000u64);
    assert!(c.post("/api/v1/sweeps", &spec).await.text().contains("max_steps_per_collision"));
    spec["velocities_m_s"] = json!([0.01]);
    spec.as_object_mut().unwrap().remove("max_steps_per_collision");
    assert_eq!(c.post("/api/v1/sweeps", &spec).await.code, 201, "the paper's slowest cell (4e7 steps) is fine");
}

/// 7. A repeated report is compared by its bytes: floats that did not survive the old
/// parse-and-compare now always give `already_recorded`.
#[tokio::test]
async fn repeated_reports_are_idempotent_for_any_float() {
    let c = coord("idem", 60.0).await;
    let mut s = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        f64::from_bits((s >> 12) | 0x3ff0_0000_0000_0000) - 1.0 + (s % 997) as f64 * 1e-7
    };
    c.state.insert_noop_jobs(1).await.unwrap();
    let _ = c.claim().await.unwrap(); // the noop is not a collision; collisions below
    for k in 0..30 {
        let job = collision_ready_seeded(&c, 10 + 2 * k).await;
        let cl = c.claim().await.unwrap();
        assert_eq!(cl["job_id"].as_i64(), Some(job));
        let mut res = collision_result(next(), ledger_rows(3), None);
        res["restitution"] = json!(next());
        res["impact_energy_j"] = json!(next() * 1e-15);
        let body = json!({"token": cl["lease_token"], "result": res});
        assert_eq!(c.post(&format!("/api/v1/jobs/{job}/complete"), &body).await.json()["status"], "recorded");
        let again = c.post(&format!("/api/v1/jobs/{job}/complete"), &body).await;
        assert_eq!(again.json()["status"], "already_recorded", "{}", again.text());
    }
}

/// 5 and 8. Another site's page cannot reach the coordinator: foreign Host names,
/// foreign Origins and non-JSON bodies are refused before anything happens; tokens in
/// URLs are not accepted.
#[tokio::test]
async fn other_sites_cannot_submit_claim_or_read_with_a_token_in_the_url() {
    let c = coord("guard", 60.0).await;
    let before = c.fingerprint().await;
    let spec = tiny_spec().to_string().into_bytes();
    let plain = [("content-type", "text/plain")];
    let r = c.call("POST", "/api/v1/sweeps", &plain, spec.clone()).await;
    assert_eq!(r.code, 415, "{}", r.text());
    let r = c
        .call(
            "POST",
            "/api/v1/sweeps",
            &[("content-type", "application/json"), ("origin", "http://evil.example")],
            spec.clone(),
        )
        .await;
    assert_eq!(r.code, 403, "{}", r.text());
    for path in ["/api/v1/sweeps/1/cancel", "/api/v1/claim"] {
        let r = c.call("POST", path, &[("content-type", "application/json"), ("origin", "null")], b"{}".to_vec()).await;
        assert_eq!(r.code, 403, "{path}: {}", r.text());
    }
    // DNS rebinding: the browser sends the attacker's name as Host.
    let req = Request::builder()
        .method("POST")
        .uri("/api/v1/sweeps")
        .header("host", "evil.example:8470")
        .header("content-type", "application/json")
        .body(Body::from(spec.clone()))
        .unwrap();
    assert_eq!(c.app.clone().oneshot(req).await.unwrap().status(), StatusCode::MISDIRECTED_REQUEST);
    assert_eq!(c.fingerprint().await, before, "nothing was created");
    // The page's own origin and a configured public name pass.
    let r = c
        .call(
            "POST",
            "/api/v1/sweeps",
            &[("content-type", "application/json"), ("origin", "http://127.0.0.1:8470")],
            spec,
        )
        .await;
    assert_eq!(r.code, 201, "{}", r.text());
    let req = Request::builder().uri("/api/v1/health").header("host", "coordinator:8470").body(Body::empty()).unwrap();
    assert_eq!(c.app.clone().oneshot(req).await.unwrap().status(), StatusCode::OK);

    // Issue 28: an empty public name (`BOUNCEMAP_PUBLIC_NAMES="coordinator,"`) lets no
    // opaque origin through: `Origin: null` (a sandboxed frame) cannot submit or cancel.
    let dir = std::env::temp_dir().join(format!("bouncemap-proto-empty-name-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = Config { data_dir: dir, public_names: vec!["coordinator".into(), "".into()], ..Default::default() };
    let app = server::router(AppState::open(cfg).await.unwrap());
    for (path, origin) in [
        ("/api/v1/sweeps", "null"),
        ("/api/v1/sweeps/1/cancel", "null"),
        ("/api/v1/sweeps", "http://"),
        ("/api/v1/sweeps", "file://"),
    ] {
        let req = Request::builder()
            .method("POST")
            .uri(path)
            .header("content-type", "application/json")
            .header("origin", origin)
            .body(Body::from(tiny_spec().to_string()))
            .unwrap();
        assert_eq!(app.clone().oneshot(req).await.unwrap().status(), StatusCode::FORBIDDEN, "{path} from {origin}");
    }

    // With tokens: the header works, `?access_token=` does not.
    let dir = std::env::temp_dir().join(format!("bouncemap-proto-tok-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = Config {
        data_dir: dir,
        submit_token: Some("sub".into()),
        worker_token: Some("wrk".into()),
        ..Default::default()
    };
    let st = AppState::open(cfg).await.unwrap();
    let app = server::router(st);
    let get = |uri: &str, auth: Option<&str>| {
        let mut r = Request::builder().uri(uri).header("host", "localhost");
        if let Some(a) = auth {
            r = r.header("authorization", format!("Bearer {a}"));
        }
        app.clone().oneshot(r.body(Body::empty()).unwrap())
    };
    assert_eq!(get("/api/v1/sweeps", Some("sub")).await.unwrap().status(), 200);
    assert_eq!(get("/api/v1/sweeps", Some("wrk")).await.unwrap().status(), 200);
    assert_eq!(get("/api/v1/sweeps", Some("su")).await.unwrap().status(), 401);
    assert_eq!(get("/api/v1/sweeps?access_token=sub", None).await.unwrap().status(), 401);
    // Issue 28: health is liveness for anyone, but the queue's counts are a read.
    let health = |auth: Option<&'static str>| {
        let r = get("/api/v1/health", auth);
        async move {
            let r = r.await.unwrap();
            assert_eq!(r.status(), 200);
            let bytes = http_body_util::BodyExt::collect(r.into_body()).await.unwrap().to_bytes();
            serde_json::from_slice::<Value>(&bytes).unwrap()
        }
    };
    let open = health(None).await;
    assert!(open["ok"] == true && open.get("jobs").is_none(), "no counts without a token: {open}");
    let read = health(Some("wrk")).await;
    assert!(read["jobs"].is_object(), "counts with a read token: {read}");
}

/// 10. A stale attempt's checkpoint never replaces the current one; a checkpoint of the
/// wrong shape is refused; cancelled attempts get an end and lose their checkpoint.
#[tokio::test]
async fn checkpoints_are_fenced_and_cancelled_attempts_closed() {
    let c = &coord("ckpt", 0.3).await;
    let _reaper = server::spawn_reaper(c.state.clone());
    let job = collision_ready(c).await;
    let a = c.claim().await.unwrap();
    let ck =
        |step: u64, tag: &str| json!({"version": 1, "step": step, "state": {"tag": tag}, "ledger": []}).to_string();
    let put = |tok: Value, step: u64, body: String| async move {
        c.put(&format!("/api/v1/jobs/{job}/checkpoint?token={}&step={step}", tok.as_str().unwrap()), body.into_bytes())
            .await
    };
    assert_eq!(put(a["lease_token"].clone(), 100, ck(100, "a")).await.code, 204);
    let r = put(a["lease_token"].clone(), 200, ck(100, "a")).await;
    assert!(r.code == 400 && r.text().contains("step"), "{}", r.text());
    let r = put(a["lease_token"].clone(), 200, "{\"not\": \"a checkpoint\"}".into()).await;
    assert_eq!(r.code, 400, "{}", r.text());
    tokio::time::sleep(Duration::from_millis(700)).await;
    let b = c.claim().await.unwrap();
    assert_eq!(b["job_id"].as_i64(), Some(job));
    assert_eq!(put(b["lease_token"].clone(), 300, ck(300, "b")).await.code, 204);
    // A's stale upload is refused and B's checkpoint is what a resume gets.
    assert_eq!(put(a["lease_token"].clone(), 400, ck(400, "a")).await.code, 409);
    let got = c.get(&format!("/api/v1/jobs/{job}/checkpoint")).await.json();
    assert_eq!((got["step"].as_u64(), got["state"]["tag"].as_str()), (Some(300), Some("b")));
    assert_eq!(c.files_in("checkpoints"), 1, "one checkpoint file, the current one");
    // Cancel: B's attempt ends, the checkpoint goes.
    let sweep = c.scalar("SELECT id FROM sweeps").await;
    assert_eq!(c.call("POST", &format!("/api/v1/sweeps/{sweep}/cancel"), &[], vec![]).await.code, 200);
    let open = c.scalar(&format!("SELECT COUNT(*) FROM attempts WHERE job_id = {job} AND ended_at IS NULL")).await;
    assert_eq!(open, 0, "every attempt of the cancelled job has an end");
    assert_eq!(
        c.scalar(&format!("SELECT COUNT(*) FROM attempts WHERE job_id = {job} AND outcome = 'cancelled'")).await,
        1
    );
    assert_eq!(c.files_in("checkpoints"), 0);
}

/// 10. Retention: files no job names (orphaned checkpoints, unfinished uploads,
/// artifacts nobody refers to) are removed; what jobs refer to stays.
#[tokio::test]
async fn retention_removes_only_what_no_job_refers_to() {
    let dir = std::env::temp_dir().join(format!("bouncemap-proto-ret-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = Config { data_dir: dir.clone(), orphan_grace_s: 0.0, artifact_retention_s: 0.0, ..Default::default() };
    let st = AppState::open(cfg).await.unwrap();
    let c = Coord { app: server::router(st.clone()), state: st, dir: dir.clone() };
    let _job = collision_ready(&c).await; // two aggregate artifacts, referenced
    let orphan = aggregate_file(9);
    assert_eq!(c.put(&format!("/api/v1/artifacts/{}", sha(&orphan)), orphan).await.code, 201);
    std::fs::write(dir.join("checkpoints/77.dead.1.ckpt"), b"x").unwrap();
    std::fs::write(dir.join("artifacts/upload-x.tmp"), b"x").unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let r = c.state.apply_retention().await.unwrap();
    assert_eq!((r.checkpoints_removed, r.temporaries_removed, r.artifacts_removed.len()), (1, 1, 1));
    assert_eq!(c.files_in("artifacts"), 2, "the two referenced aggregates stay");
    assert_eq!(c.scalar("SELECT COUNT(*) FROM artifacts").await, 2);
}

/// 4. Shutdown with an event stream open ends within 5 s (the stream ends first).
#[tokio::test]
async fn shutdown_ends_open_event_streams() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let c = coord("shutdown", 60.0).await;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let serving = tokio::spawn(server::serve_on(listener, c.state.clone(), async move {
        let _ = rx.await;
    }));
    let mut sse = tokio::net::TcpStream::connect(addr).await.unwrap();
    sse.write_all(
        format!("GET /api/v1/events HTTP/1.1\r\nHost: {addr}\r\nAccept: text/event-stream\r\n\r\n").as_bytes(),
    )
    .await
    .unwrap();
    let mut head = [0u8; 12];
    sse.read_exact(&mut head).await.unwrap();
    assert_eq!(&head, b"HTTP/1.1 200");
    // A long-poll claim is open too.
    let mut poll = tokio::net::TcpStream::connect(addr).await.unwrap();
    let body =
        json!({"worker": "t", "capabilities": {"backends": ["cpu"], "precisions": ["f64"]}, "wait_s": 60}).to_string();
    poll.write_all(
        format!(
            "POST /api/v1/claim HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
            body.len()
        )
        .as_bytes(),
    )
    .await
    .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let t0 = std::time::Instant::now();
    tx.send(()).unwrap();
    let r = tokio::time::timeout(Duration::from_secs(6), serving).await;
    assert!(r.is_ok(), "the coordinator did not stop within 5 s");
    assert!(t0.elapsed() < Duration::from_secs(2), "the stream and the poll ended at once: {:?}", t0.elapsed());
    let mut rest = Vec::new();
    let n = tokio::time::timeout(Duration::from_secs(2), sse.read_to_end(&mut rest)).await;
    assert!(n.is_ok(), "the event stream was closed");
}

/// Random bodies on every worker-protocol route and the sweep route: never a 5xx, and
/// a refusal never changes the database (a short run; `bouncemap bench fuzz` runs more).
#[tokio::test]
async fn random_protocol_bodies_never_fail_the_server_or_change_the_database() {
    let c = coord("fuzz", 60.0).await;
    let job = collision_ready(&c).await;
    let cl = c.claim().await.unwrap();
    let tok = cl["lease_token"].clone();
    let n = server::fuzz::run(&c.state, &c.app, job, tok.as_str().unwrap(), 400, 7).await;
    assert!(n.refused > 150, "most mutations are refused: {n:?}");
    assert_eq!((n.server_errors, n.changed_on_refusal), (0, 0), "{n:?}");
}

/// A database failure is a 500 that names an id for the log, not the database's own
/// text (issue 14: "a 500 sends the database's error text to the client").
#[tokio::test]
async fn a_server_error_does_not_send_internal_details() {
    let c = coord("500", 60.0).await;
    assert_eq!(c.post("/api/v1/sweeps", &tiny_spec()).await.code, 201);
    let db = c.dir.join("bouncemap.sqlite");
    let other = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display())).await.unwrap();
    sqlx::query("DROP TABLE sweep_jobs").execute(&other).await.unwrap();
    let r = c.get("/api/v1/sweeps/1").await;
    assert_eq!(r.code, 500);
    let t = r.text();
    assert!(t.contains("internal error") && !t.contains("sweep_jobs") && !t.contains("no such table"), "{t}");
}

/// A refused report with an inline ledger stores nothing: the ledger the coordinator
/// moves out of a result is staged and kept only if the result is recorded (found by
/// `bench fuzz`: a 409 used to leave the ledger's artifact row behind).
#[tokio::test]
async fn a_refused_inline_ledger_leaves_nothing() {
    let c = coord("refused-ledger", 60.0).await;
    let job = collision_ready(&c).await;
    let cl = c.claim().await.unwrap();
    let before = (c.fingerprint().await, c.files_in("artifacts"));
    let body = json!({"token": "not-the-lease", "result": collision_result(0.7, ledger_rows(50), None)});
    assert_eq!(c.post(&format!("/api/v1/jobs/{job}/complete"), &body).await.code, 409);
    assert_eq!((c.fingerprint().await, c.files_in("artifacts")), before, "nothing stored");
    // Issue 28, 7: an inline ledger is validated as an uploaded one is: a row with a key
    // outside the ledger's vocabulary (it would become a CSV header) is a 400, naming it.
    let mut rows = ledger_rows(5);
    rows[3]["=HYPERLINK(\"x\")"] = json!(1.0);
    let body = json!({"token": cl["lease_token"], "result": collision_result(0.7, rows, None)});
    let r = c.post(&format!("/api/v1/jobs/{job}/complete"), &body).await;
    assert_eq!(r.code, 400, "{}", r.text());
    assert!(r.text().contains("result.ledger") && r.text().contains("row 3"), "{}", r.text());
    assert_eq!((c.fingerprint().await, c.files_in("artifacts")), before, "nothing stored");
    let body = json!({"token": cl["lease_token"], "result": collision_result(0.7, ledger_rows(50), None)});
    assert_eq!(c.post(&format!("/api/v1/jobs/{job}/complete"), &body).await.json()["status"], "recorded");
    assert_eq!(c.files_in("artifacts"), before.1 + 1, "the ledger is stored with the result");
    assert_eq!(c.get(&format!("/api/v1/jobs/{job}/ledger")).await.json()["rows"], 50);
}

/// Issue 28, 8: with every connection busy a request waits a bounded time
/// (`server::DB_WAIT`), then answers 503 with Retry-After — not a 500 after 30 s — and
/// answers again once a connection is free.
#[tokio::test]
async fn a_busy_database_answers_503_with_retry_after() {
    let c = coord("busy", 60.0).await;
    let mut held = Vec::new();
    for _ in 0..4 {
        held.push(c.state.read_pool().acquire().await.unwrap());
    }
    let t0 = std::time::Instant::now();
    let req = Request::builder().uri("/api/v1/sweeps").body(Body::empty()).unwrap();
    let resp = c.app.clone().oneshot(req).await.unwrap();
    let waited = t0.elapsed();
    assert_eq!(resp.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(resp.headers().get("retry-after").map(|v| v.to_str().unwrap().to_string()), Some("1".into()));
    assert!(waited >= server::DB_WAIT && waited < server::DB_WAIT * 2, "{waited:?}");
    drop(held);
    assert_eq!(c.get("/api/v1/sweeps").await.code, 200);
}

/// Issue 28, 8: a burst of big submissions queues behind one gate, not in the writer's
/// queue: every one is created (none times out waiting for the connection), and claims
/// made during the burst answer while it lasts.
#[tokio::test]
async fn a_burst_of_big_submits_neither_fails_nor_starves_claims() {
    let c = coord("burst", 60.0).await;
    // 12 φ × 200 v × 2 orientations = 4800 collisions each.
    let spec = |k: usize| {
        json!({"name": format!("burst {k}"), "aggregate": {"kind": "cpe", "diameter_um": 6},
               "filling_factors": {"from": 0.25, "to": 0.4, "count": 12},
               "velocities_m_s": {"from": 0.5, "to": 20, "count": 200, "spacing": "log"},
               "orientations": 2, "max_time_s": 1e-7})
        .to_string()
    };
    let t0 = std::time::Instant::now();
    let submits: Vec<_> = (0..6)
        .map(|k| {
            let app = c.app.clone();
            let body = spec(k);
            tokio::spawn(async move {
                let req = Request::builder()
                    .method("POST")
                    .uri("/api/v1/sweeps")
                    .header("content-type", "application/json")
                    .body(Body::from(body))
                    .unwrap();
                let r = app.oneshot(req).await.unwrap();
                let code = r.status();
                (code, String::from_utf8_lossy(&r.into_body().collect().await.unwrap().to_bytes()).to_string())
            })
        })
        .collect();
    // Claims during the burst: each answers (a job, or none yet), none is a 5xx.
    let mut claims = Vec::new();
    while claims.len() < 5 {
        let t = std::time::Instant::now();
        let r = c
            .post(
                "/api/v1/claim",
                &json!({"worker": "w", "capabilities": {"backends": ["cpu"], "precisions": ["f64"]}, "wait_s": 0}),
            )
            .await;
        assert!(r.code < 500, "claim during the burst: {} {}", r.code, r.text());
        claims.push(t.elapsed());
    }
    for s in submits {
        let (code, text) = s.await.unwrap();
        assert_eq!(code, StatusCode::CREATED, "{text}");
    }
    let burst = t0.elapsed();
    let worst = claims.iter().max().unwrap();
    assert_eq!(c.scalar("SELECT COUNT(*) FROM sweeps").await, 6);
    eprintln!("6 submits of 4800 collisions in {burst:?}; the slowest of 5 claims during them {worst:?}");
    assert!(*worst < burst, "a claim waited for the whole burst ({worst:?} of {burst:?})");
}

/// Issue 29: a collision dead because its aggregate died records which one, as data
/// (`dead_because_of`), and comes back when that aggregate's late result is recorded
/// after all (the revival matched the error text with LIKE).
#[tokio::test]
async fn dependents_dead_for_an_aggregate_come_back_with_its_late_result() {
    let c = coord("revive", 60.0).await;
    let r = c.post("/api/v1/sweeps", &tiny_spec()).await;
    assert_eq!(r.code, 201, "{}", r.text());
    let agg = c.claim().await.expect("an aggregate job");
    let agg_id = agg["job_id"].as_i64().unwrap();
    let r = c
        .post(
            &format!("/api/v1/jobs/{agg_id}/fail"),
            &json!({"token": agg["lease_token"], "error": "out of memory", "permanent": true}),
        )
        .await;
    assert_eq!(r.code, 200, "{}", r.text());
    let dead = c
        .scalar(&format!(
            "SELECT COUNT(*) FROM jobs WHERE kind = 'collision' AND state = 'dead' AND dead_because_of = {agg_id}"
        ))
        .await;
    assert_eq!(dead, 1, "the collision died for its aggregate, and says which");
    // The dead attempt's result arrives after all.
    let file = aggregate_file(3);
    let h = sha(&file);
    assert_eq!(c.put(&format!("/api/v1/artifacts/{h}"), file).await.code, 201);
    let r = c
        .post(
            &format!("/api/v1/jobs/{agg_id}/complete"),
            &json!({"token": agg["lease_token"], "result": {"kind": "aggregate", "artifact": h, "summary": {}}}),
        )
        .await;
    assert_eq!(r.json()["status"], "recorded", "{}", r.text());
    let back = c
        .scalar("SELECT COUNT(*) FROM jobs WHERE kind = 'collision' AND state IN ('waiting', 'queued') AND dead_because_of IS NULL AND error IS NULL")
        .await;
    assert_eq!(back, 1, "revived");
}

/// Issue 29: a result whose provenance does not parse (`wire::Provenance`) is refused,
/// naming the field — such a cell could not be re-run — and nothing is recorded; the
/// same result with its provenance whole is, a newer worker's extra field kept.
#[tokio::test]
async fn a_result_whose_provenance_does_not_parse_is_refused_by_name() {
    let c = coord("provenance", 60.0).await;
    let id = collision_ready(&c).await;
    let cl = c.claim().await.expect("the collision");
    assert_eq!(cl["job_id"].as_i64(), Some(id));
    let before = c.fingerprint().await;
    let complete = format!("/api/v1/jobs/{id}/complete");
    for (key, value, says) in [
        ("collision", Value::Null, "result.provenance.collision: invalid type: null"),
        ("backend", json!("tpu"), "result.provenance: must be one of cpu, gpu, got \"tpu\""),
        ("thresholds", json!({}), "result.provenance.thresholds: missing field `sticking_gamma`"),
        // It parses, but is not sane (issue 37): refused by field before it is recorded.
        (
            "stop_rule",
            json!({"check_every_steps": 0, "settle_window_steps": 5000, "settle_fraction": 1e-3, "max_time_s": 1e-6}),
            "result.provenance.stop_rule.check_every_steps: 0 is outside [1,",
        ),
        ("adapter", json!("a".repeat(1 << 20)), "result.provenance.adapter: 1048576 bytes, more than 512"),
        ("blob", json!("b".repeat(2 << 20)), "result.provenance: the fields this build does not know (blob)"),
    ] {
        let mut r = collision_result(0.5, vec![], None);
        r["provenance"][key] = value;
        let done = c.post(&complete, &json!({"token": cl["lease_token"], "result": r})).await;
        assert_eq!(done.code, 400, "{key}: {}", done.text());
        assert!(done.json()["error"].as_str().unwrap_or("").starts_with(says), "{key}: {}", done.text());
        assert_eq!(c.fingerprint().await, before, "{key}");
    }
    // Whole, with a field of a newer worker's: recorded, that field kept.
    let mut r = collision_result(0.5, vec![], None);
    r["provenance"]["contact_cutoff_r"] = json!(1.05);
    let done = c.post(&complete, &json!({"token": cl["lease_token"], "result": r})).await;
    assert_eq!(done.code, 200, "{}", done.text());
    let detail = c.get(&format!("/api/v1/jobs/{id}")).await.json();
    assert_eq!(detail["result"]["provenance"]["code_version"], "synthetic", "{detail}");
    assert_eq!(detail["result"]["provenance"]["contact_cutoff_r"], 1.05, "{detail}");
}

/// A query string that does not parse is refused with the JSON error body, naming the
/// parameter (axum's own rejection was `text/plain`; issue 37).
#[tokio::test]
async fn a_bad_query_string_is_a_json_error_naming_the_parameter() {
    let c = coord("query", 60.0).await;
    let id = collision_ready(&c).await;
    for (path, names) in [
        (format!("/api/v1/sweeps/{id}/map.svg?layout=sideways"), "layout"),
        (format!("/api/v1/sweeps/{id}/map.pdf?colour=rainbow"), "colour"),
        (format!("/api/v1/sweeps/{id}/model.json?units=CGS"), "units"),
        (format!("/api/v1/sweeps/{id}/map.png?scale=big"), "scale"),
    ] {
        let r = c.get(&path).await;
        assert_eq!(r.code, 400, "{path}: {}", r.text());
        let e = r.json()["error"].as_str().unwrap_or_default().to_string();
        assert!(e.starts_with("query string: ") && e.contains(names), "{path}: {}", r.text());
    }
    // A size that is neither `all` nor a pair's index names the range (of sweep 1, the
    // coordinator's only one; `id` above is its collision job).
    let r = c.get("/api/v1/sweeps/1/map.svg?size=-1").await;
    assert_eq!(r.code, 400, "{}", r.text());
    assert!(r.json()["error"].as_str().unwrap().contains("size: must be all or a size pair's index in [0, 0]"));
}

/// A submit under an Idempotency-Key, sent again (its answer was lost), gets the sweep
/// it made, not a second one; the key with another spec is a conflict (issue 37).
#[tokio::test]
async fn a_submit_retried_under_its_idempotency_key_is_not_duplicated() {
    let c = coord("idempotency", 60.0).await;
    let spec = tiny_spec().to_string().into_bytes();
    let send = |key: &'static str, body: Vec<u8>| {
        let c = &c;
        async move {
            c.call("POST", "/api/v1/sweeps", &[("content-type", "application/json"), ("idempotency-key", key)], body)
                .await
        }
    };
    let first = send("k-1", spec.clone()).await;
    assert_eq!(first.code, 201, "{}", first.text());
    let again = send("k-1", spec.clone()).await;
    assert_eq!(again.code, 200, "{}", again.text());
    assert_eq!(again.json(), first.json(), "the same answer as the first time");
    let list = c.get("/api/v1/sweeps").await.json();
    assert_eq!(list.as_array().map(|a| a.len()), Some(1), "one sweep: {list}");
    let mut other = tiny_spec();
    other["name"] = json!("another");
    let taken = send("k-1", other.to_string().into_bytes()).await;
    assert_eq!(taken.code, 409, "{}", taken.text());
    assert!(taken.json()["error"].as_str().unwrap_or("").contains("already used by sweep"), "{}", taken.text());
    let bad = send("a key with spaces", spec.clone()).await;
    assert_eq!(bad.code, 400, "{}", bad.text());
    // Without a key, a second submit is a second sweep (as before).
    let plain = c.post("/api/v1/sweeps", &tiny_spec()).await;
    assert_eq!(plain.code, 201);
    assert_ne!(plain.json()["id"], first.json()["id"]);
}

/// Issue 40: a worker that runs as a Slurm task says so in its claim; the sweep's status
/// lists it with its job, array index and node while it holds the job, and not after.
/// A node name a log could not show is refused, naming the field.
#[tokio::test]
async fn a_slurm_task_holding_a_job_is_listed_with_the_sweep() {
    let c = coord("slurm-task", 30.0).await;
    let job = collision_ready(&c).await;
    let sweep = c.scalar(&format!("SELECT sweep_id FROM jobs WHERE id = {job}")).await;
    let claim = |slurm: Value| {
        json!({"worker": "slurm-123_4/cpu0", "capabilities": {"backends": ["cpu"], "precisions": ["f64"]},
               "wait_s": 0, "slurm": slurm})
    };
    let bad = c.post("/api/v1/claim", &claim(json!({"job_id": 123, "node": "n\u{7}1"}))).await;
    assert_eq!(bad.code, 400, "{}", bad.text());
    assert!(bad.text().contains("slurm.node"), "{}", bad.text());
    let status = c.get(&format!("/api/v1/sweeps/{sweep}")).await.json();
    assert!(status.get("workers").is_none(), "no lease yet: {status}");

    let r = c.post("/api/v1/claim", &claim(json!({"job_id": 123, "array_task_id": 4, "node": "n1"}))).await;
    assert_eq!(r.code, 200, "{}", r.text());
    let cl = r.json();
    assert_eq!(cl["job_id"].as_i64(), Some(job));
    let status = c.get(&format!("/api/v1/sweeps/{sweep}")).await.json();
    assert_eq!(
        status["workers"],
        json!([{"worker": "slurm-123_4/cpu0", "job_id": job, "slurm": {"job_id": 123, "array_task_id": 4, "node": "n1"}}]),
        "{status}"
    );
    // Its progress, once a heartbeat reports it.
    let hb = c
        .post(
            &format!("/api/v1/jobs/{job}/heartbeat"),
            &json!({"token": cl["lease_token"], "progress": {"steps": 250, "max_steps": 1000, "simulated_time_s": 1e-7,
                    "eta_s": null, "e_kin_j": 1e-15, "e_total_j": 1e-15, "contacts": 3, "wall_time_s": 1.0}}),
        )
        .await;
    assert_eq!(hb.code, 200, "{}", hb.text());
    let status = c.get(&format!("/api/v1/sweeps/{sweep}")).await.json();
    assert_eq!(status["workers"][0]["progress"].as_f64(), Some(0.25), "{status}");
    // Done: no longer holding anything.
    let done = c
        .post(
            &format!("/api/v1/jobs/{job}/complete"),
            &json!({"token": cl["lease_token"], "result": collision_result(0.7, ledger_rows(3), None)}),
        )
        .await;
    assert_eq!(done.code, 200, "{}", done.text());
    let status = c.get(&format!("/api/v1/sweeps/{sweep}")).await.json();
    assert!(status.get("workers").is_none(), "{status}");
}

/// Issue 43: a sweep whose velocities read as cm/s is queued, and its answer says so.
#[tokio::test]
async fn a_unit_slip_is_queued_with_a_warning() {
    let c = coord("unit-slip", 30.0).await;
    let mut spec = tiny_spec();
    spec["velocities_m_s"] = json!([100, 300]);
    let r = c.post("/api/v1/sweeps", &spec).await;
    assert_eq!(r.code, 201, "{}", r.text());
    let w = &r.json()["warnings"];
    assert_eq!(w[0]["field"], "velocities_m_s", "{}", r.text());
    assert!(w[0]["message"].as_str().unwrap().contains("did you mean cm/s"), "{}", r.text());
    let plain = c.post("/api/v1/sweeps", &tiny_spec()).await;
    assert!(plain.json().get("warnings").is_none(), "{}", plain.text());
}

/// Issue 43: a spec submitted again without a key is queued again, with a warning naming
/// the sweep it repeats; the spec reads back with every default resolved; the map comes
/// as PDF and as one figure of every size pair.
#[tokio::test]
async fn a_resubmitted_spec_is_named_and_a_spec_reads_back_resolved() {
    let c = coord("spec", 60.0).await;
    let first = c.post("/api/v1/sweeps", &tiny_spec()).await;
    assert_eq!(first.code, 201, "{}", first.text());
    assert!(first.json().get("warnings").is_none(), "{}", first.text());
    let again = c.post("/api/v1/sweeps", &tiny_spec()).await;
    assert_eq!(again.code, 201, "{}", again.text());
    let w = again.json()["warnings"][0].clone();
    assert_eq!(w["field"], "spec", "{w}");
    let m = w["message"].as_str().unwrap();
    assert!(m.contains("submitted before as sweep 1") && m.contains("bouncemap cancel 2"), "{m}");
    // Another spec is not a twin.
    let mut other = tiny_spec();
    other["seed"] = json!(7);
    assert!(c.post("/api/v1/sweeps", &other).await.json().get("warnings").is_none());
    // Read back: as submitted, and resolved (the defaults the tiny spec leaves out).
    let s = c.get("/api/v1/sweeps/1/spec").await;
    assert_eq!(s.code, 200, "{}", s.text());
    let s = s.json();
    assert_eq!(s["submitted"], tiny_spec());
    let r = &s["resolved"];
    assert_eq!(r["kernel"]["energy_tolerance"], json!(wire::accuracy::DEFAULT_ENERGY_TOLERANCE), "{r}");
    assert_eq!(r["kernel"]["precision"], "f64");
    assert_eq!(r["kernel"]["dt_s"]["max_dt_s"], json!(wire::sweep::DEFAULT_DT_S), "{r}");
    assert_eq!(r["stability_probe"]["dt_factor"], json!(wire::probe::DEFAULT_DT_FACTOR), "{r}");
    assert_eq!(r["filling_factor_definition"], "outer");
    assert_eq!(r["max_steps_per_collision"], json!(wire::sweep::DEFAULT_MAX_STEPS_PER_COLLISION));
    // The default maximum time at 0.5 m/s for two 6 µm bodies: 4 (R1 + R2)/v + 2 µs.
    let t = r["max_time_s"]["range_s"][0].as_f64().unwrap();
    assert!((t - (4.0 * 6e-6 / 0.5 + 2e-6)).abs() < 1e-12, "{r}");
    assert_eq!(r["axes"]["collisions"], 1);
    assert_eq!(c.get("/api/v1/sweeps/9/spec").await.code, 404);
    // PDF, and size=all.
    let pdf = c.get("/api/v1/sweeps/1/map.pdf?layout=transposed&title=none").await;
    assert_eq!(pdf.code, 200, "{}", pdf.text());
    assert!(pdf.body.starts_with(b"%PDF-"));
    let all = c.get("/api/v1/sweeps/1/map.svg?size=all&units=cgs").await;
    assert_eq!(all.code, 200, "{}", all.text());
    assert!(all.text().contains("0: 6 µm on 6 µm") && all.text().contains("cm/s"), "{}", all.text());
}
