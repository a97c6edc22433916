//! Stability probes (issue 38, docs/accuracy.md "Marginal cells"): a collision near a
//! regime boundary can change outcome under a perturbation far below the energy
//! tolerance (a 10 µm CPE pair at φ 0.60, 1 m/s, head-on: sticking at dt 3e-10 s,
//! bouncing at 1.5e-10 s, sticking at 1e-10 s, each with a ledger error far inside the
//! tolerance). A single run there is one sample of a probability, not an outcome.
//!
//! So once a sweep's collisions are done (an adaptive sweep's refinement included),
//! every collision of a *boundary cell* (its own orientations disagree, or an edge
//! neighbour's outcome shares differ: `refine::differing`) is run once more from the
//! same initial state at a perturbed step, `dt_factor` × the step of its recorded run.
//! A probe whose decided outcome differs from its original's makes the cell
//! *marginal*; every probe counts as one more sample of its cell's probabilities.
//! Boundary cells are found from the original collisions only, so a sweep has one
//! probe round, and each collision at most one probe.

use crate::refine::{differing, leaves, slot, CellId, Grid, Leaf};
use crate::Outcome;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// The probe's step over the recorded run's: 0.8, so that the perturbation (20 % of
/// the step) is well above round-off and well inside the range the error model and the
/// tolerance vouch for (the recorded run met the tolerance; a smaller step only lowers
/// its error).
pub const DEFAULT_DT_FACTOR: f64 = 0.8;
/// The range a sweep may set: below 0.1 a probe costs more than ten runs; at 1 it is
/// the same run (bit for bit: the kernel is deterministic).
pub const MIN_DT_FACTOR: f64 = 0.1;
pub const MAX_DT_FACTOR: f64 = 0.95;

/// A sweep's `stability_probe`: on by default (`{"dt_factor": 0.8}`), `false` to opt
/// out, `true` for the default, or `{"dt_factor": f}` with f in
/// [`MIN_DT_FACTOR`, `MAX_DT_FACTOR`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Probe {
    pub dt_factor: f64,
}

impl Default for Probe {
    fn default() -> Self {
        Probe { dt_factor: DEFAULT_DT_FACTOR }
    }
}

impl Probe {
    /// Whether `dt_factor` is in range.
    pub fn check(&self) -> Result<(), String> {
        let f = self.dt_factor;
        if f.is_finite() && (MIN_DT_FACTOR..=MAX_DT_FACTOR).contains(&f) {
            Ok(())
        } else {
            Err(format!(
                "must lie in [{MIN_DT_FACTOR}, {MAX_DT_FACTOR}] (the probe's step over the recorded run's), got {f}"
            ))
        }
    }

    /// The probe's step for a run recorded at `dt_s`.
    pub fn dt_s(&self, dt_s: f64) -> f64 {
        dt_s * self.dt_factor
    }

    /// The probe's cost bound: the original's steps at the smaller step (its max time
    /// is the same, so its steps are 1/`dt_factor` times as many).
    pub fn max_steps(&self, original: u64) -> u64 {
        ((original as f64) / self.dt_factor).ceil().min(u64::MAX as f64 / 4.0) as u64
    }
}

/// The setting as a sweep spec writes it: absent (the default probe), `false`, `true`
/// or `{"dt_factor": f}`.
pub mod setting {
    use super::Probe;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Raw {
        On(bool),
        Probe(Probe),
    }

    pub fn default() -> Option<Probe> {
        Some(Probe::default())
    }
    pub fn is_default(p: &Option<Probe>) -> bool {
        *p == default()
    }
    pub fn serialize<S: Serializer>(p: &Option<Probe>, s: S) -> Result<S::Ok, S::Error> {
        match p {
            None => s.serialize_bool(false),
            Some(p) => p.serialize(s),
        }
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Probe>, D::Error> {
        match Raw::deserialize(d)
            .map_err(|_| serde::de::Error::custom("stability_probe: false, true or {\"dt_factor\": f}"))?
        {
            Raw::On(false) => Ok(None),
            Raw::On(true) => Ok(default()),
            Raw::Probe(p) => Ok(Some(p)),
        }
    }
}

/// One original collision as the probe round sees it: its tree (size pair, impact
/// parameter index), its cell, and its decided outcome (none while not succeeded, or
/// `undecided`/`inaccurate`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Run {
    pub tree: (usize, usize),
    pub cell: CellId,
    pub outcome: Option<Outcome>,
}

