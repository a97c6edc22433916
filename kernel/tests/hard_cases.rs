//! Hard cases stay finite and sane: very slow and very fast impacts, a contact at
//! exactly the break distance, a long resting run, and packings that overflow the
//! contact slots; bad scenes are refused with errors that name the field.

mod common;
use common::*;
use kernel::scene::Effect;
use kernel::{CpuSim, KernelError, Scene};

fn assert_finite(sim: &CpuSim) {
    for (k, ((x, v), w)) in sim.positions().iter().zip(sim.velocities()).zip(sim.angular_velocities()).enumerate() {
        assert!(x.is_finite() && v.is_finite() && w.is_finite(), "particle {k} not finite");
    }
    for q in sim.orientations() {
        assert!((q.norm() - 1.0).abs() < 1e-12, "orientation not unit: {}", q.norm());
    }
}

/// Body-frame contact pointers of the current state must stay unit vectors.
fn assert_unit_pointers(sim: &CpuSim, scene: &Scene) {
    let state = sim.final_state(scene);
    if let kernel::scene::InitialContacts::List(list) = state.initial_contacts {
        for c in list {
            for n in [c.n1.unwrap(), c.n2.unwrap()] {
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                assert!((len - 1.0).abs() < 1e-12, "pointer of {}-{} has length {len}", c.i, c.j);
            }
        }
    }
}

/// 1 mm/s: the pair snaps together (JKR pulls at δ = 0), sticks, and damps out. The
/// ledger error, against the largest kinetic energy (that of the snap, every step
/// recorded): measured 4.7 %.
#[test]
fn impact_at_1_mm_per_s_sticks_and_stays_sane() {
    let scene = head_on(1e-3, &full_model(), 3e-10);
    let mut sim = CpuSim::new(&scene).unwrap();
    let out = sim.run(20_000, 1, |_| {}).unwrap();
    assert_finite(&sim);
    assert_unit_pointers(&sim, &scene);
    assert_eq!(out.contacts, 1, "the pair must stick at 1 mm/s");
    let d = (sim.positions()[0] - sim.positions()[1]).norm();
    assert!(
        (d - d_eq()).abs() < 0.05 * sim.derived.pair.delta0,
        "not settled at equilibrium: d − d_eq = {:e}",
        d - d_eq()
    );
    assert!(out.energy_error_rel < 0.1, "ledger error {:.3e}", out.energy_error_rel);
}

/// 50 m/s: deep overlap (δ ≈ 200 δ0, still inside the solver's range), bounce, no NaN.
/// The contact lasts a few steps only, so the ledger error is large at the default dt
/// and falls with it: measured 26 %, 7.7 %, 2.2 % at dt = 3e-10, 1e-10, 3e-11 s
/// (first order: forming and breaking mid-step cost O(F v dt)).
#[test]
fn impact_at_50_m_per_s_bounces_and_stays_sane() {
    let error_at = |dt: f64| {
        let mut sim = CpuSim::new(&head_on(50.0, &full_model(), dt)).unwrap();
        let out = sim.run((6e-7 / dt) as u64, 1, |_| {}).unwrap();
        assert_finite(&sim);
        assert_eq!(out.contacts, 0);
        out.energy_error_rel
    };
    let (coarse, fine) = (error_at(3e-10), error_at(3e-11));
    assert!(coarse < 0.3 && fine < 0.03 && fine < coarse / 5.0, "ledger errors {coarse:.3e} → {fine:.3e}");
    let scene = head_on(50.0, &full_model(), 3e-10);
    let mut sim = CpuSim::new(&scene).unwrap();
    let mut max_overlap: f64 = 0.0;
    for _ in 0..2000 {
        sim.step().unwrap();
        let d = (sim.positions()[0] - sim.positions()[1]).norm();
        max_overlap = max_overlap.max(2.0 * R - d);
    }
    assert_finite(&sim);
    let ratio = max_overlap / sim.derived.pair.delta0;
    assert!(ratio > 50.0 && ratio < 1000.0, "max overlap {ratio:.1} δ0");
    assert_eq!(sim.contact_count(), 0, "50 m/s must bounce");
    let v = sim.velocities();
    assert!(v[0].x < 0.0 && v[1].x > 0.0, "moving apart after the bounce");
    assert!(sim.ledger_row().e_total.is_finite());
}

