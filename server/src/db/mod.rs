//! Every database statement of the coordinator, by concern: `sweeps` (creating,
//! cancelling, retrying), `leases` (claim, heartbeat, checkpoints, results, failures,
//! hand-backs, the reaper), `artifacts` (stored files, the ledger's place, retention)
//! and `reads` (counts, status, job detail, the map's rows). Writes go through the one
//! writer connection (`AppState::db`), each state change in one transaction. The
//! helpers every concern shares (events, dependents) are here.

mod artifacts;
mod leases;
mod reads;
mod sweeps;

pub use artifacts::*;
pub use leases::*;
pub use reads::*;
pub use sweeps::*;

/// Stored rows this build could not read (`reads::unreadable`), since the coordinator
/// started: `/metrics`' `bouncemap_unreadable_rows_total`.
pub static UNREADABLE_ROWS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

use crate::{now, AppState, Event};
use serde_json::{json, Value};
use sqlx::{Row, SqlitePool};
use wire::{
    AttemptOutcome, Claim, ClaimRequest, JobKind, JobResult, JobSpec, JobState, StateCounts, SweepCreated, SweepSpec,
};

/// Why a worker request was refused.
#[derive(Debug)]
pub enum Refused {
    /// The token is not the job's current lease (stale or unknown): 409.
    Stale(String),
    /// The request is malformed for this job: 400.
    Bad(String),
    NotFound(String),
    Db(sqlx::Error),
}

impl From<sqlx::Error> for Refused {
    fn from(e: sqlx::Error) -> Self {
        Refused::Db(e)
    }
}

/// The sweeps a job belongs to: a collision's own, or (aggregates are shared) a lookup.
async fn job_sweeps(
    conn: &mut sqlx::SqliteConnection,
    id: i64,
    kind: JobKind,
    sweep_id: Option<i64>,
) -> Result<Vec<i64>, sqlx::Error> {
    match kind {
        JobKind::Aggregate => sweeps_of(conn, id).await,
        JobKind::Collision | JobKind::Noop => Ok(sweep_id.into_iter().collect()),
    }
}

fn emit_job(state: &AppState, job_id: i64, sweep_ids: Vec<i64>, job_state: JobState, extra: Value) {
    if state.events.receiver_count() == 0 {
        return; // nobody listening: no JSON to build
    }
    let mut data = json!({"job_id": job_id, "state": job_state, "sweep_ids": sweep_ids});
    if let (Some(d), Value::Object(e)) = (data.as_object_mut(), extra) {
        d.extend(e);
    }
    let _ = state.events.send(Event { kind: "job", sweep_ids, data });
}

fn emit_sweep(state: &AppState, sweep_id: i64, event: &str) {
    let data = json!({"sweep_id": sweep_id, "event": event});
    let _ = state.events.send(Event { kind: "sweep", sweep_ids: vec![sweep_id], data });
}

async fn sweeps_of(conn: &mut sqlx::SqliteConnection, job_id: i64) -> Result<Vec<i64>, sqlx::Error> {
    let rows: Vec<(i64,)> =
        sqlx::query_as("SELECT sweep_id FROM sweep_jobs WHERE job_id = ?").bind(job_id).fetch_all(conn).await?;
    Ok(rows.into_iter().map(|r| r.0).collect())
}

/// Queue the waiting dependents of `dep` whose dependencies all succeeded.
async fn release_dependents(conn: &mut sqlx::SqliteConnection, dep: i64, t: f64) -> Result<u64, sqlx::Error> {
    let r = sqlx::query(
        "UPDATE jobs SET state = 'queued', updated_at = ?1
         WHERE state = 'waiting' AND id IN (SELECT job_id FROM job_deps WHERE dep_id = ?2)
           AND NOT EXISTS (SELECT 1 FROM job_deps d JOIN jobs j ON j.id = d.dep_id
                           WHERE d.job_id = jobs.id AND j.state != 'succeeded')",
    )
    .bind(t)
    .bind(dep)
    .execute(conn)
    .await?;
    Ok(r.rows_affected())
}

