//! The bouncemap worker daemon (ARCHITECTURE.md, "The sweep runner"; docs/runner.md): one runner per selected
//! adapter claims a job it can start, runs the kernel on a blocking thread, sends
//! heartbeats from its own task, uploads checkpoints, and reports. A finished result is
//! written to the outbox on disk before it is sent and removed only once the
//! coordinator has answered, so a result survives the coordinator being away and the
//! worker being restarted. On SIGTERM a runner stops claiming, checkpoints its job and
//! hands it back.

mod client;
mod exec;

pub use client::{Client, Error};
pub use exec::{execute, Artifact, Control, Inputs, JobEnd, JobError};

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
    /// Upload a checkpoint this often while a collision or a static compaction runs.
    pub checkpoint_every_s: f64,
    /// Long-poll wait per claim.
    pub wait_s: f64,
    /// Stop once no job was available for this long (None: run until signalled).
    pub exit_when_idle_s: Option<f64>,
    /// The Slurm task this worker runs as (from the environment by default), sent with
    /// each claim.
    pub slurm: Option<wire::SlurmTask>,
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
            slurm: wire::SlurmTask::from_env(),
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
    // The coordinator refuses every claim of a name it cannot record: say so now, not
    // by retrying for ever (the longest runner suffix, `/gpu` and an index, counted).
    if let Some(e) = wire::worker_name_error(&format!("{}/gpu99", cfg.name)) {
        anyhow::bail!("--name {:?}: {e} (with the runner's suffix such as /gpu0)", cfg.name);
    }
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
        tasks.push(tokio::spawn(async move { runner(name, client, cfg, stop, Hardware::Cpu(pool)).await }));
    }
    for sel in &cfg.gpu_adapters {
        let gpu = kernel::gpu::Gpu::open(Some(sel)).with_context(|| format!("GPU adapter {sel:?}"))?;
        tracing::info!("GPU runner on adapter {}: {} ({:?})", gpu.info().index, gpu.info().name, gpu.info().precisions);
        let name = format!("{}/gpu{}", cfg.name, gpu.info().index);
        let (client, cfg, stop) = (client.clone(), cfg.clone(), stop.clone());
        tasks.push(tokio::spawn(async move { runner(name, client, cfg, stop, Hardware::Gpu(gpu)).await }));
    }
    for t in tasks {
        t.await.context("runner task")??;
    }
    Ok(())
}

/// What a runner computes on: a CPU thread pool or one GPU adapter.
#[derive(Clone)]
enum Hardware {
    Cpu(Arc<rayon::ThreadPool>),
    Gpu(kernel::gpu::Gpu),
}

impl Hardware {
    fn capabilities(&self) -> Capabilities {
        match self {
            Hardware::Cpu(_) => Capabilities {
                backends: vec![wire::Backend::Cpu],
                precisions: wire::Backend::Cpu.precisions().to_vec(),
            },
            Hardware::Gpu(g) => {
                Capabilities { backends: vec![wire::Backend::Gpu], precisions: g.info().precisions.clone() }
            }
        }
    }
}

/// Retry delays for an unreachable coordinator: 0.5 s doubling to 30 s.
pub fn backoff(attempt: u32) -> Duration {
    Duration::from_secs_f64((0.5 * 2f64.powi(attempt.min(6) as i32)).min(30.0))
}

