//! `serve`, `work`, `submit`, `status`, `plot`, `export-model`, `demo`: sweeps from the command line (the coordinator, its workers and their clients).

use anyhow::{bail, Context, Result};
use clap::Args;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Address to listen on. Beyond loopback, both tokens are required.
    #[arg(long, default_value = "127.0.0.1:8470")]
    pub bind: SocketAddr,
    /// Where the database, artifacts and checkpoints live.
    #[arg(long, default_value = "bouncemap-data")]
    pub data_dir: PathBuf,
    /// The SQLite file (default DATA_DIR/bouncemap.sqlite).
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// Bearer token for submitting and cancelling sweeps.
    #[arg(long, env = "BOUNCEMAP_SUBMIT_TOKEN", hide_env_values = true)]
    pub submit_token: Option<String>,
    /// Bearer token for workers.
    #[arg(long, env = "BOUNCEMAP_WORKER_TOKEN", hide_env_values = true)]
    pub worker_token: Option<String>,
    /// A lease lasts this long after a claim or heartbeat (s).
    #[arg(long, default_value_t = 60.0)]
    pub lease_s: f64,
    /// A failed job is retried after this · 2^(attempt − 1) seconds.
    #[arg(long, default_value_t = 10.0)]
    pub retry_backoff_s: f64,
    /// Attempts before a job is dead.
    #[arg(long, default_value_t = 5)]
    pub max_attempts: i64,
    /// A host name this coordinator is reached by (repeatable; e.g. the compose service
    /// name or the machine's DNS name). Loopback names and IP addresses always work;
    /// other Host headers are refused (against DNS rebinding).
    #[arg(long = "public-name", env = "BOUNCEMAP_PUBLIC_NAMES", value_delimiter = ',')]
    pub public_names: Vec<String>,
    /// Artifacts no job refers to are removed once this old (days).
    #[arg(long, default_value_t = 7.0)]
    pub artifact_retention_days: f64,
    /// Most space the stored artifacts (ledgers, frames, aggregates) may take together
    /// (GiB); an upload past it is refused (507) until retention frees room.
    #[arg(long, default_value_t = 200.0)]
    pub artifact_quota_gib: f64,
    /// Warn (log, /health, /metrics) when the data dir's disk has less free than this (MiB).
    #[arg(long, default_value_t = 2048.0)]
    pub disk_warn_mib: f64,
    /// Refuse new sweeps (507) when the data dir's disk has less free than this (MiB);
    /// running sweeps' results are still taken while the disk takes them.
    #[arg(long, default_value_t = 256.0)]
    pub disk_refuse_mib: f64,
    /// Most open connections (default: the open-file limit less 128). At the cap the
    /// oldest connection with no request in flight is closed to make room.
    #[arg(long)]
    pub max_connections: Option<usize>,
    /// Seconds a client has to send a request's headers (also the idle time of a
    /// kept-alive connection). Keep it above 5 s: workers let their idle connections go
    /// after 5 s, so they never send on one the coordinator is closing.
    #[arg(long, default_value_t = 10.0)]
    pub header_timeout_s: f64,
    /// Map renders (PNG, SVG) at a time; more wait their turn.
    #[arg(long, default_value_t = 2)]
    pub renders: usize,
}

#[derive(Args, Debug)]
pub struct WorkArgs {
    /// The coordinator, e.g. http://127.0.0.1:8470.
    #[arg(long, default_value = "http://127.0.0.1:8470")]
    pub server: String,
    #[arg(long, env = "BOUNCEMAP_WORKER_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Run CPU runners (the default when no --gpus is given; with --gpus, CPU
    /// runners run beside the GPU ones only if --cpu is given too).
    #[arg(long)]
    pub cpu: bool,
    /// GPU adapters to run on, one runner each: `all` (every GPU; a CPU emulation such
    /// as lavapipe only when there is no GPU), or a comma-separated list of indices,
    /// PCI bus ids or name parts as `bouncemap gpus` lists them.
    #[arg(long)]
    pub gpus: Option<String>,
    /// CPU runners (jobs at a time).
    #[arg(long, default_value_t = 1)]
    pub runners: usize,
    /// Threads per CPU runner (default: the cores split between runners).
    #[arg(long)]
    pub threads: Option<usize>,
    /// This worker's name in attempt records (default host:pid).
    #[arg(long)]
    pub name: Option<String>,
    /// Outbox (results not yet acknowledged) and artifact cache.
    #[arg(long, default_value = "bouncemap-worker")]
    pub work_dir: PathBuf,
    /// Upload a checkpoint of a running collision this often (s).
    #[arg(long, default_value_t = 600.0)]
    pub checkpoint_every_s: f64,
    /// Exit after this many seconds without a job.
    #[arg(long)]
    pub exit_when_idle_s: Option<f64>,
}

