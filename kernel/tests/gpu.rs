//! The GPU backend against the CPU reference (issue 7). Runs on whatever Vulkan adapter
//! the machine has (lavapipe in CI; `BOUNCEMAP_ADAPTER` picks one): a missing adapter
//! fails these tests, it does not skip them.

use kernel::gpu::{Gpu, GpuSim, Precision};
use kernel::{Backend, CpuSim, Engine, Scene};

mod common;
use common::*;

fn gpu() -> Gpu {
    lavapipe_inline();
    Gpu::open(std::env::var("BOUNCEMAP_ADAPTER").ok().as_deref())
        .expect("a Vulkan adapter (CI installs Mesa's lavapipe: mesa-vulkan-drivers)")
}

fn modes(g: &Gpu) -> Vec<Precision> {
    let m: Vec<Precision> = Precision::ALL.into_iter().filter(|p| g.supports(*p)).collect();
    assert!(m.contains(&Precision::F32), "every adapter runs f32");
    m
}

/// Deviations of a GPU run from the CPU run of the same scene after `steps` steps.
/// (The two ledger errors are for the printed report.)
#[derive(Debug)]
#[allow(dead_code)]
struct Dev {
    /// max |Δx| / r
    pos: f64,
    /// max |Δv| / max |v|
    vel: f64,
    /// |ΔE_total| / max kinetic energy of the run, over the recorded rows
    ledger: f64,
    /// the GPU run's own ledger error (as `energy_error_rel`)
    gpu_energy_error: f64,
    cpu_energy_error: f64,
    contacts: (usize, usize),
}

fn deviation(g: &Gpu, p: Precision, scene: &Scene, steps: u64, record: u64) -> Dev {
    let mut cpu = CpuSim::new(scene).unwrap();
    let mut gs = GpuSim::new(g, scene, p).unwrap();
    let a = kernel::engine::run_scene(&mut cpu, steps, record, |_| {}).unwrap();
    let b = kernel::engine::run_scene(&mut gs, steps, record, |_| {}).unwrap();
    let kin = a.ledger.iter().map(|r| r.kinetic()).fold(0.0, f64::max);
    let ledger = a.ledger.iter().zip(&b.ledger).map(|(x, y)| (x.e_total - y.e_total).abs()).fold(0.0, f64::max) / kin;
    let (sa, sb) = (cpu.snapshot().unwrap(), gs.snapshot().unwrap());
    let vmax = sa.vel.iter().map(|v| v.norm()).fold(0.0, f64::max);
    let pos = sa.pos.iter().zip(&sb.pos).map(|(x, y)| (*x - *y).norm()).fold(0.0, f64::max) / R;
    let vel = sa.vel.iter().zip(&sb.vel).map(|(x, y)| (*x - *y).norm()).fold(0.0, f64::max) / vmax;
    Dev {
        pos,
        vel,
        ledger,
        gpu_energy_error: b.energy_error_rel,
        cpu_energy_error: a.energy_error_rel,
        contacts: (a.contacts, b.contacts),
    }
}

/// Tolerances per mode after N steps, for positions (|Δx|/r), velocities (|Δv|/max|v|)
/// and the ledger (|ΔE_total|/max kinetic energy). f64 differs from the CPU only by
/// summation order (measured ≤ 3e-10 in velocity); mixed and f32 carry f32 round-off
/// in the contact forces (measured on lavapipe, pair: 6e-5 / 2.4e-4 in position,
/// 6e-4 in velocity; cluster: 3e-7 / 1.2e-6 in position, 0.02 / 0.17 in the ledger,
/// where the agitated cluster's velocities are chaotic, 8 % / 15 % apart after 2000
/// steps). The bounds are those figures with a margin of about 10.
fn tolerances(p: Precision, scene: &str) -> (f64, f64, f64) {
    match (p, scene) {
        (Precision::F64, _) => (1e-12, 1e-8, 1e-9),
        (Precision::Mixed, "pair") => (1e-3, 1e-2, 1e-2),
        (Precision::F32, "pair") => (2e-3, 1e-2, 1e-2),
        (Precision::Mixed, _) => (1e-5, 0.5, 0.2),
        (Precision::F32, _) => (2e-5, 1.0, 1.0),
    }
}

fn check_parity(name: &str, scene: &Scene, steps: u64) {
    let g = gpu();
    let mut report = Vec::new();
    for p in modes(&g) {
        let d = deviation(&g, p, scene, steps, 100);
        let (tx, tv, tl) = tolerances(p, name);
        eprintln!("{name} {p:?}: {d:?}");
        if !(d.pos <= tx && d.vel <= tv && d.ledger <= tl && d.contacts.0 == d.contacts.1) {
            report.push(format!("{name} {p:?}: {d:?} beyond ({tx:e}, {tv:e}, {tl:e})"));
        }
    }
    assert!(report.is_empty(), "{}", report.join("\n"));
}

/// Two monomers meeting head-on at 0.5 m/s (they bounce) in every mode.
#[test]
fn parity_pair_every_mode() {
    check_parity("pair", &head_on(0.5, &full_model(), 3e-10), 4000);
}

/// An agitated 43-monomer fcc cluster with the full model in every mode.
#[test]
fn parity_cluster_every_mode() {
    check_parity("cluster", &agitated_ball(1.5, 0.02, 3, &full_model(), 3e-10), 2000);
}

