//! The HTTP API (`/api/v1/…`): routes, bearer-token scopes, errors as JSON.

use crate::db::{self, Completed, Refused};
use crate::map;
use crate::AppState;
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, FromRequestParts, Path, Query, State};
use axum::http::request::Parts;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put};
use axum::{Json, Router};
use futures_util::stream::Stream;
use serde::Deserialize;
use serde_json::json;
use sha2::{Digest, Sha256};
use std::convert::Infallible;
use std::time::Duration;
use tokio_stream::wrappers::BroadcastStream;
use tokio_stream::StreamExt;
use wire::{ClaimRequest, ErrorBody, SweepSpec};

/// Largest sweep spec body.
pub const MAX_SPEC_BYTES: usize = 1 << 20;
/// Largest artifact or checkpoint.
pub const MAX_FILE_BYTES: usize = 2 << 30;

pub struct ApiError(StatusCode, ErrorBody);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(self.1)).into_response()
    }
}

fn err(code: StatusCode, msg: impl Into<String>) -> ApiError {
    ApiError(code, ErrorBody { error: msg.into(), errors: vec![] })
}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> Self {
        tracing::error!("database: {e}");
        err(StatusCode::INTERNAL_SERVER_ERROR, format!("database error: {e}"))
    }
}

impl From<Refused> for ApiError {
    fn from(r: Refused) -> Self {
        match r {
            Refused::Stale(m) => err(StatusCode::CONFLICT, m),
            Refused::Bad(m) => err(StatusCode::BAD_REQUEST, m),
            Refused::NotFound(m) => err(StatusCode::NOT_FOUND, m),
            Refused::Db(e) => e.into(),
        }
    }
}

type ApiResult<T> = Result<T, ApiError>;

#[derive(Clone, Copy, PartialEq)]
enum Scope {
    Read,
    Submit,
    Worker,
}

/// A handler that takes `Authorized<S>` runs only for a request with scope `S`'s token
/// (checked before the body is read).
struct Authorized<S>(std::marker::PhantomData<S>);

trait ScopeKind {
    const SCOPE: Scope;
    /// `?access_token=` is accepted too (where a browser cannot set a header).
    const QUERY_TOKEN: bool;
}

struct ReadScope;
struct SubmitScope;
struct WorkerScope;

impl ScopeKind for ReadScope {
    const SCOPE: Scope = Scope::Read;
    const QUERY_TOKEN: bool = true;
}
impl ScopeKind for SubmitScope {
    const SCOPE: Scope = Scope::Submit;
    const QUERY_TOKEN: bool = true;
}
impl ScopeKind for WorkerScope {
    const SCOPE: Scope = Scope::Worker;
    const QUERY_TOKEN: bool = false;
}

type Read = Authorized<ReadScope>;
type Submit = Authorized<SubmitScope>;
type Worker = Authorized<WorkerScope>;

impl<S: ScopeKind + Send + Sync> FromRequestParts<AppState> for Authorized<S> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, Self::Rejection> {
        let query = if S::QUERY_TOKEN {
            Query::<TokenQuery>::try_from_uri(&parts.uri).ok().and_then(|q| q.0.access_token)
        } else {
            None
        };
        authorize(state, &parts.headers, query.as_deref(), S::SCOPE)?;
        Ok(Authorized(std::marker::PhantomData))
    }
}

#[derive(Deserialize, Default)]
struct TokenQuery {
    access_token: Option<String>,
}

/// Bearer tokens: `submit` for sweeps, `worker` for the worker protocol; reads take
/// either. A scope with no token configured is open (only allowed on loopback).
fn authorize(state: &AppState, headers: &HeaderMap, query_token: Option<&str>, scope: Scope) -> ApiResult<()> {
    let (s, w) = (state.cfg.submit_token.as_deref(), state.cfg.worker_token.as_deref());
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .or(query_token);
    let ok = match scope {
        Scope::Submit => s.is_none() || given == s,
        Scope::Worker => w.is_none() || given == w,
        Scope::Read => (s.is_none() && w.is_none()) || (given.is_some() && (given == s || given == w)),
    };
    if ok {
        Ok(())
    } else {
        let what = match scope {
            Scope::Submit => "the submit token",
            Scope::Worker => "the worker token",
            Scope::Read => "a submit or worker token",
        };
        Err(err(
            StatusCode::UNAUTHORIZED,
            if given.is_some() {
                format!("wrong token: this needs {what}")
            } else {
                format!("missing bearer token: this needs {what}")
            },
        ))
    }
}

fn parse_json<T: serde::de::DeserializeOwned>(body: &Bytes) -> ApiResult<T> {
    let de = &mut serde_json::Deserializer::from_slice(body);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        err(StatusCode::BAD_REQUEST, format!("{path}: {}", e.into_inner()))
    })
}