#[derive(Args, Debug)]
pub struct SubmitArgs {
    /// The sweep spec (JSON); see examples/sweeps/.
    pub sweep: PathBuf,
    #[command(flatten)]
    pub coordinator: crate::sweeps::Coordinator,
    /// Print the sweep id and return instead of following its progress.
    #[arg(long)]
    pub detach: bool,
    /// Print what the sweep costs (collisions, aggregate jobs, steps, core-hours at a
    /// rate measured now on this CPU) and stop, without contacting a coordinator.
    #[arg(long)]
    pub estimate: bool,
    /// On Ctrl-C, cancel the sweep (its unfinished jobs) before exiting; without this the
    /// sweep goes on at the coordinator and `bouncemap cancel ID` stops it.
    #[arg(long)]
    pub cancel_on_interrupt: bool,
    /// Submit under this key (1 to 200 visible ASCII characters): submitting the same
    /// spec under it again returns the sweep it made instead of queuing a second one.
    #[arg(long)]
    pub idempotency_key: Option<String>,
}

#[derive(Args, Debug)]
pub struct CancelArgs {
    /// The sweep id.
    pub id: i64,
    #[command(flatten)]
    pub coordinator: crate::sweeps::Coordinator,
}

/// `cancel ID`: the sweep's unfinished jobs cancelled (running ones stop at their next
/// heartbeat); what ran stays, in `status`, the map and the downloads.
pub fn cancel(a: CancelArgs) -> Result<()> {
    let (base, c) = a.coordinator.connect()?;
    runtime()?.block_on(async {
        let r = reach(c.cancel_sweep(a.id).await, &base)?;
        let s = reach(c.sweep_status(a.id).await, &base)?;
        println!(
            "sweep {}: {} unfinished job(s) cancelled; {} of {} collisions ran and stay (`bouncemap status {}`)",
            a.id,
            r.cancelled_jobs,
            s.collisions_ran(),
            s.collisions_total,
            a.id
        );
        Ok(())
    })
}

#[derive(Args, Debug)]
pub struct StatusArgs {
    /// A sweep id (default: all sweeps).
    pub id: Option<i64>,
    /// The coordinator's JSON as it is (for scripts) instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub coordinator: crate::sweeps::Coordinator,
}

pub fn init_tracing() {
    init_tracing_with("info,sqlx=warn,hyper=warn");
}

/// Logs to stderr at `RUST_LOG`'s levels, else at `default`'s.
fn init_tracing_with(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(stderr_is_terminal())
        .try_init();
}

/// Colour codes only on a terminal: a log file (a worker under Slurm or systemd) gets
/// plain text.
fn stderr_is_terminal() -> bool {
    use std::io::IsTerminal;
    std::io::stderr().is_terminal()
}

pub(crate) fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().context("tokio runtime")
}

