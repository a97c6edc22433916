//! A sweep as a collision model for coagulation codes (DustPy, mcdust and the like):
//! outcome probabilities per (φ, v, b) cell with their 95 % Wilson intervals, γ, γ₂ and
//! restitution moments, the regime boundaries per φ with their brackets, and what made
//! them (material, the aggregates' recipes, the code and kernel settings). Served at
//! `GET /api/v1/sweeps/{id}/model.json`, written by `bouncemap export-model`; the format
//! is documented in docs/model.md and versioned (`MODEL_VERSION`).

use crate::map::{Boundary, CellMoments, Map, Moments, Share};
use crate::vocab::{Outcome, Units};
use crate::Recipe;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The `format` field of every model file.
pub const MODEL_FORMAT: &str = "bouncemap-collision-model";
/// This build writes and reads version 3 (version 2: outcomes over the decided
/// orientations only, with the undecided and inaccurate ones, the largest energy error
/// and the time steps per cell beside them; version 3: a unit system (`units`, SI or
/// cgs) with unit-free names for the quantities it scales (`velocities`, `velocity`),
/// the bodies' masses, the mass transfer and the fragment mass distribution per cell).
pub const MODEL_VERSION: u32 = 3;

/// The fragment mass grid of `FragmentDistribution`: a fragment's mass over the
/// collision's total mass, 10⁻⁶ to 1 in half decades.
pub fn fragment_mass_grid() -> Vec<f64> {
    (0..=12).map(|k| 10f64.powf(-6.0 + 0.5 * k as f64)).collect()
}

/// The units of a model's quantities: SI as recorded, or cgs on request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ModelUnits {
    pub system: Units,
    /// The unit of `velocities`, `velocity` and the thresholds' v: `m/s` or `cm/s`.
    pub velocity: String,
    /// The unit of every mass: `kg` or `g`.
    pub mass: String,
    /// Times (`dt_s`) are in seconds in both; `material` and `provenance` are the runs'
    /// own records, in SI always.
    pub time: String,
}

