//! The accuracy target of a collision (docs/accuracy.md, "The tolerance"): the energy
//! tolerance a recorded outcome must meet, the error model that picks a cell's time
//! step from its speed, the step a re-run takes when the measured error missed, and the
//! verdict that turns a run into an outcome, `undecided` or `inaccurate`.
//!
//! It lives in `wire` because both sides use it: the worker (and `bouncemap collide`)
//! to pick and check steps, the coordinator to bound a sweep's cost at submission.

use crate::vocab::{CollisionStop, Outcome};
use serde::{Deserialize, Serialize};

/// The largest energy-ledger error (`kernel::ledger::energy_error_rel`: the largest
/// drift of the total energy over the largest kinetic energy, i.e. relative to the
/// impact energy) a recorded outcome may have by default. At the default step 3e-10 s
/// the CPE 6 µm runs of docs/accuracy.md meet it up to ~18 m/s (0.026 at 10 m/s, 0.053
/// at 20 m/s); the reference collision at 3 m/s has 0.004.
pub const DEFAULT_ENERGY_TOLERANCE: f64 = 0.05;
/// The range a tolerance may be given in: [`MIN_ENERGY_TOLERANCE`, 1].
pub const MAX_ENERGY_TOLERANCE: f64 = 1.0;
/// The smallest tolerance a run can be held to: the round-off floor of an f64 energy
/// ledger. Each of its terms carries a relative error of ~1e-16; over ~10⁴ monomers'
/// contacts and up to ~10⁸ steps those errors add like a random walk, to
/// 1e-16 · √(10⁴ · 10⁸) = 1e-10 of the impact energy; the bound keeps a hundredfold
/// margin above that. A tolerance below it is refused (issue 37: 1e-300 was accepted,
/// took 15,000× the work, and every cell came out `inaccurate`).
pub const MIN_ENERGY_TOLERANCE: f64 = 1e-8;
/// The error model: a collision at relative speed v stepped at dt has a ledger error of
/// about v·dt / `ERROR_LENGTH_M` (first order in v·dt: contacts that form and break
/// within a step, docs/validation.md). Calibrated on the largest error per v·dt of the
/// CPE 6 µm φ 0.4 runs at 10–100 m/s and 3e-11–3e-10 s (8.8e6 per metre, at 20 m/s and
/// 3e-10 s; the others lie below it), so the model over-predicts rather than under.
pub const ERROR_LENGTH_M: f64 = 1.1e-7;
/// Runs of one collision at most: the first and up to three re-runs at smaller steps.
pub const MAX_ATTEMPTS: usize = 4;
/// A re-run's step is at least this fraction of the step it replaces, and at most half.
const MIN_SHRINK: f64 = 0.1;
const MAX_SHRINK: f64 = 0.5;
/// A re-run aims this far inside the tolerance (the model is first order, the error
/// not exactly so).
const AIM: f64 = 0.7;

/// The ledger error the model predicts at speed `v` (m/s) and step `dt` (s).
pub fn predicted_error(v: f64, dt: f64) -> f64 {
    v * dt / ERROR_LENGTH_M
}

/// Whether a tolerance is in range (finite, in [`MIN_ENERGY_TOLERANCE`, 1]).
pub fn tolerance_in_range(t: f64) -> bool {
    t.is_finite() && (MIN_ENERGY_TOLERANCE..=MAX_ENERGY_TOLERANCE).contains(&t)
}

/// The allowed range, as error messages state it, with why its lower end.
pub fn tolerance_range_words() -> String {
    format!(
        "[{MIN_ENERGY_TOLERANCE:e}, {MAX_ENERGY_TOLERANCE}] (the lower end is the f64 energy ledger's round-off floor \
         with a hundredfold margin)"
    )
}

/// One run of a collision: its step, how long it ran, what it measured.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct Attempt {
    pub dt_s: f64,
    pub steps: u64,
    /// The run's ledger error (NaN where the ledger was not finite).
    #[serde(with = "nan_as_null")]
    #[schema(value_type = Option<f64>)]
    pub energy_error_rel: f64,
    pub stop_reason: CollisionStop,
    /// The classifier's outcome of the run's end state.
    pub provisional_outcome: Outcome,
}

/// NaN as JSON `null` (JSON has no NaN), and back.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};
    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        if x.is_finite() {
            s.serialize_f64(*x)
        } else {
            s.serialize_none()
        }
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// How a collision's time step is chosen and checked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepPlan {
    /// The energy tolerance (`kernel.energy_tolerance`).
    pub tolerance: f64,
    /// A step the user fixed (`kernel.dt_s`, `collide --dt-s`): every attempt runs at it
    /// and the tolerance only flags (one attempt).
    pub fixed_dt_s: Option<f64>,
    /// The largest step a cell may take: the default step (never above the material's
    /// limit). The model picks smaller ones at high speed only.
    pub max_dt_s: f64,
    /// The sweep's cost bound: no attempt runs more steps than this to its max time.
    pub max_steps: u64,
    /// The error model's length (`ERROR_LENGTH_M` for silicate; another material's
    /// scaled as its default step is, `StepPlan::of`).
    pub error_length_m: f64,
}

