//! The worker protocol: claim, heartbeat, complete, fail, release, checkpoints.

use super::*;

/// Long-poll claim: a job at once, or wait up to `wait_s` for one (204 if none).
#[utoipa::path(
    post,
    path = "/api/v1/claim",
    summary = "Claim one job (long-poll up to wait_s; 204 when none)",
    request_body = wire::ClaimRequest,
    responses((status = 200, description = "OK", body = wire::Claim), (status = 204, description = "no job for these capabilities")),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
pub(super) async fn claim(State(st): State<AppState>, _: Worker, body: Bytes) -> ApiResult<Response> {
    let req: ClaimRequest = parse_json(&body)?;
    if let Some(e) = wire::worker_name_error(&req.worker).or_else(|| req.slurm.as_ref().and_then(|t| t.error())) {
        return Err(err(StatusCode::BAD_REQUEST, &e));
    }
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(req.wait_s.clamp(0.0, 60.0));
    loop {
        // Listen before looking, so a job queued in between wakes us.
        let notified = st.notify.notified();
        tokio::pin!(notified);
        notified.as_mut().enable();
        if let Some(c) = db::try_claim(&st, &req).await? {
            st.metrics.claimed(spec_kind(&c.spec), &req.worker);
            return Ok(Json(c).into_response());
        }
        let now = tokio::time::Instant::now();
        if now >= deadline {
            return Ok(StatusCode::NO_CONTENT.into_response());
        }
        if *st.shutdown.borrow() {
            return Ok(StatusCode::NO_CONTENT.into_response());
        }
        // Wake at least every second, whatever happens.
        let _ = tokio::time::timeout((deadline - now).min(Duration::from_secs(1)), notified).await;
    }
}

