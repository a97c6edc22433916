//! Running a prepared collision: the runner (advance, checkpoint, resume, finish) and
//! the runs of a step plan (`Attempts`); the one loop every caller drives them with is
//! `execute` (execute.rs).

use super::*;

/// A collision's progress at any step: everything the step depends on (the state with
/// its forces and its contact store's layout, the stop rule's history, the ledger and
/// its running sums), so a resumed run ends as the uninterrupted one would, bit for bit
/// on the CPU backend (`kernel/tests/resume.rs`). Serialises to JSON.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Checkpoint {
    pub version: u32,
    /// The kernel state (`Engine::final_state`).
    pub state: Scene,
    pub step: u64,
    pub touched_at_s: Option<f64>,
    pub diss_history: Vec<(u64, f64)>,
    pub ledger: Vec<LedgerRow>,
    pub coordination_number_before: f64,
    /// The ledger row at `step` (its booked energies are the running sums a resumed run
    /// continues from; the last recorded row may be older). Absent in older
    /// checkpoints, which resume from the last recorded row.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub counters: Option<LedgerRow>,
    /// The backend's running sums where a row would round or fold them
    /// (`Engine::exact_sums`; then `counters` is absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exact_sums: Option<Vec<f64>>,
    /// The frames kept so far (`crate::frames::FrameLog`); absent when none are kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<crate::frames::FrameLog>,
    /// The runs of this collision before this one, which missed the tolerance
    /// (`Attempts`): set by the caller that keeps them; this run's step is the state's.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rejected_attempts: Vec<Attempt>,
}

/// The checkpoint format's version (in `wire`: the coordinator checks uploads against it).
pub const CHECKPOINT_VERSION: u32 = wire::CHECKPOINT_VERSION;

/// The touch frame is taken at the first multiple of this many steps at or after the first
/// contact across the bodies (an impact lasts a few hundred steps at the default step).
pub const TOUCH_FRAME_STEPS: u64 = 10;

/// A collision being run: step it in pieces (`advance`), checkpoint between pieces,
/// `finish` when the stop rule has fired.
pub struct CollisionRunner<'a> {
    prep: &'a Prepared,
    rule: StopRule,
    thresholds: Thresholds,
    record_every: u64,
    sim: Box<dyn Engine>,
    step: u64,
    max_steps: u64,
    touched_at: Option<f64>,
    diss_history: Vec<(u64, f64)>,
    ledger: Vec<LedgerRow>,
    nc_before: f64,
    reach: f64,
    stop: Option<CollisionStop>,
    /// `prep.impact_energy_j()`, once.
    impact_energy_j: f64,
    frames: FrameLog,
    extended: bool,
}

/// Where a runner starts from: the first step (0) or a checkpoint's progress.
struct From {
    step: u64,
    touched_at: Option<f64>,
    diss_history: Vec<(u64, f64)>,
    ledger: Vec<LedgerRow>,
    nc_before: f64,
}

