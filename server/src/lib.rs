//! The bouncemap coordinator (ARCHITECTURE.md, "The sweep runner"): sweeps become jobs in
//! SQLite, workers claim them over HTTP under leases, results and artifacts come back.
//! Only this crate touches the database.

mod api;
mod coalesce;
pub mod csvout;
mod db;
pub mod figure;
pub mod files;
pub mod fuzz;
mod guard;
mod map;
pub mod metrics;
pub mod plot;
mod serve;
pub mod storage;

use axum::Router;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::SqlitePool;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, Notify};

pub use api::router;

/// The longest a request waits for a database connection before it answers 503 with
/// Retry-After (a burst of big submits holds the one writer).
pub const DB_WAIT: Duration = Duration::from_secs(5);

#[derive(Clone, Debug)]
pub struct Config {
    pub bind: SocketAddr,
    pub data_dir: PathBuf,
    /// The database file; default `DATA_DIR/bouncemap.sqlite`.
    pub db: Option<PathBuf>,
    pub submit_token: Option<String>,
    pub worker_token: Option<String>,
    /// A lease lasts this long after the claim or the last heartbeat.
    pub lease_s: f64,
    /// A failed job waits `retry_backoff_s · 2^(attempt − 1)` before it is retried.
    pub retry_backoff_s: f64,
    /// After this many attempts a job is dead.
    pub max_attempts: i64,
    /// Expired leases are looked for this often.
    pub reap_every_s: f64,
    /// Host names this coordinator answers to besides loopback names and IP addresses
    /// (`--public-name`; e.g. `coordinator` in docker compose).
    pub public_names: Vec<String>,
    /// Artifacts no job refers to are removed once this old (s).
    pub artifact_retention_s: f64,
    /// Checkpoint files no job names and unfinished uploads are removed once this old (s).
    pub orphan_grace_s: f64,
    /// Most bytes the stored artifacts may take together (`--artifact-quota-gib`): an
    /// upload past it is refused with 507 until retention frees room (unreferenced
    /// uploads had no bound but the disk).
    pub artifact_quota_bytes: u64,
    /// Below this many free bytes on the data dir's disk the coordinator warns (log,
    /// `/health`, `/metrics`; `--disk-warn-mib`).
    pub disk_warn_bytes: u64,
    /// Below this many it refuses new sweeps with 507 (`--disk-refuse-mib`).
    pub disk_refuse_bytes: u64,
    /// Most open connections (`--max-connections`; default: the open-file limit less
    /// 128 kept for the database and files). Past it, the oldest connection that has no
    /// request in flight is closed to make room, so a crowd of slow clients cannot
    /// keep a worker's claim out.
    pub max_connections: Option<usize>,
    /// A client has this long to send a request's headers, on a new connection and
    /// between the requests of a kept-alive one (`--header-timeout-s`).
    pub header_timeout_s: f64,
    /// Renders (PNG, SVG) at a time; more wait for a turn (`RENDER_WAIT`), then 503.
    pub renders: usize,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            bind: "127.0.0.1:8470".parse().unwrap(),
            data_dir: PathBuf::from("bouncemap-data"),
            db: None,
            submit_token: None,
            worker_token: None,
            lease_s: 60.0,
            retry_backoff_s: 10.0,
            max_attempts: 5,
            reap_every_s: 2.0,
            public_names: Vec::new(),
            artifact_retention_s: 7.0 * 86400.0,
            orphan_grace_s: 3600.0,
            artifact_quota_bytes: 200 << 30,
            disk_warn_bytes: 2 << 30,
            disk_refuse_bytes: 256 << 20,
            max_connections: None,
            header_timeout_s: 10.0,
            renders: 2,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(
        "refusing to bind {0} beyond loopback without both tokens: give --submit-token and --worker-token \
         (or BOUNCEMAP_SUBMIT_TOKEN and BOUNCEMAP_WORKER_TOKEN), or bind 127.0.0.1"
    )]
    OpenBeyondLoopback(SocketAddr),
    #[error("{0}")]
    Locked(String),
    #[error("data dir {path}: {source}")]
    DataDir { path: PathBuf, source: std::io::Error },
    #[error("database {path}: {source}")]
    Db { path: PathBuf, source: sqlx::Error },
    #[error("database migrations: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("binding {addr}: {source}")]
    Bind { addr: SocketAddr, source: std::io::Error },
}

/// A live event (server-sent): `job` or `sweep`, with a JSON payload.
#[derive(Clone, Debug)]
pub struct Event {
    pub kind: &'static str,
    pub sweep_ids: Vec<i64>,
    pub data: serde_json::Value,
}

