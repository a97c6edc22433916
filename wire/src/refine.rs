//! Adaptive sweeps (issue 16): a coarse grid first, then cells split where the outcome
//! changes, until a number of levels or a collision budget.
//!
//! The domain is the rectangle [φ from, to] × [v from, to] of the sweep's two range axes;
//! the coarse grid divides it into `count` × `count` cells (φ linearly, v in log v), each
//! sampled at its centre. Splitting a cell makes four children (halves in φ and in log
//! v), one level finer; after `levels` levels the cells are those of the full grid of
//! `count·2^levels` cells per axis, sampled at their centres — so an adaptive map and
//! the full grid it stands for share their finest cells exactly (`Grid::phi`, `Grid::v`
//! give the same bits for both).
//!
//! Refinement goes in rounds (`next_round`): when no collision of the sweep is pending,
//! the leaves are compared with the leaves that share an edge with them. A leaf is a
//! run cell without children, or a child a split cell has not run: that one stands for
//! its parent's region and takes the parent's outcome. Where a run leaf below the last
//! level has outcome shares (over its orientations) that differ from a neighbouring
//! leaf's, it is split, and the children next to that neighbour are run — the far ones
//! keep the parent's outcome until a difference reaches them; where a not-run child
//! differs from a neighbour, it is run. Cells are added in (level, φ, v) order while
//! the budget allows. Rounds make the map independent of which worker finished first:
//! the same spec gives the same cells.
//!
//! With random orientations a cell's outcome shares are a sample, and neighbours differ
//! by chance alone (issue 27): two leaves *differ* only where they have no leading
//! outcome in common (a tie leads with each of its tied outcomes) or where, for some
//! outcome, the Wilson intervals of their shares (docs/model.md) do not overlap. A cell
//! whose own outcomes are mixed
//! and whose lead is not yet certain (the leading share's Wilson interval reaches down
//! to ½) is first given more orientations, up to the sweep's `refine.max_orientations`
//! (`Round::more`: doubling its collisions each round), and is compared with its
//! neighbours only once that is done — so intervals narrow where the boundary is, not
//! everywhere. With one aligned orientation per cell both rules are the old one: shares
//! of 0 or 1 differ exactly where the outcome does.

use crate::map::Share;
use crate::vocab::Outcome;
use serde::{Deserialize, Serialize};

/// Most levels of refinement.
pub const MAX_LEVELS: u32 = 4;

/// A sweep's `refine`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Refine {
    /// Levels of splitting beyond the coarse grid, 1 to 4.
    pub levels: u32,
    /// Most collisions the sweep may run in all, the coarse grid's included; absent: as
    /// many as the levels need.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget: Option<u64>,
    /// The time step of the cells the rounds add (near the boundaries), where the coarse
    /// grid runs at `kernel.dt_s`: a smaller one where an outcome is a close call
    /// (docs/accuracy.md); absent: `kernel.dt_s` everywhere.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dt_s: Option<f64>,
    /// The most collisions (orientations × sample pairs, those added included) a cell
    /// whose outcomes are mixed is given before it is compared with its neighbours;
    /// absent: none added (every cell keeps the sweep's orientations).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_orientations: Option<u32>,
}

/// The refinement grid of a sweep: the domain, the coarse cell counts, the levels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    pub phi: (f64, f64),
    pub v: (f64, f64),
    pub n_phi: usize,
    pub n_v: usize,
    pub levels: u32,
}

/// A cell: its level (0 coarse) and its index along φ and v at that level.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct CellId {
    pub level: u32,
    pub i: usize,
    pub j: usize,
}

impl Grid {
    /// Cells per axis at the finest level.
    pub fn fine(&self) -> (usize, usize) {
        (self.n_phi << self.levels, self.n_v << self.levels)
    }

    /// The φ at which a cell of `level` with index `i` is sampled: its centre.
    pub fn phi(&self, level: u32, i: usize) -> f64 {
        let n = (self.n_phi << level) as f64;
        self.phi.0 + (i as f64 + 0.5) * (self.phi.1 - self.phi.0) / n
    }

    /// The v of a cell: its centre in log v.
    pub fn v(&self, level: u32, j: usize) -> f64 {
        let n = (self.n_v << level) as f64;
        let (a, b) = (self.v.0.ln(), self.v.1.ln());
        (a + (j as f64 + 0.5) * (b - a) / n).exp()
    }

