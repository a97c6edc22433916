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

use crate::{now, AppState, Event};
use serde_json::{json, Value};
use sqlx::{Row, SqlitePool};
use wire::{Claim, ClaimRequest, JobResult, JobSpec, StateCounts, SweepCreated, SweepSpec};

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
    kind: &str,
    sweep_id: Option<i64>,
) -> Result<Vec<i64>, sqlx::Error> {
    match kind {
        "aggregate" => sweeps_of(conn, id).await,
        _ => Ok(sweep_id.into_iter().collect()),
    }
}

fn emit_job(state: &AppState, job_id: i64, sweep_ids: Vec<i64>, job_state: &str, extra: Value) {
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
