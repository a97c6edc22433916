//! The sweep spec (ARCHITECTURE.md, "The sweep runner"), its validation and the jobs it
//! enumerates. Every error names the field (JSON path) and the allowed range.

use crate::vocab::{Method, Migration, Orientation};
use crate::Recipe;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Limits on what one sweep may ask for.
pub const MAX_CELLS: usize = 20_000;
pub const MAX_AXIS: usize = 200;
pub const MAX_ORIENTATIONS: u32 = 64;
/// Most sample pairs (`sample_pairs`) per cell.
pub const MAX_SAMPLE_PAIRS: u32 = 16;
pub const MAX_DIAMETER_UM: f64 = 200.0;
pub const MAX_VELOCITY_M_S: f64 = 1000.0;
/// The default time step (docs/physics.md §2), for sweeps and scenes alike
/// (`kernel::scene::DEFAULT_DT_S` is this one).
pub const DEFAULT_DT_S: f64 = 3e-10;
pub const MAX_NAME: usize = 200;
/// Steps one collision may take unless the spec raises it (`max_steps_per_collision`):
/// 1e8 steps is ~3 days for a 30 µm pair on one CPU core, hours on a GPU. The estimate
/// is the maximum time (the spec's or the kernel's default) over dt.
pub const DEFAULT_MAX_STEPS_PER_COLLISION: u64 = 100_000_000;
/// What `max_steps_per_collision` may be raised to.
pub const MAX_STEPS_PER_COLLISION: u64 = 10_000_000_000;
/// The most `extend_undecided` may continue an undecided collision: 4× its max time.
pub const MAX_EXTEND_UNDECIDED: f64 = 4.0;

/// The kernel's default maximum time of a collision, 4 (R1 + R2)/v + 2 µs
/// (`kernel::collision::Prepared::default_max_time_s`), estimated from the outer
/// diameter of two equal aggregates.
pub fn default_max_time_s(diameter_um: f64, velocity_m_s: f64) -> f64 {
    4.0 * diameter_um * 1e-6 / velocity_m_s + 2e-6
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    pub name: String,
    pub aggregate: AggregateSpec,
    pub filling_factors: Axis,
    pub velocities_m_s: Axis,
    /// Orientations per (φ, v) cell: this many seeded random rotations (or 1 aligned).
    #[serde(default = "one")]
    pub orientations: u32,
    /// `random` (default) or `aligned` (keep the lattice axes; then `orientations` is 1).
    #[serde(default = "random")]
    pub orientation: Orientation,
    /// Impact parameter(s) b ∈ [0, 1): a number or an axis.
    #[serde(default = "zero_axis")]
    pub impact_parameter: Axis,
    #[serde(default = "silicate")]
    pub material: String,
    #[serde(default)]
    pub kernel: KernelSettings,
    /// Higher runs first.
    #[serde(default)]
    pub priority: i64,
    /// Seed of the samples: the projectile of each φ uses `seed`, the target `seed + 1`
    /// (with `sample_pairs`, pair s uses `seed + 2s` and `seed + 2s + 1`).
    #[serde(default = "one_u64")]
    pub seed: u64,
    /// Sample pairs per cell (1 to `MAX_SAMPLE_PAIRS`, default 1): each pair is a new
    /// projectile and target built from their own seeds, and meets `orientations` random
    /// orientations of its own. A cell's counts, probabilities and moments are then over
    /// orientations × pairs: the spread of the aggregates' structure beside that of the
    /// orientation. Collision `orientation_index` s · orientations + o is pair s's
    /// orientation o.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub sample_pairs: u32,
    /// Stop each collision at this simulated time at the latest (s); default: the
    /// kernel's 4 (R1 + R2)/v + 2 µs.
    #[serde(default)]
    pub max_time_s: Option<f64>,
    /// Refuse the sweep when a collision would take more steps than this (default
    /// `DEFAULT_MAX_STEPS_PER_COLLISION`, at most `MAX_STEPS_PER_COLLISION`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_steps_per_collision: Option<u64>,
    /// A collision that reaches its max time before the stop rule decides (`undecided`)
    /// continues from where it is up to this many times its max time, in [1, 4]; absent
    /// or 1: not continued. The cost bound counts the longest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extend_undecided: Option<f64>,
    /// Frames each collision keeps for viewing (`frames`: start, touch, turning point,
    /// end, then evenly spaced ones), 0 to `frames::MAX_FRAMES`; default 4.
    #[serde(default = "default_frames")]
    pub frames: u32,
    /// Adaptive refinement (`refine`): the coarse grid first, then cells split where
    /// the outcome changes. The φ and v axes must then be ranges (`{from, to, count}`,
    /// v with `"spacing": "log"`), read as the domain's edges divided into `count` cells
    /// sampled at their centres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<crate::refine::Refine>,
    /// Which φ the `filling_factors` are: `outer` (default), `centres` or `gyration`
    /// (docs/aggregates.md, "Which φ"); every aggregate is built to hit it, and the map,
    /// its CSV and the model export say which it is.
    #[serde(default, skip_serializing_if = "crate::PhiDefinition::is_outer")]
    pub filling_factor_definition: crate::PhiDefinition,
}

pub(crate) fn default_frames() -> u32 {
    crate::frames::DEFAULT_FRAMES
}