pub fn serve(a: ServeArgs) -> Result<()> {
    // At most a week: a lease is a duration workers sleep on (heartbeats at a third of
    // it), and `--lease-s 1e20` made every worker's heartbeat interval overflow.
    for (name, v) in [("--lease-s", a.lease_s), ("--retry-backoff-s", a.retry_backoff_s)] {
        if !(v.is_finite() && v > 0.0 && v <= 604_800.0) {
            bail!("{name} must lie in (0, 604800] s (a week), got {v}");
        }
    }
    if !(a.artifact_retention_days.is_finite() && a.artifact_retention_days >= 0.0) {
        bail!("--artifact-retention-days must be >= 0, got {}", a.artifact_retention_days);
    }
    if !(a.artifact_quota_gib.is_finite() && a.artifact_quota_gib > 0.0 && a.artifact_quota_gib <= 1e6) {
        bail!("--artifact-quota-gib must lie in (0, 1e6], got {}", a.artifact_quota_gib);
    }
    if a.max_attempts < 1 {
        bail!("--max-attempts must be >= 1, got {}", a.max_attempts);
    }
    for (name, v) in [("--disk-warn-mib", a.disk_warn_mib), ("--disk-refuse-mib", a.disk_refuse_mib)] {
        if !(v.is_finite() && (0.0..=1e9).contains(&v)) {
            bail!("{name} must lie in [0, 1e9] MiB, got {v}");
        }
    }
    if a.disk_refuse_mib > a.disk_warn_mib {
        bail!(
            "--disk-refuse-mib ({}) must not exceed --disk-warn-mib ({}): the warning comes first",
            a.disk_refuse_mib,
            a.disk_warn_mib
        );
    }
    if let Some(n) = a.max_connections.filter(|n| !(1..=1_000_000).contains(n)) {
        bail!("--max-connections must lie in [1, 1000000], got {n}");
    }
    if !(a.header_timeout_s.is_finite() && (1.0..=3600.0).contains(&a.header_timeout_s)) {
        bail!("--header-timeout-s must lie in [1, 3600] s, got {}", a.header_timeout_s);
    }
    if !(1..=64).contains(&a.renders) {
        bail!("--renders must lie in [1, 64], got {}", a.renders);
    }
    if let Some(k) = a.public_names.iter().position(|n| n.trim().is_empty()) {
        bail!(
            "--public-name (or BOUNCEMAP_PUBLIC_NAMES) entry {} is empty: give host names, comma-separated, with no empty entry",
            k + 1
        );
    }
    init_tracing();
    let cfg = server::Config {
        bind: a.bind,
        data_dir: a.data_dir,
        db: a.db,
        submit_token: a.submit_token.filter(|t| !t.is_empty()),
        worker_token: a.worker_token.filter(|t| !t.is_empty()),
        lease_s: a.lease_s,
        retry_backoff_s: a.retry_backoff_s,
        max_attempts: a.max_attempts,
        reap_every_s: (a.lease_s / 4.0).clamp(0.1, 5.0),
        public_names: a.public_names,
        artifact_retention_s: a.artifact_retention_days * 86400.0,
        artifact_quota_bytes: (a.artifact_quota_gib * (1u64 << 30) as f64) as u64,
        disk_warn_bytes: (a.disk_warn_mib * (1u64 << 20) as f64) as u64,
        disk_refuse_bytes: (a.disk_refuse_mib * (1u64 << 20) as f64) as u64,
        max_connections: a.max_connections,
        header_timeout_s: a.header_timeout_s,
        renders: a.renders,
        ..Default::default()
    };
    runtime()?.block_on(server::serve(cfg))?;
    Ok(())
}

pub fn work(a: WorkArgs) -> Result<()> {
    let gpu_adapters: Vec<String> = match a.gpus.as_deref() {
        None => Vec::new(),
        Some("all") => {
            // Every real GPU; a CPU emulation (lavapipe) only when there is nothing else.
            let list = kernel::gpu::adapters();
            if list.is_empty() {
                bail!("--gpus all: no Vulkan adapter found (bouncemap gpus lists them)");
            }
            let real: Vec<String> =
                list.iter().filter(|i| i.device_type != "Cpu").map(|i| i.index.to_string()).collect();
            if real.is_empty() {
                eprintln!("--gpus all: no GPU, only CPU emulations ({}): running on them", list[0].name);
                list.iter().map(|i| i.index.to_string()).collect()
            } else {
                real
            }
        }
        Some(g) => g.split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect(),
    };
    if a.gpus.is_some() && gpu_adapters.is_empty() {
        bail!("--gpus: give `all` or adapter indices, PCI bus ids or names");
    }
    if a.runners == 0 || a.runners > 256 {
        bail!("--runners must lie in [1, 256], got {}", a.runners);
    }
    if !(a.checkpoint_every_s.is_finite() && a.checkpoint_every_s > 0.0) {
        bail!("--checkpoint-every-s must be > 0, got {}", a.checkpoint_every_s);
    }
    init_tracing();
    let mut cfg = worker::Config::new(&a.server);
    cfg.token = a.token.filter(|t| !t.is_empty());
    cfg.cpu_runners = if gpu_adapters.is_empty() || a.cpu { a.runners } else { 0 };
    cfg.gpu_adapters = gpu_adapters;
    cfg.threads = a.threads;
    if let Some(n) = a.name {
        cfg.name = n;
    }
    cfg.work_dir = a.work_dir;
    cfg.checkpoint_every_s = a.checkpoint_every_s;
    cfg.exit_when_idle_s = a.exit_when_idle_s;
    runtime()?.block_on(worker::run(cfg, server::shutdown_signal()))
}

