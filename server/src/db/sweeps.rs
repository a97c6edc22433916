//! Sweeps: stored with their jobs (aggregates shared between sweeps), cancelled, retried.

use super::*;

/// What a submit did: a new sweep, or (a retry under the same idempotency key) the one
/// that key made before, with the answer given then; or the key was used for another
/// spec.
pub enum Created {
    New(SweepCreated),
    Again(SweepCreated),
    KeyTaken(i64),
}

/// Store a valid sweep and its jobs (aggregate jobs shared with earlier sweeps): `en`
/// is `spec.enumerate()`, which the caller has checked. Under an idempotency `key`, a
/// sweep that key already made is answered again instead.
pub async fn create_sweep(
    state: &AppState,
    spec: &SweepSpec,
    en: &wire::Enumerated,
    text: &str,
    key: Option<&str>,
) -> Result<Created, sqlx::Error> {
    let t = now();
    let grid = wire::StoredGrid::of(spec, en);
    let max_attempts = state.cfg.max_attempts;
    // Behind the other submissions, not in the writer's queue (`AppState::submit_gate`).
    // Submissions are one at a time (the gate), so a key looked up here is not taken
    // by another submit before this one's insert commits.
    let _turn = state.submit_gate.acquire().await.expect("the gate is never closed");
    let mut tx = state.db.begin().await?;
    if let Some(key) = key {
        let before: Option<(i64, String, Option<String>)> =
            sqlx::query_as("SELECT id, spec, created_answer FROM sweeps WHERE idempotency_key = ?")
                .bind(key)
                .fetch_optional(&mut *tx)
                .await?;
        if let Some((id, old_text, answer)) = before {
            if old_text != text {
                return Ok(Created::KeyTaken(id));
            }
            let answer = answer.as_deref().and_then(|a| serde_json::from_str(a).ok()).unwrap_or(SweepCreated {
                id,
                aggregate_jobs: 0,
                aggregate_jobs_reused: 0,
                collision_jobs: 0,
                warnings: Vec::new(),
            });
            return Ok(Created::Again(answer));
        }
    }
    // An identical spec submitted before without a key (issue 43: a second `submit` of
    // the same file queued a duplicate unannounced): queued again, as asked, with a word.
    let same_name: Vec<(i64, bool, String)> =
        sqlx::query_as("SELECT id, cancelled, spec FROM sweeps WHERE name = ? ORDER BY id")
            .bind(&spec.name)
            .fetch_all(&mut *tx)
            .await?;
    let twins: Vec<(i64, bool)> = same_name
        .into_iter()
        .filter(|(_, _, t)| t == text || SweepSpec::from_json(t).is_ok_and(|s| &s == spec))
        .map(|(id, cancelled, _)| (id, cancelled))
        .collect();
    let sweep_id: i64 = sqlx::query_scalar(
        "INSERT INTO sweeps (name, spec, grid, priority, created_at, idempotency_key) VALUES (?, ?, ?, ?, ?, ?)
         RETURNING id",
    )
    .bind(&spec.name)
    .bind(text)
    .bind(serde_json::to_string(&grid).expect("a grid serialises"))
    .bind(spec.priority)
    .bind(t)
    .bind(key)
    .fetch_one(&mut *tx)
    .await?;
    let reused = insert_jobs(&mut tx, max_attempts, sweep_id, spec, &en.samples, &en.cells).await?;
    let created = SweepCreated {
        id: sweep_id,
        aggregate_jobs: en.samples.len() as u64,
        aggregate_jobs_reused: reused,
        collision_jobs: en.cells.len() as u64,
        warnings: en.warnings().into_iter().chain(duplicate_warning(sweep_id, &twins)).collect(),
    };
    sqlx::query("UPDATE sweeps SET created_answer = ? WHERE id = ?")
        .bind(serde_json::to_string(&created).expect("an answer serialises"))
        .bind(sweep_id)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    state.notify.notify_waiters();
    emit_sweep(state, sweep_id, "created");
    Ok(Created::New(created))
}

