//! The sweep runner end to end (issue: coordinator and workers): real `bouncemap
//! serve` and `bouncemap work --cpu` processes on loopback, tiny aggregates.

mod common;
use common::*;
use serde_json::{json, Value};
use std::time::Duration;

/// CPE 6 µm (≈ 45 monomers), 2 φ × 2 v: 4 aggregates, 4 collisions, seconds.
/// One collision of CPE 10 µm (≈ 290 monomers each) at 1 cm/s to 8 µs: ≈ 27,000 steps,
/// long enough to checkpoint, kill and resume.
fn long_one() -> Value {
    json!({
        "name": "one long collision",
        "aggregate": {"kind": "cpe", "diameter_um": 10},
        "filling_factors": [0.5], "velocities_m_s": [0.01],
        "orientation": "aligned", "max_time_s": 8e-6
    })
}

#[test]
fn two_workers_complete_a_sweep_with_one_result_per_cell() {
    let d = dir("two-workers");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w1 = worker(&s.base, &d, "w1", &[]);
    let w2 = worker(&s.base, &d, "w2", &[]);
    let id = submit(&s.base, &tiny());
    let status = wait_finished(&s.base, id, Duration::from_secs(120), &[&s.proc, &w1, &w2]);
    assert_eq!(status["collisions_done"], 4);
    assert_eq!(status["counts"]["succeeded"], 8, "4 aggregates + 4 collisions: {status}");
    assert_one_result_per_cell(&s.base, id, 4);
    // The map and the CSV say the same.
    let csv = http().get(format!("{}/api/v1/sweeps/{id}/results.csv", s.base)).send().unwrap().text().unwrap();
    assert_eq!(csv.lines().count(), 5, "{csv}");
    assert!(csv.lines().skip(1).all(|l| l.contains(",succeeded,")), "{csv}");
    // Which φ the column is: the sweep's definition (outer here), in the CSV and the map.
    assert!(
        csv.starts_with("job_id,phi_index,v_index,b_index,orientation_index,filling_factor,filling_factor_definition,")
    );
    assert!(csv.lines().skip(1).all(|l| l.split(',').nth(6) == Some("outer")), "{csv}");
    let map = get(&s.base, &format!("/api/v1/sweeps/{id}/map"));
    assert_eq!(map["average"].as_array().unwrap().len(), 4);
    assert_eq!(map["filling_factor_definition"], "outer");
    let svg = http().get(format!("{}/api/v1/sweeps/{id}/map.svg", s.base)).send().unwrap().text().unwrap();
    assert!(svg.contains("filling factor φ (outer)"), "the axis says which φ");
    assert_eq!(map["velocities_m_s"], json!([0.5, 5.0]));
    // A second sweep over the same samples reuses the aggregates (stored once).
    let again: Value = http().post(format!("{}/api/v1/sweeps", s.base)).json(&tiny()).send().unwrap().json().unwrap();
    assert_eq!(again["aggregate_jobs_reused"], 4, "{again}");
    let id2 = again["id"].as_i64().unwrap();
    let st2 = wait_finished(&s.base, id2, Duration::from_secs(120), &[&s.proc, &w1, &w2]);
    assert_eq!(st2["collisions_done"], 4);
    let health = get(&s.base, "/api/v1/health");
    assert_eq!(health["jobs"]["succeeded"], 12, "4 aggregates once + 2 × 4 collisions: {health}");
    // Collisions are reproducible: the same cell, the same numbers.
    let m1 = get(&s.base, &format!("/api/v1/sweeps/{id}/map"));
    let m2 = get(&s.base, &format!("/api/v1/sweeps/{id2}/map"));
    for (a, b) in m1["cells"].as_array().unwrap().iter().zip(m2["cells"].as_array().unwrap()) {
        assert_eq!(a["gamma"], b["gamma"]);
        assert_eq!(a["outcome"], b["outcome"]);
    }
    // A worker's result is the kernel's collision report, as `collide` prints it for the
    // same cell (the recipes as generator specs, the sweep's orientation and max time).
    let job = get(&s.base, &format!("/api/v1/jobs/{}", m1["cells"][3]["job_id"]));
    let spec = &job["spec"];
    let recipe = |k: &str| serde_json::from_value::<wire::Recipe>(spec[k]["recipe"].clone()).unwrap().to_string();
    let frames_file = d.join("cli-frames.json.gz");
    let out = bin()
        .args(["collide", "--projectile", &recipe("projectile"), "--target", &recipe("target")])
        .args(["--velocity-m-s", &spec["velocity_m_s"].to_string(), "--orientation", "aligned"])
        .args(["--max-time-s", &tiny()["max_time_s"].to_string(), "--frames"])
        .arg(&frames_file)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cli: Value = serde_json::from_slice(&out.stdout).unwrap();
    for k in ["gamma", "gamma2", "outcome", "fragments", "restitution", "stop_reason", "steps", "simulated_time_s"] {
        assert_eq!(cli[k], job["result"][k], "{k}: collide {cli:.0} vs worker {}", job["result"]);
    }
    for k in ["monomers", "impact_energy_j", "energy_error_rel", "coordination_number_after"] {
        assert_eq!(cli[k], job["result"][k], "{k}");
    }
    assert_eq!(cli["provenance"]["stop_rule"], job["result"]["provenance"]["stop_rule"]);
    // Its frames too (start, touch, turning point, end), as the page and export get them.
    let job_id = m1["cells"][3]["job_id"].as_i64().unwrap();
    let served = get(&s.base, &format!("/api/v1/jobs/{job_id}/frames"));
    let cli_frames = wire::frames::Frames::decode(&std::fs::read(&frames_file).unwrap()[..]).unwrap();
    assert_eq!(served, serde_json::to_value(&cli_frames).unwrap(), "the worker's frames are collide's");
    let labels: Vec<&str> = cli_frames.frames.iter().map(|f| f.label.as_str()).collect();
    assert_eq!(labels, ["start", "touch", "turning", "end"]);
    let one = bin().args(["export", "--job", &job_id.to_string(), "--server", &s.base, "--format", "extxyz"]).output();
    let one = one.unwrap();
    assert!(one.status.success(), "{}", String::from_utf8_lossy(&one.stderr));
    let served_xyz = http().get(format!("{}/api/v1/jobs/{job_id}/frames.extxyz", s.base)).send().unwrap();
    assert!(served_xyz.headers()["content-disposition"].to_str().unwrap().contains("frames.extxyz"));
    let strip = |t: &str| t.lines().filter(|l| !l.contains("comment=")).collect::<Vec<_>>().join("\n");
    assert_eq!(strip(&String::from_utf8(one.stdout).unwrap()), strip(&served_xyz.text().unwrap()));
    let no = http().get(format!("{}/api/v1/jobs/1/frames", s.base)).send().unwrap();
    assert_eq!(no.status().as_u16(), 404, "an aggregate job has no frames");
}