    /// The finest cells' φ and v (the map's axes; the full grid's points).
    pub fn fine_axes(&self) -> (Vec<f64>, Vec<f64>) {
        let (nf, nv) = self.fine();
        ((0..nf).map(|i| self.phi(self.levels, i)).collect(), (0..nv).map(|j| self.v(self.levels, j)).collect())
    }

    /// How many finest cells a cell of `level` spans per axis.
    pub fn span(&self, level: u32) -> usize {
        1 << (self.levels - level)
    }

    /// The finest-grid index of a cell's first (lowest φ, lowest v) finest cell.
    pub fn fine_index(&self, c: CellId) -> (usize, usize) {
        let s = self.span(c.level);
        (c.i * s, c.j * s)
    }

    /// The cell of `level` whose first finest cell is (fi, fj).
    pub fn cell_at(&self, level: u32, fi: usize, fj: usize) -> CellId {
        let s = self.span(level);
        CellId { level, i: fi / s, j: fj / s }
    }

    /// The coarse cells.
    pub fn coarse(&self) -> impl Iterator<Item = CellId> + '_ {
        (0..self.n_phi).flat_map(|i| (0..self.n_v).map(move |j| CellId { level: 0, i, j }))
    }
}

impl CellId {
    /// The four children, one level finer.
    pub fn children(&self) -> [CellId; 4] {
        let (l, i, j) = (self.level + 1, 2 * self.i, 2 * self.j);
        [
            CellId { level: l, i, j },
            CellId { level: l, i: i + 1, j },
            CellId { level: l, i, j: j + 1 },
            CellId { level: l, i: i + 1, j: j + 1 },
        ]
    }
}

/// A cell that was run, as a refinement round sees it: its outcome counts over its
/// orientations (sticking, bouncing, fragmentation), or `None` if it is not decided (a
/// collision dead or cancelled), and how many collisions it has (undecided and
/// inaccurate ones included: the orientations it was given).
#[derive(Clone, Debug, PartialEq)]
pub struct Leaf {
    pub id: CellId,
    pub counts: Option<[usize; 3]>,
    pub runs: usize,
}

/// The index of a decided outcome in `Leaf::counts`; `None` for `undecided` and
/// `inaccurate`, which count for no outcome (a cell of only those is not decided).
pub fn slot(o: Outcome) -> Option<usize> {
    match o {
        Outcome::Sticking => Some(0),
        Outcome::Bouncing => Some(1),
        Outcome::Fragmentation => Some(2),
        Outcome::Undecided | Outcome::Inaccurate => None,
    }
}

/// The leading outcomes of decided counts: every outcome with the largest count (more
/// than one where they tie).
fn leads(c: &[usize; 3]) -> [bool; 3] {
    let m = c.iter().copied().max().unwrap_or(0);
    [c[0] == m && m > 0, c[1] == m && m > 0, c[2] == m && m > 0]
}

/// Whether two cells' outcomes differ beyond sampling noise: they have no leading
/// outcome in common (a tie leads with each of its tied outcomes: one sticking and one
/// bouncing orientation is no change from two sticking ones), or some outcome's Wilson
/// intervals (95 %) do not overlap.
fn differ(a: &[usize; 3], b: &[usize; 3]) -> bool {
    let (na, nb) = (a.iter().sum::<usize>(), b.iter().sum::<usize>());
    let (la, lb) = (leads(a), leads(b));
    !(0..3).any(|k| la[k] && lb[k])
        || (0..3).any(|k| {
            let (x, y) = (Share::wilson(a[k], na), Share::wilson(b[k], nb));
            x.high < y.low || y.high < x.low
        })
}

/// Whether a cell's outcomes are mixed with its lead not yet certain: more than one
/// outcome, and the leading share's Wilson interval reaching ½ or below.
pub fn uncertain(c: &[usize; 3]) -> bool {
    let n = c.iter().sum::<usize>();
    c.iter().filter(|&&k| k > 0).count() > 1 && Share::wilson(c.iter().copied().max().unwrap_or(0), n).low <= 0.5
}

