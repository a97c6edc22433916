//! The worker protocol: claims, heartbeats, checkpoints, results (late ones too), failures,
//! hand-backs and the reaper of expired leases.

use super::artifacts::store_artifact;
use super::*;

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
                attempts = attempts + 1, cancel_requested = 0, updated_at = ?4, lease_slurm = ?7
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
    .bind(req.slurm.as_ref().map(|t| serde_json::to_string(t).expect("a Slurm task serialises")))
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
    let kind: JobKind = row.get(5);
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
    let sweeps = job_sweeps(&mut tx, id, kind, sweep_id).await?;
    tx.commit().await?;
    emit_job(state, id, sweeps, JobState::Leased, json!({"worker": req.worker, "attempt": attempt}));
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
    let job: Option<(JobState, Option<String>, i64)> =
        sqlx::query_as("SELECT state, lease_token, attempts FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(&mut *tx)
            .await?;
    let attempt: Option<(i64, Option<AttemptOutcome>, String)> =
        sqlx::query_as("SELECT number, outcome, worker FROM attempts WHERE job_id = ? AND token = ?")
            .bind(id)
            .bind(&hb.token)
            .fetch_optional(&mut *tx)
            .await?;
    let stale = || Refused::Stale(format!("job {id}: the lease token is not the job's current lease"));
    let (Some((st, lease, attempts)), Some((number, outcome, worker))) = (job, attempt) else {
        return Err(stale());
    };
    state.metrics.seen(&worker);
    let ours = lease.as_deref() == Some(hb.token.as_str());
    let revive = st == JobState::Queued && number == attempts && outcome == Some(AttemptOutcome::Expired);
    match st {
        JobState::Cancelled => return Ok(true),
        JobState::Succeeded if !ours => return Ok(true),
        JobState::Leased if ours => {}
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
    emit_job(state, id, sweeps, JobState::Leased, json!({"progress": hb.progress}));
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
/// A collision job's own spec, as stored, and the result's steps within its bound (issue
/// 28: no run of this job takes more). A spec this build cannot read is logged and
/// counted, and the result recorded without the bound: nothing is lost for the
/// coordinator's own unreadable row.
fn bounded(id: i64, spec: &str, r: &wire::CollisionResult) -> Result<Option<wire::CollisionJob>, Refused> {
    let job = match serde_json::from_str::<JobSpec>(spec) {
        Ok(JobSpec::Collision(job)) => Some(job),
        Ok(_) => {
            unreadable("job", id, "spec", "not a collision's spec");
            None
        }
        Err(e) => {
            unreadable("job", id, "spec", e);
            None
        }
    };
    if let Some(job) = job.as_ref().filter(|j| r.core.steps > j.step_bound()) {
        return Err(Refused::Bad(format!(
            "result.steps: {}, more than any run of this job takes (its bound: {} steps)",
            r.core.steps,
            job.step_bound()
        )));
    }
    Ok(job)
}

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
    let row: Option<(JobState, JobKind, Option<String>, Option<String>, Option<String>, Option<i64>, String)> =
        sqlx::query_as("SELECT state, kind, lease_token, result, checkpoint, sweep_id, spec FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(&mut *tx)
            .await?;
    let Some((st, kind, lease, old, ckpt, sweep_id, spec)) = row else {
        return Err(Refused::NotFound(format!("job {id} does not exist")));
    };
    let attempt: Option<(i64, Option<AttemptOutcome>)> =
        sqlx::query_as("SELECT number, outcome FROM attempts WHERE job_id = ? AND token = ?")
            .bind(id)
            .bind(&c.token)
            .fetch_optional(&mut *tx)
            .await?;
    let Some((number, outcome)) = attempt else {
        return Err(Refused::Stale(format!("job {id}: the token is not one of this job's attempts")));
    };
    let ours = lease.as_deref() == Some(c.token.as_str());
    if st == JobState::Succeeded && ours {
        // A repeated report (the worker did not see our answer): the same bytes are fine.
        return if old.as_deref() == Some(result_text) {
            Ok(Completed::AlreadyRecorded)
        } else {
            Err(Refused::Stale(format!("job {id} already succeeded with a different result")))
        };
    }
    if matches!(st, JobState::Succeeded | JobState::Cancelled) {
        let why = if st == JobState::Cancelled {
            "the job was cancelled".to_string()
        } else {
            let winner: Option<i64> = sqlx::query_scalar("SELECT number FROM attempts WHERE token = ?")
                .bind(lease.as_deref().unwrap_or(""))
                .fetch_optional(&mut *tx)
                .await?;
            format!("attempt {} succeeded first", winner.map(|n| n.to_string()).unwrap_or("?".into()))
        };
        if outcome != Some(AttemptOutcome::Superseded) {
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
    // An uploaded artifact of this kind: its hash and the row count stored at upload
    // (a ledger's; none for the other kinds).
    let need_artifact = |hash: String, want: &'static str| async move {
        let k: Option<(String, Option<i64>)> = sqlx::query_as("SELECT kind, rows FROM artifacts WHERE hash = ?")
            .bind(&hash)
            .fetch_optional(&state.read)
            .await?;
        match k {
            Some((k, rows)) if k == want => Ok((hash, rows.map(|n| n as u64))),
            Some((k, _)) => Err(Refused::Bad(format!("artifact {hash} is a {k} file, not a {want} file"))),
            None => Err(Refused::Bad(format!(
                "artifact {hash} was not uploaded (PUT /api/v1/artifacts/{hash}?kind={want} first)"
            ))),
        }
    };
    match (&c.result, kind) {
        (JobResult::Aggregate { artifact: a, .. }, JobKind::Aggregate) => {
            artifact = Some(need_artifact(a.clone(), "aggregate").await?.0);
        }
        (JobResult::Collision(r), JobKind::Collision) => {
            gamma = Some(r.core.gamma);
            gamma2 = Some(r.core.gamma2);
            outcome = Some(r.core.outcome);
            wall = Some(r.wall_time_s);
            let job = bounded(id, &spec, r)?;
            if let Some(h) = &r.ledger_artifact {
                let (hash, rows) = match staged.filter(|s| &s.sha256 == h) {
                    Some(s) => (h.clone(), s.rows),
                    None => need_artifact(h.clone(), "ledger").await?,
                };
                // Issue 28: the ledger within this job's own bound (its step bound over
                // its cadence), not only the artifact limit of 10⁷ rows.
                if let (Some(job), Some(rows)) = (&job, rows) {
                    let bound = job.ledger_row_bound();
                    if rows > bound {
                        return Err(Refused::Bad(format!(
                            "result.ledger_artifact: {rows} rows, more than this job can record: {bound} \
                             (its bound of {} steps, a row every {} steps, the first and the last)",
                            job.step_bound(),
                            job.ledger_cadence()
                        )));
                    }
                }
                ledger = Some(hash);
            }
            if let Some(h) = &r.frames_artifact {
                need_artifact(h.clone(), "frames").await?;
            }
        }
        (JobResult::Noop, JobKind::Noop) => {}
        _ => return Err(Refused::Bad(format!("a {kind} job cannot take this kind of result"))),
    }
    if !ours {
        // A late result: the attempt that holds the lease now (if any) is superseded.
        if let Some(other) = lease.as_deref().filter(|_| st == JobState::Leased) {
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
    let released = if kind == JobKind::Aggregate {
        if st == JobState::Dead {
            sqlx::query(
                "UPDATE jobs SET state = 'waiting', error = NULL, dead_because_of = NULL, updated_at = ?1
                 WHERE state = 'dead' AND dead_because_of = ?2",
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
    let sweeps = job_sweeps(&mut tx, id, kind, sweep_id).await?;
    let split = refine_in_all(&mut tx, state, &sweeps).await?;
    tx.commit().await?;
    for (s, n) in split {
        super::sweeps::refined(state, s, n);
    }
    if let Some(f) = ckpt {
        let _ = std::fs::remove_file(state.cfg.data_dir.join("checkpoints").join(f));
    }
    if released > 0 {
        state.notify.notify_waiters();
    }
    emit_job(state, id, sweeps, JobState::Succeeded, json!({"gamma": gamma, "gamma2": gamma2, "outcome": outcome}));
    Ok(Completed::Recorded)
}

pub async fn fail(state: &AppState, id: i64, f: &wire::Fail) -> Result<JobState, Refused> {
    let t = now();
    let mut tx = state.db.begin().await?;
    let row: Option<(i64, i64, JobKind)> = sqlx::query_as(
        "SELECT attempts, max_attempts, kind FROM jobs WHERE id = ? AND state = 'leased' AND lease_token = ?",
    )
    .bind(id)
    .bind(&f.token)
    .fetch_optional(&mut *tx)
    .await?;
    let Some((attempts, max, kind)) = row else {
        return Err(Refused::Stale(format!("job {id}: the lease token is not the job's current lease")));
    };
    let error: String = f.error.chars().take(4000).collect();
    sqlx::query("UPDATE attempts SET ended_at = ?, outcome = 'failed', error = ? WHERE token = ?")
        .bind(t)
        .bind(&error)
        .bind(&f.token)
        .execute(&mut *tx)
        .await?;
    let new_state = if attempts >= max || f.permanent { JobState::Dead } else { JobState::Failed };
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
    if new_state == JobState::Dead {
        kill_dependents(&mut tx, id, t).await?;
    }
    let sweeps = sweeps_of(&mut tx, id).await?;
    let split = if new_state == JobState::Dead { refine_in_all(&mut tx, state, &sweeps).await? } else { Vec::new() };
    tx.commit().await?;
    for (s, n) in split {
        super::sweeps::refined(state, s, n);
    }
    emit_job(state, id, sweeps, new_state, json!({"error": error}));
    state.metrics.failed(kind.name());
    Ok(new_state)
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
    emit_job(state, id, sweeps, JobState::Queued, json!({"released": true}));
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
        .bind(if dead { JobState::Dead } else { JobState::Queued })
        .bind(if dead { Some(format!("lease expired on attempt {attempts} of {max}: the worker died or hung")) } else { None })
        .bind(t)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        if dead {
            kill_dependents(&mut tx, *id, t).await?;
        }
        changed.push((*id, sweeps_of(&mut tx, *id).await?, if dead { JobState::Dead } else { JobState::Queued }));
    }
    // Failed jobs whose backoff has ended are queued again.
    let retried: Vec<(i64,)> = sqlx::query_as(
        "UPDATE jobs SET state = 'queued', updated_at = ?1 WHERE state = 'failed' AND not_before <= ?1 RETURNING id",
    )
    .bind(t)
    .fetch_all(&mut *tx)
    .await?;
    for (id,) in &retried {
        changed.push((*id, sweeps_of(&mut tx, *id).await?, JobState::Queued));
    }
    tx.commit().await?;
    if !rows.is_empty() || !retried.is_empty() {
        state.notify.notify_waiters();
    }
    for (id, sweeps, st) in changed {
        if st == JobState::Dead {
            refine_after(state, &sweeps).await;
        }
        emit_job(state, id, sweeps, st, json!({"lease_expired": true}));
    }
    Ok(rows.len())
}

/// A refinement round for each of these sweeps after a lease expiry killed a job of
/// theirs (its own transaction: the reaper's is already committed).
async fn refine_after(state: &AppState, sweeps: &[i64]) {
    for s in sweeps {
        if let Err(e) = super::refine(state, *s).await {
            tracing::warn!("sweep {s}: refinement round: {e}");
        }
    }
}

/// A refinement round for each of these sweeps inside `tx`: the sweeps and how many
/// cells each split.
async fn refine_in_all(
    tx: &mut sqlx::SqliteConnection,
    state: &AppState,
    sweeps: &[i64],
) -> Result<Vec<(i64, usize)>, sqlx::Error> {
    let mut out = Vec::new();
    for s in sweeps {
        out.push((*s, super::sweeps::refine_in(&mut *tx, state.cfg.max_attempts, *s).await?));
    }
    Ok(out)
}

/// A refinement round for every adaptive sweep (at start: a round a crash interrupted).
pub async fn refine_all(state: &AppState) -> Result<usize, sqlx::Error> {
    let ids: Vec<(i64,)> =
        sqlx::query_as("SELECT id FROM sweeps WHERE cancelled = 0 AND json_extract(grid, '$.refine') IS NOT NULL")
            .fetch_all(&state.read)
            .await?;
    let mut n = 0;
    for (id,) in ids {
        n += super::refine(state, id).await?;
    }
    Ok(n)
}
