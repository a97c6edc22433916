//! The bouncemap coordinator (DESIGN.md, "The coordinator"): sweeps become jobs in
//! SQLite, workers claim them over HTTP under leases, results and artifacts come back.
//! Only this crate touches the database.

mod api;
mod db;
mod map;
pub mod plot;

use axum::Router;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::SqlitePool;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, Notify};

pub use api::router;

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
        let path = cfg.db.clone().unwrap_or_else(|| cfg.data_dir.join("bouncemap.sqlite"));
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
        let db = SqlitePoolOptions::new().max_connections(1).connect_with(opts.clone()).await.map_err(err)?;
        sqlx::migrate!("../migrations").run(&db).await?;
        let read = SqlitePoolOptions::new().max_connections(4).connect_with(opts.read_only(true)).await.map_err(err)?;
        let (events, _) = broadcast::channel(4096);
        Ok(AppState { db, read, cfg: Arc::new(cfg), notify: Arc::new(Notify::new()), events })
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Insert `n` no-op jobs (queue benchmarks and protocol tests).
    pub async fn insert_noop_jobs(&self, n: usize) -> Result<(), sqlx::Error> {
        db::insert_noop_jobs(self, n).await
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

/// Look for expired leases forever.
pub fn spawn_reaper(state: AppState) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let every = Duration::from_secs_f64(state.cfg.reap_every_s.max(0.05));
        loop {
            tokio::time::sleep(every).await;
            match db::reap_expired(&state).await {
                Ok(n) if n > 0 => tracing::info!("reclaimed {n} expired lease(s)"),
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
    let app: Router = router(state);
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown_signal())
        .await
        .map_err(|source| StartError::Bind { addr, source })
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
