//! `serve`, `work`, `submit`, `status`: the sweep runner from the command line.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::io::IsTerminal;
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
}

#[derive(Args, Debug)]
pub struct WorkArgs {
    /// The coordinator, e.g. http://127.0.0.1:8470.
    #[arg(long, default_value = "http://127.0.0.1:8470")]
    pub server: String,
    #[arg(long, env = "BOUNCEMAP_WORKER_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Run on the CPU backend.
    #[arg(long)]
    pub cpu: bool,
    /// GPUs to run on (`all` or indices); the GPU backend is not built yet.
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
    #[arg(long, default_value = "http://127.0.0.1:8470")]
    pub server: String,
    #[arg(long, env = "BOUNCEMAP_SUBMIT_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Print the sweep id and return instead of following its progress.
    #[arg(long)]
    pub detach: bool,
}

#[derive(Args, Debug)]
pub struct StatusArgs {
    /// A sweep id (default: all sweeps).
    pub id: Option<i64>,
    #[arg(long, default_value = "http://127.0.0.1:8470")]
    pub server: String,
    #[arg(long, env = "BOUNCEMAP_SUBMIT_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,sqlx=warn,hyper=warn"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().context("tokio runtime")
}

pub fn serve(a: ServeArgs) -> Result<()> {
    for (name, v) in [("--lease-s", a.lease_s), ("--retry-backoff-s", a.retry_backoff_s)] {
        if !(v.is_finite() && v > 0.0) {
            bail!("{name} must be > 0, got {v}");
        }
    }
    if a.max_attempts < 1 {
        bail!("--max-attempts must be >= 1, got {}", a.max_attempts);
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
    };
    runtime()?.block_on(server::serve(cfg))?;
    Ok(())
}

pub fn work(a: WorkArgs) -> Result<()> {
    if let Some(g) = &a.gpus {
        bail!("--gpus {g}: the GPU backend is not built yet; run with --cpu");
    }
    if a.runners == 0 || a.runners > 256 {
        bail!("--runners must lie in [1, 256], got {}", a.runners);
    }
    if !(a.checkpoint_every_s.is_finite() && a.checkpoint_every_s > 0.0) {
        bail!("--checkpoint-every-s must be > 0, got {}", a.checkpoint_every_s);
    }
    init_tracing();
    if !a.cpu {
        tracing::info!("no GPU backend in this build: running on the CPU (--cpu)");
    }
    let mut cfg = worker::Config::new(&a.server);
    cfg.token = a.token.filter(|t| !t.is_empty());
    cfg.cpu_runners = a.runners;
    cfg.threads = a.threads;
    if let Some(n) = a.name {
        cfg.name = n;
    }
    cfg.work_dir = a.work_dir;
    cfg.checkpoint_every_s = a.checkpoint_every_s;
    cfg.exit_when_idle_s = a.exit_when_idle_s;
    runtime()?.block_on(worker::run(cfg))
}

fn client(token: &Option<String>) -> Result<reqwest::Client> {
    let mut headers = reqwest::header::HeaderMap::new();
    if let Some(t) = token.as_ref().filter(|t| !t.is_empty()) {
        headers.insert(reqwest::header::AUTHORIZATION, format!("Bearer {t}").parse().context("--token")?);
    }
    Ok(reqwest::Client::builder().default_headers(headers).build()?)
}

async fn answer(resp: reqwest::Response) -> Result<serde_json::Value> {
    let status = resp.status();
    let text = resp.text().await?;
    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or(serde_json::Value::String(text));
    if !status.is_success() {
        let msg = v["error"].as_str().map(String::from).unwrap_or_else(|| v.to_string());
        bail!("{status}: {msg}");
    }
    Ok(v)
}

pub fn submit(a: SubmitArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.sweep).with_context(|| format!("reading {}", a.sweep.display()))?;
    // Check here first: the same errors as the coordinator's, without a round trip.
    let spec = wire::SweepSpec::from_json(&text).map_err(|e| anyhow::anyhow!("{}: {e}", a.sweep.display()))?;
    if let Err(errs) = spec.enumerate() {
        let list: Vec<String> = errs.iter().map(|e| format!("  {e}")).collect();
        bail!("{}:\n{}", a.sweep.display(), list.join("\n"));
    }
    let base = a.server.trim_end_matches('/').to_string();
    runtime()?.block_on(async {
        let c = client(&a.token)?;
        let created = answer(
            c.post(format!("{base}/api/v1/sweeps"))
                .header("content-type", "application/json")
                .body(text)
                .send()
                .await
                .with_context(|| format!("coordinator {base}"))?,
        )
        .await?;
        let id = created["id"].as_i64().context("the coordinator's answer has no id")?;
        println!("{}", serde_json::to_string(&created)?);
        if a.detach {
            return Ok(());
        }
        follow(&c, &base, id).await
    })
}

/// A progress bar until the sweep is finished.
async fn follow(c: &reqwest::Client, base: &str, id: i64) -> Result<()> {
    let tty = std::io::stderr().is_terminal();
    let mut last = String::new();
    loop {
        let s: wire::SweepStatus =
            serde_json::from_value(answer(c.get(format!("{base}/api/v1/sweeps/{id}")).send().await?).await?)?;
        let k = &s.counts;
        let frac = s.collisions_done as f64 / s.collisions_total.max(1) as f64;
        let width = 30;
        let filled = (frac * width as f64).round() as usize;
        let eta = s.eta_s.map(|e| format!("ETA {:.0} s", e)).unwrap_or_else(|| "ETA –".into());
        let line = format!(
            "sweep {id} [{}{}] {}/{} collisions  running {}  queued {}  waiting {}  failed {}  dead {}  {eta}",
            "#".repeat(filled),
            "-".repeat(width - filled),
            s.collisions_done,
            s.collisions_total,
            k.leased,
            k.queued,
            k.waiting,
            k.failed,
            k.dead
        );
        if tty {
            eprint!("\r{line}   ");
        } else if line != last {
            eprintln!("{line}");
        }
        last = line;
        if s.finished {
            if tty {
                eprintln!();
            }
            println!("{}", serde_json::to_string(&s)?);
            if k.dead > 0 {
                bail!("sweep {id} finished with {} dead job(s); see `bouncemap status {id}`", k.dead);
            }
            return Ok(());
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
}

pub fn status(a: StatusArgs) -> Result<()> {
    let base = a.server.trim_end_matches('/').to_string();
    runtime()?.block_on(async {
        let c = client(&a.token)?;
        let url = match a.id {
            Some(id) => format!("{base}/api/v1/sweeps/{id}"),
            None => format!("{base}/api/v1/sweeps"),
        };
        let v = answer(c.get(&url).send().await.with_context(|| format!("coordinator {base}"))?).await?;
        println!("{}", serde_json::to_string_pretty(&v)?);
        Ok(())
    })
}
