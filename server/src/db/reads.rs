//! Reads: state counts, a sweep's status and map rows, a job's detail.

use super::*;
use std::sync::Arc;
use wire::JobState;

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
        let Ok(state) = st.parse::<JobState>() else {
            tracing::error!("the database holds {n} jobs in an unknown state {st:?}");
            continue;
        };
        *c.of(state) = n;
    }
    Ok(c)
}

pub async fn sweep_status(pool: &SqlitePool, id: i64) -> Result<Option<wire::SweepStatus>, sqlx::Error> {
    // Name, created at, cancelled, the grid's size pairs (JSON) and material (name).
    type Row = (String, f64, i64, Option<String>, Option<String>);
    let row: Option<Row> = sqlx::query_as(
        "SELECT name, created_at, cancelled, grid -> '$.size_pairs', grid ->> '$.material' FROM sweeps WHERE id = ?",
    )
    .bind(id)
    .fetch_optional(pool)
    .await?;
    let Some((name, created_at, cancelled, pairs, material)) = row else {
        return Ok(None);
    };
    // Grids stored before materials travelled name none: silicate's.
    let material = material.unwrap_or_else(wire::provenance::Material::silicate_name);
    // Listed only for a sweep over sizes (one pair: nothing to choose).
    let size_pairs: Vec<[f64; 2]> = pairs.and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default();
    let size_pairs = if size_pairs.len() > 1 { size_pairs } else { Vec::new() };
    let counts = counts(pool, Some(id)).await?;
    let undecided = wire::Outcome::Undecided.name();
    let inaccurate = wire::Outcome::Inaccurate.name();
    // Collisions: all, done (a final state), mean wall, undecided, inaccurate, cancelled,
    // succeeded.
    type Tally = (i64, i64, Option<f64>, i64, i64, i64, i64);
    let (total, done, mean_wall, n_undecided, n_inaccurate, n_cancelled, n_succeeded): Tally = sqlx::query_as(
        "SELECT COUNT(*), SUM(CASE WHEN state IN ('succeeded', 'dead', 'cancelled') THEN 1 ELSE 0 END),
                AVG(CASE WHEN state = 'succeeded' THEN wall_time_s END),
                SUM(CASE WHEN state = 'succeeded' AND outcome = ? THEN 1 ELSE 0 END),
                SUM(CASE WHEN state = 'succeeded' AND outcome = ? THEN 1 ELSE 0 END),
                SUM(CASE WHEN state = 'cancelled' THEN 1 ELSE 0 END),
                SUM(CASE WHEN state = 'succeeded' THEN 1 ELSE 0 END)
         FROM jobs WHERE sweep_id = ? AND kind = 'collision'",
    )
    .bind(undecided)
    .bind(inaccurate)
    .bind(id)
    .fetch_one(pool)
    .await?;
    let unfinished = counts.waiting + counts.queued + counts.leased + counts.failed;
    let remaining = (total - done).max(0) as f64;
    let eta_s = mean_wall.map(|w| remaining * w / (counts.leased.max(1) as f64));
    Ok(Some(wire::SweepStatus {
        id,
        name,
        material,
        created_at,
        cancelled: cancelled != 0,
        counts,
        collisions_total: total as u64,
        collisions_done: done as u64,
        collisions_undecided: n_undecided as u64,
        collisions_inaccurate: n_inaccurate as u64,
        collisions_cancelled: n_cancelled as u64,
        collisions_succeeded: n_succeeded as u64,
        finished: unfinished == 0,
        eta_s: if unfinished == 0 { Some(0.0) } else { eta_s },
        refinement: refinement(pool, id).await?,
        size_pairs,
        workers: lease_holders(pool, id).await?,
    }))
}

