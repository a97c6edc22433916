//! A sweep's bouncing map as typed values: what the coordinator serves at
//! `/api/v1/sweeps/{id}/map`, what the page, `bouncemap plot` and `bench map` draw (one
//! renderer, `server::plot::map_svg`). Each collision is a `MapCell`; each (φ, v, b) has
//! an `AverageCell` over its orientations.

use crate::vocab::{JobState, Majority, Outcome};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Map {
    pub sweep_id: i64,
    pub filling_factors: Vec<f64>,
    pub velocities_m_s: Vec<f64>,
    pub impact_parameters: Vec<f64>,
    /// Collisions per (φ, v, b): orientations × sample pairs (pair s's orientation o is
    /// `orientation_index` s · orientations + o).
    pub orientations: u32,
    /// One per collision, in (φ, v, b, orientation) order.
    pub cells: Vec<MapCell>,
    /// One per (φ, v, b).
    pub average: Vec<AverageCell>,
    /// Where the outcome changes along v, per (φ, b) (`boundaries`).
    #[serde(default)]
    pub boundaries: Vec<Boundary>,
    /// Which φ the filling factors are (`outer` unless the sweep said otherwise).
    #[serde(default)]
    pub filling_factor_definition: crate::PhiDefinition,
    /// The (projectile, target) diameters (µm) of each `size_index` (issue 30); empty
    /// where the map was made without them (one size).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub size_pairs: Vec<[f64; 2]>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct MapCell {
    pub job_id: i64,
    /// The size pair (`Map::size_pairs`); 0 in a sweep of one size.
    #[serde(default)]
    pub size_index: usize,
    pub phi_index: usize,
    pub v_index: usize,
    pub b_index: usize,
    pub orientation_index: usize,
    pub filling_factor: Option<f64>,
    pub velocity_m_s: Option<f64>,
    pub state: JobState,
    pub gamma: Option<f64>,
    pub gamma2: Option<f64>,
    pub outcome: Option<Outcome>,
    /// Where two bodies separate (`kernel::collision::Report::restitution`).
    #[serde(default)]
    pub restitution: Option<f64>,
    /// The recorded run's energy-ledger error and time step (finished collisions).
    #[serde(default)]
    pub energy_error_rel: Option<f64>,
    #[serde(default)]
    pub dt_s: Option<f64>,
    /// An adaptive sweep's refinement level of the cell (0: coarse, and fixed grids).
    #[serde(default)]
    pub level: u32,
    /// How many of the map's φ and v cells this cell spans (1 on a fixed grid; an
    /// adaptive sweep's coarser cells span several of its finest).
    #[serde(default = "one")]
    pub span: usize,
    /// The bodies' masses and the mass transfer (finished collisions of workers that
    /// record them; issue 30).
    #[serde(default)]
    pub masses: CellMasses,
    /// Each body's fate (`wire::fate`; finished collisions of workers that record it),
    /// the accretion efficiency, and the compaction of the target's remnant: its φ after
    /// less that of the same monomers at the start, by the outer and by the gyration
    /// radius (issue 38).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fate: Option<crate::Fate>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accretion_efficiency: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_phi: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_phi_gyration: Option<f64>,
    /// A stability probe's original collision (`wire::probe`): this run is that one's
    /// initial state at a perturbed step, one more sample of the cell.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub probe_of: Option<i64>,
}

/// A finished collision's masses (kg) and mass transfer (`CollisionResult`'s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CellMasses {
    pub projectile_kg: Option<f64>,
    pub target_kg: Option<f64>,
    pub transfer: Option<f64>,
}

fn one() -> usize {
    1
}

impl MapCell {
    /// A finished collision of a fixed grid at these indices (impact parameter 0): its
    /// γ, γ₂ and outcome; the rest (restitution, level, own φ and v) unset.
    pub fn finished(
        job_id: i64,
        (phi_index, v_index, orientation_index): (usize, usize, usize),
        gamma: f64,
        gamma2: f64,
        outcome: Outcome,
    ) -> MapCell {
        MapCell {
            job_id,
            size_index: 0,
            phi_index,
            v_index,
            b_index: 0,
            orientation_index,
            filling_factor: None,
            velocity_m_s: None,
            state: JobState::Succeeded,
            gamma: Some(gamma),
            gamma2: Some(gamma2),
            outcome: Some(outcome),
            restitution: None,
            energy_error_rel: None,
            dt_s: None,
            level: 0,
            span: 1,
            masses: CellMasses::default(),
            fate: None,
            accretion_efficiency: None,
            delta_phi: None,
            delta_phi_gyration: None,
            probe_of: None,
        }
    }
}

