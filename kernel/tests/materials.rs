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