/// The boundary cells of a sweep's original collisions, per tree: cells whose own
/// decided outcomes are more than one, or whose outcome shares differ from an edge
/// neighbour's (`refine::differing`, the rule refinement splits by). A fixed grid is the
/// `Grid` of its axes' cell counts with no levels.
pub fn boundary(grid: &Grid, runs: &[Run]) -> BTreeSet<((usize, usize), CellId)> {
    let mut cells: BTreeMap<(usize, usize), BTreeMap<CellId, Leaf>> = BTreeMap::new();
    for r in runs {
        let leaf = cells.entry(r.tree).or_default().entry(r.cell).or_insert(Leaf {
            id: r.cell,
            counts: Some([0; 3]),
            runs: 0,
        });
        leaf.runs += 1;
        if let (Some(c), Some(k)) = (leaf.counts.as_mut(), r.outcome.and_then(slot)) {
            c[k] += 1;
        }
    }
    let mut out = BTreeSet::new();
    for (tree, cells) in cells {
        let run: Vec<Leaf> = cells
            .into_values()
            .map(|mut l| {
                l.counts = l.counts.filter(|c| c.iter().sum::<usize>() > 0);
                l
            })
            .collect();
        for l in &run {
            if l.counts.is_some_and(|c| c.iter().filter(|&&k| k > 0).count() > 1) {
                out.insert((tree, l.id));
            }
        }
        let tree_leaves = leaves(&run);
        let inherited: BTreeSet<CellId> = tree_leaves.iter().filter(|l| l.inherited).map(|l| l.id).collect();
        for id in differing(grid, &tree_leaves) {
            // A quadrant a split cell did not run stands for its parent's collisions.
            let cell =
                if inherited.contains(&id) { CellId { level: id.level - 1, i: id.i / 2, j: id.j / 2 } } else { id };
            out.insert((tree, cell));
        }
    }
    out
}

/// Whether a probe and its original decided differently (a run that is `undecided` or
/// `inaccurate` decides nothing, so it makes no cell marginal).
pub fn disagrees(original: Option<Outcome>, probe: Option<Outcome>) -> bool {
    match (original.and_then(slot), probe.and_then(slot)) {
        (Some(a), Some(b)) => a != b,
        _ => false,
    }
}

/// A fixed grid as a refinement grid without levels: cell (i, j) is φ index i, v index j.
pub fn fixed_grid(n_phi: usize, n_v: usize) -> Grid {
    Grid { phi: (0.0, 1.0), v: (1.0, 2.0), n_phi, n_v, levels: 0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Outcome::*;

    fn run(i: usize, j: usize, o: Outcome) -> Run {
        Run { tree: (0, 0), cell: CellId { level: 0, i, j }, outcome: Some(o) }
    }

    #[test]
    fn the_boundary_is_where_neighbours_or_orientations_differ() {
        // One φ column, four velocities: sticking, sticking, bouncing, bouncing; and a
        // second column all sticking but for a mixed cell at v index 0.
        let runs = vec![
            run(0, 0, Sticking),
            run(0, 1, Sticking),
            run(0, 2, Bouncing),
            run(0, 3, Bouncing),
            run(1, 0, Sticking),
            run(1, 0, Bouncing),
            run(1, 1, Sticking),
            run(1, 2, Bouncing),
            run(1, 3, Bouncing),
        ];
        let b: Vec<(usize, usize)> = boundary(&fixed_grid(2, 4), &runs).into_iter().map(|(_, c)| (c.i, c.j)).collect();
        // (0,1)|(0,2) and (1,1)|(1,2) differ along v; (1,0) is mixed. (0,0) and (1,0)
        // are neighbours along φ but a tie leads with both outcomes: no difference.
        assert_eq!(b, vec![(0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]);
        // Undecided runs decide nothing.
        let quiet = vec![run(0, 0, Sticking), run(0, 1, Undecided), run(0, 2, Sticking)];
        assert!(boundary(&fixed_grid(1, 3), &quiet).is_empty());
    }

    #[test]
    fn a_probe_disagrees_only_between_decided_outcomes() {
        assert!(disagrees(Some(Sticking), Some(Bouncing)));
        assert!(!disagrees(Some(Sticking), Some(Sticking)));
        assert!(!disagrees(Some(Sticking), Some(Undecided)));
        assert!(!disagrees(None, Some(Bouncing)));
    }

    #[test]
    fn the_setting_reads_false_true_and_a_factor() {
        #[derive(Deserialize, Serialize)]
        struct S {
            #[serde(default = "setting::default", with = "setting")]
            p: Option<Probe>,
        }
        let read = |t: &str| serde_json::from_str::<S>(t).map(|s| s.p);
        assert_eq!(read("{}").unwrap(), Some(Probe::default()));
        assert_eq!(read(r#"{"p": false}"#).unwrap(), None);
        assert_eq!(read(r#"{"p": true}"#).unwrap(), Some(Probe::default()));
        assert_eq!(read(r#"{"p": {"dt_factor": 0.5}}"#).unwrap(), Some(Probe { dt_factor: 0.5 }));
        assert!(read(r#"{"p": "yes"}"#).is_err());
        assert!(read(r#"{"p": {"dt": 0.5}}"#).is_err());
        assert_eq!(serde_json::to_string(&S { p: None }).unwrap(), r#"{"p":false}"#);
        assert!(Probe { dt_factor: 1.0 }.check().is_err());
        assert!(Probe { dt_factor: f64::NAN }.check().is_err());
        assert!(Probe::default().check().is_ok());
        assert_eq!(Probe::default().max_steps(1000), 1250);
    }
}
