//! Every database statement of the coordinator. Writes go through the one writer
//! connection (`AppState::db`), each state change in one transaction.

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

/// Store a valid sweep and its jobs (aggregate jobs shared with earlier sweeps).
pub async fn create_sweep(state: &AppState, spec: &SweepSpec, text: &str) -> Result<SweepCreated, sqlx::Error> {
    let en = spec.enumerate().expect("validated by the caller");
    let t = now();
    let grid = json!({
        "filling_factors": en.filling_factors,
        "velocities_m_s": en.velocities_m_s,
        "impact_parameters": en.impact_parameters,
        "orientations": spec.orientations,
    });
    let max_attempts = state.cfg.max_attempts;
    let mut tx = state.db.begin().await?;
    let sweep_id: i64 = sqlx::query_scalar(
        "INSERT INTO sweeps (name, spec, grid, priority, created_at) VALUES (?, ?, ?, ?, ?) RETURNING id",
    )
    .bind(&spec.name)
    .bind(text)
    .bind(grid.to_string())
    .bind(spec.priority)
    .bind(t)
    .fetch_one(&mut *tx)
    .await?;
    let mut sample_ids = std::collections::HashMap::new();
    let mut reused = 0u64;
    for (key, recipe) in &en.samples {
        let existing: Option<(i64, String)> = sqlx::query_as("SELECT id, state FROM jobs WHERE sample_key = ?")
            .bind(key)
            .fetch_optional(&mut *tx)
            .await?;
        let id = match existing {
            Some((id, st)) => {
                reused += 1;
                if st == "dead" || st == "cancelled" {
                    sqlx::query(
                        "UPDATE jobs SET state = 'queued', attempts = 0, not_before = 0, error = NULL,
                         cancel_requested = 0, updated_at = ? WHERE id = ?",
                    )
                    .bind(t)
                    .bind(id)
                    .execute(&mut *tx)
                    .await?;
                }
                id
            }
            None => {
                let job = JobSpec::Aggregate { recipe: recipe.clone() };
                sqlx::query_scalar(
                    "INSERT INTO jobs (kind, sample_key, spec, state, priority, backend, precision, max_attempts,
                     created_at, updated_at) VALUES ('aggregate', ?, ?, 'queued', ?, 'cpu', 'f64', ?, ?, ?) RETURNING id",
                )
                .bind(key)
                .bind(serde_json::to_string(&job).unwrap())
                .bind(spec.priority)
                .bind(max_attempts)
                .bind(t)
                .bind(t)
                .fetch_one(&mut *tx)
                .await?
            }
        };
        sqlx::query("INSERT OR IGNORE INTO sweep_jobs (sweep_id, job_id) VALUES (?, ?)")
            .bind(sweep_id)
            .bind(id)
            .execute(&mut *tx)
            .await?;
        sample_ids.insert(key.clone(), id);
    }
    for c in &en.cells {
        let job = JobSpec::Collision(wire::CollisionJob {
            projectile: wire::ArtifactRef { hash: String::new(), recipe: en.samples[&c.projectile].clone() },
            target: wire::ArtifactRef { hash: String::new(), recipe: en.samples[&c.target].clone() },
            velocity_m_s: c.velocity_m_s,
            impact_parameter: c.impact_parameter,
            orientation: c.orientation,
            orientation_seed: c.orientation_seed,
            kernel: spec.kernel.clone(),
            max_time_s: spec.max_time_s,
        });
        let deps = [sample_ids[&c.projectile], sample_ids[&c.target]];
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO jobs (kind, spec, state, priority, backend, precision, sweep_id, phi_index, v_index,
             orientation_index, b_index, max_attempts, created_at, updated_at)
             VALUES ('collision', ?, CASE WHEN (SELECT COUNT(*) FROM jobs WHERE id IN (?, ?) AND state = 'succeeded') = 2
                     THEN 'queued' ELSE 'waiting' END, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
        )
        .bind(serde_json::to_string(&job).unwrap())
        .bind(deps[0])
        .bind(deps[1])
        .bind(spec.priority)
        .bind(spec.kernel.backend.name())
        .bind(spec.kernel.precision.name())
        .bind(sweep_id)
        .bind(c.phi_index as i64)
        .bind(c.v_index as i64)
        .bind(c.orientation_index as i64)
        .bind(c.b_index as i64)
        .bind(max_attempts)
        .bind(t)
        .bind(t)
        .fetch_one(&mut *tx)
        .await?;
        for d in deps {
            sqlx::query("INSERT OR IGNORE INTO job_deps (job_id, dep_id) VALUES (?, ?)")
                .bind(id)
                .bind(d)
                .execute(&mut *tx)
                .await?;
        }
        sqlx::query("INSERT INTO sweep_jobs (sweep_id, job_id) VALUES (?, ?)")
            .bind(sweep_id)
            .bind(id)
            .execute(&mut *tx)
            .await?;
    }
    tx.commit().await?;
    state.notify.notify_waiters();
    emit_sweep(state, sweep_id, "created");
    Ok(SweepCreated {
        id: sweep_id,
        aggregate_jobs: en.samples.len() as u64,
        aggregate_jobs_reused: reused,
        collision_jobs: en.cells.len() as u64,
    })
}

pub async fn insert_noop_jobs(state: &AppState, n: usize) -> Result<(), sqlx::Error> {
    let t = now();
    let spec = serde_json::to_string(&JobSpec::Noop).unwrap();
    let mut tx = state.db.begin().await?;
    for _ in 0..n {
        sqlx::query(
            "INSERT INTO jobs (kind, spec, state, priority, backend, precision, max_attempts, created_at, updated_at)
             VALUES ('noop', ?, 'queued', 0, 'any', 'f64', ?, ?, ?)",
        )
        .bind(&spec)
        .bind(state.cfg.max_attempts)
        .bind(t)
        .bind(t)
        .execute(&mut *tx)
        .await?;
    }
    tx.commit().await?;
    state.notify.notify_waiters();
    Ok(())
}