fn pair_at(distance: f64) -> Scene {
    let mut s = scene(&[[0.0, 0.0, 0.0], [distance, 0.0, 0.0]], &[], &[], &full_model(), 3e-10);
    s.initial_contacts = serde_json::from_value(serde_json::json!([{"i": 0, "j": 1}])).unwrap();
    s
}

/// A contact that sits exactly at the break distance keeps pulling (F = −5/9 F_c) and
/// is pulled back in; one beyond it is refused as an initial contact.
#[test]
fn contact_at_exactly_the_break_distance() {
    let k = kernel::Derived::new(&kernel::Material::silicate(), Default::default()).pair;
    // the representable distance closest to 2r + δ_c whose overlap is not below −δ_c
    let mut d = 2.0 * R + k.delta_c;
    while 2.0 * R - d < -k.delta_c {
        d = f64::from_bits(d.to_bits() - 1);
    }
    assert!((2.0 * R - d + k.delta_c).abs() < 1e-12 * k.delta_c);
    let scene = pair_at(d);
    let mut sim = CpuSim::new(&scene).unwrap();
    assert_eq!(sim.contact_count(), 1);
    sim.run(20_000, 1000, |_| {}).unwrap();
    assert_finite(&sim);
    assert_eq!(sim.contact_count(), 1, "pulled back, not broken");
    let gap = (sim.positions()[0] - sim.positions()[1]).norm();
    assert!((gap - d_eq()).abs() < 0.05 * k.delta0, "settles at equilibrium");
    match CpuSim::new(&pair_at(2.0 * R + k.delta_c * (1.0 + 1e-9))) {
        Err(KernelError::Invalid { field, message }) => {
            assert_eq!(field, "initial_contacts[0]");
            assert!(message.contains("break distance"), "{message}");
        }
        other => panic!("expected a refusal, got {:?}", other.err()),
    }
}

/// A resting 13-monomer cluster (a touch of agitation) for 1e6 steps: pointers stay
/// unit length, the orientation quaternions stay unit, nothing drifts. Tolerance of
/// the ledger: 1e-3 F_c δ_c (7.8e-21 J) over the whole run, about 1e-7 of the bound
/// potential energy.
#[test]
fn resting_cluster_for_a_million_steps() {
    let scene = agitated_ball(0.75, 1e-5, 4, &full_model(), 3e-10);
    let mut sim = CpuSim::new(&scene).unwrap();
    assert_eq!(sim.len(), 13);
    let x0 = sim.positions().to_vec();
    let spacing = |x: &[kernel::math::V3]| -> Vec<f64> {
        (0..x.len()).flat_map(|i| (i + 1..x.len()).map(move |j| (x[i] - x[j]).norm())).collect()
    };
    let out = sim.run(1_000_000, 10_000, |_| {}).unwrap();
    assert_finite(&sim);
    assert_unit_pointers(&sim, &scene);
    assert_eq!(out.contacts, out.ledger[0].contacts, "contacts changed");
    let fcdc = 7.7612e-18;
    let e0 = out.ledger[0].e_total;
    let worst = out.ledger.iter().map(|r| (r.e_total - e0).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-3 * fcdc, "ledger moved by {worst:e} J");
    // The cluster as a whole drifts with its (random) momentum; its shape must not.
    let (a, b) = (spacing(&x0), spacing(sim.positions()));
    let moved = a.iter().zip(&b).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
    assert!(moved < 1e-2 * 1.6627e-10, "a pair distance changed by {moved:e} m (> 0.01 δ0)");
}

/// More contacts than slots is an error naming the particle, not memory corruption.
#[test]
fn overfull_packing_is_a_clear_error() {
    // 20 monomers on a shell of radius 1.95 r around one: the centre touches all 20.
    let mut pos = vec![[0.0, 0.0, 0.0]];
    let n = 20;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    for k in 0..n {
        let z = 1.0 - 2.0 * (k as f64 + 0.5) / n as f64;
        let rho = (1.0 - z * z).sqrt();
        let phi = golden * k as f64;
        pos.push([1.95 * R * rho * phi.cos(), 1.95 * R * rho * phi.sin(), 1.95 * R * z]);
    }
    match CpuSim::new(&scene(&pos, &[], &[], &full_model(), 3e-10)) {
        Err(KernelError::ContactOverflow { particle, slots, .. }) => {
            assert_eq!((particle, slots), (0, 16));
        }
        other => panic!("expected ContactOverflow, got {:?}", other.err()),
    }
    // Formed during a run (no initial contacts): the same error from step().
    let mut s = scene(&pos, &[], &[], &full_model(), 3e-10);
    s.initial_contacts = serde_json::from_value(serde_json::json!("none")).unwrap();
    let mut sim = CpuSim::new(&s).unwrap();
    match sim.step() {
        Err(KernelError::ContactOverflow { particle: 0, slots: 16, step: 1 }) => {}
        other => panic!("expected ContactOverflow at step 1, got {other:?}"),
    }
}