impl ModelUnits {
    pub fn of(system: Units) -> ModelUnits {
        let (velocity, mass) = match system {
            Units::Si => ("m/s", "kg"),
            Units::Cgs => ("cm/s", "g"),
        };
        ModelUnits { system, velocity: velocity.into(), mass: mass.into(), time: "s".into() }
    }
    /// The factors from SI to this system: (velocity, mass).
    fn from_si(system: Units) -> (f64, f64) {
        match system {
            Units::Si => (1.0, 1.0),
            Units::Cgs => (100.0, 1000.0),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CollisionModel {
    /// `bouncemap-collision-model`.
    pub format: String,
    pub version: u32,
    pub sweep_id: i64,
    pub name: String,
    /// What φ means (`wire::PhiDefinition`): `outer`, N r³ / R³ with R the outer radius
    /// (the farthest monomer's centre plus r); `centres` (without the r); `gyration`
    /// (R = √(5/3) R_g). docs/aggregates.md.
    pub filling_factor_definition: String,
    pub filling_factors: Vec<f64>,
    /// The impact velocities, in `units.velocity`.
    pub velocities: Vec<f64>,
    pub impact_parameters: Vec<f64>,
    /// The (projectile, target) diameters (µm, in both unit systems) of each
    /// `size_index`: the sweep's size pairs (issue 30); one pair for a sweep of one size.
    #[serde(default)]
    pub size_pairs_um: Vec<[f64; 2]>,
    /// The unit system of velocities and masses (SI unless exported `--units cgs`).
    pub units: ModelUnits,
    /// Collisions per (φ, v, b): orientations (seeded random rotations, or one aligned)
    /// times the sweep's sample pairs.
    pub orientations: u32,
    /// One per (φ, v, b), in (φ, v, b) order.
    pub cells: Vec<ModelCell>,
    /// Where the leading outcome changes along v, per (φ, b) (`map::Boundary`).
    pub thresholds: Vec<Boundary>,
    /// Each boundary as a power law in the diameter per φ, fitted over three or more
    /// equal-size pairs (`wire::prescription`), with its uncertainty and the sizes it
    /// holds for; empty otherwise. For use beyond the sizes run only where asked.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub prescriptions: Vec<crate::prescription::Prescription>,
    /// The aggregates of each φ (projectile and target), one entry per sample pair.
    pub samples: Vec<ModelSample>,
    /// The sweep's kernel settings, every default resolved: the energy tolerance its
    /// cells' outcomes meet (a cell that could not is `inaccurate`, not in the
    /// probabilities), the fixed step or none (the step plan: each cell at the largest
    /// step the error model predicts for its speed, re-run smaller while it misses;
    /// docs/accuracy.md), the precision and backend. Absent from models of older builds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kernel: Option<crate::KernelSettings>,
    /// The material as the collisions ran it (from their provenance).
    #[schema(value_type = Object)]
    pub material: serde_json::Value,
    /// Each distinct (code version, commit, backend, precision, dt) among the results.
    #[schema(value_type = Vec<Object>)]
    pub provenance: Vec<serde_json::Value>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ModelCell {
    /// Into `size_pairs_um`.
    #[serde(default)]
    pub size_index: usize,
    pub phi_index: usize,
    pub v_index: usize,
    pub b_index: usize,
    pub filling_factor: f64,
    /// In `units.velocity`.
    pub velocity: f64,
    pub impact_parameter: f64,
    /// Decided orientations (sticking, bouncing or fragmentation): the probabilities'
    /// denominator.
    pub n: usize,
    /// Finished orientations that are `undecided` (cut off by the time limit) or
    /// `inaccurate` (the energy error missed the tolerance): in no probability.
    pub undecided: usize,
    pub inaccurate: usize,
    /// Orientations of the cell in all (n + undecided + inaccurate when finished).
    pub of: usize,
    /// Each decided outcome with its count, probability and 95 % Wilson interval (an
    /// outcome not seen has count 0); empty while no orientation is decided.
    pub probabilities: BTreeMap<Outcome, Share>,
    /// Each body's fate (`wire::fate`, docs/collisions.md) with its count, probability and
    /// 95 % Wilson interval over the decided orientations that record one (`fate_n`;
    /// a class not seen has count 0); empty where none does (results of earlier
    /// workers). The paper's γ rule (`probabilities`) calls a projectile that bounces
    /// off a larger target sticking; these do not.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub fates: BTreeMap<crate::Fate, Share>,
    #[serde(default)]
    pub fate_n: usize,
    /// Moments of γ, γ₂, the restitution, the mass transfer, the accretion efficiency
    /// and the remnant's compaction Δφ.
    pub moments: CellMoments,
    /// The largest energy-ledger error among the finished orientations, and the
    /// smallest and largest time step they ran at.
    pub max_energy_error_rel: Option<f64>,
    pub dt_s: Option<[f64; 2]>,
    /// The bodies' masses over the finished orientations, in `units.mass` (results of
    /// workers that record them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub masses: Option<BodyMasses>,
    /// Where the mass goes: the fragment mass distribution over the finished
    /// orientations (the mass transfer is in `moments`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fragments: Option<FragmentDistribution>,
    /// Stability probes (`wire::probe`): how many of `of` are probes, and whether one
    /// decided otherwise than its original (the cell is then marginal: its
    /// probabilities are a close call under a perturbation below the tolerance).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub probes: usize,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub marginal: bool,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// The projectile's and the target's mass: mean and spread over a cell's orientations
/// (sample pairs and random orientations differ in their monomer counts).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct BodyMasses {
    pub projectile: Moments,
    pub target: Moments,
}

/// The fragment masses of a cell's finished collisions (issue 30).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct FragmentDistribution {
    /// The grid (`fragment_mass_grid`): a fragment's mass over its collision's total.
    pub mass_over_total: Vec<f64>,
    /// At each grid point x, the share of the collision's mass in fragments of at most
    /// x × its total mass (the cumulative mass fraction; 1 at x = 1): its mean and
    /// spread over the collisions.
    pub cumulative_mass_fraction: Vec<Moments>,
    /// The largest remnant's mass (in `units.mass`) and the number of fragments.
    pub largest_mass: Moments,
    pub count: Moments,
}

impl FragmentDistribution {
    /// The distribution over collisions, each given as its fragments' (mass, how many)
    /// runs (`CollisionResult::fragment_masses_kg`); None for none.
    pub fn of(collisions: &[&[(f64, u64)]]) -> Option<FragmentDistribution> {
        let collisions: Vec<&[(f64, u64)]> = collisions.iter().copied().filter(|f| !f.is_empty()).collect();
        if collisions.is_empty() {
            return None;
        }
        let grid = fragment_mass_grid();
        let cumulative = grid
            .iter()
            .map(|x| {
                let shares: Vec<f64> = collisions
                    .iter()
                    .map(|f| {
                        let total: f64 = f.iter().map(|(m, k)| m * *k as f64).sum();
                        // A relative slack: the grid's 1 must hold the largest piece.
                        let below: f64 = f
                            .iter()
                            .filter(|(m, _)| *m <= x * total * (1.0 + 1e-12))
                            .fold(0.0, |s, (m, k)| s + m * *k as f64);
                        below / total
                    })
                    .collect();
                Moments::of(&shares).expect("one collision at least")
            })
            .collect();
        let largest: Vec<f64> = collisions.iter().map(|f| f.iter().map(|(m, _)| *m).fold(0.0, f64::max)).collect();
        let count: Vec<f64> = collisions.iter().map(|f| f.iter().map(|(_, k)| *k as f64).sum()).collect();
        Some(FragmentDistribution {
            mass_over_total: grid,
            cumulative_mass_fraction: cumulative,
            largest_mass: Moments::of(&largest)?,
            count: Moments::of(&count)?,
        })
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ModelSample {
    pub phi_index: usize,
    /// The sample pair (`sample_pairs` of the sweep; 0 when it has one).
    #[serde(default)]
    pub pair: usize,
    pub projectile: Recipe,
    pub target: Recipe,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelError {
    #[error("not a collision model: format {0:?}, expected {MODEL_FORMAT:?}")]
    Format(String),
    #[error("collision model version {0}; this build reads version {MODEL_VERSION}")]
    Version(u32),
    #[error("collision model: {0}")]
    Json(String),
}

impl CollisionModel {
    /// The model of a sweep's map, in SI; `fragments` holds the finished collisions'
    /// fragment masses by job id (`CollisionResult::fragment_masses_kg`).
    pub fn new(
        map: &Map,
        name: &str,
        samples: Vec<ModelSample>,
        material: serde_json::Value,
        provenance: Vec<serde_json::Value>,
        fragments: &BTreeMap<i64, Vec<(f64, u64)>>,
    ) -> CollisionModel {
        let all = Outcome::DECIDED;
        // Each average's finished collisions, by the job ids the map grouped into it.
        let by_id: BTreeMap<i64, &crate::map::MapCell> = map.cells.iter().map(|c| (c.job_id, c)).collect();
        let cells = map
            .average
            .iter()
            .map(|a| (a, a.outcomes.values().map(|s| s.count).sum::<usize>()))
            .map(|(a, decided)| {
                let done: Vec<&crate::map::MapCell> = a
                    .job_ids
                    .iter()
                    .filter_map(|id| by_id.get(id).copied())
                    .filter(|c| c.state == crate::JobState::Succeeded)
                    .collect();
                (a, decided, done)
            })
            .map(|(a, decided, done)| ModelCell {
                size_index: a.size_index,
                phi_index: a.phi_index,
                v_index: a.v_index,
                b_index: a.b_index,
                filling_factor: map.filling_factors.get(a.phi_index).copied().unwrap_or(f64::NAN),
                velocity: map.velocities_m_s.get(a.v_index).copied().unwrap_or(f64::NAN),
                impact_parameter: map.impact_parameters.get(a.b_index).copied().unwrap_or(f64::NAN),
                n: decided,
                undecided: a.undecided,
                inaccurate: a.inaccurate,
                of: a.of,
                probabilities: if decided == 0 {
                    BTreeMap::new()
                } else {
                    all.iter().map(|o| (*o, a.outcomes.get(o).copied().unwrap_or(Share::wilson(0, decided)))).collect()
                },
                fate_n: a.fates.values().map(|s| s.count).sum(),
                probes: a.probes,
                marginal: a.marginal,
                fates: {
                    let n: usize = a.fates.values().map(|s| s.count).sum();
                    if n == 0 {
                        BTreeMap::new()
                    } else {
                        crate::Fate::ALL
                            .iter()
                            .map(|f| (*f, a.fates.get(f).copied().unwrap_or(Share::wilson(0, n))))
                            .collect()
                    }
                },
                moments: a.moments.clone(),
                max_energy_error_rel: a.max_energy_error_rel,
                dt_s: a.dt_s,
                masses: {
                    let of = |f: fn(&crate::map::CellMasses) -> Option<f64>| {
                        Moments::of(&done.iter().filter_map(|c| f(&c.masses)).collect::<Vec<f64>>())
                    };
                    of(|m| m.projectile_kg)
                        .zip(of(|m| m.target_kg))
                        .map(|(projectile, target)| BodyMasses { projectile, target })
                },
                fragments: FragmentDistribution::of(
                    &done.iter().filter_map(|c| fragments.get(&c.job_id)).map(Vec::as_slice).collect::<Vec<_>>(),
                ),
            })
            .collect();
        CollisionModel {
            format: MODEL_FORMAT.into(),
            version: MODEL_VERSION,
            sweep_id: map.sweep_id,
            name: name.into(),
            filling_factor_definition: map.filling_factor_definition.name().into(),
            filling_factors: map.filling_factors.clone(),
            velocities: map.velocities_m_s.clone(),
            impact_parameters: map.impact_parameters.clone(),
            size_pairs_um: if map.size_pairs.is_empty() {
                // A map of one size made without its pairs: its samples say which.
                samples.first().map(|s| vec![[s.projectile.diameter_um, s.target.diameter_um]]).unwrap_or_default()
            } else {
                map.size_pairs.clone()
            },
            units: ModelUnits::of(Units::Si),
            orientations: map.orientations,
            cells,
            prescriptions: crate::prescription::fit(&map.boundaries, &map.size_pairs),
            thresholds: map.boundaries.clone(),
            samples,
            kernel: None,
            material,
            provenance,
        }
    }

    /// The same model in another unit system (velocities and masses scaled; φ, the
    /// probabilities, γ, γ₂, the mass transfer and times unchanged).
    pub fn in_units(mut self, system: Units) -> CollisionModel {
        let (v_was, m_was) = ModelUnits::from_si(self.units.system);
        let (v_now, m_now) = ModelUnits::from_si(system);
        let (fv, fm) = (v_now / v_was, m_now / m_was);
        let scale = |m: &mut Moments, f: f64| {
            m.mean *= f;
            m.sd *= f;
        };
        self.velocities.iter_mut().for_each(|v| *v *= fv);
        for c in &mut self.cells {
            c.velocity *= fv;
            if let Some(b) = &mut c.masses {
                scale(&mut b.projectile, fm);
                scale(&mut b.target, fm);
            }
            if let Some(f) = &mut c.fragments {
                scale(&mut f.largest_mass, fm);
            }
        }
        for b in &mut self.thresholds {
            b.v_low *= fv;
            b.v_high *= fv;
            b.v_star *= fv;
        }
        for p in &mut self.prescriptions {
            p.v_at_1um *= fv;
            p.v_star.iter_mut().for_each(|v| *v *= fv);
        }
        self.units = ModelUnits::of(system);
        self
    }

    /// Read a model file, checking its format and version.
    pub fn from_json(text: &str) -> Result<CollisionModel, ModelError> {
        let head: serde_json::Value = serde_json::from_str(text).map_err(|e| ModelError::Json(e.to_string()))?;
        let format = head["format"].as_str().unwrap_or("").to_string();
        if format != MODEL_FORMAT {
            return Err(ModelError::Format(format));
        }
        match head["version"].as_u64() {
            Some(v) if v == MODEL_VERSION as u64 => {}
            v => return Err(ModelError::Version(v.unwrap_or(0) as u32)),
        }
        serde_json::from_value(head).map_err(|e| ModelError::Json(e.to_string()))
    }

    /// P(outcome | φ, v) of the first size pair at impact parameter index `b` (a model of
    /// one size: its only one); `probability_of_sizes` for the others.
    pub fn probability(
        &self,
        outcome: Outcome,
        b: usize,
        phi: f64,
        v: f64,
        outside: crate::Outside,
    ) -> Result<Option<f64>, OutsideGrid> {
        self.at_size(outcome, 0, b, phi, v, outside)
    }

    /// P(outcome | D_projectile, D_target, φ, v) at impact parameter index `b`:
    /// bilinear in log D_p and log D_t where the size pairs are a product grid (a target
    /// axis of its own), linear in log D where they are equal pairs (D, D) — then a query
    /// with D_p ≠ D_t lies outside —, and otherwise only at a pair the sweep ran (either
    /// way round); within a size, bilinear in φ and log v. Outside the sizes as outside
    /// the φ and v grid: the named policy, never silently (issue 30).
    #[allow(clippy::too_many_arguments)]
    pub fn probability_of_sizes(
        &self,
        outcome: Outcome,
        (dp, dt): (f64, f64),
        b: usize,
        phi: f64,
        v: f64,
        outside: crate::Outside,
    ) -> Result<Option<f64>, OutsideGrid> {
        let corners = match self.size_corners(dp, dt) {
            Ok(c) => c,
            Err(e) => match outside {
                crate::Outside::Nan => return Ok(Some(f64::NAN)),
                crate::Outside::Error => return Err(e),
                crate::Outside::Clamp => self.size_corners_clamped(dp, dt),
            },
        };
        let mut total = 0.0;
        for (k, w) in corners {
            match self.at_size(outcome, k, b, phi, v, outside)? {
                Some(p) if p.is_nan() => return Ok(Some(p)),
                Some(p) => total += w * p,
                None if w == 0.0 => {}
                None => return Ok(None),
            }
        }
        Ok(Some(total))
    }

    /// The size pairs around (D_p, D_t) with their weights, or why it lies outside.
    fn size_corners(&self, dp: f64, dt: f64) -> Result<Vec<(usize, f64)>, OutsideGrid> {
        let pairs = &self.size_pairs_um;
        let near = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs();
        let index = |p: f64, t: f64| pairs.iter().position(|q| near(p, q[0]) && near(t, q[1]));
        let axis_of = |xs: Vec<f64>| {
            let mut xs = xs;
            xs.sort_by(f64::total_cmp);
            xs.dedup_by(|a, b| near(*a, *b));
            xs
        };
        let (ps, ts) = (axis_of(pairs.iter().map(|q| q[0]).collect()), axis_of(pairs.iter().map(|q| q[1]).collect()));
        let range = |xs: &[f64]| (xs.first().copied().unwrap_or(f64::NAN), xs.last().copied().unwrap_or(f64::NAN));
        let inside = |x: f64, xs: &[f64]| {
            let (lo, hi) = range(xs);
            x >= lo * (1.0 - 1e-9) && x <= hi * (1.0 + 1e-9)
        };
        let outside = |axis: &'static str, value: f64, xs: &[f64]| {
            let (lo, hi) = range(xs);
            OutsideGrid { axis, value, lo, hi }
        };
        if ps.len() * ts.len() == pairs.len() {
            // A product grid: bilinear in log D_p, log D_t.
            if !inside(dp, &ps) {
                return Err(outside("projectile diameter (µm)", dp, &ps));
            }
            if !inside(dt, &ts) {
                return Err(outside("target diameter (µm)", dt, &ts));
            }
            let logs = |xs: &[f64]| xs.iter().map(|x| x.ln()).collect::<Vec<f64>>();
            let (i0, i1, s) = bracket(&logs(&ps), dp.ln()).expect("inside");
            let (j0, j1, t) = bracket(&logs(&ts), dt.ln()).expect("inside");
            let at = |i: usize, j: usize| index(ps[i], ts[j]).expect("a product grid has every pair");
            return Ok(vec![
                (at(i0, j0), (1.0 - s) * (1.0 - t)),
                (at(i0, j1), (1.0 - s) * t),
                (at(i1, j0), s * (1.0 - t)),
                (at(i1, j1), s * t),
            ]);
        }
        if pairs.iter().all(|q| near(q[0], q[1])) {
            // Equal pairs only: linear in log D, for equal bodies.
            if !near(dp, dt) {
                return Err(outside("target diameter (µm), for equal pairs", dt, &[dp, dp]));
            }
            if !inside(dp, &ps) {
                return Err(outside("diameter (µm)", dp, &ps));
            }
            let logs: Vec<f64> = ps.iter().map(|x| x.ln()).collect();
            let (i0, i1, s) = bracket(&logs, dp.ln()).expect("inside");
            let at = |i: usize| index(ps[i], ps[i]).expect("an equal pair");
            return Ok(vec![(at(i0), 1.0 - s), (at(i1), s)]);
        }
        match index(dp, dt).or_else(|| index(dt, dp)) {
            Some(k) => Ok(vec![(k, 1.0)]),
            None => Err(outside("size pair (µm), not one the sweep ran", dp, &ps)),
        }
    }

    /// The nearest size pair's corners (the `clamp` policy): the query taken into the
    /// sizes' ranges, or the nearest pair in log size.
    fn size_corners_clamped(&self, dp: f64, dt: f64) -> Vec<(usize, f64)> {
        let pairs = &self.size_pairs_um;
        let clamp = |x: f64, k: usize| {
            let (lo, hi) = pairs.iter().fold((f64::INFINITY, 0.0f64), |(l, h), q| (l.min(q[k]), h.max(q[k])));
            x.clamp(lo, hi)
        };
        if let Ok(c) = self.size_corners(clamp(dp, 0), clamp(dt, 1)) {
            return c;
        }
        let d = |q: &[f64; 2]| (q[0] / dp).ln().powi(2) + (q[1] / dt).ln().powi(2);
        let k = (0..pairs.len()).min_by(|a, b| d(&pairs[*a]).total_cmp(&d(&pairs[*b]))).unwrap_or(0);
        vec![(k, 1.0)]
    }

    fn at_size(
        &self,
        outcome: Outcome,
        size: usize,
        b: usize,
        phi: f64,
        v: f64,
        outside: crate::Outside,
    ) -> Result<Option<f64>, OutsideGrid> {
        let v_axis = match self.units.system {
            Units::Si => "v (m/s)",
            Units::Cgs => "v (cm/s)",
        };
        for (axis, value, grid) in [("φ", phi, &self.filling_factors), (v_axis, v, &self.velocities)] {
            let (lo, hi) = grid.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| (l.min(*x), h.max(*x)));
            let slack = 1e-12 * hi.abs().max(lo.abs());
            if value >= lo - slack && value <= hi + slack {
                continue;
            }
            match outside {
                crate::Outside::Clamp => {}
                crate::Outside::Nan => return Ok(Some(f64::NAN)),
                crate::Outside::Error => return Err(OutsideGrid { axis, value, lo, hi }),
            }
        }
        Ok(self.interpolate(outcome, size, b, phi, v))
    }

    fn interpolate(&self, outcome: Outcome, size: usize, b: usize, phi: f64, v: f64) -> Option<f64> {
        let (i0, i1, s) = bracket(&self.filling_factors, phi)?;
        let logs: Vec<f64> = self.velocities.iter().map(|v| v.ln()).collect();
        let (j0, j1, t) = bracket(&logs, v.ln())?;
        let p = |i: usize, j: usize| -> Option<f64> {
            let c = self
                .cells
                .iter()
                .find(|c| c.size_index == size && c.phi_index == i && c.v_index == j && c.b_index == b)?;
            c.probabilities.get(&outcome).map(|s| s.p)
        };
        // A corner of zero weight (a query on a grid line) is not needed: a cell without a
        // decided collision there does not make its neighbours' answer unknown.
        let corners = [
            ((i0, j0), (1.0 - s) * (1.0 - t)),
            ((i0, j1), (1.0 - s) * t),
            ((i1, j0), s * (1.0 - t)),
            ((i1, j1), s * t),
        ];
        let mut total = 0.0;
        for ((i, j), w) in corners {
            if w > 0.0 {
                total += w * p(i, j)?;
            }
        }
        Some(total)
    }
}

/// A query outside a model's computed grid, under the policy `error`.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error(
    "{axis} = {value} is outside the computed grid [{lo}, {hi}]{}; the model says nothing there \
     (policy `error`; `clamp` takes the nearest edge, `nan` answers NaN)",
    hint(axis, *value, *lo, *hi)
)]
pub struct OutsideGrid {
    pub axis: &'static str,
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
}

/// The likely unit slip behind an out-of-grid query: φ in per cent, v in cm/s.
fn hint(axis: &str, value: f64, lo: f64, hi: f64) -> &'static str {
    if axis == "φ" && value > 1.0 && value <= 100.0 {
        " (φ is a fraction of 1: was it given in per cent?)"
    } else if axis == "v (m/s)" && value / 100.0 >= lo && value / 100.0 <= hi {
        " (v is in m/s: was it given in cm/s?)"
    } else if axis == "v (cm/s)" && value * 100.0 >= lo && value * 100.0 <= hi {
        " (v is in cm/s: was it given in m/s?)"
    } else {
        ""
    }
}

/// The two grid points around x (sorted ascending) and the weight of the upper one,
/// x clamped to the ends.
fn bracket(grid: &[f64], x: f64) -> Option<(usize, usize, f64)> {
    let n = grid.len();
    if n == 0 || !x.is_finite() {
        return None;
    }
    if n == 1 || x <= grid[0] {
        return Some((0, 0, 0.0));
    }
    if x >= grid[n - 1] {
        return Some((n - 1, n - 1, 0.0));
    }
    let k = grid.windows(2).position(|w| x >= w[0] && x <= w[1])?;
    Some((k, k + 1, (x - grid[k]) / (grid[k + 1] - grid[k])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::MapCell;

    fn model() -> CollisionModel {
        let cell = |phi_index: usize, v_index: usize, orientation_index: usize, outcome| {
            let job_id = (100 * phi_index + 10 * v_index + orientation_index) as i64;
            MapCell::finished(job_id, (phi_index, v_index, orientation_index), 1.0, 0.0, outcome)
        };
        use Outcome::*;
        let cells = vec![
            cell(0, 0, 0, Sticking),
            cell(0, 0, 1, Sticking),
            cell(0, 1, 0, Sticking),
            cell(0, 1, 1, Fragmentation),
            cell(1, 0, 0, Bouncing),
            cell(1, 0, 1, Sticking),
            cell(1, 1, 0, Fragmentation),
            cell(1, 1, 1, Fragmentation),
            cell(1, 1, 2, Undecided),
            cell(1, 1, 3, Inaccurate),
        ];
        let map = Map::new(3, (vec![0.3, 0.5], vec![0.1, 10.0], vec![0.0]), 2, cells);
        CollisionModel::new(&map, "t", vec![], serde_json::json!({"name": "silicate"}), vec![], &BTreeMap::new())
    }

    /// Corners give their cell's p; the middle (φ halfway, v the geometric mean) the
    /// mean of the four; outside the grid the edge value; every outcome is listed.
    #[test]
    fn probabilities_interpolate_bilinearly_in_phi_and_log_v() {
        let m = model();
        let p = |phi, v| m.probability(Outcome::Sticking, 0, phi, v, crate::Outside::Clamp).unwrap().unwrap();
        assert_eq!((p(0.3, 0.1), p(0.3, 10.0), p(0.5, 0.1), p(0.5, 10.0)), (1.0, 0.5, 0.5, 0.0));
        assert!((p(0.4, 1.0) - 0.5).abs() < 1e-12, "{}", p(0.4, 1.0));
        assert!((p(0.3, 1.0) - 0.75).abs() < 1e-12);
        assert_eq!(p(0.1, 0.01), 1.0, "clamped to the corner");
        let c = &m.cells[0];
        assert_eq!(c.probabilities.len(), 3);
        assert_eq!(c.probabilities[&Outcome::Bouncing].count, 0);
        assert!(m.probability(Outcome::Sticking, 1, 0.4, 1.0, Default::default()).unwrap().is_none(), "no such b");
        // Issue 30: outside the grid a named policy, never a silent clamp; the default
        // refuses, naming the axis, the range and a likely unit slip.
        let e = m.probability(Outcome::Sticking, 0, 0.2, 1.0, Default::default()).unwrap_err();
        assert_eq!((e.axis, e.value, e.lo, e.hi), ("φ", 0.2, 0.3, 0.5));
        assert!(e.to_string().contains("outside the computed grid [0.3, 0.5]"), "{e}");
        let pct = m.probability(Outcome::Sticking, 0, 35.0, 1.0, Default::default()).unwrap_err();
        assert!(pct.to_string().contains("per cent"), "{pct}");
        let cms = m.probability(Outcome::Sticking, 0, 0.4, 300.0, Default::default()).unwrap_err();
        assert!(cms.to_string().contains("v (m/s) = 300") && cms.to_string().contains("cm/s"), "{cms}");
        assert!(m.probability(Outcome::Sticking, 0, 0.4, 30.0, crate::Outside::Nan).unwrap().unwrap().is_nan());
        assert_eq!(m.probability(Outcome::Sticking, 0, 0.5, 10.0, Default::default()), Ok(Some(0.0)), "edges are in");
        // The undecided and inaccurate runs are counted beside, in no probability.
        let c = m.cells.iter().find(|c| c.phi_index == 1 && c.v_index == 1).unwrap();
        assert_eq!((c.n, c.undecided, c.inaccurate, c.of), (2, 1, 1, 4));
        assert_eq!(c.probabilities[&Outcome::Fragmentation].p, 1.0);
        assert!(!c.probabilities.contains_key(&Outcome::Undecided));
    }

    /// A cell with no decided collision has no probability; a query on a grid line next
    /// to it does not need it (its weight is zero), a query between them does.
    #[test]
    fn a_cell_without_a_decided_collision_is_needed_only_where_it_has_weight() {
        let cells = vec![
            MapCell::finished(1, (0, 0, 0), 1.0, 0.0, Outcome::Sticking),
            MapCell::finished(2, (0, 1, 0), 1.0, 0.0, Outcome::Undecided),
        ];
        let map = Map::new(3, (vec![0.3], vec![0.1, 10.0], vec![0.0]), 1, cells);
        let m = CollisionModel::new(&map, "t", vec![], serde_json::json!({}), vec![], &BTreeMap::new());
        assert!(m.cells[1].probabilities.is_empty());
        let p = |v| m.probability(Outcome::Sticking, 0, 0.3, v, Default::default()).unwrap();
        assert_eq!(p(0.1), Some(1.0), "on the decided cell's grid line");
        assert_eq!(p(1.0), None, "between it and the undecided cell");
        assert_eq!(p(10.0), None);
    }

    #[test]
    fn a_model_file_reads_back_and_refuses_other_formats_and_versions() {
        let m = model();
        let text = serde_json::to_string(&m).unwrap();
        assert_eq!(CollisionModel::from_json(&text).unwrap(), m);
        let other = text.replace(MODEL_FORMAT, "something-else");
        assert!(matches!(CollisionModel::from_json(&other), Err(ModelError::Format(_))));
        let older = text.replace("\"version\":3", "\"version\":2");
        assert_eq!(CollisionModel::from_json(&older), Err(ModelError::Version(2)));
    }

    /// Issue 30: sizes as axes. A product of projectile and target diameters is
    /// interpolated bilinearly in log D; equal pairs linearly in log D (D_p ≠ D_t lies
    /// outside them); beyond the sizes, the policy; each size keeps its own cells.
    #[test]
    fn probabilities_interpolate_in_log_size() {
        use crate::map::MapCell;
        let model_of = |pairs: Vec<[f64; 2]>| {
            let cells = (0..pairs.len())
                .map(|k| {
                    let o = if k == 0 { Outcome::Sticking } else { Outcome::Fragmentation };
                    MapCell { size_index: k, ..MapCell::finished(k as i64, (0, 0, 0), 1.0, 0.0, o) }
                })
                .collect();
            let mut map = Map::new(1, (vec![0.3], vec![1.0], vec![0.0]), 1, cells);
            map.size_pairs = pairs;
            CollisionModel::new(&map, "t", vec![], serde_json::json!({}), vec![], &BTreeMap::new())
        };
        let mid = 200f64.sqrt(); // halfway between 10 and 20 in log
        let product = model_of(vec![[10.0, 10.0], [10.0, 20.0], [20.0, 10.0], [20.0, 20.0]]);
        assert_eq!(product.cells.iter().map(|c| c.size_index).collect::<Vec<_>>(), vec![0, 1, 2, 3]);
        let p = |m: &CollisionModel, d: (f64, f64), o| m.probability_of_sizes(Outcome::Sticking, d, 0, 0.3, 1.0, o);
        assert_eq!(p(&product, (10.0, 10.0), Default::default()), Ok(Some(1.0)));
        assert_eq!(p(&product, (20.0, 10.0), Default::default()), Ok(Some(0.0)));
        let half = p(&product, (mid, 10.0), Default::default()).unwrap().unwrap();
        assert!((half - 0.5).abs() < 1e-12, "{half}");
        let quarter = p(&product, (mid, mid), Default::default()).unwrap().unwrap();
        assert!((quarter - 0.25).abs() < 1e-12, "{quarter}");
        let e = p(&product, (40.0, 10.0), Default::default()).unwrap_err();
        assert_eq!((e.axis, e.lo, e.hi), ("projectile diameter (µm)", 10.0, 20.0));
        assert_eq!(p(&product, (40.0, 10.0), crate::Outside::Clamp), Ok(Some(0.0)), "the 20 on 10 µm pair");
        assert!(p(&product, (40.0, 10.0), crate::Outside::Nan).unwrap().unwrap().is_nan());
        // The first size is what `probability` answers (a model of one size: its only).
        assert_eq!(product.probability(Outcome::Sticking, 0, 0.3, 1.0, Default::default()), Ok(Some(1.0)));
        let equal = model_of(vec![[10.0, 10.0], [20.0, 20.0]]);
        let half = p(&equal, (mid, mid), Default::default()).unwrap().unwrap();
        assert!((half - 0.5).abs() < 1e-12, "{half}");
        let e = p(&equal, (10.0, 20.0), Default::default()).unwrap_err();
        assert!(e.to_string().contains("for equal pairs"), "{e}");
        // Irregular pairs: only those run, either way round.
        let odd = model_of(vec![[10.0, 10.0], [10.0, 20.0], [20.0, 20.0]]);
        assert_eq!(p(&odd, (20.0, 10.0), Default::default()), Ok(Some(0.0)));
        assert!(p(&odd, (mid, 10.0), Default::default()).is_err());
        let text = serde_json::to_string(&product).unwrap();
        assert_eq!(CollisionModel::from_json(&text).unwrap(), product);
    }

    /// Issue 30: a cell's masses, mass transfer and fragment mass distribution over its
    /// finished collisions; cgs scales velocities and masses only, and queries take the
    /// model's own velocity unit.
    #[test]
    fn masses_fragments_and_units() {
        use crate::map::{CellMasses, MapCell};
        let mut a = MapCell::finished(1, (0, 0, 0), 1.0, 0.0, Outcome::Sticking);
        a.masses = CellMasses { projectile_kg: Some(1e-15), target_kg: Some(3e-15), transfer: Some(1.0) };
        let mut b = MapCell::finished(2, (0, 0, 1), 0.5, 0.25, Outcome::Fragmentation);
        b.masses = CellMasses { projectile_kg: Some(1e-15), target_kg: Some(1e-15), transfer: Some(0.5) };
        let other = MapCell::finished(3, (0, 1, 0), 1.0, 0.0, Outcome::Sticking);
        let map = Map::new(1, (vec![0.3], vec![0.1, 1.0], vec![0.0]), 2, vec![a, b, other]);
        // Job 1: one piece of 4e-15 kg; job 2: 1e-15 kg, 0.5e-15, and 50 of 1e-17.
        let fragments = BTreeMap::from([(1, vec![(4e-15, 1)]), (2, vec![(1e-15, 1), (5e-16, 1), (1e-17, 50)])]);
        let m = CollisionModel::new(&map, "t", vec![], serde_json::json!({}), vec![], &fragments);
        let c = &m.cells[0];
        let masses = c.masses.as_ref().unwrap();
        assert_eq!((masses.projectile.mean, masses.target.mean), (1e-15, 2e-15));
        assert_eq!(c.moments.mass_transfer.unwrap().mean, 0.75);
        let f = c.fragments.as_ref().unwrap();
        assert_eq!(f.mass_over_total.len(), f.cumulative_mass_fraction.len());
        let at = |x: f64| {
            f.cumulative_mass_fraction[f.mass_over_total.iter().position(|g| (g / x - 1.0).abs() < 1e-9).unwrap()]
        };
        // Job 2's total is 2e-15 kg: its 50 small pieces (0.25 of it) are at 0.005 × the
        // total, the 0.5e-15 piece at 0.25, the largest at 0.5. Job 1 has one piece.
        assert_eq!((at(1e-3).mean, at(1e-2).mean), (0.0, 0.125));
        assert!((at(10f64.powf(-0.5)).mean - 0.25).abs() < 1e-12, "0.5 × (0.25 + 0.25)");
        assert_eq!(at(1.0).mean, 1.0);
        assert!((f.largest_mass.mean / 2.5e-15 - 1.0).abs() < 1e-12 && f.count.mean == 26.5, "{f:?}");
        assert!(m.cells[1].fragments.is_none() && m.cells[1].masses.is_none(), "not recorded: absent");
        // cgs: cm/s and g; the same probabilities at the same physical speed.
        let cgs = m.clone().in_units(Units::Cgs);
        assert_eq!((cgs.units.velocity.as_str(), cgs.units.mass.as_str()), ("cm/s", "g"));
        assert_eq!(cgs.velocities, vec![10.0, 100.0]);
        assert_eq!(cgs.cells[0].masses.as_ref().unwrap().target.mean, 2e-12);
        assert!((cgs.cells[0].fragments.as_ref().unwrap().largest_mass.mean / 2.5e-12 - 1.0).abs() < 1e-12);
        let p = |m: &CollisionModel, v| m.probability(Outcome::Sticking, 0, 0.3, v, Default::default());
        assert_eq!(p(&cgs, 30.0), p(&m, 0.3));
        let slip = p(&cgs, 0.3).unwrap_err();
        assert!(slip.to_string().contains("v (cm/s) = 0.3") && slip.to_string().contains("given in m/s"), "{slip}");
        let back = cgs.clone().in_units(Units::Si);
        assert_eq!((&back.velocities, &back.units), (&m.velocities, &m.units), "and back");
        let text = serde_json::to_string(&cgs).unwrap();
        assert_eq!(CollisionModel::from_json(&text).unwrap(), cgs);
    }
}
