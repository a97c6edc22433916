//! The wire types of bouncemap: the sweep spec a user submits, the jobs it enumerates,
//! and the worker protocol (claim, heartbeat, checkpoint, complete, fail, release).
//! The coordinator and the worker both use these and only these; neither writes its
//! own copy. No IO here and no physics: validation is of ranges and shapes only.

use serde::{Deserialize, Serialize};

pub mod accuracy;
pub mod aggfile;
pub mod fate;
pub mod frames;
pub mod ledger;
pub mod limits;
pub mod map;
pub mod model;
pub mod prescription;
pub mod probe;
pub mod provenance;
pub mod reads;
pub mod recipe;
pub mod refine;
pub mod result_fields;
pub mod sweep;
pub mod vocab;

pub use provenance::Provenance;
pub use recipe::Recipe;

/// SHA-256 of bytes, lowercase hex: how artifacts, aggregate files and final states are
/// named and checked everywhere.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    format!("{:x}", Sha256::digest(bytes))
}
pub use sweep::{Axis, Enumerated, FieldError, KernelSettings, StoredGrid, StoredRefine, SweepSpec};
pub use vocab::{
    ArtifactKind, AttemptOutcome, Backend, BackendChoice, CollisionStop, CompleteStatus, Fate, JobKind, JobState,
    Majority, MapColour, MapLayout, MapRule, MapTitle, Method, Migration, Orientation, Outcome, Outside, PhiDefinition,
    Precision, Spacing, Units,
};

/// What a worker can run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct Capabilities {
    pub backends: Vec<Backend>,
    pub precisions: Vec<Precision>,
}

/// The longest worker name a claim may carry (bytes, UTF-8), its runner's suffix
/// (`/cpu0`, `/gpu1`) included; no control characters.
pub const MAX_WORKER_NAME: usize = 200;

/// Why a worker name cannot be claimed with, or `None`.
pub fn worker_name_error(name: &str) -> Option<String> {
    if name.is_empty() || name.len() > MAX_WORKER_NAME {
        return Some(format!("worker: must be 1 to {MAX_WORKER_NAME} bytes, got {}", name.len()));
    }
    name.chars().find(|c| c.is_control()).map(|c| format!("worker: {c:?} is a control character"))
}

#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ClaimRequest {
    /// A name for logs and the attempt record (host:runner).
    pub worker: String,
    pub capabilities: Capabilities,
    /// Long-poll: wait up to this long for a job (s, at most 60).
    #[serde(default)]
    pub wait_s: f64,
    /// The Slurm task this worker runs as, where it runs under Slurm: `status` and the
    /// page show it beside the job it holds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slurm: Option<SlurmTask>,
}

/// A Slurm task, as its environment names it (`SLURM_ARRAY_JOB_ID` and
/// `SLURM_ARRAY_TASK_ID` for an array task, else `SLURM_JOB_ID`; `SLURMD_NODENAME`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SlurmTask {
    /// The array's job id (what `squeue` and `scancel` take), or the job's.
    pub job_id: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub array_task_id: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node: Option<String>,
}

impl SlurmTask {
    /// From these variables (None where no Slurm job id is set or it is not a number).
    pub fn from_vars(var: impl Fn(&str) -> Option<String>) -> Option<SlurmTask> {
        let num = |k: &str| var(k).and_then(|v| v.trim().parse::<u64>().ok());
        let (job_id, array_task_id) = match num("SLURM_ARRAY_JOB_ID") {
            Some(j) => (j, num("SLURM_ARRAY_TASK_ID")),
            None => (num("SLURM_JOB_ID")?, None),
        };
        let node = var("SLURMD_NODENAME").filter(|n| !n.is_empty());
        Some(SlurmTask { job_id, array_task_id, node })
    }

    /// From this process's environment.
    pub fn from_env() -> Option<SlurmTask> {
        SlurmTask::from_vars(|k| std::env::var(k).ok())
    }

    /// `123_4 on node1`: Slurm's own `JOBID_TASKID`, and the node.
    pub fn label(&self) -> String {
        let mut s = match self.array_task_id {
            Some(t) => format!("{}_{t}", self.job_id),
            None => self.job_id.to_string(),
        };
        if let Some(n) = &self.node {
            s.push_str(" on ");
            s.push_str(n);
        }
        s
    }

