//! The built-in materials validated one by one (issue 42), as silicate is in
//! `physics.rs`: water ice (Wada et al. 2007/2009) at its own scale, 0.1 µm monomers. Its
//! two-monomer sticking threshold against its JKR energy balance, what the viscoelastic
//! time does to it, its step limit, and the energy ledger of an aggregate collision.

use kernel::aggregate::bam;
use kernel::builders::equilibrium_distance;
use kernel::collision::{self, CollisionSpec, Orientation, StopRule, Thresholds};
use kernel::material::Derived;
use kernel::scene::{Effect, MaterialSpec};
use kernel::{Backend, Material, TwistModulus};

/// The head-on threshold with normal forces alone: v* = √(2 (U_n(−δ_c) − U_n(0)) / μ)
/// (docs/physics.md §11), from the material's own constants.
fn analytic_threshold(m: &Material) -> f64 {
    let d = Derived::new(m, TwistModulus::Reduced);
    let u = |y: f64| kernel::jkr::jkr_potential_ratio(y) * d.pair.f_c * d.pair.delta_c;
    (2.0 * (u(kernel::jkr::Y_BREAK) - u(kernel::jkr::jkr_sqrt_radius_ratio(0.0))) / (d.mass / 2.0)).sqrt()
}

fn threshold(m: &Material, effects: &[Effect], dt: f64, time_s: f64, (lo, hi): (f64, f64)) -> f64 {
    kernel::threshold::sticking_threshold(&Backend::Cpu, m, effects, dt, time_s, (lo, hi), 1e-3)
        .unwrap()
        .unwrap_or_else(|| panic!("{}: [{lo}, {hi}] m/s does not bracket the threshold", m.name))
}

/// Undamped, two ice monomers stick below their JKR energy balance's v* (5.95 m/s for
/// 0.1 µm ice: 54 times silicate's 0.1101 m/s), converged in dt; Gundlach & Blum's
/// surface energy raises it by (0.19/0.1)^(5/6) = 1.707 (v* ∝ γ^(5/6) at fixed r, ρ, E*:
/// F_c δ_c ∝ γ a0² ∝ γ^(5/3)).
#[test]
fn two_ice_monomers_stick_below_their_jkr_threshold() {
    let ratio = analytic_threshold(&Material::ice_gundlach2015()) / analytic_threshold(&Material::ice());
    assert!((ratio - 1.9f64.powf(5.0 / 6.0)).abs() < 1e-9, "{ratio}");
    for (m, want) in [(Material::ice(), 5.954), (Material::ice_gundlach2015(), 10.17)] {
        let analytic = analytic_threshold(&m);
        eprintln!("{}: analytic v* = {analytic:.4} m/s", m.name);
        assert!((analytic / want - 1.0).abs() < 1e-3, "{}: {analytic}", m.name);
        let v = threshold(&m, &[], 2e-12, 4e-9, (0.5 * analytic, 1.5 * analytic));
        eprintln!("{}: measured v* = {v:.4} m/s at dt 2e-12 s", m.name);
        assert!((v / analytic - 1.0).abs() < 0.01, "{}: {v} vs {analytic}", m.name);
    }
}

/// The viscoelastic time matters: with silicate's (fitted for 0.6 µm monomers) two ice
/// monomers stick at 300 m/s, nearly critically damped; with ice's own (silicate's
/// damping ratio kept) their threshold is a few times the undamped one, as silicate's
/// damped threshold (0.41 m/s) is of its undamped 0.11 m/s.
#[test]
fn the_viscoelastic_time_sets_the_damped_ice_threshold() {
    let ice = Material::ice();
    let silicates = Material { viscoelastic_time_s: 1.25e-11, ..ice.clone() };
    let damped = [Effect::NormalDamping];
    assert!(
        kernel::threshold::sticks(&Backend::Cpu, &silicates, 300.0, &damped, 2e-13, 2e-10).unwrap(),
        "with silicate's T_vis ice sticks at 300 m/s"
    );
    let v = threshold(&ice, &damped, 2e-12, 4e-9, (5.0, 60.0));
    let undamped = analytic_threshold(&ice);
    eprintln!("ice, damped (T_vis {:e} s): v* = {v:.3} m/s, {:.2} × undamped", ice.viscoelastic_time_s, v / undamped);
    // The damping ratio kept, the damped threshold is the same multiple of the undamped
    // one as silicate's: 0.41 / 0.1101 = 3.72 (measured here: 22.1 / 5.95 = 3.72).
    assert!((v / undamped / (0.41 / 0.1101) - 1.0).abs() < 0.03, "{v}");
}