/// Hand the best claimable job to this worker, or None.
pub async fn try_claim(state: &AppState, req: &ClaimRequest) -> Result<Option<Claim>, sqlx::Error> {
    let t = now();
    // The typed lists as JSON arrays of the names the jobs table holds, read in SQL with
    // json_each (no string matching).
    let backends = serde_json::to_string(&req.capabilities.backends).expect("names serialise");
    let precisions = serde_json::to_string(&req.capabilities.precisions).expect("names serialise");
    let token = uuid::Uuid::new_v4().simple().to_string();
    let lease_s = state.cfg.lease_s;
    let mut tx = state.db.begin().await?;
    let row = sqlx::query(
        "UPDATE jobs SET state = 'leased', lease_token = ?1, lease_worker = ?2, lease_expires_at = ?3,
                attempts = attempts + 1, cancel_requested = 0, updated_at = ?4
         WHERE id = (SELECT id FROM jobs
                     WHERE state = 'queued'
                       AND (backend = 'any' OR backend IN (SELECT value FROM json_each(?5)))
                       AND precision IN (SELECT value FROM json_each(?6))
                     ORDER BY priority DESC, id LIMIT 1)
         RETURNING id, attempts, spec, checkpoint, checkpoint_step, kind, sweep_id",
    )
    .bind(&token)
    .bind(&req.worker)
    .bind(t + lease_s)
    .bind(t)
    .bind(&backends)
    .bind(&precisions)
    .fetch_optional(&mut *tx)
    .await?;
    let Some(row) = row else {
        return Ok(None);
    };
    let id: i64 = row.get(0);
    let attempt: i64 = row.get(1);
    let spec_text: String = row.get(2);
    let checkpoint: Option<String> = row.get(3);
    let checkpoint_step: Option<i64> = row.get(4);
    let kind: String = row.get(5);
    let sweep_id: Option<i64> = row.get(6);
    let mut spec: JobSpec = serde_json::from_str(&spec_text).map_err(|e| sqlx::Error::Decode(Box::new(e)))?;
    if let JobSpec::Collision(c) = &mut spec {
        for r in [&mut c.projectile, &mut c.target] {
            let hash: Option<String> = sqlx::query_scalar("SELECT artifact FROM jobs WHERE sample_key = ?")
                .bind(r.recipe.key())
                .fetch_optional(&mut *tx)
                .await?
                .flatten();
            r.hash = hash.unwrap_or_default();
        }
    }
    sqlx::query(
        "INSERT INTO attempts (job_id, number, worker, token, started_at, resumed_from_step) VALUES (?, ?, ?, ?, ?, ?)",
    )
    .bind(id)
    .bind(attempt)
    .bind(&req.worker)
    .bind(&token)
    .bind(t)
    .bind(checkpoint.as_ref().and(checkpoint_step))
    .execute(&mut *tx)
    .await?;
    let sweeps = job_sweeps(&mut tx, id, &kind, sweep_id).await?;
    tx.commit().await?;
    emit_job(state, id, sweeps, "leased", json!({"worker": req.worker, "attempt": attempt}));
    Ok(Some(Claim {
        job_id: id,
        attempt,
        lease_token: token,
        lease_s,
        heartbeat_every_s: (lease_s / 4.0).max(0.05),
        spec,
        has_checkpoint: checkpoint.is_some(),
    }))
}

