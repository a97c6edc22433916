//! The sweep spec (ARCHITECTURE.md, "The sweep runner"), its validation and the jobs it
//! enumerates. Every error names the field (JSON path) and the allowed range.

use crate::vocab::{Method, Migration, Orientation};
use crate::Recipe;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

mod validate;

/// Limits on what one sweep may ask for.
pub const MAX_CELLS: usize = 20_000;
pub const MAX_AXIS: usize = 200;
pub const MAX_ORIENTATIONS: u32 = 64;
/// Most sample pairs (`sample_pairs`) per cell.
pub const MAX_SAMPLE_PAIRS: u32 = 16;
/// Most size pairs (projectile × target diameters) per sweep.
pub const MAX_SIZE_PAIRS: usize = 64;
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

/// The default maximum time of a collision of two bodies whose outer radii add up to
/// `radii_sum_m`: 4 (R1 + R2)/v + 2 µs, time to cross twice over and ring. The one
/// formula: the kernel's `Prepared::default_max_time_s` (from the bodies' measured
/// radii) and the estimates below (from their diameters) both call it.
pub fn default_max_time_of_radii_s(radii_sum_m: f64, velocity_m_s: f64) -> f64 {
    4.0 * radii_sum_m / velocity_m_s + 2e-6
}

/// The default maximum time estimated from the outer diameter of two equal aggregates.
pub fn default_max_time_s(diameter_um: f64, velocity_m_s: f64) -> f64 {
    default_max_time_of_radii_s(diameter_um * 1e-6, velocity_m_s)
}

/// The same for a pair of unequal diameters: 4 (R1 + R2)/v + 2 µs with R = D/2.
pub fn default_max_time_s_of_pair((d1_um, d2_um): (f64, f64), velocity_m_s: f64) -> f64 {
    default_max_time_s(0.5 * (d1_um + d2_um), velocity_m_s)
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
    /// The monomers' material: a built-in's name (`silicate`, the default; `ice`;
    /// `ice_gundlach2015`) or a full material object as in scenes. Every limit derives
    /// from it (monomer radius, lattice, φ ranges, step limit and default step, cost).
    #[serde(default = "crate::provenance::Material::silicate", with = "crate::provenance::name_or_object")]
    #[schema(value_type = Object)]
    pub material: crate::provenance::Material,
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
    /// Stability probes (`wire::probe`, issue 38): once the sweep's collisions are done,
    /// each collision of a boundary cell runs once more at `dt_factor` × its step, and a
    /// probe that decides differently marks its cell marginal. On by default
    /// (`{"dt_factor": 0.8}`); `false` opts out.
    #[serde(
        default = "crate::probe::setting::default",
        with = "crate::probe::setting",
        skip_serializing_if = "crate::probe::setting::is_default"
    )]
    #[schema(value_type = Option<crate::probe::Probe>)]
    pub stability_probe: Option<crate::probe::Probe>,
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
fn is_zero(v: &usize) -> bool {
    *v == 0
}
fn one_u64() -> u64 {
    1
}
fn random() -> Orientation {
    Orientation::Random
}
fn zero_axis() -> Axis {
    Axis::Value(0.0)
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AggregateSpec {
    /// `cpe`, `bam` or `sc` (static compaction: minutes to hours per aggregate).
    pub kind: Method,
    /// The outer diameter (µm): a number, or an axis of sizes (a list or a range; issue
    /// 30). Each size is a size pair with itself, or with each of the target's sizes.
    pub diameter_um: Axis,
    /// BAM: `shortest`, `random` or `center`.
    #[serde(default)]
    pub migration: Option<Migration>,
    /// The target where it differs from the projectile (unequal pairs, issue 30): its
    /// own kind, diameter or BAM migration, at the same φ and seeds. Absent: the target
    /// is made as the projectile is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<TargetSpec>,
}

/// What differs about the target (each field absent: the projectile's).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<Method>,
    /// A number or an axis: with it, the sweep's size pairs are every projectile
    /// diameter with every target diameter.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diameter_um: Option<Axis>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub migration: Option<Migration>,
}

/// One body of a collision as the sweep makes it: its generator, diameter and migration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Body {
    pub kind: Method,
    pub diameter_um: f64,
    pub migration: Option<Migration>,
}