/// The orientations of one (φ, v, b): mean γ and γ₂ of the finished ones, the majority
/// outcome, how many are done, and the state that best describes the group.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AverageCell {
    #[serde(default)]
    pub size_index: usize,
    pub phi_index: usize,
    pub v_index: usize,
    pub b_index: usize,
    pub filling_factor: Option<f64>,
    pub velocity_m_s: Option<f64>,
    pub gamma: Option<f64>,
    pub gamma2: Option<f64>,
    pub outcome: Option<Majority>,
    pub done: usize,
    pub of: usize,
    pub state: JobState,
    /// The first orientation's job (the page opens it from an average cell).
    pub job_id: Option<i64>,
    pub job_ids: Vec<i64>,
    /// Per decided outcome seen among the finished orientations: its count and
    /// probability with the 95 % Wilson interval, over the decided ones only.
    #[serde(default)]
    pub outcomes: BTreeMap<Outcome, Share>,
    /// Per fate seen (`wire::fate`) among the decided orientations that record one: its
    /// count and probability with the 95 % Wilson interval, over those orientations.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub fates: BTreeMap<crate::Fate, Share>,
    /// Finished orientations that are `undecided` or `inaccurate`: counted beside the
    /// probabilities, never in them.
    #[serde(default)]
    pub undecided: usize,
    #[serde(default)]
    pub inaccurate: usize,
    /// The largest energy-ledger error among the finished orientations.
    #[serde(default)]
    pub max_energy_error_rel: Option<f64>,
    /// The smallest and largest time step they ran at.
    #[serde(default)]
    pub dt_s: Option<[f64; 2]>,
    /// The finished orientations gave more than one outcome (the map marks the cell).
    #[serde(default)]
    pub disagree: bool,
    /// Mean and spread of γ, γ₂ and the restitution over the finished orientations
    /// (the restitution over those where two bodies separated).
    #[serde(default)]
    pub moments: CellMoments,
    #[serde(default)]
    pub level: u32,
    #[serde(default = "one")]
    pub span: usize,
    /// The cell was split into finer ones (an adaptive sweep): they stand for it.
    #[serde(default)]
    pub split: bool,
    /// Of its collisions, the stability probes (`wire::probe`; counted in `of`, `done`
    /// and the probabilities), and whether one decided otherwise than its original: the
    /// cell's outcome is then a probability, not a certainty (the map marks it).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub probes: usize,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub marginal: bool,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CellMoments {
    pub gamma: Option<Moments>,
    pub gamma2: Option<Moments>,
    pub restitution: Option<Moments>,
    /// The mass transfer over the finished orientations that record it (issue 30).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_transfer: Option<Moments>,
    /// The accretion efficiency and the remnant's compaction Δφ (outer and gyration
    /// radius) over the finished orientations that record them (issue 38).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accretion_efficiency: Option<Moments>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_phi: Option<Moments>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_phi_gyration: Option<Moments>,
}

/// `n` values: their mean and sample standard deviation (n − 1 in the denominator; 0
/// for one value).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Moments {
    pub n: usize,
    pub mean: f64,
    pub sd: f64,
}

impl Moments {
    pub fn of(xs: &[f64]) -> Option<Moments> {
        let n = xs.len();
        if n == 0 {
            return None;
        }
        let mean = xs.iter().sum::<f64>() / n as f64;
        let sd = if n > 1 { (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt() } else { 0.0 };
        Some(Moments { n, mean, sd })
    }
}

/// A regime boundary along v at one (φ, b): between two v-neighbouring finished cells
/// (`v_low` < `v_high`, skipping cells whose orientations tie) whose leading outcomes
/// differ, `from` below and `to` above. `v_star` is where P(to) − P(from) crosses zero,
/// interpolated linearly in log v between the two; [`v_low`, `v_high`] brackets it (its
/// uncertainty at this grid's resolution).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Boundary {
    #[serde(default)]
    pub size_index: usize,
    pub phi_index: usize,
    pub b_index: usize,
    pub filling_factor: f64,
    pub from: Outcome,
    pub to: Outcome,
    pub v_low: f64,
    pub v_high: f64,
    pub v_star: f64,
    /// The two bracketing cells' undecided and inaccurate collisions (too few to
    /// overturn either lead, or the boundary would not be placed), their largest energy
    /// error and their smallest and largest time step.
    #[serde(default)]
    pub undecided: usize,
    #[serde(default)]
    pub inaccurate: usize,
    #[serde(default)]
    pub max_energy_error_rel: Option<f64>,
    #[serde(default)]
    pub dt_s: Option<[f64; 2]>,
}