/// An adaptive sweep (issue 16) on a tiny map, checked cell by cell against the full
/// grid it stands for: the coarse cells run first; the next round runs exactly the
/// children next to where the outcome changes (`wire::refine::next_round` on the coarse
/// results); every finest cell it ran is the full grid's collision, bit for bit; the
/// status counts the levels; the map draws cells of mixed sizes.
#[test]
fn an_adaptive_sweep_refines_where_the_outcome_changes_and_matches_the_full_grid() {
    let d = dir("adaptive");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w = worker(&s.base, &d, "w1", &[]);
    let mut spec = tiny();
    spec["name"] = json!("adaptive");
    spec["filling_factors"] = json!({"from": 0.3, "to": 0.42, "count": 1});
    spec["velocities_m_s"] = json!({"from": 0.5, "to": 60.0, "count": 3, "spacing": "log"});
    spec["refine"] = json!({"levels": 1});
    // The kernel's max time (4 (R1 + R2)/v + 2 µs), and undecided runs continued up to
    // 4× it: at tiny()'s 8 µs the slow cells are cut off, and at the kernel's the
    // shattered ones have debris still side by side (docs/accuracy.md); an undecided
    // cell is compared with nobody.
    spec.as_object_mut().unwrap().remove("max_time_s");
    spec["extend_undecided"] = json!(4);
    let id = submit(&s.base, &spec);
    let st = wait_finished(&s.base, id, Duration::from_secs(240), &[&s.proc, &w]);
    let g = wire::refine::Grid { phi: (0.3, 0.42), v: (0.5, 60.0), n_phi: 1, n_v: 3, levels: 1 };
    // The full grid of the finest cells, as a fixed sweep.
    let (phis, vs) = g.fine_axes();
    let mut full = tiny();
    full.as_object_mut().unwrap().remove("max_time_s");
    full["extend_undecided"] = json!(4);
    full["name"] = json!("the full grid");
    full["filling_factors"] = json!(phis);
    full["velocities_m_s"] = json!(vs);
    let fid = submit(&s.base, &full);
    wait_finished(&s.base, fid, Duration::from_secs(240), &[&s.proc, &w]);
    let map: wire::map::Map = serde_json::from_value(get(&s.base, &format!("/api/v1/sweeps/{id}/map"))).unwrap();
    let fmap: wire::map::Map = serde_json::from_value(get(&s.base, &format!("/api/v1/sweeps/{fid}/map"))).unwrap();
    assert_eq!((map.filling_factors.len(), map.velocities_m_s.len()), (2, 6), "the map's axes are the finest cells'");
    // The coarse results decide the next round: exactly `wire::refine::next_round`'s cells.
    let coarse: Vec<&wire::map::AverageCell> = map.average.iter().filter(|a| a.level == 0).collect();
    assert_eq!(coarse.len(), 3);
    let run: Vec<wire::refine::Leaf> = coarse
        .iter()
        .map(|a| {
            let mut c = [0; 3];
            for (o, sh) in &a.outcomes {
                c[wire::refine::slot(*o).expect("shares are of decided outcomes")] += sh.count;
            }
            wire::refine::Leaf { id: g.cell_at(0, a.phi_index, a.v_index), counts: Some(c), runs: a.of }
        })
        .collect();
    assert!(
        !wire::refine::next_round(&g, &run, 1).is_empty(),
        "the coarse cells differ: {:?}",
        coarse.iter().map(|a| (a.velocity_m_s, a.outcome, a.undecided, a.inaccurate)).collect::<Vec<_>>()
    );
    // The rounds replayed with the full grid's results for the finer cells (the same
    // collisions): the cells the coordinator ran are exactly these.
    let counts_of = |a: &wire::map::AverageCell| {
        let mut c = [0; 3];
        for (o, sh) in &a.outcomes {
            c[wire::refine::slot(*o).expect("shares are of decided outcomes")] += sh.count;
        }
        Some(c)
    };
    let mut replay = run.clone();
    loop {
        let next = wire::refine::next_round(&g, &replay, 1);
        if next.is_empty() {
            break;
        }
        for id in next.cells {
            let (fi, fj) = g.fine_index(id);
            let f = fmap.average.iter().find(|f| f.phi_index == fi && f.v_index == fj).unwrap();
            replay.push(wire::refine::Leaf { id, counts: counts_of(f), runs: f.of });
        }
    }
    let mut want: Vec<_> = replay.iter().filter(|l| l.id.level == 1).map(|l| l.id).collect();
    want.sort();
    let fine: Vec<&wire::map::AverageCell> = map.average.iter().filter(|a| a.level == 1).collect();
    let mut got: Vec<_> = fine.iter().map(|a| g.cell_at(1, a.phi_index, a.v_index)).collect();
    got.sort();
    assert_eq!(got, want, "coarse outcomes {:?}", coarse.iter().map(|a| a.outcome).collect::<Vec<_>>());
    assert!(!want.is_empty(), "a boundary inside the domain: something to refine");
    assert_eq!(st["collisions_total"], json!(3 + want.len()), "{st}");
    let split = coarse.iter().filter(|a| a.split).count();
    // Each finest cell run is the full grid's collision, bit for bit.
    for a in &fine {
        let f = fmap.average.iter().find(|f| f.phi_index == a.phi_index && f.v_index == a.v_index).unwrap();
        assert_eq!((a.filling_factor, a.velocity_m_s), (f.filling_factor, f.velocity_m_s));
        assert_eq!(
            (a.gamma, a.gamma2, a.outcome),
            (f.gamma, f.gamma2, f.outcome),
            "cell ({}, {})",
            a.phi_index,
            a.v_index
        );
    }
    // The status says what each level holds.
    let r = &st["refinement"];
    assert_eq!(r["per_level"][0], json!({"level": 0, "cells": 3, "finished": 3, "split": split}), "{st}");
    assert_eq!(r["per_level"][1]["cells"], json!(want.len()));
    assert_eq!(r["over_budget"], 0);
    // The map: coarse cells span two finest cells each way, finer ones one.
    let svg =
        http().get(format!("{}/api/v1/sweeps/{id}/map.svg?interactive=1", s.base)).send().unwrap().text().unwrap();
    assert!(svg.contains(r#"data-level="0" data-span="2""#) && svg.contains(r#"data-level="1" data-span="1""#));
}

/// Results do not depend on how many runners a worker has (each its own thread pool of
/// a share of the cores): a sweep run by a worker with three runners gives, cell for
/// cell, the bits of an uninterrupted re-run on all cores (`reproduce`).
#[test]
fn the_runner_count_does_not_change_a_bit() {
    let d = dir("three-runners");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w = worker(&s.base, &d, "w3", &["--runners", "3"]);
    let id = submit(&s.base, &tiny());
    let status = wait_finished(&s.base, id, Duration::from_secs(120), &[&s.proc, &w]);
    assert_eq!(status["collisions_done"], 4);
    let map = get(&s.base, &format!("/api/v1/sweeps/{id}/map"));
    for cell in map["cells"].as_array().unwrap() {
        let job = cell["job_id"].to_string();
        let out = bin().args(["reproduce", "--job", &job, "--server", &s.base]).output().unwrap();
        let v: Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
        assert_eq!(v["identical"], true, "job {job}: {v} {}", String::from_utf8_lossy(&out.stderr));
    }
    // The same sweep as Prometheus sees it.
    let text = http().get(format!("{}/metrics", s.base)).send().unwrap().text().unwrap();
    for line in [
        "bouncemap_jobs{state=\"succeeded\"} 8",
        "bouncemap_claims_total{kind=\"collision\"} 4",
        "bouncemap_completions_total{kind=\"aggregate\"} 4",
        "bouncemap_completions_total{kind=\"collision\"} 4",
        "bouncemap_job_duration_seconds_count{kind=\"collision\"} 4",
        "bouncemap_failures_total{kind=\"collision\"} 0",
    ] {
        assert!(text.lines().any(|l| l == line), "no `{line}` in\n{text}");
    }
    assert!(text.contains("bouncemap_worker_last_seen_seconds{worker=\"w3"), "{text}");
    assert!(
        text.contains("bouncemap_request_duration_seconds_count{route=\"/api/v1/claim\",method=\"POST\"}"),
        "{text}"
    );
}

#[test]
fn a_killed_worker_loses_nothing_and_the_job_resumes_from_its_checkpoint() {
    let d = dir("kill9");
    let s = server(&d, "127.0.0.1:0", &["--lease-s", "2"]);
    let mut w1 = worker(&s.base, &d, "w1", &["--checkpoint-every-s", "0.5", "--threads", "2"]);
    let id = submit(&s.base, &long_one());
    let map = get(&s.base, &format!("/api/v1/sweeps/{id}/map"));
    let job = map["cells"][0]["job_id"].as_i64().unwrap();
    wait_until(Duration::from_secs(120), "a checkpoint of the collision", || {
        get(&s.base, &format!("/api/v1/jobs/{job}"))["checkpoint_step"].as_i64().is_some_and(|s| s > 0)
    });
    w1.kill9();
    let at_kill = get(&s.base, &format!("/api/v1/jobs/{job}"));
    assert_eq!(at_kill["state"], "leased", "the lease outlives the worker until it expires");
    let w2 = worker(&s.base, &d, "w2", &["--threads", "2"]);
    let st = wait_finished(&s.base, id, Duration::from_secs(300), &[&s.proc, &w2]);
    assert_eq!(st["collisions_done"], 1, "{st}");
    assert_one_result_per_cell(&s.base, id, 1);
    let detail = get(&s.base, &format!("/api/v1/jobs/{job}"));
    let attempts = detail["attempt_history"].as_array().unwrap();
    let outcomes: Vec<&str> = attempts.iter().map(|a| a["outcome"].as_str().unwrap_or("")).collect();
    assert_eq!(outcomes, ["expired", "succeeded"], "{detail}");
    assert!(attempts[0]["worker"].as_str().unwrap().starts_with("w1"));
    assert!(attempts[1]["worker"].as_str().unwrap().starts_with("w2"));
    let resumed = detail["result"]["resumed_from_step"].as_u64();
    assert!(resumed.is_some_and(|s| s > 0), "resumed from the checkpoint: {resumed:?}");
    assert_eq!(attempts[1]["resumed_from_step"].as_u64(), resumed);
    assert!(detail["result"]["steps"].as_u64().unwrap() > resumed.unwrap());
    // The resumed cell is the clean run's, bit for bit: `reproduce` runs it again from
    // its provenance, uninterrupted, and finds every field and the final state's hash equal.
    let out = bin().args(["reproduce", "--job", &job.to_string(), "--server", &s.base]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["identical"], true, "{v}");
}

#[test]
fn sigterm_hands_the_job_back_with_a_checkpoint() {
    let d = dir("sigterm");
    let s = server(&d, "127.0.0.1:0", &["--lease-s", "2"]);
    let mut w1 = worker(&s.base, &d, "w1", &["--threads", "2"]);
    let id = submit(&s.base, &long_one());
    let job = get(&s.base, &format!("/api/v1/sweeps/{id}/map"))["cells"][0]["job_id"].as_i64().unwrap();
    wait_until(Duration::from_secs(120), "the collision to run", || {
        get(&s.base, &format!("/api/v1/jobs/{job}"))["progress"]["steps"].as_u64().is_some_and(|s| s > 0)
    });
    w1.sigterm();
    let exit = w1.wait(Duration::from_secs(30)).expect("the worker exits after SIGTERM");
    assert!(exit.success(), "{}", w1.log());
    let detail = get(&s.base, &format!("/api/v1/jobs/{job}"));
    assert_eq!(detail["state"], "queued", "handed back: {detail}");
    assert_eq!(detail["attempt_history"][0]["outcome"], "released");
    assert!(detail["checkpoint_step"].as_i64().is_some_and(|s| s > 0), "with its checkpoint: {detail}");
    assert_eq!(detail["attempts"], 0, "a hand-back is not a failed attempt");
}

#[test]
fn a_coordinator_restarted_mid_sweep_loses_nothing() {
    let d = dir("restart");
    let port = free_port();
    let bind = format!("127.0.0.1:{port}");
    let mut s = server(&d, &bind, &["--lease-s", "20"]);
    let base = s.base.clone();
    let w = worker(&base, &d, "w1", &[]);
    // Two collisions of a few seconds each: the coordinator dies while the second runs.
    let mut spec = long_one();
    spec["velocities_m_s"] = json!([0.01, 0.012]);
    spec["max_time_s"] = json!(3e-6);
    let id = submit(&base, &spec);
    let mut done_at_kill = 0;
    wait_until(Duration::from_secs(120), "a first collision result", || {
        done_at_kill = get(&base, &format!("/api/v1/sweeps/{id}"))["collisions_done"].as_u64().unwrap();
        done_at_kill >= 1
    });
    s.proc.kill9();
    assert_eq!(done_at_kill, 1, "killed mid-sweep");
    std::thread::sleep(Duration::from_millis(1500));
    let s2 = server(&d, &bind, &["--lease-s", "20"]);
    assert_eq!(s2.base, base);
    let st = wait_finished(&base, id, Duration::from_secs(180), &[&s2.proc, &w]);
    assert_eq!(st["collisions_done"], 2, "{st}");
    assert_one_result_per_cell(&base, id, 2);
}

#[test]
fn tokens_scopes_and_bad_specs_are_refused_without_touching_the_database() {
    let d = dir("auth");
    let s = server(&d, "127.0.0.1:0", &["--submit-token", "sub-secret", "--worker-token", "wrk-secret"]);
    let c = http();
    let post = |path: &str, token: Option<&str>, body: String| {
        let mut r = c.post(format!("{}{path}", s.base)).header("content-type", "application/json").body(body);
        if let Some(t) = token {
            r = r.bearer_auth(t);
        }
        let resp = r.send().unwrap();
        let code = resp.status().as_u16();
        (code, resp.text().unwrap_or_default())
    };
    let spec = tiny().to_string();
    assert_eq!(post("/api/v1/sweeps", None, spec.clone()).0, 401);
    assert_eq!(post("/api/v1/sweeps", Some("wrk-secret"), spec.clone()).0, 401, "the worker token cannot submit");
    assert_eq!(post("/api/v1/claim", Some("sub-secret"), "{}".into()).0, 401, "the submit token cannot claim");
    assert_eq!(c.get(format!("{}/api/v1/sweeps", s.base)).send().unwrap().status().as_u16(), 401);
    let (code, body) = post("/api/v1/sweeps", Some("sub-secret"), "{not json".into());
    assert_eq!(code, 400, "{body}");
    let mut bad = tiny();
    bad["velocities_m_s"] = json!([0.5, -2.0]);
    bad["orientations"] = json!(0);
    let (code, body) = post("/api/v1/sweeps", Some("sub-secret"), bad.to_string());
    assert_eq!(code, 400);
    assert!(body.contains("velocities_m_s[1]") && body.contains("(0, 1000]"), "{body}");
    assert!(body.contains("orientations"), "{body}");
    let mut huge = tiny();
    huge["velocities_m_s"] = json!({"from": 0.01, "to": 10, "count": 200, "spacing": "log"});
    huge["filling_factors"] = json!({"from": 0.1, "to": 0.4, "count": 200});
    let (code, body) = post("/api/v1/sweeps", Some("sub-secret"), huge.to_string());
    assert!(code == 400 && body.contains("at most 20000"), "{code} {body}");
    // Oversize: refused with 413 as soon as the body passes 1 MiB.
    {
        use std::io::{Read, Write};
        let addr = s.base.trim_start_matches("http://");
        let mut tcp = std::net::TcpStream::connect(addr).unwrap();
        write!(
            tcp,
            "POST /api/v1/sweeps HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer sub-secret\r\n\
             Content-Type: application/json\r\nContent-Length: {}\r\n\r\n",
            2 << 20
        )
        .unwrap();
        // The body from another thread: the server answers 413 once past the limit and
        // may close the connection before all of it is written (write errors ignored).
        let mut writer = tcp.try_clone().unwrap();
        std::thread::spawn(move || {
            let chunk = vec![b'x'; 64 << 10];
            for _ in 0..32 {
                if writer.write_all(&chunk).is_err() {
                    break;
                }
            }
        });
        tcp.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        let mut head = [0u8; 12];
        tcp.read_exact(&mut head).unwrap();
        assert_eq!(&head, b"HTTP/1.1 413", "{}", String::from_utf8_lossy(&head));
    }
    let read = |path: &str| -> Value {
        c.get(format!("{}{path}", s.base)).bearer_auth("sub-secret").send().unwrap().json().unwrap()
    };
    assert_eq!(read("/api/v1/sweeps"), json!([]), "no refused request left a sweep");
    assert_eq!(read("/api/v1/health")["jobs"]["queued"], 0);

    // The worker protocol: a claimed job, a stale token, idempotent completion.
    let (code, _) = post("/api/v1/sweeps", Some("sub-secret"), spec);
    assert_eq!(code, 201);
    let claim_body =
        json!({"worker": "test", "capabilities": {"backends": ["cpu"], "precisions": ["f64"]}, "wait_s": 5})
            .to_string();
    let (code, claim) = post("/api/v1/claim", Some("wrk-secret"), claim_body.clone());
    assert_eq!(code, 200, "{claim}");
    let claim: Value = serde_json::from_str(&claim).unwrap();
    assert_eq!(claim["spec"]["kind"], "aggregate");
    let (job, token) = (claim["job_id"].as_i64().unwrap(), claim["lease_token"].as_str().unwrap().to_string());
    let hb = |tok: &str| {
        post(&format!("/api/v1/jobs/{job}/heartbeat"), Some("wrk-secret"), json!({"token": tok}).to_string())
    };
    assert_eq!(hb(&token).0, 200);
    assert_eq!(hb("not-the-lease").0, 409);
    let bytes = {
        let recipe: wire::Recipe = "cpe:d=4,phi=0.3,seed=1".parse().unwrap();
        kernel::aggregate::format::to_bytes(&kernel::aggregate::recipe::Build::build(&recipe).unwrap())
    };
    // Not an aggregate file: refused before it is stored (issue 13).
    let junk = b"an aggregate file".to_vec();
    let junk_hash = {
        use sha2::Digest;
        format!("{:x}", sha2::Sha256::digest(&junk))
    };
    let put =
        c.put(format!("{}/api/v1/artifacts/{junk_hash}", s.base)).bearer_auth("wrk-secret").body(junk).send().unwrap();
    assert_eq!(put.status().as_u16(), 400);
    let hash = {
        use sha2::Digest;
        format!("{:x}", sha2::Sha256::digest(&bytes))
    };
    let result = json!({"kind": "aggregate", "artifact": hash, "summary": {"monomers": 1}});
    let complete = |tok: &str, res: &Value| {
        post(
            &format!("/api/v1/jobs/{job}/complete"),
            Some("wrk-secret"),
            json!({"token": tok, "result": res}).to_string(),
        )
    };
    let (code, body) = complete(&token, &result);
    assert!(code == 400 && body.contains("not uploaded"), "{code} {body}");
    let put = c
        .put(format!("{}/api/v1/artifacts/{hash}", s.base))
        .bearer_auth("wrk-secret")
        .body(bytes.clone())
        .send()
        .unwrap();
    assert_eq!(put.status().as_u16(), 201);
    let wrong = c
        .put(format!("{}/api/v1/artifacts/{}", s.base, "0".repeat(64)))
        .bearer_auth("wrk-secret")
        .body(bytes)
        .send()
        .unwrap();
    assert_eq!(wrong.status().as_u16(), 400, "a body must hash to its name");
    assert_eq!(complete("stale", &result).0, 409);
    let (code, body) = complete(&token, &result);
    assert_eq!(code, 200);
    assert!(body.contains("\"recorded\""), "{body}");
    let (code, body) = complete(&token, &result);
    assert!(code == 200 && body.contains("already_recorded"), "a repeated report is idempotent: {body}");
    let mut other = result.clone();
    other["summary"]["monomers"] = json!(2);
    assert_eq!(complete(&token, &other).0, 409, "a different result for a finished job");
    assert_eq!(hb(&token).0, 409, "the lease ended with the result");
    // The next claim is another job with another token.
    let (_, claim2) = post("/api/v1/claim", Some("wrk-secret"), claim_body);
    let claim2: Value = serde_json::from_str(&claim2).unwrap();
    assert_ne!(claim2["job_id"].as_i64().unwrap(), job);
    assert_ne!(claim2["lease_token"], claim["lease_token"]);
}

#[test]
fn beyond_loopback_without_tokens_the_coordinator_refuses_to_start() {
    let d = dir("open-bind");
    let out = bin().args(["serve", "--bind", "0.0.0.0:0", "--data-dir"]).arg(d.join("data")).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("refusing to bind") && err.contains("--worker-token"), "{err}");
}

/// A CPE denser than its sphere's full packing is refused at submission, naming the
/// field; a recipe the coordinator cannot check (a BAM φ out of reach of its migration:
/// only a search finds the reachable range) fails on the worker for good: dead at once
/// with the kernel's message, its collisions dead with the reason, and `submit` exits
/// non-zero.
#[test]
fn a_bad_recipe_is_refused_or_dead_at_once_with_the_reason() {
    let d = dir("dead");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w = worker(&s.base, &d, "w1", &[]);
    let mut spec = tiny();
    spec["filling_factors"] = json!([0.55]);
    spec["velocities_m_s"] = json!([1.0]);
    let path = d.join("sweep.json");
    std::fs::write(&path, spec.to_string()).unwrap();
    let out = bin().args(["submit"]).arg(&path).args(["--server", &s.base]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("filling_factors[0]") && err.contains("exceeds the full hexagonal packing"), "{err}");
    let r = reqwest::blocking::get(format!("{}/api/v1/sweeps/1", s.base)).unwrap();
    assert_eq!(r.status(), 404, "nothing was queued");
    // Within what BAM shortest reaches at 6 µm over seeds (submission lets it through:
    // wire::limits::bam_reach), beyond what seeds 1 and 2 reach (0.236, 0.252): the
    // generator refuses it when the job runs.
    spec["aggregate"] = json!({"kind": "bam", "diameter_um": 6});
    spec["filling_factors"] = json!([0.3]);
    std::fs::write(&path, spec.to_string()).unwrap();
    let out = bin().args(["submit"]).arg(&path).args(["--server", &s.base]).output().unwrap();
    assert!(!out.status.success(), "{}", w.log());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("dead"), "{err}");
    let map = get(&s.base, "/api/v1/sweeps/1/map");
    let job = get(&s.base, &format!("/api/v1/jobs/{}", map["cells"][0]["job_id"]));
    assert_eq!(job["state"], "dead");
    let e = job["error"].as_str().unwrap();
    assert!(e.contains("filling_factor") && e.contains("out of reach"), "{e}");
    let st = get(&s.base, "/api/v1/sweeps/1");
    assert_eq!(st["counts"]["dead"], 3, "2 aggregates and the collision: {st}");
}

