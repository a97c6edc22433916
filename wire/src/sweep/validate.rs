//! A sweep spec checked field by field before anything is enumerated: every error at
//! once, each naming its field and the allowed range (the name, the aggregate and what
//! its generator can make, the axes, the kernel settings, the cost bound per collision
//! and the number of collisions).

use super::*;

/// What validation established and enumeration uses: the axes (an adaptive sweep's
/// finest ones), its refinement grid and the number of collisions.
pub(super) struct Checked {
    pub sizes: Vec<(f64, f64)>,
    pub phis: Vec<f64>,
    pub vels: Vec<f64>,
    pub bs: Vec<f64>,
    pub grid: Option<crate::refine::Grid>,
    pub n_cells: usize,
}

/// The first value of an axis that repeats an earlier one, by name (`[0.35, 0.35]` ran
/// every collision of that column twice).
fn repeated(field: &str, v: &[f64]) -> Option<FieldError> {
    for (k, x) in v.iter().enumerate() {
        if let Some(j) = v[..k].iter().position(|y| y == x) {
            return Some(FieldError {
                field: format!("{field}[{k}]"),
                message: format!("{x} repeats {field}[{j}]: each value once (a repeat runs the same collisions twice)"),
            });
        }
    }
    None
}

impl SweepSpec {
    /// Every field checked, every error returned at once.
    pub(super) fn validate(&self) -> Result<Checked, Vec<FieldError>> {
        let mut errs = Vec::new();
        let mut e = |field: &str, message: String| errs.push(FieldError { field: field.into(), message });
        let chars = self.name.chars().count();
        if self.name.trim().is_empty() || chars > MAX_NAME {
            e("name", format!("must be 1 to {MAX_NAME} characters, got {chars}"));
        }
        // A control character breaks the map's SVG (ill-formed XML), CSV and log lines.
        if let Some((k, c)) = self.name.chars().enumerate().find(|(_, c)| c.is_control()) {
            e("name", format!("character {} is a control character ({:?}): names are printable text", k + 1, c));
        }
        let a = &self.aggregate;
        // The size pairs: every diameter in (0, 200], at most MAX_SIZE_PAIRS pairs.
        let sizes = match a.size_pairs() {
            Ok(p) => p,
            Err(fe) => {
                errs.push(fe);
                Vec::new()
            }
        };
        let mut e = |field: &str, message: String| errs.push(FieldError { field: field.into(), message });
        let (ps, ts): (Vec<f64>, Vec<f64>) = sizes.iter().copied().unzip();
        let target_own = a.target.as_ref().is_some_and(|t| t.diameter_um.is_some());
        for (field, ds) in [("aggregate.diameter_um", &ps), ("aggregate.target.diameter_um", &ts)] {
            if field.starts_with("aggregate.target") && !target_own {
                continue; // the projectile's diameters, checked once
            }
            if let Some(d) = ds.iter().find(|d| !(d.is_finite() && **d > 0.0 && **d <= MAX_DIAMETER_UM)) {
                e(field, format!("must lie in (0, {MAX_DIAMETER_UM}], got {d}"));
            }
        }
        // Each diameter once: a repeated one ran the same collisions twice (issue 37).
        for (field, ax) in [
            ("aggregate.diameter_um", Some(&a.diameter_um)),
            ("aggregate.target.diameter_um", a.target.as_ref().and_then(|t| t.diameter_um.as_ref())),
        ] {
            if let Some(fe) = ax.and_then(|ax| ax.values(field).ok()).and_then(|v| repeated(field, &v)) {
                errs.push(fe);
            }
        }
        let mut e = |field: &str, message: String| errs.push(FieldError { field: field.into(), message });
        if sizes.len() > MAX_SIZE_PAIRS {
            e(
                "aggregate.diameter_um",
                format!("{} size pairs (projectile × target diameters); at most {MAX_SIZE_PAIRS}", sizes.len()),
            );
        }
        if a.migration.is_some() && a.kind != Method::Bam {
            e("aggregate.migration", "applies to bam only".into());
        }
        if let Some(t) = &a.target {
            if t.migration.is_some() && t.kind.unwrap_or(a.kind) != Method::Bam {
                e("aggregate.target.migration", "applies to bam only".into());
            }
        }
        // An adaptive sweep: its domain's edges are checked as values; its cells lie inside.
        let grid = self.refine.as_ref().and_then(|r| {
            let range = |ax: &Axis, log: bool| match ax {
                Axis::Range { from, to, count, .. }
                    if (ax.spacing() == Ok(crate::Spacing::Log)) == log && from < to && *count >= 1 && *count <= MAX_AXIS =>
                {
                    Some((*from, *to, *count))
                }
                _ => None,
            };
            let (p, v) = (range(&self.filling_factors, false), range(&self.velocities_m_s, true));
            if p.is_none() {
                errs.push(FieldError {
                    field: "filling_factors".into(),
                    message: "refine needs a range {from, to, count} (linear, from < to): the domain, count cells".into(),
                });
            }
            if v.is_none() {
                errs.push(FieldError {
                    field: "velocities_m_s".into(),
                    message: "refine needs a range {from, to, count, \"spacing\": \"log\"} (from < to): the domain, count cells"
                        .into(),
                });
            }
            if !(1..=crate::refine::MAX_LEVELS).contains(&r.levels) {
                errs.push(FieldError {
                    field: "refine.levels".into(),
                    message: format!("must lie in [1, {}], got {}", crate::refine::MAX_LEVELS, r.levels),
                });
            }
            if !matches!(self.impact_parameter, Axis::Value(_)) {
                errs.push(FieldError {
                    field: "impact_parameter".into(),
                    message: "refine splits in φ and v only: give one impact parameter".into(),
                });
            }
            let ((p0, p1, np), (v0, v1, nv)) = (p?, v?);
            Some(crate::refine::Grid { phi: (p0, p1), v: (v0, v1), n_phi: np, n_v: nv, levels: r.levels })
        });
        let mut axis = |ax: &Axis, field: &str, lo: f64, hi: f64, lo_open: bool, hi_open: bool| -> Vec<f64> {
            match ax.values(field) {
                Err(fe) => {
                    errs.push(fe);
                    Vec::new()
                }
                Ok(v) => {
                    if let Some(fe) = repeated(field, &v) {
                        errs.push(fe);
                    }
                    // Every value out of range at once (the first few by name, then a count).
                    const SHOWN: usize = 5;
                    let (l, h) = (if lo_open { "(" } else { "[" }, if hi_open { ")" } else { "]" });
                    let bad: Vec<(usize, f64)> = v
                        .iter()
                        .copied()
                        .enumerate()
                        .filter(|(_, x)| {
                            let ok_lo = if lo_open { *x > lo } else { *x >= lo };
                            let ok_hi = if hi_open { *x < hi } else { *x <= hi };
                            !(ok_lo && ok_hi)
                        })
                        .collect();
                    for (k, x) in bad.iter().take(SHOWN) {
                        errs.push(FieldError {
                            field: format!("{field}[{k}]"),
                            message: format!("{x} is outside the allowed range {l}{lo}, {hi}{h}"),
                        });
                    }
                    if bad.len() > SHOWN {
                        errs.push(FieldError {
                            field: field.to_string(),
                            message: format!(
                                "and {} more of its {} values are outside {l}{lo}, {hi}{h}",
                                bad.len() - SHOWN,
                                v.len()
                            ),
                        });
                    }
                    v
                }
            }
        };
        let (phi_axis, v_axis) = match &grid {
            Some(g) => (Axis::List(vec![g.phi.0, g.phi.1]), Axis::List(vec![g.v.0, g.v.1])),
            None => (self.filling_factors.clone(), self.velocities_m_s.clone()),
        };
        let mut phis = axis(&phi_axis, "filling_factors", 0.0, 0.74, true, false);
        let mut vels = axis(&v_axis, "velocities_m_s", 0.0, MAX_VELOCITY_M_S, true, false);
        let bs = axis(&self.impact_parameter, "impact_parameter", 0.0, 1.0, false, true);
        if let Some(g) = grid.filter(|g| g.levels <= crate::refine::MAX_LEVELS) {
            (phis, vels) = g.fine_axes();
        }
        // What each body's generator can make at the sweep's φ, once per distinct size.
        let target_differs = a.target.as_ref().is_some_and(|t| t.kind.is_some() || t.diameter_um.is_some());
        let mut seen = Vec::new();
        let mut builds_core_s = 0.0;
        let g = self.grain();
        for &pair in &sizes {
            let (p, t) = a.bodies(pair);
            for (field, body) in [("aggregate", p), ("aggregate.target", t)] {
                if (field == "aggregate.target" && !target_differs)
                    || seen.contains(&(field, body.diameter_um.to_bits()))
                {
                    continue;
                }
                seen.push((field, body.diameter_um.to_bits()));
                if body.diameter_um.is_finite() && body.diameter_um > 0.0 && body.diameter_um <= MAX_DIAMETER_UM {
                    self.check_body(field, body, &phis, &mut errs);
                    // Its builds: one per φ and sample pair.
                    builds_core_s += phis
                        .iter()
                        .map(|p| crate::limits::build_core_s(g, body.kind, body.diameter_um, *p))
                        .sum::<f64>()
                        * self.sample_pairs.max(1) as f64;
                }
            }
        }
        let builds_h = builds_core_s / 3600.0;
        if builds_h > crate::limits::MAX_SWEEP_BUILD_CORE_HOURS {
            errs.push(FieldError {
                field: "aggregate".into(),
                message: format!(
                    "the sweep's aggregates cost about {builds_h:.0} core-hours to build (wire::limits::build_core_s, \
                     from the generators' measured costs); at most {} for one sweep",
                    crate::limits::MAX_SWEEP_BUILD_CORE_HOURS
                ),
            });
        }
        self.check_run_settings(&mut errs);
        self.check_cost_bound(&sizes, &vels, &mut errs);
        let n_cells = self.count_collisions(grid.as_ref(), &sizes, (&phis, &vels, &bs), &mut errs);
        if !errs.is_empty() {
            return Err(errs);
        }
        Ok(Checked { sizes, phis, vels, bs, grid, n_cells })
    }

