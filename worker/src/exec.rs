//! Running one job on the kernel (blocking; called on a thread of its own).

use kernel::aggregate::format;
use kernel::aggregate::recipe::{Build, Recipe};
use kernel::collision::{self, Checkpoint, CollisionRunner};
use kernel::Backend;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wire::{CollisionResult, JobResult, JobSpec, Progress};

/// What a job needs besides its spec.
#[derive(Default)]
pub struct Inputs {
    /// Collision: projectile and target aggregate files.
    pub aggregates: Vec<Vec<u8>>,
    pub checkpoint: Option<Vec<u8>>,
}

/// A checkpoint on its way to the upload task: (step, bytes).
pub type CheckpointSender = tokio::sync::mpsc::UnboundedSender<(u64, Vec<u8>)>;

/// Between the kernel thread and the runner: flags in, progress and checkpoints out.
pub struct Control {
    /// Shut down: checkpoint and return `Interrupted`.
    pub stop: Arc<AtomicBool>,
    /// Cancelled or lease lost: return `Cancelled` at once.
    pub cancel: AtomicBool,
    progress: Mutex<Progress>,
    checkpoint_every: Duration,
    /// Taken (closed) when the kernel is done, so the upload task ends.
    checkpoints: Mutex<Option<CheckpointSender>>,
}

impl Control {
    pub fn new(stop: Arc<AtomicBool>, checkpoint_every: Duration, checkpoints: CheckpointSender) -> Control {
        Control {
            stop,
            cancel: AtomicBool::new(false),
            progress: Mutex::new(Progress::default()),
            checkpoint_every,
            checkpoints: Mutex::new(Some(checkpoints)),
        }
    }
    pub fn progress(&self) -> Progress {
        self.progress.lock().unwrap().clone()
    }
    fn send_checkpoint(&self, step: u64, bytes: Vec<u8>) {
        if let Some(tx) = self.checkpoints.lock().unwrap().as_ref() {
            let _ = tx.send((step, bytes));
        }
    }
    /// No more checkpoints: the upload task finishes what it has and ends.
    pub fn close_checkpoints(&self) {
        self.checkpoints.lock().unwrap().take();
    }
}

/// A file a result refers to by hash, uploaded before the result.
#[derive(Clone, Debug)]
pub struct Artifact {
    /// `aggregate` or `ledger` (the coordinator validates each kind).
    pub kind: wire::ArtifactKind,
    pub bytes: Vec<u8>,
}

impl Artifact {
    pub fn hash(&self) -> String {
        crate::client::sha256_hex(&self.bytes)
    }
}

/// Why a job failed, and whether retrying can help.
#[derive(Clone, Debug, PartialEq)]
pub struct JobError {
    pub message: String,
    /// Bad input the coordinator could not check: the job is dead at once.
    pub permanent: bool,
}

impl JobError {
    /// Bad input: retrying cannot help.
    pub fn input(message: impl std::fmt::Display) -> JobError {
        JobError { message: message.to_string(), permanent: true }
    }
    /// Something that may not happen again (a fault, a mismatch): retried with backoff.
    pub fn transient(message: impl std::fmt::Display) -> JobError {
        JobError { message: message.to_string(), permanent: false }
    }
}

impl From<kernel::KernelError> for JobError {
    fn from(e: kernel::KernelError) -> JobError {
        JobError { message: input_error(&e), permanent: is_input(&e) }
    }
}

/// How one execution of a job on this worker ended (a collision's physical outcome is
/// `wire::Outcome`; how an attempt ended is the coordinator's attempt record).
pub enum JobEnd {
    Done {
        result: Box<JobResult>,
        artifacts: Vec<Artifact>,
    },
    /// Stopped for shutdown, with a checkpoint (step, bytes) when the job has one.
    Interrupted {
        checkpoint: Option<(u64, Vec<u8>)>,
    },
    Cancelled,
    Failed(JobError),
}

/// Run a job to its end (or until stopped or cancelled).
/// Run one job; collisions on `gpu` when given (in the job's precision), else on the CPU.
pub fn execute(spec: &JobSpec, inputs: Inputs, ctl: &Control, worker: &str, gpu: Option<&kernel::gpu::Gpu>) -> JobEnd {
    match spec {
        JobSpec::Noop => JobEnd::Done { result: Box::new(JobResult::Noop), artifacts: Vec::new() },
        JobSpec::Aggregate { recipe, precision } => aggregate(recipe, *precision, inputs.checkpoint, ctl, gpu),
        JobSpec::Collision(job) => match collide(job, inputs, ctl, worker, gpu) {
            Ok(o) => o,
            Err(e) => JobEnd::Failed(e),
        },
    }
}

