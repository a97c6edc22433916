//! `submit --estimate` (issue 31): what a sweep costs before it is queued, without a
//! coordinator. The collisions and aggregate jobs are the sweep's own enumeration; each
//! cell's steps are its bound (its max time ÷ its first step, the same step plan the
//! worker runs); the monomer-steps become core-hours at a rate measured here and now
//! (a short run of a pair of the sweep's size on this CPU). The stop rule ends most
//! collisions long before their max time: that saving is a measured number of another
//! sweep (BENCHMARKS.md), stated as such, not a prediction of this one.

use anyhow::Result;
use std::time::Instant;
use wire::sweep::{Enumerated, SweepSpec};

/// The share of the default simulated time the stop rule left to run in the one map
/// where it was measured: `bench map`, 36 collisions of two 10 µm CPE at 0.1–10 m/s,
/// "the stop rule saved 63 % of the default simulated time" (BENCHMARKS.md, Collisions).
/// Each max time was capped at 60 µs there; a default max time at low speed is mostly
/// time after the collision has settled, so a sweep of such cells may stop sooner.
pub const MEASURED_STOP_RULE_SHARE: f64 = 0.37;

/// What the stability probe round added on the one map where it was measured (`bench
/// accuracy-map --velocity-domain-m-s 0.05,50 --cells 8,16`, CPE 8 µm, 128 cells; docs/
/// accuracy.md, "Marginal cells"): its collisions and its wall time over the map's. A
/// map with more of its cells on boundaries (finer, or adaptive) probes a larger share.
pub const MEASURED_PROBE_COLLISIONS: f64 = 0.25;

/// The share of its full grid's collisions an adaptive sweep ran in `bench refine`
/// (BENCHMARKS.md, "Adaptive maps": CPE 8 µm, coarse 2 × 4, 3 levels, 16 × 32 finest
/// cells): aligned 34.6 %, three random orientations a cell 38.5 %.
pub const MEASURED_REFINE_SHARE_ALIGNED: f64 = 0.346;
pub const MEASURED_REFINE_SHARE_RANDOM: f64 = 0.385;
pub const MEASURED_PROBE_WALL: f64 = 0.70;

/// One cell's bound: its steps to its max time and the monomers of its pair.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellCost {
    pub steps: f64,
    pub monomers: f64,
    pub dt_s: f64,
}

/// A sweep's cost, from its spec alone.
#[derive(Clone, Debug)]
pub struct Plan {
    pub collisions: usize,
    pub aggregate_jobs: usize,
    pub cells: Vec<CellCost>,
    /// An adaptive sweep: these are its first round's collisions; refinement adds more.
    pub adaptive: bool,
    /// An adaptive sweep's levels (0: a fixed grid) and whether its orientations are
    /// random (which measured share of the full grid prices its rounds).
    pub refine_levels: u32,
    pub random: bool,
    /// `extend_undecided`: an undecided cell may run up to this factor longer.
    pub extend_undecided: f64,
    /// The stability probes' step factor (`stability_probe`), none where opted out.
    pub probe_dt_factor: Option<f64>,
    /// The aggregate builds' cost on one CPU core (s), by each generator's cost model
    /// (`wire::limits::build_core_s`), and the costliest one's recipe.
    pub build_core_s: f64,
    pub costliest_build: Option<(f64, String)>,
}

/// `x` with three significant digits (core-hours from 0.001 to 10⁴).
pub fn sig3(x: f64) -> String {
    if !(x.is_finite() && x > 0.0) {
        return format!("{x}");
    }
    let decimals = (2 - x.log10().floor() as i32).max(0) as usize;
    format!("{x:.decimals$}")
}