#[test]
fn too_large_time_step_is_refused_with_the_limit() {
    let s = head_on(0.1, &full_model(), 4e-10);
    let err = CpuSim::new(&s).err().expect("dt 4e-10 > 0.05 T_s");
    let msg = err.to_string();
    assert!(msg.contains("3.91") && msg.contains("dt_s"), "{msg}");
    let mut ok = s.clone();
    ok.allow_large_dt = true;
    CpuSim::new(&ok).unwrap();
}

fn field_of(json: &str) -> String {
    match Scene::from_json(json).and_then(|s| CpuSim::new(&s).map(|_| ())) {
        Err(KernelError::Invalid { field, .. }) => field,
        Err(e) => panic!("unexpected error {e}"),
        Ok(()) => panic!("accepted: {json}"),
    }
}

/// Malformed scenes: the error names the field.
#[test]
fn malformed_scenes_name_the_field() {
    let p = r#""particles": {"positions_m": [[0,0,0],[1.3e-6,0,0]]}"#;
    assert_eq!(field_of(&format!(r#"{{{p}, "duration_s": 1e-9, "dt_s": "fast"}}"#)), "dt_s");
    assert_eq!(field_of(&format!(r#"{{{p}}}"#)), "scene");
    assert_eq!(field_of(&format!(r#"{{{p}, "duration_s": 1e-9, "dt_s": -1}}"#)), "dt_s");
    assert_eq!(field_of(&format!(r#"{{{p}, "duration_s": 1e-9, "effects": ["gravity"]}}"#)), "effects[0]");
    assert_eq!(field_of(&format!(r#"{{{p}, "duration_s": 1e-9, "bogus": 1}}"#)), "bogus");
    assert_eq!(
        field_of(
            r#"{"particles": {"positions_m": [[0,0,0]], "velocities_m_s": [[0,0,0],[1,0,0]]}, "duration_s": 1e-9}"#
        ),
        "particles.velocities_m_s"
    );
    assert_eq!(field_of(&format!(r#"{{{p}, "duration_s": 1e-9, "material": "tin"}}"#)), "material");
    assert_eq!(
        field_of(&format!(r#"{{{p}, "duration_s": 1e-9, "walls": [{{"point_m": [0,0,0], "normal": [0,0,1]}}]}}"#)),
        "walls"
    );
    assert_eq!(
        field_of(&format!(
            r#"{{{p}, "duration_s": 1e-9, "effects": ["viscous_damping"], "viscous_damping_kappa": 2}}"#
        )),
        "viscous_damping_kappa"
    );
    // a custom material is validated field by field
    let mut m = serde_json::to_value(kernel::Material::silicate()).unwrap();
    m["poisson_ratio"] = serde_json::json!(0.7);
    let json = format!(r#"{{{p}, "duration_s": 1e-9, "material": {m}}}"#);
    assert_eq!(field_of(&json), "material.poisson_ratio");
    let _ = Effect::Walls;
}

/// A monomer flung very far (a fragment at 1e200 m) does not break the cell list: the
/// cell count is bounded however large the extent.
#[test]
fn a_far_away_monomer_does_not_break_the_cell_list() {
    let mut pos: Vec<[f64; 3]> = kernel::builders::fcc_ball(d_eq(), 1.5).iter().map(|p| p.to_array()).collect();
    pos.push([1e200, -1e200, 1e200]);
    let mut sim = CpuSim::new(&scene(&pos, &[], &[], &full_model(), 3e-10)).unwrap();
    for _ in 0..10 {
        sim.step().unwrap();
    }
    assert_finite(&sim);
}