/// A coordinator to submit to or read from: `--server` and the submit token (the
/// commands `submit`, `status`, `plot`, `export-model`, `export --job`, `reproduce --job`).
#[derive(Args, Debug)]
pub struct Coordinator {
    #[arg(long, default_value = "http://127.0.0.1:8470")]
    pub server: String,
    #[arg(long, env = "BOUNCEMAP_SUBMIT_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

/// A coordinator's answer, with the coordinator named; one that cannot be reached gets
/// the two ways on: start one, or name the one you meant.
pub(crate) fn reach<T>(r: std::result::Result<T, worker::Error>, base: &str) -> Result<T> {
    r.map_err(|e| match e {
        worker::Error::Transport(_) => anyhow::anyhow!(
            "coordinator {base} cannot be reached ({e}): start one with `bouncemap serve` (or `bouncemap demo`), \
             or name yours with --server URL"
        ),
        e => anyhow::anyhow!("coordinator {base}: {e}"),
    })
}

impl Coordinator {
    /// Its address without a trailing slash, and a client of it.
    pub fn connect(&self) -> Result<(String, worker::Client)> {
        let base = self.server.trim_end_matches('/').to_string();
        let c = client(&base, &self.token)?;
        Ok((base, c))
    }
}

/// The coordinator's client (`worker::Client`, the workers' too); an empty token is none.
pub(crate) fn client(base: &str, token: &Option<String>) -> Result<worker::Client> {
    worker::Client::new(base, token.clone().filter(|t| !t.is_empty()))
}

pub fn submit(a: SubmitArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.sweep).with_context(|| format!("reading {}", a.sweep.display()))?;
    // Check here first: the same errors as the coordinator's, without a round trip.
    let spec = wire::SweepSpec::from_json(&text).map_err(|e| anyhow::anyhow!("{}: {e}", a.sweep.display()))?;
    let enumerated = match spec.enumerate() {
        Ok(e) => e,
        Err(errs) => {
            let list: Vec<String> = errs.iter().map(|e| format!("  {e}")).collect();
            bail!("{}:\n{}", a.sweep.display(), list.join("\n"));
        }
    };
    // What it costs, before it is queued (with `--estimate`, instead of queueing it).
    let plan = crate::estimate::Plan::of(&spec, &enumerated);
    // A measurement of a second or two with --estimate, a fraction of one otherwise.
    let rate = crate::estimate::calibrate(
        &spec,
        &enumerated,
        if a.estimate { 2e7 } else { 3e6 },
        if a.estimate { 2.0 } else { 0.5 },
    );
    if let Err(e) = &rate {
        eprintln!("submit: the kernel's rate on this CPU could not be measured: {e:#}");
    }
    let lines = plan.lines(&a.sweep.display().to_string(), rate.as_ref().ok());
    if a.estimate {
        // No coordinator to answer: the warnings it would give, from the same check.
        let warnings = enumerated.warnings().iter().map(|w| format!("warning: {w}")).collect::<Vec<_>>();
        println!("{}", lines.iter().chain(&warnings).cloned().collect::<Vec<_>>().join("\n"));
        return Ok(());
    }
    for l in &lines {
        eprintln!("{l}");
    }
    let (base, c) = a.coordinator.connect()?;
    runtime()?.block_on(async {
        let created = reach(c.submit_sweep(text, a.idempotency_key.as_deref()).await, &base)?;
        println!("{}", serde_json::to_string(&created)?);
        for w in &created.warnings {
            eprintln!("warning (from the coordinator): {w}");
        }
        if a.detach {
            return Ok(());
        }
        let id = created.id;
        tokio::select! {
            r = follow(&c, id) => r,
            _ = tokio::signal::ctrl_c() => {
                eprintln!();
                if a.cancel_on_interrupt {
                    let r = reach(c.cancel_sweep(id).await, &base)?;
                    eprintln!("interrupted: sweep {id} cancelled ({} unfinished job(s)); what ran stays", r.cancelled_jobs);
                } else {
                    eprintln!(
                        "interrupted: sweep {id} goes on at {base} (`bouncemap status {id}` follows it, \
                         `bouncemap cancel {id}` stops it)"
                    );
                }
                std::process::exit(130);
            }
        }
    })
}