/// The step limit is the material's own 0.05 T_s: 7.2e-11 s for ice (silicate's
/// 3.9e-10 s), and a scene over it is refused, naming the limit.
#[test]
fn ice_has_its_own_step_limit() {
    let ice = Material::ice();
    let d = Derived::new(&ice, TwistModulus::Reduced);
    let t_s = 2.0 * std::f64::consts::PI * (d.mass / d.pair.k_slide).sqrt();
    assert!((t_s / 1.4453e-9 - 1.0).abs() < 1e-3, "T_s = {t_s:e}");
    assert!((d.max_dt_s() - 0.05 * t_s).abs() < 1e-20);
    let over = kernel::threshold::head_on(&ice, 1.0, &[], 1e-10);
    let e = Backend::Cpu.create(&over).err().expect("dt 1e-10 s is over ice's limit");
    assert!(e.to_string().contains("dt"), "{e}");
    assert!(Backend::Cpu.create(&kernel::threshold::head_on(&ice, 1.0, &[], 5e-11)).is_ok());
}

/// An ice aggregate collision (BAM, 1.6 µm, about 150 monomers each, all effects) keeps
/// its energy ledger within the default tolerance at the material's own step, as
/// silicate's do; and the viscoelastic time decides its outcome at a higher speed.
#[test]
fn an_ice_aggregate_collision_keeps_its_ledger() {
    let ice = Material::ice();
    let (r, d) = (ice.radius_m, equilibrium_distance(&ice));
    let agg = |seed| {
        let p = bam::BamParams { p1: 1.0, p2: 0.3, migration: bam::Migration::Random, diameter_m: 1.6e-6, seed };
        bam::generate(r, d, p).0
    };
    let (a, b) = (agg(1), agg(2));
    eprintln!("ice BAM: {} and {} monomers", a.len(), b.len());
    assert!(a.len() > 30 && b.len() > 30);
    let spec = CollisionSpec { orientation: Orientation::Random, seed: 3, ..CollisionSpec::head_on(5.0) };
    let mut prep = collision::prepare(&a, &b, &spec).unwrap();
    prep.scene.material = MaterialSpec::Named("ice".into());
    prep.scene.dt_s = 5e-11;
    let rule = StopRule::with_max_time(3e-7);
    let (run, _) =
        collision::run(&Backend::Cpu, &prep, &collision::RunSettings::new(&rule, &Thresholds::default(), 100)).unwrap();
    let err = kernel::ledger::energy_error_rel(&run.ledger);
    eprintln!(
        "ice 5 m/s: {:?}, γ {:.3}, ledger error {err:.2e}, {} steps",
        run.analysis.outcome, run.analysis.gamma, run.steps
    );
    assert!(err < wire::accuracy::DEFAULT_ENERGY_TOLERANCE, "{err}");
    assert!(run.touched_at_s.is_some());
    // At 160 m/s (dt 5e-12 s): with ice's T_vis the pair fragments (γ 0.60), with
    // silicate's it sticks (γ 1.000). Measured at 80 / 160 / 320 m/s: γ 0.997 / 0.599 /
    // 0.062 with ice's, 1.000 / 1.000 / 0.588 with silicate's.
    let gamma_with = |t_vis: f64| {
        let mut p = collision::prepare(&a, &b, &CollisionSpec { velocity_m_s: 160.0, ..spec }).unwrap();
        p.scene.material = MaterialSpec::Custom(Material { viscoelastic_time_s: t_vis, ..ice.clone() });
        p.scene.dt_s = 5e-12;
        let settings = collision::RunSettings::new(&rule, &Thresholds::default(), 100);
        let (run, _) = collision::run(&Backend::Cpu, &p, &settings).unwrap();
        assert!(kernel::ledger::energy_error_rel(&run.ledger) < 0.01);
        (run.analysis.outcome, run.analysis.gamma)
    };
    let (own, silicates) = (gamma_with(ice.viscoelastic_time_s), gamma_with(1.25e-11));
    eprintln!("160 m/s: {own:?} with ice's T_vis, {silicates:?} with silicate's");
    assert!(own.1 < 0.8 && own.0 == wire::Outcome::Fragmentation, "{own:?}");
    assert!(silicates.1 > 0.99 && silicates.0 == wire::Outcome::Sticking, "{silicates:?}");
}