/// Server-sent events: a client of `/api/v1/events?sweep=ID` sees the sweep's jobs
/// leased and succeeded, with γ on the collision's event.
#[test]
fn live_events_report_job_changes() {
    use std::io::BufRead;
    let d = dir("events");
    let s = server(&d, "127.0.0.1:0", &[]);
    let mut spec = tiny();
    spec["filling_factors"] = json!([0.4]);
    spec["velocities_m_s"] = json!([1.0]);
    // The first sweep has id 1: listen before submitting.
    let resp = reqwest::blocking::Client::new().get(format!("{}/api/v1/events?sweep=1", s.base)).send().unwrap();
    assert_eq!(resp.headers()["content-type"], "text/event-stream");
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(resp).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let id = submit(&s.base, &spec);
    assert_eq!(id, 1);
    let w = worker(&s.base, &d, "w1", &[]);
    let t0 = std::time::Instant::now();
    let (mut kind, mut leased, mut collision_done) = (String::new(), 0, false);
    while !collision_done {
        let line = rx.recv_timeout(Duration::from_secs(60)).unwrap_or_else(|_| panic!("no event\n{}", w.log()));
        if let Some(k) = line.strip_prefix("event: ") {
            kind = k.to_string();
        } else if let Some(data) = line.strip_prefix("data: ") {
            let v: Value = serde_json::from_str(data).unwrap();
            if kind == "job" && v["state"] == "leased" && v["worker"].is_string() {
                leased += 1;
            }
            if kind == "job" && v["state"] == "succeeded" && v["gamma"].is_number() {
                collision_done = true;
            }
        }
        assert!(t0.elapsed() < Duration::from_secs(90));
    }
    assert_eq!(leased, 3, "2 aggregates and the collision were claimed");
}