    /// Why a claim cannot carry this (a node name as long and as clean as a worker's).
    pub fn error(&self) -> Option<String> {
        let n = self.node.as_deref()?;
        worker_name_error(n).map(|e| e.replacen("worker:", "slurm.node:", 1))
    }
}

/// One job handed to one worker with a fresh lease token.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Claim {
    pub job_id: i64,
    pub attempt: i64,
    pub lease_token: String,
    /// The lease lasts this long from now unless a heartbeat extends it.
    pub lease_s: f64,
    /// Send a heartbeat this often.
    pub heartbeat_every_s: f64,
    pub spec: JobSpec,
    /// A checkpoint of an earlier attempt exists (`GET /api/v1/jobs/{id}/checkpoint`).
    pub has_checkpoint: bool,
}

/// What a job does.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
// A wire type, built once per job and serialised: its size does not matter.
#[allow(clippy::large_enum_variant)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum JobSpec {
    /// Generate one aggregate; the result is an artifact. Static compaction (a
    /// simulation) runs on the backend the job was queued for (the sweep's: a GPU
    /// worker runs it in `precision`); the other methods are geometry, on the CPU.
    Aggregate {
        recipe: Recipe,
        /// The precision of a static compaction on a GPU (absent: f64, and for the
        /// other methods).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        precision: Option<Precision>,
    },
    /// Collide two aggregates (artifacts produced by aggregate jobs).
    Collision(CollisionJob),
    /// Does nothing (queue benchmarks and protocol tests).
    Noop,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct CollisionJob {
    pub projectile: ArtifactRef,
    pub target: ArtifactRef,
    pub velocity_m_s: f64,
    pub impact_parameter: f64,
    pub orientation: Orientation,
    /// Seed of the random orientation.
    pub orientation_seed: u64,
    pub kernel: KernelSettings,
    /// Stop at this simulated time at the latest; absent: the kernel's default.
    pub max_time_s: Option<f64>,
    /// Frames to keep (`frames`); the sweep's `frames`.
    #[serde(default = "sweep::default_frames")]
    pub frames: u32,
    /// The sweep's cost bound (`max_steps_per_collision`): no attempt at a smaller step
    /// runs more steps than this to its max time. Absent: the default bound.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_steps: Option<u64>,
    /// The sweep's `extend_undecided`: an undecided run continues up to this many times
    /// its max time. Absent: not continued.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extend_undecided: Option<f64>,
    /// The sweep's material, in full: both aggregates must be of it (the worker and the
    /// kernel refuse others, naming both). Absent: silicate (jobs queued before
    /// materials travelled).
    #[serde(default = "provenance::Material::silicate", skip_serializing_if = "provenance::Material::is_silicate")]
    #[schema(value_type = Object)]
    pub material: provenance::Material,
}

impl CollisionJob {
    /// The most steps any run of this job takes: the cost bound (`max_steps`, or the
    /// default) times the `extend_undecided` factor (at most
    /// `sweep::MAX_EXTEND_UNDECIDED`), plus one for the rounding of max time ÷ step.
    /// Submission checks the sweep's slowest cell against this bound
    /// (`SweepSpec::validate`), and `accuracy::StepPlan` keeps every retry within it.
    pub fn step_bound(&self) -> u64 {
        let steps = self.max_steps.unwrap_or(sweep::DEFAULT_MAX_STEPS_PER_COLLISION);
        let extend =
            self.extend_undecided.filter(|f| f.is_finite()).unwrap_or(1.0).clamp(1.0, sweep::MAX_EXTEND_UNDECIDED);
        (steps as f64 * extend).ceil().min(u64::MAX as f64 / 2.0) as u64 + 1
    }

    /// Steps between two ledger rows of this job: `ledger::RECORD_EVERY_STEPS`, or more
    /// where the step bound would otherwise record more than `ledger::MAX_ROWS` rows
    /// (only bounds above 10⁹ steps).
    pub fn ledger_cadence(&self) -> u64 {
        let room = ledger::MAX_ROWS - 3;
        ledger::RECORD_EVERY_STEPS.max(self.step_bound().div_ceil(room))
    }

