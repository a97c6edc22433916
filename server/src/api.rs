//! The HTTP API (`/api/v1/…`): routes, bearer-token scopes, errors as JSON.

use crate::db::{self, Completed, Refused};
use crate::files::{self, UploadError};
use crate::map;
use crate::AppState;
use axum::body::{Body, Bytes};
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
use std::convert::Infallible;
use std::time::Duration;
use tokio_stream::wrappers::BroadcastStream;
use tokio_stream::StreamExt;
use wire::{ClaimRequest, ErrorBody, SweepSpec};

/// Largest sweep spec body (and any other JSON body but a result).
pub const MAX_SPEC_BYTES: usize = 1 << 20;
/// Largest result body. Workers send the ledger as an artifact, so a result is a few
/// kilobytes whatever its length; an inline ledger (other clients) is accepted up to
/// this and moved into an artifact by the coordinator.
pub const MAX_RESULT_BYTES: usize = 64 << 20;
/// Largest artifact or checkpoint.
pub const MAX_FILE_BYTES: usize = 2 << 30;

pub struct ApiError(StatusCode, ErrorBody);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let busy = self.0 == StatusCode::SERVICE_UNAVAILABLE;
        let mut r = (self.0, Json(self.1)).into_response();
        if busy {
            r.headers_mut().insert(axum::http::header::RETRY_AFTER, axum::http::HeaderValue::from_static("1"));
        }
        r
    }
}

fn err(code: StatusCode, msg: impl Into<String>) -> ApiError {
    ApiError(code, ErrorBody { error: msg.into(), errors: vec![] })
}

/// A 500: the details go to the coordinator's log under an id, not to the client.
fn internal(detail: impl std::fmt::Display) -> ApiError {
    let id = uuid::Uuid::new_v4().simple().to_string();
    tracing::error!("internal error {id}: {detail}");
    err(StatusCode::INTERNAL_SERVER_ERROR, format!("internal error {id} (the coordinator's log has the details)"))
}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> Self {
        match e {
            // Every connection busy for the pool's bounded wait (`server::DB_WAIT`): a
            // burst, not a fault — the client is told to come back, not given a 500.
            sqlx::Error::PoolTimedOut => err(
                StatusCode::SERVICE_UNAVAILABLE,
                "the database is busy (every connection in use for the bounded wait): retry after a second",
            ),
            e => internal(format!("database: {e}")),
        }
    }
}

impl From<UploadError> for ApiError {
    fn from(e: UploadError) -> Self {
        match e {
            UploadError::TooLarge(limit) => {
                err(StatusCode::PAYLOAD_TOO_LARGE, format!("the body exceeds {limit} bytes"))
            }
            UploadError::Body(m) => err(StatusCode::BAD_REQUEST, format!("reading the body: {m}")),
            UploadError::Io(e) => internal(format!("storing an upload: {e}")),
        }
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
}

struct ReadScope;
struct SubmitScope;
struct WorkerScope;

impl ScopeKind for ReadScope {
    const SCOPE: Scope = Scope::Read;
}
impl ScopeKind for SubmitScope {
    const SCOPE: Scope = Scope::Submit;
}
impl ScopeKind for WorkerScope {
    const SCOPE: Scope = Scope::Worker;
}

type Read = Authorized<ReadScope>;
type Submit = Authorized<SubmitScope>;
type Worker = Authorized<WorkerScope>;

impl<S: ScopeKind + Send + Sync> FromRequestParts<AppState> for Authorized<S> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, Self::Rejection> {
        authorize(state, &parts.headers, S::SCOPE)?;
        Ok(Authorized(std::marker::PhantomData))
    }
}