/// What a refinement round runs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Round {
    /// Cells given more orientations first, each with the collisions it is to have in
    /// all (twice its own, at most the sweep's cap), sorted.
    pub more: Vec<(CellId, usize)>,
    /// New cells, sorted by (level, i, j).
    pub cells: Vec<CellId>,
}

impl Round {
    pub fn is_empty(&self) -> bool {
        self.more.is_empty() && self.cells.is_empty()
    }
}

/// A leaf of the tree: a run cell without children, or a child its split parent has not
/// run (`inherited`: it takes the parent's counts).
#[derive(Clone, Debug, PartialEq)]
pub struct TreeLeaf {
    pub id: CellId,
    pub counts: Option<[usize; 3]>,
    /// The collisions of the cell (of the parent, for an inherited one).
    pub runs: usize,
    pub inherited: bool,
}

/// The leaves of a tree of run cells.
pub fn leaves(cells: &[Leaf]) -> Vec<TreeLeaf> {
    let run: std::collections::BTreeMap<CellId, &Leaf> = cells.iter().map(|c| (c.id, c)).collect();
    let mut out = Vec::new();
    for (id, c) in &run {
        let kids = id.children();
        if !kids.iter().any(|k| run.contains_key(k)) {
            out.push(TreeLeaf { id: *id, counts: c.counts, runs: c.runs, inherited: false });
        } else {
            for k in kids.iter().filter(|k| !run.contains_key(k)) {
                out.push(TreeLeaf { id: *k, counts: c.counts, runs: c.runs, inherited: true });
            }
        }
    }
    out
}

/// Whether two cells share an edge (of positive length).
fn touch(grid: &Grid, a: CellId, b: CellId) -> bool {
    let rect = |c: CellId| {
        let (x, y) = grid.fine_index(c);
        let s = grid.span(c.level);
        (x, x + s, y, y + s)
    };
    let ((ax0, ax1, ay0, ay1), (bx0, bx1, by0, by1)) = (rect(a), rect(b));
    let (x_overlap, y_overlap) = (ax0.max(bx0) < ax1.min(bx1), ay0.max(by0) < ay1.min(by1));
    ((ax1 == bx0 || bx1 == ax0) && y_overlap) || ((ay1 == by0 || by1 == ay0) && x_overlap)
}

/// For each decided leaf, the decided leaves next to it whose outcomes differ (`differ`),
/// leaves in `waiting` (given more orientations this round) compared with none.
/// Neighbours are found along each leaf's four edges through the finest cells beyond
/// them (the leaves tile the domain): linear in the leaves' perimeters, not quadratic in
/// their number.
fn differences<'a>(
    grid: &Grid,
    leaves: &'a [TreeLeaf],
    waiting: &std::collections::BTreeSet<CellId>,
) -> Vec<(&'a TreeLeaf, Vec<&'a TreeLeaf>)> {
    let index: std::collections::HashMap<CellId, usize> = leaves.iter().enumerate().map(|(k, l)| (l.id, k)).collect();
    let (nf, nv) = grid.fine();
    // The leaf covering a finest cell: the one of its ancestors (or itself) that is a leaf.
    let covering = |fi: usize, fj: usize| (0..=grid.levels).find_map(|l| index.get(&grid.cell_at(l, fi, fj)).copied());
    let decided = |l: &TreeLeaf| l.counts.filter(|c| c.iter().sum::<usize>() > 0 && !waiting.contains(&l.id));
    let mut out = Vec::new();
    for l in leaves {
        let Some(c) = decided(l) else { continue };
        let (x0, y0) = grid.fine_index(l.id);
        let s = grid.span(l.id.level);
        let mut beyond: Vec<(usize, usize)> = Vec::new();
        for t in 0..s {
            if x0 > 0 {
                beyond.push((x0 - 1, y0 + t));
            }
            if x0 + s < nf {
                beyond.push((x0 + s, y0 + t));
            }
            if y0 > 0 {
                beyond.push((x0 + t, y0 - 1));
            }
            if y0 + s < nv {
                beyond.push((x0 + t, y0 + s));
            }
        }
        let mut ns: Vec<usize> = beyond.into_iter().filter_map(|(i, j)| covering(i, j)).collect();
        ns.sort_unstable();
        ns.dedup();
        let d: Vec<&TreeLeaf> = ns
            .into_iter()
            .map(|k| &leaves[k])
            .filter(|o| o.id != l.id && decided(o).is_some_and(|oc| differ(&c, &oc)))
            .collect();
        if !d.is_empty() {
            out.push((l, d));
        }
    }
    out
}

