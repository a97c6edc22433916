//! The bouncemap worker daemon (DESIGN.md, "The worker"): one runner per selected
//! adapter claims a job it can start, runs the kernel on a blocking thread, sends
//! heartbeats from its own task, uploads checkpoints, and reports. A finished result is
//! written to the outbox on disk before it is sent and removed only once the
//! coordinator has answered, so a result survives the coordinator being away and the
//! worker being restarted. On SIGTERM a runner stops claiming, checkpoints its job and
//! hands it back.

mod client;
mod exec;

pub use client::Client;
pub use exec::{execute, Control, Inputs, Outcome};

use anyhow::{Context, Result};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use wire::{Capabilities, Claim, ClaimRequest, JobSpec};

#[derive(Clone, Debug)]
pub struct Config {
    /// The coordinator's base URL, e.g. `http://127.0.0.1:8470`.
    pub server: String,
    pub token: Option<String>,
    /// This worker's name in attempt records (default host:pid).
    pub name: String,
    /// CPU runners (each one job at a time).
    pub cpu_runners: usize,
    /// GPU adapters to run on, one runner each (index, PCI bus or name part, as
    /// `bouncemap gpus` lists them).
    pub gpu_adapters: Vec<String>,
    /// Threads per CPU runner (default: all cores split between the runners).
    pub threads: Option<usize>,
    pub work_dir: PathBuf,
    /// Upload a checkpoint this often while a collision runs.
    pub checkpoint_every_s: f64,
    /// Long-poll wait per claim.
    pub wait_s: f64,
    /// Stop once no job was available for this long (None: run until signalled).
    pub exit_when_idle_s: Option<f64>,
}

impl Config {
    pub fn new(server: &str) -> Config {
        Config {
            server: server.trim_end_matches('/').to_string(),
            token: None,
            name: default_name(),
            cpu_runners: 1,
            gpu_adapters: Vec::new(),
            threads: None,
            work_dir: PathBuf::from("bouncemap-worker"),
            checkpoint_every_s: 600.0,
            wait_s: 20.0,
            exit_when_idle_s: None,
        }
    }
}

pub fn default_name() -> String {
    let host = std::fs::read_to_string("/etc/hostname").map(|s| s.trim().to_string()).unwrap_or_else(|_| "host".into());
    format!("{host}:{}", std::process::id())
}

/// Run the worker until `shutdown` completes (the binary passes SIGTERM/Ctrl-C), or
/// until idle if configured.
pub async fn run(cfg: Config, shutdown: impl std::future::Future<Output = ()> + Send + 'static) -> Result<()> {
    for sub in ["outbox", "artifacts"] {
        let p = cfg.work_dir.join(sub);
        std::fs::create_dir_all(&p).with_context(|| format!("work dir {}", p.display()))?;
    }
    let client = Client::new(&cfg.server, cfg.token.clone())?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        tokio::spawn(async move {
            shutdown.await;
            tracing::info!("signal: finishing up (checkpoint and hand back running jobs)");
            stop.store(true, Ordering::SeqCst);
        });
    }
    // Results from an earlier life of this worker go out first.
    flush_outbox(&client, &cfg, &stop).await;
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let runners = cfg.cpu_runners;
    anyhow::ensure!(runners > 0 || !cfg.gpu_adapters.is_empty(), "no runners: give CPU runners or GPU adapters");
    let threads = cfg.threads.unwrap_or((cores / runners.max(1)).max(1));
    let mut tasks = Vec::new();
    for k in 0..runners {
        let (client, cfg, stop) = (client.clone(), cfg.clone(), stop.clone());
        let pool = Arc::new(
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(move |i| format!("cpu{k}-{i}"))
                .build()
                .context("thread pool")?,
        );
        let name = format!("{}/cpu{k}", cfg.name);
        tasks.push(tokio::spawn(async move { runner(name, client, cfg, stop, Engine::Cpu(pool)).await }));
    }
    for sel in &cfg.gpu_adapters {
        let gpu = kernel::gpu::Gpu::open(Some(sel)).with_context(|| format!("GPU adapter {sel:?}"))?;
        tracing::info!("GPU runner on adapter {}: {} ({:?})", gpu.info().index, gpu.info().name, gpu.info().precisions);
        let name = format!("{}/gpu{}", cfg.name, gpu.info().index);
        let (client, cfg, stop) = (client.clone(), cfg.clone(), stop.clone());
        tasks.push(tokio::spawn(async move { runner(name, client, cfg, stop, Engine::Gpu(gpu)).await }));
    }
    for t in tasks {
        t.await.context("runner task")??;
    }
    Ok(())
}

