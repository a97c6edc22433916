//! What a finished collision reports: the run, its provenance, the report (and the wire
//! result it converts into).

use super::*;

#[derive(Clone, Debug, Serialize)]
pub struct CollisionRun {
    /// A ledger row every this many steps (and at both ends).
    pub record_every_steps: u64,
    /// The maximum time the run ended under: the stop rule's, or further where an
    /// undecided run was continued (`CollisionRunner::extend_undecided`).
    pub max_time_s: f64,
    /// The run was continued past its first maximum time.
    pub extended: bool,
    pub stop_reason: CollisionStop,
    pub steps: u64,
    pub simulated_time_s: f64,
    pub touched_at_s: Option<f64>,
    pub ledger: Vec<LedgerRow>,
    pub analysis: Analysis,
    pub coordination_number_before: f64,
    /// The frames kept (`CollisionRunner::keep_frames`); absent when none were asked for.
    #[serde(skip)]
    pub frames: Option<wire::frames::Frames>,
}

pub use wire::Provenance;

/// The provenance of a run on `sim` of these aggregates under these rules: everything
/// that determined its result (`wire::Provenance`), as `collide`, the worker and
/// `reproduce` record it.
pub fn provenance_of(
    sim: &dyn Engine,
    projectile: &crate::aggregate::Aggregate,
    target: &crate::aggregate::Aggregate,
    collision: &CollisionSpec,
    stop_rule: &StopRule,
    thresholds: &Thresholds,
    threads: usize,
) -> Provenance {
    Provenance {
        code_version: env!("CARGO_PKG_VERSION").into(),
        commit: env!("BOUNCEMAP_COMMIT").into(),
        tree_modified: env!("BOUNCEMAP_TREE_MODIFIED").into(),
        engine: sim.info(),
        dt_s: sim.dt(),
        material: sim.material().clone(),
        model: *sim.model(),
        projectile: projectile.provenance.clone(),
        target: target.provenance.clone(),
        projectile_recipe: None,
        target_recipe: None,
        projectile_sha256: sha256_hex(&crate::aggregate::format::to_bytes(projectile)),
        target_sha256: sha256_hex(&crate::aggregate::format::to_bytes(target)),
        collision: collision.clone(),
        stop_rule: *stop_rule,
        thresholds: *thresholds,
        record_every_steps: 0,
        energy_tolerance: wire::accuracy::DEFAULT_ENERGY_TOLERANCE,
        dt_fixed: false,
        threads,
        worker: None,
        projectile_artifact: None,
        target_artifact: None,
        unknown: Default::default(),
    }
}

pub use wire::sha256_hex;

/// What a finished collision reports (§10), the same for `bouncemap collide` and the
/// worker's result (which sends the ledger as an artifact and adds who ran it).
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub gamma: f64,
    pub gamma2: f64,
    /// The verdict (`wire::accuracy::verdict`): the classifier's outcome when the run
    /// decided it within the tolerance, else `undecided` or `inaccurate`.
    pub outcome: Outcome,
    /// The classifier's outcome of the end state, whatever the verdict.
    pub provisional_outcome: Outcome,
    /// The recorded run's time step and the tolerance it was judged by.
    pub dt_s: f64,
    pub energy_tolerance: f64,
    /// Earlier runs at larger steps whose error missed the tolerance.
    pub rejected_attempts: Vec<Attempt>,
    pub fragments: usize,
    /// The largest fragments first (at most 10).
    pub fragment_list: Vec<Fragment>,
    pub restitution: Option<f64>,
    pub coordination_number_before: f64,
    pub coordination_number_after: f64,
    pub stop_reason: CollisionStop,
    pub simulated_time_s: f64,
    pub max_time_s: f64,
    pub touched_at_s: Option<f64>,
    pub steps: u64,
    pub monomers: usize,
    /// The two bodies' masses, the mass transfer (`Analysis::mass_transfer`) and every
    /// fragment's mass as (kg, how many) runs, largest first (issue 30).
    pub projectile_mass_kg: f64,
    pub target_mass_kg: f64,
    pub mass_transfer: Option<f64>,
    pub fragment_masses_kg: Vec<(f64, u64)>,
    pub impact_energy_j: f64,
    /// The ledger's conservation error (`ledger::energy_error_rel`).
    pub energy_error_rel: f64,
    /// SHA-256 of the final state (`Engine::final_state`'s particles, contacts, their
    /// layout and time, as JSON): equal bits, equal hash.
    pub final_state_sha256: String,
    pub provenance: Provenance,
}