impl<'a> CollisionRunner<'a> {
    /// A run of `prep` from its start on `backend` under `settings` (its stop rule,
    /// thresholds, ledger cadence and frames).
    pub fn start(
        backend: &Backend,
        prep: &'a Prepared,
        settings: &RunSettings,
    ) -> Result<CollisionRunner<'a>, KernelError> {
        let mut sim = backend.create(&prep.scene)?;
        sim.set_split(prep.projectile_monomers);
        let nc_before = 2.0 * sim.snapshot()?.pairs.len() as f64 / sim.len() as f64;
        let first = sim.ledger_row()?;
        crate::engine::check_finite(sim.as_mut(), &first)?;
        let from = From { step: 0, touched_at: None, diss_history: Vec::new(), ledger: vec![first], nc_before };
        let mut r = Self::with(prep, settings, sim, from);
        r.keep_frames(settings.keep_frames)?;
        Ok(r)
    }

    /// Continue from a checkpoint of the same prepared collision.
    pub fn resume(
        backend: &Backend,
        prep: &'a Prepared,
        settings: &RunSettings,
        cp: Checkpoint,
    ) -> Result<CollisionRunner<'a>, KernelError> {
        if cp.version != CHECKPOINT_VERSION {
            return Err(KernelError::invalid(
                "checkpoint.version",
                format!("{} is not the supported version {CHECKPOINT_VERSION}", cp.version),
            ));
        }
        if cp.state.particles.positions_m.len() != prep.scene.particles.positions_m.len() {
            return Err(KernelError::invalid("checkpoint.state", "monomer count differs from the prepared collision"));
        }
        let last = cp.ledger.last().ok_or_else(|| KernelError::invalid("checkpoint.ledger", "empty"))?;
        let counters = cp.counters.as_ref().unwrap_or(last);
        if counters.step != cp.step && cp.counters.is_some() {
            return Err(KernelError::invalid("checkpoint.counters", "is not the row of the checkpoint's step"));
        }
        let mut sim = backend.create(&cp.state)?;
        sim.set_split(prep.projectile_monomers);
        sim.restore_counters(cp.step, counters)?;
        if let Some(sums) = &cp.exact_sums {
            sim.restore_exact_sums(sums)?;
        }
        let from = From {
            step: cp.step,
            touched_at: cp.touched_at_s,
            diss_history: cp.diss_history,
            ledger: cp.ledger,
            nc_before: cp.coordination_number_before,
        };
        let mut r = Self::with(prep, settings, sim, from);
        if let Some(f) = cp.frames {
            r.frames = f;
        }
        r.keep_frames(settings.keep_frames)?;
        Ok(r)
    }

    fn with(prep: &'a Prepared, settings: &RunSettings, sim: Box<dyn Engine>, from: From) -> CollisionRunner<'a> {
        // "Within interaction range": closer than the break distance 2r + δ_c.
        let reach = 2.0 * sim.derived().radius + sim.derived().pair.delta_c;
        let rule = settings.rule;
        let max_steps = (rule.max_time_s / sim.dt()).ceil() as u64;
        CollisionRunner {
            prep,
            rule,
            thresholds: settings.thresholds,
            record_every: settings.record_every.max(1),
            sim,
            step: from.step,
            max_steps,
            touched_at: from.touched_at,
            diss_history: from.diss_history,
            ledger: from.ledger,
            nc_before: from.nc_before,
            reach,
            stop: None,
            impact_energy_j: prep.impact_energy_j(),
            frames: FrameLog::new(0, rule.check_every_steps),
            extended: false,
        }
    }

    /// Keep `n` frames of the collision (`crate::frames`: end, touch, turning point,
    /// start, then evenly spaced ones). Call before the first `advance`; a resumed
    /// runner keeps its checkpoint's frames when it asked for the same `n`.
    pub fn keep_frames(&mut self, n: u32) -> Result<(), KernelError> {
        if self.frames.keep == n.min(wire::frames::MAX_FRAMES) {
            return Ok(());
        }
        self.frames = FrameLog::new(n, self.rule.check_every_steps);
        if self.step == 0 && self.frames.wants_start() {
            let s = self.sim.snapshot()?;
            self.frames.set_start(&s);
        }
        Ok(())
    }

    pub fn step(&self) -> u64 {
        self.step
    }
    pub fn max_steps(&self) -> u64 {
        self.max_steps
    }
    pub fn sim(&self) -> &dyn Engine {
        self.sim.as_ref()
    }
    pub fn last_row(&self) -> &LedgerRow {
        self.ledger.last().expect("a ledger has its first row")
    }
    pub fn is_done(&self) -> bool {
        self.stop.is_some() || self.step >= self.max_steps
    }

    /// A run that reached its maximum time before the stop rule fired (it would be
    /// `undecided`) continues from where it is up to `cap_s` (`extend_undecided`): the
    /// stop rule's maximum time becomes `cap_s` and `advance` goes on. Returns whether
    /// it did; a run that stopped by the rule, or a cap not beyond the maximum time, is
    /// left as it is. The same steps as one run with `cap_s` as its maximum time.
    pub fn extend_undecided(&mut self, cap_s: f64) -> bool {
        let beyond = cap_s.partial_cmp(&self.rule.max_time_s) == Some(std::cmp::Ordering::Greater);
        if self.stop.is_some() || self.step < self.max_steps || !beyond {
            return false;
        }
        self.rule.max_time_s = cap_s;
        self.max_steps = (cap_s / self.sim.dt()).ceil() as u64;
        self.extended = self.step < self.max_steps;
        self.extended
    }

    pub fn checkpoint(&mut self) -> Result<Checkpoint, KernelError> {
        let exact = self.sim.exact_sums()?;
        Ok(Checkpoint {
            version: CHECKPOINT_VERSION,
            state: self.sim.final_state(&self.prep.scene)?,
            step: self.step,
            touched_at_s: self.touched_at,
            diss_history: self.diss_history.clone(),
            ledger: self.ledger.clone(),
            coordination_number_before: self.nc_before,
            // A backend with exact sums is read without a ledger row (which would fold
            // its pending losses early); the others give the row of this step.
            counters: if exact.is_some() { None } else { Some(self.sim.ledger_row()?) },
            exact_sums: exact,
            frames: (self.frames.keep > 0).then(|| self.frames.clone()),
            rejected_attempts: Vec::new(),
        })
    }

    /// Run up to `steps` more steps; stops early when the stop rule fires. Returns
    /// whether the collision is finished.
    pub fn advance(&mut self, steps: u64) -> Result<bool, KernelError> {
        let n = self.sim.len();
        let dt = self.sim.dt();
        let end = self.step.saturating_add(steps).min(self.max_steps);
        let (check_every, record_every) = (self.rule.check_every_steps.max(1), self.record_every);
        while self.stop.is_none() && self.step < end {
            // To the next check, record or end, in one piece (the GPU runs it in one go).
            let mut next =
                end.min((self.step / check_every + 1) * check_every).min((self.step / record_every + 1) * record_every);
            // Until the touch frame is taken, to each multiple of `TOUCH_FRAME_STEPS`, so
            // that it shows the touch (issue 43: taken at the first check after it, up to
            // 200 steps on, the velocities had reversed). Multiples, not pieces from
            // wherever a run resumed: the frame's step is the same however it is cut.
            if self.frames.wants_touch() {
                next = next.min((self.step / TOUCH_FRAME_STEPS + 1) * TOUCH_FRAME_STEPS);
            }
            self.sim.advance(next - self.step)?;
            self.step = next;
            let step = self.step;
            // The engine watches every step: a contact between the aggregates may form
            // and break between checks.
            if self.touched_at.is_none() {
                if let Some(s) = self.sim.touched_step()? {
                    self.touched_at = Some(s as f64 * dt);
                }
            }
            // The touch frame: the first multiple of `TOUCH_FRAME_STEPS` at or after the
            // touch.
            if self.touched_at.is_some() && self.frames.wants_touch() && step.is_multiple_of(TOUCH_FRAME_STEPS) {
                let snap = self.sim.snapshot()?;
                self.frames.set_touch(step, step as f64 * dt, &snap);
            }
            let check = step.is_multiple_of(check_every);
            let record = step.is_multiple_of(record_every);
            if !(record || check) {
                continue;
            }
            let row = self.sim.ledger_row()?;
            crate::engine::check_finite(self.sim.as_mut(), &row)?;
            if record {
                self.ledger.push(row.clone());
            }
            if check && self.touched_at.is_some() {
                // γ now: debris flying off a body that holds most of the mass does not
                // decide the outcome (the body may still break up); that case ends
                // when the dissipation settles.
                let snap = self.sim.snapshot()?;
                if self.frames.keep > 0 {
                    let elastic = row.u_normal + row.u_roll + row.u_slide + row.u_twist;
                    self.frames.observe(step, step as f64 * dt, elastic, &snap);
                }
                let set = FragmentSet::of(&snap.pos, &snap.vel, &snap.pairs);
                let gamma = *set.monomers.iter().max().unwrap() as f64 / n as f64;
                // Settling decides only where one body holds more than the sticking γ
                // *and* the projectile is not leaving: a projectile that bounces off a
                // larger target (which alone holds more than that γ) is still receding
                // and ends as `separated` (issue 38). The projectile leaves when a piece
                // outside the target's remnant holds half of its monomers or more.
                let (counts, _) = counts_of(&set, self.prep.projectile_monomers.clamp(1, n));
                let leaving = 2 * counts.projectile_piece >= counts.projectile;
                let dominant = gamma > self.thresholds.sticking_gamma && !leaving;
                if !dominant && separated(&snap.pos, &set, self.reach) {
                    self.stop = Some(CollisionStop::Separated);
                    break;
                }
                let diss = row.diss_contact
                    + row.diss_damping
                    + row.diss_rolling
                    + row.diss_sliding
                    + row.diss_twisting
                    + row.diss_viscous;
                self.diss_history.push((step, diss));
                // the dissipation of a window ago, if the run is that old
                let window = self.rule.settle_window_steps;
                let then = self.diss_history.iter().rev().find(|(s, _)| s + window <= step).copied();
                if let (true, Some((_, d0))) = (dominant, then) {
                    if (diss - d0).abs() < self.rule.settle_fraction * self.impact_energy_j {
                        self.stop = Some(CollisionStop::Settled);
                        break;
                    }
                }
                // Older entries than the one a window ago are never looked at again.
                if let Some(k) = self.diss_history.iter().rposition(|(s, _)| s + window <= step) {
                    self.diss_history.drain(..k);
                }
            }
        }
        Ok(self.is_done())
    }

    /// The result (call when `advance` returned true; earlier, it is the result so far
    /// with stop reason `max_time`).
    pub fn finish(mut self) -> Result<(CollisionRun, Box<dyn Engine>), KernelError> {
        let mut stop = self.stop.unwrap_or(CollisionStop::MaxTime);
        if self.touched_at.is_none() && stop == CollisionStop::MaxTime {
            stop = CollisionStop::NoContact;
        }
        if self.ledger.last().map(|r| r.step) != Some(self.sim.step_count()) {
            self.ledger.push(self.sim.ledger_row()?);
        }
        let snap = self.sim.snapshot()?;
        let mut analysis = analyse(
            &snap.pos,
            &snap.vel,
            &snap.pairs,
            self.prep.velocity_m_s,
            &self.thresholds,
            Some(self.prep.projectile_monomers),
        );
        // The remnant's compaction: its monomers now and where they were at the start.
        if let (false, InitialContacts::List(list)) =
            (analysis.remnant_members.is_empty(), &self.prep.scene.initial_contacts)
        {
            let r = self.sim.derived().radius;
            let start: Vec<V3> = self.prep.scene.particles.positions_m.iter().map(|p| V3::from_array(*p)).collect();
            let bonds: Vec<(usize, usize)> = list.iter().map(|c| (c.i, c.j)).collect();
            let members = &analysis.remnant_members;
            analysis.remnant = Some(Remnant {
                after: body_structure(members, &snap.pos, &snap.pairs, r),
                start: body_structure(members, &start, &bonds, r),
            });
        }
        let frames = std::mem::take(&mut self.frames)
            .finish(
                self.step,
                self.step as f64 * self.sim.dt(),
                &snap,
                self.sim.derived().radius,
                self.prep.projectile_monomers,
            )
            .map(|f| f.of_material(self.sim.material()));
        let run = CollisionRun {
            record_every_steps: self.record_every,
            max_time_s: self.rule.max_time_s,
            extended: self.extended,
            stop_reason: stop,
            steps: self.step,
            simulated_time_s: self.step as f64 * self.sim.dt(),
            touched_at_s: self.touched_at,
            ledger: self.ledger,
            analysis,
            coordination_number_before: self.nc_before,
            frames,
        };
        Ok((run, self.sim))
    }
}