/// Bearer tokens (in the `Authorization` header only, never in a URL): `submit` for
/// sweeps, `worker` for the worker protocol; reads take either. A scope with no token
/// configured is open (only allowed on loopback). Compared in constant time.
fn authorize(state: &AppState, headers: &HeaderMap, scope: Scope) -> ApiResult<()> {
    let (s, w) = (state.cfg.submit_token.as_deref(), state.cfg.worker_token.as_deref());
    let given =
        headers.get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(|v| v.strip_prefix("Bearer "));
    let is = |expected: Option<&str>| matches!((given, expected), (Some(g), Some(e)) if crate::guard::token_eq(g, e));
    let ok = match scope {
        Scope::Submit => s.is_none() || is(s),
        Scope::Worker => w.is_none() || is(w),
        Scope::Read => (s.is_none() && w.is_none()) || is(s) || is(w),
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
    // Uploads stream to disk (their own limit, checked while streaming).
    let files = Router::new()
        .route("/api/v1/artifacts/{hash}", put(put_artifact).get(get_artifact))
        .route("/api/v1/jobs/{id}/checkpoint", put(put_checkpoint).get(get_checkpoint))
        .layer(DefaultBodyLimit::disable());
    let results = Router::new()
        .route("/api/v1/jobs/{id}/complete", post(complete))
        .layer(DefaultBodyLimit::max(MAX_RESULT_BYTES));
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
        .route("/api/v1/sweeps/{id}/boundaries.csv", get(boundaries_csv))
        .route("/api/v1/sweeps/{id}/model.json", get(model_json))
        .route("/api/v1/sweeps/{id}/map.svg", get(map_svg))
        .route("/api/v1/sweeps/{id}/map.png", get(map_png))
        .route("/api/v1/jobs/{id}", get(job))
        .route("/api/v1/jobs/{id}/ledger", get(job_ledger))
        .route("/api/v1/jobs/{id}/ledger.csv", get(job_ledger_csv))
        .route("/api/v1/jobs/{id}/frames", get(job_frames))
        .route("/api/v1/jobs/{id}/frames.extxyz", get(job_frames_extxyz))
        .route("/api/v1/claim", post(claim))
        .route("/api/v1/jobs/{id}/heartbeat", post(heartbeat))
        .route("/api/v1/jobs/{id}/fail", post(fail))
        .route("/api/v1/jobs/{id}/release", post(release))
        .route("/api/v1/events", get(events))
        .route("/metrics", get(metrics))
        .layer(DefaultBodyLimit::max(MAX_SPEC_BYTES))
        .merge(files)
        .merge(results)
        .fallback(|| async {
            err(StatusCode::NOT_FOUND, "no such route (the API is under /api/v1; see /api/v1/openapi.json)")
        })
        .layer(axum::middleware::from_fn_with_state(state.clone(), timed))
        .layer(axum::middleware::from_fn_with_state(state.clone(), crate::guard::guard))
        .with_state(state)
}

/// Each request's latency, by the route it matched (its pattern, not its path) and method.
async fn timed(
    State(st): State<AppState>,
    route: Option<axum::extract::MatchedPath>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let method = req.method().to_string();
    let route = route.map(|r| r.as_str().to_string()).unwrap_or_else(|| "(none)".into());
    let t0 = std::time::Instant::now();
    let resp = next.run(req).await;
    st.metrics.request(&route, &method, t0.elapsed().as_secs_f64());
    resp
}

/// `GET /metrics`: Prometheus text (docs/runner.md, "Metrics").
#[utoipa::path(
    get,
    path = "/metrics",
    summary = "The coordinator in the Prometheus text format",
    responses((status = 200, description = "OK", content_type = "text/plain", body = String)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn metrics(State(st): State<AppState>, _: Read) -> ApiResult<Response> {
    let c = st.state_counts().await?;
    let states: Vec<(&str, u64)> = c.all().into_iter().map(|(s, n)| (s.name(), n)).collect();
    let text = st.metrics.render(&states);
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], text).into_response())
}

fn spec_kind(s: &wire::JobSpec) -> &'static str {
    match s {
        wire::JobSpec::Aggregate { .. } => wire::JobKind::Aggregate,
        wire::JobSpec::Collision(_) => wire::JobKind::Collision,
        wire::JobSpec::Noop => wire::JobKind::Noop,
    }
    .name()
}

#[utoipa::path(
    get,
    path = "/api/v1/health",
    summary = "Liveness, and the job counts for a caller with a read token (or where reads are open)",
    responses((status = 200, description = "OK", body = Object)),
    extensions(("x-scope" = json!("none")))
)]
async fn health(State(st): State<AppState>, headers: HeaderMap) -> ApiResult<Json<serde_json::Value>> {
    // Liveness is for anyone (a load balancer's probe); what the queue holds is a read.
    if authorize(&st, &headers, Scope::Read).is_err() {
        return Ok(Json(json!({"ok": true, "version": env!("CARGO_PKG_VERSION")})));
    }
    let counts = st.state_counts().await?;
    Ok(Json(json!({"ok": true, "version": env!("CARGO_PKG_VERSION"), "jobs": counts})))
}

