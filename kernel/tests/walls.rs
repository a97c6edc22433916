//! Walls (docs/physics.md §6): the same JKR laws with reduced radius r, a fixed pointer on
//! the wall normal; moving walls do work that the ledger books as `work_wall`.

mod common;
use common::*;
use kernel::scene::{Effect, Scene, Wall};
use kernel::{CpuSim, Derived, Material, TwistModulus};

fn on_wall(v_z: f64, effects: &[Effect], dt: f64, wall_velocity: [f64; 3]) -> Scene {
    let mut effects = effects.to_vec();
    effects.push(Effect::Walls);
    let mut s = scene(&[[0.0, 0.0, R * (1.0 + 1e-3)]], &[[0.0, 0.0, -v_z]], &[], &effects, dt);
    s.walls = vec![Wall { point_m: [0.0; 3], normal: [0.0, 0.0, 1.0], velocity_m_s: wall_velocity }];
    s
}

fn sticks_to_wall(v: f64, dt: f64) -> bool {
    let mut sim = CpuSim::new(&on_wall(v, &[], dt, [0.0; 3])).unwrap();
    let mut touched = false;
    for _ in 0..(100e-9 / dt) as u64 {
        sim.step().unwrap();
        if sim.contact_count() > 0 {
            touched = true;
        } else if touched {
            return false;
        }
    }
    assert!(touched);
    true
}

/// A monomer against a wall, normal force only: the JKR energy balance with the wall
/// constants (F_c and δ_c of R = r) and the full monomer mass gives
/// v* = √(2 · 0.93550 F_c δ_c(wall) / m) = 0.1235 m/s.
#[test]
fn wall_sticking_threshold_matches_energy_balance() {
    let d = Derived::new(&Material::silicate(), TwistModulus::Reduced);
    let w = d.wall;
    let u = |y: f64| kernel::jkr::jkr_potential_ratio(y) * w.f_c * w.delta_c;
    let analytic = (2.0 * (u(kernel::jkr::Y_BREAK) - u(kernel::jkr::jkr_sqrt_radius_ratio(0.0))) / d.mass).sqrt();
    assert!((analytic - 0.1235).abs() < 1e-3, "{analytic}");
    let (mut lo, mut hi) = (0.08, 0.2);
    assert!(sticks_to_wall(lo, 1e-11) && !sticks_to_wall(hi, 1e-11));
    while hi - lo > 1e-4 * lo {
        let mid = 0.5 * (lo + hi);
        if sticks_to_wall(mid, 1e-11) {
            lo = mid
        } else {
            hi = mid
        }
    }
    let v = 0.5 * (lo + hi);
    assert!((v - analytic).abs() < 0.01 * analytic, "measured {v}, analytic {analytic}");
}

/// A monomer stuck to a wall that starts to move: the wall drags it along; the ledger
/// closes with the wall's work included, to the integration error (the sudden start
/// rings the sliding spring): measured 0.75 % at dt = 3e-10 s, 0.12 % at 1e-10 s (5.1 %
/// and 1.5 %, first order, when the work was booked with the end-of-step force).
#[test]
fn moving_wall_work_closes_the_ledger() {
    let run = |dt: f64| {
        let full: Vec<Effect> = full_model();
        let settle = (1.5e-6 / dt) as u64;
        let mut sim = CpuSim::new(&on_wall(0.01, &full, dt, [0.0, 0.0, 0.0])).unwrap();
        sim.run(settle, 100, |_| {}).unwrap();
        let mut state = sim.final_state(&on_wall(0.01, &full, dt, [0.0; 3]));
        state.walls[0].velocity_m_s = [0.05, 0.0, 0.02];
        state.walls[0].point_m = [-0.05 * state.start_time_s, 0.0, -0.02 * state.start_time_s];
        let mut moving = CpuSim::new(&state).unwrap();
        let x0 = moving.positions()[0];
        let steps = (6e-6 / dt) as u64;
        let out = moving.run(steps, 10, |_| {}).unwrap();
        assert_eq!(out.contacts, 1, "still stuck");
        assert!(out.ledger.last().unwrap().work_wall > 0.0, "the wall did no work");
        // Dragged along (it oscillates about the wall's velocity on the sliding spring).
        let moved = moving.positions()[0] - x0;
        let t = steps as f64 * dt;
        assert!((moved.x - 0.05 * t).abs() < 0.01 * 0.05 * t && (moved.z - 0.02 * t).abs() < 0.01 * 0.02 * t);
        out.energy_error_rel
    };
    let (coarse, fine) = (run(3e-10), run(1e-10));
    eprintln!("moving wall: ledger error {coarse:.3e} at 3e-10 s, {fine:.3e} at 1e-10 s");
    assert!(coarse < 0.02 && fine < 0.003, "ledger errors {coarse:.3e} (3e-10 s), {fine:.3e} (1e-10 s)");
}

