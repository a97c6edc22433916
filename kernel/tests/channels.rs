//! Each inelastic channel alone (docs/physics.md §5, §11): two monomers in contact, spun
//! so that only one channel can dissipate; it books k·c per unit of displacement
//! beyond the limit, and nothing else books.

mod common;
use common::*;
use kernel::scene::Effect;
use kernel::{CpuSim, LedgerRow};

/// Tangential laws with their inelastic limits, no normal damping (so only the
/// channel under test can dissipate).
fn inelastic_no_damping() -> Vec<Effect> {
    vec![Effect::Sliding, Effect::Rolling, Effect::Twisting, Effect::Inelastic]
}

/// Run a spun pair until the spin has nearly stopped; return the last row and the
/// integrated relative rotation ∫(ω_i ∓ ω_j)·axis dt (sign −1: counter, +1: co-rotation).
fn spin_down(omega_i: [f64; 3], omega_j: [f64; 3], axis: [f64; 3], sign: f64, steps: u64) -> (LedgerRow, f64, CpuSim) {
    spin_down_dt(omega_i, omega_j, axis, sign, steps, 3e-10)
}

fn spin_down_dt(
    omega_i: [f64; 3],
    omega_j: [f64; 3],
    axis: [f64; 3],
    sign: f64,
    steps: u64,
    dt: f64,
) -> (LedgerRow, f64, CpuSim) {
    let d = d_eq();
    let scene = scene(&[[0.0, 0.0, 0.0], [d, 0.0, 0.0]], &[], &[omega_i, omega_j], &inelastic_no_damping(), dt);
    let mut sim = CpuSim::new(&scene).unwrap();
    let dt = sim.dt;
    let rel = |s: &CpuSim| {
        let w = s.angular_velocities();
        (w[0].x + sign * w[1].x) * axis[0] + (w[0].y + sign * w[1].y) * axis[1] + (w[0].z + sign * w[1].z) * axis[2]
    };
    let mut angle = 0.0;
    let mut before = rel(&sim);
    for _ in 0..steps {
        sim.step().unwrap();
        let after = rel(&sim);
        angle += 0.5 * dt * (before + after);
        before = after;
        assert_eq!(sim.contact_count(), 1, "the pair came apart");
    }
    (sim.ledger_row(), angle, sim)
}

/// §11: rolling one monomer a quarter turn against the other (relative rotation π/2)
/// dissipates E_roll = 6π²γRξ_c per unit m_r: 5.685e-15 J with m_r = 8.
#[test]
fn rolling_books_e_roll_per_quarter_turn() {
    let (row, angle, sim) = spin_down([0.0, 0.0, 2e7], [0.0, 0.0, -2e7], [0.0, 0.0, 1.0], -1.0, 12_000);
    assert!(row.e_rot < 1e-3 * 1.381e-13, "still spinning: {:e}", row.e_rot);
    assert_eq!((row.diss_sliding, row.diss_twisting, row.diss_contact), (0.0, 0.0, 0.0));
    let k = sim.derived.pair;
    let e_roll = 6.0 * std::f64::consts::PI.powi(2) * 0.020 * k.reduced_radius * k.crit_roll * 8.0;
    assert!((e_roll - 5.685e-15).abs() < 1e-3 * 5.685e-15);
    let quarter_turns = angle / std::f64::consts::FRAC_PI_2;
    assert!(quarter_turns > 20.0, "only {quarter_turns} quarter turns");
    let per_quarter = row.diss_rolling / quarter_turns;
    assert!(
        (per_quarter - e_roll).abs() < 0.01 * e_roll,
        "rolling booked {per_quarter:e} J per quarter turn, E_roll = {e_roll:e}"
    );
    // The energy went there: ledger closes (spin energy → rolling dissipation + spring).
    assert!((row.e_total - (1.381e-13 + row.u_normal)).abs() < 0.01 * 1.381e-13);
}

/// Twisting beyond φ_c books k_t φ_c per radian of relative spin about n_c (§5).
#[test]
fn twisting_books_k_t_phi_c_per_radian() {
    let (row, angle, sim) = spin_down([1e7, 0.0, 0.0], [-1e7, 0.0, 0.0], [1.0, 0.0, 0.0], -1.0, 12_000);
    assert!(row.e_rot < 1e-3 * 3.45e-14, "still spinning: {:e}", row.e_rot);
    assert_eq!((row.diss_sliding, row.diss_rolling, row.diss_contact), (0.0, 0.0, 0.0));
    let k = sim.derived.pair;
    let expected = k.k_twist * k.crit_twist * (angle - k.crit_twist);
    assert!((row.diss_twisting - expected).abs() < 0.01 * expected, "twisting {:e} vs {expected:e}", row.diss_twisting);
    // symmetric clamp: the held twist is within ±φ_c
    assert!(row.u_twist <= 0.5 * k.k_twist * k.crit_twist * k.crit_twist * (1.0 + 1e-12));
}

/// The twist clamp is symmetric: spinning the other way books the same.
#[test]
fn twisting_clamp_is_symmetric() {
    let (a, _, _) = spin_down([1e7, 0.0, 0.0], [-1e7, 0.0, 0.0], [1.0, 0.0, 0.0], -1.0, 3000);
    let (b, _, _) = spin_down([-1e7, 0.0, 0.0], [1e7, 0.0, 0.0], [1.0, 0.0, 0.0], -1.0, 3000);
    assert!(a.diss_twisting > 0.0);
    assert!(
        (a.diss_twisting - b.diss_twisting).abs() < 1e-9 * a.diss_twisting,
        "{} vs {}",
        a.diss_twisting,
        b.diss_twisting
    );
}

/// Co-rotation drives only the sliding spring; what sliding books is what the
/// mechanical energy lost (the pair ends up orbiting, as in the golden pair_slide), to
/// the integration error of §8: measured 7.8 %, 1.2 %, 0.42 % of the spin energy at dt = 3,
/// 1.5, 0.75 × 1e-10 s. Checked at 0.75e-10 s to 1 %, and that halving dt cuts it > 2.5×.
#[test]
fn sliding_books_what_is_lost() {
    let e0 = 1.381054183614564e-15;
    let u_normal0 = -1.4537 * 7.7612e-18;
    let error_at = |dt: f64| {
        let steps = (9e-7 / dt) as u64;
        let (row, _, _) = spin_down_dt([0.0, 0.0, 2e6], [0.0, 0.0, 2e6], [0.0, 0.0, 1.0], 1.0, steps, dt);
        assert_eq!((row.diss_rolling, row.diss_twisting, row.diss_contact), (0.0, 0.0, 0.0));
        assert!(row.diss_sliding > 0.5 * e0, "sliding booked only {:e}", row.diss_sliding);
        let mechanical = row.e_kin + row.e_rot + row.u_roll + row.u_slide + row.u_twist + row.u_normal;
        let lost = e0 + u_normal0 - mechanical;
        (row.diss_sliding - lost).abs() / e0
    };
    let (coarse, fine) = (error_at(1.5e-10), error_at(0.75e-10));
    assert!(fine < 0.01, "sliding booked {fine:.3e} of E more than was lost");
    assert!(coarse / fine > 2.5, "not converging at second order: {coarse:.3e} → {fine:.3e}");
}