#[utoipa::path(
    get,
    path = "/api/v1/openapi.json",
    summary = "This document, generated from the code (utoipa)",
    responses((status = 200, description = "OK", body = Object)),
    extensions(("x-scope" = json!("none")))
)]
async fn openapi() -> impl IntoResponse {
    Json(document().clone())
}

/// The API description, generated from the handlers' `#[utoipa::path]` and the wire
/// types' `ToSchema` (every route above is in it: `tests/runner.rs` checks).
#[derive(utoipa::OpenApi)]
#[openapi(
    info(
        title = "bouncemap coordinator",
        description = "Sweeps of dust-aggregate collisions as a job queue with leases. Scopes: submit (sweeps), worker (the worker protocol), read (either token; open when no tokens are configured). Tokens go in the Authorization header only, never in a URL. JSON routes need Content-Type: application/json; state-changing requests from another origin and unknown Host names are refused."
    ),
    paths(
        health,
        openapi,
        submit,
        list_sweeps,
        sweep_status,
        cancel,
        retry,
        sweep_map,
        results_csv,
        boundaries_csv,
        model_json,
        map_svg,
        map_png,
        job,
        job_ledger,
        job_ledger_csv,
        job_frames,
        job_frames_extxyz,
        claim,
        heartbeat,
        complete,
        fail,
        release,
        put_checkpoint,
        get_checkpoint,
        put_artifact,
        get_artifact,
        events,
        metrics
    ),
    components(schemas(wire::ErrorBody, wire::FieldError))
)]
struct ApiDoc;

/// `ApiDoc` with what every operation shares: the bearer scheme, and the error bodies
/// (400 for every operation, 401 where a scope is needed, 404 where the path names one).
pub fn document() -> &'static serde_json::Value {
    static DOC: std::sync::OnceLock<serde_json::Value> = std::sync::OnceLock::new();
    DOC.get_or_init(|| {
        let mut doc = serde_json::to_value(<ApiDoc as utoipa::OpenApi>::openapi()).expect("the API document serialises");
        doc["components"]["securitySchemes"] = json!({"bearer": {"type": "http", "scheme": "bearer"}});
        let error = |what: &str| {
            json!({"description": what, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorBody"}}}})
        };
        for (path, item) in doc["paths"].as_object_mut().expect("paths").iter_mut() {
            for op in item.as_object_mut().expect("a path item").values_mut() {
                let secured = op.get("security").is_some();
                let responses = op["responses"].as_object_mut().expect("responses");
                responses.entry("400").or_insert_with(|| error("bad request (the error names the field)"));
                if secured {
                    responses.entry("401").or_insert_with(|| error("no or a wrong token for this scope"));
                }
                if path.contains('{') {
                    responses.entry("404").or_insert_with(|| error("no such sweep, job or file"));
                }
            }
        }
        doc
    })
}

#[utoipa::path(
    post,
    path = "/api/v1/sweeps",
    summary = "Submit a sweep spec; enumerates its jobs",
    request_body = wire::SweepSpec,
    responses((status = 201, description = "created", body = wire::SweepCreated), (status = 413, description = "larger than the body limit", body = wire::ErrorBody)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("submit")))
)]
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

#[utoipa::path(
    get,
    path = "/api/v1/sweeps",
    summary = "All sweeps with their status",
    responses((status = 200, description = "OK", body = Vec<wire::SweepStatus>)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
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

#[utoipa::path(
    get,
    path = "/api/v1/sweeps/{id}",
    summary = "One sweep's status: counts per state, ETA",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", body = wire::SweepStatus)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn sweep_status(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Json<wire::SweepStatus>> {
    db::sweep_status(&st.read, id).await?.map(Json).ok_or_else(|| no_sweep(id))
}