    /// The most rows this job's ledger can hold: a row at the start, one every
    /// `ledger_cadence` steps up to the step bound and one at the stop. A result whose
    /// ledger has more is refused: it did not come from this job's run.
    pub fn ledger_row_bound(&self) -> u64 {
        self.step_bound() / self.ledger_cadence() + 2
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct ArtifactRef {
    /// SHA-256 of the aggregate file, hex (`GET /api/v1/artifacts/{hash}`).
    pub hash: String,
    pub recipe: Recipe,
}

/// Heartbeat: the lease token and the job's progress.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct Progress {
    pub steps: u64,
    pub max_steps: u64,
    pub simulated_time_s: f64,
    /// Wall-clock estimate to the maximum time (the stop rule usually ends earlier).
    pub eta_s: Option<f64>,
    pub e_kin_j: f64,
    pub e_total_j: f64,
    pub contacts: u64,
    pub wall_time_s: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Heartbeat {
    pub token: String,
    #[serde(default)]
    pub progress: Progress,
}

#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct HeartbeatReply {
    /// The job was cancelled: stop it and report nothing.
    pub cancel: bool,
    pub lease_s: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct Complete {
    pub token: String,
    pub result: JobResult,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
#[allow(clippy::large_enum_variant)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum JobResult {
    Aggregate {
        /// SHA-256 of the uploaded aggregate file.
        artifact: String,
        /// The structure summary (monomers, filling factor, coordination number, …).
        #[schema(value_type = Object)]
        summary: serde_json::Value,
    },
    Collision(CollisionResult),
    Noop,
}

/// What the kernel knows of a finished collision: every field of its result but who ran
/// it and the artifacts (`CollisionResult` adds those). The kernel builds it once
/// (`kernel::collision::Report::new`); `collide` prints it, the worker sends it,
/// `reproduce` compares it and `wire::result_fields` places each field in the CSV.
/// A field added since the first results is an `Option` (or a `Vec`) with
/// `#[serde(default)]`, so every stored result stays readable.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct ResultCore {
    pub gamma: f64,
    pub gamma2: f64,
    /// Sticking, bouncing or fragmentation by the paper's γ rule; `undecided` (cut off by
    /// the time limit) or `inaccurate` (the ledger error missed the tolerance at every
    /// step tried).
    pub outcome: Outcome,
    /// The classifier's outcome of the end state, whatever the verdict (absent in
    /// results of older workers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provisional_outcome: Option<Outcome>,
    /// The step the recorded run took (also in the provenance).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dt_s: Option<f64>,
    /// The tolerance the run was checked against.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub energy_tolerance: Option<f64>,
    /// The runs before the recorded one, which missed the tolerance (oldest first).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rejected_attempts: Vec<accuracy::Attempt>,
    pub fragments: u64,
    pub restitution: Option<f64>,
    pub coordination_number_before: f64,
    pub coordination_number_after: f64,
    pub stop_reason: CollisionStop,
    pub steps: u64,
    pub simulated_time_s: f64,
    pub monomers: u64,
    /// The two bodies' masses (kg); absent in results of older workers (issue 30).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub projectile_mass_kg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_mass_kg: Option<f64>,
    /// The share of the projectile's mass that ends in the fragment holding most of the
    /// target's (1: stuck; 0: bounced off cleanly). docs/collisions.md.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_transfer: Option<f64>,
    /// Every fragment's mass, largest first, as [mass (kg), how many fragments of it].
    /// (Described as pairs of numbers: a tuple's `prefixItems` schema stops generated
    /// clients.)
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(value_type = Vec<Vec<f64>>)]
    pub fragment_masses_kg: Vec<(f64, u64)>,
    pub impact_energy_j: f64,
    pub energy_error_rel: f64,
    /// SHA-256 of the final state (the kernel's `Report::final_state_sha256`): a re-run
    /// with the same bits has the same hash (`bouncemap reproduce`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_state_sha256: Option<String>,
    /// Each body's fate (`wire::fate`, issue 38): the class of the end state by what
    /// happened to the target and the projectile, whatever the verdict (it counts in a
    /// map where `outcome` is decided). Absent in results of older workers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fate: Option<Fate>,
    /// The accretion efficiency ε = (m_remnant − m_target) / m_projectile.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accretion_efficiency: Option<f64>,
    /// The target's largest remnant (kg): the fragment holding most of its monomers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_remnant_kg: Option<f64>,
    /// The largest fragment other than the remnant that holds projectile monomers (kg;
    /// 0 where all of the projectile is in the remnant).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub projectile_piece_kg: Option<f64>,
    /// The projectile's mass in the target's remnant (kg).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub transferred_kg: Option<f64>,
    /// The target's mass not in its remnant (kg).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eroded_kg: Option<f64>,
    /// Compaction (issue 38): the filling factor of the target's remnant after the
    /// collision, by the outer radius and by the gyration radius (`PhiDefinition`), and of
    /// the same monomers at the start (where they were before the bodies touched); its
    /// mean coordination number after and at the start. docs/collisions.md.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remnant_filling_factor: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remnant_filling_factor_start: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remnant_filling_factor_gyration: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remnant_filling_factor_gyration_start: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remnant_coordination_number: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remnant_coordination_number_start: Option<f64>,
}

