//! The coordinator's disk (issue 37, "nothing acknowledged that is not on disk"): what a
//! full disk looks like in each write path, the writer connection kept out of a
//! transaction that an error left open, the free-space watch behind `/health` and the
//! submit refusal, and the one-coordinator-per-data-dir lock.
//!
//! The rule: a write that did not reach the disk is answered 503 with Retry-After, never
//! 400 (a worker keeps what a 5xx refused and sends it again; a 4xx it sets aside for
//! good) and never an acknowledgement.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};

/// SQLite's primary result codes that mean the disk refused a write: `SQLITE_IOERR` (10,
/// with its extended codes) and `SQLITE_FULL` (13).
const SQLITE_IOERR: i64 = 10;
const SQLITE_FULL: i64 = 13;

/// Whether a database error means "the disk refused the write" (full, or an I/O error):
/// a fault of the coordinator's storage, not of the request.
pub fn is_storage_error(e: &sqlx::Error) -> bool {
    match e {
        sqlx::Error::Database(d) => {
            d.code().and_then(|c| c.parse::<i64>().ok()).is_some_and(|c| matches!(c & 0xff, SQLITE_IOERR | SQLITE_FULL))
        }
        sqlx::Error::Io(e) => is_no_space(e),
        _ => false,
    }
}

/// Whether a file error means the disk (or the quota) is full.
pub fn is_no_space(e: &std::io::Error) -> bool {
    matches!(e.kind(), std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded)
        || matches!(e.raw_os_error(), Some(libc::ENOSPC) | Some(libc::EDQUOT))
}

/// The writer connection goes back to the pool only outside a transaction, as SQLite and
/// sqlx both see it. After `SQLITE_FULL` SQLite may have rolled the transaction back by
/// itself, or kept it open after a failed `COMMIT`; either way sqlx's own count of open
/// transactions and SQLite's can part, and the next `begin()` then nests a savepoint in a
/// transaction that is never committed: claims and results answered 200 that no reader
/// and no restart ever saw (issue 37). Such a connection is closed (closing rolls back
/// whatever is open) and the pool opens a fresh one on the next request. A request whose
/// client disconnects mid-transaction (hyper drops its handler; sqlx's rollback of the
/// dropped transaction has not run yet) comes back the same way, and is closed the same
/// way: the Slurm test's requeue, killing workers while they upload checkpoints, shows it.
///
/// A transaction a handler drops without committing (an early return: a claim that finds
/// no job, a heartbeat of a cancelled job) has only *queued* its rollback on the
/// connection's worker; read at once, the depth still counted it, and every idle claim
/// closed the writer with this warning, once a second per idle worker. A ping first lets
/// the queued rollback run (the worker takes commands in order), so only a connection
/// whose transaction state really parted is closed.
pub async fn writer_is_clean(conn: &mut sqlx::SqliteConnection) -> Result<bool, sqlx::Error> {
    use sqlx::{Connection, TransactionManager};
    conn.ping().await?;
    let depth = sqlx::sqlite::SqliteTransactionManager::get_transaction_depth(conn);
    let mut handle = conn.lock_handle().await?;
    // SAFETY: the handle is locked for this call, so the pointer is a live connection
    // that no other thread uses meanwhile; sqlite3_get_autocommit only reads a flag.
    let autocommit = unsafe { libsqlite3_sys::sqlite3_get_autocommit(handle.as_raw_handle().as_ptr()) } != 0;
    if depth != 0 || !autocommit {
        tracing::warn!(
            "the database writer came back inside a transaction (sqlx depth {depth}, SQLite autocommit {autocommit}) \
             after an error, or after a request whose client went away mid-transaction (a worker killed while it \
             reported): closing it, which rolls back what it held (nothing of it was acknowledged), so nothing \
             later nests inside a transaction that is never committed"
        );
        return Ok(false);
    }
    Ok(true)
}

/// Free bytes for an unprivileged writer on the file system that holds `path`.
pub fn free_bytes(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a NUL-terminated path and `s` a statvfs the call fills.
    if unsafe { libc::statvfs(c.as_ptr(), &mut s) } != 0 {
        return None;
    }
    Some((s.f_bavail as u64).saturating_mul(s.f_frsize as u64))
}

/// How the data dir's free space stands against the two thresholds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DiskLevel {
    Ok,
    /// Below the warning threshold: logged, in `/health` and `/metrics`.
    Low,
    /// Below the refusal threshold: new sweeps are refused (507); workers' results are
    /// still taken while the disk takes them.
    Critical,
}

impl DiskLevel {
    /// Its name in `/health` (`disk.level`).
    pub fn name(self) -> &'static str {
        match self {
            DiskLevel::Ok => "ok",
            DiskLevel::Low => "low",
            DiskLevel::Critical => "critical",
        }
    }
}

/// The data dir's free space, read at most once a second (a `statvfs` is cheap, but a
/// burst of submits need not make thousands).
pub struct DiskWatch {
    dir: PathBuf,
    warn_below: u64,
    refuse_below: u64,
    free: AtomicU64,
    level: AtomicU8,
    read_at_ms: AtomicU64,
}

impl DiskWatch {
    pub fn new(dir: PathBuf, warn_below: u64, refuse_below: u64) -> DiskWatch {
        let w = DiskWatch {
            dir,
            warn_below,
            refuse_below,
            free: AtomicU64::new(u64::MAX),
            level: AtomicU8::new(0),
            read_at_ms: AtomicU64::new(0),
        };
        w.read();
        w
    }