/// The load benchmark at test size: every no-op job claimed and completed exactly
/// once by 16 simulated workers racing for them (the benchmark itself fails on a lost
/// or duplicated job; here its report is checked too).
#[test]
fn racing_workers_never_get_the_same_job() {
    let out = bin().args(["bench", "queue", "--workers", "16", "--jobs", "1000"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["completed"], 1000);
    assert_eq!(r["succeeded_in_db"], 1000);
    assert_eq!(r["max_successes_per_job"], 1);
    assert!(r["claim_latency_ms"]["p99"].as_f64().is_some());
}

#[test]
fn status_prints_a_sweep() {
    let d = dir("status");
    let s = server(&d, "127.0.0.1:0", &[]);
    let id = submit(&s.base, &tiny());
    // Issue 31: a table for a person, collisions and aggregate jobs apart.
    let out = bin().args(["status", &id.to_string(), "--server", &s.base]).output().unwrap();
    assert!(out.status.success());
    let table = String::from_utf8_lossy(&out.stdout);
    let head: Vec<&str> = table.lines().next().unwrap().split_whitespace().collect();
    assert_eq!(&head[..3], &["id", "collisions", "undecided"], "{table}");
    assert_eq!(head.last(), Some(&"name"), "the name last, whole: {table}");
    let name = tiny()["name"].as_str().unwrap().to_string();
    let shown = if name.chars().count() > 60 { name.chars().take(59).collect::<String>() } else { name };
    assert!(table.lines().nth(1).unwrap().contains(&shown), "{table}");
    let row: Vec<&str> = table.lines().nth(1).unwrap().split_whitespace().collect();
    assert!(row.contains(&"queued"), "{table}");
    assert_eq!(row.iter().filter(|c| **c == "0/4").count(), 2, "0 of 4 collisions, 0 of 4 aggregate jobs: {table}");
    let out = bin().args(["status", &id.to_string(), "--json", "--server", &s.base]).output().unwrap();
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["collisions_total"], 4);
    assert_eq!(v["counts"]["queued"], 4, "4 aggregates queued, no worker: {v}");
    assert_eq!(v["counts"]["waiting"], 4, "4 collisions wait for them: {v}");
    let missing = bin().args(["status", "99", "--server", &s.base]).output().unwrap();
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("sweep 99 does not exist"));
}