/// The larger of two energy errors, a NaN (a ledger that was not finite) the largest
/// (`f64::max` would drop it).
fn worst_error(x: f64, y: f64) -> f64 {
    if x.is_nan() || y.is_nan() {
        f64::NAN
    } else {
        x.max(y)
    }
}

/// The boundaries of a map's average cells (see `Boundary`).
///
/// On an adaptive sweep's map the lines run along each finest φ column through the
/// deepest cell over each finest cell, whatever its size (a split cell stands for the
/// quadrants it did not run).
pub fn boundaries(average: &[AverageCell], filling_factors: &[f64], velocities: &[f64]) -> Vec<Boundary> {
    let (nf, nv) = (filling_factors.len(), velocities.len());
    let mut by_b: BTreeMap<usize, Vec<&AverageCell>> = BTreeMap::new();
    for c in average {
        by_b.entry(c.b_index).or_default().push(c);
    }
    let mut out = Vec::new();
    for (b_index, mut cells) in by_b {
        // The deepest cell over each finest (φ, v) cell: coarser first, finer on top.
        cells.sort_by_key(|c| c.level);
        let mut cover: Vec<Option<usize>> = vec![None; nf * nv];
        for (k, c) in cells.iter().enumerate() {
            let span = c.span.max(1);
            for i in c.phi_index..(c.phi_index + span).min(nf) {
                for j in c.v_index..(c.v_index + span).min(nv) {
                    cover[i * nv + j] = Some(k);
                }
            }
        }
        // A cell places a boundary only where its leading outcome is certain: every
        // orientation finished and the undecided and inaccurate ones, whatever they
        // would have been, could not overturn the lead.
        let lead = |c: &AverageCell| -> Option<Outcome> {
            if c.of == 0 || c.done < c.of {
                return None;
            }
            match c.outcome {
                Some(Majority::Sticking | Majority::Bouncing | Majority::Fragmentation) => {
                    let mut counts: Vec<usize> = c.outcomes.values().map(|s| s.count).collect();
                    counts.sort_unstable_by(|a, b| b.cmp(a));
                    let (first, second) = (counts.first().copied().unwrap_or(0), counts.get(1).copied().unwrap_or(0));
                    if first <= second + c.undecided + c.inaccurate {
                        return None;
                    }
                    c.outcomes.iter().max_by_key(|(_, s)| s.count).map(|(o, _)| *o)
                }
                _ => None,
            }
        };
        for phi_index in 0..nf {
            // Up the column: the covering cells in order, each once per stretch, the
            // undecided and tied ones stepped over.
            let mut line: Vec<(&AverageCell, Outcome)> = Vec::new();
            let mut last = None;
            for j in 0..nv {
                let Some(k) = cover[phi_index * nv + j] else { continue };
                if last == Some(k) {
                    continue;
                }
                last = Some(k);
                if let Some(o) = lead(cells[k]) {
                    line.push((cells[k], o));
                }
            }
            for w in line.windows(2) {
                let ((a, from), (b, to)) = (w[0], w[1]);
                if from == to {
                    continue;
                }
                let p = |c: &AverageCell, o: Outcome| c.outcomes.get(&o).map_or(0.0, |s| s.p);
                let (da, db) = (p(a, to) - p(a, from), p(b, to) - p(b, from));
                let v = |c: &AverageCell| c.velocity_m_s.unwrap_or(velocities[c.v_index]);
                let (va, vb) = (v(a), v(b));
                let t = if db > da { (-da / (db - da)).clamp(0.0, 1.0) } else { 0.5 };
                let v_star = (va.ln() + t * (vb.ln() - va.ln())).exp();
                let max = |x: Option<f64>, y: Option<f64>| match (x, y) {
                    (Some(x), Some(y)) => Some(worst_error(x, y)),
                    (x, y) => x.or(y),
                };
                let dt_s = match (a.dt_s, b.dt_s) {
                    (Some(x), Some(y)) => Some([x[0].min(y[0]), x[1].max(y[1])]),
                    (x, y) => x.or(y),
                };
                out.push(Boundary {
                    size_index: 0,
                    phi_index,
                    b_index,
                    filling_factor: filling_factors[phi_index],
                    from,
                    to,
                    v_low: va,
                    v_high: vb,
                    v_star,
                    undecided: a.undecided + b.undecided,
                    inaccurate: a.inaccurate + b.inaccurate,
                    max_energy_error_rel: max(a.max_energy_error_rel, b.max_energy_error_rel),
                    dt_s,
                });
            }
        }
    }
    out
}

