//! Every collision earns its outcome (docs/accuracy.md, "The tolerance"): a fast
//! collision meets its energy tolerance by a smaller step, a fixed step that misses it is
//! `inaccurate`, a run cut off by its time limit is `undecided`, and a state that is not
//! finite ends the run naming the particle. At the scale of the measurements:
//! CPE 6 µm, φ 0.4 (about 50 monomers each), head-on at 50 m/s.

use kernel::aggregate::{cpe, format, Aggregate};
use kernel::builders::equilibrium_distance;
use kernel::collision::{
    self, Attempts, CollisionSpec, CollisionStop, Outcome, RunSettings, StepPlan, StopRule, Thresholds,
};
use kernel::{Backend, KernelError, Material};

fn cpe6(seed: u64) -> Aggregate {
    let m = Material::silicate();
    cpe::generate(m.radius_m, equilibrium_distance(&m), 6e-6, Some(0.4), seed)
}

fn plan(fixed_dt_s: Option<f64>) -> StepPlan {
    StepPlan {
        tolerance: wire::accuracy::DEFAULT_ENERGY_TOLERANCE,
        fixed_dt_s,
        max_dt_s: wire::sweep::DEFAULT_DT_S,
        max_steps: wire::sweep::DEFAULT_MAX_STEPS_PER_COLLISION,
        error_length_m: wire::accuracy::ERROR_LENGTH_M,
    }
}

/// (the recorded run, its attempts, its verdict)
fn run(
    a: &Aggregate,
    b: &Aggregate,
    v: f64,
    (max_time_s, extend): (Option<f64>, Option<f64>),
    p: StepPlan,
) -> (collision::CollisionRun, Attempts, Outcome) {
    let mut prep = collision::prepare(a, b, &CollisionSpec::head_on(v)).unwrap();
    let max_time_s = max_time_s.unwrap_or(prep.default_max_time_s());
    let mut attempts = Attempts::new(p, v, max_time_s);
    let settings =
        RunSettings { extend_to_s: extend.map(|f| f * max_time_s), ..RunSettings::with_max_time(max_time_s) };
    let (run, _) =
        collision::execute(&Backend::Cpu, &mut prep, &settings, &mut attempts, None, &mut collision::NoHooks)
            .and_then(collision::Executed::finished)
            .unwrap();
    let err = kernel::ledger::energy_error_rel(&run.ledger);
    let verdict = wire::accuracy::verdict(run.analysis.outcome, run.stop_reason, err, p.tolerance);
    (run, attempts, verdict)
}

/// At 50 m/s the default step 3e-10 s misses the default tolerance (the issue measured
/// 0.111 on this pair's kind): fixed there, the collision is `inaccurate`, never an
/// outcome. Left to the plan, its first step is the model's and the recorded run meets
/// the tolerance with a decided outcome; whatever runs it took are recorded with their
/// steps and errors, each smaller than the one before.
#[test]
fn a_fast_collision_meets_its_tolerance_or_is_inaccurate() {
    let (a, b) = (cpe6(1), cpe6(2));
    let (fixed, at, verdict) = run(&a, &b, 50.0, (None, None), plan(Some(3e-10)));
    let err = kernel::ledger::energy_error_rel(&fixed.ledger);
    assert!(err > 0.05, "the default step should miss at 50 m/s: {err}");
    assert_eq!(verdict, Outcome::Inaccurate, "a fixed step only flags");
    assert!(at.rejected.is_empty());

    let (checked, at, verdict) = run(&a, &b, 50.0, (None, None), plan(None));
    let err = kernel::ledger::energy_error_rel(&checked.ledger);
    assert!(err <= 0.05, "recorded error {err} at dt {:e}", at.dt_s());
    assert!(verdict.is_decided(), "{verdict}");
    assert!(at.dt_s() < 3e-10 && wire::accuracy::predicted_error(50.0, at.dt_s()) <= 0.05);
    for w in at.rejected.windows(2) {
        assert!(w[1].dt_s < w[0].dt_s);
    }
    assert!(at.rejected.iter().all(|r| r.energy_error_rel > 0.05));
}