async fn runner(name: String, client: Client, cfg: Config, stop: Arc<AtomicBool>, engine: Hardware) -> Result<()> {
    let req = ClaimRequest {
        worker: name.clone(),
        capabilities: engine.capabilities(),
        wait_s: cfg.wait_s,
        slurm: cfg.slurm.clone(),
    };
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
            // A claim the coordinator refuses as malformed (400: the name, the
            // capabilities) is refused the same way every time: stop, saying why.
            Err(client::Error::Refused(400, m)) => {
                anyhow::bail!("{name}: the coordinator refuses this worker's claims: {m}");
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
/// A claim's heartbeat interval, trusted only within [0.1 s, 1 h]: a negative, NaN or
/// huge value (a coordinator started with `--lease-s 1e20`, or a forged claim) made
/// `Duration::from_secs_f64` panic and stop every runner of the process.
pub fn heartbeat_interval(every_s: f64) -> Duration {
    const MIN: f64 = 0.1;
    const MAX: f64 = 3600.0;
    let s = if every_s.is_finite() { every_s.clamp(MIN, MAX) } else { MAX };
    if s != every_s {
        tracing::warn!("claim: heartbeat_every_s {every_s} is outside [{MIN}, {MAX}] s; heartbeats every {s} s");
    }
    Duration::from_secs_f64(s)
}

/// An artifact hash a claim may name: 64 lowercase hex digits (SHA-256). Anything else
/// would be a path under the work dir (`/dev/zero`, `../…`).
pub fn is_artifact_hash(h: &str) -> bool {
    h.len() == 64 && h.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

/// The most the artifact cache (`WORK_DIR/artifacts`) keeps; the least recently
/// written files go first.
pub const MAX_CACHE_BYTES: u64 = 2 << 30;

/// Remove the oldest files of `dir` until it holds at most `max_bytes`, never `keep`.
pub fn evict(dir: &std::path::Path, max_bytes: u64, keep: &str) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    let mut files: Vec<(std::time::SystemTime, u64, std::path::PathBuf)> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let m = e.metadata().ok()?;
            m.is_file().then(|| (m.modified().unwrap_or(std::time::UNIX_EPOCH), m.len(), e.path()))
        })
        .collect();
    let mut total: u64 = files.iter().map(|f| f.1).sum();
    files.sort();
    for (_, len, path) in files {
        if total <= max_bytes {
            break;
        }
        if path.file_name().is_some_and(|n| n == keep) {
            continue;
        }
        if std::fs::remove_file(&path).is_ok() {
            total -= len;
        }
    }
}

async fn inputs(client: &Client, cfg: &Config, c: &Claim) -> Result<Inputs> {
    let mut inputs = Inputs::default();
    if let JobSpec::Collision(job) = &c.spec {
        for r in [&job.projectile, &job.target] {
            if !is_artifact_hash(&r.hash) {
                anyhow::bail!(
                    "the claim names artifact {:?}, which is not a SHA-256 (64 lowercase hex digits)",
                    r.hash
                );
            }
            let path = cfg.work_dir.join("artifacts").join(&r.hash);
            let max = wire::aggfile::max_file_bytes(r.recipe.diameter_um, r.recipe.material.radius_m);
            let bytes = match std::fs::read(&path) {
                Ok(b) if client::sha256_hex(&b) == r.hash => b,
                _ => {
                    let b = client.get_artifact(&r.hash, max).await?;
                    // Cached only once it is a valid aggregate of its recipe's material,
                    // and the cache kept within its bound.
                    wire::aggfile::validate_physical_reader(&b[..], b.len() as u64, Some(&r.recipe.material))
                        .map_err(|e| anyhow::anyhow!("artifact {}: {e}", r.hash))?;
                    let tmp = path.with_extension("tmp");
                    std::fs::write(&tmp, &b).and_then(|_| std::fs::rename(&tmp, &path)).ok();
                    evict(&cfg.work_dir.join("artifacts"), MAX_CACHE_BYTES, &r.hash);
                    b
                }
            };
            inputs.aggregates.push(bytes);
        }
    }
    // A collision's or a static compaction's checkpoint of an earlier attempt.
    if c.has_checkpoint {
        inputs.checkpoint = client.get_checkpoint(c.job_id).await?;
    }
    Ok(inputs)
}

/// How long a claimed job waits for a coordinator that is away to download its inputs.
const INPUTS_PATIENCE: Duration = Duration::from_secs(600);