/// The workers holding a sweep's jobs now (leases not yet expired), by job.
async fn lease_holders(pool: &SqlitePool, id: i64) -> Result<Vec<wire::LeaseHolder>, sqlx::Error> {
    // Job, worker, progress, Slurm task.
    type Holder = (i64, Option<String>, Option<f64>, Option<String>);
    let rows: Vec<Holder> = sqlx::query_as(
        "SELECT j.id, j.lease_worker,
                CAST(json_extract(j.progress, '$.steps') AS REAL) / NULLIF(json_extract(j.progress, '$.max_steps'), 0),
                j.lease_slurm
         FROM sweep_jobs s JOIN jobs j ON j.id = s.job_id
         WHERE s.sweep_id = ? AND j.state = 'leased' AND j.lease_expires_at > ? ORDER BY j.id",
    )
    .bind(id)
    .bind(now())
    .fetch_all(pool)
    .await?;
    rows.into_iter()
        .map(|(job_id, worker, progress, slurm)| {
            let slurm = slurm
                .map(|t| {
                    serde_json::from_str::<wire::SlurmTask>(&t).map_err(|e| unreadable("job", job_id, "lease_slurm", e))
                })
                .transpose()?;
            Ok(wire::LeaseHolder {
                worker: worker.unwrap_or_default(),
                job_id,
                progress: progress.map(|p| p.min(1.0)),
                slurm,
            })
        })
        .collect()
}

/// An adaptive sweep's refinement: cells per level, finished and split, and the
/// boundary cells it cannot resolve further or may not split for the budget.
async fn refinement(pool: &SqlitePool, id: i64) -> Result<Option<wire::RefinementStatus>, sqlx::Error> {
    let grid: Option<String> = sqlx::query_scalar("SELECT json_extract(grid, '$.refine') FROM sweeps WHERE id = ?")
        .bind(id)
        .fetch_optional(pool)
        .await?
        .flatten();
    let Some(r) = grid else { return Ok(None) };
    let r = serde_json::from_str::<wire::StoredRefine>(&r).map_err(|e| unreadable("sweep", id, "grid's refine", e))?;
    let g = &r.grid;
    let mut conn = pool.acquire().await?;
    let spec: String =
        sqlx::query_scalar("SELECT spec FROM sweeps WHERE id = ?").bind(id).fetch_one(&mut *conn).await?;
    let spec = wire::SweepSpec::from_json(&spec).map_err(|e| unreadable("sweep", id, "spec", e))?;
    let rows = super::cell_rows(&mut conn, id).await?;
    // Per size pair (each its own tree), summed over the pairs.
    let runs = super::run_cells(g, &rows);
    // Collisions beyond a cell's own orientations (every impact parameter: one here).
    let own = spec.collisions_per_point();
    let added: Vec<usize> = runs.values().flatten().map(|l| l.runs.saturating_sub(own)).filter(|a| *a > 0).collect();
    let run_ids: std::collections::BTreeSet<_> =
        runs.iter().flat_map(|(k, run)| run.iter().map(move |l| (*k, l.id))).collect();
    let mut per: std::collections::BTreeMap<(usize, wire::refine::CellId), bool> = Default::default();
    for (size, level, fi, fj, st, _) in &rows {
        let c = g.cell_at(*level as u32, *fi as usize, *fj as usize);
        let fin = matches!(st, JobState::Succeeded | JobState::Dead | JobState::Cancelled);
        let e = per.entry((*size as usize, c)).or_insert(true);
        *e &= fin;
    }
    let per_level = (0..=g.levels)
        .map(|l| {
            let at: Vec<_> = per.iter().filter(|((_, c), _)| c.level == l).collect();
            wire::LevelCount {
                level: l,
                cells: at.len(),
                finished: at.iter().filter(|(_, f)| **f).count(),
                split: at
                    .iter()
                    .filter(|((k, c), _)| c.children().iter().any(|kid| run_ids.contains(&(*k, *kid))))
                    .count(),
            }
        })
        .collect();
    let pending = per.values().any(|f| !f);
    let boundary_cells = runs
        .values()
        .map(|run| {
            wire::refine::differing(g, &wire::refine::leaves(run)).iter().filter(|c| c.level == g.levels).count()
        })
        .sum();
    let over_budget =
        if pending { 0 } else { wire::refine::next_round_of_pairs(g, &runs, spec.max_runs_per_cell()).len() };
    Ok(Some(wire::RefinementStatus {
        levels: g.levels,
        budget: r.budget,
        per_level,
        boundary_cells,
        over_budget,
        orientations_added: added.iter().sum(),
        cells_given_orientations: added.len(),
    }))
}