/// A progress bar until the sweep is finished.
async fn follow(c: &worker::Client, id: i64) -> Result<()> {
    let mut bar: Option<crate::progress::Progress> = None;
    loop {
        let s = c.sweep_status(id).await?;
        let k = &s.counts;
        let bar = bar.get_or_insert_with(|| {
            crate::progress::Progress::new(s.collisions_total, "collisions", &format!("sweep {id}"))
        });
        // Refinement rounds and stability probes add collisions as the sweep runs.
        bar.set_total(s.collisions_total);
        let eta = s.eta_s.map(|e| format!("ETA {:.0} s", e)).unwrap_or_else(|| "ETA –".into());
        let not_decided = if s.collisions_undecided + s.collisions_inaccurate > 0 {
            format!("  not decided: {} undecided, {} inaccurate", s.collisions_undecided, s.collisions_inaccurate)
        } else {
            String::new()
        };
        let line = format!(
            "sweep {id}: {}/{} collisions  running {}  queued {}  waiting {}  failed {}  dead {}{not_decided}  {eta}",
            s.collisions_done, s.collisions_total, k.leased, k.queued, k.waiting, k.failed, k.dead
        );
        if s.finished {
            bar.finish(line);
            println!("{}", serde_json::to_string(&s)?);
            if k.dead > 0 {
                bail!("sweep {id} finished with {} dead job(s); see `bouncemap status {id}`", k.dead);
            }
            return Ok(());
        }
        bar.set(s.collisions_done, line);
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
}

pub fn status(a: StatusArgs) -> Result<()> {
    let (base, c) = a.coordinator.connect()?;
    runtime()?.block_on(async {
        let sweeps = match a.id {
            Some(id) => vec![reach(c.sweep_status(id).await, &base)?],
            None => reach(c.sweeps().await, &base)?,
        };
        if a.json {
            let v = match a.id {
                Some(_) => serde_json::to_value(&sweeps[0])?,
                None => serde_json::to_value(&sweeps)?,
            };
            println!("{}", serde_json::to_string_pretty(&v)?);
        } else {
            print!("{}", status_table(&sweeps));
            // One sweep: the spec it runs, every default resolved (issue 43).
            if let Some(id) = a.id {
                let spec = reach(c.sweep_spec(id).await, &base)?;
                println!("\nsweep {id}'s spec, every default resolved (GET /api/v1/sweeps/{id}/spec):");
                print!("{}", spec_lines(&spec["resolved"]));
            }
        }
        Ok(())
    })
}

/// A resolved spec as `field.path: value` lines, lists inline (a long one cut to its
/// first and last values and its length).
pub(crate) fn spec_lines(v: &serde_json::Value) -> String {
    fn walk(prefix: &str, v: &serde_json::Value, out: &mut String) {
        match v {
            serde_json::Value::Object(m) if !m.is_empty() => {
                for (k, x) in m {
                    let p = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    walk(&p, x, out);
                }
            }
            serde_json::Value::Array(a) if a.len() > 8 => {
                let show = |x: &[serde_json::Value]| x.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(", ");
                out.push_str(&format!(
                    "  {prefix}: [{}, …, {}] ({} values)\n",
                    show(&a[..3]),
                    show(&a[a.len() - 2..]),
                    a.len()
                ));
            }
            x => out.push_str(&format!("  {prefix}: {x}\n")),
        }
    }
    let mut out = String::new();
    walk("", v, &mut out);
    out
}

/// Sweeps as a table for a person: collisions and the aggregate jobs they need apart,
/// the collisions that are no outcome (undecided, inaccurate), failures, and an ETA.
pub(crate) fn status_table(sweeps: &[wire::SweepStatus]) -> String {
    if sweeps.is_empty() {
        return "no sweeps yet (submit one: bouncemap submit SWEEP.json)\n".into();
    }
    let mut rows = vec![[
        "id".to_string(),
        "collisions".into(),
        "undecided".into(),
        "inaccurate".into(),
        "aggregates".into(),
        "dead".into(),
        "state".into(),
        "eta".into(),
        "name".into(),
    ]];
    for s in sweeps {
        let n = &s.counts;
        let jobs = n.waiting + n.queued + n.leased + n.succeeded + n.failed + n.dead + n.cancelled;
        let aggregates = jobs.saturating_sub(s.collisions_total);
        // Aggregate jobs done: every succeeded job that is not a succeeded collision.
        let aggregates_done = n.succeeded.saturating_sub(s.collisions_succeeded);
        let state = if s.cancelled {
            format!("cancelled ({} not run)", s.collisions_cancelled)
        } else if s.finished {
            "finished".into()
        } else if n.leased > 0 {
            "running".into()
        } else {
            "queued".into()
        };
        let eta = match s.eta_s {
            _ if s.finished || s.cancelled => "-".to_string(),
            Some(t) if t >= 3600.0 => format!("{:.1}h", t / 3600.0),
            Some(t) if t >= 60.0 => format!("{:.0}min", t / 60.0),
            Some(t) => format!("{t:.0}s"),
            None => "?".into(),
        };
        // Last, so its spaces shift no column; long ones cut with an ellipsis.
        let mut name: String = s.name.chars().map(|c| if c.is_control() { '?' } else { c }).collect();
        if name.chars().count() > 60 {
            name = name.chars().take(59).collect::<String>() + "…";
        }
        rows.push([
            s.id.to_string(),
            format!("{}/{}", s.collisions_ran(), s.collisions_total),
            s.collisions_undecided.to_string(),
            s.collisions_inaccurate.to_string(),
            format!("{aggregates_done}/{aggregates}"),
            n.dead.to_string(),
            state,
            eta,
            name,
        ]);
    }
    // Text (state, eta, name) left-aligned, numbers right-aligned.
    let mut out = columns(&rows, |k| k >= 6);
    out.push_str(
        "(collisions done/total; undecided and inaccurate ones are done but drawn as no outcome. aggregates: \
         the jobs that build them, done/total. --json for scripts)\n",
    );
    // A sweep over sizes: its pairs by the index `plot --size K` and `map.svg?size=K` take.
    for s in sweeps.iter().filter(|s| !s.size_pairs.is_empty()) {
        let pairs: Vec<String> =
            s.size_pairs.iter().enumerate().map(|(k, [p, t])| format!("{k}: {p} on {t} µm")).collect();
        out.push_str(&format!("sweep {} size pairs (plot --size K): {}\n", s.id, pairs.join(", ")));
    }
    out.push_str(&workers_table(sweeps));
    out
}

/// The workers holding the sweeps' jobs now, and which of them are Slurm tasks (job and
/// array index, node): nothing when none holds one.
fn workers_table(sweeps: &[wire::SweepStatus]) -> String {
    let mut rows = vec![["sweep".to_string(), "worker".into(), "job".into(), "done".into(), "slurm task".into()]];
    for s in sweeps {
        for w in &s.workers {
            rows.push([
                s.id.to_string(),
                w.worker.clone(),
                w.job_id.to_string(),
                w.progress.map(|p| format!("{:.0}%", 100.0 * p)).unwrap_or_else(|| "-".into()),
                w.slurm.as_ref().map(|t| t.label()).unwrap_or_else(|| "-".into()),
            ]);
        }
    }
    if rows.len() == 1 {
        return String::new();
    }
    // Worker and Slurm task left-aligned, sweep, job and progress right-aligned.
    format!("\nworkers now:\n{}", columns(&rows, |k| k == 1 || k == 4))
}

/// Rows as aligned columns two spaces apart, column `k` left-aligned where `left(k)`,
/// else right-aligned; trailing spaces cut.
fn columns<const N: usize>(rows: &[[String; N]], left: impl Fn(usize) -> bool) -> String {
    let widths: Vec<usize> = (0..N).map(|k| rows.iter().map(|r| r[k].chars().count()).max().unwrap_or(0)).collect();
    let mut out = String::new();
    for r in rows {
        let cells: Vec<String> = r
            .iter()
            .zip(&widths)
            .enumerate()
            .map(|(k, (c, w))| if left(k) { format!("{c:<w$}") } else { format!("{c:>w$}") })
            .collect();
        out.push_str(cells.join("  ").trim_end());
        out.push('\n');
    }
    out
}

#[derive(Args, Debug)]
pub struct PlotArgs {
    /// The sweep id.
    pub id: i64,
    #[command(flatten)]
    pub coordinator: crate::sweeps::Coordinator,
    /// `.svg`, `.png` or `.pdf` (vector, fonts embedded).
    #[arg(long)]
    pub out: PathBuf,
    /// PNG: pixels per SVG unit.
    #[arg(long, default_value_t = 2.0)]
    pub scale: f32,
    /// A sweep over sizes: the size pair to draw (its index, 0 first; `status` lists
    /// them), or `all`: one panel per size pair on shared axes.
    #[arg(long, default_value = "0")]
    pub size: String,
    /// `paper` (v along x, log; φ up y, as Seizinger & Kley 2013) or `transposed`.
    #[arg(long, default_value = "paper")]
    pub layout: wire::MapLayout,
    /// What colours the cells: `gamma` (the paper's γ) or `fate` (each body's fate).
    #[arg(long, default_value = "gamma")]
    pub rule: wire::MapRule,
    /// Under the γ rule: `paper` (γ green → yellow → red), `viridis` (lighter with γ) or
    /// `outcome` (one colour per outcome, apart in greyscale and for colour-blind readers).
    #[arg(long, default_value = "paper")]
    pub colour: wire::MapColour,
    /// The heading: `full` (id, name, what is drawn, the undecided line), `short` (one
    /// line) or `none` (for a paper, whose caption says it).
    #[arg(long, default_value = "full")]
    pub title: wire::MapTitle,
    /// Velocities in `si` (m/s) or `cgs` (cm/s).
    #[arg(long, default_value = "si")]
    pub units: wire::Units,
}

#[derive(Args, Debug)]
pub struct ExportModelArgs {
    /// The sweep id.
    pub id: i64,
    #[command(flatten)]
    pub coordinator: crate::sweeps::Coordinator,
    /// Write here (JSON, docs/model.md) instead of stdout.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The unit system of velocities and masses: si (m/s, kg) or cgs (cm/s, g, as DustPy
    /// and mcdust use).
    #[arg(long, default_value = "si")]
    pub units: wire::Units,
}

/// `export-model`: the sweep as a collision model for coagulation codes, read back and
/// checked (format, version) before it is written.
pub fn export_model(a: ExportModelArgs) -> Result<()> {
    let (base, c) = a.coordinator.connect()?;
    let model = runtime()?
        .block_on(async { reach(c.model(a.id).await, &base).with_context(|| format!("sweep {}'s model", a.id)) })?;
    let model = model.in_units(a.units);
    let text = serde_json::to_string_pretty(&model)?;
    wire::model::CollisionModel::from_json(&text)?;
    let open = model.cells.iter().filter(|c| c.n + c.undecided + c.inaccurate < c.of).count();
    if open > 0 {
        eprintln!(
            "sweep {}: {open} of {} cells are not finished (their probabilities are partial)",
            a.id,
            model.cells.len()
        );
    }
    let (undecided, inaccurate) = model.cells.iter().fold((0, 0), |(u, i), c| (u + c.undecided, i + c.inaccurate));
    if undecided + inaccurate > 0 {
        eprintln!(
            "sweep {}: {undecided} undecided and {inaccurate} inaccurate collisions are in no probability \
             (counted per cell as `undecided` and `inaccurate`)",
            a.id
        );
    }
    match &a.out {
        Some(p) => std::fs::write(p, text).with_context(|| format!("writing {}", p.display()))?,
        None => println!("{text}"),
    }
    Ok(())
}

/// The map as SVG or PNG, rendered here from the coordinator's map JSON by the same
/// code as the page's downloads.
pub fn plot(a: PlotArgs) -> Result<()> {
    let ext = a.out.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    if !["svg", "png", "pdf"].contains(&ext.as_str()) {
        bail!("--out {}: the file name must end in .svg, .png or .pdf", a.out.display());
    }
    if !(0.25..=8.0).contains(&a.scale) {
        bail!("--scale must lie in [0.25, 8], got {}", a.scale);
    }
    let (base, c) = a.coordinator.connect()?;
    let (map, status) = runtime()?.block_on(async {
        let map = reach(c.map(a.id).await, &base)?;
        let status = reach(c.sweep_status(a.id).await, &base)?;
        anyhow::Ok((map, status))
    })?;
    let style =
        server::plot::Style { rule: a.rule, layout: a.layout, colour: a.colour, title: a.title, units: a.units };
    let mut title = status.title();
    let svg = match server::plot::Sizes::parse(Some(&a.size), &map).map_err(|m| anyhow::anyhow!("--{m}"))? {
        server::plot::Sizes::One(k) => {
            let (map, words) = server::plot::of_size(&map, k);
            title.push_str(&words);
            server::plot::map_svg_styled(&map, &title, false, &style)
        }
        server::plot::Sizes::All => server::plot::sizes_svg(&map, &title, false, &style),
    };
    let bytes = match ext.as_str() {
        "svg" => svg.into_bytes(),
        "pdf" => server::plot::svg_to_pdf(&svg).map_err(|e| anyhow::anyhow!("{e}"))?,
        _ => server::plot::svg_to_png(&svg, a.scale).map_err(|e| anyhow::anyhow!("{e}"))?,
    };
    std::fs::write(&a.out, bytes).with_context(|| format!("writing {}", a.out.display()))?;
    eprintln!("wrote {}", a.out.display());
    Ok(())
}

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Where the coordinator listens (the next free port if this one is taken).
    #[arg(long, default_value = "127.0.0.1:8470")]
    pub bind: SocketAddr,
    /// Database, artifacts and the worker's outbox.
    #[arg(long, default_value = "bouncemap-demo")]
    pub data_dir: PathBuf,
    /// Exit when the sweep is done instead of serving the page until Ctrl-C.
    #[arg(long)]
    pub exit_when_done: bool,
}