/// Spinning on a wall (rolling and sliding against it) books into `wall`, nothing into
/// the pair channels, and the ledger closes to the integration error (measured 5.7 %
/// at 3e-10 s, 0.6 % at 1e-10 s). A rolling correction moves the particle's pointer
/// alone (the wall's is fixed); the sliding anchor moves with the contact point, or
/// every rolling correction would stretch the sliding spring (53 % error before).
#[test]
fn rolling_on_a_wall_books_wall_losses() {
    let mut effects = vec![Effect::Sliding, Effect::Rolling, Effect::Twisting, Effect::Inelastic, Effect::Walls];
    effects.sort();
    let mut s = scene(&[[0.0, 0.0, R - 1e-10]], &[], &[[3e6, 0.0, 0.0]], &effects, 3e-10);
    s.walls = vec![Wall { point_m: [0.0; 3], normal: [0.0, 0.0, 1.0], velocity_m_s: [0.0; 3] }];
    let mut sim = CpuSim::new(&s).unwrap();
    let out = sim.run(5000, 10, |_| {}).unwrap();
    let last = out.ledger.last().unwrap();
    assert!(last.diss_wall > 0.2 * out.ledger[0].kinetic(), "wall booked {:e}", last.diss_wall);
    assert_eq!((last.diss_rolling, last.diss_sliding, last.diss_twisting), (0.0, 0.0, 0.0));
    assert!(out.energy_error_rel < 0.1, "ledger error {:.3e}", out.energy_error_rel);
}

/// Global viscous damping (§7): v ← (1−κ)v each step, the removed energy booked.
#[test]
fn viscous_damping_books_what_it_removes() {
    let mut s = scene(&[[0.0; 3]], &[[0.3, 0.0, 0.0]], &[[0.0, 1e5, 0.0]], &[Effect::ViscousDamping], 3e-10);
    s.viscous_damping_kappa = Some(1e-3);
    let mut sim = CpuSim::new(&s).unwrap();
    let out = sim.run(1000, 100, |_| {}).unwrap();
    let expected_v = 0.3 * (1.0f64 - 1e-3).powi(1000);
    assert!((sim.velocities()[0].x - expected_v).abs() < 1e-12, "{} vs {expected_v}", sim.velocities()[0].x);
    let (first, last) = (&out.ledger[0], out.ledger.last().unwrap());
    let removed = first.kinetic() - last.kinetic();
    assert!((last.diss_viscous - removed).abs() < 1e-12 * first.kinetic());
    assert!(out.energy_error_rel < 1e-12);
}

/// Compaction's controls (static compaction, docs/physics.md §9): a wall whose speed changes
/// mid-run stays where it was, drags a stuck monomer at the new speed, reports the
/// load the monomer puts on it (pressing: > 0), and when the walls are taken away the
/// ledger books what their contacts held, so E_total is the same before and after.
#[test]
fn walls_change_speed_report_their_load_and_can_be_removed() {
    let dt = 1e-10;
    let full = full_model();
    let mut sim = CpuSim::new(&on_wall(0.01, &full, dt, [0.0; 3])).unwrap();
    sim.run((1.5e-6 / dt) as u64, 100, |_| {}).unwrap();
    let (p0, n0) = sim.wall_plane(0);
    assert_eq!(n0.to_array(), [0.0, 0.0, 1.0]);
    sim.set_wall_velocity(0, kernel::math::V3::new(0.04, 0.0, 0.0));
    assert_eq!(sim.wall_plane(0).0, p0, "a new speed does not move the wall");
    let x0 = sim.positions()[0];
    let steps = (4e-6 / dt) as u64;
    let mut e_total = Vec::new();
    sim.run(steps, 10, |row| e_total.push(row.e_total)).unwrap();
    let moved = sim.positions()[0] - x0;
    let t = steps as f64 * dt;
    assert!((moved.x - 0.04 * t).abs() < 0.02 * 0.04 * t, "dragged {:e} m, wall {:e} m", moved.x, 0.04 * t);
    assert!((sim.wall_plane(0).0.x - p0.x - 0.04 * t).abs() < 1e-12 * t);
    // Resting on the wall, adhesion balanced by compression: the load is small.
    let f_c = Derived::new(&Material::silicate(), TwistModulus::Reduced).wall.f_c;
    assert!(sim.wall_load(0).abs() < 0.05 * f_c, "resting load {:e}", sim.wall_load(0));
    // Push the monomer into the wall: the load is positive and grows with it.
    let load_at = |z: f64| {
        let mut s = on_wall(0.0, &full, dt, [0.0; 3]);
        s.particles.positions_m[0][2] = z;
        let mut sim = CpuSim::new(&s).unwrap();
        sim.step().unwrap();
        sim.wall_load(0)
    };
    let (light, hard) = (load_at(R * 0.998), load_at(R * 0.995));
    assert!(light > 0.0 && hard > light, "loads {light:e}, {hard:e}");
    // Remove the wall: the monomer is free, the ledger still closes.
    let before = sim.ledger_row();
    sim.remove_walls();
    let after = sim.ledger_row();
    let pot = |r: &kernel::LedgerRow| r.u_normal + r.u_roll + r.u_slide + r.u_twist;
    let held = pot(&before) - pot(&after);
    let scale = before.u_normal.abs() + before.e_total.abs();
    assert!(held.abs() > 1e-3 * scale, "the wall contact held nothing: {held:e}");
    assert!((after.diss_wall - before.diss_wall - held).abs() < 1e-12 * scale, "booked as wall losses");
    assert!((after.e_total - before.e_total).abs() < 1e-12 * scale, "{} -> {}", before.e_total, after.e_total);
    sim.run(1000, 100, |_| {}).unwrap();
    assert_eq!(sim.contact_count(), 0, "no wall left to touch");
    assert!(e_total.len() > 2);
}