pub async fn sweep_ids(pool: &SqlitePool) -> Result<Vec<i64>, sqlx::Error> {
    let rows: Vec<(i64,)> = sqlx::query_as("SELECT id FROM sweeps ORDER BY id").fetch_all(pool).await?;
    Ok(rows.into_iter().map(|r| r.0).collect())
}

pub async fn job_detail(pool: &SqlitePool, id: i64) -> Result<Option<wire::reads::JobDetail>, sqlx::Error> {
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
    let attempt_history = sqlx::query(
        "SELECT number, worker, started_at, ended_at, outcome, error, resumed_from_step FROM attempts WHERE job_id = ? ORDER BY id",
    )
    .bind(id)
    .fetch_all(pool)
    .await?
    .into_iter()
    .map(|a| {
        Ok(wire::reads::AttemptRecord {
            number: a.try_get(0)?,
            worker: a.try_get(1)?,
            started_at: a.try_get(2)?,
            ended_at: a.try_get(3)?,
            outcome: a.try_get(4)?,
            error: a.try_get(5)?,
            resumed_from_step: a.try_get(6)?,
        })
    })
    .collect::<Result<Vec<_>, sqlx::Error>>()?;
    let sweeps: Vec<(i64,)> =
        sqlx::query_as("SELECT sweep_id FROM sweep_jobs WHERE job_id = ?").bind(id).fetch_all(pool).await?;
    Ok(Some(wire::reads::JobDetail {
        id: r.try_get(0)?,
        kind: r.try_get(1)?,
        state: r.try_get(2)?,
        spec: parse(r.try_get(3)?),
        sweep_id: r.try_get(4)?,
        sweep_ids: sweeps.into_iter().map(|s| s.0).collect(),
        phi_index: r.try_get(5)?,
        v_index: r.try_get(6)?,
        orientation_index: r.try_get(7)?,
        b_index: r.try_get(8)?,
        attempts: r.try_get(9)?,
        max_attempts: r.try_get(10)?,
        lease_worker: r.try_get(11)?,
        lease_expires_at: r.try_get(12)?,
        progress: parse(r.try_get(13)?),
        checkpoint_step: r.try_get(14)?,
        artifact: r.try_get(15)?,
        result: parse(r.try_get(16)?),
        error: r.try_get(17)?,
        created_at: r.try_get(18)?,
        updated_at: r.try_get(19)?,
        priority: r.try_get(20)?,
        backend: r.try_get(21)?,
        precision: r.try_get(22)?,
        attempt_history,
    }))
}

/// The map's rows: one per collision job of the sweep, typed (by column name, the
/// vocabulary as its types), with the stored result's core (`wire::StoredResult`: the
/// maps, CSVs and models read their fields off it, not off JSON paths).
#[derive(Clone, Debug, sqlx::FromRow)]
pub struct CellRow {
    #[sqlx(rename = "id")]
    pub job_id: i64,
    /// The size pair (into the grid's `size_pairs`; 0 in a sweep of one size).
    pub size_index: i64,
    pub phi_index: i64,
    pub v_index: i64,
    pub orientation_index: i64,
    pub b_index: i64,
    pub state: JobState,
    pub gamma: Option<f64>,
    pub gamma2: Option<f64>,
    pub outcome: Option<wire::Outcome>,
    /// Refinement level; the cell's own φ and v (its job's).
    pub level: i64,
    pub filling_factor: Option<f64>,
    pub velocity_m_s: Option<f64>,
    /// A finished collision's result (its core and wall time).
    #[sqlx(skip)]
    pub result: Option<wire::StoredResult>,
    /// The recorded run's time step: the result's, or (older results) its provenance's.
    pub dt_s: Option<f64>,
    /// A stability probe's original (`wire::probe`).
    pub probe_of: Option<i64>,
}

