//! `bench chaos`: a sweep of real, short collisions run by several worker processes
//! while workers are killed (`kill -9`), the coordinator is restarted (killed or sent
//! SIGTERM) and kept away longer than the lease; then the same sweep on a fresh
//! coordinator without chaos. Asserts 0 lost, 0 duplicated successes, and every cell's
//! γ, γ₂ and outcome equal to the clean run's (issue 13).

use anyhow::{bail, ensure, Context, Result};
use bouncemap::harness::Proc;
use serde_json::{json, Value};
use std::path::Path;
use std::time::{Duration, Instant};

/// `bench chaos`'s settings (the command line's, as they are).
#[derive(clap::Args, Debug, Clone)]
pub struct ChaosArgs {
    #[arg(long, default_value_t = 12)]
    pub phis: usize,
    #[arg(long, default_value_t = 28)]
    pub velocities: usize,
    #[arg(long, default_value_t = 3)]
    pub orientations: u32,
    #[arg(long, default_value_t = 3)]
    pub workers: usize,
    #[arg(long, default_value_t = 10)]
    pub worker_kills: usize,
    /// Coordinator restarts (the first by SIGTERM, the others by kill -9).
    #[arg(long, default_value_t = 3)]
    pub restarts: usize,
    /// Outages longer than the lease (the coordinator killed and kept away 2 leases).
    #[arg(long, default_value_t = 1)]
    pub outages: usize,
    #[arg(long, default_value_t = 3.0)]
    pub lease_s: f64,
    /// Seconds between events.
    #[arg(long, default_value_t = 3.0)]
    pub every_s: f64,
    /// Simulated time of each collision (µs).
    #[arg(long, default_value_t = 1.0)]
    pub max_time_us: f64,
}

/// The coordinator on this port (restarts take the same one), its log one file per start.
fn serve(dir: &Path, port: u16, lease_s: f64, k: usize) -> Result<Proc> {
    let exe = bouncemap::harness::bouncemap_beside_me()?;
    let lease = lease_s.to_string();
    let cmd = bouncemap::harness::serve_command(
        &exe,
        &format!("127.0.0.1:{port}"),
        &dir.join("data"),
        &["--lease-s", &lease],
    );
    Ok(bouncemap::harness::start_server(cmd, &dir.join(format!("serve-{k}.log")))?.proc)
}