/// A collision's result as the worker sends it and the coordinator stores it: the
/// kernel's `ResultCore` (its keys at the top level of the JSON, as always) and what the
/// worker adds: its wall time, the attempts it resumed, the artifacts' hashes and, in
/// the provenance, who ran it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct CollisionResult {
    #[serde(flatten)]
    pub core: ResultCore,
    pub wall_time_s: f64,
    /// The step this attempt resumed from (a checkpoint of an earlier attempt); absent
    /// for a run from the start.
    pub resumed_from_step: Option<u64>,
    /// Ledger rows over time (the kernel's `LedgerRow` as JSON), inline. Workers send
    /// the ledger as an artifact instead (`ledger_artifact`): a long collision's ledger
    /// is megabytes. The coordinator never stores it inline.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(value_type = Vec<ledger::LedgerRow>)]
    pub ledger: Vec<serde_json::Value>,
    /// SHA-256 of the ledger artifact (`ledger::encode`: gzip of JSON lines, one row each).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ledger_artifact: Option<String>,
    /// Rows in the ledger (inline or in the artifact).
    #[serde(default)]
    pub ledger_rows: u64,
    /// SHA-256 of the frames artifact (`frames::Frames::encode`), when frames were kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames_artifact: Option<String>,
    /// Code version and commit, backend, precision, adapter, dt, material, model, the
    /// aggregates' recipes and file hashes, the collision, stop rule and thresholds.
    pub provenance: Provenance,
}

impl CollisionResult {
    /// The result of a core as the kernel reports it: no wall time, no artifacts yet.
    pub fn of(core: ResultCore, provenance: Provenance) -> CollisionResult {
        CollisionResult {
            core,
            wall_time_s: 0.0,
            resumed_from_step: None,
            ledger: Vec::new(),
            ledger_artifact: None,
            ledger_rows: 0,
            frames_artifact: None,
            provenance,
        }
    }
}

/// A stored collision result as the coordinator reads it back for its maps, CSVs and
/// models: the kernel's core and the worker's wall time (the provenance and the
/// artifacts' hashes stay in the database).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StoredResult {
    #[serde(flatten)]
    pub core: ResultCore,
    #[serde(default)]
    pub wall_time_s: f64,
}

/// The answer to `POST /jobs/{id}/complete`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct CompleteReply {
    pub job_id: i64,
    pub status: CompleteStatus,
    /// Why the result was superseded (only then).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// The answer to `POST /jobs/{id}/fail`: the job's state now (`failed`, to be retried
/// after a backoff, or `dead`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct FailReply {
    pub job_id: i64,
    pub state: JobState,
}

/// The answer to `POST /jobs/{id}/release`: the job is queued again.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct ReleaseReply {
    pub job_id: i64,
    pub state: JobState,
}