/// What a runner computes on: a CPU thread pool or one GPU adapter.
#[derive(Clone)]
enum Engine {
    Cpu(Arc<rayon::ThreadPool>),
    Gpu(kernel::gpu::Gpu),
}

impl Engine {
    fn capabilities(&self) -> Capabilities {
        match self {
            Engine::Cpu(_) => Capabilities { backends: vec!["cpu".into()], precisions: vec!["f64".into()] },
            Engine::Gpu(g) => Capabilities {
                backends: vec!["gpu".into()],
                precisions: g.info().precisions.iter().map(|p| p.name().to_string()).collect(),
            },
        }
    }
}

/// Retry delays for an unreachable coordinator: 0.5 s doubling to 30 s.
pub fn backoff(attempt: u32) -> Duration {
    Duration::from_secs_f64((0.5 * 2f64.powi(attempt.min(6) as i32)).min(30.0))
}

async fn runner(name: String, client: Client, cfg: Config, stop: Arc<AtomicBool>, engine: Engine) -> Result<()> {
    let req = ClaimRequest { worker: name.clone(), capabilities: engine.capabilities(), wait_s: cfg.wait_s };
    let mut failures = 0u32;
    let mut idle_since = std::time::Instant::now();
    while !stop.load(Ordering::SeqCst) {
        let claim = tokio::select! {
            c = client.claim(&req) => c,
            _ = wait_for(&stop) => break,
        };
        match claim {
            Ok(Some(c)) => {
                failures = 0;
                tracing::info!("{name}: job {} attempt {} ({})", c.job_id, c.attempt, kind(&c.spec));
                run_job(&client, &cfg, &name, c, &stop, engine.clone()).await;
                idle_since = std::time::Instant::now();
            }
            Ok(None) => {
                failures = 0;
                if cfg.exit_when_idle_s.is_some_and(|s| idle_since.elapsed().as_secs_f64() >= s) {
                    tracing::info!("{name}: idle, exiting");
                    break;
                }
            }
            Err(e) => {
                let d = backoff(failures);
                failures += 1;
                tracing::warn!("{name}: claim failed ({e:#}); retrying in {:.1} s", d.as_secs_f64());
                tokio::select! { _ = tokio::time::sleep(d) => {}, _ = wait_for(&stop) => break }
            }
        }
    }
    Ok(())
}