/// How often an outcome came out of `n` tries: `count`, `p = count / n`, and the 95 %
/// Wilson score interval [low, high] (E. B. Wilson 1927), which stays inside [0, 1] and
/// is honest for the few orientations a cell has.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Share {
    pub count: usize,
    pub p: f64,
    pub low: f64,
    pub high: f64,
}

impl Share {
    pub fn wilson(count: usize, n: usize) -> Share {
        if n == 0 {
            return Share { count, p: 0.0, low: 0.0, high: 1.0 };
        }
        let z = 1.959_963_984_540_054; // the 97.5 % normal quantile
        let (k, n) = (count as f64, n as f64);
        let p = k / n;
        let d = 1.0 + z * z / n;
        let centre = (p + z * z / (2.0 * n)) / d;
        let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
        let low = if count == 0 { 0.0 } else { (centre - half).max(0.0) };
        let high = if k == n { 1.0 } else { (centre + half).min(1.0) };
        Share { count, p, low, high }
    }
}

/// How many of a map's cells cannot vouch for an outcome (the map says so in one line).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Undecided {
    /// Average cells (not split) with every orientation finished.
    pub finished_cells: usize,
    /// Of those: cells with no decided orientation, and cells where some orientations
    /// are undecided or inaccurate.
    pub cells_without_outcome: usize,
    pub cells_with_some: usize,
    /// Collisions that are undecided, and inaccurate.
    pub undecided: usize,
    pub inaccurate: usize,
}

impl Map {
    /// The count of cells and collisions the map cannot decide.
    pub fn undecided(&self) -> Undecided {
        let mut u = Undecided::default();
        for a in self.average.iter().filter(|a| !a.split && a.of > 0 && a.done == a.of) {
            u.finished_cells += 1;
            u.undecided += a.undecided;
            u.inaccurate += a.inaccurate;
            let missing = a.undecided + a.inaccurate;
            if missing == a.done {
                u.cells_without_outcome += 1;
            } else if missing > 0 {
                u.cells_with_some += 1;
            }
        }
        u
    }

    /// The map of these collisions over these axes, with the averages worked out.
    pub fn new(
        sweep_id: i64,
        (filling_factors, velocities_m_s, impact_parameters): (Vec<f64>, Vec<f64>, Vec<f64>),
        orientations: u32,
        mut cells: Vec<MapCell>,
    ) -> Map {
        for c in &mut cells {
            // A fixed grid's cell is at its axis values; an adaptive sweep's cells say
            // where they are (a coarse cell's centre is no finest cell's).
            c.filling_factor = c.filling_factor.or(filling_factors.get(c.phi_index).copied());
            c.velocity_m_s = c.velocity_m_s.or(velocities_m_s.get(c.v_index).copied());
        }
        // Each size pair is a map of its own over the same axes: its averages and
        // boundaries, tagged with its index.
        let sizes: std::collections::BTreeSet<usize> = cells.iter().map(|c| c.size_index).collect();
        let (mut average, mut bounds) = (Vec::new(), Vec::new());
        for size in sizes {
            let of: Vec<&MapCell> = cells.iter().filter(|c| c.size_index == size).collect();
            let mut avg = averages(&of);
            for a in &mut avg {
                a.size_index = size;
                a.filling_factor = a.filling_factor.or(filling_factors.get(a.phi_index).copied());
                a.velocity_m_s = a.velocity_m_s.or(velocities_m_s.get(a.v_index).copied());
            }
            let mut b = boundaries(&avg, &filling_factors, &velocities_m_s);
            b.iter_mut().for_each(|b| b.size_index = size);
            average.extend(avg);
            bounds.extend(b);
        }
        Map {
            sweep_id,
            filling_factors,
            velocities_m_s,
            impact_parameters,
            orientations,
            cells,
            average,
            boundaries: bounds,
            filling_factor_definition: Default::default(),
            size_pairs: Vec::new(),
        }
    }