impl Report {
    /// The report of a finished run of `prep` on `sim` with this provenance, judged by
    /// the attempts' plan (the run is the last of `attempts`).
    pub fn new(
        run: &CollisionRun,
        prep: &Prepared,
        sim: &mut dyn Engine,
        mut provenance: Provenance,
        attempts: &Attempts,
    ) -> Result<Report, KernelError> {
        provenance.record_every_steps = run.record_every_steps;
        // An extended run's maximum time is the one it ran to (`reproduce` runs to it).
        provenance.stop_rule.max_time_s = run.max_time_s;
        provenance.energy_tolerance = attempts.plan.tolerance;
        provenance.dt_fixed = attempts.plan.fixed_dt_s.is_some();
        let energy_error_rel = crate::ledger::energy_error_rel(&run.ledger);
        let s = sim.final_state(&prep.scene)?;
        // The state alone (particles, contacts and their layout, time), not the settings
        // the template carries.
        let state = serde_json::to_string(&(&s.particles, &s.initial_contacts, &s.contact_layout, s.start_time_s))
            .expect("a state serialises");
        let a = &run.analysis;
        let m = prep.monomer_mass_kg();
        Ok(Report {
            gamma: a.gamma,
            gamma2: a.gamma2,
            outcome: wire::accuracy::verdict(a.outcome, run.stop_reason, energy_error_rel, attempts.plan.tolerance),
            provisional_outcome: a.outcome,
            dt_s: sim.dt(),
            energy_tolerance: attempts.plan.tolerance,
            rejected_attempts: attempts.rejected.clone(),
            fragments: a.fragment_count,
            fragment_list: a.fragments.clone(),
            restitution: a.restitution,
            coordination_number_before: run.coordination_number_before,
            coordination_number_after: a.coordination_number,
            stop_reason: run.stop_reason,
            simulated_time_s: run.simulated_time_s,
            max_time_s: run.max_time_s,
            touched_at_s: run.touched_at_s,
            steps: run.steps,
            monomers: prep.scene.particles.positions_m.len(),
            projectile_mass_kg: m * prep.projectile_monomers as f64,
            target_mass_kg: m * (prep.scene.particles.positions_m.len() - prep.projectile_monomers) as f64,
            mass_transfer: a.mass_transfer,
            fragment_masses_kg: a.fragment_sizes.iter().map(|&(size, k)| (m * size as f64, k as u64)).collect(),
            impact_energy_j: prep.impact_energy_j(),
            energy_error_rel,
            final_state_sha256: sha256_hex(state.as_bytes()),
            provenance,
        })
    }
}

impl From<&Report> for wire::CollisionResult {
    /// The wire result of a report (`wire::result_fields` lists its fields): everything
    /// the kernel knows. The worker adds its wall time, the step it resumed from, the
    /// artifacts' hashes and, in the provenance, who ran it.
    fn from(r: &Report) -> wire::CollisionResult {
        wire::CollisionResult {
            gamma: r.gamma,
            gamma2: r.gamma2,
            outcome: r.outcome,
            provisional_outcome: Some(r.provisional_outcome),
            dt_s: Some(r.dt_s),
            energy_tolerance: Some(r.energy_tolerance),
            rejected_attempts: r.rejected_attempts.clone(),
            fragments: r.fragments as u64,
            restitution: r.restitution,
            coordination_number_before: r.coordination_number_before,
            coordination_number_after: r.coordination_number_after,
            stop_reason: r.stop_reason,
            steps: r.steps,
            simulated_time_s: r.simulated_time_s,
            wall_time_s: 0.0,
            monomers: r.monomers as u64,
            projectile_mass_kg: Some(r.projectile_mass_kg),
            target_mass_kg: Some(r.target_mass_kg),
            mass_transfer: r.mass_transfer,
            fragment_masses_kg: r.fragment_masses_kg.clone(),
            impact_energy_j: r.impact_energy_j,
            energy_error_rel: r.energy_error_rel,
            resumed_from_step: None,
            ledger: Vec::new(),
            ledger_artifact: None,
            ledger_rows: 0,
            final_state_sha256: Some(r.final_state_sha256.clone()),
            frames_artifact: None,
            provenance: r.provenance.clone(),
        }
    }
}