/// The word for a spec identical to earlier sweeps' (`twins`: their ids, and whether
/// each was cancelled): which they are, that this is a second run of the same collisions,
/// and how to undo it or avoid it.
fn duplicate_warning(id: i64, twins: &[(i64, bool)]) -> Option<wire::FieldError> {
    if twins.is_empty() {
        return None;
    }
    let which: Vec<String> =
        twins.iter().map(|(t, c)| format!("sweep {t}{}", if *c { " (cancelled)" } else { "" })).collect();
    Some(wire::FieldError {
        field: "spec".into(),
        message: format!(
            "the same spec was submitted before as {}: sweep {id} runs the same collisions again (its aggregates \
             are reused). If that was not meant, `bouncemap cancel {id}`; an Idempotency-Key header (submit \
             --idempotency-key) makes a retried submission return the first sweep instead",
            which.join(", ")
        ),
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
        "UPDATE jobs SET state = 'queued', attempts = 0, not_before = 0, error = NULL, dead_because_of = NULL, updated_at = ?1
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

/// Store these samples (aggregate jobs shared with earlier sweeps, one per key) and
/// collisions for a sweep, in `tx`; returns how many samples already existed.
async fn insert_jobs(
    tx: &mut sqlx::SqliteConnection,
    max_attempts: i64,
    sweep_id: i64,
    spec: &SweepSpec,
    samples: &std::collections::BTreeMap<String, wire::Recipe>,
    cells: &[wire::sweep::Cell],
) -> Result<u64, sqlx::Error> {
    let t = now();
    let mut reused = 0u64;
    let mut sample_ids = std::collections::HashMap::new();
    // Samples built already (a reused one that succeeded; a new one is queued).
    let mut built = std::collections::HashSet::new();
    for (key, recipe) in samples {
        let existing: Option<(i64, JobState)> = sqlx::query_as("SELECT id, state FROM jobs WHERE sample_key = ?")
            .bind(key)
            .fetch_optional(&mut *tx)
            .await?;
        let id = match existing {
            Some((id, st)) => {
                reused += 1;
                if st == JobState::Succeeded {
                    built.insert(id);
                }
                if matches!(st, JobState::Dead | JobState::Cancelled) {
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
                // Static compaction is a simulation: it runs where the sweep's collisions
                // may (a GPU worker claims it); the other methods are geometry (CPU).
                let (backend, precision) = if recipe.method == wire::Method::Sc {
                    (spec.kernel.backend.name(), Some(spec.kernel.precision))
                } else {
                    ("cpu", None)
                };
                let job = JobSpec::Aggregate { recipe: recipe.clone(), precision };
                sqlx::query_scalar(
                    "INSERT INTO jobs (kind, sample_key, spec, state, priority, backend, precision, max_attempts,
                     created_at, updated_at) VALUES ('aggregate', ?, ?, 'queued', ?, ?, ?, ?, ?, ?) RETURNING id",
                )
                .bind(key)
                .bind(serde_json::to_string(&job).unwrap())
                .bind(spec.priority)
                .bind(backend)
                .bind(precision.unwrap_or(wire::Precision::F64).name())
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
    // The collisions, their dependencies and sweep rows many to a statement (a
    // 20,000-collision sweep held the one writer for 2.6 s with four statements a
    // collision). Their ids are given here, after the largest: this transaction holds
    // the one writer, so nothing else inserts meanwhile.
    let first: i64 = sqlx::query_scalar("SELECT COALESCE(MAX(id), 0) + 1 FROM jobs").fetch_one(&mut *tx).await?;
    let mut links: Vec<(i64, i64)> = Vec::with_capacity(2 * cells.len());
    let mut members: Vec<i64> = Vec::with_capacity(cells.len());
    let mut rows = Vec::with_capacity(cells.len());
    for (k, c) in cells.iter().enumerate() {
        let job = collision_job(spec, samples, c);
        let deps = [sample_ids[&c.projectile], sample_ids[&c.target]];
        let state = if deps.iter().all(|d| built.contains(d)) { JobState::Queued } else { JobState::Waiting };
        let id = first + k as i64;
        rows.push((id, serde_json::to_string(&job).unwrap(), state, c));
        links.extend(deps.iter().map(|d| (id, *d)));
        members.push(id);
    }
    // 100 rows a statement (17 parameters each: within SQLite's 32,766).
    for chunk in rows.chunks(100) {
        let mut q = sqlx::QueryBuilder::new(
            "INSERT INTO jobs (id, kind, spec, state, priority, backend, precision, sweep_id, phi_index, v_index,
             orientation_index, b_index, max_attempts, created_at, updated_at, level, size_index) ",
        );
        q.push_values(chunk, |mut b, (id, text, state, c)| {
            b.push_bind(*id)
                .push_bind("collision")
                .push_bind(text.as_str())
                .push_bind(*state)
                .push_bind(spec.priority)
                .push_bind(spec.kernel.backend.name())
                .push_bind(spec.kernel.precision.name())
                .push_bind(sweep_id)
                .push_bind(c.phi_index as i64)
                .push_bind(c.v_index as i64)
                .push_bind(c.orientation_index as i64)
                .push_bind(c.b_index as i64)
                .push_bind(max_attempts)
                .push_bind(t)
                .push_bind(t)
                .push_bind(c.level as i64)
                .push_bind(c.size_index as i64);
        });
        q.build().execute(&mut *tx).await?;
    }
    // 400 rows a statement (two parameters each: within SQLite's 32,766).
    for chunk in links.chunks(400) {
        let mut q = sqlx::QueryBuilder::new("INSERT OR IGNORE INTO job_deps (job_id, dep_id) ");
        q.push_values(chunk, |mut b, (job, dep)| {
            b.push_bind(*job).push_bind(*dep);
        });
        q.build().execute(&mut *tx).await?;
    }
    for chunk in members.chunks(400) {
        let mut q = sqlx::QueryBuilder::new("INSERT INTO sweep_jobs (sweep_id, job_id) ");
        q.push_values(chunk, |mut b, job| {
            b.push_bind(sweep_id).push_bind(*job);
        });
        q.build().execute(&mut *tx).await?;
    }
    Ok(reused)
}

/// One refinement round of an adaptive sweep (`wire::refine`): when none of its
/// collisions is pending, split every decided leaf whose outcome shares differ from an
/// edge neighbour's (below the last level, while the budget allows) and queue the
/// children's collisions and the aggregates they need. Returns the cells split. Called
/// after every result and death of the sweep's jobs and at start (a crash between a
/// result and its round loses nothing); idempotent.
pub async fn refine(state: &AppState, sweep_id: i64) -> Result<usize, sqlx::Error> {
    let mut tx = state.db.begin().await?;
    let n = refine_in(&mut tx, state.cfg.max_attempts, sweep_id).await?;
    tx.commit().await?;
    refined(state, sweep_id, n);
    Ok(n)
}

/// After a round that split `n` cells: wake the claimers, tell the page.
pub(super) fn refined(state: &AppState, sweep_id: i64, n: usize) {
    if n > 0 {
        state.notify.notify_waiters();
        emit_sweep(state, sweep_id, "refined");
        tracing::info!("sweep {sweep_id}: {n} cell(s) split");
    }
}

/// A refinement round inside the caller's transaction (a result's: so no reader sees the
/// sweep finished between the last result of a round and the next round's jobs); when
/// refinement has nothing more to run, the stability probes (`probe_in`). Returns the
/// cells split or probed.
pub(super) async fn refine_in(
    tx: &mut sqlx::SqliteConnection,
    max_attempts: i64,
    sweep_id: i64,
) -> Result<usize, sqlx::Error> {
    // Both rounds wait until none of the sweep's collisions is pending: one count, and
    // every result but a round's last ends here.
    let pending: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM jobs WHERE sweep_id = ? AND kind = 'collision'
         AND state IN ('waiting', 'queued', 'leased', 'failed')",
    )
    .bind(sweep_id)
    .fetch_one(&mut *tx)
    .await?;
    if pending > 0 {
        return Ok(0);
    }
    let n = refine_round_in(&mut *tx, max_attempts, sweep_id).await?;
    if n > 0 {
        return Ok(n);
    }
    probe_in(tx, max_attempts, sweep_id).await
}

/// The refinement round of `refine_in`, none of the sweep's collisions pending.
async fn refine_round_in(
    tx: &mut sqlx::SqliteConnection,
    max_attempts: i64,
    sweep_id: i64,
) -> Result<usize, sqlx::Error> {
    // A fixed or cancelled sweep ends at this one lookup.
    let refine: Option<String> = sqlx::query_scalar(
        "SELECT json_extract(grid, '$.refine') FROM sweeps
         WHERE id = ? AND cancelled = 0 AND json_extract(grid, '$.refine') IS NOT NULL",
    )
    .bind(sweep_id)
    .fetch_optional(&mut *tx)
    .await?;
    let Some(refine) = refine else { return Ok(0) };
    // A grid this build cannot read is logged and counted (`unreadable`); the result
    // that called this round is recorded all the same.
    let refine: wire::StoredRefine = match serde_json::from_str(&refine) {
        Ok(r) => r,
        Err(e) => {
            unreadable("sweep", sweep_id, "grid's refine", e);
            return Ok(0);
        }
    };
    let (g, budget) = (refine.grid, refine.budget);
    let spec_text: String =
        sqlx::query_scalar("SELECT spec FROM sweeps WHERE id = ?").bind(sweep_id).fetch_one(&mut *tx).await?;
    let spec = match SweepSpec::from_json(&spec_text) {
        Ok(spec) => spec,
        Err(e) => {
            unreadable("sweep", sweep_id, "spec", e);
            return Ok(0);
        }
    };
    let pairs = match spec.aggregate.size_pairs() {
        Ok(p) => p,
        Err(e) => {
            unreadable("sweep", sweep_id, "spec's size pairs", format!("{e:?}"));
            return Ok(0);
        }
    };
    let rows = cell_rows(&mut *tx, sweep_id).await?;
    // Each size pair's tree has its own round, the pairs' cells taken in turn.
    let next = wire::refine::next_round_of_pairs(&g, &run_cells(&g, &rows), spec.max_runs_per_cell());
    let bs = spec.impact_parameter.values("impact_parameter").unwrap_or_default();
    let nb = bs.len().max(1);
    // Within the budget: first the orientations mixed cells wait for, then new cells
    // (every impact parameter, orientation and sample pair), in order.
    let mut room = budget.map_or(u64::MAX, |b| b.saturating_sub(rows.len() as u64));
    let mut samples = std::collections::BTreeMap::new();
    let mut cells = Vec::new();
    let mut n = 0;
    let size = |k: usize| pairs.get(k).map(|p| (k, *p));
    for (k, id, have, want) in next.more {
        let Some(size) = size(k) else { continue };
        // The cell's collisions, counted by `run_cells` (one impact parameter: `nb` is 1).
        let more = spec.more_orientations(&g, size, id, (have / nb, want), &bs, &mut samples);
        if more.len() as u64 > room {
            break;
        }
        room -= more.len() as u64;
        cells.extend(more);
        n += 1;
    }
    let per_cell = (nb * spec.collisions_per_point()) as u64;
    for (k, id) in next.cells {
        let Some(size) = size(k) else { continue };
        if per_cell > room {
            break;
        }
        room -= per_cell;
        cells.extend(spec.refined_cell(&g, size, id, &bs, &mut samples));
        n += 1;
    }
    if cells.is_empty() {
        return Ok(0);
    }
    insert_jobs(&mut *tx, max_attempts, sweep_id, &spec, &samples, &cells).await?;
    Ok(n)
}

/// The stability probe round of a sweep (`wire::probe`), inside the caller's
/// transaction (`refine_in`: none of its collisions pending): when its spec asks for probes,
/// each succeeded, decided collision of a boundary cell that has no probe yet gets one:
/// the same job at `dt_factor` × the step of its recorded run, in the same cell, with
/// `probe_of` its original. Boundary cells are found from the originals only, so the
/// round runs once; idempotent. Returns the cells probed.
async fn probe_in(tx: &mut sqlx::SqliteConnection, max_attempts: i64, sweep_id: i64) -> Result<usize, sqlx::Error> {
    let row: Option<(String, String)> = sqlx::query_as("SELECT spec, grid FROM sweeps WHERE id = ? AND cancelled = 0")
        .bind(sweep_id)
        .fetch_optional(&mut *tx)
        .await?;
    let Some((spec_text, grid_text)) = row else { return Ok(0) };
    let spec = match SweepSpec::from_json(&spec_text) {
        Ok(spec) => spec,
        Err(e) => {
            unreadable("sweep", sweep_id, "spec", e);
            return Ok(0);
        }
    };
    let Some(probe) = spec.stability_probe else { return Ok(0) };
    let grid: wire::StoredGrid = match serde_json::from_str(&grid_text) {
        Ok(g) => g,
        Err(e) => {
            unreadable("sweep", sweep_id, "grid", e);
            return Ok(0);
        }
    };
    type Row = (i64, i64, i64, i64, i64, i64, JobState, Option<wire::Outcome>, Option<i64>, Option<f64>);
    let rows: Vec<Row> = sqlx::query_as(
        "SELECT id, size_index, level, phi_index, v_index, b_index, state, outcome, probe_of,
                COALESCE(json_extract(result, '$.dt_s'), json_extract(result, '$.provenance.dt_s')) FROM jobs
         WHERE sweep_id = ? AND kind = 'collision' ORDER BY id",
    )
    .bind(sweep_id)
    .fetch_all(&mut *tx)
    .await?;
    let probed: std::collections::BTreeSet<i64> = rows.iter().filter_map(|r| r.8).collect();
    let fixed = wire::probe::fixed_grid(grid.filling_factors.len(), grid.velocities_m_s.len());
    let g = grid.refine.as_ref().map_or(fixed, |r| r.grid);
    let cell = |r: &Row| g.cell_at(r.2 as u32, r.3 as usize, r.4 as usize);
    let originals: Vec<&Row> = rows.iter().filter(|r| r.8.is_none()).collect();
    let runs: Vec<wire::probe::Run> = originals
        .iter()
        .map(|r| wire::probe::Run {
            tree: (r.1 as usize, r.5 as usize),
            cell: cell(r),
            outcome: (r.6 == JobState::Succeeded).then_some(r.7).flatten(),
        })
        .collect();
    let boundary = wire::probe::boundary(&g, &runs);
    let due: Vec<(i64, f64, (usize, usize), wire::refine::CellId)> = originals
        .iter()
        .filter(|r| r.6 == JobState::Succeeded && r.7.is_some_and(wire::Outcome::is_decided) && !probed.contains(&r.0))
        .filter_map(|r| Some((r.0, r.9.filter(|d| *d > 0.0)?, (r.1 as usize, r.5 as usize), cell(r))))
        .filter(|(_, _, tree, c)| boundary.contains(&(*tree, *c)))
        .collect();
    let t = now();
    let mut cells = std::collections::BTreeSet::new();
    for (original, dt_s, tree, c) in due {
        let text: String =
            sqlx::query_scalar("SELECT spec FROM jobs WHERE id = ?").bind(original).fetch_one(&mut *tx).await?;
        let Ok(JobSpec::Collision(mut job)) = serde_json::from_str::<JobSpec>(&text) else {
            unreadable("job", original, "spec", "not a collision job");
            continue;
        };
        job.kernel.dt_s = Some(probe.dt_s(dt_s));
        job.max_steps = Some(probe.max_steps(job.max_steps.unwrap_or(wire::sweep::DEFAULT_MAX_STEPS_PER_COLLISION)));
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO jobs (kind, spec, state, priority, backend, precision, sweep_id, phi_index, v_index,
             orientation_index, b_index, max_attempts, created_at, updated_at, level, size_index, probe_of)
             SELECT 'collision', ?, 'queued', priority, backend, precision, sweep_id, phi_index, v_index,
             orientation_index, b_index, ?, ?, ?, level, size_index, id FROM jobs WHERE id = ? RETURNING id",
        )
        .bind(serde_json::to_string(&JobSpec::Collision(job)).unwrap())
        .bind(max_attempts)
        .bind(t)
        .bind(t)
        .bind(original)
        .fetch_one(&mut *tx)
        .await?;
        sqlx::query("INSERT INTO job_deps (job_id, dep_id) SELECT ?, dep_id FROM job_deps WHERE job_id = ?")
            .bind(id)
            .bind(original)
            .execute(&mut *tx)
            .await?;
        sqlx::query("INSERT OR IGNORE INTO sweep_jobs (sweep_id, job_id) VALUES (?, ?)")
            .bind(sweep_id)
            .bind(id)
            .execute(&mut *tx)
            .await?;
        cells.insert((tree, c));
    }
    if !cells.is_empty() {
        tracing::info!("sweep {sweep_id}: stability probes queued for {} boundary cell(s)", cells.len());
    }
    Ok(cells.len())
}

/// An adaptive sweep's collision: its size pair, level, φ index, v index, state and
/// outcome.
pub type CellState = (i64, i64, i64, i64, JobState, Option<wire::Outcome>);

pub async fn cell_rows(conn: &mut sqlx::SqliteConnection, sweep_id: i64) -> Result<Vec<CellState>, sqlx::Error> {
    sqlx::query_as(
        "SELECT size_index, level, phi_index, v_index, state, outcome FROM jobs
         WHERE sweep_id = ? AND kind = 'collision' AND probe_of IS NULL",
    )
    .bind(sweep_id)
    .fetch_all(conn)
    .await
}

/// The job of one of a sweep's collision cells (its aggregates' hashes are filled in
/// when it is claimed).
pub(crate) fn collision_job(
    spec: &SweepSpec,
    samples: &std::collections::BTreeMap<String, wire::Recipe>,
    c: &wire::sweep::Cell,
) -> JobSpec {
    JobSpec::Collision(wire::CollisionJob {
        projectile: wire::ArtifactRef { hash: String::new(), recipe: samples[&c.projectile].clone() },
        target: wire::ArtifactRef { hash: String::new(), recipe: samples[&c.target].clone() },
        velocity_m_s: c.velocity_m_s,
        impact_parameter: c.impact_parameter,
        orientation: c.orientation,
        orientation_seed: c.orientation_seed,
        kernel: wire::KernelSettings { dt_s: c.dt_s.or(spec.kernel.dt_s), ..spec.kernel.clone() },
        max_time_s: spec.max_time_s,
        frames: spec.frames,
        max_steps: spec.max_steps_per_collision,
        extend_undecided: spec.extend_undecided.filter(|f| *f > 1.0),
        material: spec.material.clone(),
    })
}

/// The cells an adaptive sweep has run, per size pair (each its own tree), from its
/// collision rows (size pair, level, φ index, v index on the finest grid, state,
/// outcome): decided where every collision of the cell succeeded.
pub fn run_cells(
    g: &wire::refine::Grid,
    rows: &[CellState],
) -> std::collections::BTreeMap<usize, Vec<wire::refine::Leaf>> {
    use wire::refine::{slot, CellId, Leaf};
    // (size pair, cell) → (outcome counts, or none while one is not decided; collisions)
    type Counts = (Option<[usize; 3]>, usize);
    let mut cells: std::collections::BTreeMap<(usize, CellId), Counts> = Default::default();
    for (size, level, fi, fj, st, outcome) in rows {
        let id = g.cell_at(*level as u32, *fi as usize, *fj as usize);
        let (e, runs) = cells.entry((*size as usize, id)).or_insert((Some([0; 3]), 0));
        *runs += 1;
        match (*st, *outcome) {
            (JobState::Succeeded, Some(o)) => {
                if let (Some(c), Some(k)) = (e.as_mut(), slot(o)) {
                    c[k] += 1;
                }
            }
            _ => *e = None,
        }
    }
    // A cell whose collisions are all undecided or inaccurate has no outcome to compare.
    let mut out: std::collections::BTreeMap<usize, Vec<Leaf>> = Default::default();
    for ((size, id), (counts, runs)) in cells {
        out.entry(size).or_default().push(Leaf { id, counts: counts.filter(|c| c.iter().sum::<usize>() > 0), runs });
    }
    out
}