/// A small collision (CPE 6 µm, φ 0.5, about 60 monomers each): every mode gives the
/// outcome, γ and γ₂ of the CPU run.
#[test]
fn parity_collision_every_mode() {
    use kernel::aggregate::cpe;
    use kernel::collision::{self, CollisionSpec, StopRule, Thresholds};
    let m = kernel::Material::silicate();
    let d = kernel::builders::equilibrium_distance(&m);
    let (a, b) = (cpe::generate(m.radius_m, d, 6e-6, Some(0.5), 1), cpe::generate(m.radius_m, d, 6e-6, Some(0.5), 2));
    let g = gpu();
    for v in [0.5, 30.0] {
        let prep = collision::prepare(&a, &b, &CollisionSpec::head_on(v)).unwrap();
        let rule = StopRule::with_max_time(prep.default_max_time_s().min(3e-6));
        let th = Thresholds::default();
        let (cpu, _) =
            collision::run(&kernel::Backend::Cpu, &prep, &collision::RunSettings::new(&rule, &th, 200)).unwrap();
        for p in modes(&g) {
            let backend = Backend::Gpu { gpu: g.clone(), precision: p };
            let (run, sim) = collision::run(&backend, &prep, &collision::RunSettings::new(&rule, &th, 200)).unwrap();
            let (x, y) = (&cpu.analysis, &run.analysis);
            eprintln!(
                "v {v} {p:?}: outcome {:?}/{:?} γ {}/{} γ₂ {}/{} stop {:?}/{:?} steps {}/{}",
                x.outcome,
                y.outcome,
                x.gamma,
                y.gamma,
                x.gamma2,
                y.gamma2,
                cpu.stop_reason,
                run.stop_reason,
                cpu.steps,
                run.steps
            );
            assert_eq!(sim.info().precision, p);
            assert_eq!(x.outcome, y.outcome, "v {v} {p:?}");
            assert!((x.gamma - y.gamma).abs() < 0.02 && (x.gamma2 - y.gamma2).abs() < 0.02, "v {v} {p:?}: γ, γ₂");
        }
    }
}

/// The same run twice on one adapter gives the same bits, in every mode.
#[test]
fn runs_are_deterministic() {
    let g = gpu();
    let scene = agitated_ball(1.5, 0.05, 9, &full_model(), 3e-10);
    for p in modes(&g) {
        let run = || {
            let mut s = GpuSim::new(&g, &scene, p).unwrap();
            s.advance(1500, 100).unwrap();
            serde_json::to_string(&s.final_state(&scene).unwrap()).unwrap()
        };
        assert_eq!(run(), run(), "{p:?} differs between two runs");
    }
}

/// The WGSL twins of the contact laws against the Rust functions on random inputs:
/// f64 to round-off, f32 modes to f32 round-off. The solver is judged by its residual
/// |δ(y)/δ0 − input| (y itself is ill-conditioned at the break point, where dy/dδ is
/// infinite); the other laws are evaluated at the GPU's y, to 1e-12 (f64) or 1e-4
/// (f32) of their scale.
#[test]
fn wgsl_twins_match_the_rust_laws() {
    use kernel::jkr::*;
    use kernel::laws::{alpha, damping_coefficient, pair_potentials};
    use kernel::math::V3;
    let g = gpu();
    let scene = head_on(1.0, &full_model(), 3e-10);
    let cpu = CpuSim::new(&scene).unwrap();
    let (k, model) = (cpu.derived.pair, cpu.model);
    let mut rng = kernel::rng::Rng::new(7);
    let cases = 4096;
    let mut input = Vec::with_capacity(cases * 12);
    for c in 0..cases {
        // δ/δ0 from the break point to deep overlap, guesses cold and warm
        let rel = DELTA_RATIO_BREAK + (200.0 - DELTA_RATIO_BREAK) * rng.uniform().powi(3);
        let guess = if c % 2 == 0 { 0.0 } else { Y_BREAK + 3.0 * rng.uniform() };
        input.push(rel);
        input.push(guess);
        for _ in 0..9 {
            input.push(2.0 * rng.uniform() - 1.0);
        }
        input.push((rng.uniform() - 0.5) * 2.0 * k.crit_twist);
    }
    for p in modes(&g) {
        let out = kernel::gpu::eval_twins(&g, &cpu.derived, &model, p, &input).unwrap();
        let (ty, tf) = if p == Precision::F64 { (1e-13, 1e-12) } else { (1e-5, 1e-4) };
        let u_scale = k.f_c * k.delta_c;
        for c in 0..cases {
            let i = &input[c * 12..c * 12 + 12];
            let o = &out[c * 12..c * 12 + 12];
            let y = o[0];
            let residual = (jkr_delta_ratio(y) - i[0]).abs() / i[0].abs().max(1.0);
            assert!(residual <= ty, "{p:?} case {c}: solver residual {residual:e} at δ/δ0 = {}", i[0]);
            let v3 = |a: &[f64]| V3::new(a[0], a[1], a[2]);
            let (n, d, m) = (v3(&i[2..5]), v3(&i[5..8]), v3(&i[8..11]));
            let pot = pair_potentials(&k, &model, y, n.normalized(), d.normalized(), m.normalized(), i[11]);
            let checks = [
                ("force ratio", o[1], jkr_force_ratio(y), jkr_force_ratio(y).abs().max(1.0)),
                ("potential ratio", o[2], jkr_potential_ratio(y), jkr_potential_ratio(y).abs().max(1.0)),
                ("alpha", o[3], alpha(n, d), alpha(n, d).abs()),
                ("damping", o[4], damping_coefficient(&k, &model, y), damping_coefficient(&k, &model, y)),
                ("u normal", o[5], pot.normal, pot.normal.abs().max(u_scale)),
                ("u roll", o[6], pot.roll, pot.roll.abs().max(u_scale)),
                ("u slide", o[7], pot.slide, pot.slide.abs().max(u_scale)),
                ("u twist", o[8], pot.twist, pot.twist.abs().max(u_scale)),
            ];
            for (what, gpu_v, cpu_v, scale) in checks {
                let tol = tf;
                // α blows up where n ∥ d; f32 loses it there first: skip the ill-conditioned.
                if what == "alpha" && cpu_v.abs() > 1e3 {
                    continue;
                }
                assert!(
                    (gpu_v - cpu_v).abs() <= tol * scale,
                    "{p:?} case {c} {what}: wgsl {gpu_v:e} rust {cpu_v:e} (inputs {i:?})"
                );
            }
        }
    }
}