#[derive(Clone)]
pub struct AppState {
    pub(crate) db: SqlitePool,
    pub(crate) read: SqlitePool,
    pub(crate) cfg: Arc<Config>,
    pub(crate) notify: Arc<Notify>,
    pub(crate) events: broadcast::Sender<Event>,
    /// Set once on shutdown: event streams end and long-poll claims return.
    pub(crate) shutdown: tokio::sync::watch::Sender<bool>,
    /// What `/metrics` reports.
    pub(crate) metrics: Arc<metrics::Metrics>,
    /// One sweep submission at a time waits for the writer: a burst of big submits
    /// queues here, not in the writer's queue, so a claim or a heartbeat waits behind at
    /// most one submission's insert (20 parallel 20,000-collision submits kept claims
    /// waiting 30 s, then answered 500).
    pub(crate) submit_gate: Arc<tokio::sync::Semaphore>,
    /// Parallel reads of one sweep's cells share one query (`coalesce`).
    pub(crate) cells: Arc<coalesce::Coalesce<i64, db::SweepCells>>,
    /// The data dir's free space against the warning and refusal thresholds.
    pub(crate) disk: Arc<storage::DiskWatch>,
    /// Renders at a time (`Config::renders`): each PNG holds its pixmap and encoder.
    pub(crate) render_gate: Arc<tokio::sync::Semaphore>,
    /// One coordinator per data dir: held as long as any clone of this state lives.
    _lock: Arc<Vec<storage::DirLock>>,
}

pub(crate) fn now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

impl AppState {
    /// Open (and migrate) the database and the data dir.
    pub async fn open(cfg: Config) -> Result<AppState, StartError> {
        if !cfg.bind.ip().is_loopback() && (cfg.submit_token.is_none() || cfg.worker_token.is_none()) {
            return Err(StartError::OpenBeyondLoopback(cfg.bind));
        }
        for sub in ["", "artifacts", "checkpoints"] {
            let p = cfg.data_dir.join(sub);
            std::fs::create_dir_all(&p).map_err(|source| StartError::DataDir { path: p.clone(), source })?;
        }
        // One coordinator per data dir (and per database, where it lies elsewhere): a
        // second one would race the first for the one writer ("database is locked").
        let mut locks = vec![storage::lock_data_dir(&cfg.data_dir).map_err(StartError::Locked)?];
        let path = cfg.db.clone().unwrap_or_else(|| cfg.data_dir.join("bouncemap.sqlite"));
        if let Some(parent) = cfg.db.as_ref().and_then(|p| p.parent()).filter(|p| *p != cfg.data_dir) {
            let parent = if parent.as_os_str().is_empty() { std::path::Path::new(".") } else { parent };
            locks.push(storage::lock_data_dir(parent).map_err(StartError::Locked)?);
        }
        let opts = SqliteConnectOptions::new()
            .filename(&path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true);
        let err = |source| StartError::Db { path: path.clone(), source };
        // One writer connection: SQLite has one writer anyway, and this makes every
        // claim a plain serial transaction. Readers (WAL) go through their own pool.
        // A request waits at most `DB_WAIT` for a connection, then answers 503 with
        // Retry-After (not a 500 after sqlx's default 30 s, longer than a short lease).
        // A connection an error left inside a transaction is closed, not reused
        // (`storage::writer_is_clean`).
        let db = SqlitePoolOptions::new()
            .max_connections(1)
            .acquire_timeout(DB_WAIT)
            .after_release(|conn, _| Box::pin(async move { storage::writer_is_clean(conn).await }))
            .connect_with(opts.clone())
            .await
            .map_err(err)?;
        sqlx::migrate!("../migrations").run(&db).await?;
        let read = SqlitePoolOptions::new()
            .max_connections(4)
            .acquire_timeout(DB_WAIT)
            .connect_with(opts.read_only(true))
            .await
            .map_err(err)?;
        let disk = Arc::new(storage::DiskWatch::new(cfg.data_dir.clone(), cfg.disk_warn_bytes, cfg.disk_refuse_bytes));
        let render_gate = Arc::new(tokio::sync::Semaphore::new(cfg.renders.max(1)));
        let (events, _) = broadcast::channel(4096);
        let (shutdown, _) = tokio::sync::watch::channel(false);
        Ok(AppState {
            db,
            read,
            cfg: Arc::new(cfg),
            notify: Arc::new(Notify::new()),
            events,
            shutdown,
            metrics: Default::default(),
            submit_gate: Arc::new(tokio::sync::Semaphore::new(1)),
            cells: Arc::default(),
            disk,
            render_gate,
            _lock: Arc::new(locks),
        })
    }

    /// Begin shutting down: server-sent event streams end and long-poll claims return,
    /// so a graceful shutdown does not wait for an open page.
    pub fn begin_shutdown(&self) {
        self.shutdown.send_replace(true);
        self.notify.notify_waiters();
    }