    fn level_of(&self, free: u64) -> DiskLevel {
        if free < self.refuse_below {
            DiskLevel::Critical
        } else if free < self.warn_below {
            DiskLevel::Low
        } else {
            DiskLevel::Ok
        }
    }

    /// Read the free space now; log when the level changes.
    pub fn read(&self) -> (u64, DiskLevel) {
        let free = free_bytes(&self.dir).unwrap_or(u64::MAX);
        let level = self.level_of(free);
        let code = level as u8;
        self.free.store(free, Ordering::Relaxed);
        self.read_at_ms.store(now_ms(), Ordering::Relaxed);
        let before = self.level.swap(code, Ordering::Relaxed);
        if before != code {
            let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
            match level {
                DiskLevel::Ok => tracing::info!("data dir {}: {:.0} MiB free again", self.dir.display(), mib(free)),
                DiskLevel::Low => tracing::warn!(
                    "data dir {}: {:.1} MiB free, below the warning threshold of {:.0} MiB (serve --disk-warn-mib)",
                    self.dir.display(),
                    mib(free),
                    mib(self.warn_below)
                ),
                DiskLevel::Critical => tracing::error!(
                    "data dir {}: {:.1} MiB free, below {:.0} MiB (serve --disk-refuse-mib): new sweeps are refused \
                     until space is freed",
                    self.dir.display(),
                    mib(free),
                    mib(self.refuse_below)
                ),
            }
        }
        (free, level)
    }

    /// The last reading, refreshed when it is older than a second.
    pub fn now(&self) -> (u64, DiskLevel) {
        if now_ms().saturating_sub(self.read_at_ms.load(Ordering::Relaxed)) > 1000 {
            return self.read();
        }
        let free = self.free.load(Ordering::Relaxed);
        (free, self.level_of(free))
    }

    pub fn thresholds(&self) -> (u64, u64) {
        (self.warn_below, self.refuse_below)
    }
}

fn now_ms() -> u64 {
    (crate::now() * 1000.0) as u64
}

/// The exclusive lock on a data dir (`coordinator.lock`, holding the pid): held while the
/// coordinator runs, released by the kernel when the process ends however it ends.
#[derive(Debug)]
pub struct DirLock {
    _file: std::fs::File,
}

/// Take the data dir's lock, or say which process holds it.
pub fn lock_data_dir(dir: &Path) -> Result<DirLock, String> {
    use std::os::unix::io::AsRawFd;
    let path = dir.join("coordinator.lock");
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    // SAFETY: a valid open descriptor; flock takes no pointers.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let holder = std::fs::read_to_string(&path).unwrap_or_default();
        let holder = holder.trim();
        return Err(format!(
            "another coordinator already serves data dir {} (pid {}, from {}); only one may open its database",
            dir.display(),
            if holder.is_empty() { "unknown" } else { holder },
            path.display()
        ));
    }
    let _ = file.set_len(0);
    let _ = writeln!(file, "{}", std::process::id());
    let _ = file.sync_all();
    Ok(DirLock { _file: file })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A transaction dropped uncommitted (a claim that found no job) leaves the one
    /// writer connection in the pool, its write rolled back: it was closed and reopened
    /// with a warning on every idle claim, once a second per idle worker.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_dropped_transaction_rolls_back_and_keeps_the_writer() {
        let pool = sqlx::sqlite::SqlitePoolOptions::new()
            .max_connections(1)
            .after_release(|conn, _| Box::pin(async move { writer_is_clean(conn).await }))
            .connect("sqlite::memory:")
            .await
            .unwrap();
        sqlx::query("CREATE TABLE t (x INTEGER)").execute(&pool).await.unwrap();
        for _ in 0..200 {
            // As a claim that finds no job: a write, then an UPDATE … RETURNING of no row.
            let mut tx = pool.begin().await.unwrap();
            sqlx::query("INSERT INTO t VALUES (1)").execute(&mut *tx).await.unwrap();
            let none: Option<i64> = sqlx::query_scalar("UPDATE t SET x = 2 WHERE x = 3 RETURNING x")
                .fetch_optional(&mut *tx)
                .await
                .unwrap();
            assert_eq!(none, None);
            drop(tx);
        }
        // In memory, a closed connection would take the table with it: it is there, empty.
        let n: i64 = sqlx::query_scalar("SELECT count(*) FROM t").fetch_one(&pool).await.unwrap();
        assert_eq!(n, 0, "the dropped transactions' rows are rolled back");
        assert_eq!(pool.size(), 1);
    }

    #[test]
    fn a_second_lock_on_a_data_dir_is_refused_naming_the_first_pid() {
        let d = std::env::temp_dir().join(format!("bouncemap-lock-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let first = lock_data_dir(&d).unwrap();
        let e = lock_data_dir(&d).unwrap_err();
        assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
        drop(first);
        // Released with its holder.
        let _again = lock_data_dir(&d).unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn the_disk_levels_follow_the_thresholds() {
        let w = DiskWatch::new(std::env::temp_dir(), 100, 10);
        assert_eq!(w.level_of(5), DiskLevel::Critical);
        assert_eq!(w.level_of(50), DiskLevel::Low);
        assert_eq!(w.level_of(500), DiskLevel::Ok);
        assert!(free_bytes(&std::env::temp_dir()).is_some_and(|b| b > 0));
        assert!(is_no_space(&std::io::Error::from_raw_os_error(libc::ENOSPC)));
        assert!(!is_no_space(&std::io::Error::from_raw_os_error(libc::EACCES)));
    }
}