/// Each effect set compiles its own pipelines once: a second scene with the same set
/// reuses them; an effect that is off is absent from the composed source.
#[test]
fn pipelines_are_specialised_and_cached_by_effect_set() {
    use kernel::scene::Effect;
    let g = gpu();
    let base = g.cached_pipelines();
    let elastic = head_on(1.0, &[Effect::Sliding], 3e-10);
    GpuSim::new(&g, &elastic, Precision::F32).unwrap();
    GpuSim::new(&g, &head_on(2.0, &[Effect::Sliding], 3e-10), Precision::F32).unwrap();
    assert_eq!(g.cached_pipelines(), base + 1, "same effect set: one compile");
    GpuSim::new(&g, &head_on(1.0, &full_model(), 3e-10), Precision::F32).unwrap();
    assert_eq!(g.cached_pipelines(), base + 2, "another effect set: its own pipelines");
    let cpu = CpuSim::new(&elastic).unwrap();
    let src = kernel::gpu::source(&cpu.derived, &cpu.model, 3e-10, Precision::F32, 0);
    for off in [
        "const ROLLING: u32 = 0u;",
        "const TWISTING: u32 = 0u;",
        "const DAMPING: u32 = 0u;",
        "const VISCOUS: bool = false;",
    ] {
        assert!(src.contains(off), "{off} missing from the composed source");
    }
    assert!(src.contains("const SLIDING: u32 = 1u;"), "elastic sliding on");
}

/// What the GPU backend refuses, it refuses by name: an array no number of bindings of
/// the adapter's size holds (a binding limit forced down to 256 bytes: the ledger rows
/// are not split), and an adapter that does not exist. Walls it runs (issue 18).
#[test]
fn refusals_name_the_reason() {
    let g = gpu();
    let walled = Scene::from_json(
        r#"{"particles": {"positions_m": [[0,0,0]]}, "duration_s": 0, "effects": ["walls"],
            "walls": [{"point_m": [0,0,-1e-6], "normal": [0,0,1]}]}"#,
    )
    .unwrap();
    assert!(GpuSim::new(&g, &walled, Precision::F32).is_ok(), "walls run on the GPU");
    match GpuSim::new(&g.with_binding_limit(256), &walled, Precision::F32) {
        Err(kernel::KernelError::Invalid { field, message }) => {
            assert_eq!(field, "particles.positions_m");
            assert!(message.contains("ledger") && message.contains("256 bytes"), "{message}");
        }
        other => panic!("expected a refusal, got {:?}", other.err()),
    }
    lavapipe_inline();
    let bad = Gpu::open(Some("no such adapter")).err().expect("no adapter matches");
    assert!(bad.to_string().contains("matches no adapter"), "{bad}");
}

/// Arrays split across bindings (issue 18): with bindings forced down to 128 KiB, an
/// agitated 459-monomer fcc cluster's contact state, forces and losses each take
/// several bindings (lavapipe allows 32 storage bindings per stage, which bounds how
/// many), and the run gives the bits of the unsplit one in every mode; so does a cake
/// in six walls under 40 KiB (its wall contacts split too, in f64). The ledger rows
/// (32 KiB) are never split.
#[test]
fn split_bindings_give_the_unsplit_bits_every_mode() {
    let g = gpu();
    let ball = agitated_ball(3.0, 0.05, 4, &full_model(), 3e-10);
    let cake = cake_in_six_walls();
    for (name, scene, limit) in [("cluster", &ball, 128 << 10), ("cake", &cake, 40 << 10)] {
        let small = g.with_binding_limit(limit);
        for p in modes(&g) {
            let run = |gpu: &Gpu| {
                let mut s = GpuSim::new(gpu, scene, p).unwrap();
                let rows = s.advance(500, 100).unwrap();
                (serde_json::to_string(&s.final_state(scene).unwrap()).unwrap(), rows, s.bindings())
            };
            let (whole, whole_rows, b1) = run(&g);
            let (split, split_rows, b2) = run(&small);
            let n = scene.particles.positions_m.len();
            eprintln!(
                "{name} {p:?}: {n} monomers, {} contacts, {b1} bindings unsplit, {b2} split",
                whole_rows.last().unwrap().contacts
            );
            assert!(b2 > b1, "{name} {p:?}: arrays split ({b1} → {b2} bindings)");
            assert_eq!(whole_rows, split_rows, "{name} {p:?}: the ledger");
            assert!(whole == split, "{name} {p:?}: the split run's state differs");
        }
    }
}