    /// The part of the map of one size pair (its cells, averages and boundaries), for a
    /// figure of that pair.
    pub fn of_size(&self, size: usize) -> Map {
        Map {
            cells: self.cells.iter().filter(|c| c.size_index == size).cloned().collect(),
            average: self.average.iter().filter(|c| c.size_index == size).cloned().collect(),
            boundaries: self.boundaries.iter().filter(|c| c.size_index == size).cloned().collect(),
            ..self.clone()
        }
    }
}

/// The averages of one size pair's collisions: one per (level, φ, v, b), with which are
/// split (an adaptive sweep's).
fn averages(cells: &[&MapCell]) -> Vec<AverageCell> {
    let mut groups: BTreeMap<(u32, usize, usize, usize), Vec<&MapCell>> = BTreeMap::new();
    for c in cells {
        groups.entry((c.level, c.phi_index, c.v_index, c.b_index)).or_default().push(c);
    }
    let mut average: Vec<AverageCell> =
        groups.into_iter().map(|((_, pi, vi, bi), g)| average(pi, vi, bi, &g)).collect();
    // A split cell has a child one level finer starting in one of its quadrants.
    let starts: std::collections::BTreeSet<(u32, usize, usize, usize)> =
        average.iter().map(|a| (a.level, a.phi_index, a.v_index, a.b_index)).collect();
    for a in &mut average {
        let h = a.span / 2;
        a.split = h > 0
            && [(0, 0), (h, 0), (0, h), (h, h)]
                .iter()
                .any(|(di, dj)| starts.contains(&(a.level + 1, a.phi_index + di, a.v_index + dj, a.b_index)));
    }
    average
}