pub fn router(state: AppState) -> Router {
    let files = Router::new()
        .route("/api/v1/artifacts/{hash}", put(put_artifact).get(get_artifact))
        .route("/api/v1/jobs/{id}/checkpoint", put(put_checkpoint).get(get_checkpoint))
        .layer(DefaultBodyLimit::max(MAX_FILE_BYTES));
    Router::new()
        .route("/", get(|| async { page("text/html; charset=utf-8", include_str!("../../web/index.html")) }))
        .route("/app.js", get(|| async { page("text/javascript; charset=utf-8", include_str!("../../web/app.js")) }))
        .route("/style.css", get(|| async { page("text/css; charset=utf-8", include_str!("../../web/style.css")) }))
        .route("/api/v1/health", get(health))
        .route("/api/v1/openapi.json", get(openapi))
        .route("/api/v1/sweeps", post(submit).get(list_sweeps))
        .route("/api/v1/sweeps/{id}", get(sweep_status))
        .route("/api/v1/sweeps/{id}/cancel", post(cancel))
        .route("/api/v1/sweeps/{id}/retry", post(retry))
        .route("/api/v1/sweeps/{id}/map", get(sweep_map))
        .route("/api/v1/sweeps/{id}/results.csv", get(results_csv))
        .route("/api/v1/sweeps/{id}/map.svg", get(map_svg))
        .route("/api/v1/sweeps/{id}/map.png", get(map_png))
        .route("/api/v1/jobs/{id}", get(job))
        .route("/api/v1/claim", post(claim))
        .route("/api/v1/jobs/{id}/heartbeat", post(heartbeat))
        .route("/api/v1/jobs/{id}/complete", post(complete))
        .route("/api/v1/jobs/{id}/fail", post(fail))
        .route("/api/v1/jobs/{id}/release", post(release))
        .route("/api/v1/events", get(events))
        .layer(DefaultBodyLimit::max(MAX_SPEC_BYTES))
        .merge(files)
        .fallback(|| async {
            err(StatusCode::NOT_FOUND, "no such route (the API is under /api/v1; see /api/v1/openapi.json)")
        })
        .with_state(state)
}

async fn health(State(st): State<AppState>) -> ApiResult<Json<serde_json::Value>> {
    let counts = st.state_counts().await?;
    Ok(Json(json!({"ok": true, "version": env!("CARGO_PKG_VERSION"), "jobs": counts})))
}

async fn openapi() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/json")], include_str!("../openapi.json"))
}

async fn submit(
    State(st): State<AppState>,
    _: Submit,
    body: Bytes,
) -> ApiResult<(StatusCode, Json<wire::SweepCreated>)> {
    let text = std::str::from_utf8(&body).map_err(|_| err(StatusCode::BAD_REQUEST, "the sweep spec is not UTF-8"))?;
    let spec = SweepSpec::from_json(text)
        .map_err(|e| ApiError(StatusCode::BAD_REQUEST, ErrorBody { error: e.to_string(), errors: vec![e] }))?;
    if let Err(errors) = spec.enumerate() {
        let msg = errors.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; ");
        return Err(ApiError(StatusCode::BAD_REQUEST, ErrorBody { error: msg, errors }));
    }
    let created = db::create_sweep(&st, &spec, text).await?;
    tracing::info!("sweep {} {:?}: {} collisions", created.id, spec.name, created.collision_jobs);
    Ok((StatusCode::CREATED, Json(created)))
}

async fn list_sweeps(State(st): State<AppState>, _: Read) -> ApiResult<Json<Vec<wire::SweepStatus>>> {
    let mut out = Vec::new();
    for id in db::sweep_ids(&st.read).await? {
        if let Some(s) = db::sweep_status(&st.read, id).await? {
            out.push(s);
        }
    }
    Ok(Json(out))
}

fn no_sweep(id: i64) -> ApiError {
    err(StatusCode::NOT_FOUND, format!("sweep {id} does not exist"))
}

async fn sweep_status(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Json<wire::SweepStatus>> {
    db::sweep_status(&st.read, id).await?.map(Json).ok_or_else(|| no_sweep(id))
}

async fn cancel(State(st): State<AppState>, _: Submit, Path(id): Path<i64>) -> ApiResult<Json<serde_json::Value>> {
    let n = db::cancel_sweep(&st, id).await?.ok_or_else(|| no_sweep(id))?;
    Ok(Json(json!({"sweep_id": id, "cancelled_jobs": n})))
}

async fn retry(State(st): State<AppState>, _: Submit, Path(id): Path<i64>) -> ApiResult<Json<serde_json::Value>> {
    let n = db::retry_sweep(&st, id).await?.ok_or_else(|| no_sweep(id))?;
    Ok(Json(json!({"sweep_id": id, "requeued_jobs": n})))
}

async fn sweep_map(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Json<serde_json::Value>> {
    let (_, grid, rows) = db::sweep_cells(&st.read, id).await?.ok_or_else(|| no_sweep(id))?;
    Ok(Json(map::map_json(id, &grid, &rows)))
}

async fn results_csv(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Response> {
    let (_, grid, rows) = db::sweep_cells(&st.read, id).await?.ok_or_else(|| no_sweep(id))?;
    Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], map::results_csv(&grid, &rows)).into_response())
}