/// The monomers of an aggregate of this recipe (in its material's radius): the CPE
/// generator's own count, else φ (D / 2r)³ (BAM and SC by the outer definition; the
/// others make it a little smaller).
pub fn monomers_of(r: &wire::Recipe) -> f64 {
    let phi = r.filling_factor.unwrap_or(0.3);
    let g = wire::limits::Grain::of(&r.material);
    if r.method == wire::Method::Cpe {
        return wire::limits::cpe_monomers(g, r.diameter_um, phi, r.filling_factor_definition) as f64;
    }
    phi * wire::limits::sphere_monomer_volumes(g, r.diameter_um)
}

impl Plan {
    pub fn of(spec: &SweepSpec, e: &Enumerated) -> Plan {
        // The workers' plan (`StepPlan::of`, as `collision::Setup` makes it for a job).
        let step_plan = wire::accuracy::StepPlan::of(&spec.kernel, spec.max_steps_per_collision, &spec.material);
        let cells = e
            .cells
            .iter()
            .map(|c| {
                let v = c.velocity_m_s;
                let pair = (e.samples[&c.projectile].diameter_um, e.samples[&c.target].diameter_um);
                let max_t = spec.max_time_s_of(pair, v);
                let dt = c.dt_s.unwrap_or_else(|| step_plan.first(v, max_t));
                let monomers = monomers_of(&e.samples[&c.projectile]) + monomers_of(&e.samples[&c.target]);
                CellCost { steps: (max_t / dt).ceil(), monomers, dt_s: dt }
            })
            .collect();
        let builds: Vec<(f64, String)> = e
            .samples
            .values()
            .map(|r| {
                let phi = r.filling_factor.unwrap_or(0.5);
                let what = format!("{} {} µm φ {phi}", r.method, r.diameter_um);
                (wire::limits::build_core_s(wire::limits::Grain::of(&r.material), r.method, r.diameter_um, phi), what)
            })
            .collect();
        Plan {
            collisions: e.cells.len(),
            aggregate_jobs: e.samples.len(),
            build_core_s: builds.iter().map(|b| b.0).sum(),
            costliest_build: builds.into_iter().max_by(|a, b| a.0.total_cmp(&b.0)),
            cells,
            adaptive: e.refine.is_some(),
            refine_levels: spec.refine.as_ref().map_or(0, |r| r.levels),
            random: spec.orientation == wire::Orientation::Random,
            extend_undecided: spec.extend_undecided.unwrap_or(1.0).max(1.0),
            probe_dt_factor: spec.stability_probe.map(|p| p.dt_factor),
        }
    }

    pub fn steps(&self) -> f64 {
        self.cells.iter().map(|c| c.steps).sum()
    }

    /// An adaptive sweep: its full grid's collisions (the coarse grid's × 4^levels), the
    /// measured share of them an adaptive sweep runs, and so the collisions it is
    /// expected to run in all (at least its coarse grid). None for a fixed grid.
    pub fn refinement(&self) -> Option<(usize, f64, usize)> {
        if !self.adaptive {
            return None;
        }
        let full = self.collisions * 4usize.pow(self.refine_levels);
        let share = if self.random { MEASURED_REFINE_SHARE_RANDOM } else { MEASURED_REFINE_SHARE_ALIGNED };
        Some((full, share, ((full as f64 * share).round() as usize).max(self.collisions)))
    }

    /// The expected collisions over the first round's: 1 for a fixed grid.
    pub fn expected_over_first_round(&self) -> f64 {
        self.refinement().map_or(1.0, |(_, _, n)| n as f64 / self.collisions.max(1) as f64)
    }

    pub fn monomer_steps(&self) -> f64 {
        self.cells.iter().map(|c| c.steps * c.monomers).sum()
    }