fn average(phi_index: usize, v_index: usize, b_index: usize, g: &[&MapCell]) -> AverageCell {
    let done: Vec<&&MapCell> = g.iter().filter(|c| c.state == JobState::Succeeded).collect();
    let mean = |f: fn(&MapCell) -> Option<f64>| {
        let xs: Vec<f64> = done.iter().filter_map(|c| f(c)).collect();
        (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
    };
    // Only decided outcomes vote: an undecided or inaccurate run could have gone any way.
    let mut votes: BTreeMap<Outcome, usize> = BTreeMap::new();
    let (mut undecided, mut inaccurate) = (0, 0);
    for c in &done {
        match c.outcome {
            Some(Outcome::Undecided) => undecided += 1,
            Some(Outcome::Inaccurate) => inaccurate += 1,
            Some(o) => *votes.entry(o).or_default() += 1,
            None => {}
        }
    }
    let decided: usize = votes.values().sum();
    let best = votes.values().copied().max();
    let winners: Vec<Outcome> = votes.iter().filter(|(_, &n)| Some(n) == best).map(|(o, _)| *o).collect();
    let outcome = match winners.as_slice() {
        [] if undecided > 0 => Some(Majority::Undecided),
        [] if inaccurate > 0 => Some(Majority::Inaccurate),
        [] => None,
        [one] => Some(Majority::from(*one)),
        _ => Some(Majority::Mixed),
    };
    // The cell's state is its first runs': a stability probe queued or running once they
    // are done does not turn a decided cell back into a queued one on the map (it did,
    // for every boundary cell, until its probe finished); a finished probe counts in the
    // shares above and marks the cell marginal below.
    let firsts: Vec<&&MapCell> = g.iter().filter(|c| c.probe_of.is_none()).collect();
    let any = |s: JobState| firsts.iter().any(|c| c.state == s);
    let state = if firsts.iter().all(|c| c.state == JobState::Succeeded) && !firsts.is_empty() {
        JobState::Succeeded
    } else if any(JobState::Leased) {
        JobState::Leased
    } else if any(JobState::Dead) {
        JobState::Dead
    } else if any(JobState::Failed) {
        JobState::Failed
    } else if firsts.iter().all(|c| c.state == JobState::Cancelled) {
        JobState::Cancelled
    } else {
        JobState::Queued
    };
    let outcomes = votes.iter().map(|(o, k)| (*o, Share::wilson(*k, decided))).collect();
    let max_energy_error_rel = done.iter().filter_map(|c| c.energy_error_rel).reduce(worst_error);
    let steps: Vec<f64> = done.iter().filter_map(|c| c.dt_s).collect();
    let dt_s = (!steps.is_empty())
        .then(|| [steps.iter().copied().fold(f64::INFINITY, f64::min), steps.iter().copied().fold(0.0, f64::max)]);
    let values = |f: fn(&MapCell) -> Option<f64>| done.iter().filter_map(|c| f(c)).collect::<Vec<f64>>();
    let moments = CellMoments {
        gamma: Moments::of(&values(|c| c.gamma)),
        gamma2: Moments::of(&values(|c| c.gamma2)),
        restitution: Moments::of(&values(|c| c.restitution)),
        mass_transfer: Moments::of(&values(|c| c.masses.transfer)),
        accretion_efficiency: Moments::of(&values(|c| c.accretion_efficiency)),
        delta_phi: Moments::of(&values(|c| c.delta_phi)),
        delta_phi_gyration: Moments::of(&values(|c| c.delta_phi_gyration)),
    };
    // The fates of the decided orientations (an undecided run's end state is no fate).
    let mut fate_votes: BTreeMap<crate::Fate, usize> = BTreeMap::new();
    for c in done.iter().filter(|c| c.outcome.is_some_and(Outcome::is_decided)) {
        if let Some(f) = c.fate {
            *fate_votes.entry(f).or_default() += 1;
        }
    }
    let fated: usize = fate_votes.values().sum();
    let fates = fate_votes.iter().map(|(f, k)| (*f, Share::wilson(*k, fated))).collect();
    let first = g.first();
    let by_id: BTreeMap<i64, &MapCell> = g.iter().map(|c| (c.job_id, *c)).collect();
    let probes: Vec<&&MapCell> = g.iter().filter(|c| c.probe_of.is_some()).collect();
    let marginal = probes.iter().any(|p| {
        let original = p.probe_of.and_then(|o| by_id.get(&o));
        let decided = |c: &MapCell| if c.state == JobState::Succeeded { c.outcome } else { None };
        original.is_some_and(|o| crate::probe::disagrees(decided(o), decided(p)))
    });
    AverageCell {
        size_index: 0,
        probes: probes.len(),
        marginal,
        undecided,
        inaccurate,
        max_energy_error_rel,
        dt_s,
        disagree: votes.len() > 1,
        moments,
        outcomes,
        fates,
        phi_index,
        v_index,
        b_index,
        level: first.map_or(0, |c| c.level),
        span: first.map_or(1, |c| c.span),
        split: false,
        filling_factor: first.and_then(|c| c.filling_factor),
        velocity_m_s: first.and_then(|c| c.velocity_m_s),
        gamma: mean(|c| c.gamma),
        gamma2: mean(|c| c.gamma2),
        outcome,
        done: done.len(),
        of: g.len(),
        state,
        job_id: g.first().map(|c| c.job_id),
        job_ids: g.iter().map(|c| c.job_id).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(o: usize, state: JobState, gamma: f64, outcome: Outcome) -> MapCell {
        MapCell { state, ..MapCell::finished(10 + o as i64, (0, 1, o), gamma, 0.0, outcome) }
    }

    /// A decided cell stays decided while its stability probe waits or runs (it was drawn
    /// queued again, the whole boundary of a finished map, until the probes finished).
    #[test]
    fn a_pending_probe_leaves_its_cell_decided() {
        let original = cell(0, JobState::Succeeded, 1.0, Outcome::Sticking);
        for probe_state in [JobState::Queued, JobState::Leased] {
            let probe =
                MapCell { job_id: 99, probe_of: Some(original.job_id), ..cell(0, probe_state, 0.0, Outcome::Sticking) };
            let m = Map::new(1, (vec![0.3], vec![0.1, 1.0], vec![0.0]), 1, vec![original.clone(), probe]);
            let a = &m.average[0];
            assert_eq!((a.state, a.outcome, a.done, a.of), (JobState::Succeeded, Some(Majority::Sticking), 1, 2));
            assert!(!a.marginal);
        }
    }

    #[test]
    fn the_average_is_over_the_finished_orientations_with_the_majority_or_mixed() {
        let cells = vec![
            cell(0, JobState::Succeeded, 0.9, Outcome::Sticking),
            cell(1, JobState::Succeeded, 0.5, Outcome::Bouncing),
            cell(2, JobState::Leased, 0.0, Outcome::Fragmentation),
        ];
        let m = Map::new(1, (vec![0.3], vec![0.1, 1.0], vec![0.0]), 3, cells);
        let a = &m.average[0];
        assert_eq!((a.done, a.of, a.state, a.outcome), (2, 3, JobState::Leased, Some(Majority::Mixed)));
        assert!((a.gamma.unwrap() - 0.7).abs() < 1e-12);
        assert_eq!((a.filling_factor, a.velocity_m_s, a.job_id), (Some(0.3), Some(1.0), Some(10)));
        assert_eq!(m.cells[2].velocity_m_s, Some(1.0));
        assert_eq!(a.outcomes.len(), 2);
        let s = a.outcomes[&Outcome::Sticking];
        assert_eq!((s.count, s.p), (1, 0.5));
        let json = serde_json::to_value(&m).unwrap();
        assert_eq!(json["average"][0]["outcome"], "mixed");
        assert_eq!(json["average"][0]["outcomes"]["bouncing"]["count"], 1);
        assert_eq!(json["cells"][0]["state"], "succeeded");
        assert_eq!(serde_json::from_value::<Map>(json).unwrap(), m);
    }

    /// Textbook values of the 95 % Wilson interval.
    #[test]
    fn wilson_intervals_match_known_values() {
        let close = |s: Share, lo: f64, hi: f64| (s.low - lo).abs() < 1e-4 && (s.high - hi).abs() < 1e-4;
        assert!(close(Share::wilson(0, 3), 0.0, 0.5615), "{:?}", Share::wilson(0, 3));
        assert!(close(Share::wilson(1, 3), 0.0615, 0.7923));
        assert!(close(Share::wilson(3, 3), 0.4385, 1.0));
        assert!(close(Share::wilson(5, 10), 0.2366, 0.7634));
        assert_eq!((Share::wilson(0, 3).low, Share::wilson(3, 3).high), (0.0, 1.0));
    }

    fn at(phi: usize, v: usize, o: usize, outcome: Outcome, gamma: f64, restitution: Option<f64>) -> MapCell {
        let mut c = cell(o, JobState::Succeeded, gamma, outcome);
        (c.phi_index, c.v_index, c.job_id, c.restitution) = (phi, v, (100 * phi + 10 * v + o) as i64, restitution);
        c
    }

    /// Boundaries between v-neighbours of different leading outcome, at the crossing of
    /// P(to) − P(from) in log v, bracketed by the two; a tied cell is stepped over.
    #[test]
    fn boundaries_are_bracketed_and_interpolated_in_log_v() {
        use Outcome::*;
        let mut cells = Vec::new();
        // φ 0: sticks, then 2 of 3 stick, then fragments.
        for (v, outs) in [(0, [Sticking; 3]), (1, [Sticking, Sticking, Fragmentation]), (2, [Fragmentation; 3])] {
            cells.extend(outs.iter().enumerate().map(|(o, &x)| at(0, v, o, x, 0.9, None)));
        }
        // φ 1: bounces, a three-way tie, then sticks.
        for (v, outs) in [(0, [Bouncing; 3]), (1, [Bouncing, Sticking, Fragmentation]), (2, [Sticking; 3])] {
            cells.extend(outs.iter().enumerate().map(|(o, &x)| at(1, v, o, x, 0.5, Some(0.4 + 0.1 * o as f64))));
        }
        let m = Map::new(7, (vec![0.3, 0.4], vec![0.1, 1.0, 10.0], vec![0.0]), 3, cells);
        assert_eq!(m.boundaries.len(), 2, "{:?}", m.boundaries);
        let b = &m.boundaries[0];
        assert_eq!((b.phi_index, b.from, b.to, b.v_low, b.v_high), (0, Sticking, Fragmentation, 1.0, 10.0));
        // P(frag) − P(stick): −1/3 at 1 m/s, +1 at 10 m/s: a quarter of the way in log v.
        assert!((b.v_star - 10f64.powf(0.25)).abs() < 1e-12, "{}", b.v_star);
        let b = &m.boundaries[1];
        assert_eq!((b.phi_index, b.from, b.to, b.v_low, b.v_high), (1, Bouncing, Sticking, 0.1, 10.0));
        assert!((b.v_star - 1.0).abs() < 1e-12, "the tie at 1 m/s is stepped over: {}", b.v_star);
        // Moments: mean and sample standard deviation; the tie cell disagrees.
        let tie = m.average.iter().find(|a| a.phi_index == 1 && a.v_index == 1).unwrap();
        assert!(tie.disagree);
        let r = tie.moments.restitution.unwrap();
        assert_eq!(r.n, 3);
        assert!((r.mean - 0.5).abs() < 1e-12 && (r.sd - 0.1).abs() < 1e-12, "{r:?}");
        assert_eq!(tie.moments.gamma.unwrap().sd, 0.0);
        assert!(!m.average[0].disagree);
    }

    /// Undecided and inaccurate collisions never vote, are counted beside the shares,
    /// and a cell they could overturn places no boundary: the demo's capped cells at
    /// 0.1 and 0.193 m/s (bouncing by their provisional outcome) no longer make a
    /// bouncing → sticking boundary.
    #[test]
    fn undecided_and_inaccurate_cells_are_counted_apart_and_place_no_boundary() {
        use Outcome::*;
        let mut cells = Vec::new();
        // v 0, 1: capped at the time limit; v 2: sticks; v 3: one sticks, two inaccurate;
        // v 4: two fragment, one inaccurate (which cannot overturn them).
        for (v, outs) in [
            (0, [Undecided; 3]),
            (1, [Undecided, Undecided, Bouncing]),
            (2, [Sticking; 3]),
            (3, [Sticking, Inaccurate, Inaccurate]),
            (4, [Fragmentation, Fragmentation, Inaccurate]),
        ] {
            for (o, &x) in outs.iter().enumerate() {
                let mut c = at(0, v, o, x, 0.5, None);
                c.energy_error_rel = Some(if x == Inaccurate { 0.4 } else { 0.01 * (o + 1) as f64 });
                c.dt_s = Some(if x == Inaccurate { 3e-11 } else { 3e-10 });
                cells.push(c);
            }
        }
        let axes = || (vec![0.3], vec![0.1, 0.193, 0.37, 0.72, 1.39], vec![0.0]);
        let m = Map::new(1, axes(), 3, cells);
        let cell = |v: usize| m.average.iter().find(|a| a.v_index == v).unwrap();
        assert_eq!((cell(0).outcome, cell(0).undecided, cell(0).outcomes.len()), (Some(Majority::Undecided), 3, 0));
        let c1 = cell(1);
        assert_eq!((c1.outcome, c1.undecided), (Some(Majority::Bouncing), 2));
        assert_eq!(c1.outcomes[&Bouncing].p, 1.0, "shares are over the decided orientations");
        let c4 = cell(4);
        assert_eq!((c4.inaccurate, c4.outcomes[&Fragmentation].count), (1, 2));
        assert_eq!(c4.max_energy_error_rel, Some(0.4));
        assert_eq!(c4.dt_s, Some([3e-11, 3e-10]));
        assert!(worst_error(f64::NAN, 0.1).is_nan() && worst_error(0.1, f64::NAN).is_nan());
        assert_eq!([0.02, 0.4, 0.01].into_iter().reduce(worst_error), Some(0.4));
        // 0.193's lone bounce could be overturned by its two undecided runs, 0.72's lone
        // stick by its two inaccurate ones: only sticking (0.37) → fragmentation (1.39).
        assert_eq!(m.boundaries.len(), 1, "{:?}", m.boundaries);
        let b = &m.boundaries[0];
        assert_eq!((b.from, b.to, b.v_low, b.v_high), (Sticking, Fragmentation, 0.37, 1.39));
        assert_eq!(
            (b.undecided, b.inaccurate, b.max_energy_error_rel, b.dt_s),
            (0, 1, Some(0.4), Some([3e-11, 3e-10]))
        );
        let u = m.undecided();
        assert_eq!((u.finished_cells, u.cells_without_outcome, u.cells_with_some), (5, 1, 3));
        assert_eq!((u.undecided, u.inaccurate), (5, 3));
        // With 0.72's runs decided (sticking), the boundary moves to 0.72 – 1.39.
        let mut cells = m.cells.clone();
        cells
            .iter_mut()
            .filter(|c| c.v_index == 3 && c.outcome == Some(Inaccurate))
            .for_each(|c| c.outcome = Some(Sticking));
        let m = Map::new(1, axes(), 3, cells);
        assert_eq!(m.boundaries.len(), 1, "{:?}", m.boundaries);
        assert_eq!((m.boundaries[0].v_low, m.boundaries[0].v_high), (0.72, 1.39));
    }
}