#[utoipa::path(
    post,
    path = "/api/v1/sweeps/{id}/cancel",
    summary = "Cancel the sweep's unfinished jobs",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", body = Object)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("submit")))
)]
async fn cancel(State(st): State<AppState>, _: Submit, Path(id): Path<i64>) -> ApiResult<Json<serde_json::Value>> {
    let n = db::cancel_sweep(&st, id).await?.ok_or_else(|| no_sweep(id))?;
    Ok(Json(json!({"sweep_id": id, "cancelled_jobs": n})))
}

#[utoipa::path(
    post,
    path = "/api/v1/sweeps/{id}/retry",
    summary = "Queue the sweep's dead and failed jobs again",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", body = Object)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("submit")))
)]
async fn retry(State(st): State<AppState>, _: Submit, Path(id): Path<i64>) -> ApiResult<Json<serde_json::Value>> {
    let n = db::retry_sweep(&st, id).await?.ok_or_else(|| no_sweep(id))?;
    Ok(Json(json!({"sweep_id": id, "requeued_jobs": n})))
}

#[utoipa::path(
    get,
    path = "/api/v1/sweeps/{id}/map",
    summary = "The map: per cell and averaged over orientations (γ, γ₂, outcome with counts and Wilson intervals, state)",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", body = wire::map::Map)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn sweep_map(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Json<wire::map::Map>> {
    let cells = db::sweep_cells(&st, id, false).await?.ok_or_else(|| no_sweep(id))?;
    let (_, grid, rows) = &*cells;
    Ok(Json(map::map_of(id, grid, rows)))
}

#[utoipa::path(
    get,
    path = "/api/v1/sweeps/{id}/results.csv",
    summary = "Every collision as a CSV row",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", content_type = "text/csv", body = String)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn results_csv(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Response> {
    let cells = db::sweep_cells(&st, id, true).await?.ok_or_else(|| no_sweep(id))?;
    let (_, grid, rows) = &*cells;
    Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], map::results_csv(grid, rows)).into_response())
}

#[utoipa::path(
    get,
    path = "/api/v1/sweeps/{id}/boundaries.csv",
    summary = "The regime boundaries per (φ, b): from, to, the bracket v_low–v_high and v* interpolated in log v",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", content_type = "text/csv", body = String)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn boundaries_csv(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Response> {
    let cells = db::sweep_cells(&st, id, false).await?.ok_or_else(|| no_sweep(id))?;
    let (_, grid, rows) = &*cells;
    let text = map::boundaries_csv(&map::map_of(id, grid, rows));
    Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], text).into_response())
}

#[utoipa::path(
    get,
    path = "/api/v1/sweeps/{id}/model.json",
    summary = "The sweep as a collision model for coagulation codes (docs/model.md): outcome probabilities with Wilson intervals per cell, thresholds per φ with brackets, γ/γ₂/restitution moments, material, recipes, provenance",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", body = wire::model::CollisionModel)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn model_json(
    State(st): State<AppState>,
    _: Read,
    Path(id): Path<i64>,
) -> ApiResult<Json<wire::model::CollisionModel>> {
    let cells = db::sweep_cells(&st, id, false).await?.ok_or_else(|| no_sweep(id))?;
    let (name, grid, rows) = &*cells;
    let (spec, material, provenance) = db::sweep_model_inputs(&st.read, id).await?.ok_or_else(|| no_sweep(id))?;
    Ok(Json(map::model_of(&map::map_of(id, grid, rows), name, &spec, material, provenance)))
}

/// The static page (web/), embedded in the binary: no CDN, nothing fetched elsewhere.
fn page(content_type: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type), (header::CACHE_CONTROL, "no-cache")], body).into_response()
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
struct PlotQuery {
    /// `1`: data attributes and focusable cells for the page.
    #[serde(default)]
    interactive: Option<u8>,
    /// PNG: pixels per SVG unit (default 2).
    #[serde(default)]
    scale: Option<f32>,
    /// Draw the φ axis in this definition (`outer`, `centres`, `gyration`): each column
    /// at its aggregates' measured φ by it (a fixed grid whose aggregates are built).
    #[serde(default)]
    #[param(value_type = Option<String>)]
    phi: Option<wire::PhiDefinition>,
}