    /// The lines `submit` prints: counts, steps, and the time at `rate_per_core`
    /// monomer-steps/s (with how it was measured), on `cores` cores.
    pub fn lines(&self, name: &str, rate: Option<&Rate>) -> Vec<String> {
        let (lo, hi) =
            self.cells.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), c| (lo.min(c.steps), hi.max(c.steps)));
        let dts = self.cells.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), c| (lo.min(c.dt_s), hi.max(c.dt_s)));
        let dt =
            if dts.0 == dts.1 { format!("dt {:.2e} s", dts.0) } else { format!("dt {:.2e}–{:.2e} s", dts.0, dts.1) };
        let mut out = vec![format!(
            "{name}: {} collisions{}, {} aggregate jobs",
            self.collisions,
            if self.adaptive { " in the first round (refinement adds more where outcomes differ)" } else { "" },
            self.aggregate_jobs
        )];
        if let Some((core_s, what)) = &self.costliest_build {
            out.push(format!(
                "aggregates: {} builds, about {} core-hours on a CPU core (the generators' cost models, \
                 wire::limits::build_core_s, from BENCHMARKS.md), the costliest {what} at {}",
                self.aggregate_jobs,
                sig3(self.build_core_s / 3600.0),
                sig3(core_s / 3600.0)
            ));
        }
        if self.cells.is_empty() {
            return out;
        }
        out.push(format!(
            "steps: at most {:.3e} in all to each cell's max time ({:.2e}–{:.2e} a cell at {dt}{}); \
             the stop rule ended the collisions of `bench map` (10 µm CPE, max time capped at 60 µs) after {:.0} % \
             of their max time (BENCHMARKS.md, measured on another sweep), so expect nearer {:.3e}",
            self.steps(),
            lo,
            hi,
            if self.extend_undecided > 1.0 {
                format!("; an undecided cell may run {}× longer", self.extend_undecided)
            } else {
                String::new()
            },
            MEASURED_STOP_RULE_SHARE * 100.0,
            self.steps() * MEASURED_STOP_RULE_SHARE
        ));
        match rate {
            Some(r) => {
                let core_h = self.monomer_steps() / r.per_core / 3600.0;
                out.push(format!(
                    "this CPU: {:.2e} monomer-steps/s a core in {} (measured now: {:.0} monomers, {} steps on {} \
                     threads): at most {} core-hours, nearer {} with the stop rule's measured share; {} h wall on {} \
                     cores",
                    r.per_core,
                    r.precision,
                    r.monomers,
                    r.steps,
                    r.threads,
                    sig3(core_h),
                    sig3(core_h * MEASURED_STOP_RULE_SHARE),
                    sig3(core_h * MEASURED_STOP_RULE_SHARE / r.threads as f64),
                    r.threads
                ));
                if let Some((full, share, n)) = self.refinement() {
                    // The rounds' cells cost, on average, what the coarse grid's do.
                    let k = self.expected_over_first_round();
                    out.push(format!(
                        "adaptive: the coarse grid's {} collisions, then rounds near the boundaries: `bench refine` \
                         ran {:.1} % of the full grid's collisions ({}), so expect about {n} collisions in all, \
                         nearer {} core-hours ({} h wall on {} cores), against the full grid's {} core-hours",
                        self.collisions,
                        share * 100.0,
                        full,
                        sig3(core_h * MEASURED_STOP_RULE_SHARE * k),
                        sig3(core_h * MEASURED_STOP_RULE_SHARE * k / r.threads as f64),
                        r.threads,
                        sig3(core_h * MEASURED_STOP_RULE_SHARE * full as f64 / self.collisions.max(1) as f64),
                    ));
                }
                // More than a day of a workstation's cores: the cluster recipe.
                if core_h * MEASURED_STOP_RULE_SHARE * self.expected_over_first_round() > 24.0 * 16.0 {
                    out.push(format!(
                        "a cluster: `bouncemap slurm {name} --server URL --hours H` submits it with a Slurm job array \
                         sized to finish in about H hours (`--dry-run` prints the script; docs/runner.md, \
                         \"On a Slurm cluster\")"
                    ));
                }
            }
            None => out.push("this CPU: not measured".to_string()),
        }
        if let Some(f) = self.probe_dt_factor {
            out.push(format!(
                "stability probes (not counted above): once the grid is done, each collision of a boundary cell \
                 runs once more at {f} × its step; on bench accuracy-map's map they added {:.0} % collisions and \
                 {:.0} % wall time (docs/accuracy.md, \"Marginal cells\"); \"stability_probe\": false opts out",
                MEASURED_PROBE_COLLISIONS * 100.0,
                MEASURED_PROBE_WALL * 100.0
            ));
        }
        out.push(
            "GPU: no rate known (no NVIDIA GPU has been measured yet; BENCHMARKS.md has lavapipe only)".to_string(),
        );
        out
    }
}