/// The answer to `POST /sweeps/{id}/cancel`: how many unfinished jobs were cancelled.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct CancelReply {
    pub sweep_id: i64,
    pub cancelled_jobs: u64,
}

/// The answer to `POST /sweeps/{id}/retry`: how many dead and failed jobs were queued
/// again.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct RetryReply {
    pub sweep_id: i64,
    pub requeued_jobs: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Fail {
    pub token: String,
    pub error: String,
    /// The failure is deterministic (bad input the coordinator could not check, such
    /// as a filling factor beyond a small sphere's packing): dead at once, no retries.
    #[serde(default)]
    pub permanent: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Release {
    pub token: String,
}

/// A sweep accepted by the coordinator.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SweepCreated {
    pub id: i64,
    pub aggregate_jobs: u64,
    /// Aggregate jobs that already existed (from earlier sweeps) and are reused.
    pub aggregate_jobs_reused: u64,
    pub collision_jobs: u64,
    /// What looks like a unit slip (`Enumerated::warnings`): the sweep is queued anyway.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<FieldError>,
}

/// A sweep's state.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SweepStatus {
    pub id: i64,
    pub name: String,
    /// The name of the sweep's material (sweeps stored before materials travelled are
    /// silicate's).
    #[serde(default = "provenance::Material::silicate_name")]
    pub material: String,
    pub created_at: f64,
    pub cancelled: bool,
    /// Jobs of this sweep (its collisions and the aggregates they need) per state.
    pub counts: StateCounts,
    pub collisions_total: u64,
    pub collisions_done: u64,
    /// Of the succeeded collisions: those cut off by their time limit (`undecided`) and
    /// those whose energy error missed the tolerance (`inaccurate`). Neither is an
    /// outcome of the map.
    #[serde(default)]
    pub collisions_undecided: u64,
    #[serde(default)]
    pub collisions_inaccurate: u64,
    /// Of the done collisions: those cancelled before they ran (`collisions_done` counts
    /// every collision in a final state; the ones that ran are done − cancelled).
    #[serde(default)]
    pub collisions_cancelled: u64,
    /// Of the done collisions: those that succeeded (undecided and inaccurate included).
    #[serde(default)]
    pub collisions_succeeded: u64,
    /// Every job is in a final state (succeeded, dead or cancelled).
    pub finished: bool,
    pub eta_s: Option<f64>,
    /// An adaptive sweep's cells per level and what is left undecided.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refinement: Option<RefinementStatus>,
    /// A sweep over sizes: its (projectile, target) diameters (µm) by `size_index` (the
    /// figure draws one, `map.svg?size=K`); absent for a sweep of one size.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub size_pairs: Vec<[f64; 2]>,
    /// The workers holding its jobs now (a lease not yet expired), with their Slurm task
    /// where they run as one.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub workers: Vec<LeaseHolder>,
}

/// A sweep figure's title: "sweep ID: NAME (MATERIAL)".
pub fn sweep_title(id: i64, name: &str, material: &str) -> String {
    format!("sweep {id}: {name} ({material})")
}

impl SweepStatus {
    /// A figure's title for this sweep: its id, name and material (one coordinator runs
    /// sweeps of several materials), as the coordinator's figures and `bouncemap plot`
    /// draw it.
    pub fn title(&self) -> String {
        sweep_title(self.id, &self.name, &self.material)
    }

    /// The collisions that ran: the done ones but those cancelled before they ran.
    pub fn collisions_ran(&self) -> u64 {
        self.collisions_done - self.collisions_cancelled.min(self.collisions_done)
    }
}

/// A worker holding one of a sweep's jobs.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct LeaseHolder {
    pub worker: String,
    pub job_id: i64,
    /// Its last reported progress, 0 to 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub progress: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slurm: Option<SlurmTask>,
}