/// The hard cases of the kernel issue in every mode (docs/physics.md §11, hard_cases.rs).
#[test]
fn hard_cases_every_mode() {
    let g = gpu();
    for p in modes(&g) {
        // 1 mm/s: snaps together, sticks, settles at the equilibrium distance.
        // Every step recorded (on the GPU), as the CPU test: the snap's kinetic energy
        // is the scale of the ledger error (CPU: 4.7 %).
        let mut s = GpuSim::new(&g, &head_on(1e-3, &full_model(), 3e-10), p).unwrap();
        let mut rows = vec![s.ledger_row().unwrap()];
        rows.extend(s.advance(20_000, 1).unwrap());
        let err = kernel::ledger::energy_error_rel(&rows);
        let snap = s.snapshot().unwrap();
        let dist = (snap.pos[0] - snap.pos[1]).norm();
        let contacts = rows.last().unwrap().contacts;
        eprintln!("{p:?} 1 mm/s: contacts {contacts} d − d_eq {:e} ledger error {err:.3e}", dist - d_eq());
        assert_eq!(contacts, 1, "{p:?}: 1 mm/s must stick");
        assert!((dist - d_eq()).abs() < 0.05 * s.derived.pair.delta0, "{p:?}: settled at {:e}", dist - d_eq());
        assert!(err < 0.1, "{p:?}: ledger error {err}");
        // 50 m/s: deep overlap, bounce, nothing non-finite.
        let mut s = GpuSim::new(&g, &head_on(50.0, &full_model(), 3e-10), p).unwrap();
        let mut rows = vec![s.ledger_row().unwrap()];
        rows.extend(s.advance(2000, 1).unwrap());
        let err = kernel::ledger::energy_error_rel(&rows);
        let snap = s.snapshot().unwrap();
        let contacts = rows.last().unwrap().contacts;
        eprintln!("{p:?} 50 m/s: contacts {contacts} ledger error {err:.3e} (CPU 26 %)");
        assert_eq!(contacts, 0, "{p:?}: 50 m/s must bounce");
        assert!(snap.vel[0].x < 0.0 && snap.vel[1].x > 0.0, "{p:?}: moving apart");
        assert!(err < 0.3, "{p:?}: ledger error {err}");
        // More contacts than slots formed in a run: the CPU's error, naming the monomer.
        let mut pos = vec![[0.0, 0.0, 0.0]];
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        for k in 0..20 {
            let z = 1.0 - 2.0 * (k as f64 + 0.5) / 20.0;
            let rho = (1.0 - z * z).sqrt();
            let phi = golden * k as f64;
            pos.push([1.95 * R * rho * phi.cos(), 1.95 * R * rho * phi.sin(), 1.95 * R * z]);
        }
        let mut sc = scene(&pos, &[], &[], &full_model(), 3e-10);
        sc.initial_contacts = serde_json::from_value(serde_json::json!("none")).unwrap();
        let mut s = GpuSim::new(&g, &sc, p).unwrap();
        match s.advance(1, 0) {
            Err(kernel::KernelError::ContactOverflow { particle: 0, slots: 16, step: 1 }) => {}
            other => panic!("{p:?}: expected ContactOverflow at step 1, got {other:?}"),
        }
        // A monomer far away (1 m) does not break the hash grid.
        let mut s = GpuSim::new(
            &g,
            &scene(&[[0.0, 0.0, 0.0], [d_eq(), 0.0, 0.0], [1.0, 0.0, 0.0]], &[], &[], &full_model(), 3e-10),
            p,
        )
        .unwrap();
        s.advance(100, 0).unwrap();
        assert_eq!(s.contact_pairs().unwrap(), vec![(0, 1)], "{p:?}");
    }
}

/// A contact exactly at the break distance keeps pulling and is pulled back to the
/// equilibrium in f64 and mixed (the geometry is f64 in both). In f32 the distance
/// 2r + δ_c is not representable that finely (ulp 1.1e-13 m at 1.2e-6 m against
/// δ_c ≈ 1e-10 m, 0.1 %): measured, f32 holds it too; asserted for every mode.
#[test]
fn contact_at_the_break_distance_every_mode() {
    let g = gpu();
    let k = kernel::Derived::new(&kernel::Material::silicate(), Default::default()).pair;
    let mut d = 2.0 * R + k.delta_c;
    while 2.0 * R - d < -k.delta_c {
        d = f64::from_bits(d.to_bits() - 1);
    }
    let mut s = scene(&[[0.0, 0.0, 0.0], [d, 0.0, 0.0]], &[], &[], &full_model(), 3e-10);
    s.initial_contacts = serde_json::from_value(serde_json::json!([{"i": 0, "j": 1}])).unwrap();
    for p in modes(&g) {
        let mut sim = GpuSim::new(&g, &s, p).unwrap();
        sim.advance(20_000, 0).unwrap();
        let pairs = sim.contact_pairs().unwrap();
        let snap = sim.snapshot().unwrap();
        let gap = (snap.pos[0] - snap.pos[1]).norm();
        eprintln!("{p:?}: contacts {pairs:?}, d − d_eq = {:e} m", gap - d_eq());
        assert_eq!(pairs, vec![(0, 1)], "{p:?}: pulled back, not broken");
        assert!((gap - d_eq()).abs() < 0.05 * k.delta0, "{p:?}: settles at equilibrium ({:e})", gap - d_eq());
    }
}