fn post_json(base: &str, path: &str, body: &Value) -> (u16, Value) {
    let r = http().post(format!("{base}{path}")).json(body).send().unwrap();
    let code = r.status().as_u16();
    (code, r.json().unwrap_or(Value::Null))
}

fn claim(base: &str, backends: &[&str], precisions: &[&str]) -> Option<Value> {
    let body = json!({"worker": "test", "capabilities": {"backends": backends, "precisions": precisions}, "wait_s": 0});
    let r = http().post(format!("{base}/api/v1/claim")).json(&body).send().unwrap();
    (r.status().as_u16() == 200).then(|| r.json().unwrap())
}

/// Claims match capabilities; failures back off and retry up to the limit, then the
/// job is dead; `retry` queues dead jobs again; `cancel` stops a sweep, and the
/// worker holding one of its jobs hears it on its next heartbeat.
#[test]
fn capabilities_backoff_retry_and_cancel() {
    let d = dir("lifecycle");
    let s = server(&d, "127.0.0.1:0", &["--max-attempts", "2", "--retry-backoff-s", "0.3"]);
    let b = &s.base;
    let id = submit(b, &tiny());
    assert!(claim(b, &["gpu"], &["f32"]).is_none(), "aggregate jobs need the cpu backend in f64");
    let c1 = claim(b, &["cpu"], &["f64"]).unwrap();
    let job = c1["job_id"].as_i64().unwrap();
    let fail = |c: &Value| {
        post_json(b, &format!("/api/v1/jobs/{job}/fail"), &json!({"token": c["lease_token"], "error": "out of memory"}))
    };
    let (code, r) = fail(&c1);
    assert_eq!((code, r["state"].as_str()), (200, Some("failed")));
    // Backing off: the other three aggregates come first, then this one again.
    let mut seen = Vec::new();
    let again = loop {
        let c = claim(b, &["cpu"], &["f64"]);
        match c {
            Some(c) if c["job_id"] == job => break c,
            Some(c) => {
                seen.push(c["job_id"].as_i64().unwrap());
                post_json(b, &format!("/api/v1/jobs/{}/release", c["job_id"]), &json!({"token": c["lease_token"]}));
                std::thread::sleep(Duration::from_millis(50));
            }
            None => std::thread::sleep(Duration::from_millis(50)),
        }
    };
    assert_eq!(again["attempt"], 2);
    assert_eq!(fail(&c1).0, 409, "the first attempt's token is stale");
    let (_, r) = fail(&again);
    assert_eq!(r["state"], "dead", "two attempts of two");
    let detail = get(b, &format!("/api/v1/jobs/{job}"));
    assert_eq!(detail["error"], "out of memory");
    assert_eq!(detail["attempt_history"].as_array().unwrap().len(), 2);
    let st = get(b, &format!("/api/v1/sweeps/{id}"));
    assert_eq!(st["counts"]["dead"], 3, "the aggregate and the 2 collisions that need it: {st}");
    // Retry: the dead ones come back (collisions wait for their aggregate again).
    let (code, r) = post_json(b, &format!("/api/v1/sweeps/{id}/retry"), &json!({}));
    assert_eq!((code, r["requeued_jobs"].as_u64()), (200, Some(3)));
    let st = get(b, &format!("/api/v1/sweeps/{id}"));
    assert_eq!(st["counts"]["dead"], 0, "{st}");
    assert_eq!(st["counts"]["waiting"], 4, "{st}");
    // Cancel with a job leased: its heartbeat answers cancel, and nothing is claimable.
    let held = claim(b, &["cpu"], &["f64"]).unwrap();
    let (code, _) = post_json(b, &format!("/api/v1/sweeps/{id}/cancel"), &json!({}));
    assert_eq!(code, 200);
    let (code, hb) =
        post_json(b, &format!("/api/v1/jobs/{}/heartbeat", held["job_id"]), &json!({"token": held["lease_token"]}));
    assert_eq!((code, hb["cancel"].as_bool()), (200, Some(true)));
    assert!(claim(b, &["cpu"], &["f64"]).is_none());
    let st = get(b, &format!("/api/v1/sweeps/{id}"));
    assert_eq!((st["cancelled"].as_bool(), st["finished"].as_bool()), (Some(true), Some(true)), "{st}");
    assert_eq!(st["counts"]["cancelled"], 8, "{st}");
    assert_eq!(http().post(format!("{b}/api/v1/sweeps/42/cancel")).send().unwrap().status().as_u16(), 404);
}