/// Extend the lease; Ok(true) when the worker should stop: the job was cancelled, or
/// another attempt's result was accepted. A lease that lapsed (a coordinator outage, a
/// slow network) while no one else took the job is given back to its attempt.
pub async fn heartbeat(state: &AppState, id: i64, hb: &wire::Heartbeat) -> Result<bool, Refused> {
    let t = now();
    let progress = serde_json::to_string(&hb.progress).unwrap();
    let mut tx = state.db.begin().await?;
    let job: Option<(String, Option<String>, i64)> =
        sqlx::query_as("SELECT state, lease_token, attempts FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(&mut *tx)
            .await?;
    let attempt: Option<(i64, Option<String>)> =
        sqlx::query_as("SELECT number, outcome FROM attempts WHERE job_id = ? AND token = ?")
            .bind(id)
            .bind(&hb.token)
            .fetch_optional(&mut *tx)
            .await?;
    let stale = || Refused::Stale(format!("job {id}: the lease token is not the job's current lease"));
    let (Some((st, lease, attempts)), Some((number, outcome))) = (job, attempt) else {
        return Err(stale());
    };
    let ours = lease.as_deref() == Some(hb.token.as_str());
    let revive = st == "queued" && number == attempts && outcome.as_deref() == Some("expired");
    match st.as_str() {
        "cancelled" => return Ok(true),
        "succeeded" if !ours => return Ok(true),
        "leased" if ours => {}
        _ if revive => {
            sqlx::query("UPDATE attempts SET ended_at = NULL, outcome = NULL, error = NULL WHERE token = ?")
                .bind(&hb.token)
                .execute(&mut *tx)
                .await?;
            sqlx::query("UPDATE jobs SET state = 'leased', lease_token = ?, error = NULL WHERE id = ?")
                .bind(&hb.token)
                .bind(id)
                .execute(&mut *tx)
                .await?;
            tracing::info!("job {id}: the lapsed lease of attempt {number} is renewed (no one else took the job)");
        }
        _ => return Err(stale()),
    }
    sqlx::query("UPDATE jobs SET lease_expires_at = ?, progress = ?, updated_at = ? WHERE id = ?")
        .bind(t + state.cfg.lease_s)
        .bind(&progress)
        .bind(t)
        .bind(id)
        .execute(&mut *tx)
        .await?;
    let sweeps = sweeps_of(&mut tx, id).await?;
    tx.commit().await?;
    emit_job(state, id, sweeps, "leased", json!({"progress": hb.progress}));
    Ok(false)
}

/// The current lease must be this token (for checkpoints).
pub async fn check_lease(state: &AppState, id: i64, token: &str) -> Result<(), Refused> {
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE id = ? AND state = 'leased' AND lease_token = ?")
        .bind(id)
        .bind(token)
        .fetch_one(&state.db)
        .await?;
    if n == 1 {
        Ok(())
    } else {
        Err(Refused::Stale(format!("job {id}: the lease token is not the job's current lease")))
    }
}

/// Make an uploaded checkpoint the job's, if `token` still holds the lease: the file
/// gets a name of its own first (job, token, step), so a stale upload can never
/// overwrite the current attempt's checkpoint; the previous file is removed after.
pub async fn set_checkpoint(
    state: &AppState,
    id: i64,
    token: &str,
    file: &crate::files::Received,
    step: u64,
) -> Result<(), Refused> {
    let dir = state.cfg.data_dir.join("checkpoints");
    let name = format!("{id}.{token}.{step}.ckpt");
    let path = dir.join(&name);
    let mut tx = state.db.begin().await?;
    let old: Option<Option<String>> =
        sqlx::query_scalar("SELECT checkpoint FROM jobs WHERE id = ? AND state = 'leased' AND lease_token = ?")
            .bind(id)
            .bind(token)
            .fetch_optional(&mut *tx)
            .await?;
    let Some(old) = old else {
        return Err(Refused::Stale(format!("job {id}: the lease token is not the job's current lease")));
    };
    std::fs::rename(&file.path, &path).map_err(sqlx::Error::Io)?;
    let r = sqlx::query("UPDATE jobs SET checkpoint = ?, checkpoint_step = ?, updated_at = ? WHERE id = ?")
        .bind(&name)
        .bind(step as i64)
        .bind(now())
        .bind(id)
        .execute(&mut *tx)
        .await;
    let committed = match r {
        Ok(_) => tx.commit().await,
        Err(e) => Err(e),
    };
    if let Err(e) = committed {
        let _ = std::fs::remove_file(&path);
        return Err(e.into());
    }
    if let Some(o) = old.filter(|o| *o != name) {
        let _ = std::fs::remove_file(dir.join(o));
    }
    Ok(())
}

pub async fn checkpoint_file(state: &AppState, id: i64) -> Result<Option<String>, sqlx::Error> {
    sqlx::query_scalar("SELECT checkpoint FROM jobs WHERE id = ?")
        .bind(id)
        .fetch_optional(&state.db)
        .await
        .map(|o| o.flatten())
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
        "UPDATE jobs SET state = 'dead', updated_at = ?1,
                error = 'dependency job ' || ?2 || ' is dead: ' || COALESCE((SELECT error FROM jobs WHERE id = ?2), '')
         WHERE state IN ('waiting', 'queued') AND id IN (SELECT job_id FROM job_deps WHERE dep_id = ?2)",
    )
    .bind(t)
    .bind(dep)
    .execute(conn)
    .await?;
    Ok(())
}

pub enum Completed {
    Recorded,
    AlreadyRecorded,
    /// Kept as a superseded attempt (another attempt succeeded first, or the job was
    /// cancelled): the worker may forget it.
    Superseded(String),
}