    /// The orientations, the kernel settings (step, tolerance, precision), frames,
    /// priority, max time, `extend_undecided` and the refinement's step.
    fn check_run_settings(&self, errs: &mut Vec<FieldError>) {
        let mut e = |field: &str, message: String| errs.push(FieldError { field: field.into(), message });
        if self.orientations == 0 || self.orientations > MAX_ORIENTATIONS {
            e("orientations", format!("must lie in [1, {MAX_ORIENTATIONS}], got {}", self.orientations));
        }
        if self.orientation == Orientation::Aligned && self.orientations != 1 {
            e("orientations", format!("aligned orientation has one orientation per cell, got {}", self.orientations));
        }
        // `material` is a built-in's name (an unknown one fails to parse, naming the
        // field) or an object, checked here; every limit below is its own.
        if let Err((field, m)) = crate::provenance::check_choice(&self.material) {
            e(&field, m);
        }
        let k = &self.kernel;
        let max_dt = self.material.max_dt_s();
        if let Some(dt) = k.dt_s.filter(|dt| !(dt.is_finite() && *dt > 0.0 && *dt <= max_dt)) {
            e(
                "kernel.dt_s",
                format!(
                    "must lie in (0, {max_dt:.4e}] s (0.05 of {}'s sliding-spring period, docs/physics.md §2), got {dt}",
                    self.material.name
                ),
            );
        }
        if !crate::accuracy::tolerance_in_range(k.energy_tolerance) {
            e(
                "kernel.energy_tolerance",
                format!(
                    "(the largest energy-ledger error relative to the impact energy) must lie in {}, got {}",
                    crate::accuracy::tolerance_range_words(),
                    k.energy_tolerance
                ),
            );
        }
        // The names themselves are checked when the spec is parsed (typed).
        if !k.backend.precisions().contains(&k.precision) {
            let names: Vec<&str> = k.backend.precisions().iter().map(|p| p.name()).collect();
            e(
                "kernel.precision",
                format!("the {} backend runs {} only, got {}", k.backend, names.join(", "), k.precision),
            );
        }
        if self.frames > crate::frames::MAX_FRAMES {
            e("frames", format!("must lie in [0, {}], got {}", crate::frames::MAX_FRAMES, self.frames));
        }
        if !(-1000..=1000).contains(&self.priority) {
            e("priority", format!("must lie in [-1000, 1000], got {}", self.priority));
        }
        if let Some(t) = self.max_time_s {
            if !(t.is_finite() && t > 0.0 && t <= 1e-3) {
                e("max_time_s", format!("must lie in (0, 1e-3] s, got {t}"));
            }
        }
        let extend = self.extend_undecided.unwrap_or(1.0);
        if !(1.0..=MAX_EXTEND_UNDECIDED).contains(&extend) {
            e(
                "extend_undecided",
                format!("must lie in [1, {MAX_EXTEND_UNDECIDED}] (times the max time), got {extend}"),
            );
        }
        if let Some(dt) = self.refine.as_ref().and_then(|r| r.dt_s) {
            if !(dt.is_finite() && dt > 0.0 && dt <= max_dt) {
                e("refine.dt_s", format!("must lie in (0, {max_dt:.4e}] s, got {dt}"));
            }
        }
        if let Some(Err(m)) = self.stability_probe.map(|p| p.check()) {
            e("stability_probe.dt_factor", m);
        }
    }

