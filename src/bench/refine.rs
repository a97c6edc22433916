//! `bench refine`: an adaptive map against the full grid it stands for (issue 16) on
//! this machine. The full grid (`count·2^levels` cells per axis, head-on, aligned) is
//! run; the adaptive sweep runs its coarse grid and then its rounds (`wire::refine`, the
//! coordinator's rule), with each cell's collision the same function of (φ, v) as the
//! full grid's — its finest cells are the full grid's own (the same bits), so they are
//! looked up, not run twice. Reported: the fraction of the full grid's collisions the
//! adaptive map ran (every cell of its tree counts, looked up or not), and the fraction
//! of the full grid's cells whose outcome its covering leaf gives the same.

use crate::aggregates::build;
use anyhow::{Context, Result};
use kernel::collision::{self, CollisionSpec, StopRule, Thresholds};
use rayon::prelude::*;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::time::Instant;
use wire::refine::{CellId, Grid, Leaf};
use wire::{Outcome, Recipe};

#[derive(Clone, Copy)]
pub(crate) struct Run {
    pub gamma: f64,
    pub gamma2: f64,
    /// The classifier's outcome (fixed step), or the verdict (`Cells::with_tolerance`).
    pub outcome: Outcome,
    pub energy_error_rel: f64,
    /// The recorded run's step and how many runs before it missed the tolerance.
    pub dt_s: f64,
    pub rejected: usize,
}

/// One collision per (φ, v): two CPE of `diameter_um` (seeds 1 and 2), head-on, aligned,
/// at time step `dt_s`.
pub(crate) struct Cells {
    pub diameter_um: f64,
    pub cap_s: f64,
    pub dt_s: f64,
    /// Where the collisions run (the aggregates are built on the CPU).
    backend: kernel::Backend,
    /// Run each collision under the step plan of this energy tolerance (the runner's:
    /// the model's step at its speed, re-run while it misses) instead of at `dt_s`.
    tolerance: Option<f64>,
    aggregates:
        std::sync::Mutex<HashMap<u64, std::sync::Arc<(kernel::aggregate::Aggregate, kernel::aggregate::Aggregate)>>>,
    done: std::sync::Mutex<HashMap<(u64, u64), Run>>,
}

impl Cells {
    fn pair(&self, phi: f64) -> Result<std::sync::Arc<(kernel::aggregate::Aggregate, kernel::aggregate::Aggregate)>> {
        if let Some(p) = self.aggregates.lock().unwrap().get(&phi.to_bits()) {
            return Ok(p.clone());
        }
        let recipe = |seed| Recipe {
            method: wire::Method::Cpe,
            diameter_um: self.diameter_um,
            filling_factor: Some(phi),
            seed,
            migration: Default::default(),
            migration_probabilities: None,
            filling_factor_definition: Default::default(),
        };
        let p = std::sync::Arc::new((build(&recipe(1))?, build(&recipe(2))?));
        self.aggregates.lock().unwrap().insert(phi.to_bits(), p.clone());
        Ok(p)
    }

    pub fn new(diameter_um: f64, cap_s: f64, dt_s: f64) -> Cells {
        Cells::on(kernel::Backend::Cpu, diameter_um, cap_s, dt_s)
    }

    /// Cells whose collisions run on `backend`.
    pub fn on(backend: kernel::Backend, diameter_um: f64, cap_s: f64, dt_s: f64) -> Cells {
        Cells {
            diameter_um,
            cap_s,
            dt_s,
            backend,
            tolerance: None,
            aggregates: Default::default(),
            done: Default::default(),
        }
    }

    /// Each collision under the runner's step plan for this tolerance (its largest step
    /// `dt_s`), its outcome the verdict (`inaccurate` where it cannot meet it).
    pub fn with_tolerance(mut self, tolerance: f64) -> Cells {
        self.tolerance = Some(tolerance);
        self
    }