    /// Resolves once `begin_shutdown` was called.
    pub(crate) fn shutting_down(&self) -> impl std::future::Future<Output = ()> + Send + 'static {
        let mut rx = self.shutdown.subscribe();
        async move {
            let _ = rx.wait_for(|v| *v).await;
        }
    }

    /// Apply the retention rule now (docs/runner.md, "Storage").
    pub async fn apply_retention(&self) -> Result<files::Retention, sqlx::Error> {
        db::apply_retention(self).await
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The read-only pool (tests and benchmarks inspect the database through it).
    pub fn read_pool(&self) -> &SqlitePool {
        &self.read
    }

    /// Insert `n` no-op jobs (queue benchmarks and protocol tests).
    pub async fn insert_noop_jobs(&self, n: usize) -> Result<(), sqlx::Error> {
        db::insert_noop_jobs(self, n).await
    }

    /// One refinement round of an adaptive sweep (as at start): the cells it added.
    pub async fn refine_round(&self, sweep_id: i64) -> Result<usize, sqlx::Error> {
        db::refine(self, sweep_id).await
    }

    /// Jobs per state over the whole database.
    pub async fn state_counts(&self) -> Result<wire::StateCounts, sqlx::Error> {
        db::counts(&self.read, None).await
    }

    /// Attempts that ended `succeeded` per job (a duplicate would show as 2).
    pub async fn max_successes_per_job(&self) -> Result<i64, sqlx::Error> {
        let (n,): (Option<i64>,) = sqlx::query_as(
            "SELECT MAX(c) FROM (SELECT COUNT(*) AS c FROM attempts WHERE outcome = 'succeeded' GROUP BY job_id)",
        )
        .fetch_one(&self.read)
        .await?;
        Ok(n.unwrap_or(0))
    }
}

/// Look for expired leases forever; apply the retention rule at start and every 10 min.
pub fn spawn_reaper(state: AppState) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let every = Duration::from_secs_f64(state.cfg.reap_every_s.max(0.05));
        let mut last_retention: Option<tokio::time::Instant> = None;
        match db::refine_all(&state).await {
            Ok(n) if n > 0 => tracing::info!("refinement at start: {n} cell(s) split"),
            Ok(_) => {}
            Err(e) => tracing::warn!("refinement at start: {e}"),
        }
        loop {
            if last_retention.is_none_or(|t| t.elapsed() > Duration::from_secs(600)) {
                match db::apply_retention(&state).await {
                    Ok(r) if r.checkpoints_removed + r.temporaries_removed > 0 || !r.artifacts_removed.is_empty() => {
                        tracing::info!(
                            "retention: removed {} checkpoint(s), {} temporary upload(s), {} artifact(s)",
                            r.checkpoints_removed,
                            r.temporaries_removed,
                            r.artifacts_removed.len()
                        )
                    }
                    Ok(_) => {}
                    Err(e) => tracing::warn!("retention: {e}"),
                }
                last_retention = Some(tokio::time::Instant::now());
            }
            tokio::time::sleep(every).await;
            state.disk.read(); // logs when the free space crosses a threshold
            match db::reap_expired(&state).await {
                Ok(n) if n > 0 => {
                    state.metrics.leases_expired(n);
                    tracing::info!("reclaimed {n} expired lease(s)")
                }
                Ok(_) => {}
                Err(e) => tracing::warn!("reaping expired leases: {e}"),
            }
        }
    })
}

/// Bind, print the address, and serve until Ctrl-C or SIGTERM.
pub async fn serve(cfg: Config) -> Result<(), StartError> {
    let state = AppState::open(cfg.clone()).await?;
    let listener =
        tokio::net::TcpListener::bind(cfg.bind).await.map_err(|source| StartError::Bind { addr: cfg.bind, source })?;
    let addr = listener.local_addr().map_err(|source| StartError::Bind { addr: cfg.bind, source })?;
    // The first line on stdout is the address (scripts and tests read it).
    println!("bouncemap coordinator listening on http://{addr}");
    tracing::info!("database {}", cfg.db.clone().unwrap_or_else(|| cfg.data_dir.join("bouncemap.sqlite")).display());
    spawn_reaper(state.clone());
    serve_on(listener, state, shutdown_signal()).await.map_err(|source| StartError::Bind { addr, source })
}

/// Serve `state` on `listener` until `signal` completes; then end the event streams
/// and long polls, and stop within 5 s even if a client holds a connection open. The
/// connections are capped and their headers timed (`serve::run`).
pub async fn serve_on(
    listener: tokio::net::TcpListener,
    state: AppState,
    signal: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let st = state.clone();
    let cap = state.cfg.max_connections.unwrap_or_else(serve::default_max_connections);
    let header_timeout = Duration::from_secs_f64(state.cfg.header_timeout_s.clamp(0.1, 3600.0));
    let app: Router = router(state);
    serve::run(
        listener,
        app,
        cap,
        header_timeout,
        signal,
        move || {
            tracing::info!("shutting down: closing event streams and long polls");
            st.begin_shutdown();
        },
        Duration::from_secs(5),
    )
    .await
}

pub async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).expect("SIGTERM handler");
        tokio::select! { _ = ctrl_c => {}, _ = term.recv() => {} }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}