    /// The cost bound: the slowest cell of the largest size pair, run to its max time
    /// (times `extend_undecided`) at the smallest first step, within
    /// `max_steps_per_collision`.
    fn check_cost_bound(&self, sizes: &[(f64, f64)], vels: &[f64], errs: &mut Vec<FieldError>) {
        let mut e = |field: &str, message: String| errs.push(FieldError { field: field.into(), message });
        let k = &self.kernel;
        let extend = self.extend_undecided.unwrap_or(1.0);
        // The cost bound at the smallest time step the slowest cell runs first: the
        // fixed step or the default (a tolerance-driven cell's steps are kept within the
        // bound by `accuracy::StepPlan`), or the refinement's.
        let first_dt = k.dt_s.unwrap_or(self.material.default_dt_s());
        let first_dt =
            self.refine.as_ref().and_then(|r| r.dt_s).filter(|d| *d > 0.0).map_or(first_dt, |d| d.min(first_dt));
        let step_limit = self.max_steps_per_collision.unwrap_or(DEFAULT_MAX_STEPS_PER_COLLISION);
        if !(1..=MAX_STEPS_PER_COLLISION).contains(&step_limit) {
            e("max_steps_per_collision", format!("must lie in [1, {MAX_STEPS_PER_COLLISION:e}], got {step_limit}"));
        } else if first_dt.is_finite() && first_dt > 0.0 {
            // The costliest cell is the slowest one of the largest size pair (or any,
            // with a fixed max time).
            let slowest = vels.iter().enumerate().filter(|(_, v)| **v > 0.0).min_by(|x, y| x.1.total_cmp(y.1));
            let largest = sizes
                .iter()
                .copied()
                .filter(|(p, t)| p.is_finite() && *p > 0.0 && t.is_finite() && *t > 0.0)
                .max_by(|x, y| (x.0 + x.1).total_cmp(&(y.0 + y.1)));
            if let (Some((kv, &v)), Some(pair)) = (slowest, largest) {
                let of_pair =
                    if sizes.len() > 1 { format!(" (size pair {} on {} µm)", pair.0, pair.1) } else { String::new() };
                let (max_t, field) = match self.max_time_s {
                    Some(t) if t.is_finite() && t > 0.0 => (t, "max_time_s".to_string()),
                    _ => (default_max_time_s_of_pair(pair, v), format!("velocities_m_s[{kv}]")),
                };
                // An undecided collision may run on to `extend_undecided` × its max time.
                let max_t = max_t * extend.clamp(1.0, MAX_EXTEND_UNDECIDED);
                let steps = max_t / first_dt;
                if steps > step_limit as f64 {
                    e(
                        &field,
                        format!(
                            "a collision at v = {v} m/s{of_pair} runs up to {steps:.2e} steps (max time {max_t:.3e} s ÷ dt {:e} s), \
                             more than the limit of {step_limit:.1e} steps per collision; give a smaller max_time_s, \
                             a faster velocity, or raise max_steps_per_collision (at most {MAX_STEPS_PER_COLLISION:.0e})",
                            first_dt
                        ),
                    );
                }
            }
        }
    }