/// The twin of `pair_contact` (the whole contact law of a step: break test, JKR,
/// damping, inelastic sliding and rolling corrections, twist, forces and torques,
/// losses) against the Rust function on random contacts: overlaps from beyond the
/// break distance to 50 δ0, random orientations, pointers off their fresh directions
/// by up to 3e-3 (enough to pass the sliding and rolling limits), random spins. Errors
/// relative to each output's scale (F_c, F_c r, ζ… ) or its own size if larger. f64: to
/// 1e-9 (measured 1.8e-11). mixed and f32 (f32 contact math): to 1e-2, the inelastic
/// losses to 2e-2 (measured 1.1e-2): the sliding spring acts on n1 − n2 of two unit
/// pointers, which past the limit differ by ζ_c/r ≈ 1e-4, so f32's 6e-8 on each
/// pointer is ~1e-3 of the sliding force and torque. Cases where the two sides took a
/// different branch (a limit hit by one and not the other at f32 round-off) are left
/// out, at most 5 %.
#[test]
fn wgsl_pair_contact_matches_the_rust_law() {
    use kernel::math::{Quat, V3};
    let g = gpu();
    let cpu = CpuSim::new(&head_on(1.0, &full_model(), 3e-10)).unwrap();
    let (k, model, inertia) = (cpu.derived.pair, cpu.model, cpu.derived.inertia);
    let mut rng = kernel::rng::Rng::new(11);
    let mut unit = || {
        let v = V3::new(rng.uniform() - 0.5, rng.uniform() - 0.5, rng.uniform() - 0.5);
        v.normalized()
    };
    let mut vals = Vec::new();
    let mut rng2 = kernel::rng::Rng::new(12);
    let cases = 4096;
    for _ in 0..cases {
        let n = unit();
        let mut u = || rng2.uniform();
        let delta = -1.2 * k.delta_c + (50.0 * k.delta0 + 1.2 * k.delta_c) * u().powi(2);
        let dvec = n * (2.0 * R - delta);
        let qi = Quat::from_rotation_vector(unit() * (3.0 * u())).normalized();
        let qj = Quat::from_rotation_vector(unit() * (3.0 * u())).normalized();
        let tilt = 3e-3 * u();
        let n1 = qi.rotate_inverse((-n + unit() * tilt).normalized());
        let n2 = qj.rotate_inverse((n + unit() * tilt).normalized());
        let w = unit() * (1e6 * u());
        let t = unit() * (1e-16 * u());
        let mut case = Vec::with_capacity(32);
        case.extend(dvec.to_array());
        case.extend(qi.to_array());
        case.extend(qj.to_array());
        case.extend(w.to_array());
        case.extend(t.to_array());
        case.extend(n1.to_array());
        case.extend(n2.to_array());
        case.push((u() - 0.5) * 2.4 * k.crit_twist);
        case.push(delta + (u() - 0.5) * 0.02 * k.delta0);
        case.extend((n + unit() * 1e-3).normalized().to_array());
        case.push(if u() < 0.5 { 0.0 } else { 0.5 + 1.5 * u() });
        case.push(2.0 * R - dvec.norm());
        case.extend([0.0; 2]);
        vals.push(case);
    }
    let input: Vec<f64> = vals.iter().flatten().copied().collect();
    let scales = {
        let mut s = [1.0; 27];
        for (i, x) in s.iter_mut().enumerate() {
            *x = match i {
                1..=3 => k.f_c,
                4..=9 => k.f_c * R,
                16 => k.crit_twist,
                17 => k.delta0,
                22..=26 => k.f_c * k.delta_c,
                _ => 1.0,
            };
        }
        s
    };
    for p in modes(&g) {
        let out = kernel::gpu::eval_pair_twin(&g, &cpu.derived, &model, p, &input).unwrap();
        let tol = if p == Precision::F64 { 1e-9 } else { 1e-2 };
        let (mut skipped, mut worst, mut worst_at) = (0, 0.0f64, (0, 0));
        for (c, case) in vals.iter().enumerate() {
            let rust = kernel::laws::pair_contact_flat(&k, &model, 3e-10, inertia, case);
            let wgsl = &out[c * 32..c * 32 + 27];
            // A different branch: alive or not, or a limit that only one side hit.
            let branch = |o: &[f64]| (o[0] > 0.5, o[23] > 0.0, o[24] > 0.0, o[25] > 0.0);
            if branch(&rust) != branch(wgsl) {
                assert!(p != Precision::F64, "f64 case {c} took another branch: {rust:?} vs {wgsl:?}");
                skipped += 1;
                continue;
            }
            for q in 0..27 {
                // Relative to the output's scale or its own size, whichever is larger.
                let e = (rust[q] - wgsl[q]).abs() / scales[q].max(rust[q].abs());
                if e > worst {
                    worst = e;
                    worst_at = (c, q);
                }
                // The inelastic losses k ζ_c (|ζ| − ζ_c) cancel when |ζ| is just past
                // the limit: f32 keeps them to 2e-2 of F_c δ_c (measured 1.1e-2).
                let tol = if p != Precision::F64 && (23..=25).contains(&q) { 2e-2 } else { tol };
                assert!(e <= tol, "{p:?} case {c} output {q}: rust {:e} wgsl {:e} (inputs {case:?})", rust[q], wgsl[q]);
            }
        }
        eprintln!(
            "{p:?}: worst {worst:.2e} of scale (case, output {worst_at:?}), {skipped} of {cases} on another branch"
        );
        assert!(skipped * 20 <= cases, "{p:?}: {skipped} cases on another branch");
    }
}

