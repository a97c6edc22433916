//! Slow validation (`cargo test --release -p kernel --test slow_map -- --ignored`, or
//! `scripts/slow-validations.sh`): a 3 φ × 3 v map of 10 µm CPE collisions,
//! checked against the paper's qualitative findings: sticking for porous aggregates at
//! low speed, bouncing for compact ones at low speed, fragmentation at 10 m/s.

use kernel::aggregate::cpe;
use kernel::builders::equilibrium_distance;
use kernel::collision::{self, CollisionSpec, Outcome, StopRule, Thresholds};
use kernel::Material;

#[test]
#[ignore = "slow validation (about a minute in release): scripts/slow-validations.sh"]
fn small_cpe_map_matches_the_paper_qualitatively() {
    let m = Material::silicate();
    let (r, d) = (m.radius_m, equilibrium_distance(&m));
    let mut table = Vec::new();
    for phi in [0.3, 0.45, 0.5] {
        let (a, b) = (cpe::generate(r, d, 10e-6, Some(phi), 1), cpe::generate(r, d, 10e-6, Some(phi), 2));
        for v in [0.1, 1.0, 10.0] {
            let prep = collision::prepare(&a, &b, &CollisionSpec::head_on(v)).unwrap();
            let rule = StopRule::with_max_time(6e-5);
            let (run, _) = collision::run(
                &kernel::Backend::Cpu,
                &prep,
                &collision::RunSettings::new(&rule, &Thresholds::default(), 1000),
            )
            .unwrap();
            eprintln!(
                "φ {phi} v {v}: {:?} γ {:.3} γ₂ {:.3} ({:?})",
                run.analysis.outcome, run.analysis.gamma, run.analysis.gamma2, run.stop_reason
            );
            table.push((phi, v, run.analysis.outcome));
        }
    }
    let at = |phi: f64, v: f64| table.iter().find(|t| t.0 == phi && t.1 == v).unwrap().2;
    assert_eq!(at(0.3, 0.1), Outcome::Sticking, "porous, slow: sticking");
    assert_eq!(at(0.3, 1.0), Outcome::Sticking);
    assert_eq!(at(0.5, 0.1), Outcome::Bouncing, "compact, slow: bouncing");
    assert_eq!(at(0.45, 0.1), Outcome::Bouncing);
    for phi in [0.3, 0.45, 0.5] {
        assert_eq!(at(phi, 10.0), Outcome::Fragmentation, "10 m/s fragments φ {phi}");
    }
}
