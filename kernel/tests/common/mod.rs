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
    serde_json::from_value(serde_json::json!({
        "particles": {
            "positions_m": pos,
            "velocities_m_s": vel,
            "angular_velocities_rad_s": omega,
        },
        "effects": effects,
        "dt_s": dt,
        "duration_s": 0.0,
    }))
    .unwrap()
}

pub fn full_model() -> Vec<Effect> {
    kernel::scene::default_effects()
}

pub fn elastic_tangential() -> Vec<Effect> {
    vec![Effect::Sliding, Effect::Rolling, Effect::Twisting]
}

/// Two monomers on the x axis, just apart (gap 1e-3 r), approaching at relative speed v.
pub fn head_on(v: f64, effects: &[Effect], dt: f64) -> Scene {
    let x = R * (1.0 + 1e-3 * 0.5);
    scene(&[[-x, 0.0, 0.0], [x, 0.0, 0.0]], &[[0.5 * v, 0.0, 0.0], [-0.5 * v, 0.0, 0.0]], &[], effects, dt)
}

/// Whether a head-on pair sticks: run `time_s` and see whether the contact held.
pub fn sticks(v: f64, effects: &[Effect], dt: f64, time_s: f64) -> bool {
    let mut sim = CpuSim::new(&head_on(v, effects, dt)).unwrap();
    let steps = (time_s / dt) as u64;
    let mut touched = false;
    for _ in 0..steps {
        sim.step().unwrap();
        if sim.contact_count() > 0 {
            touched = true;
        } else if touched {
            return false;
        }
    }
    assert!(touched, "never touched at v = {v}");
    true
}

/// The sticking threshold by bisection on [lo, hi] to relative width `rel`.
pub fn threshold(effects: &[Effect], dt: f64, time_s: f64, mut lo: f64, mut hi: f64, rel: f64) -> f64 {
    assert!(sticks(lo, effects, dt, time_s), "sticks at the lower end {lo}");
    assert!(!sticks(hi, effects, dt, time_s), "bounces at the upper end {hi}");
    while hi - lo > rel * lo {
        let mid = 0.5 * (lo + hi);
        if sticks(mid, effects, dt, time_s) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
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
