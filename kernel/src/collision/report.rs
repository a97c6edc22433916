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
/// worker's result: the result's core (`wire::ResultCore`, built here once: the worker
/// sends it, `reproduce` compares it), and what only a report of a run in hand shows.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    #[serde(flatten)]
    pub core: wire::ResultCore,
    /// The largest fragments first (at most 10).
    pub fragment_list: Vec<Fragment>,
    pub max_time_s: f64,
    pub touched_at_s: Option<f64>,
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
        let fates = a.counts.and_then(|c| c.fates(m));
        let remnant = a.remnant.as_ref();
        let core = wire::ResultCore {
            gamma: a.gamma,
            gamma2: a.gamma2,
            outcome: wire::accuracy::verdict(a.outcome, run.stop_reason, energy_error_rel, attempts.plan.tolerance),
            provisional_outcome: Some(a.outcome),
            dt_s: Some(sim.dt()),
            energy_tolerance: Some(attempts.plan.tolerance),
            rejected_attempts: attempts.rejected.clone(),
            fragments: a.fragment_count as u64,
            restitution: a.restitution,
            coordination_number_before: run.coordination_number_before,
            coordination_number_after: a.coordination_number,
            stop_reason: run.stop_reason,
            steps: run.steps,
            simulated_time_s: run.simulated_time_s,
            monomers: prep.scene.particles.positions_m.len() as u64,
            projectile_mass_kg: Some(m * prep.projectile_monomers as f64),
            target_mass_kg: Some(m * (prep.scene.particles.positions_m.len() - prep.projectile_monomers) as f64),
            mass_transfer: a.mass_transfer,
            fragment_masses_kg: a.fragment_sizes.iter().map(|&(size, k)| (m * size as f64, k as u64)).collect(),
            impact_energy_j: prep.impact_energy_j(),
            energy_error_rel,
            final_state_sha256: Some(sha256_hex(state.as_bytes())),
            fate: fates.map(|f| f.fate),
            accretion_efficiency: fates.map(|f| f.accretion_efficiency),
            target_remnant_kg: fates.map(|f| f.target_remnant_kg),
            projectile_piece_kg: fates.map(|f| f.projectile_piece_kg),
            transferred_kg: fates.map(|f| f.transferred_kg),
            eroded_kg: fates.map(|f| f.eroded_kg),
            remnant_filling_factor: remnant.map(|r| r.after.filling_factor),
            remnant_filling_factor_start: remnant.map(|r| r.start.filling_factor),
            remnant_filling_factor_gyration: remnant.map(|r| r.after.filling_factor_gyration),
            remnant_filling_factor_gyration_start: remnant.map(|r| r.start.filling_factor_gyration),
            remnant_coordination_number: remnant.map(|r| r.after.coordination_number),
            remnant_coordination_number_start: remnant.map(|r| r.start.coordination_number),
        };
        Ok(Report {
            core,
            fragment_list: a.fragments.clone(),
            max_time_s: run.max_time_s,
            touched_at_s: run.touched_at_s,
            provenance,
        })
    }
}

impl From<&Report> for wire::CollisionResult {
    /// The wire result of a report: its core. The worker adds its wall time, the step it
    /// resumed from, the artifacts' hashes and, in the provenance, who ran it.
    fn from(r: &Report) -> wire::CollisionResult {
        wire::CollisionResult::of(r.core.clone(), r.provenance.clone())
    }
}