/// The built-in demo sweep: CPE 8 µm (≈ 70–135 monomers), 6 φ × 8 v, head-on.
pub const DEMO_SWEEP: &str = r#"{
  "name": "demo: CPE 8 um (75-134 monomers each), 6 phi x 8 v, head-on",
  "aggregate": { "kind": "cpe", "diameter_um": 8 },
  "filling_factors": [0.25, 0.3, 0.35, 0.4, 0.45, 0.5],
  "velocities_m_s": { "from": 0.1, "to": 10, "count": 8, "spacing": "log" },
  "orientation": "aligned",
  "max_time_s": 2e-5,
  "stability_probe": false
}"#;

/// Coordinator + one local worker + the demo sweep, with a progress bar; then the page
/// stays up until Ctrl-C.
pub fn demo(a: DemoArgs) -> Result<()> {
    init_tracing_quiet();
    runtime()?.block_on(async move {
        let listener = match tokio::net::TcpListener::bind(a.bind).await {
            Ok(l) => l,
            Err(e) => {
                eprintln!("{}: {e}; taking a free port instead", a.bind);
                tokio::net::TcpListener::bind(std::net::SocketAddr::new(a.bind.ip(), 0)).await?
            }
        };
        let addr = listener.local_addr()?;
        let cfg = server::Config { bind: addr, data_dir: a.data_dir.clone(), ..Default::default() };
        let state = server::AppState::open(cfg).await?;
        server::spawn_reaper(state.clone());
        let serving = tokio::spawn(server::serve_on(listener, state, server::shutdown_signal()));
        let base = format!("http://{addr}");
        let mut wcfg = worker::Config::new(&base);
        wcfg.name = "demo".into();
        wcfg.work_dir = a.data_dir.join("worker");
        wcfg.wait_s = 5.0;
        let working = tokio::spawn(worker::run(wcfg, server::shutdown_signal()));
        let c = client(&base, &None)?;
        let created = c.submit_sweep(DEMO_SWEEP.to_string(), None).await?;
        let id = created.id;
        println!("bouncemap demo: the map fills in at {base}/#sweep={id}");
        println!("  (one local CPU worker; {} collisions; Ctrl-C stops)", created.collision_jobs);
        println!(
            "  these aggregates are 8 µm across, 75–134 monomers each: they bounce far more than the paper's \
             30–100 µm aggregates of 10⁴–10⁵ monomers (README, \"Size\")"
        );
        follow(&c, id).await?;
        if a.exit_when_done {
            // The server stops with this command: say where the results stay, not URLs
            // that answer no more.
            println!(
                "done: sweep {id}; the coordinator stops now and its results stay in {dir}. To look at them: \
                 `bouncemap serve --data-dir {dir} --bind {addr}`, then {base}/#sweep={id}",
                dir = a.data_dir.display()
            );
            return Ok(());
        }
        println!("done: {base}/#sweep={id}  (map: {base}/api/v1/sweeps/{id}/map.png)");
        println!("serving the page until Ctrl-C");
        let _ = serving.await;
        working.abort();
        Ok(())
    })
}