/// A row as read: the result as text, parsed by `read_sweep_cells`.
#[derive(sqlx::FromRow)]
struct CellRecord {
    #[sqlx(flatten)]
    row: CellRow,
    result: Option<String>,
}

impl CellRow {
    /// The result's masses and mass transfer (finished collisions that record them).
    pub fn masses(&self) -> wire::map::CellMasses {
        let c = self.result.as_ref().map(|r| &r.core);
        wire::map::CellMasses {
            projectile_kg: c.and_then(|c| c.projectile_mass_kg),
            target_kg: c.and_then(|c| c.target_mass_kg),
            transfer: c.and_then(|c| c.mass_transfer),
        }
    }
}

/// A sweep's name, grid and collision rows.
pub type SweepCells = (String, wire::StoredGrid, Vec<CellRow>);

/// A sweep's cells, the read shared with any parallel reader of the same
/// (`crate::coalesce`).
pub async fn sweep_cells(state: &AppState, id: i64) -> Result<Option<Arc<SweepCells>>, sqlx::Error> {
    state.cells.get(id, || read_sweep_cells(&state.read, id)).await
}

/// A stored text that does not parse as what this build wrote there: an error naming
/// the table, the row and the column, logged and counted (`bouncemap_unreadable_rows_total`),
/// never a silent default.
pub fn unreadable(table: &str, id: i64, column: &str, e: impl std::fmt::Display) -> sqlx::Error {
    super::UNREADABLE_ROWS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let message = format!("{table} {id}: its {column} does not parse: {e}");
    tracing::error!("{message}");
    sqlx::Error::Decode(message.into())
}

async fn read_sweep_cells(pool: &SqlitePool, id: i64) -> Result<Option<SweepCells>, sqlx::Error> {
    let row: Option<(String, String)> =
        sqlx::query_as("SELECT name, grid FROM sweeps WHERE id = ?").bind(id).fetch_optional(pool).await?;
    let Some((name, grid)) = row else { return Ok(None) };
    let grid: wire::StoredGrid = serde_json::from_str(&grid).map_err(|e| unreadable("sweep", id, "grid", e))?;
    // The result without what the map never reads (the provenance and the ledger, the
    // bulk of a stored result); the step of older results from their provenance.
    let records: Vec<CellRecord> = sqlx::query_as(
        "SELECT id, size_index, phi_index, v_index, orientation_index, b_index, state, gamma, gamma2, outcome, level,
                probe_of,
                json_extract(spec, '$.projectile.recipe.filling_factor') AS filling_factor,
                json_extract(spec, '$.velocity_m_s') AS velocity_m_s,
                CASE WHEN state = 'succeeded' THEN json_remove(result, '$.provenance', '$.ledger') END AS result,
                CASE WHEN state = 'succeeded'
                     THEN COALESCE(json_extract(result, '$.dt_s'), json_extract(result, '$.provenance.dt_s')) END AS dt_s
         FROM jobs WHERE sweep_id = ? AND kind = 'collision'
         ORDER BY size_index, level, phi_index, v_index, b_index, orientation_index, id",
    )
    .bind(id)
    .fetch_all(pool)
    .await?;
    let mut rows = Vec::with_capacity(records.len());
    for CellRecord { mut row, result } in records {
        if let Some(text) = result {
            row.result = Some(serde_json::from_str(&text).map_err(|e| unreadable("job", row.job_id, "result", e))?);
        }
        rows.push(row);
    }
    Ok(Some((name, grid, rows)))
}

/// A sweep's spec as submitted (its text).
pub async fn sweep_spec(pool: &SqlitePool, id: i64) -> Result<Option<String>, sqlx::Error> {
    sqlx::query_scalar("SELECT spec FROM sweeps WHERE id = ?").bind(id).fetch_optional(pool).await
}

