//! A job's detail, its ledger (for display and as CSV), its frames (JSON, extended XYZ)
//! and the events stream.

use super::*;

#[utoipa::path(
    get,
    path = "/api/v1/jobs/{id}",
    summary = "A job: spec, state, attempts, progress, result (its scalars and provenance; the ledger is at /ledger, the frames at /frames)",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", body = wire::reads::JobDetail)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
pub(super) async fn job(
    State(st): State<AppState>,
    _: Read,
    Path(id): Path<i64>,
) -> ApiResult<Json<wire::reads::JobDetail>> {
    db::job_detail(&st.read, id)
        .await?
        .map(Json)
        .ok_or_else(|| err(StatusCode::NOT_FOUND, format!("job {id} does not exist")))
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub(super) struct LedgerQuery {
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
    responses((status = 200, description = "OK", body = wire::reads::LedgerPoints)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
pub(super) async fn job_ledger(
    State(st): State<AppState>,
    _: Read,
    Path(id): Path<i64>,
    Query(q): Query<LedgerQuery>,
) -> ApiResult<Json<wire::reads::LedgerPoints>> {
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
    Ok(Json(wire::reads::LedgerPoints { job_id: id, rows, points: pts }))
}

pub(super) fn no_ledger(id: i64) -> ApiError {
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
pub(super) async fn job_ledger_csv(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Response> {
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

pub(super) fn no_frames(id: i64) -> ApiError {
    err(
        StatusCode::NOT_FOUND,
        format!("job {id} has no frames (it is not a finished collision, or its sweep asked for \"frames\": 0)"),
    )
}

pub(super) async fn frames_path(st: &AppState, id: i64) -> ApiResult<std::path::PathBuf> {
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
pub(super) async fn job_frames(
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
pub(super) async fn job_frames_extxyz(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Response> {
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
pub(super) struct EventsQuery {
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
pub(super) async fn events(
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
