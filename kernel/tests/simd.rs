//! The CPU backend's SIMD paths (kernel::simd) on whole runs: an agitated cluster with
//! the full collision model (contacts forming, breaking, sliding, rolling and twisting
//! past their limits) run on every path this machine has gives the scalar path's state
//! and ledger bit for bit. The paths that ran are printed; a path the machine lacks is
//! named as not run (CI's machines have AVX-512, so all four run there).

mod common;
use common::*;
use kernel::simd::SimdPath;
use kernel::CpuSim;

#[test]
fn every_simd_path_runs_the_scalar_bits() {
    let scene = agitated_ball(2.2, 3.0, 5, &full_model(), 3e-10);
    let run = |path: SimdPath| {
        let mut sim = CpuSim::new(&scene).unwrap();
        sim.set_simd(path).unwrap();
        assert_eq!(sim.simd(), path);
        let out = sim.run(3000, 100, |_| {}).unwrap();
        let state = serde_json::to_string(&sim.final_state(&scene)).unwrap();
        (state, format!("{:?}", out.ledger), sim.neighbor_builds())
    };
    let reference = run(SimdPath::Scalar);
    let last = &CpuSim::new(&scene).unwrap().run(3000, 3000, |_| {}).unwrap().ledger;
    let last = last.last().unwrap();
    for (channel, booked) in [
        ("contact", last.diss_contact),
        ("rolling", last.diss_rolling),
        ("sliding", last.diss_sliding),
        ("twisting", last.diss_twisting),
    ] {
        assert!(booked > 0.0, "channel {channel} booked nothing: the run does not exercise the limits");
    }
    for path in SimdPath::ALL {
        if !path.supported() {
            eprintln!("{}: not run (this CPU lacks it)", path.name());
            continue;
        }
        let got = run(path);
        assert!(got.0 == reference.0, "{}: the final state differs from the scalar path's", path.name());
        assert_eq!(got.1, reference.1, "{}: the ledger differs", path.name());
        eprintln!("{}: ran, the scalar path's bits", path.name());
    }
}

/// The process default is what new engines take; a path the machine lacks is refused.
#[test]
fn the_default_path_is_the_best_unless_set() {
    let scene = agitated_ball(1.2, 1.0, 3, &full_model(), 3e-10);
    assert_eq!(CpuSim::new(&scene).unwrap().simd(), kernel::simd::default_path());
    for p in SimdPath::ALL {
        let mut sim = CpuSim::new(&scene).unwrap();
        assert_eq!(sim.set_simd(p).is_ok(), p.supported(), "{}", p.name());
    }
}