/// Mark the waiting dependents of a dead job dead.
async fn kill_dependents(conn: &mut sqlx::SqliteConnection, dep: i64, t: f64) -> Result<(), sqlx::Error> {
    sqlx::query(
        "UPDATE jobs SET state = 'dead', updated_at = ?1, dead_because_of = ?2,
                error = 'dependency job ' || ?2 || ' is dead: ' || COALESCE((SELECT error FROM jobs WHERE id = ?2), '')
         WHERE state IN ('waiting', 'queued') AND id IN (SELECT job_id FROM job_deps WHERE dep_id = ?2)",
    )
    .bind(t)
    .bind(dep)
    .execute(conn)
    .await?;
    Ok(())
}

/// This crate's Rust sources (the SQL tests read them).
#[cfg(test)]
fn source_files() -> Vec<std::path::PathBuf> {
    let mut files = Vec::new();
    let mut dirs = vec![std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/src"))];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                files.push(p);
            }
        }
    }
    files
}

#[cfg(test)]
mod tests {
    use super::source_files;
    use std::collections::BTreeSet;

    /// The words an SQL statement compares `column` with (`state = 'leased'`,
    /// `j.state IN ('dead', 'failed')`, `SET outcome = 'expired'`), in this source.
    fn literals(src: &str, column: &str) -> Vec<String> {
        let mut out = Vec::new();
        let b = src.as_bytes();
        let mut from = 0;
        while let Some(k) = src[from..].find(column) {
            let at = from + k;
            from = at + column.len();
            let before_ok = at == 0 || !(b[at - 1].is_ascii_alphanumeric() || b[at - 1] == b'_');
            let after = &src[from..];
            if !before_ok || after.starts_with(|c: char| c.is_ascii_alphanumeric() || c == '_') {
                continue;
            }
            let rest = after.trim_start();
            let rest = if let Some(r) = rest.strip_prefix("!=").or_else(|| rest.strip_prefix('=')) {
                r.trim_start()
            } else if let Some(r) = rest.strip_prefix("NOT IN").or_else(|| rest.strip_prefix("IN")) {
                r.trim_start()
            } else {
                continue;
            };
            let list = if let Some(r) = rest.strip_prefix('(') {
                &r[..r.find(')').unwrap_or(0)]
            } else if let Some(r) = rest.strip_prefix('\'') {
                &rest[..r.find('\'').map_or(0, |e| e + 2)]
            } else {
                continue;
            };
            for w in list.split(',') {
                let w = w.trim();
                if let Some(w) = w.strip_prefix('\'').and_then(|w| w.strip_suffix('\'')) {
                    out.push(w.to_string());
                }
            }
        }
        out
    }

    /// The SQL names job states, kinds and outcomes as text; every such word is a word of
    /// `wire`'s vocabulary, so renaming or removing one fails here, not in a silently
    /// empty query (ARCHITECTURE.md, "One vocabulary").
    #[test]
    fn the_sql_names_only_words_of_the_vocabulary() {
        let files = source_files();
        let names = |all: &[&'static str]| all.iter().copied().collect::<BTreeSet<&str>>();
        let states = names(&wire::JobState::ALL.iter().map(|s| s.name()).collect::<Vec<_>>());
        let kinds = names(&wire::JobKind::ALL.iter().map(|s| s.name()).collect::<Vec<_>>());
        let outcomes: BTreeSet<&str> = wire::Outcome::ALL
            .iter()
            .map(|o| o.name())
            .chain(wire::AttemptOutcome::ALL.iter().map(|o| o.name()))
            .collect();
        let mut seen = 0;
        for f in &files {
            let mut src = std::fs::read_to_string(f).unwrap();
            // This test's own examples are not SQL.
            if f.ends_with("db/mod.rs") {
                src.truncate(src.find("mod tests {").unwrap());
            }
            for (column, allowed) in [("state", &states), ("kind", &kinds), ("outcome", &outcomes)] {
                for w in literals(&src, column) {
                    assert!(
                        allowed.contains(w.as_str()),
                        "{}: {column} compared with '{w}', not a word of wire",
                        f.display()
                    );
                    seen += 1;
                }
            }
        }
        // The scan finds what is there (some 80 literals as of this writing).
        assert!(seen > 50, "only {seen} literals found: the scan is broken");
        assert_eq!(
            literals("SET state = 'dead', x WHERE j.state IN ('a', 'b') AND kind != 'c'", "state"),
            ["dead", "a", "b"]
        );
    }
}

#[cfg(test)]
mod paths {
    use serde_json::Value;