/// The static page (web/), embedded in the binary: no CDN, nothing fetched elsewhere.
fn page(content_type: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type), (header::CACHE_CONTROL, "no-cache")], body).into_response()
}

#[derive(Deserialize)]
struct PlotQuery {
    /// `1`: data attributes and focusable cells for the page.
    #[serde(default)]
    interactive: Option<u8>,
    /// PNG: pixels per SVG unit (default 2).
    #[serde(default)]
    scale: Option<f32>,
}

async fn rendered(st: &AppState, id: i64, interactive: bool) -> ApiResult<String> {
    let (name, grid, rows) = db::sweep_cells(&st.read, id).await?.ok_or_else(|| no_sweep(id))?;
    let map = map::map_json(id, &grid, &rows);
    Ok(crate::plot::map_svg(&map, &format!("sweep {id}: {name}"), interactive))
}

async fn map_svg(
    State(st): State<AppState>,
    _: Read,
    Query(q): Query<PlotQuery>,
    Path(id): Path<i64>,
) -> ApiResult<Response> {
    let svg = rendered(&st, id, q.interactive == Some(1)).await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

async fn map_png(
    State(st): State<AppState>,
    _: Read,
    Query(q): Query<PlotQuery>,
    Path(id): Path<i64>,
) -> ApiResult<Response> {
    let scale = q.scale.unwrap_or(2.0);
    if !(0.25..=8.0).contains(&scale) {
        return Err(err(StatusCode::BAD_REQUEST, format!("scale: must lie in [0.25, 8], got {scale}")));
    }
    let svg = rendered(&st, id, false).await?;
    let png = tokio::task::spawn_blocking(move || crate::plot::svg_to_png(&svg, scale))
        .await
        .map_err(|e| err(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
        .map_err(|e| err(StatusCode::INTERNAL_SERVER_ERROR, e))?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

async fn job(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Json<serde_json::Value>> {
    db::job_detail(&st.read, id)
        .await?
        .map(Json)
        .ok_or_else(|| err(StatusCode::NOT_FOUND, format!("job {id} does not exist")))
}

/// Long-poll claim: a job at once, or wait up to `wait_s` for one (204 if none).
async fn claim(State(st): State<AppState>, _: Worker, body: Bytes) -> ApiResult<Response> {
    let req: ClaimRequest = parse_json(&body)?;
    if req.worker.is_empty() || req.worker.len() > 200 {
        return Err(err(StatusCode::BAD_REQUEST, "worker: must be 1 to 200 characters"));
    }
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(req.wait_s.clamp(0.0, 60.0));
    loop {
        // Listen before looking, so a job queued in between wakes us.
        let notified = st.notify.notified();
        tokio::pin!(notified);
        notified.as_mut().enable();
        if let Some(c) = db::try_claim(&st, &req).await? {
            return Ok(Json(c).into_response());
        }
        let now = tokio::time::Instant::now();
        if now >= deadline {
            return Ok(StatusCode::NO_CONTENT.into_response());
        }
        // Wake at least every second, whatever happens.
        let _ = tokio::time::timeout((deadline - now).min(Duration::from_secs(1)), notified).await;
    }
}

async fn heartbeat(
    State(st): State<AppState>,
    _: Worker,
    Path(id): Path<i64>,
    body: Bytes,
) -> ApiResult<Json<wire::HeartbeatReply>> {
    let hb: wire::Heartbeat = parse_json(&body)?;
    let cancel = db::heartbeat(&st, id, &hb).await?;
    Ok(Json(wire::HeartbeatReply { cancel, lease_s: st.cfg.lease_s }))
}

async fn complete(
    State(st): State<AppState>,
    _: Worker,
    Path(id): Path<i64>,
    body: Bytes,
) -> ApiResult<Json<serde_json::Value>> {
    let c: wire::Complete = parse_json(&body)?;
    let status = match db::complete(&st, id, &c).await? {
        Completed::Recorded => "recorded",
        Completed::AlreadyRecorded => "already_recorded",
    };
    Ok(Json(json!({"job_id": id, "status": status})))
}

async fn fail(
    State(st): State<AppState>,
    _: Worker,
    Path(id): Path<i64>,
    body: Bytes,
) -> ApiResult<Json<serde_json::Value>> {
    let f: wire::Fail = parse_json(&body)?;
    let state = db::fail(&st, id, &f).await?;
    Ok(Json(json!({"job_id": id, "state": state})))
}

async fn release(
    State(st): State<AppState>,
    _: Worker,
    Path(id): Path<i64>,
    body: Bytes,
) -> ApiResult<Json<serde_json::Value>> {
    let r: wire::Release = parse_json(&body)?;
    db::release(&st, id, &r.token).await?;
    Ok(Json(json!({"job_id": id, "state": "queued"})))
}

fn valid_hash(h: &str) -> bool {
    h.len() == 64 && h.bytes().all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase())
}

async fn put_artifact(
    State(st): State<AppState>,
    _: Worker,
    Path(hash): Path<String>,
    body: Bytes,
) -> ApiResult<StatusCode> {
    if !valid_hash(&hash) {
        return Err(err(StatusCode::BAD_REQUEST, "artifact hash: 64 lowercase hex digits (SHA-256)"));
    }
    let got = format!("{:x}", Sha256::digest(&body));
    if got != hash {
        return Err(err(StatusCode::BAD_REQUEST, format!("artifact {hash}: the body hashes to {got}")));
    }
    db::put_artifact(&st, &hash, &body).await?;
    Ok(StatusCode::CREATED)
}

async fn get_artifact(State(st): State<AppState>, _: Read, Path(hash): Path<String>) -> ApiResult<Response> {
    if !valid_hash(&hash) || !db::artifact_exists(&st.read, &hash).await? {
        return Err(err(StatusCode::NOT_FOUND, format!("artifact {hash} does not exist")));
    }
    let bytes = tokio::fs::read(st.cfg.data_dir.join("artifacts").join(&hash))
        .await
        .map_err(|e| err(StatusCode::INTERNAL_SERVER_ERROR, format!("artifact {hash}: {e}")))?;
    Ok(([(header::CONTENT_TYPE, "application/octet-stream")], bytes).into_response())
}

#[derive(Deserialize)]
struct CheckpointQuery {
    token: String,
    step: i64,
}

async fn put_checkpoint(
    State(st): State<AppState>,
    _: Worker,
    Path(id): Path<i64>,
    Query(q): Query<CheckpointQuery>,
    body: Bytes,
) -> ApiResult<StatusCode> {
    db::check_lease(&st, id, &q.token).await?;
    // Write beside, then rename: a crash never leaves half a checkpoint.
    let dir = st.cfg.data_dir.join("checkpoints");
    let name = format!("{id}.ckpt");
    let tmp = dir.join(format!("{id}.{}.tmp", q.token));
    tokio::fs::write(&tmp, &body)
        .await
        .map_err(|e| err(StatusCode::INTERNAL_SERVER_ERROR, format!("writing the checkpoint: {e}")))?;
    tokio::fs::rename(&tmp, dir.join(&name))
        .await
        .map_err(|e| err(StatusCode::INTERNAL_SERVER_ERROR, format!("writing the checkpoint: {e}")))?;
    db::set_checkpoint(&st, id, &q.token, &name, q.step).await?;
    Ok(StatusCode::NO_CONTENT)
}

async fn get_checkpoint(State(st): State<AppState>, _: Worker, Path(id): Path<i64>) -> ApiResult<Response> {
    let Some(name) = db::checkpoint_file(&st, id).await? else {
        return Err(err(StatusCode::NOT_FOUND, format!("job {id} has no checkpoint")));
    };
    let bytes = tokio::fs::read(st.cfg.data_dir.join("checkpoints").join(name))
        .await
        .map_err(|e| err(StatusCode::INTERNAL_SERVER_ERROR, format!("checkpoint of job {id}: {e}")))?;
    Ok(([(header::CONTENT_TYPE, "application/octet-stream")], bytes).into_response())
}

#[derive(Deserialize)]
struct EventsQuery {
    sweep: Option<i64>,
}

/// Server-sent events: `job` (state changes, progress) and `sweep` (created, cancelled,
/// retried), optionally for one sweep.
async fn events(
    State(st): State<AppState>,
    _: Read,
    Query(q): Query<EventsQuery>,
) -> ApiResult<Sse<impl Stream<Item = Result<SseEvent, Infallible>>>> {
    let sweep = q.sweep;
    let stream = BroadcastStream::new(st.events.subscribe()).filter_map(move |ev| match ev {
        Ok(ev) if sweep.is_none_or(|s| ev.sweep_ids.contains(&s)) => {
            Some(Ok(SseEvent::default().event(ev.kind).data(ev.data.to_string())))
        }
        Ok(_) => None,
        // A slow client missed events: tell it to refetch.
        Err(_) => Some(Ok(SseEvent::default().event("lagged").data("{}"))),
    });
    Ok(Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(15))))
}