/// Build an aggregate. Static compaction takes minutes to hours: its stages are the
/// job's progress; it checkpoints every `checkpoint_every` and on shutdown (at its next
/// check), and a claim with a checkpoint resumes the build where it stopped; a cancel
/// stops it at the next check. On a GPU runner it simulates on the GPU, in the job's
/// precision.
fn aggregate(
    recipe: &Recipe,
    precision: Option<wire::Precision>,
    checkpoint: Option<Vec<u8>>,
    ctl: &Control,
    gpu: Option<&kernel::gpu::Gpu>,
) -> JobEnd {
    let t0 = Instant::now();
    let precision = precision.unwrap_or(wire::Precision::F64);
    let backend = match runner_backend(gpu, wire::BackendChoice::Any, precision) {
        Ok(b) => b,
        Err(e) => return JobEnd::Failed(e),
    };
    let mut report = |p: &kernel::aggregate::sc::Progress| {
        *ctl.progress.lock().unwrap() = Progress {
            steps: p.total_steps,
            max_steps: 0,
            simulated_time_s: p.simulated_time_s,
            eta_s: None,
            e_kin_j: p.kinetic_energy_per_monomer_j * p.monomers as f64,
            e_total_j: 0.0,
            contacts: 0,
            wall_time_s: t0.elapsed().as_secs_f64(),
        };
    };
    let built = if recipe.method == wire::Method::Sc {
        match compaction(recipe, &backend, checkpoint, ctl, &mut report) {
            Ok(Ok(agg)) => Ok(agg),
            Ok(Err(end)) => return end,
            Err(e) => Err(e),
        }
    } else {
        recipe.build_on(&backend, &mut |p| {
            report(p);
            !(ctl.stop.load(Ordering::SeqCst) || ctl.cancel.load(Ordering::SeqCst))
        })
    };
    match built {
        Err(kernel::KernelError::Stopped) if ctl.cancel.load(Ordering::SeqCst) => JobEnd::Cancelled,
        Err(kernel::KernelError::Stopped) => JobEnd::Interrupted { checkpoint: None },
        Ok(agg) => {
            let bytes = format::to_bytes(&agg);
            let mut summary = serde_json::to_value(agg.structure()).unwrap_or_default();
            summary["provenance"] = serde_json::to_value(&agg.provenance).unwrap_or_default();
            summary["generation_time_s"] = serde_json::json!(t0.elapsed().as_secs_f64());
            let file = Artifact { kind: wire::ArtifactKind::Aggregate, bytes };
            JobEnd::Done {
                result: Box::new(JobResult::Aggregate { artifact: file.hash(), summary }),
                artifacts: vec![file],
            }
        }
        Err(e) => JobEnd::Failed(JobError {
            message: format!("aggregate recipe {}: {}", recipe.key(), input_error(&e)),
            permanent: is_input(&e),
        }),
    }
}

/// A static compaction that checkpoints: every `checkpoint_every` it stops at its next
/// check, sends a checkpoint and goes on; on shutdown it stops with one; on cancel it
/// stops. `Ok(Err(end))` is how a stopped build ended.
fn compaction(
    recipe: &Recipe,
    backend: &Backend,
    checkpoint: Option<Vec<u8>>,
    ctl: &Control,
    report: &mut dyn FnMut(&kernel::aggregate::sc::Progress),
) -> Result<Result<kernel::aggregate::Aggregate, JobEnd>, kernel::KernelError> {
    use kernel::aggregate::sc::{Checkpoint, Compaction};
    // A checkpoint of another build (or of an older format, such as SC's before it took
    // a φ definition) cannot continue this one: build from the recipe instead of failing
    // the job on every attempt.
    let resumable = checkpoint.and_then(|bytes| match serde_json::from_slice::<Checkpoint>(&bytes) {
        Ok(cp) if cp.target.is_of(recipe) => Some(cp),
        Ok(_) => {
            tracing::warn!("the checkpoint is of another build than {}: building from the recipe", recipe.key());
            None
        }
        Err(e) => {
            tracing::warn!("checkpoint of {} unreadable ({e}): building from the recipe", recipe.key());
            None
        }
    });
    let mut build = match resumable {
        Some(cp) => Compaction::resume_on(backend, cp)?,
        None => recipe.compaction(backend)?,
    };
    loop {
        let since = Instant::now();
        let r = build.run(&mut |p| {
            report(p);
            let due = since.elapsed() >= ctl.checkpoint_every;
            !(ctl.stop.load(Ordering::SeqCst) || ctl.cancel.load(Ordering::SeqCst) || due)
        });
        match r {
            Err(kernel::KernelError::Stopped) if ctl.cancel.load(Ordering::SeqCst) => {
                return Ok(Err(JobEnd::Cancelled))
            }
            Err(kernel::KernelError::Stopped) => {
                let bytes = match serde_json::to_vec(&build.checkpoint()?) {
                    Ok(b) => b,
                    Err(e) => return Ok(Err(JobEnd::Failed(JobError::transient(e)))),
                };
                if ctl.stop.load(Ordering::SeqCst) {
                    return Ok(Err(JobEnd::Interrupted { checkpoint: Some((build.step(), bytes)) }));
                }
                ctl.send_checkpoint(build.step(), bytes);
            }
            Ok(agg) => return Ok(Ok(agg)),
            Err(e) => return Err(e),
        }
    }
}