    /// Every `'$.…'` JSON path in this crate's SQL (a `json_extract`, `->`, `json_remove`
    /// or `json_type` into a stored result, job spec or sweep grid).
    fn sql_paths() -> Vec<(String, String)> {
        let mut out = Vec::new();
        for p in super::source_files() {
            let mut src = std::fs::read_to_string(&p).unwrap();
            if p.ends_with("db/mod.rs") {
                src.truncate(src.find("mod paths {").unwrap());
            }
            for quote in ['\'', '"'] {
                let open = format!("{quote}$.");
                let mut from = 0;
                while let Some(k) = src[from..].find(&open) {
                    let start = from + k + open.len();
                    let len = src[start..].find(quote).unwrap_or(0);
                    from = start + len;
                    let path = &src[start..start + len];
                    // A path made at run time (`'$.{f}'`) is checked where it is made.
                    if !path.is_empty() && !path.contains('{') {
                        out.push((p.display().to_string(), path.to_string()));
                    }
                }
            }
        }
        out
    }

    fn has(doc: &Value, path: &str) -> bool {
        path.split('.').try_fold(doc, |v, key| v.get(key)).is_some()
    }

    /// A typo in a JSON path of the SQL (`'$.provenance.dt'`) reads NULL without an
    /// error; here every path must be a key of a full result, a job spec, a stored grid
    /// or a heartbeat's progress (issue 39). Aggregate results' `summary.…` keys are the kernel's `Structure`'s,
    /// which the server does not link; `tests/runner.rs` reads them end to end.
    #[test]
    fn every_json_path_in_the_sql_is_a_key_of_what_it_reads() {
        let result = serde_json::to_value(wire::result_fields::full_example()).unwrap();
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/sweeps/");
        let spec = wire::SweepSpec::from_json(&std::fs::read_to_string(format!("{root}tiny.json")).unwrap()).unwrap();
        let en = spec.enumerate().unwrap();
        let job = serde_json::to_value(super::collision_job(&spec, &en.samples, &en.cells[0])).unwrap();
        let adaptive =
            wire::SweepSpec::from_json(&std::fs::read_to_string(format!("{root}adaptive-sizes.json")).unwrap())
                .unwrap();
        let grid = serde_json::to_value(wire::StoredGrid::of(&adaptive, &adaptive.enumerate().unwrap())).unwrap();
        assert!(grid.get("refine").is_some(), "the adaptive example stores a refine");
        // A heartbeat's progress (`jobs.progress`, a `wire::Progress`).
        let progress = serde_json::to_value(wire::Progress::default()).unwrap();
        let paths = sql_paths();
        assert!(paths.len() > 20, "only {} paths found: the scan is broken", paths.len());
        let mut checked = 0;
        for (file, path) in &paths {
            if path.starts_with("summary.") {
                continue;
            }
            assert!(
                has(&result, path) || has(&job, path) || has(&grid, path) || has(&progress, path),
                "{file}: '$.{path}' is a key of no stored result, job spec, grid or progress"
            );
            checked += 1;
        }
        assert!(checked > 15, "only {checked} paths checked");
    }
}