/// A result. Its canonical bytes (`result_text`, the result as the coordinator stores
/// it: without an inline ledger) decide whether a repeat is the same result.
///
/// Late results (docs/runner.md): any attempt of the job may deliver, also after its
/// lease lapsed. If the job has not succeeded since, the result is accepted (a running
/// re-attempt is told to stop by its next heartbeat, and recorded as superseded); if
/// another attempt succeeded first, this one is recorded as superseded.
pub async fn complete(
    state: &AppState,
    id: i64,
    c: &wire::Complete,
    result_text: &str,
    staged: Option<&crate::files::Received>,
) -> Result<Completed, Refused> {
    let t = now();
    let mut tx = state.db.begin().await?;
    #[allow(clippy::type_complexity)]
    let row: Option<(String, String, Option<String>, Option<String>, Option<String>, Option<i64>)> =
        sqlx::query_as("SELECT state, kind, lease_token, result, checkpoint, sweep_id FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(&mut *tx)
            .await?;
    let Some((st, kind, lease, old, ckpt, sweep_id)) = row else {
        return Err(Refused::NotFound(format!("job {id} does not exist")));
    };
    let attempt: Option<(i64, Option<String>)> =
        sqlx::query_as("SELECT number, outcome FROM attempts WHERE job_id = ? AND token = ?")
            .bind(id)
            .bind(&c.token)
            .fetch_optional(&mut *tx)
            .await?;
    let Some((number, outcome)) = attempt else {
        return Err(Refused::Stale(format!("job {id}: the token is not one of this job's attempts")));
    };
    let ours = lease.as_deref() == Some(c.token.as_str());
    if st == "succeeded" && ours {
        // A repeated report (the worker did not see our answer): the same bytes are fine.
        return if old.as_deref() == Some(result_text) {
            Ok(Completed::AlreadyRecorded)
        } else {
            Err(Refused::Stale(format!("job {id} already succeeded with a different result")))
        };
    }
    if st == "succeeded" || st == "cancelled" {
        let why = if st == "cancelled" {
            "the job was cancelled".to_string()
        } else {
            let winner: Option<i64> = sqlx::query_scalar("SELECT number FROM attempts WHERE token = ?")
                .bind(lease.as_deref().unwrap_or(""))
                .fetch_optional(&mut *tx)
                .await?;
            format!("attempt {} succeeded first", winner.map(|n| n.to_string()).unwrap_or("?".into()))
        };
        if outcome.as_deref() != Some("superseded") {
            sqlx::query("UPDATE attempts SET ended_at = ?, outcome = 'superseded', error = ? WHERE token = ?")
                .bind(t)
                .bind(format!("a finished result arrived after {why}"))
                .bind(&c.token)
                .execute(&mut *tx)
                .await?;
            tx.commit().await?;
        }
        tracing::info!("job {id}: the result of attempt {number} is superseded ({why})");
        return Ok(Completed::Superseded(why));
    }
    let (mut gamma, mut gamma2, mut outcome, mut artifact, mut wall, mut ledger) = (None, None, None, None, None, None);
    let need_artifact = |hash: String, want: &'static str| async move {
        let k: Option<String> = sqlx::query_scalar("SELECT kind FROM artifacts WHERE hash = ?")
            .bind(&hash)
            .fetch_optional(&state.read)
            .await?;
        match k {
            Some(k) if k == want => Ok(hash),
            Some(k) => Err(Refused::Bad(format!("artifact {hash} is a {k} file, not a {want} file"))),
            None => Err(Refused::Bad(format!(
                "artifact {hash} was not uploaded (PUT /api/v1/artifacts/{hash}?kind={want} first)"
            ))),
        }
    };
    match (&c.result, kind.as_str()) {
        (JobResult::Aggregate { artifact: a, .. }, "aggregate") => {
            artifact = Some(need_artifact(a.clone(), "aggregate").await?);
        }
        (JobResult::Collision(r), "collision") => {
            gamma = Some(r.gamma);
            gamma2 = Some(r.gamma2);
            outcome = Some(r.outcome);
            wall = Some(r.wall_time_s);
            if let Some(h) = &r.ledger_artifact {
                ledger = Some(if staged.is_some_and(|s| &s.sha256 == h) {
                    h.clone()
                } else {
                    need_artifact(h.clone(), "ledger").await?
                });
            }
        }
        (JobResult::Noop, "noop") => {}
        _ => return Err(Refused::Bad(format!("a {kind} job cannot take this kind of result"))),
    }
    if !ours {
        // A late result: the attempt that holds the lease now (if any) is superseded.
        if let Some(other) = lease.as_deref().filter(|_| st == "leased") {
            sqlx::query(
                "UPDATE attempts SET ended_at = ?, outcome = 'superseded', error = ? WHERE token = ? AND ended_at IS NULL",
            )
            .bind(t)
            .bind(format!("the late result of attempt {number} was accepted"))
            .bind(other)
            .execute(&mut *tx)
            .await?;
        }
        tracing::info!("job {id}: accepting the late result of attempt {number} (the job was {st})");
    }
    // The ledger the coordinator moved out of this result is stored now, with it.
    if let Some(s) = staged.filter(|s| ledger.as_deref() == Some(s.sha256.as_str())) {
        store_artifact(state, &mut tx, crate::files::ArtifactKind::Ledger, s).await?;
    }
    sqlx::query(
        "UPDATE jobs SET state = 'succeeded', result = ?, gamma = ?, gamma2 = ?, outcome = ?, wall_time_s = ?,
         ledger_artifact = ?, artifact = COALESCE(?, artifact), lease_token = ?, lease_expires_at = NULL, error = NULL,
         checkpoint = NULL, updated_at = ?
         WHERE id = ?",
    )
    .bind(result_text)
    .bind(gamma)
    .bind(gamma2)
    .bind(outcome.map(wire::Outcome::name))
    .bind(wall)
    .bind(&ledger)
    .bind(&artifact)
    .bind(&c.token)
    .bind(t)
    .bind(id)
    .execute(&mut *tx)
    .await?;
    sqlx::query("UPDATE attempts SET ended_at = ?, outcome = 'succeeded', error = NULL WHERE token = ?")
        .bind(t)
        .bind(&c.token)
        .execute(&mut *tx)
        .await?;
    // Only aggregates have dependents. A late aggregate of a dead job brings back the
    // collisions its death killed.
    let released = if kind == "aggregate" {
        if st == "dead" {
            sqlx::query(
                "UPDATE jobs SET state = 'waiting', error = NULL, updated_at = ?1
                 WHERE state = 'dead' AND id IN (SELECT job_id FROM job_deps WHERE dep_id = ?2)
                   AND error LIKE 'dependency job ' || ?2 || ' is dead%'",
            )
            .bind(t)
            .bind(id)
            .execute(&mut *tx)
            .await?;
        }
        release_dependents(&mut tx, id, t).await?
    } else {
        0
    };
    let sweeps = job_sweeps(&mut tx, id, &kind, sweep_id).await?;
    tx.commit().await?;
    if let Some(f) = ckpt {
        let _ = std::fs::remove_file(state.cfg.data_dir.join("checkpoints").join(f));
    }
    if released > 0 {
        state.notify.notify_waiters();
    }
    emit_job(state, id, sweeps, "succeeded", json!({"gamma": gamma, "gamma2": gamma2, "outcome": outcome}));
    Ok(Completed::Recorded)
}

