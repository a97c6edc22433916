//! The first stage of static compaction (paper §3.3, docs/physics.md §9): a cuboid cake by
//! random ballistic deposition. The compaction, relaxation and cut are `sc`.

use crate::math::V3;
use crate::rng::Rng;

/// Beyond this the cake cannot be relaxed without rearranging it (random close packing
/// is near 0.63; the paper: 0.58–0.59).
pub const MAX_FILLING_FACTOR: f64 = wire::limits::SC_CORE_FILLING_FACTOR.1;

/// A cuboid cake by random ballistic deposition: monomers dropped straight down at
/// random (x, y) in [r, side − r]², stopping at the first monomer they touch (centre
/// distance d_eq) or on the floor z = r. A drop that would stick out above `height`
/// is not placed; the cake is done when 1000 drops in a row are not (its rough top
/// then fills the box).
pub fn rbd_cake(r: f64, d_eq: f64, side: f64, height: f64, seed: u64) -> Vec<V3> {
    let mut rng = Rng::new(seed);
    let cell = 2.0 * r;
    let nc = (side / cell) as usize + 1;
    let mut columns: Vec<Vec<u32>> = vec![Vec::new(); nc * nc];
    let mut pos: Vec<V3> = Vec::new();
    let col = |x: f64| ((x / cell) as usize).min(nc - 1);
    let mut misses = 0;
    while misses < 1000 {
        let x = r + (side - 2.0 * r) * rng.uniform();
        let y = r + (side - 2.0 * r) * rng.uniform();
        let (cx, cy) = (col(x), col(y));
        let mut z = r;
        for gy in cy.saturating_sub(1)..=(cy + 1).min(nc - 1) {
            for gx in cx.saturating_sub(1)..=(cx + 1).min(nc - 1) {
                for &k in &columns[gy * nc + gx] {
                    let p = pos[k as usize];
                    let rho2 = (p.x - x).powi(2) + (p.y - y).powi(2);
                    if rho2 < d_eq * d_eq {
                        z = z.max(p.z + (d_eq * d_eq - rho2).sqrt());
                    }
                }
            }
        }
        if z > height - r {
            misses += 1;
            continue;
        }
        misses = 0;
        let p = V3::new(x, y, z);
        // No third monomer within 2r off the equilibrium distance (rare): drop again.
        let crowded = (cy.saturating_sub(1)..=(cy + 1).min(nc - 1)).any(|gy| {
            (cx.saturating_sub(1)..=(cx + 1).min(nc - 1)).any(|gx| {
                columns[gy * nc + gx].iter().any(|&k| {
                    let d = (pos[k as usize] - p).norm();
                    d < 2.0 * r && (d - d_eq).abs() > 1e-9 * r
                })
            })
        });
        if crowded {
            continue;
        }
        columns[cy * nc + cx].push(pos.len() as u32);
        pos.push(p);
    }
    pos
}