/// Static compaction is a simulation (issue 18): its aggregate jobs are queued for the
/// sweep's backend and precision, so a GPU runner claims them (and runs them in that
/// precision); CPE and BAM aggregates stay CPU jobs.
#[test]
fn sc_aggregates_are_claimed_by_the_sweeps_backend() {
    let d = dir("sc-gpu");
    let s = server(&d, "127.0.0.1:0", &[]);
    let b = &s.base;
    submit(
        b,
        &json!({
            "name": "sc on gpus",
            "aggregate": {"kind": "sc", "diameter_um": 6},
            "filling_factors": [0.4], "filling_factor_definition": "gyration", "velocities_m_s": [0.5],
            "orientations": 1,
            "kernel": {"backend": "gpu", "precision": "mixed"}
        }),
    );
    assert!(claim(b, &["cpu"], &["f64"]).is_none(), "a CPU runner takes no GPU-mixed SC build");
    let c = claim(b, &["gpu"], &["f64", "mixed", "f32"]).expect("a GPU runner claims the SC build");
    assert_eq!(c["spec"]["kind"], "aggregate", "{c}");
    assert_eq!(c["spec"]["recipe"]["method"], "sc", "{c}");
    assert_eq!(c["spec"]["precision"], "mixed", "{c}");
    // A CPE sweep for GPUs still builds its aggregates on the CPU.
    submit(
        b,
        &json!({
            "name": "cpe on gpus",
            "aggregate": {"kind": "cpe", "diameter_um": 6},
            "filling_factors": [0.4], "velocities_m_s": [0.5],
            "orientations": 1,
            "kernel": {"backend": "gpu", "precision": "mixed"}
        }),
    );
    let cpe = claim(b, &["cpu"], &["f64"]).expect("CPE builds are CPU jobs");
    assert_eq!(cpe["spec"]["recipe"]["method"], "cpe", "{cpe}");
    assert!(cpe["spec"].get("precision").is_none(), "{cpe}");
}

/// A short collision claimed by worker `w1`, then the coordinator killed: returns once
/// the worker has finished and failed to report (its result is in the outbox), with the
/// coordinator's address, the sweep, the job and the worker.
fn a_result_waits_for_the_coordinator(d: &std::path::Path) -> (String, String, i64, i64, Proc) {
    let bind = format!("127.0.0.1:{}", free_port());
    let mut s = server(d, &bind, &[]);
    let base = s.base.clone();
    let w = worker(&base, d, "w1", &[]);
    let mut spec = long_one();
    spec["max_time_s"] = json!(3e-6);
    let id = submit(&base, &spec);
    let job = get(&base, &format!("/api/v1/sweeps/{id}/map"))["cells"][0]["job_id"].as_i64().unwrap();
    // Killed once the run has its inputs: a coordinator that goes away before that is
    // waited for (the job runs when it is back), so the result would never be ready.
    wait_until(Duration::from_secs(120), "the collision to be claimed and running", || {
        w.log().contains(&format!("job {job}: inputs in hand, running"))
    });
    s.proc.kill9();
    // The collision runs beside the other tests' workers on two cores: minutes at worst.
    wait_until(Duration::from_secs(360), "the worker to finish and fail to report", || {
        w.log().contains(&format!("job {job}: reporting the result"))
    });
    (bind, base, id, job, w)
}

/// A result finished while the coordinator is away stays in the worker's outbox on
/// disk, across a restart of the worker too, and is delivered when the coordinator is
/// back: the job is not run again.
#[test]
fn a_finished_result_survives_the_coordinator_and_the_worker_going_away() {
    let d = dir("outbox");
    let (bind, base, id, job, mut w) = a_result_waits_for_the_coordinator(&d);
    w.sigterm();
    assert!(w.wait(Duration::from_secs(60)).is_some(), "the worker exits");
    let entries = || {
        std::fs::read_dir(d.join("w1/outbox"))
            .unwrap()
            .flatten()
            .filter(|e| e.path().extension().is_some_and(|x| x == "json"))
            .count()
    };
    let files = std::fs::read_dir(d.join("w1/outbox")).unwrap().count();
    assert_eq!((entries(), files), (1, 3), "the result, its ledger and its frames are kept on disk");
    let _s2 = server(&d, &bind, &[]);
    let w2 = worker(&base, &d, "w1", &[]);
    let st = wait_finished(&base, id, Duration::from_secs(120), &[&w2]);
    assert_eq!(st["collisions_done"], 1);
    let detail = get(&base, &format!("/api/v1/jobs/{job}"));
    assert_eq!(detail["attempt_history"].as_array().unwrap().len(), 1, "not run again: {detail}");
    assert_eq!(detail["state"], "succeeded");
    wait_until(Duration::from_secs(10), "the outbox to empty", || {
        std::fs::read_dir(d.join("w1/outbox")).unwrap().count() == 0
    });
}

/// The README's main command: the demo runs coordinator, worker and its sweep to the
/// end on this machine, printing the page's URL and the progress.
#[test]
fn the_demo_runs_its_sweep_to_the_end() {
    let d = dir("demo");
    let t0 = std::time::Instant::now();
    let out = bin()
        .args(["demo", "--exit-when-done", "--bind", &format!("127.0.0.1:{}", free_port()), "--data-dir"])
        .arg(d.join("demo"))
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("the map fills in at http://127.0.0.1:") && stdout.contains("48 collisions"), "{stdout}");
    let last: Value =
        stdout.lines().find(|l| l.starts_with("{\"id\"")).map(|l| serde_json::from_str(l).unwrap()).unwrap();
    assert_eq!(last["collisions_done"], 48);
    assert_eq!(last["counts"]["dead"], 0);
    assert!(stderr.contains("48/48 collisions"), "a progress line: {stderr}");
    // Issue 31: it says where the results stay and how to serve them again, not the URLs
    // of a server that has just stopped.
    let done = stdout.lines().find(|l| l.starts_with("done:")).unwrap_or_default();
    assert!(done.contains("bouncemap serve --data-dir") && !done.contains("map.png"), "{done}");
    assert!(t0.elapsed() < Duration::from_secs(600), "within 10 minutes: {:?}", t0.elapsed());
}

/// `work --gpus all` (lavapipe in CI) runs the collisions a sweep asks to run on the
/// GPU in mixed precision; their provenance names the backend, mode and adapter, and
/// the CPU runner beside it (`--cpu`) never takes them.
#[test]
fn a_gpu_runner_takes_the_jobs_that_ask_for_the_gpu() {
    let d = dir("gpu-runner");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w = worker(&s.base, &d, "g", &["--gpus", "all"]);
    let mut spec = tiny();
    spec["kernel"] = json!({"backend": "gpu", "precision": "mixed"});
    let id = submit(&s.base, &spec);
    let status = wait_finished(&s.base, id, Duration::from_secs(240), &[&s.proc, &w]);
    assert_eq!(status["collisions_done"], 4, "{status}");
    let map = get(&s.base, &format!("/api/v1/sweeps/{id}/map"));
    for cell in map["cells"].as_array().unwrap() {
        let job = get(&s.base, &format!("/api/v1/jobs/{}", cell["job_id"]));
        let p = &job["result"]["provenance"];
        assert_eq!((p["backend"].as_str(), p["precision"].as_str()), (Some("gpu"), Some("mixed")), "{job}");
        assert!(p["adapter"].is_string(), "{p}");
        let worker = job["attempt_history"][0]["worker"].as_str().unwrap();
        assert!(worker.contains("/gpu"), "run by a GPU runner: {worker}");
    }
}