/// What a sweep's collision model needs besides its map.
pub struct ModelInputs {
    /// The submitted spec (JSON).
    pub spec: String,
    /// The material of its first finished collision.
    pub material: Value,
    /// Each distinct code version, commit, backend, precision, adapter and dt among its
    /// results.
    pub provenance: Vec<Value>,
    /// The finished collisions' fragment masses (kg, count) by job id, where recorded.
    pub fragments: std::collections::BTreeMap<i64, Vec<(f64, u64)>>,
}

pub async fn sweep_model_inputs(pool: &SqlitePool, id: i64) -> Result<Option<ModelInputs>, sqlx::Error> {
    let spec: Option<String> =
        sqlx::query_scalar("SELECT spec FROM sweeps WHERE id = ?").bind(id).fetch_optional(pool).await?;
    let Some(spec) = spec else { return Ok(None) };
    let material: Option<String> = sqlx::query_scalar(
        "SELECT json_extract(result, '$.provenance.material') FROM jobs
         WHERE sweep_id = ? AND kind = 'collision' AND state = 'succeeded' ORDER BY id LIMIT 1",
    )
    .bind(id)
    .fetch_optional(pool)
    .await?
    .flatten();
    let rows: Vec<(Option<String>,)> = sqlx::query_as(
        "SELECT DISTINCT json_object(
             'code_version', json_extract(result, '$.provenance.code_version'),
             'commit', json_extract(result, '$.provenance.commit'),
             'backend', json_extract(result, '$.provenance.backend'),
             'precision', json_extract(result, '$.provenance.precision'),
             'adapter', json_extract(result, '$.provenance.adapter'),
             'dt_s', json_extract(result, '$.provenance.dt_s'))
         FROM jobs WHERE sweep_id = ? AND kind = 'collision' AND state = 'succeeded'",
    )
    .bind(id)
    .fetch_all(pool)
    .await?;
    let parse = |t: Option<String>| t.and_then(|t| serde_json::from_str::<Value>(&t).ok()).unwrap_or(Value::Null);
    let provenance = rows.into_iter().map(|(t,)| parse(t)).collect();
    let rows: Vec<(i64, String)> = sqlx::query_as(
        "SELECT id, result -> '$.fragment_masses_kg' FROM jobs
         WHERE sweep_id = ? AND kind = 'collision' AND state = 'succeeded'
           AND json_type(result, '$.fragment_masses_kg') = 'array'",
    )
    .bind(id)
    .fetch_all(pool)
    .await?;
    // A list that does not parse (a result no worker of this build wrote) is left out.
    let fragments = rows.into_iter().filter_map(|(job, t)| Some((job, serde_json::from_str(&t).ok()?))).collect();
    Ok(Some(ModelInputs { spec, material: parse(material), provenance, fragments }))
}

/// Per φ column of a sweep, the mean φ of its collisions' aggregates (projectile and
/// target) by `def`, as their builds measured it (the aggregate results' summaries).
pub async fn measured_phis(
    pool: &SqlitePool,
    id: i64,
    def: wire::PhiDefinition,
) -> Result<std::collections::BTreeMap<i64, f64>, sqlx::Error> {
    let field = match def {
        wire::PhiDefinition::Outer => "$.summary.filling_factor",
        wire::PhiDefinition::Centres => "$.summary.filling_factor_centres",
        wire::PhiDefinition::Gyration => "$.summary.filling_factor_gyration",
    };
    let rows: Vec<(i64, Option<f64>, i64)> = sqlx::query_as(
        "SELECT c.phi_index, AVG(json_extract(a.result, ?)),
                COUNT(DISTINCT CASE WHEN json_extract(a.result, ?) IS NOT NULL THEN a.id END)
         FROM jobs c JOIN job_deps d ON d.job_id = c.id JOIN jobs a ON a.id = d.dep_id
         WHERE c.sweep_id = ? AND c.kind = 'collision' AND a.state = 'succeeded'
         GROUP BY c.phi_index",
    )
    .bind(field)
    .bind(field)
    .bind(id)
    .fetch_all(pool)
    .await?;
    // Both aggregates of the column measured (the projectile's and the target's).
    Ok(rows.into_iter().filter_map(|(k, v, n)| v.filter(|_| n == 2).map(|v| (k, v))).collect())
}
