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
//! Refinement goes in rounds: when no collision of the sweep is pending, every decided
//! leaf (a cell without children whose collisions all succeeded) below the last level
//! whose outcome shares over its orientations differ from those of a decided leaf that
//! shares an edge with it is split (`to_split`), in (level, φ, v) order while the budget
//! allows. Rounds make the map independent of which worker finished first: the same
//! spec gives the same cells.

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

/// A leaf as a refinement round sees it: its outcome counts over its orientations
/// (sticking, bouncing, fragmentation), or `None` if it is not decided (a collision
/// dead or cancelled).
#[derive(Clone, Debug, PartialEq)]
pub struct Leaf {
    pub id: CellId,
    pub counts: Option<[usize; 3]>,
}

/// The index of an outcome in `Leaf::counts`.
pub fn slot(o: Outcome) -> usize {
    match o {
        Outcome::Sticking => 0,
        Outcome::Bouncing => 1,
        Outcome::Fragmentation => 2,
    }
}

fn differ(a: &[usize; 3], b: &[usize; 3]) -> bool {
    let (na, nb) = (a.iter().sum::<usize>(), b.iter().sum::<usize>());
    (0..3).any(|k| a[k] * nb != b[k] * na)
}

/// The decided leaves below the last level that differ from a decided leaf sharing an
/// edge with them, sorted by (level, i, j).
pub fn to_split(grid: &Grid, leaves: &[Leaf]) -> Vec<CellId> {
    differing(grid, leaves).into_iter().filter(|id| id.level < grid.levels).collect()
}

/// Every decided leaf that differs from a decided leaf sharing an edge with it, sorted.
pub fn differing(grid: &Grid, leaves: &[Leaf]) -> Vec<CellId> {
    // Each leaf's rectangle in finest-grid indices.
    let rect = |c: CellId| {
        let (x, y) = grid.fine_index(c);
        let s = grid.span(c.level);
        (x, x + s, y, y + s)
    };
    let touch = |a: CellId, b: CellId| {
        let ((ax0, ax1, ay0, ay1), (bx0, bx1, by0, by1)) = (rect(a), rect(b));
        let (x_overlap, y_overlap) = (ax0.max(bx0) < ax1.min(bx1), ay0.max(by0) < ay1.min(by1));
        ((ax1 == bx0 || bx1 == ax0) && y_overlap) || ((ay1 == by0 || by1 == ay0) && x_overlap)
    };
    let decided: Vec<(CellId, [usize; 3])> =
        leaves.iter().filter_map(|l| l.counts.filter(|c| c.iter().sum::<usize>() > 0).map(|c| (l.id, c))).collect();
    let mut out: Vec<CellId> = decided
        .iter()
        .filter(|(id, counts)| decided.iter().any(|(o, oc)| o != id && touch(*id, *o) && differ(counts, oc)))
        .map(|(id, _)| *id)
        .collect();
    out.sort();
    out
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

    /// Leaves split where their outcome shares differ from an edge neighbour's, at any
    /// mix of levels; corners do not count; undecided leaves and the last level do not
    /// split.
    #[test]
    fn leaves_split_where_a_neighbour_differs() {
        let g = Grid { levels: 1, ..grid() };
        let leaf = |level, i, j, c: Option<[usize; 3]>| Leaf { id: CellId { level, i, j }, counts: c };
        let stick = Some([3, 0, 0]);
        let frag = Some([0, 0, 3]);
        let leaves = vec![
            leaf(0, 0, 0, stick),
            leaf(0, 1, 0, stick),
            leaf(0, 0, 1, frag), // above (0,0): differs
            leaf(0, 1, 1, None), // undecided: compared with nobody
            leaf(0, 2, 2, Some([1, 0, 2])),
            leaf(0, 3, 3, stick), // diagonal to (2,2) only
            // A finer leaf next to a coarse one: level-1 cells of the coarse (2,0).
            leaf(1, 4, 0, stick),
            leaf(1, 5, 0, stick),
            leaf(1, 4, 1, frag), // a corner with (1,5,0); edges with (1,4,0), (1,5,1), coarse (1,0)
            leaf(1, 5, 1, stick),
        ];
        let s = to_split(&g, &leaves);
        // (0,1,0) splits for its finer neighbour (1,4,1); the level-1 leaves are the last level.
        let coarse = |i, j| CellId { level: 0, i, j };
        assert_eq!(s, vec![coarse(0, 0), coarse(0, 1), coarse(1, 0)]);
        // Two levels: the finer leaves may split too.
        let g2 = Grid { levels: 2, ..grid() };
        let s2 = to_split(&g2, &leaves);
        assert!(s2.contains(&CellId { level: 1, i: 4, j: 1 }) && s2.contains(&CellId { level: 1, i: 4, j: 0 }));
        assert!(!s2.contains(&CellId { level: 1, i: 5, j: 0 }), "only a corner with (1,4,1)");
        assert!(s2.contains(&CellId { level: 1, i: 5, j: 1 }), "next to (1,4,1) along φ");
        assert!(!s2.contains(&CellId { level: 0, i: 3, j: 3 }), "a corner is not an edge");
        assert!(!s2.contains(&CellId { level: 0, i: 1, j: 1 }), "undecided");
        // The same shares are not a difference: 1 of 3 is 2 of 6.
        assert!(!differ(&[1, 2, 0], &[2, 4, 0]) && differ(&[1, 2, 0], &[2, 1, 0]));
    }
}