/// The backend this runner runs a job on: its GPU when it has one, else the CPU; a job
/// it cannot run (the claim matched capabilities, so a coordinator bug, not bad input)
/// is a transient failure.
fn runner_backend(
    gpu: Option<&kernel::gpu::Gpu>,
    choice: wire::BackendChoice,
    precision: wire::Precision,
) -> Result<Backend, JobError> {
    match gpu {
        Some(g) => {
            if !choice.allows(wire::Backend::Gpu) || !g.supports(precision) {
                return Err(JobError::transient(format!(
                    "runner on {} cannot run {precision} on {choice}",
                    g.info().name
                )));
            }
            Ok(Backend::Gpu { gpu: g.clone(), precision })
        }
        None => {
            let cpu = wire::Backend::Cpu;
            if !choice.allows(cpu) || !cpu.precisions().contains(&precision) {
                return Err(JobError::transient(format!(
                    "this runner is the cpu backend (f64 or mixed); the job asks for {precision} on {choice}"
                )));
            }
            Backend::cpu(precision).map_err(|e| JobError::transient(e.to_string()))
        }
    }
}

/// `field: message` for bad input, the error otherwise.
fn input_error(e: &kernel::KernelError) -> String {
    match e {
        kernel::KernelError::Invalid { field, message } => format!("{field}: {message}"),
        e => e.to_string(),
    }
}

/// Bad input, or a run that blew up (a non-finite state is deterministic: the same
/// inputs blow up again on every attempt).
fn is_input(e: &kernel::KernelError) -> bool {
    matches!(
        e,
        kernel::KernelError::Invalid { .. }
            | kernel::KernelError::TimeStepTooLarge { .. }
            | kernel::KernelError::NonFinite { .. }
    )
}

/// The worker's side of the collision pipeline (`collision::execute`): the heartbeat's
/// progress, a cancel or a shutdown between pieces, a checkpoint every
/// `checkpoint_every` (sent to the upload task).
struct WorkerHooks<'a> {
    ctl: &'a Control,
    /// The job's start on this worker, and the current run's (the rate of its steps).
    t0: Instant,
    t_run: Instant,
    start_step: u64,
    last_checkpoint: Instant,
    velocity_m_s: f64,
}

impl collision::Hooks for WorkerHooks<'_> {
    fn progress(&mut self, runner: &CollisionRunner, _: &collision::Attempts) {
        let row = runner.last_row();
        let elapsed = self.t_run.elapsed().as_secs_f64();
        let rate = (runner.step().saturating_sub(self.start_step)) as f64 / elapsed.max(1e-9);
        *self.ctl.progress.lock().unwrap() = Progress {
            steps: runner.step(),
            max_steps: runner.max_steps(),
            simulated_time_s: runner.step() as f64 * runner.sim().dt(),
            eta_s: (rate > 0.0).then(|| runner.max_steps().saturating_sub(runner.step()) as f64 / rate),
            e_kin_j: row.e_kin + row.e_rot,
            e_total_j: row.e_total,
            contacts: row.contacts as u64,
            wall_time_s: self.t0.elapsed().as_secs_f64(),
        };
    }
    fn halt(&mut self) -> Option<collision::Halt> {
        if self.ctl.cancel.load(Ordering::SeqCst) {
            Some(collision::Halt::Cancel)
        } else if self.ctl.stop.load(Ordering::SeqCst) {
            Some(collision::Halt::Stop)
        } else {
            None
        }
    }
    fn checkpoint_due(&mut self) -> bool {
        self.last_checkpoint.elapsed() >= self.ctl.checkpoint_every
    }
    fn checkpoint(&mut self, step: u64, cp: Checkpoint) {
        match serde_json::to_vec(&cp) {
            Ok(bytes) => self.ctl.send_checkpoint(step, bytes),
            Err(e) => tracing::warn!("checkpoint at step {step} not sent: {e}"),
        }
        self.last_checkpoint = Instant::now();
    }
    fn rerun(&mut self, attempts: &collision::Attempts) {
        tracing::info!(
            "job at {} m/s: energy error {:.3e} over the tolerance {:.3e} at dt {:.3e} s; again at dt {:.3e} s",
            self.velocity_m_s,
            attempts.rejected.last().map_or(f64::NAN, |a| a.energy_error_rel),
            attempts.plan.tolerance,
            attempts.rejected.last().map_or(f64::NAN, |a| a.dt_s),
            attempts.dt_s()
        );
        // The next run starts from step 0: its rate from its own start.
        self.t_run = Instant::now();
        self.start_step = 0;
    }
}