pub async fn fail(state: &AppState, id: i64, f: &wire::Fail) -> Result<String, Refused> {
    let t = now();
    let mut tx = state.db.begin().await?;
    let row: Option<(i64, i64)> =
        sqlx::query_as("SELECT attempts, max_attempts FROM jobs WHERE id = ? AND state = 'leased' AND lease_token = ?")
            .bind(id)
            .bind(&f.token)
            .fetch_optional(&mut *tx)
            .await?;
    let Some((attempts, max)) = row else {
        return Err(Refused::Stale(format!("job {id}: the lease token is not the job's current lease")));
    };
    let error: String = f.error.chars().take(4000).collect();
    sqlx::query("UPDATE attempts SET ended_at = ?, outcome = 'failed', error = ? WHERE token = ?")
        .bind(t)
        .bind(&error)
        .bind(&f.token)
        .execute(&mut *tx)
        .await?;
    let new_state = if attempts >= max || f.permanent { "dead" } else { "failed" };
    let backoff = state.cfg.retry_backoff_s * 2f64.powi((attempts - 1).clamp(0, 20) as i32);
    sqlx::query(
        "UPDATE jobs SET state = ?, error = ?, not_before = ?, lease_expires_at = NULL, updated_at = ? WHERE id = ?",
    )
    .bind(new_state)
    .bind(&error)
    .bind(t + backoff.min(3600.0))
    .bind(t)
    .bind(id)
    .execute(&mut *tx)
    .await?;
    if new_state == "dead" {
        kill_dependents(&mut tx, id, t).await?;
    }
    let sweeps = sweeps_of(&mut tx, id).await?;
    tx.commit().await?;
    emit_job(state, id, sweeps, new_state, json!({"error": error}));
    Ok(new_state.to_string())
}

/// A worker hands a job back (shutting down): queued again, not counted as an attempt.
pub async fn release(state: &AppState, id: i64, token: &str) -> Result<(), Refused> {
    let t = now();
    let mut tx = state.db.begin().await?;
    let r = sqlx::query(
        "UPDATE jobs SET state = 'queued', attempts = MAX(attempts - 1, 0), lease_token = NULL,
         lease_expires_at = NULL, updated_at = ? WHERE id = ? AND state = 'leased' AND lease_token = ?",
    )
    .bind(t)
    .bind(id)
    .bind(token)
    .execute(&mut *tx)
    .await?;
    if r.rows_affected() != 1 {
        return Err(Refused::Stale(format!("job {id}: the lease token is not the job's current lease")));
    }
    sqlx::query("UPDATE attempts SET ended_at = ?, outcome = 'released' WHERE token = ?")
        .bind(t)
        .bind(token)
        .execute(&mut *tx)
        .await?;
    let sweeps = sweeps_of(&mut tx, id).await?;
    tx.commit().await?;
    state.notify.notify_waiters();
    emit_job(state, id, sweeps, "queued", json!({"released": true}));
    Ok(())
}

/// Expired leases: queued again (resuming from their checkpoint), or dead after too
/// many; failed jobs whose backoff has ended: queued again.
pub async fn reap_expired(state: &AppState) -> Result<usize, sqlx::Error> {
    let t = now();
    let mut tx = state.db.begin().await?;
    let rows: Vec<(i64, i64, i64, Option<String>)> = sqlx::query_as(
        "SELECT id, attempts, max_attempts, lease_token FROM jobs WHERE state = 'leased' AND lease_expires_at < ?",
    )
    .bind(t)
    .fetch_all(&mut *tx)
    .await?;
    let mut changed = Vec::new();
    for (id, attempts, max, token) in &rows {
        sqlx::query("UPDATE attempts SET ended_at = ?, outcome = 'expired', error = 'lease expired' WHERE token = ?")
            .bind(t)
            .bind(token)
            .execute(&mut *tx)
            .await?;
        let dead = attempts >= max;
        sqlx::query(
            "UPDATE jobs SET state = ?, lease_token = NULL, lease_expires_at = NULL, error = ?, updated_at = ? WHERE id = ?",
        )
        .bind(if dead { "dead" } else { "queued" })
        .bind(if dead { Some(format!("lease expired on attempt {attempts} of {max}: the worker died or hung")) } else { None })
        .bind(t)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        if dead {
            kill_dependents(&mut tx, *id, t).await?;
        }
        changed.push((*id, sweeps_of(&mut tx, *id).await?, if dead { "dead" } else { "queued" }));
    }
    // Failed jobs whose backoff has ended are queued again.
    let retried: Vec<(i64,)> = sqlx::query_as(
        "UPDATE jobs SET state = 'queued', updated_at = ?1 WHERE state = 'failed' AND not_before <= ?1 RETURNING id",
    )
    .bind(t)
    .fetch_all(&mut *tx)
    .await?;
    for (id,) in &retried {
        changed.push((*id, sweeps_of(&mut tx, *id).await?, "queued"));
    }
    tx.commit().await?;
    if !rows.is_empty() || !retried.is_empty() {
        state.notify.notify_waiters();
    }
    for (id, sweeps, st) in changed {
        emit_job(state, id, sweeps, st, json!({"lease_expired": true}));
    }
    Ok(rows.len())
}

pub async fn counts(pool: &SqlitePool, sweep: Option<i64>) -> Result<StateCounts, sqlx::Error> {
    let rows: Vec<(String, i64)> = match sweep {
        Some(s) => {
            sqlx::query_as(
                "SELECT j.state, COUNT(*) FROM sweep_jobs s JOIN jobs j ON j.id = s.job_id WHERE s.sweep_id = ? GROUP BY j.state",
            )
            .bind(s)
            .fetch_all(pool)
            .await?
        }
        None => sqlx::query_as("SELECT state, COUNT(*) FROM jobs GROUP BY state").fetch_all(pool).await?,
    };
    let mut c = StateCounts::default();
    for (st, n) in rows {
        let n = n as u64;
        match st.as_str() {
            "waiting" => c.waiting = n,
            "queued" => c.queued = n,
            "leased" => c.leased = n,
            "succeeded" => c.succeeded = n,
            "failed" => c.failed = n,
            "dead" => c.dead = n,
            "cancelled" => c.cancelled = n,
            _ => {}
        }
    }
    Ok(c)
}

