//! `bench refine`: an adaptive map against the full grid it stands for (issue 16) on
//! this machine. The full grid (`count·2^levels` cells per axis, head-on, aligned) is
//! run; the adaptive sweep runs its coarse grid and then its rounds (`wire::refine`, the
//! coordinator's rule), with each cell's collision the same function of (φ, v) as the
//! full grid's — its finest cells are the full grid's own (the same bits), so they are
//! looked up, not run twice. Reported: the fraction of the full grid's collisions the
//! adaptive map ran (every cell of its tree counts, looked up or not), and the fraction
//! of the full grid's cells whose outcome its covering leaf gives the same.

use anyhow::{Context, Result};
use bouncemap::aggregates::build;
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

/// A collision's φ and v (their bits) and orientation index.
type Key = (u64, u64, usize);

/// One collision per (φ, v, orientation): two CPE of `diameter_um` (seeds 1 and 2),
/// head-on, aligned or at the runner's random orientations, at time step `dt_s`.
pub(crate) struct Cells {
    pub diameter_um: f64,
    pub cap_s: f64,
    pub dt_s: f64,
    /// Where the collisions run (the aggregates are built on the CPU).
    backend: kernel::Backend,
    /// Run each collision under the step plan of this energy tolerance (the runner's:
    /// the model's step at its speed, re-run while it misses) instead of at `dt_s`.
    tolerance: Option<f64>,
    /// Aligned (orientation index 0 only), or random: orientation index o is the
    /// runner's seed o + 1.
    orientation: wire::Orientation,
    /// The generator and which φ its filling factor is (CPE by outer φ unless
    /// `Cells::kind` says otherwise).
    method: wire::Method,
    definition: wire::PhiDefinition,
    aggregates:
        std::sync::Mutex<HashMap<u64, std::sync::Arc<(kernel::aggregate::Aggregate, kernel::aggregate::Aggregate)>>>,
    done: std::sync::Mutex<HashMap<Key, Run>>,
}

