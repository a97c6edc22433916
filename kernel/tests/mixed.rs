//! The CPU's `mixed` precision (issue 41; docs/gpu.md's definition, as the GPU's mixed
//! mode: positions, the distance and the overlap in f64, the rest of each contact in
//! f32, the sums in f64). What it must keep: the same bits on every SIMD path and thread
//! count (IEEE f32 operations, no FMA, sums in contact order), a closed ledger, and the
//! physics within f32's reach of the f64 reference.

mod common;
use common::*;
use kernel::simd::SimdPath;
use kernel::{Backend, CpuSim};

fn mixed(scene: &kernel::Scene) -> CpuSim {
    let mut sim = CpuSim::new(scene).unwrap();
    sim.set_precision(wire::Precision::Mixed).unwrap();
    assert_eq!(sim.precision(), wire::Precision::Mixed);
    sim
}

/// An agitated cluster with the full model (contacts forming and breaking, every limit
/// passed): every path and 1 or 2 threads give the same state and ledger bits.
#[test]
fn mixed_gives_the_same_bits_on_every_path_and_thread_count() {
    let scene = agitated_ball(2.2, 3.0, 5, &full_model(), 3e-10);
    let run = |path: SimdPath, threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut sim = mixed(&scene);
            sim.set_simd(path).unwrap();
            let out = sim.run(2000, 100, |_| {}).unwrap();
            (serde_json::to_string(&sim.final_state(&scene)).unwrap(), format!("{:?}", out.ledger))
        })
    };
    let reference = run(SimdPath::Generic, 1);
    let f64_state = {
        let mut sim = CpuSim::new(&scene).unwrap();
        sim.run(2000, 2000, |_| {}).unwrap();
        serde_json::to_string(&sim.final_state(&scene)).unwrap()
    };
    assert!(reference.0 != f64_state, "mixed ran the f64 law");
    for path in SimdPath::available() {
        for threads in [1, 2] {
            let got = run(path, threads);
            assert!(got.0 == reference.0, "{} on {threads} thread(s): the state differs", path.name());
            assert_eq!(got.1, reference.1, "{} on {threads} thread(s): the ledger differs", path.name());
            eprintln!("mixed, {} on {threads} thread(s): the same bits", path.name());
        }
    }
}

/// The same cluster in f64 and mixed. Agitated at 3 m/s (contacts forming and breaking)
/// the runs part as chaotic runs do, printed, not bounded (1.4e-3 r after 100 steps,
/// 5e-2 r after 3000: a contact formed at a different step); at 0.1 m/s (no contact
/// breaks) they stay within f32 round-off of each other and the ledgers agree.
#[test]
fn mixed_keeps_the_ledger_and_stays_near_f64() {
    let apart = |scene: &kernel::Scene, steps: u64| {
        let (mut a, mut b) = (CpuSim::new(scene).unwrap(), mixed(scene));
        let (ra, rb) = (a.run(steps, 100, |_| {}).unwrap(), b.run(steps, 100, |_| {}).unwrap());
        let worst = a.positions().iter().zip(b.positions()).map(|(p, q)| (*p - *q).norm()).fold(0.0, f64::max);
        let errors = (kernel::ledger::energy_error_rel(&ra.ledger), kernel::ledger::energy_error_rel(&rb.ledger));
        (worst / R, errors, a.contact_pairs() == b.contact_pairs())
    };
    let agitated = agitated_ball(2.2, 3.0, 5, &full_model(), 3e-10);
    for steps in [100, 300, 1000, 3000] {
        let (d, _, same) = apart(&agitated, steps);
        eprintln!("agitated, {steps} steps: largest position difference {d:.2e} r, same contacts: {same}");
    }
    let gentle = agitated_ball(2.2, 0.1, 5, &full_model(), 3e-10);
    for steps in [100, 1000] {
        let (d, (ea, eb), same) = apart(&gentle, steps);
        eprintln!(
            "gentle, {steps} steps: {d:.2e} r apart, ledger error f64 {ea:.2e}, mixed {eb:.2e}, same contacts {same}"
        );
    }
    let (d, (ea, eb), same) = apart(&gentle, 5000);
    eprintln!("gentle, 5000 steps: {d:.2e} r apart, ledger error f64 {ea:.2e}, mixed {eb:.2e}");
    assert!(same, "the contacts differ");
    // The GPU's mixed cluster, measured on lavapipe: 3e-7 r (tests/gpu.rs, bound 1e-5 r).
    assert!(d < 1e-5, "mixed moved {d:e} r from f64");
    // The ledger's error measure (|ΔE_total| over the largest kinetic energy) is this
    // scene's own at dt 3e-10 s in f64 (0.24); mixed adds f32 round-off to it (measured
    // 2.3e-3 of the kinetic energy).
    assert!((eb - ea).abs() < 1e-2, "mixed ledger error {eb:e} against f64's {ea:e}");
}

/// The two-monomer sticking threshold (normal forces alone; docs/physics.md §11's
/// 0.1101 m/s) in mixed is f64's to within 1 %; f32 is the GPU's alone.
#[test]
fn mixed_keeps_the_two_monomer_threshold_and_f32_is_refused() {
    let t = |b: &Backend| {
        kernel::threshold::sticking_threshold(b, &kernel::Material::silicate(), &[], 3e-10, 4e-8, (0.05, 0.2), 1e-3)
            .unwrap()
            .unwrap()
    };
    let (f64_v, mixed_v) = (t(&Backend::Cpu), t(&Backend::CpuMixed));
    eprintln!("two-monomer threshold: f64 {f64_v:.5} m/s, mixed {mixed_v:.5} m/s");
    assert!((mixed_v / f64_v - 1.0).abs() < 0.01, "{mixed_v} vs {f64_v}");
    let e = Backend::cpu(wire::Precision::F32).err().expect("f32 on the cpu");
    assert!(e.to_string().contains("precision") && e.to_string().contains("f64 or mixed"), "{e}");
    assert!(matches!(Backend::cpu(wire::Precision::Mixed), Ok(Backend::CpuMixed)));
}
