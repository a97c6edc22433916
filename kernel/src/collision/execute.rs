//! The one collision pipeline (issue 29): a coordinator's job set up as every worker
//! runs it (`JobSetup`), and `execute`, which owns the step loop of every caller — the
//! worker, `collide`, `reproduce`, the benches and the tests: the runs of a step plan
//! (`Attempts`), the continuation of an undecided run, the resume from a checkpoint, and
//! between the pieces of a run the caller's hooks (progress, stop or cancel, checkpoints).

use super::*;

/// What a caller sees and decides between the pieces of a run. Every method has a
/// default that does nothing; a closure `FnMut(&CollisionRunner, &Attempts)` is the
/// hooks of a caller that only shows progress.
pub trait Hooks {
    /// After every piece of a run (`StopRule::check_every_steps` steps).
    fn progress(&mut self, _runner: &CollisionRunner, _attempts: &Attempts) {}
    /// Whether the run ends here, before it is done (checked after every piece).
    fn halt(&mut self) -> Option<Halt> {
        None
    }
    /// Whether a checkpoint is due now; `checkpoint` then receives it.
    fn checkpoint_due(&mut self) -> bool {
        false
    }
    fn checkpoint(&mut self, _step: u64, _checkpoint: Checkpoint) {}
    /// A run missed the tolerance and the collision runs again from the start at
    /// `attempts.dt_s()` (its rejected run is `attempts.rejected.last()`).
    fn rerun(&mut self, _attempts: &Attempts) {}
}

impl<F: FnMut(&CollisionRunner, &Attempts)> Hooks for F {
    fn progress(&mut self, runner: &CollisionRunner, attempts: &Attempts) {
        self(runner, attempts)
    }
}

/// The hooks of a caller that only waits for the result.
pub struct NoHooks;
impl Hooks for NoHooks {}

/// Why a caller ends a run before it is done.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Halt {
    /// Nothing is kept.
    Cancel,
    /// A checkpoint is taken to continue from later (a worker shutting down).
    Stop,
}

/// How `execute` ended (one value a collision: the sizes of its variants do not matter).
#[allow(clippy::large_enum_variant)]
pub enum Executed {
    /// The recorded run, and the engine with its final state.
    Finished(CollisionRun, Box<dyn Engine>),
    Cancelled,
    /// Stopped with a checkpoint of the run (its rejected runs in it).
    Stopped(Checkpoint),
}

impl Executed {
    /// The recorded run of a caller whose hooks never halt (`KernelError::Stopped` if
    /// they did).
    pub fn finished(self) -> Result<(CollisionRun, Box<dyn Engine>), KernelError> {
        match self {
            Executed::Finished(run, sim) => Ok((run, sim)),
            Executed::Cancelled | Executed::Stopped(_) => Err(KernelError::Stopped),
        }
    }
}

/// Run a prepared collision to its recorded run under `attempts`' step plan: from the
/// start at `attempts.dt_s()` (or from `resume`, a checkpoint of this collision),
/// continued past its maximum time where it is undecided and `extend_to_s` allows,
/// again from the start at a smaller step while a run misses the tolerance and the plan
/// allows (`Attempts::rerun`). Between pieces `hooks` see the progress, may halt the
/// run and take checkpoints.
pub fn execute(
    backend: &Backend,
    prep: &mut Prepared,
    settings: &RunSettings,
    attempts: &mut Attempts,
    resume: Option<Checkpoint>,
    hooks: &mut impl Hooks,
) -> Result<Executed, KernelError> {
    let mut resume = resume;
    let rule = &settings.rule;
    let checkpoint_of = |runner: &mut CollisionRunner, attempts: &Attempts| -> Result<Checkpoint, KernelError> {
        let mut cp = runner.checkpoint()?;
        cp.rejected_attempts = attempts.rejected.clone();
        Ok(cp)
    };
    loop {
        prep.scene.dt_s = attempts.dt_s();
        let mut runner = match resume.take() {
            Some(cp) => CollisionRunner::resume(backend, prep, settings, cp)?,
            None => CollisionRunner::start(backend, prep, settings)?,
        };
        loop {
            let done = runner.advance(rule.check_every_steps)?;
            hooks.progress(&runner, attempts);
            // Undecided at its max time: continued from here up to the cap.
            if done && !settings.extend_to_s.is_some_and(|cap| runner.extend_undecided(cap)) {
                break;
            }
            match hooks.halt() {
                Some(Halt::Cancel) => return Ok(Executed::Cancelled),
                Some(Halt::Stop) => return Ok(Executed::Stopped(checkpoint_of(&mut runner, attempts)?)),
                None => {}
            }
            if hooks.checkpoint_due() {
                let cp = checkpoint_of(&mut runner, attempts)?;
                hooks.checkpoint(runner.step(), cp);
            }
        }
        let (run, sim) = runner.finish()?;
        if !attempts.rerun(&run) {
            return Ok(Executed::Finished(run, sim));
        }
        hooks.rerun(attempts);
    }
}