    /// The seed, the sample pairs, the refinement's orientations and budget, and the
    /// number of collisions the sweep may run (at most `MAX_CELLS`), which it returns.
    fn count_collisions(
        &self,
        grid: Option<&crate::refine::Grid>,
        sizes: &[(f64, f64)],
        (phis, vels, bs): (&[f64], &[f64], &[f64]),
        errs: &mut Vec<FieldError>,
    ) -> usize {
        let mut e = |field: &str, message: String| errs.push(FieldError { field: field.into(), message });
        if self.seed > u64::MAX / 2 {
            e("seed", format!("must be at most {}", u64::MAX / 2));
        }
        if self.sample_pairs == 0 || self.sample_pairs > MAX_SAMPLE_PAIRS {
            e("sample_pairs", format!("must lie in [1, {MAX_SAMPLE_PAIRS}], got {}", self.sample_pairs));
        }
        let per_cell = bs.len() * self.collisions_per_point();
        if let Some(m) = self.refine.as_ref().and_then(|r| r.max_orientations) {
            let own = self.collisions_per_point();
            if self.orientation == Orientation::Aligned {
                e("refine.max_orientations", "needs random orientations (aligned ones are all the same)".into());
            } else if (m as usize) < own || m > MAX_ORIENTATIONS * self.sample_pairs.clamp(1, MAX_SAMPLE_PAIRS) {
                e(
                    "refine.max_orientations",
                    format!(
                        "must lie in [{own}, {}] (collisions per cell: orientations × sample pairs, those added \
                         included), got {m}",
                        MAX_ORIENTATIONS * self.sample_pairs.clamp(1, MAX_SAMPLE_PAIRS)
                    ),
                );
            }
        }
        let n_cells = match (&grid, &self.refine) {
            // The coarse grid, and at most what the budget or every level allows (every
            // cell given the most orientations).
            // Each size pair is refined on its own (the budget is the sweep's, all pairs').
            (Some(g), Some(r)) => {
                let pairs = sizes.len().max(1);
                let coarse = pairs * g.n_phi * g.n_v * per_cell;
                let every: usize = pairs
                    * (0..=g.levels.min(crate::refine::MAX_LEVELS))
                        .map(|l| (g.n_phi * g.n_v) << (2 * l))
                        .sum::<usize>();
                let most = bs.len() * self.collisions_per_point().max(self.max_runs_per_cell());
                if let Some(b) = r.budget.filter(|b| (*b as usize) < coarse) {
                    e("refine.budget", format!("{b} collisions cannot cover the coarse grid's {coarse}"));
                }
                r.budget.map_or(every * most, |b| (b as usize).min(every * most))
            }
            _ => sizes.len().max(1) * phis.len() * vels.len() * per_cell,
        };
        if n_cells > MAX_CELLS {
            e(
                "(grid)",
                format!(
                    "{} size pairs × {} φ × {} v × {} b × {} orientations × {} sample pairs = {n_cells} collisions; at most {MAX_CELLS}",
                    sizes.len().max(1),
                    phis.len(),
                    vels.len(),
                    bs.len(),
                    self.orientations,
                    self.sample_pairs
                ),
            );
        }
        n_cells
    }