    /// The collisions at these points not run yet, in parallel.
    pub fn run_all(&self, points: &[(f64, f64)]) -> Result<usize> {
        let todo: Vec<(f64, f64)> = {
            let done = self.done.lock().unwrap();
            let mut seen = std::collections::HashSet::new();
            points
                .iter()
                .copied()
                .filter(|(p, v)| {
                    !done.contains_key(&(p.to_bits(), v.to_bits())) && seen.insert((p.to_bits(), v.to_bits()))
                })
                .collect()
        };
        for (p, _) in &todo {
            self.pair(*p)?;
        }
        let results: Vec<Result<((u64, u64), Run)>> = todo
            .par_iter()
            .map(|&(phi, v)| {
                let pair = self.pair(phi)?;
                let mut prep = collision::prepare(&pair.0, &pair.1, &CollisionSpec::head_on(v))?;
                let max_time_s = prep.default_max_time_s().min(self.cap_s);
                let plan = wire::accuracy::StepPlan {
                    tolerance: self.tolerance.unwrap_or(wire::accuracy::DEFAULT_ENERGY_TOLERANCE),
                    fixed_dt_s: self.tolerance.is_none().then_some(self.dt_s),
                    max_dt_s: self.dt_s,
                    max_steps: wire::sweep::DEFAULT_MAX_STEPS_PER_COLLISION,
                };
                let mut attempts = collision::Attempts::new(plan, v, max_time_s);
                let settings = collision::RunSettings {
                    rule: StopRule::with_max_time(max_time_s),
                    thresholds: Thresholds::default(),
                    // The runner's cadence: the error is measured at the rows it checks.
                    record_every: collision::DEFAULT_RECORD_EVERY_STEPS,
                    keep_frames: 0,
                    extend_to_s: None,
                };
                let (run, _) = collision::run_checked(&self.backend, &mut prep, &settings, &mut attempts, |_, _| {})?;
                let a = &run.analysis;
                let err = kernel::ledger::energy_error_rel(&run.ledger);
                let outcome = match self.tolerance {
                    Some(t) if !plan.meets(err) => wire::accuracy::verdict(a.outcome, run.stop_reason, err, t),
                    _ => a.outcome,
                };
                let r = Run {
                    gamma: a.gamma,
                    gamma2: a.gamma2,
                    outcome,
                    energy_error_rel: err,
                    dt_s: attempts.dt_s(),
                    rejected: attempts.rejected.len(),
                };
                Ok(((phi.to_bits(), v.to_bits()), r))
            })
            .collect();
        let mut done = self.done.lock().unwrap();
        for r in results {
            let (k, run) = r?;
            done.insert(k, run);
        }
        Ok(todo.len())
    }

    pub fn get(&self, phi: f64, v: f64) -> Run {
        self.done.lock().unwrap()[&(phi.to_bits(), v.to_bits())]
    }
}