/// The leaves next to a leaf of other outcome shares, sorted (the map's boundary cells).
pub fn differing(grid: &Grid, leaves: &[TreeLeaf]) -> Vec<CellId> {
    let mut out: Vec<CellId> = differences(grid, leaves, &Default::default()).into_iter().map(|(l, _)| l.id).collect();
    out.sort();
    out
}

/// What the next round runs, given every cell run so far and the most collisions a cell
/// may have (`max_runs`; a cell's own count or less: none added): run leaves whose lead
/// is `uncertain` get more orientations (and wait for them); then, among the others,
/// not-run children that differ from a neighbour, and the children next to a differing
/// neighbour of a run leaf below the last level.
pub fn next_round(grid: &Grid, cells: &[Leaf], max_runs: usize) -> Round {
    let leaves = leaves(cells);
    let more: Vec<(CellId, usize)> = leaves
        .iter()
        .filter(|l| !l.inherited && l.runs < max_runs && l.counts.is_some_and(|c| uncertain(&c)))
        .map(|l| (l.id, (2 * l.runs).clamp(l.runs + 1, max_runs)))
        .collect();
    let waiting = more.iter().map(|(id, _)| *id).collect();
    let mut out = std::collections::BTreeSet::new();
    for (l, diff) in differences(grid, &leaves, &waiting) {
        if l.inherited {
            out.insert(l.id);
        } else if l.id.level < grid.levels {
            for k in l.id.children() {
                if diff.iter().any(|d| touch(grid, k, d.id)) {
                    out.insert(k);
                }
            }
        }
    }
    Round { more, cells: out.into_iter().collect() }
}

/// What a round runs over a sweep's size pairs, each its own tree (issue 30).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PairsRound {
    /// (size pair, cell, the collisions it has, those it is to have), in turn.
    pub more: Vec<(usize, CellId, usize, usize)>,
    /// (size pair, cell), in turn.
    pub cells: Vec<(usize, CellId)>,
}