/// Where an adaptive sweep's refinement stands (`refine`). Over sizes, each size pair
/// is refined on its own tree: the counts are summed over the pairs.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct RefinementStatus {
    pub levels: u32,
    pub budget: Option<u64>,
    /// Per level: its cells, and how many of them are finished (all collisions in a
    /// final state) and split.
    pub per_level: Vec<LevelCount>,
    /// Leaves at the last level next to a leaf of other outcomes (a change of lead, or
    /// shares apart beyond their Wilson intervals): where the map cannot resolve the
    /// boundary any finer.
    pub boundary_cells: usize,
    /// Cells the next round would run (or give more orientations), but the budget is
    /// spent.
    pub over_budget: usize,
    /// Collisions the rounds added to cells whose outcomes were mixed
    /// (`refine.max_orientations`), and the cells they went to.
    #[serde(default)]
    pub orientations_added: usize,
    #[serde(default)]
    pub cells_given_orientations: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct LevelCount {
    pub level: u32,
    pub cells: usize,
    pub finished: usize,
    pub split: usize,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct StateCounts {
    pub waiting: u64,
    pub queued: u64,
    pub leased: u64,
    pub succeeded: u64,
    pub failed: u64,
    pub dead: u64,
    pub cancelled: u64,
}

impl StateCounts {
    /// The count of jobs in `state`.
    pub fn of(&mut self, state: JobState) -> &mut u64 {
        match state {
            JobState::Waiting => &mut self.waiting,
            JobState::Queued => &mut self.queued,
            JobState::Leased => &mut self.leased,
            JobState::Succeeded => &mut self.succeeded,
            JobState::Failed => &mut self.failed,
            JobState::Dead => &mut self.dead,
            JobState::Cancelled => &mut self.cancelled,
        }
    }

    /// Every state with its count, in `JobState::ALL`'s order.
    pub fn all(&self) -> Vec<(JobState, u64)> {
        let mut c = self.clone();
        JobState::ALL.iter().map(|s| (*s, *c.of(*s))).collect()
    }
}

/// An error body: `{"error": "...", "field": "..."}`; `errors` lists every field error
/// of a rejected sweep spec.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ErrorBody {
    pub error: String,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<FieldError>,
}

/// The version of the collision checkpoint (`kernel::collision::Checkpoint`, JSON).
/// The coordinator checks an uploaded checkpoint's shape against `CheckpointShape`.
pub const CHECKPOINT_VERSION: u32 = 1;

/// What the coordinator checks of an uploaded checkpoint (it never links the kernel):
/// a JSON object with these fields; the rest is the kernel's.
#[derive(Debug, Deserialize)]
pub struct CheckpointShape {
    pub version: u32,
    pub step: u64,
    pub state: serde::de::IgnoredAny,
    pub ledger: Vec<serde::de::IgnoredAny>,
}

/// Job states.
pub const STATES: [&str; 7] = ["waiting", "queued", "leased", "succeeded", "failed", "dead", "cancelled"];

#[cfg(test)]
mod slurm_task_tests {
    use super::SlurmTask;

    fn vars<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| pairs.iter().find(|(n, _)| *n == k).map(|(_, v)| v.to_string())
    }

    #[test]
    fn an_array_task_is_named_by_its_array_job_and_index() {
        let t = SlurmTask::from_vars(vars(&[
            ("SLURM_JOB_ID", "130"),
            ("SLURM_ARRAY_JOB_ID", "123"),
            ("SLURM_ARRAY_TASK_ID", "4"),
            ("SLURMD_NODENAME", "n1"),
        ]))
        .unwrap();
        assert_eq!(t, SlurmTask { job_id: 123, array_task_id: Some(4), node: Some("n1".into()) });
        assert_eq!(t.label(), "123_4 on n1");
    }

    #[test]
    fn a_plain_job_and_no_job() {
        let t = SlurmTask::from_vars(vars(&[("SLURM_JOB_ID", "77")])).unwrap();
        assert_eq!((t.label(), t.array_task_id), ("77".to_string(), None));
        assert_eq!(SlurmTask::from_vars(vars(&[])), None);
        assert_eq!(SlurmTask::from_vars(vars(&[("SLURM_JOB_ID", "x")])), None);
    }

    #[test]
    fn a_node_name_with_a_control_character_is_refused_by_its_field() {
        let t = SlurmTask { job_id: 1, array_task_id: None, node: Some("n\u{1b}[31m".into()) };
        assert!(t.error().unwrap().starts_with("slurm.node:"), "{:?}", t.error());
    }
}