impl StepPlan {
    /// The plan a collision runs under with these kernel settings and the sweep's cost
    /// bound (`max_steps_per_collision`; absent: the default): the one plan of a
    /// worker's job, `collide`, `submit --estimate` and the benches, so that an estimate
    /// plans as the workers run. A step the settings fix is every run's; otherwise each
    /// collision picks its first step by the error model, at most the default step.
    ///
    /// In another material the default step is the material's (`Material::default_dt_s`)
    /// and the model's length is scaled by the same factor: the model is calibrated on
    /// silicate only, and taken to hold in units of the material's fastest period (a
    /// first step it gets wrong is re-run at a smaller one, `next`; docs/accuracy.md says
    /// how often on the ice map).
    pub fn of(
        kernel: &crate::KernelSettings,
        max_steps: Option<u64>,
        material: &crate::provenance::Material,
    ) -> StepPlan {
        let max_dt_s = material.default_dt_s();
        StepPlan {
            tolerance: kernel.energy_tolerance,
            fixed_dt_s: kernel.dt_s,
            max_dt_s,
            max_steps: max_steps.unwrap_or(crate::sweep::DEFAULT_MAX_STEPS_PER_COLLISION),
            error_length_m: ERROR_LENGTH_M * (max_dt_s / crate::sweep::DEFAULT_DT_S),
        }
    }

    /// One run at a fixed step, judged by `tolerance` (`reproduce` re-running a recorded
    /// run at its own step, `collision::run`, a bench at a fixed step).
    pub fn fixed(dt_s: f64, tolerance: f64, max_steps: u64) -> StepPlan {
        StepPlan { tolerance, fixed_dt_s: Some(dt_s), max_dt_s: dt_s, max_steps, error_length_m: ERROR_LENGTH_M }
    }

    /// The step of a collision's first run at speed `v` with this maximum time: the
    /// fixed step, or the largest the error model predicts to meet the tolerance, at
    /// most `max_dt_s`, and no smaller than the cost bound allows.
    pub fn first(&self, v: f64, max_time_s: f64) -> f64 {
        if let Some(dt) = self.fixed_dt_s {
            return dt;
        }
        let model = if v > 0.0 { AIM * self.tolerance * self.error_length_m / v } else { self.max_dt_s };
        model.max(self.floor(max_time_s)).min(self.max_dt_s)
    }

    /// The smallest step the cost bound allows at this maximum time.
    fn floor(&self, max_time_s: f64) -> f64 {
        max_time_s / self.max_steps.max(1) as f64
    }

    /// Whether a run's measured error meets the tolerance (NaN never does).
    pub fn meets(&self, energy_error_rel: f64) -> bool {
        energy_error_rel <= self.tolerance
    }

    /// The step of the next run after `attempts` (the last one missed the tolerance), or
    /// `None` when none may run: the step is fixed, the attempts are spent, the cost
    /// bound allows no smaller step, or a smaller step made the error worse (f32 at small
    /// steps, docs/accuracy.md: its error is round-off, not the step's).
    pub fn next(&self, attempts: &[Attempt], max_time_s: f64) -> Option<f64> {
        if self.fixed_dt_s.is_some() || attempts.len() >= MAX_ATTEMPTS {
            return None;
        }
        let last = attempts.last()?;
        if let [.., before, _] = attempts {
            // Not smaller (NaN included): the step is not what limits the error.
            let better = last.energy_error_rel.partial_cmp(&before.energy_error_rel) == Some(std::cmp::Ordering::Less);
            if before.energy_error_rel.is_finite() && !better {
                return None;
            }
        }
        let shrink = if last.energy_error_rel.is_finite() && last.energy_error_rel > 0.0 {
            (AIM * self.tolerance / last.energy_error_rel).clamp(MIN_SHRINK, MAX_SHRINK)
        } else {
            MIN_SHRINK
        };
        let floor = self.floor(max_time_s);
        let dt = (last.dt_s * shrink).max(floor);
        // Below the floor already, or no real change: the bound is reached.
        (dt < last.dt_s * 0.99).then_some(dt)
    }
}