/// The twin of `wall_contact` (issue 18's first piece: the wall law in WGSL, beside the
/// Rust one) against the Rust function on random wall contacts: overlaps from beyond the
/// break distance to 50 δ0 (the wall's constants, reduced radius r), random walls and
/// orientations, the pointer tilted off −normal by up to 3e-3 (past the rolling limit),
/// anchors off the contact point by up to 3 ζ_c (past the sliding limit), twists past
/// theirs, random spins. Each output relative to its scale (F_c, F_c r, r, F_c δ_c) or
/// its own size: f64 to 1e-9, mixed and f32 to 1e-2 (the inelastic loss to 2e-2, as for
/// pairs); cases where the two took another branch (a limit hit by one side at f32
/// round-off) are left out, at most 5 %. Some cases of every branch are asserted.
#[test]
fn wgsl_wall_contact_matches_the_rust_law() {
    use kernel::math::{Quat, V3};
    use kernel::rng::Rng;
    fn unit(rng: &mut Rng) -> V3 {
        V3::new(rng.uniform() - 0.5, rng.uniform() - 0.5, rng.uniform() - 0.5).normalized()
    }
    let g = gpu();
    let cpu = CpuSim::new(&head_on(1.0, &full_model(), 3e-10)).unwrap();
    let (w, model, inertia) = (cpu.derived.wall, cpu.model, cpu.derived.inertia);
    let mut rng = Rng::new(21);
    let mut vals = Vec::new();
    let cases = 4096;
    for _ in 0..cases {
        let normal = unit(&mut rng);
        let a = unit(&mut rng);
        let in_plane = (a - normal * a.dot(normal)).normalized();
        let other = normal.cross(in_plane);
        let q = Quat::from_rotation_vector(unit(&mut rng) * (3.0 * rng.uniform())).normalized();
        let delta = -1.2 * w.delta_c + (50.0 * w.delta0 + 1.2 * w.delta_c) * rng.uniform().powi(2);
        let rel = normal * (R - delta) + in_plane * (1e-6 * rng.uniform());
        let n1w = (-normal + unit(&mut rng) * (3e-3 * rng.uniform())).normalized();
        let slide = (in_plane * (rng.uniform() - 0.5) + other * (rng.uniform() - 0.5)) * (6.0 * w.crit_slide);
        let mut case = Vec::with_capacity(25);
        case.extend(rel.to_array());
        case.extend(q.to_array());
        case.extend((unit(&mut rng) * (1e6 * rng.uniform())).to_array());
        case.extend((unit(&mut rng) * (1e-16 * rng.uniform())).to_array());
        case.extend(normal.to_array());
        case.extend(q.rotate_inverse(n1w).to_array());
        case.extend((rel + n1w * R + slide).to_array());
        case.push((rng.uniform() - 0.5) * 2.4 * w.crit_twist);
        case.push(delta + (rng.uniform() - 0.5) * 0.02 * w.delta0);
        case.push(R - rel.dot(normal));
        vals.push(case);
    }
    let input: Vec<f64> = vals.iter().flatten().copied().collect();
    let scale = |q: usize| match q {
        1..=3 => w.f_c,
        4..=6 => w.f_c * R,
        7..=9 => 1.0,
        10..=12 => R,
        13 => w.crit_twist,
        14 => w.delta0,
        _ => w.f_c * w.delta_c,
    };
    // Every branch is met on the Rust side: broken, held, past each limit.
    let rust: Vec<[f64; 20]> =
        vals.iter().map(|c| kernel::laws::wall_contact_flat(&w, &model, 3e-10, inertia, c)).collect();
    let broken = rust.iter().filter(|o| o[0] < 0.5).count();
    let slid = vals
        .iter()
        .zip(&rust)
        .filter(|(c, o)| o[0] > 0.5 && (o[10] - c[19]).abs() + (o[11] - c[20]).abs() + (o[12] - c[21]).abs() > 0.0)
        .count();
    eprintln!("{broken} of {cases} broke, {slid} moved their anchor (sliding or rolling limit)");
    assert!(broken > 50 && slid > 50 && cases - broken > 2000, "the cases cover every branch");
    for p in modes(&g) {
        let out = kernel::gpu::eval_wall_twin(&g, &cpu.derived, &model, p, &input).unwrap();
        let tol = if p == Precision::F64 { 1e-9 } else { 1e-2 };
        let (mut skipped, mut worst, mut worst_at) = (0, 0.0f64, (0, 0));
        for (c, rust) in rust.iter().enumerate() {
            let wgsl = &out[c * 25..c * 25 + 20];
            // A different branch: alive or not, or a limit only one side hit (the anchor
            // moved, or the twist was clamped).
            let branch = |o: &[f64], c: &[f64]| {
                (o[0] > 0.5, (o[10] - c[19]).abs() > 1e-3 * w.crit_slide, o[13].abs() >= w.crit_twist * (1.0 - 1e-6))
            };
            if branch(rust, &vals[c]) != branch(wgsl, &vals[c]) {
                assert!(p != Precision::F64, "f64 case {c} took another branch: {rust:?} vs {wgsl:?}");
                skipped += 1;
                continue;
            }
            for q in 0..20 {
                let e = (rust[q] - wgsl[q]).abs() / scale(q).max(rust[q].abs());
                if e > worst {
                    worst = e;
                    worst_at = (c, q);
                }
                let tol = if p != Precision::F64 && q == 15 { 2e-2 } else { tol };
                assert!(
                    e <= tol,
                    "{p:?} case {c} output {q}: rust {:e} wgsl {:e} (inputs {:?})",
                    rust[q],
                    wgsl[q],
                    vals[c]
                );
            }
        }
        eprintln!(
            "{p:?}: worst {worst:.2e} of scale (case, output {worst_at:?}), {skipped} of {cases} on another branch"
        );
        assert!(skipped * 20 <= cases, "{p:?}: {skipped} cases on another branch");
    }
}

/// Deviations of a GPU run with walls from the CPU run: positions (|Δx|/r), velocities
/// (|Δv|/max|v|), the ledger (|ΔE_total|/max kinetic energy), the loads (|ΔF|/F_c)
/// and the wall channels (|Δ(diss_wall − work_wall)|/max kinetic energy).
#[derive(Debug, Default)]
struct WallDev {
    pos: f64,
    vel: f64,
    ledger: f64,
    load: f64,
    /// |Δ Σ loads| / Σ |loads| (the cake's total push on its box)
    total_load: f64,
    wall_books: f64,
    cpu_energy_error: f64,
    gpu_energy_error: f64,
}

impl WallDev {
    fn worst(&mut self, o: &WallDev) {
        self.pos = self.pos.max(o.pos);
        self.vel = self.vel.max(o.vel);
        self.ledger = self.ledger.max(o.ledger);
        self.load = self.load.max(o.load);
        self.total_load = self.total_load.max(o.total_load);
        self.wall_books = self.wall_books.max(o.wall_books);
        self.cpu_energy_error = self.cpu_energy_error.max(o.cpu_energy_error);
        self.gpu_energy_error = self.gpu_energy_error.max(o.gpu_energy_error);
    }
}

/// Run `steps` on both engines (a row every 100) and compare them.
fn wall_stage(cpu: &mut dyn Engine, gpu: &mut dyn Engine, steps: u64, walls: usize) -> WallDev {
    let a = kernel::engine::run_scene(cpu, steps, 100, |_| {}).unwrap();
    let b = kernel::engine::run_scene(gpu, steps, 100, |_| {}).unwrap();
    let kin = a.ledger.iter().map(|r| r.kinetic()).fold(1e-300, f64::max);
    let over_rows = |f: &dyn Fn(&kernel::LedgerRow) -> f64| {
        a.ledger.iter().zip(&b.ledger).map(|(x, y)| (f(x) - f(y)).abs()).fold(0.0, f64::max) / kin
    };
    let (sa, sb) = (cpu.snapshot().unwrap(), gpu.snapshot().unwrap());
    let vmax = sa.vel.iter().map(|v| v.norm()).fold(1e-300, f64::max);
    // Loads relative to the wall's pull-off force F_c (a monomer at rest on a wall
    // puts almost none on it: adhesion and compression cancel).
    let f_c = cpu.derived().wall.f_c;
    let (mut load, mut sums) = (0.0f64, [0.0f64; 3]);
    for k in 0..walls {
        let (x, y) = (cpu.wall_load(k).unwrap(), gpu.wall_load(k).unwrap());
        load = load.max((x - y).abs() / f_c);
        sums = [sums[0] + x, sums[1] + y, sums[2] + x.abs()];
    }
    eprintln!("  contacts {} (CPU), {} (GPU)", a.contacts, b.contacts);
    let d = WallDev {
        pos: sa.pos.iter().zip(&sb.pos).map(|(x, y)| (*x - *y).norm()).fold(0.0, f64::max) / R,
        vel: sa.vel.iter().zip(&sb.vel).map(|(x, y)| (*x - *y).norm()).fold(0.0, f64::max) / vmax,
        ledger: over_rows(&|r| r.e_total),
        load,
        total_load: if walls > 0 { (sums[0] - sums[1]).abs() / sums[2].max(1e-300) } else { 0.0 },
        wall_books: over_rows(&|r| r.diss_wall - r.work_wall),
        cpu_energy_error: a.energy_error_rel,
        gpu_energy_error: b.energy_error_rel,
    };
    eprintln!("  {steps} steps: {d:?}");
    d
}