/// Two ice monomers at their equilibrium distance, counter-spun about `axis` at ω each
/// (tangential laws with their limits, no normal damping, so only the channel the spin
/// drives dissipates), run until the spin has nearly stopped. The last ledger row, the
/// integrated relative rotation ∫(ω_i − ω_j)·axis dt, the initial spin energy and the
/// contact constants.
fn ice_spin_down(
    axis: [f64; 3],
    omega: f64,
    steps: u64,
) -> (kernel::LedgerRow, f64, f64, kernel::material::ContactConstants) {
    ice_spin(axis, [omega, -omega], steps, 5e-11).0
}

/// As `ice_spin_down` with spins `omega` (rad/s, monomer 0 and 1 about `axis`) and step
/// `dt`; also the ledger row of t = 0.
#[allow(clippy::type_complexity)]
fn ice_spin(
    axis: [f64; 3],
    omega: [f64; 2],
    steps: u64,
    dt: f64,
) -> ((kernel::LedgerRow, f64, f64, kernel::material::ContactConstants), kernel::LedgerRow) {
    let ice = Material::ice();
    let d = equilibrium_distance(&ice);
    let w = |s: f64| [s * axis[0], s * axis[1], s * axis[2]];
    let particles = kernel::scene::Particles {
        angular_velocities_rad_s: vec![w(omega[0]), w(omega[1])],
        ..kernel::scene::Particles::at(vec![[0.0, 0.0, 0.0], [d, 0.0, 0.0]])
    };
    let scene = kernel::Scene {
        effects: vec![Effect::Sliding, Effect::Rolling, Effect::Twisting, Effect::Inelastic],
        dt_s: dt,
        material: MaterialSpec::Named("ice".into()),
        ..kernel::Scene::new(particles, 0.0)
    };
    let mut sim = kernel::CpuSim::new(&scene).unwrap();
    let (e0, first) = (sim.kinetic_energy(), sim.ledger_row());
    let rel = |s: &kernel::CpuSim| {
        let w = s.angular_velocities();
        (w[0].x - w[1].x) * axis[0] + (w[0].y - w[1].y) * axis[1] + (w[0].z - w[1].z) * axis[2]
    };
    let (mut angle, mut before) = (0.0, rel(&sim));
    for _ in 0..steps {
        sim.step().unwrap();
        let after = rel(&sim);
        angle += 0.5 * sim.dt * (before + after);
        before = after;
        assert_eq!(sim.contact_count(), 1, "the pair came apart");
    }
    ((sim.ledger_row(), angle, e0, sim.derived.pair), first)
}

/// docs/physics.md §11 for ice: rolling one monomer a quarter turn around the other
/// dissipates E_roll = 6π²γRξ_c (Dominik & Tielens 1997; ice's stiffness modifiers are 1):
/// 2.369e-16 J with γ 0.1 J/m², R = r/2 = 0.05 µm, ξ_c 8 Å, 24 times less than
/// silicate's 5.685e-15 J (whose m_r is 8). Spun with 30 quarter turns' worth of energy.
#[test]
fn ice_rolling_books_e_roll_per_quarter_turn() {
    let ice = Material::ice();
    let e_roll = 6.0 * std::f64::consts::PI.powi(2) * ice.surface_energy_j_m2 * 0.5 * ice.radius_m * 8e-10;
    assert!((e_roll / 2.3687e-16 - 1.0).abs() < 1e-3, "{e_roll:e}");
    let inertia = Derived::new(&ice, TwistModulus::Reduced).inertia;
    let omega = (30.0 * e_roll / inertia).sqrt();
    let steps = (2.5 * 30.0 * std::f64::consts::FRAC_PI_2 / (omega * 5e-11)) as u64;
    let (row, angle, e0, k) = ice_spin_down([0.0, 0.0, 1.0], omega, steps);
    assert!((k.crit_roll - 8e-10).abs() < 1e-22, "ξ_c {:e}", k.crit_roll);
    assert!(row.e_rot < 1e-3 * e0, "still spinning: {:e} of {e0:e} J", row.e_rot);
    assert_eq!((row.diss_sliding, row.diss_twisting, row.diss_contact), (0.0, 0.0, 0.0));
    let quarter_turns = angle / std::f64::consts::FRAC_PI_2;
    assert!(quarter_turns > 20.0, "only {quarter_turns} quarter turns");
    let per_quarter = row.diss_rolling / quarter_turns;
    eprintln!(
        "ice: rolling booked {per_quarter:.4e} J per quarter turn ({quarter_turns:.1} of them), E_roll {e_roll:.4e}"
    );
    assert!((per_quarter / e_roll - 1.0).abs() < 0.01, "{per_quarter:e} vs {e_roll:e}");
    // Where the spin energy went: into rolling (and the spring it leaves loaded).
    let closed = row.diss_rolling + row.u_roll + row.e_kin + row.e_rot;
    assert!((closed / e0 - 1.0).abs() < 0.01, "{closed:e} of {e0:e} J accounted for");
}