async fn wait_for(flag: &AtomicBool) {
    while !flag.load(Ordering::SeqCst) {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn kind(s: &JobSpec) -> &'static str {
    match s {
        JobSpec::Aggregate { .. } => "aggregate",
        JobSpec::Collision(_) => "collision",
        JobSpec::Noop => "noop",
    }
}

/// Fetch the job's inputs (aggregates by hash, cached on disk; the checkpoint).
async fn inputs(client: &Client, cfg: &Config, c: &Claim) -> Result<Inputs> {
    let mut inputs = Inputs::default();
    if let JobSpec::Collision(job) = &c.spec {
        for r in [&job.projectile, &job.target] {
            let path = cfg.work_dir.join("artifacts").join(&r.hash);
            let bytes = match std::fs::read(&path) {
                Ok(b) if client::sha256_hex(&b) == r.hash => b,
                _ => {
                    let b = client.get_artifact(&r.hash).await?;
                    let tmp = path.with_extension("tmp");
                    std::fs::write(&tmp, &b).and_then(|_| std::fs::rename(&tmp, &path)).ok();
                    b
                }
            };
            inputs.aggregates.push(bytes);
        }
        if c.has_checkpoint {
            inputs.checkpoint = client.get_checkpoint(c.job_id).await?;
        }
    }
    Ok(inputs)
}

async fn run_job(client: &Client, cfg: &Config, name: &str, c: Claim, stop: &Arc<AtomicBool>, engine: Engine) {
    let inputs = match inputs(client, cfg, &c).await {
        Ok(i) => i,
        Err(e) => {
            report_fail(client, &c, &format!("fetching inputs: {e:#}"), false).await;
            return;
        }
    };
    let (ck_tx, mut ck_rx) = tokio::sync::mpsc::unbounded_channel::<(u64, Vec<u8>)>();
    let ctl = Arc::new(Control::new(stop.clone(), Duration::from_secs_f64(cfg.checkpoint_every_s.max(0.01)), ck_tx));
    let lost = Arc::new(AtomicBool::new(false));
    // Heartbeats, from their own task.
    let hb = {
        let (client, ctl, lost, token, id) =
            (client.clone(), ctl.clone(), lost.clone(), c.lease_token.clone(), c.job_id);
        let every = Duration::from_secs_f64(c.heartbeat_every_s);
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(every).await;
                let progress = ctl.progress();
                match client.heartbeat(id, &token, progress).await {
                    Ok(reply) if reply.cancel => {
                        tracing::info!("job {id}: cancelled by the coordinator");
                        ctl.cancel.store(true, Ordering::SeqCst);
                    }
                    Ok(_) => {}
                    Err(client::Error::Conflict(m)) => {
                        tracing::warn!("job {id}: lease lost ({m}); abandoning it");
                        lost.store(true, Ordering::SeqCst);
                        ctl.cancel.store(true, Ordering::SeqCst);
                        return;
                    }
                    Err(e) => tracing::warn!("job {id}: heartbeat failed ({e}); will retry"),
                }
            }
        })
    };
    // Checkpoints, uploaded as they come.
    let up = {
        let (client, token, id) = (client.clone(), c.lease_token.clone(), c.job_id);
        tokio::spawn(async move {
            while let Some((step, bytes)) = ck_rx.recv().await {
                match client.put_checkpoint(id, &token, step, bytes).await {
                    Ok(()) => tracing::info!("job {id}: checkpoint at step {step} uploaded"),
                    Err(e) => tracing::warn!("job {id}: checkpoint upload failed: {e}"),
                }
            }
        })
    };
    let spec = c.spec.clone();
    let ctl2 = ctl.clone();
    let worker_name = name.to_string();
    let outcome = tokio::task::spawn_blocking(move || match engine {
        Engine::Cpu(pool) => pool.install(|| execute(&spec, inputs, &ctl2, &worker_name, None)),
        Engine::Gpu(gpu) => execute(&spec, inputs, &ctl2, &worker_name, Some(&gpu)),
    })
    .await
    .unwrap_or_else(|e| Outcome::Failed(format!("the kernel thread panicked: {e}"), false));
    hb.abort();
    drop(ctl); // closes the checkpoint channel once the kernel's copy is gone
    let _ = up.await;
    if lost.load(Ordering::SeqCst) {
        return;
    }
    match outcome {
        Outcome::Done { result, artifact } => {
            if let Some(bytes) = artifact {
                let hash = client::sha256_hex(&bytes);
                if let Err(e) = retry_upload(client, &hash, bytes, stop).await {
                    report_fail(client, &c, &format!("uploading the aggregate: {e}"), false).await;
                    return;
                }
            }
            let complete = wire::Complete { token: c.lease_token.clone(), result: *result };
            let path = cfg.work_dir.join("outbox").join(format!("{}-{}.json", c.job_id, c.lease_token));
            if let Err(e) = std::fs::write(&path, serde_json::to_vec(&(c.job_id, &complete)).unwrap()) {
                tracing::warn!("job {}: outbox {}: {e}", c.job_id, path.display());
            }
            deliver(client, c.job_id, &complete, &path, stop).await;
        }
        Outcome::Interrupted { checkpoint } => {
            if let Some((step, bytes)) = checkpoint {
                if let Err(e) = client.put_checkpoint(c.job_id, &c.lease_token, step, bytes).await {
                    tracing::warn!("job {}: final checkpoint upload failed: {e}", c.job_id);
                }
            }
            match client.release(c.job_id, &c.lease_token).await {
                Ok(()) => tracing::info!("job {}: handed back", c.job_id),
                Err(e) => tracing::warn!("job {}: hand-back failed ({e}); its lease will expire", c.job_id),
            }
        }
        Outcome::Cancelled => {}
        Outcome::Failed(msg, permanent) => {
            tracing::warn!("job {} failed: {msg}", c.job_id);
            report_fail(client, &c, &msg, permanent).await;
        }
    }
}