/// Warnings only: the demo's terminal shows the progress bar.
fn init_tracing_quiet() {
    init_tracing_with("warn");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep(name: &str) -> wire::SweepStatus {
        serde_json::from_value(serde_json::json!({
            "id": 7, "name": name, "created_at": 0.0, "cancelled": false,
            "counts": {"waiting": 0, "queued": 1, "leased": 2, "succeeded": 3, "failed": 0, "dead": 0, "cancelled": 0},
            "collisions_total": 6, "collisions_done": 3, "finished": false, "eta_s": 90.0,
        }))
        .unwrap()
    }

    /// Issue 40: the workers holding jobs, Slurm tasks by array job, index and node;
    /// issue 43: the name last and whole (spaces kept), the size pairs by their index.
    #[test]
    fn the_table_names_slurm_tasks_size_pairs_and_whole_names() {
        let mut s = sweep("CPE 6 and 10 um, 2 phi x 3 v");
        s.size_pairs = vec![[6.0, 6.0], [10.0, 10.0]];
        s.workers = vec![
            wire::LeaseHolder {
                worker: "slurm-123_4/cpu0".into(),
                job_id: 17,
                progress: Some(0.42),
                slurm: Some(wire::SlurmTask { job_id: 123, array_task_id: Some(4), node: Some("n1".into()) }),
            },
            wire::LeaseHolder { worker: "laptop:99/cpu0".into(), job_id: 18, progress: None, slurm: None },
        ];
        let t = status_table(&[s]);
        let first = t.lines().nth(1).unwrap();
        assert!(first.ends_with("CPE 6 and 10 um, 2 phi x 3 v"), "{t}");
        assert!(t.contains("sweep 7 size pairs (plot --size K): 0: 6 on 6 µm, 1: 10 on 10 µm"), "{t}");
        let slurm = t.lines().find(|l| l.contains("slurm-123_4/cpu0")).unwrap();
        let cols: Vec<&str> = slurm.split_whitespace().collect();
        assert_eq!(cols, ["7", "slurm-123_4/cpu0", "17", "42%", "123_4", "on", "n1"], "{t}");
        let plain = t.lines().find(|l| l.contains("laptop:99/cpu0")).unwrap();
        assert!(plain.trim_end().ends_with('-'), "not a Slurm task: {t}");
        // No worker, no size pairs: neither section.
        let t = status_table(&[sweep("x")]);
        assert!(!t.contains("workers now") && !t.contains("size pairs"), "{t}");
    }
}
