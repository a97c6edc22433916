//! Scene-building helpers shared by the kernel's integration tests.
#![allow(dead_code)]

use kernel::builders::equilibrium_distance;
use kernel::scene::{Effect, Scene};
use kernel::{CpuSim, Material};

pub const R: f64 = 0.6e-6;

pub fn d_eq() -> f64 {
    equilibrium_distance(&Material::silicate())
}

/// A scene from particles (positions m, velocities m/s, angular velocities rad/s).
pub fn scene(pos: &[[f64; 3]], vel: &[[f64; 3]], omega: &[[f64; 3]], effects: &[Effect], dt: f64) -> Scene {
    let particles = kernel::scene::Particles {
        velocities_m_s: vel.to_vec(),
        angular_velocities_rad_s: omega.to_vec(),
        ..kernel::scene::Particles::at(pos.to_vec())
    };
    Scene { effects: effects.to_vec(), dt_s: dt, ..Scene::new(particles, 0.0) }
}

pub fn full_model() -> Vec<Effect> {
    kernel::scene::default_effects()
}

pub fn elastic_tangential() -> Vec<Effect> {
    vec![Effect::Sliding, Effect::Rolling, Effect::Twisting]
}

/// Two monomers on the x axis, just apart (gap 1e-3 r), approaching at relative speed v.
pub fn head_on(v: f64, effects: &[Effect], dt: f64) -> Scene {
    kernel::threshold::head_on(&kernel::Material::silicate(), v, effects, dt)
}

/// The sticking threshold (CPU) by bisection on [lo, hi] to relative width `rel`.
pub fn threshold(effects: &[Effect], dt: f64, time_s: f64, lo: f64, hi: f64, rel: f64) -> f64 {
    kernel::threshold::sticking_threshold(
        &kernel::Backend::Cpu,
        &kernel::Material::silicate(),
        effects,
        dt,
        time_s,
        (lo, hi),
        rel,
    )
    .unwrap()
    .unwrap_or_else(|| panic!("[{lo}, {hi}] m/s does not bracket the threshold"))
}

/// A small fcc cluster at equilibrium distance, agitated with seeded pseudo-random
/// velocities of rms `v_rms` and spins of rms `v_rms / r`.
pub fn agitated_ball(radius_cells: f64, v_rms: f64, seed: u64, effects: &[Effect], dt: f64) -> Scene {
    let pos: Vec<[f64; 3]> = kernel::builders::fcc_ball(d_eq(), radius_cells).iter().map(|p| p.to_array()).collect();
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut next = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    let vel: Vec<[f64; 3]> = pos.iter().map(|_| [next() * v_rms, next() * v_rms, next() * v_rms]).collect();
    let omega: Vec<[f64; 3]> =
        pos.iter().map(|_| [next() * v_rms / R, next() * v_rms / R, next() * v_rms / R]).collect();
    scene(&pos, &vel, &omega, effects, dt)
}

pub fn momentum(sim: &CpuSim) -> [f64; 3] {
    let m = sim.derived.mass;
    let mut p = [0.0; 3];
    for v in sim.velocities() {
        p[0] += m * v.x;
        p[1] += m * v.y;
        p[2] += m * v.z;
    }
    p
}

pub fn angular_momentum(sim: &CpuSim) -> [f64; 3] {
    let (m, i) = (sim.derived.mass, sim.derived.inertia);
    let mut l = [0.0; 3];
    for ((x, v), w) in sim.positions().iter().zip(sim.velocities()).zip(sim.angular_velocities()) {
        let c = x.cross(*v);
        l[0] += m * c.x + i * w.x;
        l[1] += m * c.y + i * w.y;
        l[2] += m * c.z + i * w.z;
    }
    l
}

/// Run Mesa's lavapipe inline (`kernel::gpu::LAVAPIPE_ENV`), as the binary does, before
/// the first GPU of a test program opens (the kernel itself sets no environment).
pub fn lavapipe_inline() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let (k, v) = kernel::gpu::LAVAPIPE_ENV;
        if std::env::var_os(k).is_none() {
            std::env::set_var(k, v);
        }
    });
}

/// The bits of a simulation's positions, velocities and angular velocities, and of every
/// ledger row's E_total of a run: what "the same bits" compares.
pub fn state_bits(sim: &CpuSim, ledger: &[kernel::LedgerRow]) -> (Vec<u64>, Vec<u64>) {
    let bits = sim
        .positions()
        .iter()
        .chain(sim.velocities())
        .chain(sim.angular_velocities())
        .flat_map(|v| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()])
        .collect();
    (bits, ledger.iter().map(|r| r.e_total.to_bits()).collect())
}