pub fn run(diameter_um: f64, grid: Grid, cap_s: f64, out_prefix: &Path) -> Result<()> {
    let t0 = Instant::now();
    let cells = Cells::new(diameter_um, cap_s, wire::sweep::DEFAULT_DT_S);
    let (nf, nv) = grid.fine();
    let (phis, vs) = grid.fine_axes();
    let full: Vec<(f64, f64)> = phis.iter().flat_map(|&p| vs.iter().map(move |&v| (p, v))).collect();
    let mut bar = crate::progress::Progress::new(full.len() as u64, "collisions", "bench refine (full grid)");
    // The full grid, in rows of φ so progress shows.
    for (k, row) in full.chunks(nv).enumerate() {
        cells.run_all(row)?;
        bar.note(
            ((k + 1) * nv) as u64,
            format!("full grid: φ {:.4} done ({:.0} s)", phis[k], t0.elapsed().as_secs_f64()),
        );
    }
    bar.finish(format!("full grid: {} collisions in {:.0} s", full.len(), t0.elapsed().as_secs_f64()));
    let t_full = t0.elapsed().as_secs_f64();
    // The adaptive sweep: coarse grid, then rounds.
    let t1 = Instant::now();
    let mut tree: BTreeMap<CellId, Run> = BTreeMap::new();
    let mut round: Vec<CellId> = grid.coarse().collect();
    let mut rounds = 0;
    while !round.is_empty() {
        rounds += 1;
        let points: Vec<(f64, f64)> = round.iter().map(|c| (grid.phi(c.level, c.i), grid.v(c.level, c.j))).collect();
        let ran = cells.run_all(&points)?;
        eprintln!("adaptive round {rounds}: {} cells ({ran} new collisions)", round.len());
        for (c, (p, v)) in round.iter().zip(&points) {
            tree.insert(*c, cells.get(*p, *v));
        }
        let run: Vec<Leaf> = tree
            .iter()
            .map(|(c, r)| {
                let mut counts = [0; 3];
                // An undecided or inaccurate cell has no outcome to compare.
                let slot = wire::refine::slot(r.outcome);
                slot.inspect(|k| counts[*k] = 1);
                Leaf { id: *c, counts: slot.map(|_| counts) }
            })
            .collect();
        round = wire::refine::next_round(&grid, &run);
    }
    let t_adaptive = t1.elapsed().as_secs_f64();
    // Compare: each full-grid cell against the deepest adaptive cell covering it.
    let mut same = 0;
    let mut map_cells = Vec::new();
    for (i, &phi) in phis.iter().enumerate() {
        for (j, &v) in vs.iter().enumerate() {
            let leaf = (0..=grid.levels)
                .rev()
                .map(|l| grid.cell_at(l, i, j))
                .find(|c| tree.contains_key(c))
                .expect("the coarse grid covers every cell");
            let (a, f) = (tree[&leaf], cells.get(phi, v));
            same += usize::from(a.outcome == f.outcome);
        }
    }
    for (c, r) in &tree {
        let (fi, fj) = grid.fine_index(*c);
        map_cells.push((*c, fi, fj, *r));
    }
    let n_full = nf * nv;
    let fraction_run = tree.len() as f64 / n_full as f64;
    let fraction_same = same as f64 / n_full as f64;
    let per_level: Vec<usize> = (0..=grid.levels).map(|l| tree.keys().filter(|c| c.level == l).count()).collect();
    let report = serde_json::json!({
        "aggregates": format!("CPE {diameter_um} µm, seeds 1 and 2, head-on, aligned"),
        "domain": {"filling_factor": grid.phi, "velocity_m_s": grid.v},
        "coarse": [grid.n_phi, grid.n_v],
        "levels": grid.levels,
        "full_grid": [nf, nv],
        "max_time_us": cap_s * 1e6,
        "adaptive_cells_per_level": per_level,
        "adaptive_collisions": tree.len(),
        "full_collisions": n_full,
        "fraction_of_collisions": fraction_run,
        "cells_same_outcome": same,
        "fraction_same_outcome": fraction_same,
        "rounds": rounds,
        "wall_s_full_grid": t_full,
        "wall_s_adaptive_extra": t_adaptive,
        "threads": rayon::current_num_threads(),
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    // Both maps as figures (the coordinator's renderer).
    let as_map =
        |cells: Vec<wire::map::MapCell>| wire::map::Map::new(0, (phis.clone(), vs.clone(), vec![0.0]), 1, cells);
    let mc = |k: usize, fi, fj, level, span, phi, v, r: Run| wire::map::MapCell {
        filling_factor: Some(phi),
        velocity_m_s: Some(v),
        level,
        span,
        ..wire::map::MapCell::finished(k as i64, (fi, fj, 0), r.gamma, r.gamma2, r.outcome)
    };
    let full_map = as_map(
        (0..nf)
            .flat_map(|i| (0..nv).map(move |j| (i, j)))
            .enumerate()
            .map(|(k, (i, j))| mc(k, i, j, 0, 1, phis[i], vs[j], cells.get(phis[i], vs[j])))
            .collect(),
    );
    let adaptive_map = as_map(
        map_cells
            .iter()
            .enumerate()
            .map(|(k, (c, fi, fj, r))| {
                mc(k, *fi, *fj, c.level, grid.span(c.level), grid.phi(c.level, c.i), grid.v(c.level, c.j), *r)
            })
            .collect(),
    );
    let title = |what: &str| format!("CPE {diameter_um} µm, head-on, aligned: {what}");
    let svg_full = server::plot::map_svg(&full_map, &title(&format!("the full {nf} × {nv} grid")), false);
    let svg_adaptive = server::plot::map_svg(
        &adaptive_map,
        &title(&format!(
            "adaptive, {} × {} + {} levels: {:.0} % of the collisions, {:.1} % of the cells the same",
            grid.n_phi,
            grid.n_v,
            grid.levels,
            100.0 * fraction_run,
            100.0 * fraction_same
        )),
        false,
    );
    let with = |suffix: &str, ext: &str| {
        let mut p = out_prefix.as_os_str().to_owned();
        p.push(format!("{suffix}.{ext}"));
        std::path::PathBuf::from(p)
    };
    std::fs::write(with("-full", "svg"), svg_full).context("writing the full map")?;
    std::fs::write(with("-adaptive", "svg"), svg_adaptive).context("writing the adaptive map")?;
    std::fs::write(with("", "json"), serde_json::to_string_pretty(&report)?).context("writing the report")?;
    eprintln!(
        "wrote {}, {} and {}",
        with("-full", "svg").display(),
        with("-adaptive", "svg").display(),
        with("", "json").display()
    );
    Ok(())
}