/// Issue 13, point 2, end to end: the coordinator is killed while a collision runs and
/// stays away longer than the lease. On restart the lease has lapsed; the worker's next
/// heartbeat renews it (no one else took the job), and the result is recorded: one
/// attempt, succeeded, nothing run twice.
#[test]
fn a_coordinator_outage_longer_than_the_lease_loses_nothing() {
    let d = dir("outage");
    let bind = format!("127.0.0.1:{}", free_port());
    let mut s = server(&d, &bind, &["--lease-s", "2"]);
    let base = s.base.clone();
    let w = worker(&base, &d, "w1", &[]);
    let id = submit(&base, &long_one());
    let job = get(&base, &format!("/api/v1/sweeps/{id}/map"))["cells"][0]["job_id"].as_i64().unwrap();
    wait_until(Duration::from_secs(120), "the collision to be claimed", || {
        get(&base, &format!("/api/v1/jobs/{job}"))["state"] == "leased"
    });
    s.proc.kill9();
    std::thread::sleep(Duration::from_secs(5)); // 2.5 leases
    let s2 = server(&d, &bind, &["--lease-s", "2"]);
    let st = wait_finished(&base, id, Duration::from_secs(300), &[&s2.proc, &w]);
    assert_eq!(st["collisions_done"], 1);
    let detail = get(&base, &format!("/api/v1/jobs/{job}"));
    let hist = detail["attempt_history"].as_array().unwrap();
    assert_eq!(hist.len(), 1, "renewed, not run again: {detail}\nworker log:\n{}", w.log());
    assert_eq!(hist[0]["outcome"], "succeeded", "{detail}");
    // (Whether the restarted coordinator reaped the lapsed lease before the worker's next
    // heartbeat renewed it is a race; both end here. server/tests/protocol.rs tests the
    // renewal itself.)
}

/// Issue 13, point 1, end to end: a real collision of more than 10⁶ steps (two 5 µm
/// CPE approaching at 0.15 mm/s: they touch after 1.33e6 steps and stick) goes through
/// the runner. Its ledger (13,600 rows, 6.7 MB as inline JSON, over the old 1 MiB limit)
/// travels as an artifact; the page's ledger request gets 2000 points and the full
/// count, the CSV every row.
#[test]
fn a_million_step_collision_completes_through_the_runner() {
    let d = dir("million");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w = worker(&s.base, &d, "w1", &[]);
    let spec = json!({
        "name": "a million steps", "aggregate": {"kind": "cpe", "diameter_um": 5},
        "filling_factors": [0.3], "velocities_m_s": [1.5e-4], "orientation": "aligned", "max_time_s": 4.5e-4
    });
    let id = submit(&s.base, &spec);
    wait_finished(&s.base, id, Duration::from_secs(600), &[&s.proc, &w]);
    let cell = &get(&s.base, &format!("/api/v1/sweeps/{id}/map"))["cells"][0];
    assert_eq!(cell["state"], "succeeded", "{cell}");
    let job = get(&s.base, &format!("/api/v1/jobs/{}", cell["job_id"]));
    let res = &job["result"];
    assert!(res["steps"].as_u64().unwrap() >= 1_000_000, "{res}");
    assert!(res.to_string().len() < 20_000, "the stored result is small: {} bytes", res.to_string().len());
    let rows = res["ledger_rows"].as_u64().unwrap();
    assert!(rows >= 10_000, "{rows}");
    let ledger = get(&s.base, &format!("/api/v1/jobs/{}/ledger", cell["job_id"]));
    assert_eq!(ledger["rows"].as_u64(), Some(rows));
    let pts = ledger["points"].as_array().unwrap();
    assert!(pts.len() <= 2001 && pts.len() > 1000, "{}", pts.len());
    assert_eq!(pts.last().unwrap()["step"], res["steps"], "the last row is the end");
    let csv =
        http().get(format!("{}/api/v1/jobs/{}/ledger.csv", s.base, cell["job_id"])).send().unwrap().text().unwrap();
    assert_eq!(csv.lines().count() as u64, rows + 1);
}

/// The chaos benchmark's short version (`bench chaos`, BENCHMARKS.md has the full one):
/// 24 real collisions, 2 workers, 3 worker kills, 2 coordinator restarts (SIGTERM and
/// kill -9) and an outage longer than the lease; 0 lost, 0 duplicated, every γ, γ₂ and
/// outcome equal to a clean run's (the command fails otherwise).
#[test]
fn chaos_loses_nothing_and_changes_no_cell() {
    let out = bin()
        .args(["bench", "chaos", "--phis", "3", "--velocities", "4", "--orientations", "2", "--workers", "2"])
        // Collisions long enough (16 µs) and events often enough (every second) that four
        // of them land while the sweep runs, even on a loaded machine.
        .args(["--worker-kills", "3", "--restarts", "2", "--outages", "1", "--every-s", "1", "--lease-s", "2"])
        .args(["--max-time-us", "16"])
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!((v["lost"].as_u64(), v["duplicated_successes"].as_u64()), (Some(0), Some(0)), "{v}");
    assert_eq!(v["cells_differing_from_clean_run"], 0, "{v}");
    assert_eq!(v["collisions_done"], 24, "{v}");
    assert!(v["events_during_the_sweep"].as_u64().unwrap() >= 4, "the chaos hit a running sweep: {v}");
}

/// Issue 13, point 4: `serve` with a page's event stream open stops within 5 s of
/// SIGTERM (graceful shutdown used to wait for the endless stream).
#[test]
fn serve_stops_with_an_event_stream_open() {
    use std::io::{Read, Write};
    let d = dir("sse-stop");
    let mut s = server(&d, "127.0.0.1:0", &[]);
    let addr = s.base.trim_start_matches("http://").to_string();
    let mut sse = std::net::TcpStream::connect(&addr).unwrap();
    write!(sse, "GET /api/v1/events HTTP/1.1\r\nHost: {addr}\r\nAccept: text/event-stream\r\n\r\n").unwrap();
    let mut head = [0u8; 12];
    sse.read_exact(&mut head).unwrap();
    assert_eq!(&head, b"HTTP/1.1 200");
    let t0 = std::time::Instant::now();
    s.proc.sigterm();
    let st = s.proc.wait(Duration::from_secs(10));
    assert!(st.is_some_and(|st| st.success()), "not stopped: {}", s.proc.log());
    assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", t0.elapsed());
}

/// Issue 13: a result the coordinator refuses for good (here: its database was replaced
/// while the worker held the result, so the job does not exist) is not deleted: it
/// moves with its ledger and frames to `outbox/refused/`, the reason beside it.
#[test]
fn a_refused_result_is_set_aside_not_deleted() {
    let d = dir("refused");
    let (bind, _base, _id, _job, mut w) = a_result_waits_for_the_coordinator(&d);
    // Another database behind the same address: the job is unknown there.
    std::fs::remove_dir_all(d.join("data")).unwrap();
    let _s2 = server(&d, &bind, &[]);
    wait_until(Duration::from_secs(60), "the refusal", || w.log().contains("result refused"));
    let refused = d.join("w1/outbox/refused");
    wait_until(Duration::from_secs(10), "the files set aside", || {
        // The entry, its ledger and frames, and the reason.
        std::fs::read_dir(&refused).map(|r| r.count()).unwrap_or(0) == 4
    });
    let names: Vec<String> =
        std::fs::read_dir(&refused).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).collect();
    assert!(names.iter().any(|n| n.ends_with(".json")) && names.iter().any(|n| n.ends_with(".art")), "{names:?}");
    let reason = names.iter().find(|n| n.ends_with(".reason.txt")).expect("a reason file");
    let text = std::fs::read_to_string(refused.join(reason)).unwrap();
    assert!(text.contains("does not exist"), "{text}");
    w.sigterm();
}