async fn retry_upload(client: &Client, hash: &str, bytes: Vec<u8>, stop: &AtomicBool) -> Result<(), client::Error> {
    let mut k = 0;
    loop {
        match client.put_artifact(hash, bytes.clone()).await {
            Err(client::Error::Transport(e)) if !stop.load(Ordering::SeqCst) || k < 3 => {
                tracing::warn!("artifact upload: {e}; retrying");
                tokio::time::sleep(backoff(k)).await;
                k += 1;
            }
            r => return r,
        }
    }
}

async fn report_fail(client: &Client, c: &Claim, msg: &str, permanent: bool) {
    if let Err(e) = client.fail(c.job_id, &c.lease_token, msg, permanent).await {
        tracing::warn!("job {}: reporting the failure: {e}", c.job_id);
    }
}

/// Send a result until the coordinator answers (accepted, or refused for good).
async fn deliver(client: &Client, id: i64, complete: &wire::Complete, outbox: &std::path::Path, stop: &AtomicBool) {
    let mut k = 0;
    loop {
        match client.complete(id, complete).await {
            Ok(status) => {
                tracing::info!("job {id}: result {status}");
                break;
            }
            Err(client::Error::Transport(e)) | Err(client::Error::Server(e)) => {
                if stop.load(Ordering::SeqCst) && k >= 3 {
                    tracing::warn!("job {id}: coordinator unreachable; the result stays in {}", outbox.display());
                    return;
                }
                tracing::warn!("job {id}: reporting the result: {e}; retrying");
                tokio::time::sleep(backoff(k)).await;
                k += 1;
            }
            Err(client::Error::Refused(401, m)) => {
                // A token problem is ours to fix, not the result's: keep it for later.
                tracing::error!("job {id}: not authorised ({m}); the result stays in {}", outbox.display());
                return;
            }
            Err(e) => {
                tracing::warn!("job {id}: result refused: {e}");
                break;
            }
        }
    }
    let _ = std::fs::remove_file(outbox);
}

async fn flush_outbox(client: &Client, cfg: &Config, stop: &AtomicBool) {
    let Ok(dir) = std::fs::read_dir(cfg.work_dir.join("outbox")) else { return };
    for entry in dir.flatten() {
        let path = entry.path();
        let Ok(bytes) = std::fs::read(&path) else { continue };
        match serde_json::from_slice::<(i64, wire::Complete)>(&bytes) {
            Ok((id, complete)) => {
                tracing::info!("job {id}: sending a result kept from before");
                deliver(client, id, &complete, &path, stop).await;
            }
            Err(e) => tracing::warn!("outbox {}: unreadable ({e}); left in place", path.display()),
        }
    }
}