fn work(dir: &Path, base: &str, name: &str) -> Result<Proc> {
    let exe = bouncemap::harness::bouncemap_beside_me()?;
    let log = dir.join(format!("{name}.log"));
    bouncemap::harness::start_worker(&exe, base, &dir.join(name), name, &["--checkpoint-every-s", "100000"], &log)
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

fn http() -> Result<reqwest::blocking::Client> {
    Ok(reqwest::blocking::Client::builder().timeout(Duration::from_secs(60)).build()?)
}

fn get(base: &str, path: &str) -> Result<Value> {
    let r = http()?.get(format!("{base}{path}")).send()?;
    ensure!(r.status().is_success(), "GET {path}: {}", r.status());
    Ok(r.json()?)
}

fn spec(a: &ChaosArgs) -> Value {
    json!({
        "name": "chaos",
        "aggregate": {"kind": "cpe", "diameter_um": 6},
        "filling_factors": {"from": 0.25, "to": 0.42, "count": a.phis},
        "velocities_m_s": {"from": 0.5, "to": 5.0, "count": a.velocities, "spacing": "log"},
        "orientations": a.orientations,
        "max_time_s": a.max_time_us * 1e-6,
        // The grid's collisions only, each compared with the clean run's: stability
        // probes (issue 38) would add re-runs of the boundary cells, tested apart.
        "stability_probe": false
    })
}

fn submit(base: &str, spec: &Value) -> Result<i64> {
    let r = http()?.post(format!("{base}/api/v1/sweeps")).json(spec).send()?;
    ensure!(r.status().as_u16() == 201, "submit: {}", r.text()?);
    r.json::<Value>()?["id"].as_i64().context("sweep id")
}

/// (φ, v, orientation) index → (γ, γ₂, outcome) as JSON text (the bits as stored).
type Cells = std::collections::BTreeMap<(i64, i64, i64), (String, String, String)>;

fn cells(base: &str, id: i64) -> Result<Cells> {
    let map = get(base, &format!("/api/v1/sweeps/{id}/map"))?;
    let mut out = std::collections::BTreeMap::new();
    for c in map["cells"].as_array().context("cells")? {
        let k = (
            c["phi_index"].as_i64().unwrap(),
            c["v_index"].as_i64().unwrap(),
            c["orientation_index"].as_i64().unwrap(),
        );
        out.insert(k, (c["gamma"].to_string(), c["gamma2"].to_string(), c["outcome"].to_string()));
    }
    Ok(out)
}

fn wait_finished(base: &str, id: i64, timeout: Duration) -> Result<Value> {
    let t0 = Instant::now();
    loop {
        if let Ok(v) = get(base, &format!("/api/v1/sweeps/{id}")) {
            if v["finished"] == true {
                return Ok(v);
            }
        }
        ensure!(t0.elapsed() < timeout, "sweep {id} not finished after {timeout:?}");
        std::thread::sleep(Duration::from_millis(250));
    }
}

pub fn run(a: ChaosArgs) -> Result<Value> {
    ensure!(a.phis >= 1 && a.velocities >= 1 && a.orientations >= 1, "--phis, --velocities, --orientations >= 1");
    ensure!(a.workers >= 1 && a.workers <= 64, "--workers must lie in [1, 64]");
    ensure!(a.lease_s >= 1.0, "--lease-s must be >= 1");
    let dir = std::env::temp_dir().join(format!("bouncemap-chaos-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (chaos_dir, clean_dir) = (dir.join("chaos"), dir.join("clean"));
    std::fs::create_dir_all(&chaos_dir)?;
    std::fs::create_dir_all(&clean_dir)?;
    let spec = spec(&a);
    let n = a.phis * a.velocities * a.orientations as usize;

    // The chaos run.
    let port = free_port()?;
    let base = format!("http://127.0.0.1:{port}");
    let mut starts = 0;
    let mut coord = serve(&chaos_dir, port, a.lease_s, starts)?;
    let id = submit(&base, &spec)?;
    let t0 = Instant::now();
    let mut workers: Vec<Proc> =
        (0..a.workers).map(|k| work(&chaos_dir, &base, &format!("w{k}"))).collect::<Result<_>>()?;
    // The events, spread out: kills first interleaved with restarts and outages.
    let mut events = Vec::new();
    for k in 0..a.worker_kills.max(a.restarts + a.outages) {
        if k < a.worker_kills {
            events.push("kill-worker");
        }
        if k < a.restarts {
            events.push(if k == 0 { "term-coordinator" } else { "kill-coordinator" });
        }
        if k < a.outages {
            events.push("outage");
        }
    }
    let mut log = Vec::new();
    let mut seed = 0x853c_49e6_748f_ea9bu64;
    for ev in &events {
        std::thread::sleep(Duration::from_secs_f64(a.every_s));
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        let t = t0.elapsed().as_secs_f64();
        // Did the event hit a running sweep? (It means little otherwise.)
        let running = get(&base, &format!("/api/v1/sweeps/{id}")).map(|v| v["finished"] != true).unwrap_or(true);
        if !running {
            eprintln!(
                "note: the sweep finished before the event {ev} at {t:.1} s; use more collisions or --every-s smaller"
            );
        }
        match *ev {
            "kill-worker" => {
                let k = (seed % a.workers as u64) as usize;
                workers[k].kill9();
                std::thread::sleep(Duration::from_millis(500));
                workers[k] = work(&chaos_dir, &base, &format!("w{k}"))?;
                log.push(json!({"t_s": t, "event": "kill -9 worker", "worker": k, "during_sweep": running}));
            }
            "term-coordinator" | "kill-coordinator" => {
                if *ev == "term-coordinator" {
                    coord.stop(Duration::from_secs(20))
                } else {
                    coord.kill9()
                }
                std::thread::sleep(Duration::from_millis(500));
                starts += 1;
                coord = serve(&chaos_dir, port, a.lease_s, starts)?;
                let what = if *ev == "term-coordinator" { "SIGTERM coordinator" } else { "kill -9 coordinator" };
                log.push(json!({"t_s": t, "event": what, "during_sweep": running}));
            }
            _ => {
                coord.kill9();
                let away = 2.0 * a.lease_s + 1.0;
                std::thread::sleep(Duration::from_secs_f64(away));
                starts += 1;
                coord = serve(&chaos_dir, port, a.lease_s, starts)?;
                log.push(json!({"t_s": t, "event": "coordinator away longer than the lease", "away_s": away, "during_sweep": running}));
            }
        }
    }
    let status = wait_finished(&base, id, Duration::from_secs(3600))?;
    let chaos_s = t0.elapsed().as_secs_f64();
    let during = log.iter().filter(|e| e["during_sweep"] == true).count();
    let chaotic = cells(&base, id)?;
    // Lost, duplicated, and how attempts ended.
    let mut lost = 0;
    let mut duplicated = 0;
    let mut outcomes: std::collections::BTreeMap<String, u64> = Default::default();
    let map = get(&base, &format!("/api/v1/sweeps/{id}/map"))?;
    for c in map["cells"].as_array().context("cells")? {
        if c["state"] != "succeeded" {
            lost += 1;
        }
        let job = get(&base, &format!("/api/v1/jobs/{}", c["job_id"]))?;
        let hist = job["attempt_history"].as_array().cloned().unwrap_or_default();
        let wins = hist.iter().filter(|a| a["outcome"] == "succeeded").count();
        if wins > 1 {
            duplicated += 1;
        }
        for a in &hist {
            *outcomes.entry(a["outcome"].as_str().unwrap_or("open").to_string()).or_default() += 1;
        }
    }
    drop(workers);
    drop(coord);

    // The clean run.
    let port = free_port()?;
    let cbase = format!("http://127.0.0.1:{port}");
    let _c = serve(&clean_dir, port, a.lease_s, 0)?;
    let cid = submit(&cbase, &spec)?;
    let t1 = Instant::now();
    let _w: Vec<Proc> = (0..a.workers).map(|k| work(&clean_dir, &cbase, &format!("w{k}"))).collect::<Result<_>>()?;
    wait_finished(&cbase, cid, Duration::from_secs(3600))?;
    let clean_s = t1.elapsed().as_secs_f64();
    let clean = cells(&cbase, cid)?;
    let mismatched: Vec<String> = clean
        .iter()
        .filter(|(k, v)| chaotic.get(*k) != Some(*v))
        .map(|(k, v)| format!("{k:?}: clean {v:?}, chaos {:?}", chaotic.get(k)))
        .collect();
    let out = json!({
        "collisions": n, "workers": a.workers, "lease_s": a.lease_s,
        "events": log, "events_during_the_sweep": during, "coordinator_starts": starts + 1,
        "chaos_run_s": chaos_s, "clean_run_s": clean_s,
        "lost": lost, "duplicated_successes": duplicated,
        "cells_differing_from_clean_run": mismatched.len(),
        "first_differences": mismatched.iter().take(5).collect::<Vec<_>>(),
        "attempt_outcomes": outcomes,
        "collisions_done": status["collisions_done"],
    });
    if lost != 0 || duplicated != 0 || !mismatched.is_empty() || clean.len() != n {
        bail!("chaos: {}", serde_json::to_string_pretty(&out)?);
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(out)
}