impl Cells {
    fn pair(&self, phi: f64) -> Result<std::sync::Arc<(kernel::aggregate::Aggregate, kernel::aggregate::Aggregate)>> {
        if let Some(p) = self.aggregates.lock().unwrap().get(&phi.to_bits()) {
            return Ok(p.clone());
        }
        let recipe = |seed| Recipe {
            method: self.method,
            diameter_um: self.diameter_um,
            filling_factor: Some(phi),
            seed,
            migration: Default::default(),
            migration_probabilities: None,
            filling_factor_definition: self.definition,
            material: kernel::Material::silicate(),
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
            orientation: wire::Orientation::Aligned,
            method: wire::Method::Cpe,
            definition: Default::default(),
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

    /// Aggregates of this generator (seeds 1 and 2), their filling factor by `definition`.
    pub fn kind(mut self, method: wire::Method, definition: wire::PhiDefinition) -> Cells {
        self.method = method;
        self.definition = definition;
        self
    }

    /// The monomers of the pair at `phi` (built if not yet).
    pub fn monomers(&self, phi: f64) -> Result<[usize; 2]> {
        let p = self.pair(phi)?;
        Ok([p.0.positions.len(), p.1.positions.len()])
    }

    /// Random orientations (orientation index o: seed o + 1, as the runner's).
    pub fn random(mut self) -> Cells {
        self.orientation = wire::Orientation::Random;
        self
    }

    /// The collisions at these points (aligned, or orientation 0) not run yet, in parallel.
    pub fn run_all(&self, points: &[(f64, f64)]) -> Result<usize> {
        self.run_oriented(&points.iter().map(|&(p, v)| (p, v, 0)).collect::<Vec<_>>())
    }

    /// The collisions at these (φ, v, orientation index) not run yet, in parallel.
    pub fn run_oriented(&self, points: &[(f64, f64, usize)]) -> Result<usize> {
        let todo: Vec<(f64, f64, usize)> = {
            let done = self.done.lock().unwrap();
            let mut seen = std::collections::HashSet::new();
            points
                .iter()
                .copied()
                .filter(|(p, v, o)| {
                    let k = (p.to_bits(), v.to_bits(), *o);
                    !done.contains_key(&k) && seen.insert(k)
                })
                .collect()
        };
        for (p, _, _) in &todo {
            self.pair(*p)?;
        }
        let results: Vec<Result<(Key, Run)>> = todo
            .par_iter()
            .map(|&(phi, v, o)| Ok(((phi.to_bits(), v.to_bits(), o), self.run_one(phi, v, o, None)?)))
            .collect();
        let mut done = self.done.lock().unwrap();
        for r in results {
            let (k, run) = r?;
            done.insert(k, run);
        }
        Ok(todo.len())
    }

    /// Stability probes (issue 38, `wire::probe`): each (φ, v, orientation index, step)
    /// collision once more from the same initial state at that fixed step, in parallel;
    /// its outcome the verdict under this run's tolerance (the default's where none).
    pub fn probe(&self, points: &[(f64, f64, usize, f64)]) -> Result<Vec<Run>> {
        for (p, _, _, _) in points {
            self.pair(*p)?;
        }
        points.par_iter().map(|&(phi, v, o, dt)| self.run_one(phi, v, o, Some(dt))).collect()
    }

    /// One collision: at the bench's step (fixed, or with a tolerance at most that
    /// step), or at `fixed_dt_s`.
    fn run_one(&self, phi: f64, v: f64, o: usize, fixed_dt_s: Option<f64>) -> Result<Run> {
        let pair = self.pair(phi)?;
        let spec = CollisionSpec { orientation: self.orientation, seed: o as u64 + 1, ..CollisionSpec::head_on(v) };
        let mut prep = collision::prepare(&pair.0, &pair.1, &spec)?;
        let max_time_s = prep.default_max_time_s().min(self.cap_s);
        // At the bench's step: fixed, or (with a tolerance) at most that step.
        let max_steps = wire::sweep::DEFAULT_MAX_STEPS_PER_COLLISION;
        let judged_by = self.tolerance.unwrap_or(wire::accuracy::DEFAULT_ENERGY_TOLERANCE);
        let plan = match (fixed_dt_s, self.tolerance) {
            (Some(dt), _) => wire::accuracy::StepPlan::fixed(dt, judged_by, max_steps),
            (None, None) => wire::accuracy::StepPlan::fixed(self.dt_s, judged_by, max_steps),
            (None, Some(tolerance)) => wire::accuracy::StepPlan {
                tolerance,
                fixed_dt_s: None,
                max_dt_s: self.dt_s,
                max_steps,
                error_length_m: wire::accuracy::ERROR_LENGTH_M,
            },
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
        let (run, _) =
            collision::execute(&self.backend, &mut prep, &settings, &mut attempts, None, &mut collision::NoHooks)?
                .finished()?;
        let a = &run.analysis;
        let err = kernel::ledger::energy_error_rel(&run.ledger);
        let outcome = match self.tolerance {
            Some(t) if !plan.meets(err) => wire::accuracy::verdict(a.outcome, run.stop_reason, err, t),
            _ => a.outcome,
        };
        Ok(Run {
            gamma: a.gamma,
            gamma2: a.gamma2,
            outcome,
            energy_error_rel: err,
            dt_s: attempts.dt_s(),
            rejected: attempts.rejected.len(),
        })
    }

    /// A collision run before (a resumed bench's file): not run again.
    pub fn seed(&self, phi: f64, v: f64, o: usize, run: Run) {
        self.done.lock().unwrap().insert((phi.to_bits(), v.to_bits(), o), run);
    }

    pub fn get(&self, phi: f64, v: f64) -> Run {
        self.get_oriented(phi, v, 0)
    }

    pub fn get_oriented(&self, phi: f64, v: f64, o: usize) -> Run {
        self.done.lock().unwrap()[&(phi.to_bits(), v.to_bits(), o)]
    }
}

/// The leading outcome of decided counts (sticking, bouncing, fragmentation); `None`
/// where none is decided or two tie.
fn lead(c: &[usize; 3]) -> Option<usize> {
    let m = *c.iter().max()?;
    (m > 0 && c.iter().filter(|&&k| k == m).count() == 1).then(|| c.iter().position(|&k| k == m).unwrap())
}

/// A cell's decided outcome counts over its first `runs` orientations.
fn counts(cells: &Cells, phi: f64, v: f64, runs: usize) -> [usize; 3] {
    let mut c = [0; 3];
    for o in 0..runs {
        if let Some(k) = wire::refine::slot(cells.get_oriented(phi, v, o).outcome) {
            c[k] += 1;
        }
    }
    c
}

/// One adaptive sweep measured against its full grid.
struct Measured {
    report: serde_json::Value,
    /// The adaptive tree: each cell and how many orientations it ran.
    tree: BTreeMap<CellId, usize>,
    fraction_run: f64,
    fraction_same: f64,
}

/// The adaptive sweep of `orientations` per cell (aligned for 1), mixed cells given up
/// to `cap` (the coordinator's rounds, `wire::refine::next_round`), against the full grid
/// of `orientations` per cell, already in `cells`.
fn adaptive(grid: &Grid, cells: &Cells, orientations: usize, cap: usize) -> Result<Measured> {
    let t1 = Instant::now();
    let mut tree: BTreeMap<CellId, usize> = BTreeMap::new();
    let mut round = wire::refine::Round { more: vec![], cells: grid.coarse().collect() };
    let mut rounds = 0;
    let at = |c: &CellId| (grid.phi(c.level, c.i), grid.v(c.level, c.j));
    while !round.is_empty() {
        rounds += 1;
        let mut points = Vec::new();
        for (c, want) in &round.more {
            let (p, v) = at(c);
            points.extend((tree[c]..*want).map(|o| (p, v, o)));
            tree.insert(*c, *want);
        }
        for c in &round.cells {
            let (p, v) = at(c);
            points.extend((0..orientations).map(|o| (p, v, o)));
            tree.insert(*c, orientations);
        }
        let ran = cells.run_oriented(&points)?;
        eprintln!(
            "{orientations} orientation(s), up to {cap}: round {rounds}: {} cells, {} given more orientations ({} collisions, {ran} new)",
            round.cells.len(),
            round.more.len(),
            points.len()
        );
        let run: Vec<Leaf> = tree
            .iter()
            .map(|(c, &runs)| {
                let (p, v) = at(c);
                let k = counts(cells, p, v, runs);
                // An undecided or inaccurate cell has no outcome to compare.
                Leaf { id: *c, counts: (k.iter().sum::<usize>() > 0).then_some(k), runs }
            })
            .collect();
        round = wire::refine::next_round(grid, &run, cap);
    }
    // Compare: each full-grid cell's leading outcome against that of the deepest
    // adaptive cell covering it, ties (and cells with no decided orientation) excluded.
    let (nf, nv) = grid.fine();
    let (phis, vs) = grid.fine_axes();
    let (mut same, mut compared) = (0, 0);
    // And how sure each map is of its cells' leads: a single outcome, or a mixed one whose
    // leading share's Wilson interval lies above ½ (what added orientations buy).
    let sure = |c: &[usize; 3]| lead(c).is_some() && !wire::refine::uncertain(c);
    let (mut sure_adaptive, mut sure_full) = (0, 0);
    for (i, &phi) in phis.iter().enumerate() {
        for (j, &v) in vs.iter().enumerate() {
            let leaf = (0..=grid.levels)
                .rev()
                .map(|l| grid.cell_at(l, i, j))
                .find(|c| tree.contains_key(c))
                .expect("the coarse grid covers every cell");
            let (p, va) = at(&leaf);
            let (ca, cf) = (counts(cells, p, va, tree[&leaf]), counts(cells, phi, v, orientations));
            sure_adaptive += usize::from(sure(&ca));
            sure_full += usize::from(sure(&cf));
            if let (Some(a), Some(f)) = (lead(&ca), lead(&cf)) {
                compared += 1;
                same += usize::from(a == f);
            }
        }
    }
    // The least a refinement must run at the finest level: the full grid's cells with an
    // edge neighbour of another lead (a tie a lead of its own), and of another clear lead
    // (ties and undecided cells left out).
    let leads_of = |i: usize, j: usize| {
        let c = counts(cells, phis[i], vs[j], orientations);
        let m = *c.iter().max().unwrap();
        (c.map(|k| k == m && m > 0), lead(&c))
    };
    let (mut next_to_change, mut next_to_clear_change) = (0, 0);
    for i in 0..nf {
        for j in 0..nv {
            let here = leads_of(i, j);
            let around = [(i.wrapping_sub(1), j), (i + 1, j), (i, j.wrapping_sub(1)), (i, j + 1)]
                .into_iter()
                .filter(|&(a, b)| a < nf && b < nv)
                .map(|(a, b)| leads_of(a, b))
                .collect::<Vec<_>>();
            next_to_change += usize::from(around.iter().any(|o| o.0 != here.0));
            next_to_clear_change +=
                usize::from(here.1.is_some() && around.iter().any(|o| o.1.is_some() && o.1 != here.1));
        }
    }
    let n_full = nf * nv * orientations;
    let collisions: usize = tree.values().sum();
    let added: usize = tree.values().map(|r| r - orientations).sum();
    let fraction_run = collisions as f64 / n_full as f64;
    let fraction_same = same as f64 / compared.max(1) as f64;
    let per_level: Vec<usize> = (0..=grid.levels).map(|l| tree.keys().filter(|c| c.level == l).count()).collect();
    let report = serde_json::json!({
        "orientations": if orientations == 1 { "aligned".to_string() } else { format!("{orientations} random") },
        "max_orientations": cap,
        "adaptive_cells_per_level": per_level,
        "adaptive_collisions": collisions,
        "orientations_added": added,
        "cells_given_orientations": tree.values().filter(|r| **r > orientations).count(),
        "full_collisions": n_full,
        "fraction_of_collisions": fraction_run,
        "cells_compared": compared,
        "cells_tied_or_undecided": nf * nv - compared,
        "cells_same_lead": same,
        "fraction_same_lead": fraction_same,
        "full_grid_cells_next_to_another_lead": next_to_change,
        "full_grid_cells_next_to_another_clear_lead": next_to_clear_change,
        "fraction_lead_sure_adaptive": sure_adaptive as f64 / (nf * nv) as f64,
        "fraction_lead_sure_full_grid": sure_full as f64 / (nf * nv) as f64,
        "rounds": rounds,
        "wall_s_adaptive_extra": t1.elapsed().as_secs_f64(),
    });
    Ok(Measured { report, tree, fraction_run, fraction_same })
}

/// `bench refine`: for each orientation count (1: aligned; more: random) its full grid,
/// then the adaptive sweep with each cap on a mixed cell's orientations (those below
/// the count are skipped), one report and a figure each.
pub fn run(
    diameter_um: f64,
    grid: Grid,
    cap_s: f64,
    orientations: &[usize],
    caps: &[usize],
    out_prefix: &Path,
) -> Result<()> {
    let t0 = Instant::now();
    let (nf, nv) = grid.fine();
    let (phis, vs) = grid.fine_axes();
    let aligned = Cells::new(diameter_um, cap_s, wire::sweep::DEFAULT_DT_S);
    let random = Cells::new(diameter_um, cap_s, wire::sweep::DEFAULT_DT_S).random();
    let mut runs = Vec::new();
    let mut full_walls = serde_json::Map::new();
    let with = |suffix: &str, ext: &str| {
        let mut p = out_prefix.as_os_str().to_owned();
        p.push(format!("{suffix}.{ext}"));
        std::path::PathBuf::from(p)
    };
    for &m in orientations {
        anyhow::ensure!((1..=64).contains(&m), "--orientations: each must lie in [1, 64], got {m}");
        let cells = if m == 1 { &aligned } else { &random };
        let what = if m == 1 { "aligned".to_string() } else { format!("{m} random orientations") };
        let t = Instant::now();
        let full: Vec<(f64, f64, usize)> =
            phis.iter().flat_map(|&p| vs.iter().flat_map(move |&v| (0..m).map(move |o| (p, v, o)))).collect();
        let mut bar = bouncemap::progress::Progress::new(full.len() as u64, "collisions", "bench refine (full grid)");
        // The full grid, in rows of φ so progress shows.
        for (k, row) in full.chunks(nv * m).enumerate() {
            cells.run_oriented(row)?;
            bar.note(
                ((k + 1) * nv * m) as u64,
                format!("full grid, {what}: φ {:.4} done ({:.0} s)", phis[k], t0.elapsed().as_secs_f64()),
            );
        }
        bar.finish(format!("full grid, {what}: {} collisions in {:.0} s", full.len(), t.elapsed().as_secs_f64()));
        full_walls.insert(what.clone(), t.elapsed().as_secs_f64().into());
        let mc = |k: usize, fi, fj, o, level, span, phi, v, r: Run| wire::map::MapCell {
            filling_factor: Some(phi),
            velocity_m_s: Some(v),
            level,
            span,
            energy_error_rel: Some(r.energy_error_rel),
            dt_s: Some(r.dt_s),
            ..wire::map::MapCell::finished(k as i64, (fi, fj, o), r.gamma, r.gamma2, r.outcome)
        };
        let as_map =
            |c: Vec<wire::map::MapCell>| wire::map::Map::new(0, (phis.clone(), vs.clone(), vec![0.0]), m as u32, c);
        let full_map = as_map(
            full.iter()
                .enumerate()
                .map(|(k, &(p, v, o))| {
                    let (i, j) = (phis.iter().position(|x| *x == p).unwrap(), vs.iter().position(|x| *x == v).unwrap());
                    mc(k, i, j, o, 0, 1, p, v, cells.get_oriented(p, v, o))
                })
                .collect(),
        );
        let tag = if m == 1 { String::new() } else { format!("-o{m}") };
        let title = |t: &str| format!("CPE {diameter_um} µm, head-on, {what}: {t}");
        std::fs::write(
            with(&format!("{tag}-full"), "svg"),
            server::plot::map_svg(&full_map, &title(&format!("the full {nf} × {nv} grid")), false),
        )
        .context("writing the full map")?;
        let mut my_caps: Vec<usize> = caps.iter().copied().filter(|c| *c >= m).collect();
        if m == 1 || my_caps.is_empty() {
            my_caps = vec![m];
        }
        for cap in my_caps {
            let r = adaptive(&grid, cells, m, cap)?;
            let mut k = 0;
            let mut map_cells = Vec::new();
            for (c, &n) in &r.tree {
                let (fi, fj) = grid.fine_index(*c);
                let (p, v) = (grid.phi(c.level, c.i), grid.v(c.level, c.j));
                for o in 0..n {
                    map_cells.push(mc(k, fi, fj, o, c.level, grid.span(c.level), p, v, cells.get_oriented(p, v, o)));
                    k += 1;
                }
            }
            let suffix = if m == 1 { String::new() } else { format!("{tag}-cap{cap}") };
            let svg = server::plot::map_svg(
                &as_map(map_cells),
                &title(&format!(
                    "adaptive, {} × {} + {} levels{}: {:.0} % of the collisions, {:.1} % of the leads the same",
                    grid.n_phi,
                    grid.n_v,
                    grid.levels,
                    if cap > m { format!(", mixed cells up to {cap}") } else { String::new() },
                    100.0 * r.fraction_run,
                    100.0 * r.fraction_same
                )),
                false,
            );
            std::fs::write(with(&format!("{suffix}-adaptive"), "svg"), svg).context("writing the adaptive map")?;
            eprintln!("{}", serde_json::to_string(&r.report)?);
            runs.push(r.report);
        }
    }
    let report = serde_json::json!({
        "aggregates": format!("CPE {diameter_um} µm, seeds 1 and 2, head-on"),
        "domain": {"filling_factor": grid.phi, "velocity_m_s": grid.v},
        "coarse": [grid.n_phi, grid.n_v],
        "levels": grid.levels,
        "full_grid": [nf, nv],
        "max_time_us": cap_s * 1e6,
        "wall_s_full_grid": full_walls,
        "runs": runs,
        "wall_s": t0.elapsed().as_secs_f64(),
        "threads": rayon::current_num_threads(),
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    std::fs::write(with("", "json"), serde_json::to_string_pretty(&report)?).context("writing the report")?;
    eprintln!("wrote {}* (.svg, .json)", out_prefix.display());
    Ok(())
}
