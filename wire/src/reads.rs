//! The answers of the coordinator's read routes that are not a sweep's: a job's detail,
//! a ledger for display and the health check (issue 31: every response typed in the
//! API description, so that a generated client parses them).

use crate::{AttemptOutcome, BackendChoice, JobKind, JobState, Precision, StateCounts};
use serde::{Deserialize, Serialize};

/// `GET /api/v1/jobs/{id}`: a job, its place in its sweep, its lease and attempts, and
/// its result (the ledger is at `/ledger`, the frames at `/frames`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct JobDetail {
    pub id: i64,
    pub kind: JobKind,
    pub state: JobState,
    /// What the job runs, as stored (`JobSpec`).
    #[schema(value_type = Option<crate::JobSpec>)]
    pub spec: Option<serde_json::Value>,
    /// The sweep that made it, and every sweep that uses it (an aggregate is shared).
    pub sweep_id: Option<i64>,
    pub sweep_ids: Vec<i64>,
    /// A collision's cell: φ, v, orientation and impact parameter indices.
    pub phi_index: Option<i64>,
    pub v_index: Option<i64>,
    pub orientation_index: Option<i64>,
    pub b_index: Option<i64>,
    /// Failed attempts so far, and how many it may take.
    pub attempts: i64,
    pub max_attempts: i64,
    pub lease_worker: Option<String>,
    /// Unix seconds.
    pub lease_expires_at: Option<f64>,
    /// The last heartbeat's progress (`Progress`).
    #[schema(value_type = Option<crate::Progress>)]
    pub progress: Option<serde_json::Value>,
    pub checkpoint_step: Option<i64>,
    /// SHA-256 of the job's artifact (an aggregate's file).
    pub artifact: Option<String>,
    /// The recorded result (`JobResult`: its `kind` says which).
    #[schema(value_type = Option<crate::JobResult>)]
    pub result: Option<serde_json::Value>,
    pub error: Option<String>,
    /// Unix seconds.
    pub created_at: f64,
    pub updated_at: f64,
    pub priority: i64,
    /// Where it may run.
    pub backend: BackendChoice,
    pub precision: Precision,
    pub attempt_history: Vec<AttemptRecord>,
}

/// One attempt at a job.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct AttemptRecord {
    pub number: i64,
    pub worker: String,
    /// Unix seconds.
    pub started_at: f64,
    pub ended_at: Option<f64>,
    /// How it ended; absent while it runs.
    pub outcome: Option<AttemptOutcome>,
    pub error: Option<String>,
    pub resumed_from_step: Option<i64>,
}

/// `GET /api/v1/jobs/{id}/ledger`: at most the asked number of rows, evenly strided with
/// the first and the last.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct LedgerPoints {
    pub job_id: i64,
    /// Rows in the whole ledger (`/ledger.csv` has them all).
    pub rows: u64,
    /// The rows shown (`LedgerRow`s, as recorded).
    #[schema(value_type = Vec<crate::ledger::LedgerRow>)]
    pub points: Vec<serde_json::Value>,
}

/// `GET /api/v1/health`: liveness for anyone; the job counts for a caller who may read.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct Health {
    pub ok: bool,
    pub version: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jobs: Option<StateCounts>,
    /// The data dir's free space (absent from coordinators before it was reported).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disk: Option<DiskHealth>,
}

/// The coordinator's disk against its thresholds: below `warn_below_bytes` the level is
/// `low` (a warning in the log), below `refuse_below_bytes` `critical` (new sweeps are
/// refused with 507).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct DiskHealth {
    pub free_bytes: u64,
    pub warn_below_bytes: u64,
    pub refuse_below_bytes: u64,
    /// `ok`, `low` or `critical`.
    pub level: String,
}