/// Tolerances per mode (positions, velocities, ledger, loads, total load, wall channels,
/// in the units of `WallDev`). `tight` is for a scene whose f32 trajectory stays close
/// (one monomer); a cake's is chaotic in mixed and f32 (its restructuring branches on
/// the sliding and rolling limits), so there only the ledger and the total load on the
/// box are held to the CPU's.
fn wall_tolerances(p: Precision, tight: bool) -> [f64; 6] {
    match (p, tight) {
        (Precision::F64, true) => [1e-12, 1e-9, 1e-11, 1e-10, f64::INFINITY, 1e-11],
        (Precision::F64, false) => [1e-9, 1e-7, 1e-8, 1e-7, 1e-8, 1e-10],
        (_, true) => [1e-5, 3e-2, 1e-2, 1e-2, f64::INFINITY, 1e-2],
        (_, false) => [f64::INFINITY, f64::INFINITY, 0.5, f64::INFINITY, 0.3, 2.0],
    }
}

fn assert_within(what: &str, p: Precision, tight: bool, d: &WallDev, report: &mut Vec<String>) {
    let t = wall_tolerances(p, tight);
    eprintln!("{what} {p:?}: {d:?}");
    let got = [d.pos, d.vel, d.ledger, d.load, d.total_load, d.wall_books];
    // A NaN fails too.
    if !got.iter().zip(t).all(|(g, t)| *g <= t) {
        report.push(format!("{what} {p:?}: {d:?} beyond {t:?}"));
    }
}

/// One monomer pressed into a moving wall (issue 18): it lands at 0.05 m/s spinning (it
/// sticks, rolls and twists on the wall), the wall moves along and into it; then the
/// wall stops and is taken away. Every mode follows the CPU run: positions, velocities,
/// the ledger with the walls' losses and work, the load.
#[test]
fn parity_monomer_on_a_moving_wall_every_mode() {
    use kernel::math::V3;
    use kernel::scene::{Effect, Wall};
    let mut effects = full_model();
    effects.push(Effect::Walls);
    let mut s = scene(&[[0.0, 0.0, R * (1.0 + 1e-3)]], &[[0.0, 0.0, -0.05]], &[[2e5, 0.0, 1e5]], &effects, 3e-10);
    s.walls = vec![Wall { point_m: [0.0; 3], normal: [0.0, 0.0, 1.0], velocity_m_s: [0.03, 0.0, 0.002] }];
    let g = gpu();
    let mut report = Vec::new();
    for p in modes(&g) {
        let mut cpu = CpuSim::new(&s).unwrap();
        let mut gs = GpuSim::new(&g, &s, p).unwrap();
        let mut d = wall_stage(&mut cpu, &mut gs, 4000, 1);
        for e in [&mut cpu as &mut dyn Engine, &mut gs] {
            e.set_wall_velocity(0, V3::ZERO).unwrap();
        }
        d.worst(&wall_stage(&mut cpu, &mut gs, 2000, 1));
        assert!(cpu.wall_load(0).abs() > 0.0, "the monomer presses on the wall");
        for e in [&mut cpu as &mut dyn Engine, &mut gs] {
            e.remove_walls().unwrap();
        }
        d.worst(&wall_stage(&mut cpu, &mut gs, 500, 0));
        assert_within("monomer on a wall", p, true, &d, &mut report);
    }
    assert!(report.is_empty(), "{}", report.join("\n"));
}

/// A small cake compacted by six walls (issue 18): a random-ballistic-deposition cake
/// (7 µm box, φ 0.16) in a box whose walls move in at 1 m/s with viscous damping
/// κ = 1e-3, then stop, the damping changes to 1e-4, the monomers are disturbed by
/// 1e-3 r, and the walls are taken away: the stages of static compaction. Every mode
/// follows the CPU run, loads included.
#[test]
fn parity_cake_in_six_walls_every_mode() {
    use kernel::math::V3;
    let s = cake_in_six_walls();
    let g = gpu();
    let mut report = Vec::new();
    let mut rng = kernel::rng::Rng::new(3);
    let by: Vec<V3> = (0..s.particles.positions_m.len()).map(|_| rng.unit_vector() * (1e-3 * R)).collect();
    for p in modes(&g) {
        let mut cpu = CpuSim::new(&s).unwrap();
        let mut gs = GpuSim::new(&g, &s, p).unwrap();
        let mut d = wall_stage(&mut cpu, &mut gs, 4000, 6);
        let pressed = (0..6).filter(|&k| cpu.wall_load(k) > 0.0).count();
        assert!(pressed >= 4, "the cake presses on {pressed} walls");
        for e in [&mut cpu as &mut dyn Engine, &mut gs] {
            for k in 0..6 {
                e.set_wall_velocity(k, V3::ZERO).unwrap();
            }
            e.set_viscous_damping(Some(1e-4)).unwrap();
            e.displace(&by).unwrap();
        }
        d.worst(&wall_stage(&mut cpu, &mut gs, 1000, 6));
        for e in [&mut cpu as &mut dyn Engine, &mut gs] {
            e.remove_walls().unwrap();
        }
        d.worst(&wall_stage(&mut cpu, &mut gs, 1000, 0));
        assert_within("cake in six walls", p, false, &d, &mut report);
    }
    assert!(report.is_empty(), "{}", report.join("\n"));
}