/// Issue 43: Ctrl-C of `submit` says the sweep goes on and how to stop it (exit 130, the
/// sweep still queued); `--cancel-on-interrupt` cancels it; `bouncemap cancel` cancels
/// a sweep and `status` shows what ran, not a full bar.
#[test]
fn interrupting_submit_and_cancelling_say_what_happens_to_the_sweep() {
    use std::io::{BufRead, BufReader};
    let d = dir("cancel");
    let s = server(&d, "127.0.0.1:0", &[]);
    let spec = d.join("tiny.json");
    std::fs::write(&spec, tiny().to_string()).unwrap();
    let interrupt = |extra: &[&str]| -> (i64, i32, String) {
        let mut child = bin()
            .args(["submit", spec.to_str().unwrap(), "--server", &s.base])
            .args(extra)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Its first line on stdout is the created sweep: then it follows the progress.
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
        let id = serde_json::from_str::<Value>(&line).unwrap()["id"].as_i64().unwrap();
        std::thread::sleep(Duration::from_millis(500));
        std::process::Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
        let out = child.wait_with_output().unwrap();
        (id, out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).to_string())
    };
    let (id, code, err) = interrupt(&[]);
    assert_eq!(code, 130, "{err}");
    assert!(err.contains(&format!("sweep {id} goes on")) && err.contains(&format!("bouncemap cancel {id}")), "{err}");
    assert_eq!(get(&s.base, &format!("/api/v1/sweeps/{id}"))["cancelled"], false);
    let (id2, code, err) = interrupt(&["--cancel-on-interrupt"]);
    assert_eq!(code, 130, "{err}");
    assert!(err.contains(&format!("sweep {id2} cancelled")), "{err}");
    assert_eq!(get(&s.base, &format!("/api/v1/sweeps/{id2}"))["cancelled"], true);

    let out = bin().args(["cancel", &id.to_string(), "--server", &s.base]).output().unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{said}{}", String::from_utf8_lossy(&out.stderr));
    assert!(said.contains("job(s) cancelled; 0 of 4 collisions ran"), "{said}");
    let out = bin().args(["status", &id.to_string(), "--server", &s.base]).output().unwrap();
    let table = String::from_utf8_lossy(&out.stdout);
    let row = table.lines().nth(1).unwrap();
    assert!(row.contains("0/4") && row.contains("cancelled (4 not run)"), "nothing ran, and it says so: {table}");
    let st = get(&s.base, &format!("/api/v1/sweeps/{id}"));
    assert_eq!((st["collisions_cancelled"].as_u64(), st["collisions_done"].as_u64()), (Some(4), Some(4)), "{st}");
    let missing = bin().args(["cancel", "999", "--server", &s.base]).output().unwrap();
    assert!(!missing.status.success() && String::from_utf8_lossy(&missing.stderr).contains("999"));
}

/// Issue 42: one coordinator runs a silicate and an ice sweep side by side. Each
/// collision runs in its sweep's material (its provenance says so, its step within
/// that material's limit), the aggregate files record ice, the model export and the
/// figure title name the material, and `collide` gives the ice cell's numbers from its
/// recipes' text (`material=ice`).
#[test]
fn silicate_and_ice_sweeps_run_side_by_side() {
    let d = dir("materials");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w = worker(&s.base, &d, "w1", &[]);
    // 1 µm of ice (r = 0.1 µm): as many monomer radii as a 6 µm silicate CPE, ~45 each.
    let ice_spec = json!({
        "name": "tiny ice CPE 1 um", "material": "ice",
        "aggregate": {"kind": "cpe", "diameter_um": 1.0},
        "filling_factors": [0.4], "velocities_m_s": [10.0, 40.0],
        "orientation": "aligned", "max_time_s": 4e-7, "stability_probe": false
    });
    let si = submit(&s.base, &tiny());
    let ice = submit(&s.base, &ice_spec);
    for id in [si, ice] {
        wait_finished(&s.base, id, Duration::from_secs(240), &[&s.proc, &w]);
    }
    let ice_max_dt = wire::provenance::Material::ice().max_dt_s();
    let mut ice_job = None;
    for (id, name) in [(si, "silicate"), (ice, "ice")] {
        let map = get(&s.base, &format!("/api/v1/sweeps/{id}/map"));
        for c in map["cells"].as_array().unwrap() {
            let job = get(&s.base, &format!("/api/v1/jobs/{}", c["job_id"]));
            let p = &job["result"]["provenance"];
            assert_eq!(p["material"]["name"], name, "{job}");
            if name == "ice" {
                assert!(p["dt_s"].as_f64().unwrap() <= ice_max_dt, "{p}");
                assert_eq!(job["spec"]["material"]["name"], "ice");
                assert_eq!(job["spec"]["projectile"]["recipe"]["material"]["name"], "ice");
                ice_job = Some(job);
            } else {
                assert!(job["spec"].get("material").is_none(), "a silicate job is written as before");
            }
        }
        let model = get(&s.base, &format!("/api/v1/sweeps/{id}/model.json"));
        assert_eq!(model["material"]["name"], name);
        assert_eq!(get(&s.base, &format!("/api/v1/sweeps/{id}"))["material"], name, "the status (the page's heading)");
        let svg = http().get(format!("{}/api/v1/sweeps/{id}/map.svg", s.base)).send().unwrap().text().unwrap();
        assert!(svg.contains(&format!("({name})")), "the title names {name}");
    }
    // The ice aggregates' files record ice, at ice's radius.
    let job = ice_job.unwrap();
    let hash = job["result"]["provenance"]["projectile_artifact"].as_str().unwrap();
    let bytes = http().get(format!("{}/api/v1/artifacts/{hash}", s.base)).send().unwrap().bytes().unwrap();
    let file: wire::aggfile::Decoded = wire::aggfile::from_bytes(&bytes).unwrap();
    assert_eq!(file.header.material(), wire::provenance::Material::ice());
    assert_eq!(file.header.monomer_radius_m, 1e-7);
    assert!((20..120).contains(&file.positions_m.len()), "{} monomers", file.positions_m.len());
    // `collide` from the recipes' text runs the same collision.
    let spec = &job["spec"];
    let recipe = |k: &str| serde_json::from_value::<wire::Recipe>(spec[k]["recipe"].clone()).unwrap().to_string();
    assert!(recipe("projectile").contains("material=ice"), "{}", recipe("projectile"));
    let out = bin()
        .args(["collide", "--projectile", &recipe("projectile"), "--target", &recipe("target")])
        .args(["--velocity-m-s", &spec["velocity_m_s"].to_string(), "--orientation", "aligned"])
        .args(["--max-time-s", "4e-7"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cli: Value = serde_json::from_slice(&out.stdout).unwrap();
    for k in ["gamma", "gamma2", "outcome", "steps", "energy_error_rel", "monomers"] {
        assert_eq!(cli[k], job["result"][k], "{k}: collide {cli:.0} vs worker {}", job["result"]);
    }
    assert_eq!(cli["provenance"]["material"], job["result"]["provenance"]["material"]);
    // And `reproduce` re-runs it from the coordinator's record, bit for bit.
    let out = bin().args(["reproduce", "--job", &job["id"].to_string(), "--server", &s.base]).output().unwrap();
    let v: Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
    assert_eq!(v["identical"], true, "{v} {}", String::from_utf8_lossy(&out.stderr));
}
