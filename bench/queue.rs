//! `bench queue`: the coordinator under load from simulated workers.

use anyhow::{ensure, Context, Result};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

pub fn run(workers: usize, jobs: usize) -> Result<()> {
    ensure!((1..=4096).contains(&workers), "--workers must lie in [1, 4096], got {workers}");
    ensure!((1..=10_000_000).contains(&jobs), "--jobs must lie in [1, 1e7], got {jobs}");
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    rt.block_on(async move {
        let dir = std::env::temp_dir().join(format!("bouncemap-queue-bench-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = server::Config { bind: "127.0.0.1:0".parse().unwrap(), data_dir: dir.clone(), ..Default::default() };
        let state = server::AppState::open(cfg).await?;
        let t_insert = Instant::now();
        state.insert_noop_jobs(jobs).await?;
        let insert_s = t_insert.elapsed().as_secs_f64();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let app = server::router(state.clone());
        tokio::spawn(async move { axum::serve(listener, app).await });
        let base = format!("http://{addr}");
        let latencies = Arc::new(Mutex::new(Vec::with_capacity(jobs)));
        let done = Arc::new(AtomicU64::new(0));
        let t0 = Instant::now();
        let mut tasks = Vec::new();
        for k in 0..workers {
            let client = worker::Client::new(&base, None)?;
            let (latencies, done) = (latencies.clone(), done.clone());
            tasks.push(tokio::spawn(async move {
                let req = wire::ClaimRequest {
                    worker: format!("sim{k}"),
                    capabilities: wire::Capabilities {
                        backends: vec![wire::Backend::Cpu],
                        precisions: vec![wire::Precision::F64],
                    },
                    wait_s: 0.0,
                    slurm: None,
                };
                let mut mine = Vec::new();
                loop {
                    let t = Instant::now();
                    let Some(c) = client.claim(&req).await.map_err(|e| anyhow::anyhow!("{e}"))? else { break };
                    mine.push(t.elapsed().as_secs_f64());
                    let complete = wire::Complete { token: c.lease_token, result: wire::JobResult::Noop };
                    client
                        .complete(c.job_id, &complete)
                        .await
                        .map_err(|e| anyhow::anyhow!("{e}"))?
                        .map_err(|a| anyhow::anyhow!("job {}: unknown answer {a}", c.job_id))?;
                    done.fetch_add(1, Ordering::Relaxed);
                }
                latencies.lock().unwrap().extend(mine);
                anyhow::Ok(())
            }));
        }
        for t in tasks {
            t.await.context("simulated worker")??;
        }
        let wall = t0.elapsed().as_secs_f64();
        let counts = state.state_counts().await?;
        let dup = state.max_successes_per_job().await?;
        let mut lat = latencies.lock().unwrap().clone();
        lat.sort_by(|a, b| a.total_cmp(b));
        let q = |p: f64| lat[((lat.len() as f64 - 1.0) * p).round() as usize] * 1e3;
        let n = done.load(Ordering::Relaxed);
        let out = serde_json::json!({
            "workers": workers,
            "jobs": jobs,
            "completed": n,
            "succeeded_in_db": counts.succeeded,
            "max_successes_per_job": dup,
            "wall_s": wall,
            "jobs_per_s": n as f64 / wall,
            "claim_latency_ms": {"p50": q(0.5), "p90": q(0.9), "p99": q(0.99), "max": q(1.0)},
            "insert_s": insert_s,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        let _ = std::fs::remove_dir_all(&dir);
        ensure!(counts.succeeded as usize == jobs && n as usize == jobs, "lost jobs: {n} completed of {jobs}");
        ensure!(dup == 1, "a job succeeded {dup} times");
        Ok(())
    })
}