impl AggregateSpec {
    /// The size pairs (projectile, target diameter, µm) the sweep runs, in order (the
    /// `size_index` of its cells): every projectile diameter with itself, or where the
    /// target has diameters of its own, every projectile diameter with every one of them
    /// (projectile-major). An axis that does not give values is an error naming it.
    pub fn size_pairs(&self) -> Result<Vec<(f64, f64)>, FieldError> {
        let p = self.diameter_um.values("aggregate.diameter_um")?;
        match self.target.as_ref().and_then(|t| t.diameter_um.as_ref()) {
            None => Ok(p.iter().map(|d| (*d, *d)).collect()),
            Some(ax) => {
                let t = ax.values("aggregate.target.diameter_um")?;
                Ok(p.iter().flat_map(|a| t.iter().map(move |b| (*a, *b))).collect())
            }
        }
    }

    /// The projectile and the target of a size pair.
    pub fn bodies(&self, (dp, dt): (f64, f64)) -> (Body, Body) {
        let t = self.target.clone().unwrap_or_default();
        let kind = t.kind.unwrap_or(self.kind);
        let target = Body {
            kind,
            diameter_um: dt,
            // A BAM projectile's migration carries over to a BAM target only.
            migration: t.migration.or(self.migration.filter(|_| kind == Method::Bam)),
        };
        (Body { kind: self.kind, diameter_um: dp, migration: self.migration }, target)
    }