pub async fn sweep_status(pool: &SqlitePool, id: i64) -> Result<Option<wire::SweepStatus>, sqlx::Error> {
    let row: Option<(String, f64, i64)> = sqlx::query_as("SELECT name, created_at, cancelled FROM sweeps WHERE id = ?")
        .bind(id)
        .fetch_optional(pool)
        .await?;
    let Some((name, created_at, cancelled)) = row else {
        return Ok(None);
    };
    let counts = counts(pool, Some(id)).await?;
    let (total, done, mean_wall): (i64, i64, Option<f64>) = sqlx::query_as(
        "SELECT COUNT(*), SUM(CASE WHEN state IN ('succeeded', 'dead', 'cancelled') THEN 1 ELSE 0 END),
                AVG(CASE WHEN state = 'succeeded' THEN wall_time_s END)
         FROM jobs WHERE sweep_id = ? AND kind = 'collision'",
    )
    .bind(id)
    .fetch_one(pool)
    .await?;
    let unfinished = counts.waiting + counts.queued + counts.leased + counts.failed;
    let remaining = (total - done).max(0) as f64;
    let eta_s = mean_wall.map(|w| remaining * w / (counts.leased.max(1) as f64));
    Ok(Some(wire::SweepStatus {
        id,
        name,
        created_at,
        cancelled: cancelled != 0,
        counts,
        collisions_total: total as u64,
        collisions_done: done as u64,
        finished: unfinished == 0,
        eta_s: if unfinished == 0 { Some(0.0) } else { eta_s },
    }))
}

pub async fn sweep_ids(pool: &SqlitePool) -> Result<Vec<i64>, sqlx::Error> {
    let rows: Vec<(i64,)> = sqlx::query_as("SELECT id FROM sweeps ORDER BY id").fetch_all(pool).await?;
    Ok(rows.into_iter().map(|r| r.0).collect())
}

pub async fn cancel_sweep(state: &AppState, id: i64) -> Result<Option<u64>, sqlx::Error> {
    let t = now();
    let mut tx = state.db.begin().await?;
    let r = sqlx::query("UPDATE sweeps SET cancelled = 1 WHERE id = ?").bind(id).execute(&mut *tx).await?;
    if r.rows_affected() == 0 {
        return Ok(None);
    }
    let c = sqlx::query(
        "UPDATE jobs SET state = 'cancelled', cancel_requested = 1, updated_at = ?
         WHERE sweep_id = ? AND kind = 'collision' AND state IN ('waiting', 'queued', 'leased', 'failed')",
    )
    .bind(t)
    .bind(id)
    .execute(&mut *tx)
    .await?;
    // Running attempts of what was cancelled end now (the worker hears it on its next
    // heartbeat and stops).
    let close_attempts = "UPDATE attempts SET ended_at = ?1, outcome = 'cancelled', error = 'the sweep was cancelled'
         WHERE ended_at IS NULL AND job_id IN (SELECT id FROM jobs WHERE state = 'cancelled'
                                               AND id IN (SELECT job_id FROM sweep_jobs WHERE sweep_id = ?2))";
    sqlx::query(close_attempts).bind(t).bind(id).execute(&mut *tx).await?;
    // Aggregates of this sweep that no live collision (of any sweep) still needs.
    let a = sqlx::query(
        "UPDATE jobs SET state = 'cancelled', cancel_requested = 1, updated_at = ?1
         WHERE kind = 'aggregate' AND state IN ('queued', 'leased', 'failed')
           AND id IN (SELECT job_id FROM sweep_jobs WHERE sweep_id = ?2)
           AND NOT EXISTS (SELECT 1 FROM job_deps d JOIN jobs c ON c.id = d.job_id
                           WHERE d.dep_id = jobs.id AND c.state IN ('waiting', 'queued', 'leased', 'failed'))",
    )
    .bind(t)
    .bind(id)
    .execute(&mut *tx)
    .await?;
    sqlx::query(close_attempts).bind(t).bind(id).execute(&mut *tx).await?;
    let of_cancelled = "FROM jobs WHERE state = 'cancelled' AND checkpoint IS NOT NULL
           AND id IN (SELECT job_id FROM sweep_jobs WHERE sweep_id = ?)";
    let ckpts: Vec<(String,)> =
        sqlx::query_as(&format!("SELECT checkpoint {of_cancelled}")).bind(id).fetch_all(&mut *tx).await?;
    sqlx::query(&format!("UPDATE jobs SET checkpoint = NULL WHERE id IN (SELECT id {of_cancelled})"))
        .bind(id)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    for (f,) in ckpts {
        let _ = std::fs::remove_file(state.cfg.data_dir.join("checkpoints").join(f));
    }
    emit_sweep(state, id, "cancelled");
    Ok(Some(c.rows_affected() + a.rows_affected()))
}

/// Dead and failed jobs of a sweep back to the queue with fresh attempts.
pub async fn retry_sweep(state: &AppState, id: i64) -> Result<Option<u64>, sqlx::Error> {
    let t = now();
    let mut tx = state.db.begin().await?;
    let exists: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM sweeps WHERE id = ?").bind(id).fetch_one(&mut *tx).await?;
    if exists == 0 {
        return Ok(None);
    }
    let r = sqlx::query(
        "UPDATE jobs SET state = 'queued', attempts = 0, not_before = 0, error = NULL, updated_at = ?1
         WHERE state IN ('dead', 'failed') AND id IN (SELECT job_id FROM sweep_jobs WHERE sweep_id = ?2)",
    )
    .bind(t)
    .bind(id)
    .execute(&mut *tx)
    .await?;
    // Collisions whose aggregates are not done yet wait for them again.
    sqlx::query(
        "UPDATE jobs SET state = 'waiting' WHERE state = 'queued' AND kind = 'collision' AND sweep_id = ?
           AND EXISTS (SELECT 1 FROM job_deps d JOIN jobs j ON j.id = d.dep_id WHERE d.job_id = jobs.id AND j.state != 'succeeded')",
    )
    .bind(id)
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    state.notify.notify_waiters();
    emit_sweep(state, id, "retried");
    Ok(Some(r.rows_affected()))
}