impl PairsRound {
    pub fn len(&self) -> usize {
        self.more.len() + self.cells.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// `next_round` of each size pair's tree (`pairs`: its run cells by `size_index`),
/// taken together level by level and, within a level, the pairs' cells in turn (each
/// pair's in its own order), so that a budget is shared between the pairs rather than
/// spent on the first pair's cells. One pair: its round in `next_round`'s order.
pub fn next_round_of_pairs(
    grid: &Grid,
    pairs: &std::collections::BTreeMap<usize, Vec<Leaf>>,
    max_runs: usize,
) -> PairsRound {
    let (mut more, mut cells) = (Vec::new(), Vec::new());
    for (&k, run) in pairs {
        let next = next_round(grid, run, max_runs);
        let have = |id: CellId| run.iter().find(|l| l.id == id).map_or(0, |l| l.runs);
        more.extend(in_turn(k, next.more.into_iter().map(|(id, want)| (id, (k, id, have(id), want)))));
        cells.extend(in_turn(k, next.cells.into_iter().map(|id| (id, (k, id)))));
    }
    more.sort_by_key(|(turn, _)| *turn);
    cells.sort_by_key(|(turn, _)| *turn);
    PairsRound { more: more.into_iter().map(|(_, m)| m).collect(), cells: cells.into_iter().map(|(_, c)| c).collect() }
}

/// Each item of size pair `k` (in its pair's order) with its turn: (level, its rank
/// among the pair's items of that level, k).
fn in_turn<T>(k: usize, items: impl Iterator<Item = (CellId, T)>) -> Vec<((u32, usize, usize), T)> {
    let mut rank = std::collections::BTreeMap::<u32, usize>::new();
    items
        .map(|(id, t)| {
            let r = rank.entry(id.level).or_default();
            *r += 1;
            ((id.level, *r, k), t)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Grid {
        Grid { phi: (0.2, 0.5), v: (0.05, 20.0), n_phi: 4, n_v: 8, levels: 2 }
    }

    /// The finest cells of an adaptive grid are the full grid's, bit for bit, and every
    /// level's centres lie inside the domain.
    #[test]
    fn the_finest_cells_are_the_full_grid_of_four_times_the_resolution() {
        let g = grid();
        assert_eq!(g.fine(), (16, 32));
        let (phis, vs) = g.fine_axes();
        assert!((phis[0] - (0.2 + 0.3 / 32.0)).abs() < 1e-15 && (phis[15] - (0.5 - 0.3 / 32.0)).abs() < 1e-15);
        assert!((vs[0].ln() - (0.05f64.ln() + (400f64).ln() / 64.0)).abs() < 1e-12);
        // A level-1 cell's children at level 2 are finest cells with the same bits.
        let c = CellId { level: 1, i: 3, j: 5 };
        for k in c.children() {
            let (fi, fj) = g.fine_index(k);
            assert_eq!((g.phi(2, k.i).to_bits(), g.v(2, k.j).to_bits()), (phis[fi].to_bits(), vs[fj].to_bits()));
        }
        assert_eq!(g.cell_at(0, 7, 13), CellId { level: 0, i: 1, j: 3 });
        assert!(phis.iter().all(|p| *p > 0.2 && *p < 0.5) && vs.iter().all(|v| *v > 0.05 && *v < 20.0));
    }

    fn run(level: u32, i: usize, j: usize, c: Option<[usize; 3]>) -> Leaf {
        Leaf { id: CellId { level, i, j }, counts: c, runs: c.map_or(3, |c| c.iter().sum()) }
    }
    const STICK: Option<[usize; 3]> = Some([3, 0, 0]);
    const FRAG: Option<[usize; 3]> = Some([0, 0, 3]);

    /// A run leaf next to a differing one is split, and only its children next to that
    /// neighbour run; corners do not count; undecided cells are compared with nobody;
    /// the last level is not split.
    #[test]
    fn a_round_runs_the_children_next_to_a_difference() {
        let g = Grid { levels: 2, ..grid() };
        let c = |level, i, j| CellId { level, i, j };
        let cells = vec![
            run(0, 0, 0, STICK),
            run(0, 1, 0, STICK),
            run(0, 0, 1, FRAG), // above (0,0)
            run(0, 1, 1, None), // undecided
            run(0, 2, 2, Some([1, 0, 2])),
            run(0, 3, 3, STICK), // a corner with (2,2) only
        ];
        let next = next_round(&g, &cells, 3).cells;
        // (0,0) and (0,1) differ across the edge v = 1 (coarse): the children on each side.
        assert_eq!(next, vec![c(1, 0, 1), c(1, 0, 2), c(1, 1, 1), c(1, 1, 2)]);
        assert!(differing(&g, &leaves(&cells)).len() == 2);
        // The next round: the run children differ from nothing new but their siblings,
        // which keep the parent's outcome; a child found to differ from its not-run
        // sibling makes that sibling run.
        let mut more = cells.clone();
        more.extend([run(1, 0, 1, STICK), run(1, 1, 1, FRAG), run(1, 0, 2, FRAG), run(1, 1, 2, FRAG)]);
        let next = next_round(&g, &more, 3).cells;
        // (1,1,1) is fragmentation inside a sticking parent: its not-run siblings (1,1,0)
        // (below) and (1,0,1)... run; itself splits towards its differing neighbours.
        assert!(next.contains(&c(1, 1, 0)), "{next:?}");
        assert!(next.iter().any(|k| k.level == 2), "{next:?}");
        assert!(!next.contains(&c(1, 6, 6)) && next.iter().all(|k| k.level >= 1));
        // The last level does not split.
        let g1 = Grid { levels: 1, ..grid() };
        assert!(next_round(&g1, &more, 3).cells.iter().all(|k| k.level == 1));
        // The same shares are not a difference: 1 of 3 is 2 of 6.
        assert!(!differ(&[1, 2, 0], &[2, 4, 0]) && differ(&[1, 2, 0], &[2, 1, 0]));
    }

    /// Sampling noise is no boundary: mixed shares with the same lead do not differ (and
    /// at three orientations no two intervals separate), a change of lead does, a tie is
    /// a lead of its own, and shares far enough apart differ whatever the leads.
    #[test]
    fn only_a_change_of_lead_or_separate_intervals_is_a_difference() {
        assert!(!differ(&[2, 1, 0], &[3, 0, 0]) && !differ(&[2, 0, 1], &[2, 1, 0]));
        assert!(differ(&[2, 1, 0], &[1, 2, 0]) && differ(&[1, 1, 0], &[0, 0, 2]));
        assert!(!differ(&[1, 1, 0], &[2, 0, 0]) && !differ(&[1, 1, 0], &[0, 1, 1]), "a tie shares its leads");
        assert!(!differ(&[0, 3, 0], &[0, 2, 1]), "3 of 3 and 2 of 3 overlap");
        // 12 of 12 against 7 of 12: the same lead, intervals [0.76, 1] and [0.32, 0.81]
        // overlap; against 20 of 40, [0.35, 0.65], they do not.
        assert!(!differ(&[12, 0, 0], &[7, 5, 0]) && differ(&[12, 0, 0], &[20, 19, 1]));
        // Noise on a uniform map splits nothing: every cell sticks 2 of 3 or 3 of 3.
        let g = Grid { n_phi: 2, n_v: 2, levels: 2, ..grid() };
        let cells = vec![
            run(0, 0, 0, Some([3, 0, 0])),
            run(0, 1, 0, Some([2, 1, 0])),
            run(0, 0, 1, Some([2, 0, 1])),
            run(0, 1, 1, Some([3, 0, 0])),
        ];
        assert!(next_round(&g, &cells, 3).is_empty());
    }

    /// A mixed cell whose lead is uncertain gets twice its orientations (at most the cap)
    /// and waits for them: no neighbour is compared with it that round; at the cap, or
    /// once its lead is certain, it is compared as any other.
    #[test]
    fn a_mixed_cell_gets_more_orientations_before_it_is_compared() {
        let g = Grid { n_phi: 2, n_v: 1, levels: 1, ..grid() };
        let c = |level, i, j| CellId { level, i, j };
        let cells = vec![run(0, 0, 0, Some([2, 1, 0])), run(0, 1, 0, Some([0, 3, 0]))];
        // Without a cap above its 3: compared at once, the lead changes, both split.
        let at_once = next_round(&g, &cells, 3);
        assert!(at_once.more.is_empty() && at_once.cells.len() == 4, "{at_once:?}");
        // With a cap of 12: 6 orientations first, nothing split.
        let first = next_round(&g, &cells, 12);
        assert_eq!(first, Round { more: vec![(c(0, 0, 0), 6)], cells: vec![] });
        // 6 gave 3 sticking, 3 bouncing: still uncertain, to 12.
        let tied = vec![run(0, 0, 0, Some([3, 3, 0])), cells[1].clone()];
        assert_eq!(next_round(&g, &tied, 12).more, vec![(c(0, 0, 0), 12)]);
        // 12: 10 bouncing, 2 sticking — its lead is bouncing now, the neighbour's too
        // (10 of 12 is certain: interval [0.55, 0.95]): nothing differs, nothing runs.
        let settled = vec![run(0, 0, 0, Some([2, 10, 0])), cells[1].clone()];
        assert!(!uncertain(&[2, 10, 0]) && uncertain(&[5, 7, 0]));
        assert!(next_round(&g, &settled, 12).is_empty());
        // At the cap and still mixed: compared as it is.
        let capped = vec![run(0, 0, 0, Some([7, 5, 0])), cells[1].clone()];
        let r = next_round(&g, &capped, 12);
        assert!(r.more.is_empty() && r.cells.len() == 4, "{r:?}");
        // Undecided runs count toward the cap: 12 collisions, 9 decided.
        let with_undecided = vec![Leaf { runs: 12, ..run(0, 0, 0, Some([5, 4, 0])) }, cells[1].clone()];
        assert!(next_round(&g, &with_undecided, 12).more.is_empty());
    }

    /// A split cell's children it has not run are leaves with its counts.
    #[test]
    fn children_not_run_inherit_their_parents_outcome() {
        let cells = vec![run(0, 0, 0, STICK), run(1, 1, 1, FRAG)];
        let l = leaves(&cells);
        assert_eq!(l.len(), 4);
        assert_eq!(l.iter().filter(|x| x.inherited).count(), 3);
        assert!(l.iter().filter(|x| x.inherited).all(|x| x.counts == STICK && x.id.level == 1));
    }

    /// The edge walk finds the same differing neighbours as comparing every pair, on
    /// random trees of mixed levels.
    #[test]
    fn neighbours_by_edge_walk_are_those_of_every_pair() {
        let g = Grid { levels: 3, ..grid() };
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = |n: u64| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x % n
        };
        for _ in 0..20 {
            // A random tree: split random run cells, run random children.
            let mut cells: Vec<Leaf> = g.coarse().map(|id| run(id.level, id.i, id.j, STICK)).collect();
            for _ in 0..30 {
                let k = rnd(cells.len() as u64) as usize;
                let id = cells[k].id;
                if id.level < g.levels {
                    for c in id.children() {
                        if rnd(2) == 0 && !cells.iter().any(|l| l.id == c) {
                            let counts = match rnd(4) {
                                0 => FRAG,
                                1 => None,
                                _ => STICK,
                            };
                            cells.push(Leaf { id: c, counts, runs: 3 });
                        }
                    }
                }
            }
            let leaves = leaves(&cells);
            let fast: Vec<(CellId, Vec<CellId>)> = differences(&g, &leaves, &Default::default())
                .into_iter()
                .map(|(l, d)| (l.id, d.iter().map(|o| o.id).collect()))
                .collect();
            let decided: Vec<&TreeLeaf> =
                leaves.iter().filter(|l| l.counts.is_some_and(|c| c.iter().sum::<usize>() > 0)).collect();
            let slow: Vec<(CellId, Vec<CellId>)> = decided
                .iter()
                .map(|l| {
                    let mut d: Vec<&TreeLeaf> = decided
                        .iter()
                        .copied()
                        .filter(|o| {
                            o.id != l.id && touch(&g, l.id, o.id) && differ(&l.counts.unwrap(), &o.counts.unwrap())
                        })
                        .collect();
                    d.sort_by_key(|o| o.id);
                    (l.id, d.iter().map(|o| o.id).collect::<Vec<_>>())
                })
                .filter(|(_, d)| !d.is_empty())
                .collect();
            let norm = |mut v: Vec<(CellId, Vec<CellId>)>| {
                v.iter_mut().for_each(|(_, d)| d.sort());
                v.sort();
                v
            };
            assert_eq!(norm(fast), norm(slow));
        }
    }

    /// Issue 30: two size pairs' rounds taken together: one pair alone is its own
    /// `next_round`, in its order; two pairs alternate within a level, and every level's
    /// cells come before the next level's.
    #[test]
    fn the_rounds_of_size_pairs_take_their_cells_in_turn() {
        let g = grid();
        let a = vec![run(0, 0, 0, STICK), run(0, 0, 1, FRAG), run(0, 1, 0, STICK), run(0, 1, 1, FRAG)];
        let b = vec![run(0, 0, 0, STICK), run(0, 1, 0, FRAG), run(0, 0, 1, STICK), run(0, 1, 1, FRAG)];
        let alone = next_round_of_pairs(&g, &[(0, a.clone())].into_iter().collect(), 3);
        let own = next_round(&g, &a, 3);
        assert_eq!(alone.cells, own.cells.iter().map(|c| (0, *c)).collect::<Vec<_>>());
        assert!(alone.more.is_empty() && own.more.is_empty());
        let both = next_round_of_pairs(&g, &[(0, a.clone()), (1, b.clone())].into_iter().collect(), 3);
        let (na, nb) = (own.cells.len(), next_round(&g, &b, 3).cells.len());
        assert!(na > 1 && nb > 1, "{na} {nb}");
        assert_eq!(both.len(), na + nb);
        let pairs: Vec<usize> = both.cells.iter().map(|(k, _)| *k).collect();
        assert_eq!(&pairs[..4], &[0, 1, 0, 1], "{pairs:?}");
        assert!(both.cells.windows(2).all(|w| w[0].1.level <= w[1].1.level), "{:?}", both.cells);
        // A mixed cell's extra orientations carry what it has and is to have.
        let mixed = vec![run(0, 0, 0, Some([2, 0, 1]))];
        let m = next_round_of_pairs(&g, &[(3, mixed)].into_iter().collect(), 12);
        assert_eq!(m.more, vec![(3, CellId { level: 0, i: 0, j: 0 }, 3, 6)]);
    }
}