/// A run that misses the tolerance is rejected and the collision runs again from the
/// start at a smaller step: with the step planned for 5 m/s (the default, 3e-10 s) but
/// the pair colliding at 50 m/s, the first run misses, the second (×0.1–0.5 of the step)
/// is recorded within the tolerance; the cost bound stops the shrinking, and then the
/// collision is `inaccurate`.
#[test]
fn a_missed_tolerance_reruns_from_the_start_at_a_smaller_step() {
    let (a, b) = (cpe6(1), cpe6(2));
    let rerun = |p: StepPlan| {
        let mut prep = collision::prepare(&a, &b, &CollisionSpec::head_on(50.0)).unwrap();
        let max_time_s = prep.default_max_time_s();
        let mut attempts = Attempts::new(p, 5.0, max_time_s);
        assert_eq!(attempts.dt_s(), 3e-10);
        let settings = RunSettings::with_max_time(max_time_s);
        let (run, _) =
            collision::execute(&Backend::Cpu, &mut prep, &settings, &mut attempts, None, &mut collision::NoHooks)
                .and_then(collision::Executed::finished)
                .unwrap();
        let err = kernel::ledger::energy_error_rel(&run.ledger);
        (attempts, err, wire::accuracy::verdict(run.analysis.outcome, run.stop_reason, err, p.tolerance))
    };
    let (at, err, verdict) = rerun(plan(None));
    assert!(!at.rejected.is_empty(), "the default step misses at 50 m/s");
    let first = &at.rejected[0];
    assert_eq!(first.dt_s, 3e-10);
    assert!(first.energy_error_rel > 0.05 && err < first.energy_error_rel);
    assert!(at.dt_s() <= 0.5 * 3e-10, "{}", at.dt_s());
    assert!(err <= 0.05 && verdict.is_decided(), "{err} {verdict}");
    // A cost bound of 10,000 steps to the 2.5 µs max time allows nothing below 2.5e-10 s.
    let (at, err, verdict) = rerun(StepPlan { max_steps: 10_000, ..plan(None) });
    assert_eq!(at.rejected.len(), 1, "one run at 3e-10 s, the recorded one at the bound");
    assert!(err > 0.05 && verdict == Outcome::Inaccurate, "{err} {verdict}");
}

/// The cut-off: at 0.1 m/s with a 1.5 µs limit the pair has not decided, and is
/// `undecided` (keeping its provisional outcome), not `sticking`.
#[test]
fn a_run_cut_off_by_its_time_limit_is_undecided() {
    let (a, b) = (cpe6(1), cpe6(2));
    let (r, _, verdict) = run(&a, &b, 0.1, (Some(1.5e-6), None), plan(None));
    assert_eq!(r.stop_reason, CollisionStop::MaxTime);
    assert_eq!(verdict, Outcome::Undecided);
    assert!(r.analysis.outcome.is_decided(), "a provisional outcome is kept: {}", r.analysis.outcome);
    assert!(!r.extended && r.max_time_s == 1.5e-6);
}

/// `extend_undecided`: the cut-off above continued from where it stopped up to 4× its
/// max time is the run with that max time, bit for bit (steps, stop reason, verdict, γ,
/// the ledger).
#[test]
fn an_undecided_run_continues_to_its_cap_as_one_longer_run_would() {
    let (a, b) = (cpe6(1), cpe6(2));
    let (ext, _, ext_verdict) = run(&a, &b, 0.1, (Some(1.5e-6), Some(4.0)), plan(None));
    let (long, _, long_verdict) = run(&a, &b, 0.1, (Some(6e-6), None), plan(None));
    assert!(ext.extended, "1.5 µs does not decide a 0.1 m/s collision");
    assert_eq!((ext.steps, ext.stop_reason, ext_verdict), (long.steps, long.stop_reason, long_verdict));
    assert_eq!((ext.analysis.gamma, ext.analysis.gamma2), (long.analysis.gamma, long.analysis.gamma2));
    assert_eq!(ext.max_time_s, 6e-6);
    let e = |r: &collision::CollisionRun| r.ledger.iter().map(|x| x.e_total.to_bits()).collect::<Vec<_>>();
    assert_eq!(e(&ext), e(&long));
}

/// Two monomers at one place (no declared contact) blow up: the run fails at the first
/// ledger row after it, naming the step and the particle, instead of `bouncing` with an
/// error of 0; the aggregate file of it is refused on read, naming the two monomers; so
/// is a file whose monomer radius is 1e-300 m.
#[test]
fn a_state_that_is_not_finite_fails_and_impossible_files_are_refused() {
    let mut a = cpe6(1);
    let p0 = a.positions[0];
    a.positions.push(p0);
    let prep = collision::prepare(&a, &cpe6(2), &CollisionSpec::head_on(1.0)).unwrap();
    let rule = StopRule::with_max_time(1e-6);
    let e =
        collision::run(&kernel::Backend::Cpu, &prep, &collision::RunSettings::new(&rule, &Thresholds::default(), 100))
            .map(|_| ())
            .unwrap_err();
    match &e {
        KernelError::NonFinite { step, what } => {
            assert!(*step <= 100, "caught at the first ledger row after it: step {step}");
            assert!(what.contains("particle") || what.contains("NaN"), "{what}");
            eprintln!("{e}");
        }
        other => panic!("{other}"),
    }
    let bytes = format::to_bytes(&a);
    let n = a.positions.len() - 1;
    let err = format::from_bytes(&bytes).unwrap_err().to_string();
    assert!(err.contains(&format!("monomers 0 and {n}")), "{err}");
    let mut tiny = cpe6(1);
    tiny.monomer_radius_m = 1e-300;
    let err = format::from_bytes(&format::to_bytes(&tiny)).unwrap_err().to_string();
    assert!(err.contains("1e-300"), "{err}");
    assert!(format::from_bytes(&format::to_bytes(&cpe6(1))).is_ok());
}