/// What a run's result is: `inaccurate` if its ledger error missed the tolerance (or
/// was not finite), `undecided` if it stopped at its time limit before the stop rule
/// decided (or never touched), else the classifier's outcome.
pub fn verdict(provisional: Outcome, stop: CollisionStop, energy_error_rel: f64, tolerance: f64) -> Outcome {
    // NaN meets no tolerance.
    let within = energy_error_rel.partial_cmp(&tolerance).is_some_and(|o| o != std::cmp::Ordering::Greater);
    if !within {
        Outcome::Inaccurate
    } else if matches!(stop, CollisionStop::MaxTime | CollisionStop::NoContact) {
        Outcome::Undecided
    } else {
        provisional
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan() -> StepPlan {
        StepPlan {
            tolerance: 0.05,
            fixed_dt_s: None,
            max_dt_s: 3e-10,
            max_steps: 100_000_000,
            error_length_m: ERROR_LENGTH_M,
        }
    }

    fn attempt(dt_s: f64, err: f64) -> Attempt {
        Attempt {
            dt_s,
            steps: 1000,
            energy_error_rel: err,
            stop_reason: CollisionStop::Separated,
            provisional_outcome: Outcome::Fragmentation,
        }
    }

    /// Slow cells keep the default step; fast ones get the model's, which predicts an
    /// error inside the tolerance; the cost bound and a fixed step win over the model.
    #[test]
    fn the_first_step_follows_the_model_within_the_bounds() {
        let p = plan();
        assert_eq!(p.first(1.0, 1e-5), 3e-10);
        assert_eq!(p.first(10.0, 1e-5), 3e-10, "the model allows more at 10 m/s: the default caps it");
        let dt = p.first(100.0, 3e-6);
        assert!(dt < 3e-10 && predicted_error(100.0, dt) <= 0.05 * AIM * 1.000001, "{dt}");
        let tight = StepPlan { max_steps: 1000, ..p };
        assert_eq!(tight.first(100.0, 3e-6), 3e-9_f64.min(3e-10), "the floor 3e-9 is over the cap");
        let tight = StepPlan { max_steps: 20_000, ..p };
        assert!((tight.first(500.0, 3e-6) - 1.5e-10).abs() < 1e-22, "{}", tight.first(500.0, 3e-6));
        assert_eq!(StepPlan { fixed_dt_s: Some(1e-10), ..p }.first(500.0, 3e-6), 1e-10);
    }

    /// A miss shrinks the step by the error's ratio to the tolerance (within [0.1, 0.5]);
    /// no re-run with a fixed step, after the last attempt, at the bound, or when a
    /// smaller step did not help.
    #[test]
    fn a_rerun_shrinks_the_step_until_a_bound_says_no() {
        let p = plan();
        let a = [attempt(3e-10, 0.1)];
        assert!((p.next(&a, 1e-5).unwrap() - 3e-10 * 0.35).abs() < 1e-22);
        assert_eq!(p.next(&[attempt(3e-10, 4.21)], 1e-5), Some(3e-11), "at most ×0.1");
        assert_eq!(p.next(&[attempt(3e-10, 0.06)], 1e-5), Some(1.5e-10), "at least ×0.5");
        assert_eq!(p.next(&[attempt(3e-10, f64::NAN)], 1e-5), Some(3e-11));
        assert_eq!(StepPlan { fixed_dt_s: Some(3e-10), ..p }.next(&a, 1e-5), None);
        let four = [attempt(3e-10, 0.4), attempt(1e-10, 0.2), attempt(5e-11, 0.1), attempt(2e-11, 0.06)];
        assert_eq!(p.next(&four, 1e-5), None);
        assert_eq!(p.next(&[attempt(3e-10, 0.2), attempt(1e-10, 0.3)], 1e-5), None, "worse at a smaller step");
        let bound = StepPlan { max_steps: 40_000, ..p };
        assert_eq!(bound.next(&a, 1e-5), Some(2.5e-10), "the floor 1e-5 / 4e4");
        assert_eq!(bound.next(&[attempt(2.5e-10, 0.1)], 1e-5), None);
    }

    #[test]
    fn the_verdict_puts_accuracy_before_the_stop_rule() {
        use CollisionStop::*;
        use Outcome::*;
        assert_eq!(verdict(Sticking, Settled, 0.01, 0.05), Sticking);
        assert_eq!(verdict(Sticking, MaxTime, 0.01, 0.05), Undecided);
        assert_eq!(verdict(Bouncing, NoContact, 0.0, 0.05), Undecided);
        assert_eq!(verdict(Fragmentation, Separated, 4.21, 0.05), Inaccurate);
        assert_eq!(verdict(Fragmentation, MaxTime, 0.2, 0.05), Inaccurate);
        assert_eq!(verdict(Bouncing, Separated, f64::NAN, 0.05), Inaccurate);
    }

    #[test]
    fn an_attempt_with_a_nan_error_round_trips_as_null() {
        let a = attempt(3e-10, f64::NAN);
        let j = serde_json::to_value(&a).unwrap();
        assert!(j["energy_error_rel"].is_null());
        assert!(serde_json::from_value::<Attempt>(j).unwrap().energy_error_rel.is_nan());
    }
}