/// Twisting ice beyond its critical angle φ_c = 1/(16π) books k_t φ_c per radian of
/// relative spin about the line of centres (§5), with ice's own k_t.
#[test]
fn ice_twisting_books_k_t_phi_c_per_radian() {
    let ice = Material::ice();
    let d = Derived::new(&ice, TwistModulus::Reduced);
    let (k_t, phi_c) = (d.pair.k_twist, d.pair.crit_twist);
    assert!((phi_c - 1.0 / (16.0 * std::f64::consts::PI)).abs() < 1e-15, "φ_c {phi_c}");
    let omega = (30.0 * k_t * phi_c / d.inertia).sqrt();
    let steps = (2.5 * 30.0 / (omega * 5e-11)) as u64;
    let (row, angle, e0, _) = ice_spin_down([1.0, 0.0, 0.0], omega, steps);
    assert!(row.e_rot < 1e-3 * e0, "still spinning: {:e} of {e0:e} J", row.e_rot);
    assert_eq!((row.diss_sliding, row.diss_rolling, row.diss_contact), (0.0, 0.0, 0.0));
    let expected = k_t * phi_c * (angle - phi_c);
    eprintln!(
        "ice: twisting booked {:.4e} J over {angle:.2} rad, k_t φ_c (θ − φ_c) = {expected:.4e}",
        row.diss_twisting
    );
    assert!((row.diss_twisting / expected - 1.0).abs() < 0.01, "{:e} vs {expected:e}", row.diss_twisting);
    assert!(row.u_twist <= 0.5 * k_t * phi_c * phi_c * (1.0 + 1e-12), "the held twist is within ±φ_c");
}

/// Co-rotation drives only the sliding spring: what sliding books is what the mechanical
/// energy lost, to the integration error of §8, as for silicate (`channels.rs`) at the
/// same fraction of the material's sliding period T_s (ice's is 1.45e-9 s, silicate's
/// 7.8e-9 s), with the same spin energy in units of the sliding limit's ½ k_s ζ_c², for
/// the same number of periods (115).
#[test]
fn ice_sliding_books_what_is_lost() {
    let ice = Material::ice();
    let d = Derived::new(&ice, TwistModulus::Reduced);
    let t_s = 2.0 * std::f64::consts::PI * (d.mass / d.pair.k_slide).sqrt();
    let limit = |d: &Derived| 0.5 * d.pair.k_slide * d.pair.crit_slide * d.pair.crit_slide;
    let silicate = Derived::new(&Material::silicate(), TwistModulus::Reduced);
    let e_spin = 1.381054183614564e-15 / limit(&silicate) * limit(&d);
    let omega = (e_spin / d.inertia).sqrt();
    let error_at = |dt_over_t_s: f64| {
        let dt = dt_over_t_s * t_s;
        let ((row, _, e0, _), first) = ice_spin([0.0, 0.0, 1.0], [omega, omega], (115.0 * t_s / dt) as u64, dt);
        assert_eq!((row.diss_rolling, row.diss_twisting, row.diss_contact), (0.0, 0.0, 0.0));
        assert!(row.diss_sliding > 0.5 * e0, "sliding booked only {:e} of {e0:e} J", row.diss_sliding);
        let mechanical = |r: &kernel::LedgerRow| r.e_kin + r.e_rot + r.u_roll + r.u_slide + r.u_twist + r.u_normal;
        (row.diss_sliding - (mechanical(&first) - mechanical(&row))).abs() / e0
    };
    // silicate's 1.5e-10 and 0.75e-10 s of its T_s
    let (coarse, fine) = (error_at(1.5e-10 / 7.8e-9), error_at(0.75e-10 / 7.8e-9));
    eprintln!(
        "ice: sliding booked what was lost to {coarse:.2e} / {fine:.2e} of E at dt {:.2e} / {:.2e} s",
        1.5e-10 / 7.8e-9 * t_s,
        0.75e-10 / 7.8e-9 * t_s
    );
    assert!(fine < 0.01, "sliding booked {fine:.3e} of E more than was lost");
    assert!(coarse / fine > 2.5, "not converging at second order: {coarse:.3e} → {fine:.3e}");
}