async fn rendered(st: &AppState, id: i64, q: &PlotQuery) -> ApiResult<String> {
    let cells = db::sweep_cells(st, id, false).await?.ok_or_else(|| no_sweep(id))?;
    let (name, grid, rows) = &*cells;
    let mut map = map::map_of(id, grid, rows);
    let mut title = format!("sweep {id}: {name}");
    if let Some(def) = q.phi.filter(|d| *d != map.filling_factor_definition) {
        // The same collisions on another φ axis: each column at the mean measured φ of
        // its projectile and target by that definition.
        if grid.get("refine").is_some_and(|r| !r.is_null()) {
            return Err(err(StatusCode::BAD_REQUEST, "phi: an adaptive sweep's map is drawn in its own φ only"));
        }
        let measured = db::measured_phis(&st.read, id, def).await?;
        let phis: Option<Vec<f64>> =
            (0..map.filling_factors.len()).map(|k| measured.get(&(k as i64)).copied()).collect();
        let Some(phis) = phis.filter(|p| p.windows(2).all(|w| w[0] < w[1])) else {
            return Err(err(
                StatusCode::CONFLICT,
                format!("phi: not every column's aggregates are built yet (or their {def} φ does not increase with the column)"),
            ));
        };
        for c in &mut map.cells {
            c.filling_factor = phis.get(c.phi_index).copied();
        }
        for a in &mut map.average {
            a.filling_factor = phis.get(a.phi_index).copied();
        }
        map.filling_factors = phis;
        map.filling_factor_definition = def;
        title.push_str(&format!(" — φ measured by {def}"));
    }
    Ok(crate::plot::map_svg(&map, &title, q.interactive == Some(1)))
}

