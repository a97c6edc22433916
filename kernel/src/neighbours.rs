//! The neighbour search both the starting state and the CPU step use: a cell list
//! built by counting sort, and from it the candidate pairs (j > i) within a cutoff,
//! each particle's list sorted (so the result does not depend on the thread count).

use crate::math::V3;
use crate::KernelError;
use rayon::prelude::*;

/// Verlet skin as a fraction of the monomer radius: the candidate list holds pairs
/// closer than 2r(1 + SKIN/2) and is rebuilt when a particle moved SKIN·r/2. The GPU
/// backend composes the same numbers into its shader.
pub const SKIN: f64 = 0.2;

/// Particles per parallel work item.
const CHUNK: usize = 256;

/// The candidate distance of monomers of radius `radius`: 2r(1 + SKIN/2).
pub fn cutoff(radius: f64) -> f64 {
    2.0 * radius * (1.0 + 0.5 * SKIN)
}

/// Candidate pairs as compressed rows: the partners j > i of particle i closer than
/// `cutoff` are `cand[start[i]..start[i + 1]]`, ascending. `step` names the step in
/// the error a non-finite position gives.
pub fn candidate_pairs(pos: &[V3], cutoff: f64, step: u64) -> Result<(Vec<u32>, Vec<u32>), KernelError> {
    let n = pos.len();
    let (mut lo, mut hi) = (pos[0], pos[0]);
    for p in pos {
        lo = V3::new(lo.x.min(p.x), lo.y.min(p.y), lo.z.min(p.z));
        hi = V3::new(hi.x.max(p.x), hi.y.max(p.y), hi.z.max(p.z));
    }
    let ext = hi - lo;
    if !(ext.x.is_finite() && ext.y.is_finite() && ext.z.is_finite()) {
        return Err(KernelError::NonFinite { step, what: "the extent of the particles".into() });
    }
    // Cells no smaller than the cutoff, and not many more cells than particles
    // (counted in f64: a monomer flung far away must not overflow the count).
    let mut cell = cutoff;
    let cells_for = |c: f64| ((ext.x / c).floor() + 1.0) * ((ext.y / c).floor() + 1.0) * ((ext.z / c).floor() + 1.0);
    while cells_for(cell) > (8 * n + 64) as f64 {
        cell *= 1.5;
    }
    let dims = [(ext.x / cell) as usize + 1, (ext.y / cell) as usize + 1, (ext.z / cell) as usize + 1];
    let coord = |p: V3| {
        [
            (((p.x - lo.x) / cell) as usize).min(dims[0] - 1),
            (((p.y - lo.y) / cell) as usize).min(dims[1] - 1),
            (((p.z - lo.z) / cell) as usize).min(dims[2] - 1),
        ]
    };
    let index = |c: [usize; 3]| (c[2] * dims[1] + c[1]) * dims[0] + c[0];
    let ncells = dims[0] * dims[1] * dims[2];
    let mut start = vec![0u32; ncells + 1];
    let cell_of: Vec<usize> = pos.iter().map(|&p| index(coord(p))).collect();
    for &c in &cell_of {
        start[c + 1] += 1;
    }
    for c in 0..ncells {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut sorted = vec![0u32; n];
    for (p, &c) in cell_of.iter().enumerate() {
        sorted[fill[c] as usize] = p as u32;
        fill[c] += 1;
    }
    let cut2 = cutoff * cutoff;
    let lists: Vec<Vec<u32>> = (0..n)
        .into_par_iter()
        .with_min_len(CHUNK)
        .map(|i| {
            let c = coord(pos[i]);
            let mut mine = Vec::new();
            for dz in -1i64..=1 {
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (x, y, z) = (c[0] as i64 + dx, c[1] as i64 + dy, c[2] as i64 + dz);
                        if x < 0 || y < 0 || z < 0 {
                            continue;
                        }
                        let (x, y, z) = (x as usize, y as usize, z as usize);
                        if x >= dims[0] || y >= dims[1] || z >= dims[2] {
                            continue;
                        }
                        let ci = index([x, y, z]);
                        for &j in &sorted[start[ci] as usize..start[ci + 1] as usize] {
                            if (j as usize) > i && (pos[i] - pos[j as usize]).norm2() < cut2 {
                                mine.push(j);
                            }
                        }
                    }
                }
            }
            mine.sort_unstable();
            mine
        })
        .collect();
    let mut rows = Vec::with_capacity(n + 1);
    let mut cand = Vec::new();
    rows.push(0);
    for l in lists {
        cand.extend_from_slice(&l);
        rows.push(cand.len() as u32);
    }
    Ok((rows, cand))
}