    /// The first size pair's diameters (NaN where the axes give none).
    pub fn diameters_um(&self) -> (f64, f64) {
        self.size_pairs().ok().and_then(|p| p.first().copied()).unwrap_or((f64::NAN, f64::NAN))
    }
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
    /// A range's spacing (`linear` when absent; a list or a value has none: `linear`).
    pub fn spacing(&self) -> Result<crate::Spacing, crate::vocab::UnknownName> {
        match self {
            Axis::Range { spacing: Some(s), .. } => s.parse(),
            _ => Ok(crate::Spacing::Linear),
        }
    }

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
            Axis::Range { from, to, count, .. } => {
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
                let spacing = self.spacing().map_err(|e| FieldError {
                    field: format!("{field}.spacing"),
                    message: format!("must be linear or log, got {:?}", e.got),
                })?;
                match spacing {
                    crate::Spacing::Linear => {
                        (0..n).map(|k| if k == n - 1 && n > 1 { *to } else { from + (to - from) * t(k) }).collect()
                    }
                    crate::Spacing::Log => {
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
    /// The size pair (`Enumerated::size_pairs`; 0 for a sweep of one size).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub size_index: usize,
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

impl Enumerated {
    /// What looks like a unit slip in a valid sweep: accepted, and said in the answer and
    /// on the CLI, never refused (issue 43). Every velocity at or above 100 m/s, where
    /// silicate aggregates of 6–30 µm fragment from 2–15 m/s (docs/collisions.md, "What
    /// size does"), reads as cm/s typed as m/s.
    pub fn warnings(&self) -> Vec<FieldError> {
        let mut out = Vec::new();
        let lowest = self.velocities_m_s.iter().copied().fold(f64::INFINITY, f64::min);
        if lowest.is_finite() && lowest >= 100.0 {
            out.push(FieldError {
                field: "velocities_m_s".into(),
                message: format!(
                    "every velocity is ≥ 100 m/s (the lowest {lowest} m/s), where silicate aggregates fragment \
                     from a few m/s (ice ones from tens): did you mean cm/s? The axis is in m/s ({lowest} cm/s is {} m/s)",
                    lowest / 100.0
                ),
            });
        }
        out
    }
}

/// What a valid sweep asks for: distinct samples (by key) and collision cells.
#[derive(Clone, Debug)]
pub struct Enumerated {
    /// The (projectile, target) diameters (µm) of each `size_index`.
    pub size_pairs: Vec<(f64, f64)>,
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
        let validate::Checked { sizes, phis, vels, bs, grid, n_cells } = self.validate()?;
        let mut samples = BTreeMap::new();
        let mut cells = Vec::with_capacity(n_cells);
        match &grid {
            Some(g) => {
                // Each size pair has its own refinement tree over the same grid.
                for size in sizes.iter().copied().enumerate() {
                    for id in g.coarse() {
                        cells.extend(self.refined_cell(g, size, id, &bs, &mut samples));
                    }
                }
            }
            None => {
                for (k, &pair) in sizes.iter().enumerate() {
                    for (i, &phi) in phis.iter().enumerate() {
                        for (j, &v) in vels.iter().enumerate() {
                            cells.extend(self.cell_collisions((k, pair), (0, i, j), phi, v, &bs, &mut samples));
                        }
                    }
                }
            }
        }
        Ok(Enumerated {
            size_pairs: sizes,
            filling_factors: phis,
            velocities_m_s: vels,
            impact_parameters: bs,
            samples,
            cells,
            refine: grid,
        })
    }

    /// The spec with every default resolved (issue 43, `GET /api/v1/sweeps/{id}/spec`,
    /// `status ID`): each field as the sweep runs it, the ones left out included, the axes
    /// as the values they give, and for what is chosen per collision (the maximum time
    /// and the first time step, by velocity and size) the rule and the range it takes
    /// over this sweep's cells.
    pub fn resolved(&self, en: &Enumerated) -> serde_json::Value {
        use serde_json::json;
        let mut out = serde_json::to_value(self).expect("a spec serialises");
        let o = out.as_object_mut().expect("a spec is an object");
        o.insert("sample_pairs".into(), json!(self.sample_pairs));
        o.insert(
            "max_steps_per_collision".into(),
            json!(self.max_steps_per_collision.unwrap_or(DEFAULT_MAX_STEPS_PER_COLLISION)),
        );
        o.insert("extend_undecided".into(), json!(self.extend_undecided.unwrap_or(1.0)));
        o.insert("refine".into(), serde_json::to_value(&self.refine).expect("refine serialises"));
        o.insert("filling_factor_definition".into(), json!(self.filling_factor_definition));
        o.insert(
            "stability_probe".into(),
            self.stability_probe.map_or(json!(false), |p| serde_json::to_value(p).expect("a probe serialises")),
        );
        // What each collision takes from its velocity and sizes, over this sweep's cells.
        let pairs = &en.size_pairs;
        let runs: Vec<(f64, f64)> = pairs
            .iter()
            .flat_map(|p| en.velocities_m_s.iter().map(move |v| (*v, self.max_time_s_of(*p, *v))))
            .collect();
        let times: Vec<f64> = runs.iter().map(|r| r.1).collect();
        let range = |x: &[f64]| {
            json!([
                x.iter().copied().fold(f64::INFINITY, f64::min),
                x.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            ])
        };
        o.insert(
            "max_time_s".into(),
            match self.max_time_s {
                Some(t) => json!(t),
                None => json!({"rule": "4 (R1 + R2) / v + 2 µs per collision (R: the outer radii)", "range_s": range(&times)}),
            },
        );
        let plan = crate::accuracy::StepPlan::of(&self.kernel, self.max_steps_per_collision, &self.material);
        let firsts: Vec<f64> = runs.iter().map(|(v, t)| plan.first(*v, *t)).collect();
        let mut kernel = serde_json::to_value(&self.kernel).expect("kernel settings serialise");
        kernel["dt_s"] = match self.kernel.dt_s {
            Some(dt) => json!(dt),
            None => json!({
                "rule": "the largest step the error model predicts to meet energy_tolerance at the collision's \
                         speed, at most max_dt_s; a collision that misses the tolerance runs again at a smaller one",
                "max_dt_s": plan.max_dt_s,
                "first_range_s": range(&firsts),
            }),
        };
        o.insert("kernel".into(), kernel);
        o.insert(
            "axes".into(),
            json!({
                "filling_factors": en.filling_factors,
                "velocities_m_s": en.velocities_m_s,
                "impact_parameters": en.impact_parameters,
                "size_pairs_um": en.size_pairs,
                "collisions": en.cells.len(),
                "aggregates": en.samples.len(),
            }),
        );
        out
    }

    /// The material's grain: what its limits are computed from.
    pub fn grain(&self) -> crate::limits::Grain {
        crate::limits::Grain::of(&self.material)
    }

    /// A collision's maximum time (s): the sweep's `max_time_s`, else the default for its
    /// size pair and velocity (as the kernel estimates it, before the bodies are measured).
    pub fn max_time_s_of(&self, pair: (f64, f64), velocity_m_s: f64) -> f64 {
        self.max_time_s.unwrap_or_else(|| default_max_time_s_of_pair(pair, velocity_m_s))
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
        size: (usize, (f64, f64)),
        id: crate::refine::CellId,
        (have, want): (usize, usize),
        bs: &[f64],
        samples: &mut BTreeMap<String, Recipe>,
    ) -> Vec<Cell> {
        // The cell's own collisions give the template (indices, aggregates, step).
        let own = self.refined_cell(g, size, id, bs, samples);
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
        (size_index, pair): (usize, (f64, f64)),
        (level, phi_index, v_index): (u32, usize, usize),
        phi: f64,
        v: f64,
        bs: &[f64],
        samples: &mut BTreeMap<String, Recipe>,
    ) -> Vec<Cell> {
        let recipe = |body: Body, seed: u64| Recipe {
            method: body.kind,
            diameter_um: body.diameter_um,
            filling_factor: Some(phi),
            seed,
            migration: body.migration.unwrap_or_default(),
            migration_probabilities: None,
            filling_factor_definition: self.filling_factor_definition,
            material: self.material.clone(),
        };
        let (projectile, target) = self.aggregate.bodies(pair);
        let (orientations, pairs) = (self.orientations as usize, self.sample_pairs.max(1) as u64);
        let mut out = Vec::with_capacity(bs.len() * orientations * pairs as usize);
        for s in 0..pairs {
            let (p, t) = (recipe(projectile, self.seed + 2 * s), recipe(target, self.seed + 2 * s + 1));
            let (pk, tk) = (p.key(), t.key());
            samples.insert(pk.clone(), p);
            samples.insert(tk.clone(), t);
            for (l, &b) in bs.iter().enumerate() {
                for o in 0..orientations {
                    // Pair 0 is the sweep without pairs; pair s's orientations follow.
                    let index = s as usize * orientations + o;
                    out.push(Cell {
                        size_index,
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

    /// The collisions of an adaptive sweep's cell `id` (at its centre) of the size pair
    /// `size` (its `size_index` and diameters, `Enumerated::size_pairs`), adding their
    /// samples; its indices are those of its first finest cell.
    pub fn refined_cell(
        &self,
        g: &crate::refine::Grid,
        size: (usize, (f64, f64)),
        id: crate::refine::CellId,
        bs: &[f64],
        samples: &mut BTreeMap<String, Recipe>,
    ) -> Vec<Cell> {
        let (fi, fj) = g.fine_index(id);
        let mut cells =
            self.cell_collisions(size, (id.level, fi, fj), g.phi(id.level, id.i), g.v(id.level, id.j), bs, samples);
        if id.level > 0 {
            let dt = self.refine.as_ref().and_then(|r| r.dt_s);
            cells.iter_mut().for_each(|c| c.dt_s = dt);
        }
        cells
    }
}

#[cfg(test)]
mod tests;

/// A sweep's grid as the coordinator stores it beside the spec (`sweeps.grid`) and reads
/// it back for its maps, CSVs and refinement: the axes of its cells, typed. The fields
/// added over the builds default to what the grids stored before them meant.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StoredGrid {
    pub filling_factors: Vec<f64>,
    /// The (projectile, target) diameters (µm) of each size index; empty in grids
    /// stored before size axes (their one pair is the aggregate's).
    #[serde(default)]
    pub size_pairs: Vec<(f64, f64)>,
    pub velocities_m_s: Vec<f64>,
    pub impact_parameters: Vec<f64>,
    /// Collisions per (φ, v, b): each sample pair's orientations, pair after pair.
    pub orientations: u32,
    #[serde(default)]
    pub filling_factor_definition: crate::PhiDefinition,
    /// An adaptive sweep's refinement grid and budget.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<StoredRefine>,
    /// The name of the sweep's material (figure titles say it; grids stored before
    /// materials travelled are silicate's).
    #[serde(default = "crate::provenance::Material::silicate_name")]
    pub material: String,
}

/// An adaptive sweep's stored refinement: the grid of its cells and its budget.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredRefine {
    pub grid: crate::refine::Grid,
    #[serde(default)]
    pub budget: Option<u64>,
}

impl StoredGrid {
    /// The grid a valid sweep stores (`en` is `spec.enumerate()`).
    pub fn of(spec: &SweepSpec, en: &Enumerated) -> StoredGrid {
        StoredGrid {
            filling_factors: en.filling_factors.clone(),
            size_pairs: en.size_pairs.clone(),
            velocities_m_s: en.velocities_m_s.clone(),
            impact_parameters: en.impact_parameters.clone(),
            orientations: spec.collisions_per_point() as u32,
            filling_factor_definition: spec.filling_factor_definition,
            refine: en
                .refine
                .as_ref()
                .zip(spec.refine.as_ref())
                .map(|(g, r)| StoredRefine { grid: *g, budget: r.budget }),
            material: spec.material.name.clone(),
        }
    }

    /// The refinement levels (0: a fixed grid).
    pub fn levels(&self) -> u32 {
        self.refine.as_ref().map_or(0, |r| r.grid.levels)
    }
}
