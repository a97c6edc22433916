//! The HTTP API (`/api/v1/…`): routes, bearer-token scopes, errors as JSON.

use crate::db::{self, Completed, Refused};
use crate::files::{self, UploadError};
use crate::map;
use crate::AppState;
use axum::body::{Body, Bytes};
use axum::extract::{DefaultBodyLimit, FromRequestParts, Path, State};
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

mod artifacts;
mod jobs;
mod protocol;
mod sweeps;
use artifacts::*;
use jobs::*;
use protocol::*;
use sweeps::*;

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
        // 503 (busy, or the disk refused a write) and 507 (full) are for coming back
        // later: a worker keeps what they refused and sends it again.
        let retry = match self.0 {
            StatusCode::SERVICE_UNAVAILABLE => Some("1"),
            StatusCode::INSUFFICIENT_STORAGE => Some("10"),
            _ => None,
        };
        let mut r = (self.0, Json(self.1)).into_response();
        if let Some(s) = retry {
            r.headers_mut().insert(axum::http::header::RETRY_AFTER, axum::http::HeaderValue::from_static(s));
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
            // The disk refused the write (full, or an I/O error): nothing was recorded,
            // and the writer connection is replaced (`storage::writer_is_clean`). A 503,
            // never a 4xx (a worker would set its result aside for good) and never an
            // acknowledgement.
            e if crate::storage::is_storage_error(&e) => {
                tracing::error!("database write refused by the disk: {e}");
                err(
                    StatusCode::SERVICE_UNAVAILABLE,
                    format!("the coordinator could not write to its disk ({e}): nothing was recorded; retry later"),
                )
            }
            e => internal(format!("database: {e}")),
        }
    }
}

/// The disk is full: 507 with Retry-After (nothing was stored).
fn disk_full(what: &str, e: &std::io::Error) -> ApiError {
    tracing::error!("{what}: the disk is full: {e}");
    err(
        StatusCode::INSUFFICIENT_STORAGE,
        format!("{what}: the coordinator's disk is full ({e}); nothing was stored, retry later"),
    )
}

impl From<UploadError> for ApiError {
    fn from(e: UploadError) -> Self {
        match e {
            UploadError::TooLarge(limit) => {
                err(StatusCode::PAYLOAD_TOO_LARGE, format!("the body exceeds {limit} bytes"))
            }
            UploadError::Body(m) => err(StatusCode::BAD_REQUEST, format!("reading the body: {m}")),
            UploadError::Io(e) if crate::storage::is_no_space(&e) => disk_full("storing an upload", &e),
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

/// A query string, parsed like axum's `Query` but refused with the JSON error body the
/// API documents (axum's own rejection is `text/plain`: `?size=-1`, `?units=CGS`).
struct Query<T>(T);

impl<T: serde::de::DeserializeOwned, S: Send + Sync> FromRequestParts<S> for Query<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(q)) => Ok(Query(q)),
            Err(e) => {
                let text = e.body_text();
                let text = text.strip_prefix("Failed to deserialize query string: ").unwrap_or(&text);
                Err(err(StatusCode::BAD_REQUEST, format!("query string: {text}")))
            }
        }
    }
}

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
        .route("/", get(|| async { page("text/html; charset=utf-8", include_str!("../../../web/index.html")) }))
        .route("/app.js", get(|| async { page("text/javascript; charset=utf-8", include_str!("../../../web/app.js")) }))
        .route("/style.css", get(|| async { page("text/css; charset=utf-8", include_str!("../../../web/style.css")) }))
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
        .route("/api/v1/sweeps/{id}/map.pdf", get(map_pdf))
        .route("/api/v1/sweeps/{id}/spec", get(sweep_spec))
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
    let mut text = st.metrics.render(&states);
    let (free, level) = st.disk.now();
    text.push_str(&crate::metrics::disk_lines(free, level as u8));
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
    responses((status = 200, description = "OK", body = wire::reads::Health)),
    extensions(("x-scope" = json!("none")))
)]
async fn health(State(st): State<AppState>, headers: HeaderMap) -> ApiResult<Json<wire::reads::Health>> {
    // Liveness is for anyone (a load balancer's probe); what the queue holds is a read.
    let jobs = match authorize(&st, &headers, Scope::Read) {
        Ok(_) => Some(st.state_counts().await?),
        Err(_) => None,
    };
    let (free, level) = st.disk.now();
    let (warn, refuse) = st.disk.thresholds();
    let disk = wire::reads::DiskHealth {
        free_bytes: free,
        warn_below_bytes: warn,
        refuse_below_bytes: refuse,
        level: level.name().into(),
    };
    Ok(Json(wire::reads::Health { ok: true, version: env!("CARGO_PKG_VERSION").into(), jobs, disk: Some(disk) }))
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
        map_pdf,
        sweep_spec,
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
    components(schemas(wire::ErrorBody, wire::FieldError, Binary))
)]
struct ApiDoc;

/// A binary body (a PNG, an aggregate file, a gzip artifact or checkpoint), described
/// as `type: string, format: binary`: a `Vec<u8>` would be an array of integers, which
/// a generated client parses a PNG into (issue 31).
#[derive(utoipa::ToSchema)]
#[schema(value_type = String, format = Binary)]
pub struct Binary(#[allow(dead_code)] Vec<u8>);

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

/// The static page (web/), embedded in the binary: no CDN, nothing fetched elsewhere.
fn page(content_type: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type), (header::CACHE_CONTROL, "no-cache")], body).into_response()
}

#[cfg(test)]
mod tests {
    /// Issue 31: every binary body (PNG, octet streams) is `type: string, format:
    /// binary` in the document, and no body anywhere is an array of integers.
    #[test]
    fn binary_bodies_are_described_as_binary() {
        let doc = super::document();
        let resolve = |schema: &serde_json::Value| -> serde_json::Value {
            match schema["$ref"].as_str() {
                Some(r) => doc["components"]["schemas"][r.trim_start_matches("#/components/schemas/")].clone(),
                None => schema.clone(),
            }
        };
        let mut binary = 0;
        for (path, item) in doc["paths"].as_object().unwrap() {
            for (method, op) in item.as_object().unwrap() {
                let bodies = op["responses"]
                    .as_object()
                    .unwrap()
                    .values()
                    .chain(op.get("requestBody"))
                    .filter_map(|b| b["content"].as_object())
                    .flat_map(|c| c.iter().map(|(t, m)| (t.clone(), resolve(&m["schema"]))))
                    .collect::<Vec<_>>();
                for (ctype, schema) in bodies {
                    let ints = schema["type"] == "array" && schema["items"]["type"] == "integer";
                    assert!(!ints, "{method} {path} {ctype}: an array of integers: {schema}");
                    if ctype == "image/png" || ctype == "application/octet-stream" {
                        assert_eq!(
                            (&schema["type"], &schema["format"]),
                            (&"string".into(), &"binary".into()),
                            "{method} {path}"
                        );
                        binary += 1;
                    }
                }
            }
        }
        assert!(binary >= 5, "the PNG map, artifact and checkpoint up- and downloads: {binary}");
    }
}
