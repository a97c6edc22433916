//! Simple particle arrangements for examples, tests and benchmarks (the aggregate
//! generators of the paper are a separate module).

use crate::material::Material;
use crate::math::V3;

/// Nearest-neighbour distance of a relaxed pair: 2r − δ0 (F_n = 0).
pub fn equilibrium_distance(m: &Material) -> f64 {
    let d = crate::material::Derived::new(m, Default::default());
    2.0 * m.radius_m - d.pair.delta0
}

/// An fcc ball: lattice with nearest-neighbour distance `dnn`, cubic cell a = dnn √2,
/// every site within `radius_cells`·a of the origin (the construction of
/// `examples/peers/lammps_fcc_ball.in`, which gives 10,005 sites for 8.4).
pub fn fcc_ball(dnn: f64, radius_cells: f64) -> Vec<V3> {
    let a = dnn * 2f64.sqrt();
    let basis = [[0.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.5, 0.0, 0.5], [0.0, 0.5, 0.5]];
    let n = radius_cells.ceil() as i64 + 1;
    let mut out = Vec::new();
    for k in -n..=n {
        for j in -n..=n {
            for i in -n..=n {
                for b in basis {
                    let p = V3::new(i as f64 + b[0], j as f64 + b[1], k as f64 + b[2]);
                    if p.norm2() <= radius_cells * radius_cells {
                        out.push(p * a);
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn lammps_ball_has_10005_sites() {
        let m = crate::Material::silicate();
        assert_eq!(super::fcc_ball(super::equilibrium_distance(&m), 8.4).len(), 10_005);
    }
}