pub async fn job_detail(pool: &SqlitePool, id: i64) -> Result<Option<Value>, sqlx::Error> {
    let row = sqlx::query(
        "SELECT id, kind, state, spec, sweep_id, phi_index, v_index, orientation_index, b_index, attempts, max_attempts,
                lease_worker, lease_expires_at, progress, checkpoint_step, artifact, result, error, created_at, updated_at,
                priority, backend, precision
         FROM jobs WHERE id = ?",
    )
    .bind(id)
    .fetch_optional(pool)
    .await?;
    let Some(r) = row else { return Ok(None) };
    let parse = |s: Option<String>| s.and_then(|s| serde_json::from_str::<Value>(&s).ok());
    let attempts = sqlx::query(
        "SELECT number, worker, started_at, ended_at, outcome, error, resumed_from_step FROM attempts WHERE job_id = ? ORDER BY id",
    )
    .bind(id)
    .fetch_all(pool)
    .await?
    .into_iter()
    .map(|a| {
        json!({
            "number": a.get::<i64, _>(0), "worker": a.get::<String, _>(1), "started_at": a.get::<f64, _>(2),
            "ended_at": a.get::<Option<f64>, _>(3), "outcome": a.get::<Option<String>, _>(4),
            "error": a.get::<Option<String>, _>(5), "resumed_from_step": a.get::<Option<i64>, _>(6),
        })
    })
    .collect::<Vec<_>>();
    let sweeps: Vec<(i64,)> =
        sqlx::query_as("SELECT sweep_id FROM sweep_jobs WHERE job_id = ?").bind(id).fetch_all(pool).await?;
    Ok(Some(json!({
        "id": r.get::<i64, _>(0), "kind": r.get::<String, _>(1), "state": r.get::<String, _>(2),
        "spec": parse(r.get(3)), "sweep_id": r.get::<Option<i64>, _>(4),
        "sweep_ids": sweeps.into_iter().map(|s| s.0).collect::<Vec<_>>(),
        "phi_index": r.get::<Option<i64>, _>(5), "v_index": r.get::<Option<i64>, _>(6),
        "orientation_index": r.get::<Option<i64>, _>(7), "b_index": r.get::<Option<i64>, _>(8),
        "attempts": r.get::<i64, _>(9), "max_attempts": r.get::<i64, _>(10),
        "lease_worker": r.get::<Option<String>, _>(11), "lease_expires_at": r.get::<Option<f64>, _>(12),
        "progress": parse(r.get(13)), "checkpoint_step": r.get::<Option<i64>, _>(14),
        "artifact": r.get::<Option<String>, _>(15), "result": parse(r.get(16)), "error": r.get::<Option<String>, _>(17),
        "created_at": r.get::<f64, _>(18), "updated_at": r.get::<f64, _>(19),
        "priority": r.get::<i64, _>(20), "backend": r.get::<String, _>(21), "precision": r.get::<String, _>(22),
        "attempt_history": attempts,
    })))
}

/// Store an uploaded artifact (already validated, named by its hash).
pub async fn put_artifact(
    state: &AppState,
    kind: crate::files::ArtifactKind,
    file: &crate::files::Received,
) -> Result<(), sqlx::Error> {
    let mut conn = state.db.acquire().await?;
    store_artifact(state, &mut conn, kind, file).await
}

/// Move a received file into `artifacts/` under its hash (unless it is there) and
/// record it: the one way an artifact is stored.
async fn store_artifact(
    state: &AppState,
    conn: &mut sqlx::SqliteConnection,
    kind: crate::files::ArtifactKind,
    file: &crate::files::Received,
) -> Result<(), sqlx::Error> {
    let path = state.cfg.data_dir.join("artifacts").join(&file.sha256);
    if !path.exists() {
        std::fs::rename(&file.path, &path).map_err(sqlx::Error::Io)?;
    }
    sqlx::query("INSERT OR IGNORE INTO artifacts (hash, bytes, created_at, kind) VALUES (?, ?, ?, ?)")
        .bind(&file.sha256)
        .bind(file.bytes as i64)
        .bind(now())
        .bind(kind.name())
        .execute(conn)
        .await?;
    Ok(())
}

/// An artifact the coordinator made itself (an inline ledger moved out of a result),
/// written beside under a temporary name; `complete` stores it only if it records the
/// result, so a refused report leaves the database as it was.
pub async fn stage_artifact(state: &AppState, bytes: Vec<u8>) -> Result<crate::files::Received, sqlx::Error> {
    use sha2::Digest;
    let hash = format!("{:x}", sha2::Sha256::digest(&bytes));
    let tmp = state.cfg.data_dir.join("artifacts").join(format!("{hash}.{}.tmp", uuid::Uuid::new_v4().simple()));
    let n = bytes.len() as u64;
    let t = tmp.clone();
    tokio::task::spawn_blocking(move || std::fs::write(&t, &bytes))
        .await
        .map_err(|e| sqlx::Error::Io(std::io::Error::other(e)))?
        .map_err(sqlx::Error::Io)?;
    Ok(crate::files::Received { path: tmp, sha256: hash, bytes: n })
}