async fn run_job(client: &Client, cfg: &Config, name: &str, c: Claim, stop: &Arc<AtomicBool>, engine: Hardware) {
    // A coordinator away (restarted, or a network outage) while the inputs download is
    // waited for, as a result's delivery is: the attempt runs once it is back (its
    // result is accepted late too). It used to be reported failed at once, and the
    // claim lost, when the coordinator went away just after granting it.
    let mut tries = 0;
    let waited = std::time::Instant::now();
    let inputs = loop {
        match inputs(client, cfg, &c).await {
            Ok(i) => break i,
            Err(e)
                if matches!(
                    e.downcast_ref::<client::Error>(),
                    Some(client::Error::Transport(_) | client::Error::Server(_) | client::Error::Malformed(_))
                ) && waited.elapsed() < INPUTS_PATIENCE
                    && !stop.load(Ordering::SeqCst) =>
            {
                let wait = backoff(tries);
                tracing::warn!("job {}: fetching inputs: {e:#}; retrying in {:.1} s", c.job_id, wait.as_secs_f64());
                tokio::time::sleep(wait).await;
                tries += 1;
            }
            Err(e) => {
                report_fail(client, &c, &format!("fetching inputs: {e:#}"), false).await;
                return;
            }
        }
    };
    tracing::info!("job {}: inputs in hand, running", c.job_id);
    let (ck_tx, mut ck_rx) = tokio::sync::mpsc::unbounded_channel::<(u64, Vec<u8>)>();
    let ctl = Arc::new(Control::new(stop.clone(), Duration::from_secs_f64(cfg.checkpoint_every_s.max(0.01)), ck_tx));
    // Heartbeats, from their own task, until the result is delivered. A refused
    // heartbeat (the lease lapsed: the coordinator was away longer than the lease) does
    // not stop the job: its result is still accepted unless another attempt succeeds
    // first, and the coordinator says "cancel" when that happens (docs/runner.md).
    let hb = {
        let (client, ctl, token, id) = (client.clone(), ctl.clone(), c.lease_token.clone(), c.job_id);
        let every = heartbeat_interval(c.heartbeat_every_s);
        tokio::spawn(async move {
            let mut lapsed = false;
            loop {
                tokio::time::sleep(every).await;
                let progress = ctl.progress();
                match client.heartbeat(id, &token, progress).await {
                    Ok(reply) if reply.cancel => {
                        tracing::info!("job {id}: the coordinator says stop (cancelled, or another attempt succeeded)");
                        ctl.cancel.store(true, Ordering::SeqCst);
                    }
                    Ok(_) => lapsed = false,
                    Err(client::Error::Conflict(m)) if !lapsed => {
                        tracing::warn!("job {id}: lease lapsed ({m}); carrying on, the result will be offered late");
                        lapsed = true;
                    }
                    Err(client::Error::Conflict(_)) => {}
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
        Hardware::Cpu(pool) => pool.install(|| execute(&spec, inputs, &ctl2, &worker_name, None)),
        Hardware::Gpu(gpu) => execute(&spec, inputs, &ctl2, &worker_name, Some(&gpu)),
    })
    .await
    .unwrap_or_else(|e| JobEnd::Failed(JobError::transient(format!("the kernel thread panicked: {e}"))));
    // The heartbeat task goes on (it holds `ctl` for the progress): close the
    // checkpoint channel explicitly, so the upload task ends once it has sent what it has.
    ctl.close_checkpoints();
    let _ = up.await;
    match outcome {
        JobEnd::Done { result, artifacts } => {
            let entry = Entry {
                job_id: c.job_id,
                complete: wire::Complete { token: c.lease_token.clone(), result: *result },
                artifacts: artifacts.iter().map(|a| (a.hash(), a.kind)).collect(),
            };
            let outbox = Outbox::new(&cfg.work_dir);
            match outbox.put(&entry, &artifacts) {
                Ok(path) => deliver(client, &outbox, &entry, &path, None, stop).await,
                Err(e) => {
                    // The disk failed us: deliver the artifacts from memory (nothing
                    // survives a restart of this worker then).
                    tracing::error!("job {}: writing the outbox: {e}; delivering from memory", c.job_id);
                    let path = outbox.path(&entry);
                    deliver(client, &outbox, &entry, &path, Some(&artifacts), stop).await
                }
            }
            hb.abort();
        }
        JobEnd::Interrupted { checkpoint } => {
            hb.abort();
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
        JobEnd::Cancelled => hb.abort(),
        JobEnd::Failed(JobError { message: msg, permanent }) => {
            hb.abort();
            tracing::warn!("job {} failed: {msg}", c.job_id);
            report_fail(client, &c, &msg, permanent).await;
        }
    }
}

async fn report_fail(client: &Client, c: &Claim, msg: &str, permanent: bool) {
    if let Err(e) = client.fail(c.job_id, &c.lease_token, msg, permanent).await {
        tracing::warn!("job {}: reporting the failure: {e}", c.job_id);
    }
}

/// A finished result waiting on disk: the report and the artifacts it names.
#[derive(serde::Serialize, serde::Deserialize)]
struct Entry {
    job_id: i64,
    complete: wire::Complete,
    /// (SHA-256, kind) of each artifact, stored beside as `NAME.HASH.art`.
    artifacts: Vec<(String, wire::ArtifactKind)>,
}

/// `WORK_DIR/outbox/`: results written before they are sent (atomically: a temporary
/// file, synced, renamed), removed only when the coordinator has recorded them or says
/// they are superseded. A result refused for good moves to `outbox/refused/` with the
/// reason beside it, for a person to look at: nothing is deleted unseen.
struct Outbox {
    dir: PathBuf,
}

fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp)?;
    f.write_all(bytes)?;
    f.sync_all()?;
    std::fs::rename(&tmp, path)
}

impl Outbox {
    fn new(work_dir: &std::path::Path) -> Outbox {
        Outbox { dir: work_dir.join("outbox") }
    }
    fn path(&self, e: &Entry) -> PathBuf {
        self.dir.join(format!("{}-{}.json", e.job_id, e.complete.token))
    }
    fn artifact_path(&self, entry: &std::path::Path, hash: &str) -> PathBuf {
        entry.with_extension(format!("{hash}.art"))
    }
    /// Artifacts first, the entry last: an entry on disk always has its files.
    fn put(&self, e: &Entry, artifacts: &[Artifact]) -> std::io::Result<PathBuf> {
        let path = self.path(e);
        for a in artifacts {
            write_atomic(&self.artifact_path(&path, &a.hash()), &a.bytes)?;
        }
        write_atomic(&path, &serde_json::to_vec(e).expect("an outbox entry serialises"))?;
        Ok(path)
    }
    fn files(&self, path: &std::path::Path, e: &Entry) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = e.artifacts.iter().map(|(h, _)| self.artifact_path(path, h)).collect();
        v.push(path.to_path_buf());
        v
    }
    fn remove(&self, path: &std::path::Path, e: &Entry) {
        for f in self.files(path, e) {
            let _ = std::fs::remove_file(f);
        }
    }
    fn set_aside(&self, path: &std::path::Path, e: &Entry, reason: &str) {
        let refused = self.dir.join("refused");
        if std::fs::create_dir_all(&refused).is_err() {
            return;
        }
        for f in self.files(path, e) {
            if let Some(name) = f.file_name() {
                let _ = std::fs::rename(&f, refused.join(name));
            }
        }
        if let Some(name) = path.file_name() {
            let _ = std::fs::write(refused.join(name).with_extension("reason.txt"), reason);
        }
    }
}

/// Send a result (its artifacts first) until the coordinator has it: recorded, already
/// recorded, or superseded by another attempt. Unreachable: retry with backoff (on
/// shutdown, give up after a few tries and leave it in the outbox for the next start).
/// Deliver an entry: its artifacts from the outbox, or from `memory` where the outbox
/// could not be written.
async fn deliver(
    client: &Client,
    outbox: &Outbox,
    e: &Entry,
    path: &std::path::Path,
    memory: Option<&[Artifact]>,
    stop: &AtomicBool,
) {
    let id = e.job_id;
    let mut k = 0;
    loop {
        match send(client, outbox, e, path, memory).await {
            Ok(Ok(status)) => {
                tracing::info!("job {id}: result {status}");
                outbox.remove(path, e);
                return;
            }
            Ok(Err(answer)) => return set_aside(outbox, e, path, format!("unknown answer {answer:?}")),
            Err(Failure::Retry(m)) => {
                if stop.load(Ordering::SeqCst) && k >= 3 {
                    tracing::warn!("job {id}: coordinator unreachable ({m}); the result stays in {}", path.display());
                    return;
                }
                tracing::warn!("job {id}: reporting the result: {m}; retrying");
                k += 1;
                tokio::time::sleep(backoff(k)).await;
            }
            Err(Failure::Unauthorised(m)) => {
                // A token problem is ours to fix, not the result's: keep it for later.
                tracing::error!("job {id}: not authorised ({m}); the result stays in {}", path.display());
                return;
            }
            Err(Failure::Refused(m)) => return set_aside(outbox, e, path, m),
        }
    }
}

/// Why one delivery did not get an answer.
enum Failure {
    /// Unreachable or a server error: try again later.
    Retry(String),
    /// 401: our token, not the result.
    Unauthorised(String),
    /// Refused for good (or the outbox lost a file): set aside.
    Refused(String),
}

/// One delivery: the artifacts, then the result; the coordinator's answer.
async fn send(
    client: &Client,
    outbox: &Outbox,
    e: &Entry,
    path: &std::path::Path,
    memory: Option<&[Artifact]>,
) -> Result<Result<wire::CompleteStatus, String>, Failure> {
    let sort = |err: client::Error, what: String| match err {
        // A garbled answer to a delivery: the result is kept and sent again.
        client::Error::Transport(m) | client::Error::Server(m) | client::Error::Malformed(m) => Failure::Retry(m),
        client::Error::Refused(401, m) => Failure::Unauthorised(m),
        err => Failure::Refused(format!("{what}{err}")),
    };
    for (hash, kind) in &e.artifacts {
        let held = memory.and_then(|m| m.iter().find(|a| a.hash() == *hash)).map(|a| a.bytes.clone());
        let bytes = match held {
            Some(b) => b,
            None => std::fs::read(outbox.artifact_path(path, hash))
                .map_err(|err| Failure::Refused(format!("artifact {hash} missing from the outbox: {err}")))?,
        };
        client
            .put_artifact(hash, *kind, bytes)
            .await
            .map_err(|err| sort(err, format!("uploading artifact {hash}: ")))?;
    }
    client.complete(e.job_id, &e.complete).await.map_err(|err| sort(err, String::new()))
}

fn set_aside(outbox: &Outbox, e: &Entry, path: &std::path::Path, reason: String) {
    tracing::error!("job {}: result refused ({reason}); kept in {}", e.job_id, outbox.dir.join("refused").display());
    outbox.set_aside(path, e, &reason);
}

async fn flush_outbox(client: &Client, cfg: &Config, stop: &AtomicBool) {
    let outbox = Outbox::new(&cfg.work_dir);
    let Ok(dir) = std::fs::read_dir(&outbox.dir) else { return };
    let mut paths: Vec<PathBuf> =
        dir.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "json")).collect();
    paths.sort();
    for path in paths {
        let Ok(bytes) = std::fs::read(&path) else { continue };
        let entry = serde_json::from_slice::<Entry>(&bytes).or_else(|_| {
            // An entry of an older worker: (job id, report).
            serde_json::from_slice::<(i64, wire::Complete)>(&bytes).map(|(job_id, complete)| Entry {
                job_id,
                complete,
                artifacts: Vec::new(),
            })
        });
        match entry {
            Ok(e) => {
                tracing::info!("job {}: sending a result kept from before", e.job_id);
                deliver(client, &outbox, &e, &path, None, stop).await;
            }
            Err(e) => tracing::warn!("outbox {}: unreadable ({e}); left in place", path.display()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 28, 5 and 6: what a claim says is not trusted as it is.
    #[test]
    fn claim_durations_are_clamped_and_hashes_checked() {
        assert_eq!(heartbeat_interval(5.0), Duration::from_secs(5));
        assert_eq!(heartbeat_interval(-3.0), Duration::from_millis(100));
        assert_eq!(heartbeat_interval(1e300), Duration::from_secs(3600));
        assert_eq!(heartbeat_interval(f64::NAN), Duration::from_secs(3600));
        assert!(is_artifact_hash(&"ab12".repeat(16)));
        for bad in ["/dev/zero", "../../etc/passwd", &"AB12".repeat(16), &"a".repeat(63), &"g".repeat(64)] {
            assert!(!is_artifact_hash(bad), "{bad}");
        }
    }

    /// Issue 28: a claim answered 400 (the coordinator finds the request malformed) ends
    /// the worker with the coordinator's message instead of retrying it for ever.
    #[tokio::test]
    async fn a_claim_refused_as_malformed_stops_the_worker() {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        tokio::spawn(async move {
            loop {
                let Ok((mut s, _)) = listener.accept().await else { return };
                tokio::spawn(async move {
                    let mut buf = vec![0u8; 1 << 16];
                    let _ = s.read(&mut buf).await;
                    let body = r#"{"error":"capabilities: no backend named"}"#;
                    let resp = format!(
                        "HTTP/1.1 400 Bad Request\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
                        body.len()
                    );
                    let _ = s.write_all(resp.as_bytes()).await;
                });
            }
        });
        let dir = std::env::temp_dir().join(format!("bouncemap-worker-400-{}", std::process::id()));
        let cfg = Config { work_dir: dir.clone(), wait_s: 0.0, ..Config::new(&format!("http://{addr}")) };
        let r = tokio::time::timeout(Duration::from_secs(30), run(cfg, std::future::pending())).await;
        let e = r.expect("the worker stopped").unwrap_err();
        assert!(format!("{e:#}").contains("capabilities: no backend named"), "{e:#}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Issue 29: when the outbox cannot be written (here: `outbox` is a file), the result
    /// is delivered with its artifacts from memory — the path used to re-read them from
    /// the outbox and could never deliver.
    #[tokio::test]
    async fn a_result_the_outbox_could_not_hold_is_delivered_from_memory() {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let seen = Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
        let log = seen.clone();
        tokio::spawn(async move {
            loop {
                let Ok((mut s, _)) = listener.accept().await else { return };
                let log = log.clone();
                tokio::spawn(async move {
                    let mut req = Vec::new();
                    let mut buf = vec![0u8; 1 << 16];
                    // Headers, then the body they announce.
                    while let Ok(n) = s.read(&mut buf).await {
                        if n == 0 {
                            break;
                        }
                        req.extend_from_slice(&buf[..n]);
                        let text = String::from_utf8_lossy(&req).to_string();
                        if let Some((head, body)) = text.split_once("\r\n\r\n") {
                            let len = head
                                .lines()
                                .find_map(|l| {
                                    l.to_ascii_lowercase()
                                        .strip_prefix("content-length: ")
                                        .map(|v| v.trim().to_string())
                                })
                                .and_then(|v| v.parse::<usize>().ok())
                                .unwrap_or(0);
                            if body.len() >= len {
                                break;
                            }
                        }
                    }
                    let text = String::from_utf8_lossy(&req).to_string();
                    log.lock().unwrap().push(text.clone());
                    let body = if text.starts_with("PUT") {
                        String::new()
                    } else {
                        r#"{"job_id":1,"status":"recorded"}"#.into()
                    };
                    let code = if text.starts_with("PUT") { "201 Created" } else { "200 OK" };
                    let resp = format!(
                        "HTTP/1.1 {code}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
                        body.len()
                    );
                    let _ = s.write_all(resp.as_bytes()).await;
                });
            }
        });
        let dir = std::env::temp_dir().join(format!("bouncemap-worker-memory-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("outbox"), b"not a directory").unwrap();
        let outbox = Outbox::new(&dir);
        let art = Artifact { kind: wire::ArtifactKind::Ledger, bytes: b"the ledger's bytes".to_vec() };
        let entry = Entry {
            job_id: 1,
            complete: wire::Complete { token: "t".into(), result: wire::JobResult::Noop },
            artifacts: vec![(art.hash(), art.kind)],
        };
        let arts = vec![art];
        assert!(outbox.put(&entry, &arts).is_err(), "the outbox cannot be written");
        let client = Client::new(&format!("http://{addr}"), None).unwrap();
        let path = outbox.path(&entry);
        let status = send(&client, &outbox, &entry, &path, Some(&arts)).await.ok();
        assert_eq!(status, Some(Ok(wire::CompleteStatus::Recorded)));
        let seen = seen.lock().unwrap();
        assert!(seen[0].starts_with("PUT /api/v1/artifacts/") && seen[0].ends_with("the ledger's bytes"), "{seen:?}");
        assert!(seen[1].starts_with("POST /api/v1/jobs/1/complete"), "{seen:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Issue 28, 6: the artifact cache keeps its bound, the newest first, and never the
    /// file just fetched; a download bound follows the aggregate's size.
    #[test]
    fn the_artifact_cache_is_bounded() {
        let dir = std::env::temp_dir().join(format!("bouncemap-worker-cache-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for k in 0..5 {
            std::fs::write(dir.join(format!("f{k}")), vec![0u8; 1000]).unwrap();
            std::thread::sleep(Duration::from_millis(20));
        }
        evict(&dir, 2500, "f0");
        let mut left: Vec<String> =
            std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        left.sort();
        assert_eq!(left, ["f0", "f4"], "the oldest go, but not the one kept");
        let _ = std::fs::remove_dir_all(&dir);
        let (b30, b100) = (wire::aggfile::max_file_bytes(30.0, 0.6e-6), wire::aggfile::max_file_bytes(100.0, 0.6e-6));
        assert!(b30 < 3 << 20 && b100 < 60 << 20 && b100 > 40 << 20, "{b30} {b100}");
    }

    /// Issue 28, 14: a name the coordinator would refuse on every claim stops the worker
    /// at once, saying why (it retried for ever, past --exit-when-idle-s).
    #[tokio::test]
    async fn a_name_no_claim_can_carry_is_refused_at_start() {
        let dir = std::env::temp_dir().join(format!("bouncemap-worker-name-{}", std::process::id()));
        for name in ["w".repeat(200), "bell\u{7}".to_string()] {
            let cfg = Config { name, work_dir: dir.clone(), ..Config::new("http://127.0.0.1:9") };
            let e = run(cfg, std::future::pending()).await.unwrap_err().to_string();
            assert!(e.contains("--name") && (e.contains("1 to 200 bytes") || e.contains("control")), "{e}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
