//! The CPU backend's own checks: undeclared effects cost no state, and every SIMD path
//! gives the scalar bits.

use super::*;
use crate::model::Law;

fn scene(effects: &str, walls: &str) -> Scene {
    Scene::from_json(&format!(
        r#"{{"particles": {{"positions_m": [[0,0,0], [1.1998e-6,0,0]]}}, "duration_s": 0,
            "effects": {effects}, "walls": {walls}}}"#
    ))
    .unwrap()
}

/// An effect that is not declared has no buffers and no pass.
#[test]
fn undeclared_effects_cost_no_state() {
    let plain = CpuSim::new(&scene(r#"["sliding"]"#, "[]")).unwrap();
    assert!(plain.wall_contacts.is_empty() && plain.wall_force.is_empty() && plain.wall_torque.is_empty());
    assert_eq!(plain.model.viscous_damping_kappa, None);
    assert_eq!((plain.model.rolling, plain.model.twisting), (Law::Off, Law::Off));
    let walled = CpuSim::new(&scene(r#"["walls"]"#, r#"[{"point_m": [0,0,-1], "normal": [0,0,1]}]"#)).unwrap();
    assert_eq!(walled.wall_contacts.len(), 2);
    assert_eq!(walled.wall_force.len(), 2);
}

/// The predictor on every path gives the scalar loop's bits: random states whose
/// rotation per step spans 1e-9 to 1e-1 rad (both sides of the series' 1e-5 switch),
/// a count that leaves a remainder.
#[test]
fn every_simd_path_predicts_the_scalar_bits() {
    use crate::rng::Rng;
    let mut rng = Rng::new(3);
    let mut u = move || rng.uniform();
    let n = 2051;
    let mut v3 = |scale: f64| -> Vec<V3> {
        (0..n).map(|_| V3::new(u() - 0.5, u() - 0.5, u() - 0.5) * scale * 10f64.powf(-8.0 * u())).collect()
    };
    let (pos, vel, force, torque) = (v3(1e-5), v3(10.0), v3(1e-6), v3(1e-15));
    let omega = v3(3e8);
    let at_build: Vec<V3> = pos.iter().map(|p| *p * 0.999).collect();
    let quat: Vec<Quat> =
        (0..n).map(|k| Quat::from_rotation_vector(V3::new(k as f64, 1.0, -2.0) * 1e-3).normalized()).collect();
    let predict = Predict {
        vel: &vel,
        omega: &omega,
        force: &force,
        torque: &torque,
        at_build: &at_build,
        dt: 3e-10,
        half_dt2_m: 0.5 * 9e-20 / 2.0e-15,
        half_dt2_i: 0.5 * 9e-20 / 3.0e-28,
    };
    let run = |path: SimdPath| {
        let (mut ps, mut qs) = (pos.clone(), quat.clone());
        let worst = predict.chunk(path, 0, &mut ps, &mut qs);
        (format!("{ps:?}"), format!("{qs:?}"), worst.to_bits())
    };
    let reference = run(SimdPath::Scalar);
    for path in SimdPath::available() {
        assert!(run(path) == reference, "{}: the predictor differs from the scalar loop", path.name());
        eprintln!("{}: the scalar predictor's bits", path.name());
    }
    let angles: Vec<f64> = (0..n).map(|k| (omega[k] * 3e-10).norm()).collect();
    assert!(angles.iter().any(|&a| a < 1e-5) && angles.iter().any(|&a| a > 1e-5), "both branches taken");
}

/// Every SIMD path this machine has gives the scalar law's bits on random contacts
/// (each with its own two monomers): overlaps from past the break distance to 50 δ0,
/// random orientations, pointers tilted past the sliding and rolling limits, twists
/// past theirs, warm starts near and far, free entries in the store, a count that
/// leaves a remainder. Contacts, outputs, losses, the broken list: compared bit for
/// bit (Debug prints each f64 exactly), for several effect sets.
#[test]
fn every_simd_path_gives_the_scalar_bits_on_random_contacts() {
    use crate::rng::Rng;
    let effect_sets = [
        r#"["normal_damping", "sliding", "rolling", "twisting", "inelastic"]"#,
        r#"["sliding", "rolling", "twisting"]"#,
        r#"["normal_damping"]"#,
        r#"["sliding", "inelastic_sliding", "twisting"]"#,
        r#"["rolling", "inelastic_rolling", "twisting", "inelastic_twisting"]"#,
    ];
    for effects in effect_sets {
        let sim = CpuSim::new(&scene(effects, "[]")).unwrap();
        let (k, model, inertia, r) = (sim.derived.pair, sim.model, sim.derived.inertia, sim.derived.radius);
        let mut rng = Rng::new(7);
        let mut u = move || rng.uniform();
        let unit = |u: &mut dyn FnMut() -> f64| V3::new(u() - 0.5, u() - 0.5, u() - 0.5).normalized();
        let n_contacts = 2045;
        let (mut pos, mut quat, mut omega, mut torque) = (vec![], vec![], vec![], vec![]);
        let mut contacts = Vec::new();
        for c in 0..n_contacts {
            let n = unit(&mut u);
            let delta = -1.2 * k.delta_c + (50.0 * k.delta0 + 1.2 * k.delta_c) * u().powi(2);
            let xi = V3::new(u(), u(), u()) * 1e-5;
            pos.extend([xi, xi - n * (2.0 * r - delta)]);
            let qi = Quat::from_rotation_vector(unit(&mut u) * (3.0 * u())).normalized();
            let qj = Quat::from_rotation_vector(unit(&mut u) * (3.0 * u())).normalized();
            quat.extend([qi, qj]);
            omega.extend([unit(&mut u) * (1e6 * u()), unit(&mut u) * (1e6 * u())]);
            torque.extend([unit(&mut u) * (1e-16 * u()), unit(&mut u) * (1e-16 * u())]);
            let tilt = 3e-3 * u();
            let free = u() < 1.0 / 16.0;
            contacts.push(Contact {
                i: if free { EMPTY } else { 2 * c as u32 },
                j: 2 * c as u32 + 1,
                n1: qi.rotate_inverse((-n + unit(&mut u) * tilt).normalized()),
                n2: qj.rotate_inverse((n + unit(&mut u) * tilt).normalized()),
                twist: (u() - 0.5) * 2.4 * k.crit_twist,
                delta_prev: delta + (u() - 0.5) * 0.02 * k.delta0,
                normal_prev: (n + unit(&mut u) * 1e-3).normalized(),
                y_prev: match (u() * 3.0) as u32 {
                    0 => 0.0,
                    1 => 0.5 + 1.5 * u(),
                    // Near the root: the warm start converges or needs a step.
                    _ => crate::jkr::jkr_sqrt_radius_ratio(delta / k.delta0) * (1.0 + (u() - 0.5) * 1e-8),
                },
            });
        }
        let law = PairLaw { k, model, dt: 3e-10, inertia, pos: &pos, quat: &quat, omega: &omega, torque: &torque };
        let run = |path: SimdPath| {
            let mut cs = contacts.clone();
            let mut outs = vec![ContactOut::default(); cs.len()];
            let sums = law.chunk(path, Pass::Step, 0, &mut cs, &mut outs);
            (format!("{cs:?}"), format!("{outs:?}"), format!("{:?}", sums.diss), sums.broken, sums.contacts)
        };
        let reference = run(SimdPath::Scalar);
        if effects.contains("\"inelastic\"") {
            let d = crate::ledger::Dissipation::default();
            let booked = format!("{:?}", d);
            assert_ne!(reference.2, booked, "the full model books losses");
            assert!(!reference.3.is_empty() && reference.4 > 1000, "some break, most hold");
            let before = contacts.iter().filter(|c| c.i != EMPTY).count();
            assert_eq!(reference.3.len() + reference.4, before);
        }
        for path in SimdPath::available() {
            let got = run(path);
            assert!(got.0 == reference.0, "{}: contact state differs ({effects})", path.name());
            assert!(got.1 == reference.1, "{}: forces differ ({effects})", path.name());
            assert_eq!(got.2, reference.2, "{}: losses differ ({effects})", path.name());
            assert_eq!(got.3, reference.3, "{}: broken contacts differ ({effects})", path.name());
            assert_eq!(got.4, reference.4, "{}: contact count differs ({effects})", path.name());
            eprintln!("{}: the scalar bits ({effects})", path.name());
        }
    }
}