/// The runs of one collision under a step plan (`wire::accuracy`, docs/accuracy.md):
/// the step the next run takes, and after each run whether it is recorded or the
/// collision runs again from the start at a smaller step. `collide`, the worker and
/// `reproduce` drive their runs through it.
#[derive(Clone, Debug)]
pub struct Attempts {
    pub plan: StepPlan,
    pub max_time_s: f64,
    /// The runs so far that missed the tolerance, oldest first.
    pub rejected: Vec<Attempt>,
    dt_s: f64,
}

impl Attempts {
    /// The first run of a collision at `velocity_m_s` with this maximum time.
    pub fn new(plan: StepPlan, velocity_m_s: f64, max_time_s: f64) -> Attempts {
        Attempts { plan, max_time_s, rejected: Vec::new(), dt_s: plan.first(velocity_m_s, max_time_s) }
    }

    /// Continue a run from its checkpoint: its rejected runs, its step the state's.
    pub fn resumed(plan: StepPlan, max_time_s: f64, cp: &Checkpoint) -> Attempts {
        Attempts { plan, max_time_s, rejected: cp.rejected_attempts.clone(), dt_s: cp.state.dt_s }
    }

    /// The step of the current run.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// After a finished run at `dt_s()`: `true` when it missed the tolerance and a run at
    /// a smaller step may still meet it (the run is then rejected and `dt_s()` is the new
    /// step); `false` when this run is the one to record (met, or nothing left to try).
    pub fn rerun(&mut self, run: &CollisionRun) -> bool {
        let err = crate::ledger::energy_error_rel(&run.ledger);
        if self.plan.meets(err) {
            return false;
        }
        let mut tried = self.rejected.clone();
        tried.push(Attempt {
            dt_s: self.dt_s,
            steps: run.steps,
            energy_error_rel: err,
            stop_reason: run.stop_reason,
            provisional_outcome: run.analysis.outcome,
        });
        match self.plan.next(&tried, self.max_time_s) {
            Some(dt) => {
                self.rejected = tried;
                self.dt_s = dt;
                true
            }
            None => false,
        }
    }
}