#[utoipa::path(
    post,
    path = "/api/v1/jobs/{id}/heartbeat",
    summary = "Extend the lease, report progress; answers cancel",
    params(("id" = i64, Path, description = "the id")),
    request_body = wire::Heartbeat,
    responses((status = 200, description = "OK", body = wire::HeartbeatReply), (status = 409, description = "the token no longer holds the lease", body = wire::ErrorBody)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
pub(super) async fn heartbeat(
    State(st): State<AppState>,
    _: Worker,
    Path(id): Path<i64>,
    body: Bytes,
) -> ApiResult<Json<wire::HeartbeatReply>> {
    let hb: wire::Heartbeat = parse_json(&body)?;
    let cancel = db::heartbeat(&st, id, &hb).await?;
    Ok(Json(wire::HeartbeatReply { cancel, lease_s: st.cfg.lease_s }))
}

#[utoipa::path(
    post,
    path = "/api/v1/jobs/{id}/complete",
    summary = "Report the result (idempotent for the same token and result); any attempt of the job may report, also after its lease lapsed: `recorded` if the job had not succeeded since, `superseded` (with a reason) if another attempt succeeded first or the job was cancelled, `already_recorded` for a repeat with the same bytes",
    params(("id" = i64, Path, description = "the id")),
    request_body = wire::Complete,
    responses((status = 200, description = "recorded, already recorded or superseded", body = wire::CompleteReply), (status = 409, description = "not an attempt of this job", body = wire::ErrorBody)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
pub(super) async fn complete(
    State(st): State<AppState>,
    _: Worker,
    Path(id): Path<i64>,
    body: Bytes,
) -> ApiResult<Json<wire::CompleteReply>> {
    let mut c: wire::Complete = parse_json(&body).map_err(|e| collision_error(&body).unwrap_or(e))?;
    // A provenance that parses is not yet sane (issue 37: `check_every_steps: 0`, a
    // 60 MB unknown field, a 50 MB adapter): its values against the bounds every run
    // keeps, before anything is recorded.
    if let wire::JobResult::Collision(r) = &c.result {
        r.provenance
            .check_bounds(wire::sweep::MAX_STEPS_PER_COLLISION)
            .map_err(|m| err(StatusCode::BAD_REQUEST, format!("result.{m}")))?;
    }
    // An inline ledger moves into an artifact: the stored result keeps the scalars. It
    // is staged beside and stored only if the result is recorded.
    let mut staged = None;
    if let wire::JobResult::Collision(r) = &mut c.result {
        if !r.ledger.is_empty() {
            let rows = std::mem::take(&mut r.ledger);
            r.ledger_rows = rows.len() as u64;
            // The same validation as an uploaded ledger's (a bad inline one was recorded,
            // then `GET /ledger` answered 500 and ledger.csv was cut mid-transfer).
            let (bytes, n) = tokio::task::spawn_blocking(move || {
                let bytes = wire::ledger::encode(&rows);
                wire::ledger::for_each_row(&bytes[..], |_, _| {}).map(|n| (bytes, n))
            })
            .await
            .map_err(internal)?
            .map_err(|e| err(StatusCode::BAD_REQUEST, format!("result.ledger: {e}")))?;
            let s = db::stage_artifact(&st, bytes, Some(n)).await?;
            r.ledger_artifact = Some(s.sha256.clone());
            staged = Some(s);
        }
    }
    let result_text = serde_json::to_string(&c.result).expect("a result serialises");
    let done = db::complete(&st, id, &c, &result_text, staged.as_ref()).await;
    if let Some(s) = &staged {
        s.discard(); // renamed into place when recorded; a leftover otherwise
    }
    let (status, reason) = match done? {
        Completed::Recorded => {
            let (kind, wall) = match &c.result {
                wire::JobResult::Aggregate { summary, .. } => ("aggregate", summary["generation_time_s"].as_f64()),
                wire::JobResult::Collision(r) => ("collision", Some(r.wall_time_s)),
                wire::JobResult::Noop => ("noop", None),
            };
            st.metrics.completed(kind, wall);
            (wire::CompleteStatus::Recorded, None)
        }
        Completed::AlreadyRecorded => (wire::CompleteStatus::AlreadyRecorded, None),
        Completed::Superseded(why) => (wire::CompleteStatus::Superseded, Some(why)),
    };
    Ok(Json(wire::CompleteReply { job_id: id, status, reason }))
}

#[utoipa::path(
    post,
    path = "/api/v1/jobs/{id}/fail",
    summary = "Report a failure: retried with backoff, dead after max attempts",
    params(("id" = i64, Path, description = "the id")),
    request_body = wire::Fail,
    responses((status = 200, description = "the job's state now", body = wire::FailReply), (status = 409, description = "the token no longer holds the lease", body = wire::ErrorBody)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
pub(super) async fn fail(
    State(st): State<AppState>,
    _: Worker,
    Path(id): Path<i64>,
    body: Bytes,
) -> ApiResult<Json<wire::FailReply>> {
    let f: wire::Fail = parse_json(&body)?;
    let state = db::fail(&st, id, &f).await?;
    Ok(Json(wire::FailReply { job_id: id, state }))
}

#[utoipa::path(
    post,
    path = "/api/v1/jobs/{id}/release",
    summary = "Hand a job back (worker shutting down)",
    params(("id" = i64, Path, description = "the id")),
    request_body = wire::Release,
    responses((status = 200, description = "queued again", body = wire::ReleaseReply), (status = 409, description = "the token no longer holds the lease", body = wire::ErrorBody)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
pub(super) async fn release(
    State(st): State<AppState>,
    _: Worker,
    Path(id): Path<i64>,
    body: Bytes,
) -> ApiResult<Json<wire::ReleaseReply>> {
    let r: wire::Release = parse_json(&body)?;
    db::release(&st, id, &r.token).await?;
    Ok(Json(wire::ReleaseReply { job_id: id, state: wire::JobState::Queued }))
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub(super) struct CheckpointQuery {
    token: String,
    step: u64,
}

/// A checkpoint: streamed to disk, checked for shape, stored under a name of its own
/// (job, token, step) and only then made the job's checkpoint, if the token still holds
/// the lease; a stale upload never replaces the current attempt's file.
#[utoipa::path(
    put,
    path = "/api/v1/jobs/{id}/checkpoint",
    summary = "Upload a checkpoint of the running attempt",
    params(("id" = i64, Path, description = "the id"), CheckpointQuery),
    request_body(content = super::Binary, content_type = "application/octet-stream"),
    responses((status = 204, description = "stored"), (status = 409, description = "the token no longer holds the lease", body = wire::ErrorBody)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
pub(super) async fn put_checkpoint(
    State(st): State<AppState>,
    _: Worker,
    Path(id): Path<i64>,
    Query(q): Query<CheckpointQuery>,
    body: Body,
) -> ApiResult<StatusCode> {
    db::check_lease(&st, id, &q.token).await?;
    let dir = st.cfg.data_dir.join("checkpoints");
    let got = files::receive(body, &dir, MAX_FILE_BYTES as u64).await?;
    let (path, step) = (got.path.clone(), q.step);
    let checked =
        tokio::task::spawn_blocking(move || files::validate_checkpoint(&path, step)).await.map_err(internal)?;
    if let Err(m) = checked {
        got.discard();
        return Err(err(StatusCode::BAD_REQUEST, m));
    }
    let r = db::set_checkpoint(&st, id, &q.token, &got, q.step).await;
    got.discard();
    r?;
    Ok(StatusCode::NO_CONTENT)
}

#[utoipa::path(
    get,
    path = "/api/v1/jobs/{id}/checkpoint",
    summary = "The job's last checkpoint",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", content_type = "application/octet-stream", body = super::Binary)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
pub(super) async fn get_checkpoint(State(st): State<AppState>, _: Worker, Path(id): Path<i64>) -> ApiResult<Response> {
    let Some(name) = db::checkpoint_file(&st, id).await? else {
        return Err(err(StatusCode::NOT_FOUND, format!("job {id} has no checkpoint")));
    };
    stream_file(&st.cfg.data_dir.join("checkpoints").join(name), "application/octet-stream").await
}

/// A collision result that does not parse, told by the path of the field at fault
/// (`result.provenance.collision: …`): the result is an internally tagged union, whose
/// parse loses the path inside it, so a refused one is read again as a collision
/// result alone. Only for bodies up to 1 MiB (results without an inline ledger): the
/// second reading costs a JSON tree, which a huge refused body must not.
fn collision_error(body: &Bytes) -> Option<ApiError> {
    if body.len() > 1 << 20 {
        return None;
    }
    let v: serde_json::Value = serde_json::from_slice(body).ok()?;
    let result = v.get("result").filter(|r| r["kind"] == "collision")?;
    let e = serde_path_to_error::deserialize::<_, wire::CollisionResult>(result).err()?;
    Some(err(StatusCode::BAD_REQUEST, format!("result.{}: {}", e.path(), e.inner())))
}
