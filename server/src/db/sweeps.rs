//! Sweeps: stored with their jobs (aggregates shared between sweeps), cancelled, retried.

use super::*;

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
            frames: spec.frames,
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