/// How a collision is run, besides its step plan: the stop rule and thresholds, the
/// ledger's cadence, the frames kept (0: none) and how far an undecided run continues.
#[derive(Clone, Copy, Debug)]
pub struct RunSettings {
    pub rule: StopRule,
    pub thresholds: Thresholds,
    pub record_every: u64,
    pub keep_frames: u32,
    /// A run that reaches its maximum time undecided continues from where it is up to
    /// this maximum time (`extend_undecided` of a sweep: a factor of the max time).
    pub extend_to_s: Option<f64>,
}

impl RunSettings {
    /// A stop rule, thresholds and ledger cadence; no frames, no continuation.
    pub fn new(rule: &StopRule, thresholds: &Thresholds, record_every: u64) -> RunSettings {
        RunSettings { rule: *rule, thresholds: *thresholds, record_every, keep_frames: 0, extend_to_s: None }
    }

    /// The defaults of every collision at this maximum time.
    pub fn with_max_time(max_time_s: f64) -> RunSettings {
        RunSettings {
            rule: StopRule::with_max_time(max_time_s),
            thresholds: Thresholds::default(),
            record_every: DEFAULT_RECORD_EVERY_STEPS,
            keep_frames: 0,
            extend_to_s: None,
        }
    }
}

/// One run of a prepared collision at its own step until the stop rule fires (no step
/// plan: the run is recorded whatever its error), through `execute`.
pub fn run(
    backend: &Backend,
    prep: &Prepared,
    settings: &RunSettings,
) -> Result<(CollisionRun, Box<dyn Engine>), KernelError> {
    let plan = StepPlan::fixed(prep.scene.dt_s, wire::accuracy::DEFAULT_ENERGY_TOLERANCE, u64::MAX);
    let mut attempts = Attempts::new(plan, prep.velocity_m_s, settings.rule.max_time_s);
    execute(backend, &mut prep.clone(), settings, &mut attempts, None, &mut NoHooks)?.finished()
}