/// The kernel's rate on this CPU, measured on a pair like the sweep's.
#[derive(Clone, Debug)]
pub struct Rate {
    pub per_core: f64,
    /// The precision it was measured in: the sweep's where the CPU runs it (f64 or
    /// mixed), else f64.
    pub precision: wire::Precision,
    pub monomers: f64,
    pub steps: u64,
    pub threads: usize,
}

/// The largest diameter the rate is measured on: a rate per monomer-step barely
/// depends on size, and `--estimate` built the sweep's own largest pair (3.5 GB for
/// 200 µm, issue 37).
pub const CALIBRATION_MAX_DIAMETER_UM: f64 = 12.0;

/// Measure the CPU kernel's monomer-steps/s on two CPE aggregates of the sweep's size
/// (at most `CALIBRATION_MAX_DIAMETER_UM`) at its median filling factor (CPE for every
/// method: it builds in a second, and the step's cost is its monomers' and contacts',
/// not the generator's), head-on, on every core, for about `budget` monomer-steps (10
/// to 1000 steps) or `max_wall_s`.
pub fn calibrate(spec: &SweepSpec, e: &Enumerated, budget: f64, max_wall_s: f64) -> Result<Rate> {
    use kernel::aggregate::recipe::Build;
    let mut phis = e.filling_factors.clone();
    phis.sort_by(f64::total_cmp);
    let phi = phis.get(phis.len() / 2).copied().unwrap_or(0.3);
    let recipe = |(diameter_um, seed)| wire::Recipe {
        method: wire::Method::Cpe,
        diameter_um,
        filling_factor: Some(phi),
        seed,
        migration: Default::default(),
        migration_probabilities: None,
        filling_factor_definition: Default::default(),
        material: spec.material.clone(),
    };
    let (d1, d2) = spec.aggregate.diameters_um();
    // The calibration's largest size in the material's monomer radii (as many monomers
    // as silicate's `CALIBRATION_MAX_DIAMETER_UM`).
    let g = spec.grain();
    let largest = g.from_silicate_um(CALIBRATION_MAX_DIAMETER_UM);
    let small = |d: f64| d.min(largest);
    let phi_max = |d: f64| wire::limits::cpe_max_filling_factor_by(g, d, Default::default());
    let phi = phi.min(phi_max(small(d1))).min(phi_max(small(d2)));
    let recipe = |(d, seed): (f64, u64)| wire::Recipe { filling_factor: Some(phi), ..recipe((d, seed)) };
    let (a, b) = (recipe((small(d1), 1)).build()?, recipe((small(d2), 2)).build()?);
    let prep = kernel::collision::prepare(&a, &b, &kernel::collision::CollisionSpec::head_on(1.0))?;
    // The engine itself, stepped: no stop rule can end the measurement early (it used to
    // run through a collision runner, which could stop after a few hundred steps while
    // the clock ran on: a rate a hundred times too low).
    let pool = crate::thread_pool(None)?;
    let threads = pool.current_num_threads();
    let cpu = wire::Backend::Cpu;
    let precision =
        Some(spec.kernel.precision).filter(|p| cpu.precisions().contains(p)).unwrap_or(wire::Precision::F64);
    let (n, steps, wall) = pool.install(|| -> Result<(usize, u64, f64)> {
        use kernel::Engine;
        let mut sim = kernel::CpuSim::new(&prep.scene)?;
        sim.set_precision(precision)?;
        sim.advance(20)?; // warm the caches and the contact store
        let target = steps_for(budget, sim.len());
        // In pieces of 10 steps, to the budget or `max_wall_s`, whichever comes first.
        let (t0, mut done) = (Instant::now(), 0u64);
        while done < target && t0.elapsed().as_secs_f64() < max_wall_s {
            sim.advance(10)?;
            done += 10;
        }
        Ok((sim.len(), done, t0.elapsed().as_secs_f64()))
    })?;
    Ok(Rate {
        per_core: n as f64 * steps as f64 / wall.max(1e-9) / threads as f64,
        precision,
        monomers: n as f64,
        steps,
        threads,
    })
}