#[utoipa::path(
    get,
    path = "/api/v1/sweeps/{id}/map.svg",
    summary = "The map as SVG (the page's and `bouncemap plot`'s rendering); interactive=1 adds data attributes",
    params(("id" = i64, Path, description = "the id"), PlotQuery),
    responses((status = 200, description = "OK", content_type = "image/svg+xml", body = String)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn map_svg(
    State(st): State<AppState>,
    _: Read,
    Query(q): Query<PlotQuery>,
    Path(id): Path<i64>,
) -> ApiResult<Response> {
    let svg = rendered(&st, id, &q).await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

#[utoipa::path(
    get,
    path = "/api/v1/sweeps/{id}/map.png",
    summary = "The map as PNG (scale: pixels per SVG unit, default 2)",
    params(("id" = i64, Path, description = "the id"), PlotQuery),
    responses((status = 200, description = "OK", content_type = "image/png", body = Vec<u8>)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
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
    let svg = rendered(&st, id, &PlotQuery { interactive: None, ..q }).await?;
    let png = tokio::task::spawn_blocking(move || crate::plot::svg_to_png(&svg, scale)).await.map_err(internal)?;
    let png = match png {
        Ok(png) => png,
        // The caller's to change: a smaller scale (the message names the largest).
        Err(e @ crate::plot::PngError::TooLarge { .. }) => return Err(err(StatusCode::BAD_REQUEST, e.to_string())),
        Err(e) => return Err(internal(e.to_string())),
    };
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

#[utoipa::path(
    get,
    path = "/api/v1/jobs/{id}",
    summary = "A job: spec, state, attempts, progress, result (its scalars and provenance; the ledger is at /ledger, the frames at /frames)",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", body = Object)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn job(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Json<serde_json::Value>> {
    db::job_detail(&st.read, id)
        .await?
        .map(Json)
        .ok_or_else(|| err(StatusCode::NOT_FOUND, format!("job {id} does not exist")))
}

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
async fn claim(State(st): State<AppState>, _: Worker, body: Bytes) -> ApiResult<Response> {
    let req: ClaimRequest = parse_json(&body)?;
    if let Some(e) = wire::worker_name_error(&req.worker) {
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
async fn complete(
    State(st): State<AppState>,
    _: Worker,
    Path(id): Path<i64>,
    body: Bytes,
) -> ApiResult<Json<wire::CompleteReply>> {
    let mut c: wire::Complete = parse_json(&body)?;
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
async fn fail(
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
    responses((status = 200, description = "OK", body = Object), (status = 409, description = "the token no longer holds the lease", body = wire::ErrorBody)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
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

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
struct ArtifactQuery {
    kind: Option<String>,
}

/// An artifact: streamed to disk while hashed, checked to hash to its name and to be a
/// valid file of its kind, then stored; a refused upload leaves nothing behind.
#[utoipa::path(
    put,
    path = "/api/v1/artifacts/{hash}",
    summary = "Upload an artifact under its SHA-256: an aggregate file (kind=aggregate, the default), a ledger (kind=ledger, gzip of JSON lines) or frames (kind=frames, gzip of JSON); validated before it is stored",
    params(("hash" = String, Path, description = "SHA-256 of the file, 64 lowercase hex digits"), ArtifactQuery),
    request_body(content = Vec<u8>, content_type = "application/octet-stream"),
    responses((status = 201, description = "stored"), (status = 413, description = "larger than the file limit", body = wire::ErrorBody)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
async fn put_artifact(
    State(st): State<AppState>,
    _: Worker,
    Path(hash): Path<String>,
    Query(q): Query<ArtifactQuery>,
    body: Body,
) -> ApiResult<StatusCode> {
    if !valid_hash(&hash) {
        return Err(err(StatusCode::BAD_REQUEST, "artifact hash: 64 lowercase hex digits (SHA-256)"));
    }
    let kind = files::artifact_kind(q.kind.as_deref()).map_err(|m| err(StatusCode::BAD_REQUEST, m))?;
    let dir = st.cfg.data_dir.join("artifacts");
    // The stored artifacts' quota: an upload may take only the room that is left.
    let quota = st.cfg.artifact_quota_bytes;
    let used = db::artifact_bytes(&st.read).await?;
    let room = quota.saturating_sub(used);
    let over_quota = || {
        err(
            StatusCode::INSUFFICIENT_STORAGE,
            format!(
                "artifacts: the stored artifacts take {used} bytes of the quota of {quota} (serve \
                 --artifact-quota-gib), so an upload may have at most {room}; retention frees unreferenced ones"
            ),
        )
    };
    if room == 0 {
        return Err(over_quota());
    }
    let got = match files::receive(body, &dir, room.min(MAX_FILE_BYTES as u64)).await {
        Err(files::UploadError::TooLarge(_)) if room < MAX_FILE_BYTES as u64 => return Err(over_quota()),
        r => r?,
    };
    if got.sha256 != hash {
        got.discard();
        return Err(err(StatusCode::BAD_REQUEST, format!("artifact {hash}: the body hashes to {}", got.sha256)));
    }
    let (path, bytes) = (got.path.clone(), got.bytes);
    let checked =
        tokio::task::spawn_blocking(move || files::validate_artifact(kind, &path, bytes)).await.map_err(internal)?;
    let mut got = got;
    match checked {
        Err(m) => {
            got.discard();
            return Err(err(
                StatusCode::BAD_REQUEST,
                format!("artifact {hash} is not a valid {} file: {m}", kind.name()),
            ));
        }
        Ok(rows) => got.rows = rows,
    }
    let r = db::put_artifact(&st, kind, &got).await;
    got.discard(); // stored by now (renamed), or refused
    r?;
    Ok(StatusCode::CREATED)
}

#[utoipa::path(
    get,
    path = "/api/v1/artifacts/{hash}",
    summary = "Download an artifact",
    params(("hash" = String, Path, description = "SHA-256 of the file, 64 lowercase hex digits")),
    responses((status = 200, description = "OK", content_type = "application/octet-stream", body = Vec<u8>)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn get_artifact(State(st): State<AppState>, _: Read, Path(hash): Path<String>) -> ApiResult<Response> {
    if !valid_hash(&hash) || !db::artifact_exists(&st.read, &hash).await? {
        return Err(err(StatusCode::NOT_FOUND, format!("artifact {hash} does not exist")));
    }
    stream_file(&st.cfg.data_dir.join("artifacts").join(&hash), "application/octet-stream").await
}

/// A file as a streamed response body.
async fn stream_file(path: &std::path::Path, content_type: &'static str) -> ApiResult<Response> {
    let f = tokio::fs::File::open(path).await.map_err(|e| internal(format!("{}: {e}", path.display())))?;
    let len = f.metadata().await.map(|m| m.len()).ok();
    let body = Body::from_stream(tokio_util::io::ReaderStream::new(f));
    let mut resp = ([(header::CONTENT_TYPE, content_type)], body).into_response();
    if let Some(n) = len {
        resp.headers_mut().insert(header::CONTENT_LENGTH, n.into());
    }
    Ok(resp)
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
struct CheckpointQuery {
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
    request_body(content = Vec<u8>, content_type = "application/octet-stream"),
    responses((status = 204, description = "stored"), (status = 409, description = "the token no longer holds the lease", body = wire::ErrorBody)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
async fn put_checkpoint(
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
    responses((status = 200, description = "OK", content_type = "application/octet-stream", body = Vec<u8>)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
async fn get_checkpoint(State(st): State<AppState>, _: Worker, Path(id): Path<i64>) -> ApiResult<Response> {
    let Some(name) = db::checkpoint_file(&st, id).await? else {
        return Err(err(StatusCode::NOT_FOUND, format!("job {id} has no checkpoint")));
    };
    stream_file(&st.cfg.data_dir.join("checkpoints").join(name), "application/octet-stream").await
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
struct LedgerQuery {
    /// Most rows to return, evenly strided with the first and the last (default 2000).
    points: Option<u64>,
}

/// A finished collision's ledger for display: at most `points` rows (`rows` says how
/// many there are; `/ledger.csv` has them all).
#[utoipa::path(
    get,
    path = "/api/v1/jobs/{id}/ledger",
    summary = "A finished collision's energy ledger for display: at most `points` rows (default 2000), evenly strided with the first and the last; `rows` is the full count",
    params(("id" = i64, Path, description = "the id"), LedgerQuery),
    responses((status = 200, description = "OK", body = Object)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn job_ledger(
    State(st): State<AppState>,
    _: Read,
    Path(id): Path<i64>,
    Query(q): Query<LedgerQuery>,
) -> ApiResult<Json<serde_json::Value>> {
    let points = q.points.unwrap_or(2000);
    if !(2..=1_000_000).contains(&points) {
        return Err(err(StatusCode::BAD_REQUEST, format!("points: must lie in [2, 1000000], got {points}")));
    }
    let src = db::ledger_source(&st.read, id).await?.ok_or_else(|| no_ledger(id))?;
    let (rows, pts) = match src {
        db::LedgerSource::Artifact { hash, rows } => {
            let path = st.cfg.data_dir.join("artifacts").join(&hash);
            tokio::task::spawn_blocking(move || files::ledger_points(&path, rows, points))
                .await
                .map_err(internal)?
                .map_err(internal)?
        }
        db::LedgerSource::Inline(rows) => {
            let n = rows.len() as u64;
            let mut d = files::Downsample::new(n, points);
            for (k, row) in rows.into_iter().enumerate() {
                d.push(k as u64, row);
            }
            (n, d.finish())
        }
    };
    Ok(Json(json!({"job_id": id, "rows": rows, "points": pts})))
}

fn no_ledger(id: i64) -> ApiError {
    err(StatusCode::NOT_FOUND, format!("job {id} has no ledger (it is not a finished collision)"))
}

/// The whole ledger as CSV, streamed from the artifact.
#[utoipa::path(
    get,
    path = "/api/v1/jobs/{id}/ledger.csv",
    summary = "A finished collision's whole energy ledger as CSV (streamed)",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", content_type = "text/csv", body = String)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn job_ledger_csv(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Response> {
    let src = db::ledger_source(&st.read, id).await?.ok_or_else(|| no_ledger(id))?;
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<String, std::io::Error>>(4);
    let artifacts = st.cfg.data_dir.join("artifacts");
    tokio::task::spawn_blocking(move || {
        let send = |s: String| tx.blocking_send(Ok(s)).is_ok();
        let r = match src {
            db::LedgerSource::Artifact { hash, .. } => std::fs::File::open(artifacts.join(&hash))
                .map_err(|e| e.to_string())
                .and_then(|f| files::ledger_csv(std::io::BufReader::new(f), send)),
            db::LedgerSource::Inline(rows) => {
                let mut csv = files::Csv::new(send);
                rows.iter().for_each(|row| csv.push(row));
                csv.finish();
                Ok(rows.len() as u64)
            }
        };
        if let Err(e) = r {
            let _ = tx.blocking_send(Err(std::io::Error::other(e)));
        }
    });
    let body = Body::from_stream(tokio_stream::wrappers::ReceiverStream::new(rx));
    Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], body).into_response())
}

fn no_frames(id: i64) -> ApiError {
    err(
        StatusCode::NOT_FOUND,
        format!("job {id} has no frames (it is not a finished collision, or its sweep asked for \"frames\": 0)"),
    )
}

async fn frames_path(st: &AppState, id: i64) -> ApiResult<std::path::PathBuf> {
    let hash = db::frames_artifact(&st.read, id).await?.ok_or_else(|| no_frames(id))?;
    Ok(st.cfg.data_dir.join("artifacts").join(hash))
}

/// A finished collision's frames (`wire::frames::Frames` as JSON): sent compressed as
/// stored to a client that accepts gzip (a browser), decompressed to any other.
#[utoipa::path(
    get,
    path = "/api/v1/jobs/{id}/frames",
    summary = "A finished collision's frames (start, touch, turning point, end; wire::frames) as JSON, gzip-encoded to clients that accept it",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", body = wire::frames::Frames)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn job_frames(
    State(st): State<AppState>,
    _: Read,
    Path(id): Path<i64>,
    headers: axum::http::HeaderMap,
) -> ApiResult<Response> {
    let path = frames_path(&st, id).await?;
    let gzip_ok = headers
        .get_all(header::ACCEPT_ENCODING)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .any(|v| v.split(',').any(|e| e.trim().split(';').next() == Some("gzip")));
    if gzip_ok {
        let mut r = stream_file(&path, "application/json").await?;
        r.headers_mut().insert(header::CONTENT_ENCODING, header::HeaderValue::from_static("gzip"));
        r.headers_mut().insert(header::VARY, header::HeaderValue::from_static("accept-encoding"));
        return Ok(r);
    }
    let text = tokio::task::spawn_blocking(move || -> Result<Vec<u8>, String> {
        let mut out = Vec::new();
        let f = std::fs::File::open(&path).map_err(|e| e.to_string())?;
        std::io::copy(&mut flate2::read::GzDecoder::new(std::io::BufReader::new(f)), &mut out)
            .map_err(|e| e.to_string())?;
        Ok(out)
    })
    .await
    .map_err(internal)?
    .map_err(internal)?;
    Ok(([(header::CONTENT_TYPE, "application/json"), (header::VARY, "accept-encoding")], text).into_response())
}

/// The frames as one extended-XYZ file (OVITO, ASE): the page's one-click download.
#[utoipa::path(
    get,
    path = "/api/v1/jobs/{id}/frames.extxyz",
    summary = "A finished collision's frames as one extended-XYZ file (OVITO, ASE)",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", content_type = "text/plain", body = String)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
async fn job_frames_extxyz(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Response> {
    let path = frames_path(&st, id).await?;
    let text = tokio::task::spawn_blocking(move || -> Result<String, String> {
        let f = std::fs::File::open(&path).map_err(|e| e.to_string())?;
        let frames = wire::frames::Frames::decode(std::io::BufReader::new(f)).map_err(|e| e.to_string())?;
        Ok(frames.to_extxyz(&format!("bouncemap job {id}")))
    })
    .await
    .map_err(internal)?
    .map_err(internal)?;
    let disposition = format!("attachment; filename=\"job-{id}-frames.extxyz\"");
    let mut r = ([(header::CONTENT_TYPE, "text/plain; charset=utf-8")], text).into_response();
    r.headers_mut().insert(header::CONTENT_DISPOSITION, header::HeaderValue::from_str(&disposition).map_err(internal)?);
    Ok(r)
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
struct EventsQuery {
    sweep: Option<i64>,
}

/// Server-sent events: `job` (state changes, progress) and `sweep` (created, cancelled,
/// retried), optionally for one sweep.
#[utoipa::path(
    get,
    path = "/api/v1/events",
    summary = "Server-sent events: job and sweep changes",
    params(EventsQuery),
    responses((status = 200, description = "OK", content_type = "text/event-stream", body = String)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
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
    // The stream ends when the coordinator shuts down (a graceful shutdown waits for it).
    let stream = futures_util::StreamExt::take_until(stream, st.shutting_down());
    Ok(Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(15))))
}