    /// What the generator of one body (`field`: `aggregate` or `aggregate.target`) can
    /// make at the sweep's φ: the CPE packing's bounds, two monomers, BAM's and static
    /// compaction's ranges. A target's message says it is the target's.
    fn check_body(&self, field: &str, b: Body, phis: &[f64], errs: &mut Vec<FieldError>) {
        let who = if field == "aggregate" { "" } else { " (the target)" };
        let errs_before = errs.len();
        // The material's grain (its monomer radius and lattice), and its name in the words.
        let (g, mat) = (self.grain(), self.material.name.as_str());
        if b.kind == Method::Cpe && b.diameter_um.is_finite() && b.diameter_um > 0.0 && b.diameter_um <= MAX_DIAMETER_UM
        {
            // A CPE aggregate is its full packing with monomers taken out: it cannot be denser.
            let def = self.filling_factor_definition;
            let max_phi = crate::limits::cpe_max_filling_factor_by(g, b.diameter_um, def);
            // ... nor so sparse that it keeps fewer than two monomers.
            let min_phi = crate::limits::cpe_min_filling_factor_by(g, b.diameter_um, def);
            let smallest = crate::limits::cpe_smallest_pair_diameter_um(g);
            if crate::limits::cpe_full_count(g, b.diameter_um) < 2 {
                // No φ helps: the size is the field to change.
                errs.push(FieldError {
                    field: format!("{field}.diameter_um"),
                    message: format!(
                        "{}: a CPE sphere this small holds {} {mat} monomer(s) at any φ (fewer than two monomers): nothing to \
                         collide; allowed [{smallest:.2}, {MAX_DIAMETER_UM}]{}",
                        b.diameter_um,
                        crate::limits::cpe_full_count(g, b.diameter_um),
                        metres_hint(b.diameter_um)
                    ),
                });
            } else if let Some((k, phi)) = phis.iter().enumerate().find(|(_, p)| **p > 0.0 && **p < min_phi) {
                errs.push(FieldError {
                    field: format!("filling_factors[{k}]"),
                    message: crate::limits::cpe_too_sparse(g, b.diameter_um, *phi, def),
                });
            }
            if let Some((k, phi)) = phis.iter().enumerate().find(|(_, p)| **p > max_phi) {
                errs.push(FieldError {
                    field: format!("filling_factors[{k}]"),
                    message: format!(
                        "{phi} exceeds the full hexagonal packing of a {} µm CPE sphere ({max_phi:.4}, by {def} \
                         φ); allowed (0, {max_phi:.4}]",
                        b.diameter_um
                    ),
                });
            }
        }
        // Every generator needs room for two monomers (the kernel's recipe refuses less).
        let two_monomers_um = g.two_monomers_um();
        // (CPE's own bound, above, is higher: its lattice's nearest neighbour.)
        if b.kind != Method::Cpe && b.diameter_um.is_finite() && b.diameter_um > 0.0 && b.diameter_um < two_monomers_um
        {
            errs.push(FieldError {
                field: format!("{field}.diameter_um"),
                message: format!(
                    "{} is smaller than two monomers of {mat} ({two_monomers_um} µm): nothing to collide; allowed \
                     [{two_monomers_um}, {MAX_DIAMETER_UM}]{}",
                    b.diameter_um,
                    metres_hint(b.diameter_um)
                ),
            });
        }
        if b.kind == Method::Bam && b.diameter_um >= two_monomers_um && b.diameter_um <= MAX_DIAMETER_UM {
            // A BAM aggregate is a sphere cut from a grown cluster: it holds φ × (D / 2r)³
            // monomers (by the outer definition; the others only make the sphere smaller).
            let full = crate::limits::sphere_monomer_volumes(g, b.diameter_um);
            let min_phi = 2.0 / full;
            if let Some((k, phi)) = phis.iter().enumerate().find(|(_, p)| **p > 0.0 && **p < min_phi) {
                errs.push(FieldError {
                    field: format!("filling_factors[{k}]"),
                    message: format!(
                        "{phi} keeps about {:.1} monomer(s) in a {} µm BAM sphere: nothing to collide; allowed \
                         φ ≥ {min_phi:.4} at this size",
                        phi * full,
                        b.diameter_um
                    ),
                });
            }
        }
        if b.kind == Method::Bam && b.diameter_um >= two_monomers_um && b.diameter_um <= MAX_DIAMETER_UM {
            // Out of the migration's reach (issue 37: it failed only when the job ran).
            let (def, migration) = (self.filling_factor_definition, b.migration.unwrap_or_default());
            let (lo, hi) = crate::limits::bam_reach(g, migration, def, b.diameter_um);
            let m = crate::limits::BAM_REACH_MARGIN;
            if let Some((k, phi)) = phis.iter().enumerate().find(|(_, p)| **p < lo - m || **p > hi + m) {
                errs.push(FieldError {
                    field: format!("filling_factors[{k}]"),
                    message: format!(
                        "{phi} is out of reach of BAM with {migration} migration at {} µm: it reaches about \
                         [{lo:.3}, {hi:.3}] by {def} φ (ballistic to BAM2, measured over seeds; center migration \
                         reaches the densest)",
                        b.diameter_um
                    ),
                });
            }
        }
        if b.kind == Method::Sc && b.diameter_um.is_finite() && b.diameter_um > 0.0 {
            let def = self.filling_factor_definition;
            let (lo, hi) = crate::limits::sc_filling_factor_range(b.diameter_um * 1e-6, g.radius_m, def);
            if let Some((k, phi)) = phis.iter().enumerate().find(|(_, p)| !(lo..=hi).contains(*p)) {
                errs.push(FieldError {
                    field: format!("filling_factors[{k}]"),
                    message: format!(
                        "static compaction of a {} µm sphere reaches [{lo:.3}, {hi:.3}] by {def} φ (from an RBD \
                         cake up to what can be relaxed), got {phi}",
                        b.diameter_um
                    ),
                });
            }
        }
        // What one build costs (issue 37: SC and BAM of 190–200 µm were accepted though
        // one takes weeks of a core).
        let costliest = phis
            .iter()
            .map(|p| (*p, crate::limits::build_core_s(g, b.kind, b.diameter_um, *p)))
            .max_by(|x, y| x.1.total_cmp(&y.1));
        if let Some((phi, core_s)) =
            costliest.filter(|(_, c)| *c / 3600.0 > crate::limits::MAX_AGGREGATE_BUILD_CORE_HOURS)
        {
            errs.push(FieldError {
                field: format!("{field}.diameter_um"),
                message: format!(
                    "building one {} µm {} {mat} aggregate at φ {phi} costs about {:.0} core-hours (wire::limits::build_core_s, \
                     from the generator's measured cost); at most {} a build",
                    b.diameter_um,
                    b.kind,
                    core_s / 3600.0,
                    crate::limits::MAX_AGGREGATE_BUILD_CORE_HOURS
                ),
            });
        }
        if !who.is_empty() {
            for e in &mut errs[errs_before..] {
                e.message.push_str(who);
            }
        }
    }
}

/// A diameter under 0.01 µm reads as metres typed as µm (30 µm is 3e-5 m): the refusal
/// says so.
fn metres_hint(d_um: f64) -> String {
    if d_um > 0.0 && d_um < 1e-2 {
        format!(" (diameter_um is in µm: did you mean {} µm? {d_um} looks like metres)", d_um * 1e6)
    } else {
        String::new()
    }
}
