//! Artifacts: validated uploads by hash and kind, and downloads.

use super::*;

pub(super) fn valid_hash(h: &str) -> bool {
    h.len() == 64 && h.bytes().all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase())
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub(super) struct ArtifactQuery {
    kind: Option<String>,
}

/// An artifact: streamed to disk while hashed, checked to hash to its name and to be a
/// valid file of its kind, then stored; a refused upload leaves nothing behind.
#[utoipa::path(
    put,
    path = "/api/v1/artifacts/{hash}",
    summary = "Upload an artifact under its SHA-256: an aggregate file (kind=aggregate, the default), a ledger (kind=ledger, gzip of JSON lines) or frames (kind=frames, gzip of JSON); validated before it is stored",
    params(("hash" = String, Path, description = "SHA-256 of the file, 64 lowercase hex digits"), ArtifactQuery),
    request_body(content = super::Binary, content_type = "application/octet-stream"),
    responses((status = 201, description = "stored"), (status = 413, description = "larger than the file limit", body = wire::ErrorBody)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("worker")))
)]
pub(super) async fn put_artifact(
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
        Err(files::Invalid::Io(e)) => {
            got.discard();
            return Err(files::UploadError::Io(e).into());
        }
        Err(files::Invalid::File(m)) => {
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
    responses((status = 200, description = "OK", content_type = "application/octet-stream", body = super::Binary)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
pub(super) async fn get_artifact(State(st): State<AppState>, _: Read, Path(hash): Path<String>) -> ApiResult<Response> {
    if !valid_hash(&hash) || !db::artifact_exists(&st.read, &hash).await? {
        return Err(err(StatusCode::NOT_FOUND, format!("artifact {hash} does not exist")));
    }
    stream_file(&st.cfg.data_dir.join("artifacts").join(&hash), "application/octet-stream").await
}

/// A file as a streamed response body.
pub(super) async fn stream_file(path: &std::path::Path, content_type: &'static str) -> ApiResult<Response> {
    let f = tokio::fs::File::open(path).await.map_err(|e| internal(format!("{}: {e}", path.display())))?;
    let len = f.metadata().await.map(|m| m.len()).ok();
    let body = Body::from_stream(tokio_util::io::ReaderStream::new(f));
    let mut resp = ([(header::CONTENT_TYPE, content_type)], body).into_response();
    if let Some(n) = len {
        resp.headers_mut().insert(header::CONTENT_LENGTH, n.into());
    }
    Ok(resp)
}