/// Where a finished collision's ledger is.
pub enum LedgerSource {
    Artifact {
        hash: String,
        rows: Option<u64>,
    },
    /// A result stored by an older coordinator, with its ledger inline.
    Inline(Vec<serde_json::Map<String, Value>>),
}

pub async fn ledger_source(pool: &SqlitePool, id: i64) -> Result<Option<LedgerSource>, sqlx::Error> {
    let row: Option<(Option<String>, Option<i64>, Option<String>)> = sqlx::query_as(
        "SELECT ledger_artifact, json_extract(result, '$.ledger_rows'),
                CASE WHEN ledger_artifact IS NULL THEN json_extract(result, '$.ledger') END
         FROM jobs WHERE id = ? AND kind = 'collision' AND state = 'succeeded'",
    )
    .bind(id)
    .fetch_optional(pool)
    .await?;
    Ok(match row {
        Some((Some(hash), rows, _)) => Some(LedgerSource::Artifact { hash, rows: rows.map(|r| r as u64) }),
        Some((None, _, Some(inline))) => serde_json::from_str::<Vec<serde_json::Map<String, Value>>>(&inline)
            .ok()
            .filter(|v| !v.is_empty())
            .map(LedgerSource::Inline),
        _ => None,
    })
}

/// The retention rule (docs/runner.md): checkpoints of cancelled jobs are dropped;
/// files no job names (checkpoints, temporary uploads) go after an hour; artifacts no
/// job refers to go after `artifact_retention_s`.
pub async fn apply_retention(state: &AppState) -> Result<crate::files::Retention, sqlx::Error> {
    sqlx::query("UPDATE jobs SET checkpoint = NULL WHERE state = 'cancelled' AND checkpoint IS NOT NULL")
        .execute(&state.db)
        .await?;
    let ckpts: Vec<(String,)> =
        sqlx::query_as("SELECT checkpoint FROM jobs WHERE checkpoint IS NOT NULL").fetch_all(&state.db).await?;
    let arts: Vec<(String,)> = sqlx::query_as(
        "SELECT artifact FROM jobs WHERE artifact IS NOT NULL UNION SELECT ledger_artifact FROM jobs WHERE ledger_artifact IS NOT NULL",
    )
    .fetch_all(&state.db)
    .await?;
    let live_c = ckpts.into_iter().map(|r| r.0).collect();
    let live_a = arts.into_iter().map(|r| r.0).collect();
    let (dir, grace, orphans) = (state.cfg.data_dir.clone(), state.cfg.artifact_retention_s, state.cfg.orphan_grace_s);
    let r = tokio::task::spawn_blocking(move || crate::files::sweep_files(&dir, &live_c, &live_a, orphans, grace))
        .await
        .map_err(|e| sqlx::Error::Io(std::io::Error::other(e)))?;
    for h in &r.artifacts_removed {
        sqlx::query("DELETE FROM artifacts WHERE hash = ?").bind(h).execute(&state.db).await?;
    }
    Ok(r)
}

pub async fn artifact_exists(pool: &SqlitePool, hash: &str) -> Result<bool, sqlx::Error> {
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM artifacts WHERE hash = ?").bind(hash).fetch_one(pool).await?;
    Ok(n > 0)
}

/// The map's rows: one per collision job of the sweep. Never the results themselves:
/// a map, its SVG and the status read scalars only (`csv` adds the CSV's few fields).
pub struct CellRow {
    pub job_id: i64,
    pub phi_index: i64,
    pub v_index: i64,
    pub orientation_index: i64,
    pub b_index: i64,
    pub state: String,
    pub gamma: Option<f64>,
    pub gamma2: Option<f64>,
    pub outcome: Option<String>,
    /// The CSV's fields of the result (with `csv`), in `map::CSV_RESULT_FIELDS` order.
    pub csv: Vec<Option<String>>,
}

/// A sweep's name, grid (JSON) and collision rows (with the CSV's result fields when `csv`).
#[allow(clippy::type_complexity)]
pub async fn sweep_cells(
    pool: &SqlitePool,
    id: i64,
    csv: bool,
) -> Result<Option<(String, Value, Vec<CellRow>)>, sqlx::Error> {
    let row: Option<(String, String)> =
        sqlx::query_as("SELECT name, grid FROM sweeps WHERE id = ?").bind(id).fetch_optional(pool).await?;
    let Some((name, grid)) = row else { return Ok(None) };
    let fields = crate::map::CSV_RESULT_FIELDS;
    let extra: String = if csv {
        // `->` gives the JSON text as stored: numbers exactly as the worker wrote them.
        fields.iter().map(|f| format!(", result -> '$.{f}'")).collect()
    } else {
        String::new()
    };
    let sql = format!(
        "SELECT id, phi_index, v_index, orientation_index, b_index, state, gamma, gamma2, outcome{extra}
         FROM jobs WHERE sweep_id = ? AND kind = 'collision' ORDER BY phi_index, v_index, b_index, orientation_index"
    );
    let rows = sqlx::query(&sql)
        .bind(id)
        .fetch_all(pool)
        .await?
        .into_iter()
        .map(|r| CellRow {
            job_id: r.get(0),
            phi_index: r.get(1),
            v_index: r.get(2),
            orientation_index: r.get(3),
            b_index: r.get(4),
            state: r.get(5),
            gamma: r.get(6),
            gamma2: r.get(7),
            outcome: r.get(8),
            csv: if csv { (0..fields.len()).map(|k| r.get::<Option<String>, _>(9 + k)).collect() } else { Vec::new() },
        })
        .collect();
    Ok(Some((name, serde_json::from_str(&grid).unwrap_or(Value::Null), rows)))
}