/// A random-ballistic-deposition cake (7 µm box, φ 0.16, 76 monomers) in a box whose
/// six walls move in at 0.2 m/s, viscous damping κ = 1e-3, the full model.
fn cake_in_six_walls() -> Scene {
    use kernel::scene::Effect;
    let mut effects = full_model();
    effects.extend([Effect::Walls, Effect::ViscousDamping]);
    effects.sort();
    let side = 7e-6;
    let cake = kernel::aggregate::rbd::rbd_cake(R, d_eq(), side, side, 4);
    let pos: Vec<[f64; 3]> = cake.iter().map(|p| p.to_array()).collect();
    let mut s = scene(&pos, &[], &[], &effects, 3e-10);
    s.viscous_damping_kappa = Some(1e-3);
    s.walls = kernel::aggregate::sc::box_walls(side, side);
    for w in &mut s.walls {
        w.velocity_m_s = w.normal.map(|x| x * 0.2);
    }
    s
}

/// A GPU run with walls checkpointed (issue 18: `EngineState` through JSON) and resumed
/// continues bit for bit in every mode: the wall contacts and the moving walls go on,
/// the walls stop and are removed after the resume, the ledger's wall channels agree.
#[test]
fn wall_runs_resume_bit_for_bit_every_mode() {
    use kernel::engine::EngineState;
    use kernel::math::V3;
    let s = cake_in_six_walls();
    let g = gpu();
    for p in modes(&g) {
        let backend = Backend::Gpu { gpu: g.clone(), precision: p };
        let finish = |e: &mut dyn Engine| {
            for k in 0..6 {
                e.set_wall_velocity(k, V3::ZERO).unwrap();
            }
            e.advance(700).unwrap();
            e.remove_walls().unwrap();
            e.advance(300).unwrap();
            let row = e.ledger_row().unwrap();
            (serde_json::to_string(&e.final_state(&s).unwrap()).unwrap(), row)
        };
        let mut a = backend.create(&s).unwrap();
        a.advance(1500).unwrap();
        // What `EngineState::take` reads (a ledger row folds the pending losses).
        a.ledger_row().unwrap();
        let (whole, whole_row) = finish(a.as_mut());
        let mut b = backend.create(&s).unwrap();
        b.advance(1500).unwrap();
        let json = serde_json::to_string(&EngineState::take(b.as_mut(), &s).unwrap()).unwrap();
        assert!(json.contains("wall_state"), "the checkpoint carries the wall contacts");
        let cp: EngineState = serde_json::from_str(&json).unwrap();
        let mut c = backend.resume(&cp).unwrap();
        assert_eq!(c.step_count(), 1500);
        let (resumed, resumed_row) = finish(c.as_mut());
        assert!(whole_row.diss_wall > 0.0 && whole_row.work_wall > 0.0, "{whole_row:?}");
        assert_eq!(whole_row, resumed_row, "{p:?}: the ledger");
        assert!(whole == resumed, "{p:?}: the resumed run's final state differs");
        // Once more after the walls are gone (the checkpoint's accumulators are laid
        // out for walls, the resumed run has none).
        let cp: EngineState =
            serde_json::from_str(&serde_json::to_string(&EngineState::take(c.as_mut(), &s).unwrap()).unwrap()).unwrap();
        let mut d = backend.resume(&cp).unwrap();
        for e in [a.as_mut(), d.as_mut()] {
            e.advance(300).unwrap();
        }
        assert_eq!(a.ledger_row().unwrap(), d.ledger_row().unwrap(), "{p:?}: the ledger without walls");
        let state = |e: &mut dyn Engine| serde_json::to_string(&e.final_state(&s).unwrap()).unwrap();
        assert!(state(a.as_mut()) == state(d.as_mut()), "{p:?}: resumed without walls");
    }
}

/// A 200,000-monomer fcc ball steps on the GPU (f32: its contact state takes two
/// bindings on lavapipe). With 2n buckets and a hash that sent mirror-image cells to
/// one bucket, this ball overflowed a bucket (more than 16 monomers) at its first step
/// in every mode; 4n buckets alone pass it, the new hash is for 10⁶ (21 in a bucket
/// with the old one even at 8n, 12 with the new at 4n: counted on the host).
#[test]
fn a_200k_monomer_ball_fits_the_hash_grid() {
    let g = gpu();
    let s = agitated_ball(23.0, 0.0, 1, &full_model(), 3e-10);
    let n = s.particles.positions_m.len();
    assert!(n > 190_000, "{n} monomers");
    let mut sim = GpuSim::new(&g, &s, Precision::F32).unwrap();
    sim.advance(2, 0).unwrap();
    assert!(sim.ledger_row().unwrap().contacts > 5 * n, "an fcc ball holds ~6 contacts per monomer");
}

/// Scenes created at once from several threads on one GPU (a map's collisions in
/// parallel): each compiles its own pipelines (four time steps, four sources) without
/// the threads' error scopes interleaving (they did: a wgpu panic in `bench
/// accuracy-map --gpu`), and each runs as alone.
#[test]
fn scenes_made_at_once_on_one_gpu() {
    let g = gpu();
    let runs: Vec<String> = std::thread::scope(|s| {
        let handles: Vec<_> = [1e-10, 1.5e-10, 2e-10, 2.5e-10]
            .into_iter()
            .map(|dt| {
                let g = g.clone();
                s.spawn(move || {
                    let scene = head_on(0.5, &full_model(), dt);
                    let mut sim = GpuSim::new(&g, &scene, Precision::F32).unwrap();
                    sim.advance(200, 0).unwrap();
                    serde_json::to_string(&sim.final_state(&scene).unwrap()).unwrap()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("no panic")).collect()
    });
    let alone = {
        let scene = head_on(0.5, &full_model(), 1e-10);
        let mut sim = GpuSim::new(&g, &scene, Precision::F32).unwrap();
        sim.advance(200, 0).unwrap();
        serde_json::to_string(&sim.final_state(&scene).unwrap()).unwrap()
    };
    assert!(runs[0] == alone, "a scene made beside others ran differently");
}