fn collide(
    job: &wire::CollisionJob,
    inputs: Inputs,
    ctl: &Control,
    worker: &str,
    gpu: Option<&kernel::gpu::Gpu>,
) -> Result<JobEnd, JobError> {
    let backend = runner_backend(gpu, job.kernel.backend, job.kernel.precision)?;
    let [p, t] = inputs.aggregates.as_slice() else {
        return Err(JobError::input("a collision needs two aggregate files"));
    };
    let projectile = format::from_bytes(p).map_err(|e| JobError::input(format!("projectile: {e}")))?;
    let target = format::from_bytes(t).map_err(|e| JobError::input(format!("target: {e}")))?;
    // The set-up every worker runs a job with (kernel::collision::JobSetup): the gap,
    // orientation, step plan, stop rule, ledger cadence (a row every 100 steps, or less
    // often where the job's step bound would make more rows than a ledger may hold: the
    // coordinator refuses a ledger past the job's bound), frames and continuation.
    let mut setup = collision::JobSetup::of(job, &projectile, &target).map_err(JobError::from)?;
    if let Some((asked, run_to)) = setup.max_time_cut {
        tracing::warn!(
            "job at {} m/s: max time {asked:.4e} s at dt {:e} s is over the sweep's bound of {} steps; \
             it runs to {run_to:.4e} s",
            job.velocity_m_s,
            setup.plan.fixed_dt_s.unwrap_or(f64::NAN),
            setup.plan.max_steps
        );
    }
    // A checkpoint continues the run it was taken in, with the runs before it.
    let checkpoint: Option<Checkpoint> = match &inputs.checkpoint {
        Some(bytes) => {
            Some(serde_json::from_slice(bytes).map_err(|e| JobError::transient(format!("checkpoint: {e}")))?)
        }
        None => None,
    };
    let mut attempts = setup.attempts(checkpoint.as_ref());
    let resumed_from_step = checkpoint.as_ref().map(|cp| cp.step);
    let t0 = Instant::now();
    let mut hooks = WorkerHooks {
        ctl,
        t0,
        t_run: Instant::now(),
        start_step: checkpoint.as_ref().map_or(0, |cp| cp.step),
        last_checkpoint: Instant::now(),
        velocity_m_s: job.velocity_m_s,
    };
    let (run, mut sim) =
        match collision::execute(&backend, &mut setup.prep, &setup.settings, &mut attempts, checkpoint, &mut hooks)
            .map_err(JobError::from)?
        {
            collision::Executed::Finished(run, sim) => (run, sim),
            collision::Executed::Cancelled => return Ok(JobEnd::Cancelled),
            collision::Executed::Stopped(cp) => {
                let bytes = serde_json::to_vec(&cp).map_err(JobError::transient)?;
                return Ok(JobEnd::Interrupted { checkpoint: Some((cp.step, bytes)) });
            }
        };
    let wall = t0.elapsed().as_secs_f64();
    // The ledger travels as an artifact: a long collision's is megabytes.
    let ledger = Artifact { kind: wire::ArtifactKind::Ledger, bytes: wire::ledger::encode_rows(&run.ledger) };
    // The frames too (a few moments of the collision, for the page's 3D view and export).
    let frames = run.frames.as_ref().map(|f| Artifact { kind: wire::ArtifactKind::Frames, bytes: f.encode() });
    // The kernel's report (the same as `collide` prints), plus who ran it and the
    // aggregates' artifact hashes.
    let threads = rayon::current_num_threads();
    let (rule, thresholds) = (&setup.settings.rule, &setup.settings.thresholds);
    let prov = collision::provenance_of(&*sim, &projectile, &target, &setup.spec, rule, thresholds, threads);
    let prov = prov.with_recipes(Some(job.projectile.recipe.clone()), Some(job.target.recipe.clone()));
    let r = collision::Report::new(&run, &setup.prep, sim.as_mut(), prov, &attempts).map_err(JobError::from)?;
    let mut result = CollisionResult {
        wall_time_s: wall,
        resumed_from_step,
        ledger_artifact: Some(ledger.hash()),
        ledger_rows: run.ledger.len() as u64,
        frames_artifact: frames.as_ref().map(Artifact::hash),
        ..CollisionResult::from(&r)
    };
    result.provenance.worker = Some(worker.to_string());
    result.provenance.projectile_artifact = Some(job.projectile.hash.clone());
    result.provenance.target_artifact = Some(job.target.hash.clone());
    let artifacts = std::iter::once(ledger).chain(frames).collect();
    Ok(JobEnd::Done { result: Box::new(JobResult::Collision(result)), artifacts })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sc_job_of(seed: u64) -> JobSpec {
        JobSpec::Aggregate { recipe: Recipe::sc(6.0, 0.5, wire::PhiDefinition::Gyration, seed), precision: None }
    }

    fn sc_job() -> JobSpec {
        sc_job_of(1)
    }

    /// A static-compaction build (minutes to hours) reports progress, stops at its next
    /// check on shutdown with a checkpoint (the job goes back to the queue), resumes from
    /// that checkpoint where it stopped, sends checkpoints as it goes, and stops on cancel.
    #[test]
    fn an_sc_build_checkpoints_resumes_and_stops_on_shutdown_and_on_cancel() {
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let ctl = Control::new(Arc::new(AtomicBool::new(true)), Duration::from_secs(60), tx.clone());
        let t0 = Instant::now();
        let JobEnd::Interrupted { checkpoint: Some((step, bytes)) } =
            execute(&sc_job(), Inputs::default(), &ctl, "test", None)
        else {
            panic!("no checkpoint on shutdown");
        };
        assert_eq!(step, ctl.progress().steps, "checkpointed where it stopped");
        assert!(step > 0 && t0.elapsed() < Duration::from_secs(30), "did not stop at the first check");
        // Resumed: it goes on from there, and with checkpoints due at every check it
        // sends one at each (the build runs until the channel has three).
        let stop = Arc::new(AtomicBool::new(false));
        let ctl = Arc::new(Control::new(stop.clone(), Duration::ZERO, tx.clone()));
        let (c2, s2) = (ctl.clone(), stop.clone());
        let run = std::thread::spawn(move || {
            execute(&sc_job(), Inputs { aggregates: Vec::new(), checkpoint: Some(bytes) }, &c2, "test", None)
        });
        let mut sent = Vec::new();
        while sent.len() < 3 {
            sent.push(rx.blocking_recv().expect("a checkpoint").0);
        }
        s2.store(true, Ordering::SeqCst);
        let end = run.join().unwrap();
        assert!(matches!(end, JobEnd::Interrupted { checkpoint: Some(_) }));
        assert!(sent[0] > step && sent.windows(2).all(|w| w[1] > w[0]), "resumed at {step}, sent {sent:?}");
        // A checkpoint of another build (another seed), or one that does not read (an
        // older format), is not resumed: the build starts from its recipe (it stops at
        // its first check, as a fresh one does) instead of failing at every attempt.
        let ctl = Control::new(Arc::new(AtomicBool::new(true)), Duration::from_secs(60), tx.clone());
        let JobEnd::Interrupted { checkpoint: Some((other_step, other)) } =
            execute(&sc_job_of(2), Inputs::default(), &ctl, "test", None)
        else {
            panic!("no checkpoint on shutdown");
        };
        assert_eq!(other_step, step);
        for foreign in [other, b"{\"version\": 1}".to_vec()] {
            let end =
                execute(&sc_job(), Inputs { aggregates: Vec::new(), checkpoint: Some(foreign) }, &ctl, "test", None);
            let JobEnd::Interrupted { checkpoint: Some((s, _)) } = end else { panic!("no checkpoint") };
            assert_eq!(s, step, "started from the recipe");
        }
        let ctl = Control::new(Arc::new(AtomicBool::new(false)), Duration::from_secs(60), tx);
        ctl.cancel.store(true, Ordering::SeqCst);
        assert!(matches!(execute(&sc_job(), Inputs::default(), &ctl, "test", None), JobEnd::Cancelled));
    }
}