/// A coordinator's collision job (`wire::CollisionJob`) as every worker runs it: the
/// set-up (the start gap `DEFAULT_GAP_R`, the orientation and its seed), the step plan,
/// the stop rule at the job's max time (or the default), the default thresholds, the
/// ledger cadence (`CollisionJob::ledger_cadence`), the frames and the continuation.
pub struct JobSetup {
    pub spec: CollisionSpec,
    pub prep: Prepared,
    pub plan: StepPlan,
    pub settings: RunSettings,
    /// At a fixed step the max time is held within the job's step bound (submission
    /// checked it with the nominal diameter; a built aggregate's outer radius, hence its
    /// default max time, can be a little larger): (the max time asked, the one run).
    pub max_time_cut: Option<(f64, f64)>,
}

impl JobSetup {
    pub fn of(job: &wire::CollisionJob, projectile: &Aggregate, target: &Aggregate) -> Result<JobSetup, KernelError> {
        let spec = CollisionSpec {
            velocity_m_s: job.velocity_m_s,
            impact_parameter: job.impact_parameter,
            orientation: job.orientation,
            seed: job.orientation_seed,
            gap_r: DEFAULT_GAP_R,
        };
        // Both aggregates in the job's material (the worker checked the files against
        // their recipes; this is the kernel's own guard).
        for (who, agg) in [("projectile", projectile), ("target", target)] {
            if agg.material != job.material {
                return Err(KernelError::invalid(
                    "material",
                    format!(
                        "the {who} aggregate is of {}, the job's material is {}: an aggregate is collided in its own material",
                        agg.material.name, job.material.name
                    ),
                ));
            }
        }
        let prep = prepare(projectile, target, &spec)?;
        let plan = StepPlan::of(&job.kernel, job.max_steps, &job.material);
        let asked = job.max_time_s.unwrap_or(prep.default_max_time_s());
        let mut max_time_s = asked;
        let mut max_time_cut = None;
        if let Some(dt) = plan.fixed_dt_s.filter(|dt| asked / dt > plan.max_steps as f64) {
            max_time_s = plan.max_steps as f64 * dt;
            max_time_cut = Some((asked, max_time_s));
        }
        let settings = RunSettings {
            rule: StopRule::with_max_time(max_time_s),
            thresholds: Thresholds::default(),
            record_every: job.ledger_cadence(),
            keep_frames: job.frames,
            extend_to_s: job.extend_undecided.filter(|f| *f > 1.0).map(|f| f * max_time_s),
        };
        Ok(JobSetup { spec, prep, plan, settings, max_time_cut })
    }

    /// The runs of this job: from the start, or continuing a checkpoint's (with the runs
    /// before it).
    pub fn attempts(&self, checkpoint: Option<&Checkpoint>) -> Attempts {
        let max_time_s = self.settings.rule.max_time_s;
        match checkpoint {
            Some(cp) => Attempts::resumed(self.plan, max_time_s, cp),
            None => Attempts::new(self.plan, self.spec.velocity_m_s, max_time_s),
        }
    }
}