/// Steps of a measurement of about `budget` monomer-steps on `monomers`.
fn steps_for(budget: f64, monomers: usize) -> u64 {
    ((budget / monomers.max(1) as f64) as u64).clamp(10, 1000)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(extra: serde_json::Value) -> (SweepSpec, Enumerated) {
        let mut s = serde_json::json!({"name": "e", "aggregate": {"kind": "cpe", "diameter_um": 10},
            "filling_factors": [0.3, 0.5], "velocities_m_s": [0.1, 1.0], "orientation": "aligned"});
        for (k, v) in extra.as_object().unwrap() {
            s[k] = v.clone();
        }
        let spec = SweepSpec::from_json(&s.to_string()).unwrap();
        let e = spec.enumerate().unwrap();
        (spec, e)
    }

    /// The counts are the enumeration's; a cell's steps its max time over its step (the
    /// default max time 4 D / v + 2 µs at the tolerance's step, or a fixed one).
    #[test]
    fn the_plan_counts_the_cells_and_bounds_their_steps() {
        let (s, e) = spec(serde_json::json!({"kernel": {"dt_s": 2e-10}}));
        let p = Plan::of(&s, &e);
        assert_eq!((p.collisions, p.aggregate_jobs), (4, 4));
        let slow: f64 = (4.0 * 10e-6 / 0.1 + 2e-6) / 2e-10;
        let fast: f64 = (4.0 * 10e-6 / 1.0 + 2e-6) / 2e-10;
        // (a step of rounding a cell: the max time is computed in another order)
        assert!((p.steps() - 2.0 * (slow + fast)).abs() <= 4.0, "{}", p.steps());
        // CPE monomers are the generator's count: more at φ 0.5 than at 0.3.
        let m: Vec<f64> = p.cells.iter().map(|c| c.monomers).collect();
        assert!(m[0] < m[2] && m[0] > 100.0, "{m:?}");
        assert!((p.monomer_steps() - p.cells.iter().map(|c| c.steps * c.monomers).sum::<f64>()).abs() < 1.0);
        // A fixed max time: every cell the same steps.
        let (s, e) = spec(serde_json::json!({"kernel": {"dt_s": 2e-10}, "max_time_s": 1e-6}));
        assert!(Plan::of(&s, &e).cells.iter().all(|c| c.steps == 5000.0));
        // The tolerance's step is the worker's: smaller at high speed, never above the default.
        let (s, e) = spec(serde_json::json!({"velocities_m_s": [0.1, 30.0]}));
        let p = Plan::of(&s, &e);
        assert!(p.cells.iter().all(|c| c.dt_s <= wire::sweep::DEFAULT_DT_S));
        assert!(p.cells[1].dt_s < p.cells[0].dt_s, "{:?}", p.cells);
    }

    /// The measurement runs the steps it was asked for (the budget over the pair's
    /// monomers) within a generous wall limit: it stepped a collision runner, which could
    /// stop a few hundred steps in while the clock ran on, and reported a rate a hundred
    /// times too low (1.5e4 monomer-steps/s a core, so a 3-minute sweep was priced at
    /// 10 hours).
    #[test]
    fn the_rate_is_measured_over_the_steps_it_asked_for() {
        // examples/sweeps/sizes.json's first pair, where the runner stopped at 580 of 1000.
        let aggregate = serde_json::json!({"kind": "cpe", "diameter_um": 6});
        let (s, e) = spec(serde_json::json!({"aggregate": aggregate, "filling_factors": [0.35, 0.4]}));
        let r = calibrate(&s, &e, 2e7, 120.0).unwrap();
        assert_eq!((r.monomers, r.steps), (104.0, 1000), "{r:?}");
        assert!(r.steps >= 10 && r.per_core > 0.0 && r.per_core.is_finite(), "{r:?}");
    }

    /// A sweep that asks for mixed is priced at the CPU's mixed rate (issue 41); one
    /// that asks for f32 (the GPU's alone) at the f64 rate.
    #[test]
    fn the_rate_is_measured_in_the_sweeps_precision_where_the_cpu_runs_it() {
        let aggregate = serde_json::json!({"kind": "cpe", "diameter_um": 6});
        for (precision, measured) in [("mixed", wire::Precision::Mixed), ("f32", wire::Precision::F64)] {
            let (s, e) = spec(serde_json::json!({
                "aggregate": aggregate, "filling_factors": [0.35, 0.4], "kernel": {"precision": precision}
            }));
            let r = calibrate(&s, &e, 2e6, 60.0).unwrap();
            assert_eq!(r.precision, measured, "{precision}");
            let text = Plan::of(&s, &e).lines("e.json", Some(&r)).join("\n");
            assert!(text.contains(&format!("a core in {measured}")), "{text}");
        }
    }

    /// A sweep of 200 µm aggregates is priced on a small pair, never built at its own
    /// size (issue 37: 3.5 GB to measure a rate).
    #[test]
    fn the_rate_of_a_large_sweep_is_measured_on_a_small_pair() {
        let aggregate = serde_json::json!({"kind": "cpe", "diameter_um": 200});
        let (s, e) = spec(serde_json::json!({"aggregate": aggregate, "filling_factors": [0.3],
            "velocities_m_s": [1.0], "max_time_s": 1e-8}));
        let r = calibrate(&s, &e, 2e6, 60.0).unwrap();
        // At most two full 12 µm packings (two 200 µm ones hold some 1.4 million monomers).
        let small =
            2.0 * wire::limits::cpe_full_count(wire::limits::Grain::silicate(), CALIBRATION_MAX_DIAMETER_UM) as f64;
        assert!(r.monomers > 100.0 && r.monomers <= small, "measured on {} monomers, at most {small}", r.monomers);
    }

    /// The printed lines say what is a bound, what is another sweep's measurement and
    /// what is measured here.
    #[test]
    fn the_lines_name_the_bound_the_measured_share_and_the_rate() {
        let (s, e) = spec(serde_json::json!({"kernel": {"dt_s": 2e-10}, "max_time_s": 1e-6}));
        let p = Plan::of(&s, &e);
        let r = Rate { per_core: 1e6, precision: wire::Precision::F64, monomers: 1000.0, steps: 100, threads: 2 };
        let text = p.lines("e.json", Some(&r)).join("\n");
        assert!(text.starts_with("e.json: 4 collisions, 4 aggregate jobs"), "{text}");
        assert!(text.contains("at most 2.000e4 in all"), "{text}");
        // The aggregate builds are priced (CPE: seconds).
        assert!(
            text.contains("aggregates: 4 builds, about") && text.contains("the costliest cpe 10 µm φ 0.5"),
            "{text}"
        );
        assert!(p.build_core_s > 0.0 && p.build_core_s < 60.0, "{}", p.build_core_s);
        assert!(text.contains("after 37 % of their max time"), "{text}");
        let core_h = p.monomer_steps() / 1e6 / 3600.0;
        assert!(text.contains(&format!("at most {} core-hours", sig3(core_h))), "{text}");
        assert_eq!((sig3(3104.2), sig3(12.345), sig3(0.0123)), ("3104".into(), "12.3".into(), "0.0123".into()));
        assert!(text.contains("GPU: no rate known"), "{text}");
    }
}