fn one() -> u32 {
    1
}
fn is_one(v: &u32) -> bool {
    *v == 1
}
fn one_u64() -> u64 {
    1
}
fn random() -> Orientation {
    Orientation::Random
}
fn silicate() -> String {
    "silicate".into()
}
fn zero_axis() -> Axis {
    Axis::Value(0.0)
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AggregateSpec {
    /// `cpe`, `bam` or `sc` (static compaction: minutes to hours per aggregate).
    pub kind: Method,
    pub diameter_um: f64,
    /// BAM: `shortest`, `random` or `center`.
    #[serde(default)]
    pub migration: Option<Migration>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct KernelSettings {
    /// A fixed time step for every cell (then `energy_tolerance` only flags). Absent
    /// (the default): each cell takes the largest step the error model predicts to meet
    /// the tolerance at its speed, at most `DEFAULT_DT_S`, and a cell that misses is
    /// re-run at a smaller one (`accuracy::StepPlan`, docs/accuracy.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dt_s: Option<f64>,
    /// The largest energy-ledger error, relative to the impact energy, that a recorded
    /// outcome may have (`accuracy::DEFAULT_ENERGY_TOLERANCE`); a collision that cannot
    /// meet it within the cost bound is `inaccurate`.
    #[serde(default = "default_tolerance")]
    pub energy_tolerance: f64,
    /// `f64` (default), `mixed` or `f32`.
    #[serde(default = "f64_precision")]
    pub precision: crate::Precision,
    /// `any` (default), `cpu` or `gpu`.
    #[serde(default)]
    pub backend: crate::BackendChoice,
}

fn default_tolerance() -> f64 {
    crate::accuracy::DEFAULT_ENERGY_TOLERANCE
}
fn f64_precision() -> crate::Precision {
    crate::Precision::F64
}

impl Default for KernelSettings {
    fn default() -> Self {
        KernelSettings {
            dt_s: None,
            energy_tolerance: default_tolerance(),
            precision: f64_precision(),
            backend: crate::BackendChoice::Any,
        }
    }
}

/// A list of values, one value, or a range `{from, to, count, spacing}`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
#[serde(untagged)]
pub enum Axis {
    Value(f64),
    List(Vec<f64>),
    Range {
        from: f64,
        to: f64,
        count: usize,
        /// `linear` (default) or `log`.
        #[serde(default)]
        spacing: Option<String>,
    },
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct FieldError {
    pub field: String,
    pub message: String,
}

impl std::fmt::Display for FieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

impl Axis {
    /// The values, or an error naming `field`.
    pub fn values(&self, field: &str) -> Result<Vec<f64>, FieldError> {
        let err = |m: String| FieldError { field: field.to_string(), message: m };
        let v = match self {
            Axis::Value(x) => vec![*x],
            Axis::List(l) => {
                if l.is_empty() {
                    return Err(err("an empty list; give at least one value".into()));
                }
                l.clone()
            }
            Axis::Range { from, to, count, spacing } => {
                if *count == 0 || *count > MAX_AXIS {
                    return Err(FieldError {
                        field: format!("{field}.count"),
                        message: format!("must lie in [1, {MAX_AXIS}], got {count}"),
                    });
                }
                if !(from.is_finite() && to.is_finite()) {
                    return Err(err("from and to must be finite numbers".into()));
                }
                let n = *count;
                let t = |k: usize| if n == 1 { 0.0 } else { k as f64 / (n - 1) as f64 };
                match spacing.as_deref().unwrap_or("linear") {
                    "linear" => {
                        (0..n).map(|k| if k == n - 1 && n > 1 { *to } else { from + (to - from) * t(k) }).collect()
                    }
                    "log" => {
                        if !(*from > 0.0 && *to > 0.0) {
                            return Err(err(format!("log spacing needs from, to > 0, got {from}, {to}")));
                        }
                        let (a, b) = (from.ln(), to.ln());
                        // The ends exactly as given (exp∘ln is not the identity in floats).
                        (0..n)
                            .map(|k| match k {
                                0 => *from,
                                k if k == n - 1 => *to,
                                k => (a + (b - a) * t(k)).exp(),
                            })
                            .collect()
                    }
                    s => {
                        return Err(FieldError {
                            field: format!("{field}.spacing"),
                            message: format!("must be linear or log, got {s:?}"),
                        })
                    }
                }
            }
        };
        if v.len() > MAX_AXIS {
            return Err(err(format!("{} values; at most {MAX_AXIS}", v.len())));
        }
        if let Some(x) = v.iter().find(|x| !x.is_finite()) {
            return Err(err(format!("{x} is not a finite number")));
        }
        Ok(v)
    }
}

/// A collision cell of the map.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Cell {
    /// Refinement level (0: the coarse grid, and every cell of a fixed grid).
    #[serde(default)]
    pub level: u32,
    /// This cell's time step where it is not the sweep's (`refine.dt_s`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dt_s: Option<f64>,
    /// Indices into the map's axes (an adaptive sweep's finest grid: the cell's first
    /// finest cell).
    pub phi_index: usize,
    pub v_index: usize,
    pub orientation_index: usize,
    pub b_index: usize,
    pub filling_factor: f64,
    pub velocity_m_s: f64,
    pub impact_parameter: f64,
    /// Keys into `Enumerated::samples`.
    pub projectile: String,
    pub target: String,
    pub orientation: Orientation,
    pub orientation_seed: u64,
}

/// What a valid sweep asks for: distinct samples (by key) and collision cells.
#[derive(Clone, Debug)]
pub struct Enumerated {
    pub filling_factors: Vec<f64>,
    pub velocities_m_s: Vec<f64>,
    pub impact_parameters: Vec<f64>,
    pub samples: BTreeMap<String, Recipe>,
    pub cells: Vec<Cell>,
    /// An adaptive sweep's grid (its axes above are the finest cells').
    pub refine: Option<crate::refine::Grid>,
}

impl SweepSpec {
    /// Parse JSON; a shape error names the field path.
    pub fn from_json(text: &str) -> Result<SweepSpec, FieldError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let r: Result<SweepSpec, _> = serde_path_to_error::deserialize(de);
        r.map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner();
            // Not JSON at all (a YAML or TOML file): say what is expected, not only where
            // the parser stopped ("expected ident at line 1 column 2").
            let message = match inner.classify() {
                serde_json::error::Category::Syntax | serde_json::error::Category::Eof => {
                    format!("expected a JSON document ({inner}); a sweep spec is JSON, see examples/sweeps/")
                }
                _ => inner.to_string(),
            };
            FieldError { field: if path == "." { "(spec)".into() } else { path }, message }
        })
    }

    /// Check every range and enumerate the jobs; all field errors at once.
    pub fn enumerate(&self) -> Result<Enumerated, Vec<FieldError>> {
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
        if !(a.diameter_um.is_finite() && a.diameter_um > 0.0 && a.diameter_um <= MAX_DIAMETER_UM) {
            e("aggregate.diameter_um", format!("must lie in (0, {MAX_DIAMETER_UM}], got {}", a.diameter_um));
        }
        if a.migration.is_some() && a.kind != Method::Bam {
            e("aggregate.migration", "applies to bam only".into());
        }
        // An adaptive sweep: its domain's edges are checked as values; its cells lie inside.
        let grid = self.refine.as_ref().and_then(|r| {
            let range = |ax: &Axis, log: bool| match ax {
                Axis::Range { from, to, count, spacing }
                    if (spacing.as_deref() == Some("log")) == log && from < to && *count >= 1 && *count <= MAX_AXIS =>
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
        if a.kind == Method::Cpe && a.diameter_um.is_finite() && a.diameter_um > 0.0 && a.diameter_um <= MAX_DIAMETER_UM
        {
            // A CPE aggregate is its full packing with monomers taken out: it cannot be denser.
            let def = self.filling_factor_definition;
            let max_phi = crate::limits::cpe_max_filling_factor_by(a.diameter_um, def);
            // ... nor so sparse that it keeps fewer than two monomers.
            let min_phi = crate::limits::cpe_min_filling_factor_by(a.diameter_um, def);
            if let Some((k, phi)) = phis.iter().enumerate().find(|(_, p)| **p > 0.0 && **p < min_phi) {
                errs.push(FieldError {
                    field: format!("filling_factors[{k}]"),
                    message: format!(
                        "{phi} keeps {} monomer(s) of a {} µm CPE sphere's {} (by {def} φ): nothing to collide; \
                         allowed [{min_phi:.4}, {max_phi:.4}]",
                        crate::limits::cpe_monomers(a.diameter_um, *phi, def),
                        a.diameter_um,
                        crate::limits::cpe_full_count(a.diameter_um)
                    ),
                });
            }
            if let Some((k, phi)) = phis.iter().enumerate().find(|(_, p)| **p > max_phi) {
                errs.push(FieldError {
                    field: format!("filling_factors[{k}]"),
                    message: format!(
                        "{phi} exceeds the full hexagonal packing of a {} µm CPE sphere ({max_phi:.4}, by {def} \
                         φ); allowed (0, {max_phi:.4}]",
                        a.diameter_um
                    ),
                });
            }
        }
        // Every generator needs room for two monomers (the kernel's recipe refuses less).
        let two_monomers_um = 4.0 * crate::limits::SILICATE_RADIUS_M * 1e6;
        if a.diameter_um.is_finite() && a.diameter_um > 0.0 && a.diameter_um < two_monomers_um {
            errs.push(FieldError {
                field: "aggregate.diameter_um".into(),
                message: format!(
                    "{} is smaller than two monomers ({two_monomers_um} µm): nothing to collide; allowed \
                     [{two_monomers_um}, {MAX_DIAMETER_UM}]",
                    a.diameter_um
                ),
            });
        }
        if a.kind == Method::Bam && a.diameter_um >= two_monomers_um && a.diameter_um <= MAX_DIAMETER_UM {
            // A BAM aggregate is a sphere cut from a grown cluster: it holds φ × (D / 2r)³
            // monomers (by the outer definition; the others only make the sphere smaller).
            let full = (a.diameter_um * 1e-6 / (2.0 * crate::limits::SILICATE_RADIUS_M)).powi(3);
            let min_phi = 2.0 / full;
            if let Some((k, phi)) = phis.iter().enumerate().find(|(_, p)| **p > 0.0 && **p < min_phi) {
                errs.push(FieldError {
                    field: format!("filling_factors[{k}]"),
                    message: format!(
                        "{phi} keeps about {:.1} monomer(s) in a {} µm BAM sphere: nothing to collide; allowed \
                         φ ≥ {min_phi:.4} at this size",
                        phi * full,
                        a.diameter_um
                    ),
                });
            }
        }
        if a.kind == Method::Sc && a.diameter_um.is_finite() && a.diameter_um > 0.0 {
            let def = self.filling_factor_definition;
            let (lo, hi) =
                crate::limits::sc_filling_factor_range(a.diameter_um * 1e-6, crate::limits::SILICATE_RADIUS_M, def);
            if let Some((k, phi)) = phis.iter().enumerate().find(|(_, p)| !(lo..=hi).contains(*p)) {
                errs.push(FieldError {
                    field: format!("filling_factors[{k}]"),
                    message: format!(
                        "static compaction of a {} µm sphere reaches [{lo:.3}, {hi:.3}] by {def} φ (from an RBD \
                         cake up to what can be relaxed), got {phi}",
                        a.diameter_um
                    ),
                });
            }
        }
        let mut e = |field: &str, message: String| errs.push(FieldError { field: field.into(), message });
        if self.orientations == 0 || self.orientations > MAX_ORIENTATIONS {
            e("orientations", format!("must lie in [1, {MAX_ORIENTATIONS}], got {}", self.orientations));
        }
        if self.orientation == Orientation::Aligned && self.orientations != 1 {
            e("orientations", format!("aligned orientation has one orientation per cell, got {}", self.orientations));
        }
        if self.material != "silicate" {
            e("material", format!("must be \"silicate\" (the built-in material), got {:?}", self.material));
        }
        let k = &self.kernel;
        let max_dt = crate::limits::SILICATE_MAX_DT_S;
        if let Some(dt) = k.dt_s.filter(|dt| !(dt.is_finite() && *dt > 0.0 && *dt <= max_dt)) {
            e(
                "kernel.dt_s",
                format!(
                    "must lie in (0, {max_dt:.4e}] s (0.05 of silicate's sliding-spring period, docs/physics.md §2), got {dt}"
                ),
            );
        }
        if !crate::accuracy::tolerance_in_range(k.energy_tolerance) {
            e(
                "kernel.energy_tolerance",
                format!(
                    "must lie in (0, {}] (the largest energy-ledger error relative to the impact energy), got {}",
                    crate::accuracy::MAX_ENERGY_TOLERANCE,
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
        // The cost bound at the smallest time step the slowest cell runs first: the
        // fixed step or the default (a tolerance-driven cell's steps are kept within the
        // bound by `accuracy::StepPlan`), or the refinement's.
        let first_dt = k.dt_s.unwrap_or(DEFAULT_DT_S);
        let first_dt =
            self.refine.as_ref().and_then(|r| r.dt_s).filter(|d| *d > 0.0).map_or(first_dt, |d| d.min(first_dt));
        let step_limit = self.max_steps_per_collision.unwrap_or(DEFAULT_MAX_STEPS_PER_COLLISION);
        if !(1..=MAX_STEPS_PER_COLLISION).contains(&step_limit) {
            e("max_steps_per_collision", format!("must lie in [1, {MAX_STEPS_PER_COLLISION:e}], got {step_limit}"));
        } else if first_dt.is_finite() && first_dt > 0.0 && a.diameter_um.is_finite() && a.diameter_um > 0.0 {
            // The costliest cell is the slowest one (or any, with a fixed max time).
            let slowest = vels.iter().enumerate().filter(|(_, v)| **v > 0.0).min_by(|x, y| x.1.total_cmp(y.1));
            if let Some((kv, &v)) = slowest {
                let (max_t, field) = match self.max_time_s {
                    Some(t) if t.is_finite() && t > 0.0 => (t, "max_time_s".to_string()),
                    _ => (default_max_time_s(a.diameter_um, v), format!("velocities_m_s[{kv}]")),
                };
                // An undecided collision may run on to `extend_undecided` × its max time.
                let max_t = max_t * extend.clamp(1.0, MAX_EXTEND_UNDECIDED);
                let steps = max_t / first_dt;
                if steps > step_limit as f64 {
                    e(
                        &field,
                        format!(
                            "a collision at v = {v} m/s runs up to {steps:.2e} steps (max time {max_t:.3e} s ÷ dt {:e} s), \
                             more than the limit of {step_limit:.1e} steps per collision; give a smaller max_time_s, \
                             a faster velocity, or raise max_steps_per_collision (at most {MAX_STEPS_PER_COLLISION:.0e})",
                            first_dt
                        ),
                    );
                }
            }
        }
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
            (Some(g), Some(r)) => {
                let coarse = g.n_phi * g.n_v * per_cell;
                let every: usize =
                    (0..=g.levels.min(crate::refine::MAX_LEVELS)).map(|l| (g.n_phi * g.n_v) << (2 * l)).sum();
                let most = bs.len() * self.collisions_per_point().max(self.max_runs_per_cell());
                if let Some(b) = r.budget.filter(|b| (*b as usize) < coarse) {
                    e("refine.budget", format!("{b} collisions cannot cover the coarse grid's {coarse}"));
                }
                r.budget.map_or(every * most, |b| (b as usize).min(every * most))
            }
            _ => phis.len() * vels.len() * per_cell,
        };
        if n_cells > MAX_CELLS {
            e(
                "(grid)",
                format!(
                    "{} φ × {} v × {} b × {} orientations × {} sample pairs = {n_cells} collisions; at most {MAX_CELLS}",
                    phis.len(),
                    vels.len(),
                    bs.len(),
                    self.orientations,
                    self.sample_pairs
                ),
            );
        }
        if !errs.is_empty() {
            return Err(errs);
        }
        let mut samples = BTreeMap::new();
        let mut cells = Vec::with_capacity(n_cells);
        match &grid {
            Some(g) => {
                for id in g.coarse() {
                    cells.extend(self.refined_cell(g, id, &bs, &mut samples));
                }
            }
            None => {
                for (i, &phi) in phis.iter().enumerate() {
                    for (j, &v) in vels.iter().enumerate() {
                        cells.extend(self.cell_collisions((0, i, j), phi, v, &bs, &mut samples));
                    }
                }
            }
        }
        Ok(Enumerated {
            filling_factors: phis,
            velocities_m_s: vels,
            impact_parameters: bs,
            samples,
            cells,
            refine: grid,
        })
    }

    /// Collisions per (φ, v, b): every sample pair's orientations (a count outside its
    /// range is taken at its nearest bound, so that a spec being refused can still be
    /// sized).
    pub fn collisions_per_point(&self) -> usize {
        self.orientations as usize * self.sample_pairs.clamp(1, MAX_SAMPLE_PAIRS) as usize
    }

    /// The most collisions an adaptive sweep's cell may have (`refine.max_orientations`;
    /// its own orientations × sample pairs when none are added).
    pub fn max_runs_per_cell(&self) -> usize {
        let own = self.collisions_per_point();
        self.refine.as_ref().and_then(|r| r.max_orientations).map_or(own, |m| (m as usize).max(own))
    }

    /// The sample pair a collision's `orientation_index` belongs to: s · orientations + o
    /// for the sweep's own, and for those a refinement added (indices from orientations ×
    /// pairs on) the pairs in turn.
    pub fn pair_of(&self, orientation_index: usize) -> usize {
        let (per_pair, pairs) =
            (self.orientations.max(1) as usize, self.sample_pairs.clamp(1, MAX_SAMPLE_PAIRS) as usize);
        if orientation_index < per_pair * pairs {
            orientation_index / per_pair
        } else {
            (orientation_index - per_pair * pairs) % pairs
        }
    }

    /// More orientations for an adaptive sweep's cell `id` that has `have` collisions, up
    /// to `want` (`wire::refine::Round::more`): orientation indices `have..want`, each
    /// with its own orientation seed (index + 1), the pairs in turn (`pair_of`).
    pub fn more_orientations(
        &self,
        g: &crate::refine::Grid,
        id: crate::refine::CellId,
        (have, want): (usize, usize),
        bs: &[f64],
        samples: &mut BTreeMap<String, Recipe>,
    ) -> Vec<Cell> {
        // The cell's own collisions give the template (indices, aggregates, step).
        let own = self.refined_cell(g, id, bs, samples);
        let mut out = Vec::new();
        for index in have.max(self.collisions_per_point())..want {
            let pair = self.pair_of(index);
            for (l, _) in bs.iter().enumerate() {
                let Some(t) = own.iter().find(|c| c.b_index == l && self.pair_of(c.orientation_index) == pair) else {
                    continue;
                };
                out.push(Cell { orientation_index: index, orientation_seed: index as u64 + 1, ..t.clone() });
            }
        }
        out
    }

    /// The collisions of one cell of the map at (φ, v) — every impact parameter and
    /// orientation — adding the two aggregates they need to `samples`.
    fn cell_collisions(
        &self,
        (level, phi_index, v_index): (u32, usize, usize),
        phi: f64,
        v: f64,
        bs: &[f64],
        samples: &mut BTreeMap<String, Recipe>,
    ) -> Vec<Cell> {
        let a = &self.aggregate;
        let recipe = |seed: u64| Recipe {
            method: a.kind,
            diameter_um: a.diameter_um,
            filling_factor: Some(phi),
            seed,
            migration: a.migration.unwrap_or_default(),
            migration_probabilities: None,
            filling_factor_definition: self.filling_factor_definition,
        };
        let (orientations, pairs) = (self.orientations as usize, self.sample_pairs.max(1) as u64);
        let mut out = Vec::with_capacity(bs.len() * orientations * pairs as usize);
        for s in 0..pairs {
            let (p, t) = (recipe(self.seed + 2 * s), recipe(self.seed + 2 * s + 1));
            let (pk, tk) = (p.key(), t.key());
            samples.insert(pk.clone(), p);
            samples.insert(tk.clone(), t);
            for (l, &b) in bs.iter().enumerate() {
                for o in 0..orientations {
                    // Pair 0 is the sweep without pairs; pair s's orientations follow.
                    let index = s as usize * orientations + o;
                    out.push(Cell {
                        level,
                        dt_s: None,
                        phi_index,
                        v_index,
                        orientation_index: index,
                        b_index: l,
                        filling_factor: phi,
                        velocity_m_s: v,
                        impact_parameter: b,
                        projectile: pk.clone(),
                        target: tk.clone(),
                        orientation: self.orientation,
                        orientation_seed: index as u64 + 1,
                    });
                }
            }
        }
        out
    }

    /// The collisions of an adaptive sweep's cell `id` (at its centre), adding their
    /// samples; its indices are those of its first finest cell.
    pub fn refined_cell(
        &self,
        g: &crate::refine::Grid,
        id: crate::refine::CellId,
        bs: &[f64],
        samples: &mut BTreeMap<String, Recipe>,
    ) -> Vec<Cell> {
        let (fi, fj) = g.fine_index(id);
        let mut cells =
            self.cell_collisions((id.level, fi, fj), g.phi(id.level, id.i), g.v(id.level, id.j), bs, samples);
        if id.level > 0 {
            let dt = self.refine.as_ref().and_then(|r| r.dt_s);
            cells.iter_mut().for_each(|c| c.dt_s = dt);
        }
        cells
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: &str = r#"{ "name": "CPE 30 um, head-on",
      "aggregate": { "kind": "cpe", "diameter_um": 30 },
      "filling_factors": { "from": 0.35, "to": 0.65, "count": 12 },
      "velocities_m_s": { "from": 0.01, "to": 20, "count": 28, "spacing": "log" },
      "orientations": 3, "impact_parameter": 0.0,
      "material": "silicate",
      "kernel": { "dt_s": 3e-10, "precision": "f64" } }"#;

    #[test]
    fn the_papers_map_is_1008_collisions_of_24_samples() {
        let s = SweepSpec::from_json(PAPER).unwrap();
        let e = s.enumerate().unwrap();
        assert_eq!(e.cells.len(), 12 * 28 * 3);
        assert_eq!(e.samples.len(), 24);
        let v = &e.velocities_m_s;
        assert!((v[0] - 0.01).abs() < 1e-15 && (v[27] - 20.0).abs() < 1e-12);
        // log spacing: constant ratio
        let r = v[1] / v[0];
        assert!(v.windows(2).all(|w| (w[1] / w[0] - r).abs() < 1e-12));
        assert!((e.filling_factors[11] - 0.65).abs() < 1e-12);
    }

    /// Several sample pairs per cell: pair s is built from seeds seed + 2s and
    /// seed + 2s + 1 and meets orientations of its own (index s · orientations + o); pair 0
    /// is the sweep without pairs, collision for collision; the count is refused by name
    /// outside [1, 16], and the grid limit counts the pairs.
    #[test]
    fn sample_pairs_multiply_the_collisions_with_their_own_aggregates() {
        let one = SweepSpec::from_json(PAPER).unwrap().enumerate().unwrap();
        let spec =
            SweepSpec::from_json(&PAPER.replace("\"orientations\": 3,", "\"orientations\": 3, \"sample_pairs\": 2,"))
                .unwrap();
        assert_eq!(spec.sample_pairs, 2);
        let two = spec.enumerate().unwrap();
        assert_eq!(two.cells.len(), 2 * one.cells.len());
        assert_eq!(two.samples.len(), 2 * one.samples.len());
        let cell: Vec<&Cell> = two.cells.iter().filter(|c| c.phi_index == 3 && c.v_index == 7).collect();
        assert_eq!(cell.len(), 6);
        let indices: Vec<usize> = cell.iter().map(|c| c.orientation_index).collect();
        assert_eq!(indices, vec![0, 1, 2, 3, 4, 5]);
        let seeds: std::collections::BTreeSet<u64> = cell.iter().map(|c| c.orientation_seed).collect();
        assert_eq!(seeds.len(), 6, "every collision of the cell has its own orientation");
        let (p0, p1) = (&two.samples[&cell[0].projectile], &two.samples[&cell[3].projectile]);
        assert_eq!((p0.seed, p1.seed), (1, 3));
        assert_eq!(two.samples[&cell[3].target].seed, 4);
        // Pair 0 is the one-pair sweep's cell, field for field.
        let first: Vec<&Cell> = one.cells.iter().filter(|c| c.phi_index == 3 && c.v_index == 7).collect();
        for (a, b) in first.iter().zip(&cell[..3]) {
            assert_eq!(serde_json::to_string(a).unwrap(), serde_json::to_string(b).unwrap());
        }
        // A one-pair spec writes no `sample_pairs` (stored specs stay as they were).
        assert!(!serde_json::to_string(&SweepSpec::from_json(PAPER).unwrap()).unwrap().contains("sample_pairs"));
        for bad in ["0", "17"] {
            let text = PAPER.replace("\"orientations\": 3,", &format!("\"orientations\": 3, \"sample_pairs\": {bad},"));
            let errs = SweepSpec::from_json(&text).unwrap().enumerate().expect_err("refused");
            assert!(errs.iter().any(|e| e.field == "sample_pairs" && e.message.contains("[1, 16]")), "{errs:?}");
        }
        // 12 × 28 × 4 × 16 = 21,504 collisions: over the limit because of the pairs.
        let big = PAPER.replace("\"orientations\": 3,", "\"orientations\": 4, \"sample_pairs\": 16,");
        let errs = SweepSpec::from_json(&big).unwrap().enumerate().expect_err("refused");
        assert!(errs.iter().any(|e| e.field == "(grid)" && e.message.contains("16 sample pairs")), "{errs:?}");
    }

    /// The paper's φ axis runs to 0.68, above what a 30 µm CPE holds by outer radius
    /// (0.6575): refused at submission, naming the first column too dense, instead of 84
    /// collisions failing on the workers. So is a time step the silicate cannot run.
    #[test]
    fn a_cpe_denser_than_its_packing_and_a_too_long_dt_are_refused_at_submission() {
        let dense = PAPER.replace("\"to\": 0.65", "\"to\": 0.68");
        let errs = SweepSpec::from_json(&dense).unwrap().enumerate().unwrap_err();
        assert!(errs.iter().any(|e| e.field == "filling_factors[11]" && e.message.contains("0.6575")), "{errs:?}");
        let small = PAPER.replace("\"diameter_um\": 30", "\"diameter_um\": 8");
        let errs = SweepSpec::from_json(&small).unwrap().enumerate().unwrap_err();
        assert!(errs.iter().any(|e| e.field == "filling_factors[6]" && e.message.contains("0.5113")), "{errs:?}");
        let long = PAPER.replace("\"dt_s\": 3e-10", "\"dt_s\": 5e-10");
        let errs = SweepSpec::from_json(&long).unwrap().enumerate().unwrap_err();
        assert!(errs.iter().any(|e| e.field == "kernel.dt_s" && e.message.contains("3.9167e-10")), "{errs:?}");
        let ok = PAPER.replace("\"dt_s\": 3e-10", "\"dt_s\": 3.9e-10");
        assert!(SweepSpec::from_json(&ok).unwrap().enumerate().is_ok());
        // The paper's axis to 0.68 is in reach by centres φ, not by outer φ.
        let centres =
            dense.replace(r#""orientations": 3,"#, r#""orientations": 3, "filling_factor_definition": "centres","#);
        let e = SweepSpec::from_json(&centres).unwrap().enumerate().unwrap();
        assert!(e.samples.values().all(|r| r.filling_factor_definition == crate::PhiDefinition::Centres));
        // Static compaction relaxes up to φ_core 0.58: by centres the axis ends there, by
        // the outer radius lower, by the rim's (R/(R + r))³ (0.889 at 30 µm).
        let sc = centres.replace(r#""kind": "cpe""#, r#""kind": "sc""#);
        let errs = SweepSpec::from_json(&sc).unwrap().enumerate().unwrap_err();
        let first = |errs: &[FieldError]| errs.iter().find(|e| e.field.starts_with("filling_factors[")).cloned();
        let e = first(&errs).unwrap_or_else(|| panic!("{errs:?}"));
        assert!(e.message.contains("[0.200, 0.580] by centres φ"), "{e:?}");
        let outer = sc.replace(r#" "filling_factor_definition": "centres","#, "");
        let e = first(&SweepSpec::from_json(&outer).unwrap().enumerate().unwrap_err()).unwrap();
        assert!(e.message.contains("[0.178, 0.516] by outer φ"), "{e:?}");
        let within = outer.replace("\"to\": 0.68", "\"to\": 0.5");
        assert!(SweepSpec::from_json(&within).unwrap().enumerate().is_ok());
        // Frames: 4 unless asked, at most 64.
        assert_eq!(SweepSpec::from_json(PAPER).unwrap().frames, 4);
        let many = PAPER.replace("\"orientations\": 3,", "\"orientations\": 3, \"frames\": 65,");
        let errs = SweepSpec::from_json(&many).unwrap().enumerate().unwrap_err();
        assert!(errs.iter().any(|e| e.field == "frames" && e.message.contains("[0, 64]")), "{errs:?}");
    }

    /// An adaptive sweep: the coarse cells at their centres, indexed on the finest grid
    /// (the map's axes); a refined cell's collisions; what it needs refused by name.
    #[test]
    fn an_adaptive_sweep_enumerates_its_coarse_grid_on_the_finest_axes() {
        let spec = r#"{ "name": "adaptive", "aggregate": { "kind": "cpe", "diameter_um": 8 },
          "filling_factors": { "from": 0.2, "to": 0.5, "count": 4 },
          "velocities_m_s": { "from": 0.05, "to": 20, "count": 8, "spacing": "log" },
          "refine": { "levels": 2, "budget": 200 } }"#;
        let s = SweepSpec::from_json(spec).unwrap();
        let e = s.enumerate().unwrap();
        let g = e.refine.unwrap();
        assert_eq!((e.filling_factors.len(), e.velocities_m_s.len(), e.cells.len()), (16, 32, 32));
        assert_eq!(e.samples.len(), 8, "a projectile and a target per coarse φ");
        let c = &e.cells[8 + 3]; // φ cell 1, v cell 3
        assert_eq!((c.level, c.phi_index, c.v_index), (0, 4, 12));
        assert_eq!((c.filling_factor, c.velocity_m_s), (g.phi(0, 1), g.v(0, 3)));
        assert!((c.filling_factor - 0.3125).abs() < 1e-15);
        let mut samples = BTreeMap::new();
        let child = crate::refine::CellId { level: 2, i: 5, j: 13 };
        let cells = s.refined_cell(&g, child, &e.impact_parameters, &mut samples);
        assert_eq!(cells.len(), 1);
        assert_eq!((cells[0].level, cells[0].phi_index, cells[0].v_index), (2, 5, 13));
        assert_eq!(cells[0].filling_factor.to_bits(), e.filling_factors[5].to_bits(), "the finest grid's φ");
        let refuse = |from: &str, to: &str, field: &str| {
            let errs = SweepSpec::from_json(&spec.replace(from, to)).unwrap().enumerate().unwrap_err();
            assert!(errs.iter().any(|e| e.field.starts_with(field)), "{field}: {errs:?}");
        };
        refuse(r#", "spacing": "log""#, "", "velocities_m_s");
        refuse(r#""budget": 200"#, r#""budget": 20"#, "refine.budget");
        refuse(r#""levels": 2"#, r#""levels": 9"#, "refine.levels");
        refuse(r#""budget": 200"#, r#""budget": 200, "dt_s": 1e-9"#, "refine.dt_s");
        // A finer dt for the cells the rounds add, not for the coarse grid.
        let fine_dt =
            SweepSpec::from_json(&spec.replace(r#""budget": 200"#, r#""budget": 200, "dt_s": 1e-10"#)).unwrap();
        let en = fine_dt.enumerate().unwrap();
        assert!(en.cells.iter().all(|c| c.dt_s.is_none()));
        let kids = fine_dt.refined_cell(&g, child, &e.impact_parameters, &mut BTreeMap::new());
        assert_eq!(kids[0].dt_s, Some(1e-10));
        refuse(r#""refine""#, r#""impact_parameter": [0, 0.5], "refine""#, "impact_parameter");
        refuse(r#""to": 0.5"#, r#""to": 0.6"#, "filling_factors[");
    }

    /// Issue 28, 10: a CPE φ that keeps fewer than two monomers is refused at submission
    /// by name (4 µm at φ 0.05 built none; the job died as a lease expiry).
    #[test]
    fn every_value_out_of_range_is_named_at_once() {
        let spec = SweepSpec::from_json(
            &serde_json::json!({"name": "t", "aggregate": {"kind": "cpe", "diameter_um": 10},
                "filling_factors": [0.3, 0.9, 0.4, -1.0],
                "velocities_m_s": [0.5, -2, 1e9, 0, -1, -3, -4, -5, 1.0]})
            .to_string(),
        )
        .unwrap();
        let e = spec.enumerate().unwrap_err();
        let fields: Vec<&str> = e.iter().map(|e| e.field.as_str()).collect();
        for f in
            ["filling_factors[1]", "filling_factors[3]", "velocities_m_s[1]", "velocities_m_s[5]", "velocities_m_s"]
        {
            assert!(fields.contains(&f), "{f} in {fields:?}");
        }
        assert!(!fields.contains(&"velocities_m_s[6]"), "the first five by name, then a count");
        let more = e.iter().find(|e| e.field == "velocities_m_s").unwrap();
        assert!(more.message.contains("and 2 more of its 9 values"), "{more}");
    }

    #[test]
    fn a_file_that_is_not_json_says_json_is_expected() {
        let e = SweepSpec::from_json("name: t\naggregate:\n  kind: cpe\n").unwrap_err();
        assert!(e.message.starts_with("expected a JSON document"), "{e}");
        let e = SweepSpec::from_json("{\"name\": \"t\"").unwrap_err();
        assert!(e.message.starts_with("expected a JSON document"), "cut short: {e}");
        // A JSON document of the wrong shape still names its field.
        let e = SweepSpec::from_json("{\"name\": 3}").unwrap_err();
        assert!(e.field == "name" && !e.message.contains("JSON document"), "{e}");
    }

    #[test]
    fn bam_and_every_kind_need_room_for_two_monomers() {
        let spec = |kind: &str, d: f64, phi: f64| {
            SweepSpec::from_json(
                &serde_json::json!({"name": "t", "aggregate": {"kind": kind, "diameter_um": d},
                    "filling_factors": [phi], "velocities_m_s": [1.0]})
                .to_string(),
            )
            .unwrap()
            .enumerate()
        };
        for kind in ["cpe", "bam", "sc"] {
            let e = spec(kind, 2.0, 0.3).unwrap_err();
            assert!(
                e.iter().any(|e| e.field == "aggregate.diameter_um" && e.message.contains("two monomers")),
                "{kind}: {e:?}"
            );
        }
        // 3 µm: (3 / 1.2)³ = 15.6 monomer volumes; φ 0.1 keeps 1.6, φ 0.2 keeps 3.1.
        let e = spec("bam", 3.0, 0.1).unwrap_err();
        assert!(e[0].field == "filling_factors[0]" && e[0].message.contains("0.128"), "{e:?}");
        assert!(spec("bam", 3.0, 0.2).is_ok());
        assert!(spec("bam", 10.0, 0.1).is_ok());
    }

    #[test]
    fn a_cpe_too_sparse_to_keep_two_monomers_is_refused() {
        let spec = |phis: &str| {
            SweepSpec::from_json(&format!(
                r#"{{ "name": "sparse", "aggregate": {{ "kind": "cpe", "diameter_um": 4 }},
                  "filling_factors": [{phis}], "velocities_m_s": [1] }}"#
            ))
            .unwrap()
            .enumerate()
        };
        let errs = spec("0.3, 0.05").unwrap_err();
        let e = errs.iter().find(|e| e.field == "filling_factors[1]").expect("named");
        assert!(e.message.contains("nothing to collide") && e.message.contains("allowed ["), "{e}");
        let min = crate::limits::cpe_min_filling_factor_by(4.0, Default::default());
        assert!(crate::limits::cpe_monomers(4.0, min, Default::default()) >= 2);
        assert!(crate::limits::cpe_monomers(4.0, min * 0.99, Default::default()) < 2);
        assert!(spec(&format!("{}", min * 1.001)).is_ok());
    }

    /// Issue 28: a name is characters, not bytes (200 Greek letters pass), and no
    /// control character (they made map.svg ill-formed XML).
    #[test]
    fn a_name_is_printable_characters() {
        let named = |n: &str| SweepSpec::from_json(&PAPER.replace("CPE 30 um, head-on", n)).unwrap().enumerate();
        assert!(named(&"φ".repeat(200)).is_ok());
        let errs = named(&"φ".repeat(201)).unwrap_err();
        assert!(errs.iter().any(|e| e.field == "name" && e.message.contains("got 201")), "{errs:?}");
        for bad in [r"map\u0007", r"a\nb", r"x\u001b[31m", r"\u0085"] {
            let errs = named(bad).unwrap_err();
            assert!(
                errs.iter().any(|e| e.field == "name" && e.message.contains("control character")),
                "{bad}: {errs:?}"
            );
        }
    }

    /// Orientations a refinement adds to a mixed cell: indices after the sweep's own, each
    /// with its own seed, the sample pairs' aggregates in turn; the cap refused by name
    /// outside [own, 64 × pairs] and with aligned orientations; the worst case counts
    /// every cell at the cap.
    #[test]
    fn a_refinement_adds_orientations_after_the_sweeps_own() {
        let spec = r#"{ "name": "adaptive", "aggregate": { "kind": "cpe", "diameter_um": 8 },
          "filling_factors": { "from": 0.2, "to": 0.5, "count": 2 },
          "velocities_m_s": { "from": 0.05, "to": 20, "count": 2, "spacing": "log" },
          "orientations": 3, "sample_pairs": 2,
          "refine": { "levels": 2, "max_orientations": 12 } }"#;
        let s = SweepSpec::from_json(spec).unwrap();
        let e = s.enumerate().unwrap();
        let g = e.refine.unwrap();
        assert_eq!(s.max_runs_per_cell(), 12);
        let id = crate::refine::CellId { level: 1, i: 1, j: 2 };
        let mut samples = BTreeMap::new();
        let own = s.refined_cell(&g, id, &e.impact_parameters, &mut samples);
        assert_eq!(own.len(), 6);
        let more = s.more_orientations(&g, id, (6, 12), &e.impact_parameters, &mut samples);
        let indices: Vec<usize> = more.iter().map(|c| c.orientation_index).collect();
        assert_eq!(indices, vec![6, 7, 8, 9, 10, 11]);
        let seeds: std::collections::BTreeSet<u64> = own.iter().chain(&more).map(|c| c.orientation_seed).collect();
        assert_eq!(seeds.len(), 12, "every collision of the cell has its own orientation");
        // The pairs in turn: index 6 is pair 0's aggregates, 7 pair 1's.
        assert_eq!((s.pair_of(6), s.pair_of(7), s.pair_of(5), s.pair_of(2)), (0, 1, 1, 0));
        assert_eq!((&more[0].projectile, &more[1].projectile), (&own[0].projectile, &own[3].projectile));
        assert!(more
            .iter()
            .all(|c| (c.level, c.phi_index, c.v_index) == (own[0].level, own[0].phi_index, own[0].v_index)));
        // From 9 on: only the indices not there yet.
        assert_eq!(s.more_orientations(&g, id, (9, 12), &e.impact_parameters, &mut samples).len(), 3);
        let refuse = |from: &str, to: &str, field: &str, says: &str| {
            let errs = SweepSpec::from_json(&spec.replace(from, to)).unwrap().enumerate().unwrap_err();
            assert!(errs.iter().any(|e| e.field == field && e.message.contains(says)), "{field}: {errs:?}");
        };
        refuse(r#""max_orientations": 12"#, r#""max_orientations": 5"#, "refine.max_orientations", "[6, 128]");
        refuse(r#""max_orientations": 12"#, r#""max_orientations": 129"#, "refine.max_orientations", "[6, 128]");
        refuse(
            r#""orientations": 3, "sample_pairs": 2"#,
            r#""orientation": "aligned""#,
            "refine.max_orientations",
            "random",
        );
        // Without a budget the worst case is every cell of every level at the cap: 4 × 4
        // coarse cells, 3 levels are 1360 cells, 8160 collisions at 6, 32,640 at 24.
        let big = spec
            .replace(r#""count": 2 }"#, r#""count": 4 }"#)
            .replace(r#""count": 2, "spacing""#, r#""count": 4, "spacing""#)
            .replace(r#""levels": 2"#, r#""levels": 3"#);
        assert!(SweepSpec::from_json(&big.replace(r#", "max_orientations": 12"#, "")).unwrap().enumerate().is_ok());
        let errs = SweepSpec::from_json(&big.replace("12 }", "24 }")).unwrap().enumerate().unwrap_err();
        assert!(errs.iter().any(|e| e.field == "(grid)"), "{errs:?}");
        let capped = big.replace("12 }", r#"24, "budget": 10000 }"#);
        assert!(SweepSpec::from_json(&capped).unwrap().enumerate().is_ok(), "a budget bounds it");
    }

    #[test]
    fn errors_name_the_field_and_the_range() {
        let bad = PAPER.replace("\"count\": 12", "\"count\": 0").replace("0.01", "-0.01");
        let errs = SweepSpec::from_json(&bad).unwrap().enumerate().unwrap_err();
        let text: Vec<String> = errs.iter().map(|e| e.to_string()).collect();
        assert!(text.iter().any(|t| t.starts_with("filling_factors.count") && t.contains("[1, 200]")), "{text:?}");
        assert!(text.iter().any(|t| t.starts_with("velocities_m_s") && t.contains("from, to > 0")), "{text:?}");
        let shape = SweepSpec::from_json(&PAPER.replace("\"orientations\": 3", "\"orientations\": \"three\""));
        assert_eq!(shape.unwrap_err().field, "orientations");
        let unknown = SweepSpec::from_json(&PAPER.replace("\"material\"", "\"materiel\""));
        assert!(unknown.unwrap_err().message.contains("materiel"));
        let big = PAPER.replace("\"count\": 28", "\"count\": 200").replace("\"count\": 12", "\"count\": 40");
        let errs = SweepSpec::from_json(&big).unwrap().enumerate().unwrap_err();
        assert!(errs.iter().any(|e| e.field == "(grid)" && e.message.contains("24000")), "{errs:?}");
        // The paper's grid reaches φ 0.65, beyond what static compaction can relax.
        let sc = PAPER.replace("\"cpe\"", "\"sc\"");
        let errs = SweepSpec::from_json(&sc).unwrap().enumerate().unwrap_err();
        assert!(
            errs.iter().any(|e| e.field.starts_with("filling_factors[") && e.message.contains("0.516")),
            "{errs:?}"
        );
        let sc_ok = sc.replace("\"to\": 0.65", "\"to\": 0.5");
        assert!(SweepSpec::from_json(&sc_ok).unwrap().enumerate().is_ok());
        let bad = PAPER.replace("\"cpe\"", "\"rbd\"");
        let e = SweepSpec::from_json(&bad).unwrap_err();
        assert!(e.field == "aggregate.kind" && e.message.contains("must be cpe, bam or sc"), "{e}");
        let e =
            SweepSpec::from_json(&PAPER.replace("\"orientations\": 3", "\"orientation\": \"sideways\"")).unwrap_err();
        assert!(e.field == "orientation" && e.message.contains("aligned or random"), "{e}");
    }

    #[test]
    fn equal_recipes_have_equal_keys() {
        let e = SweepSpec::from_json(PAPER).unwrap().enumerate().unwrap();
        let c = &e.cells[5];
        assert_eq!(e.samples[&c.projectile].seed, 1);
        assert_eq!(e.samples[&c.target].seed, 2);
        let again = SweepSpec::from_json(PAPER).unwrap().enumerate().unwrap();
        assert_eq!(again.cells[5].projectile, c.projectile);
    }
}
