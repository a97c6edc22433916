//! Benchmarks of the coordinator at the paper's scale (issue 13): `bench reads` (what a map
//! request costs on a 1008-cell sweep with 10⁴-row ledgers) and `bench fuzz` (random
//! inputs for every boundary: sweep specs and protocol bodies on the coordinator,
//! aggregate files, scene files and checkpoints in the kernel).

use anyhow::{ensure, Context, Result};
use axum::body::Body;
use axum::http::Request;
use http_body_util::BodyExt;
use serde_json::{json, Value};
use std::time::Instant;
use tower::ServiceExt;

async fn call(app: &axum::Router, method: &str, path: &str, body: Vec<u8>) -> Result<(u16, Vec<u8>)> {
    let req = Request::builder()
        .method(method)
        .uri(path)
        .header("host", "127.0.0.1")
        .header("content-type", "application/json")
        .body(Body::from(body))?;
    let resp = app.clone().oneshot(req).await?;
    let code = resp.status().as_u16();
    Ok((code, resp.into_body().collect().await?.to_bytes().to_vec()))
}

fn temp_dir(what: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("bouncemap-{what}-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A small valid aggregate file (the reads never look inside it).
fn aggregate_bytes(seed: u64) -> Vec<u8> {
    let recipe: wire::Recipe = format!("cpe:d=5,phi=0.3,seed={seed}").parse().expect("a recipe");
    kernel::aggregate::format::to_bytes(&kernel::aggregate::recipe::Build::build(&recipe).expect("a tiny CPE"))
}

fn sha(b: &[u8]) -> String {
    use sha2::Digest;
    format!("{:x}", sha2::Sha256::digest(b))
}

/// `bench reads`: the paper's 12 φ × 28 v × 3 orientations, every collision finished
/// with a `rows`-row ledger; then the map, its SVG, the status and the CSV, timed.
pub fn reads(rows: usize, repeat: usize) -> Result<()> {
    ensure!((2..=1_000_000).contains(&rows), "--rows must lie in [2, 1e6], got {rows}");
    ensure!((1..=1000).contains(&repeat), "--repeat must lie in [1, 1000], got {repeat}");
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    rt.block_on(async move {
        let dir = temp_dir("reads");
        let state = server::AppState::open(server::Config { data_dir: dir.clone(), ..Default::default() }).await?;
        let app = server::router(state.clone());
        let spec = json!({"name": "reads", "aggregate": {"kind": "cpe", "diameter_um": 30},
            "filling_factors": {"from": 0.35, "to": 0.62, "count": 12},
            "velocities_m_s": {"from": 0.05, "to": 20, "count": 28, "spacing": "log"}, "orientations": 3});
        let (code, body) = call(&app, "POST", "/api/v1/sweeps", spec.to_string().into_bytes()).await?;
        ensure!(code == 201, "submit: {}", String::from_utf8_lossy(&body));
        let sweep = serde_json::from_slice::<Value>(&body)?["id"].as_i64().context("id")?;
        // One ledger of `rows` rows as the kernel writes them, uploaded once (content-addressed).
        let row = |k: usize| {
            json!({"step": k * 100, "time_s": k as f64 * 3e-8, "e_kin": 1e-15, "e_rot": 1e-17, "u_normal": 1e-17,
                   "u_roll": 0.0, "u_slide": 0.0, "u_twist": 0.0, "diss_damping": 1e-18, "diss_contact": 0.0,
                   "diss_rolling": 0.0, "diss_sliding": 0.0, "diss_twisting": 0.0, "diss_viscous": 0.0, "diss_wall": 0.0,
                   "e_total": 1.1e-15, "contacts": 17000, "energy_error_rel": 1e-10})
        };
        let ledger: Vec<Value> = (0..rows).map(row).collect();
        let inline_bytes = serde_json::to_vec(&ledger)?.len();
        let gz = wire::ledger::encode(&ledger);
        let lh = sha(&gz);
        let gz_len = gz.len();
        ensure!(call(&app, "PUT", &format!("/api/v1/artifacts/{lh}?kind=ledger"), gz).await?.0 == 201);
        let claim = json!({"worker": "bench", "capabilities": {"backends": ["cpu"], "precisions": ["f64"]}, "wait_s": 0})
            .to_string()
            .into_bytes();
        let t_fill = Instant::now();
        let mut n = 0;
        loop {
            let (code, body) = call(&app, "POST", "/api/v1/claim", claim.clone()).await?;
            if code == 204 {
                break;
            }
            let c: Value = serde_json::from_slice(&body)?;
            let result = if c["spec"]["kind"] == "aggregate" {
                let bytes = aggregate_bytes(n);
                let h = sha(&bytes);
                call(&app, "PUT", &format!("/api/v1/artifacts/{h}"), bytes).await?;
                json!({"kind": "aggregate", "artifact": h, "summary": {}})
            } else {
                json!({"kind": "collision", "gamma": 0.5 + (n % 7) as f64 * 0.05, "gamma2": 0.5, "outcome": "bouncing",
                    "fragments": 2, "restitution": 0.3, "coordination_number_before": 2.0,
                    "coordination_number_after": 2.1, "stop_reason": "separated", "steps": rows as u64 * 100,
                    "simulated_time_s": rows as f64 * 3e-8, "wall_time_s": 300.0, "monomers": 17000,
                    "impact_energy_j": 1e-13, "energy_error_rel": 1e-9, "resumed_from_step": null,
                    "ledger_artifact": lh, "ledger_rows": rows, "provenance": wire::Provenance::synthetic(3e-10)})
            };
            let done = json!({"token": c["lease_token"], "result": result}).to_string().into_bytes();
            let (code, body) = call(&app, "POST", &format!("/api/v1/jobs/{}/complete", c["job_id"]), done).await?;
            ensure!(code == 200, "complete: {}", String::from_utf8_lossy(&body));
            n += 1;
        }
        let fill_s = t_fill.elapsed().as_secs_f64();
        let mut table = Vec::new();
        for path in [
            format!("/api/v1/sweeps/{sweep}/map"),
            format!("/api/v1/sweeps/{sweep}/map.svg?interactive=1"),
            format!("/api/v1/sweeps/{sweep}"),
            format!("/api/v1/sweeps/{sweep}/results.csv"),
        ] {
            let mut times = Vec::new();
            let mut bytes = 0;
            for _ in 0..repeat {
                let t = Instant::now();
                let (code, body) = call(&app, "GET", &path, Vec::new()).await?;
                times.push(t.elapsed().as_secs_f64() * 1e3);
                ensure!(code == 200, "{path}: {code}");
                bytes = body.len();
            }
            times.sort_by(f64::total_cmp);
            table.push(json!({"request": path, "bytes": bytes, "ms_median": times[times.len() / 2], "ms_min": times[0]}));
        }
        // What a stored result weighs now (scalars and provenance; the ledger is apart).
        let map: Value = serde_json::from_slice(&call(&app, "GET", &format!("/api/v1/sweeps/{sweep}/map"), vec![]).await?.1)?;
        let job = map["cells"][0]["job_id"].as_i64().context("a cell")?;
        let detail: Value = serde_json::from_slice(&call(&app, "GET", &format!("/api/v1/jobs/{job}"), vec![]).await?.1)?;
        let stored = detail["result"].to_string().len();
        let out = json!({
            "cells": 1008, "ledger_rows_per_cell": rows,
            "ledger_bytes_inline_json": inline_bytes, "ledger_bytes_artifact_gz": gz_len,
            "result_bytes_stored_mean": stored,
            "jobs_completed": n, "fill_s": fill_s, "requests": table,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        let _ = std::fs::remove_dir_all(&dir);
        Ok(())
    })
}

use server::fuzz::Rng;

/// Mutations of a byte string (flips, cuts, insertions, digit changes), seeded.
fn mutate(r: &mut Rng, b: &mut Vec<u8>) {
    for _ in 0..1 + r.next_u64() % 4 {
        if b.is_empty() {
            b.push(r.next_u64() as u8);
            continue;
        }
        let k = (r.next_u64() % b.len() as u64) as usize;
        match r.next_u64() % 4 {
            0 => b[k] = r.next_u64() as u8,
            1 => b.truncate(k),
            2 => b.insert(k, r.next_u64() as u8),
            // a digit or a sign where there was one: numbers change, JSON stays JSON
            _ => {
                if b[k].is_ascii_digit() {
                    b[k] = b"0123456789-e"[(r.next_u64() % 12) as usize];
                }
            }
        }
    }
}

#[derive(Default, serde::Serialize)]
struct Tally {
    cases: u64,
    accepted: u64,
    refused: u64,
    panics: u64,
}

fn tally(t: &mut Tally, r: std::thread::Result<bool>) {
    t.cases += 1;
    match r {
        Ok(true) => t.accepted += 1,
        Ok(false) => t.refused += 1,
        Err(_) => t.panics += 1,
    }
}

/// `bench fuzz`: `cases` generated inputs for each boundary. Asserts 0 panics, 0
/// server errors and an unchanged database after every refusal (an abort ends the run).
pub fn fuzz(cases: u64, seed: u64) -> Result<()> {
    ensure!((1..=10_000_000).contains(&cases), "--cases must lie in [1, 1e7], got {cases}");
    let t0 = Instant::now();
    // Kernel boundaries, with panics caught and counted (they must be 0).
    std::panic::set_hook(Box::new(|_| {}));
    let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let agg = aggregate_bytes(1);
    let mut aggregates = Tally::default();
    for _ in 0..cases {
        let mut b = agg.clone();
        mutate(&mut rng, &mut b);
        tally(&mut aggregates, std::panic::catch_unwind(|| kernel::aggregate::format::from_bytes(&b).is_ok()));
    }
    let scene = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/small_cluster.json"))
        .context("examples/small_cluster.json")?;
    let mut scenes = Tally::default();
    for _ in 0..cases {
        let mut b = scene.clone().into_bytes();
        mutate(&mut rng, &mut b);
        tally(
            &mut scenes,
            std::panic::catch_unwind(|| {
                let Ok(text) = std::str::from_utf8(&b) else { return false };
                let Ok(s) = kernel::Scene::from_json(text) else { return false };
                let Ok(mut sim) = kernel::cpu::CpuSim::new(&s) else { return false };
                // A few steps of whatever was accepted (the cost bounds hold the rest).
                sim.run(20, 10, |_| {}).is_ok()
            }),
        );
    }
    // Checkpoints: a real one of a small collision, mutated, resumed.
    let (a, b) = (
        kernel::aggregate::format::from_bytes(&aggregate_bytes(1))?,
        kernel::aggregate::format::from_bytes(&aggregate_bytes(2))?,
    );
    let cspec = kernel::collision::CollisionSpec {
        velocity_m_s: 1.0,
        impact_parameter: 0.0,
        orientation: "aligned".parse().map_err(|e| anyhow::anyhow!("{e}"))?,
        seed: 1,
        gap_r: kernel::collision::DEFAULT_GAP_R,
    };
    let prep = kernel::collision::prepare(&a, &b, &cspec)?;
    let rule = kernel::collision::StopRule::with_max_time(3e-7);
    let th = kernel::collision::Thresholds::default();
    let mut runner = kernel::collision::CollisionRunner::start(
        &kernel::Backend::Cpu,
        &prep,
        &kernel::collision::RunSettings::new(&rule, &th, 100),
    )?;
    runner.advance(200)?;
    let ck = serde_json::to_vec(&runner.checkpoint()?)?;
    let mut checkpoints = Tally::default();
    for _ in 0..cases {
        let mut b = ck.clone();
        mutate(&mut rng, &mut b);
        tally(
            &mut checkpoints,
            std::panic::catch_unwind(|| {
                let Ok(cp) = serde_json::from_slice::<kernel::collision::Checkpoint>(&b) else { return false };
                let Ok(mut r) = kernel::collision::CollisionRunner::resume(
                    &kernel::Backend::Cpu,
                    &prep,
                    &kernel::collision::RunSettings::new(&rule, &th, 100),
                    cp,
                ) else {
                    return false;
                };
                r.advance(20).is_ok()
            }),
        );
    }
    let _ = std::panic::take_hook();
    // The coordinator: sweep specs and every protocol body (9 routes, cases each).
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let protocol = rt.block_on(async move {
        let dir = temp_dir("fuzz");
        let state = server::AppState::open(server::Config { data_dir: dir.clone(), ..Default::default() }).await?;
        let app = server::router(state.clone());
        // A leased collision to aim the protocol bodies at.
        let spec = json!({"name": "f", "aggregate": {"kind": "cpe", "diameter_um": 6},
            "filling_factors": [0.3], "velocities_m_s": [0.5], "orientation": "aligned"});
        ensure!(call(&app, "POST", "/api/v1/sweeps", spec.to_string().into_bytes()).await?.0 == 201);
        let claim = json!({"worker": "f", "capabilities": {"backends": ["cpu"], "precisions": ["f64"]}, "wait_s": 0})
            .to_string()
            .into_bytes();
        let mut leased = None;
        for k in 0..3 {
            let (_, body) = call(&app, "POST", "/api/v1/claim", claim.clone()).await?;
            let c: Value = serde_json::from_slice(&body)?;
            if c["spec"]["kind"] == "collision" {
                leased = Some(c);
                break;
            }
            let bytes = aggregate_bytes(k);
            let h = sha(&bytes);
            call(&app, "PUT", &format!("/api/v1/artifacts/{h}"), bytes).await?;
            let done =
                json!({"token": c["lease_token"], "result": {"kind": "aggregate", "artifact": h, "summary": {}}});
            call(&app, "POST", &format!("/api/v1/jobs/{}/complete", c["job_id"]), done.to_string().into_bytes())
                .await?;
        }
        let c = leased.context("no collision to lease")?;
        let stats = server::fuzz::run(
            &state,
            &app,
            c["job_id"].as_i64().unwrap(),
            c["lease_token"].as_str().unwrap(),
            cases * 9,
            seed,
        )
        .await;
        let _ = std::fs::remove_dir_all(&dir);
        anyhow::Ok(stats)
    })?;
    let out = json!({
        "cases_per_boundary": cases, "seed": seed,
        "aggregate_files": aggregates, "scene_files": scenes, "checkpoints_kernel": checkpoints,
        "coordinator": protocol, "wall_s": t0.elapsed().as_secs_f64(),
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    let panics = aggregates.panics + scenes.panics + checkpoints.panics;
    ensure!(panics == 0, "{panics} panics");
    ensure!(protocol.server_errors == 0, "{} server errors", protocol.server_errors);
    ensure!(protocol.changed_on_refusal == 0, "{} refusals changed the database", protocol.changed_on_refusal);
    Ok(())
}
