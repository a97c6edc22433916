//! Sweeps: submit, list, status, cancel, retry, the map (JSON, SVG, PNG), its CSVs and the
//! collision model.

use super::*;

#[utoipa::path(
    post,
    path = "/api/v1/sweeps",
    summary = "Submit a sweep spec; enumerates its jobs",
    request_body = wire::SweepSpec,
    params(("Idempotency-Key" = Option<String>, Header, description = "optional, 1 to 200 visible ASCII characters: a retry with the same key and spec gets the sweep it created (200), not a duplicate")),
    responses((status = 201, description = "created", body = wire::SweepCreated), (status = 200, description = "created before under this Idempotency-Key: the same answer", body = wire::SweepCreated), (status = 409, description = "the Idempotency-Key was used for another spec", body = wire::ErrorBody), (status = 413, description = "larger than the body limit", body = wire::ErrorBody), (status = 507, description = "the coordinator's disk is below its refusal threshold", body = wire::ErrorBody)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("submit")))
)]
pub(super) async fn submit(
    State(st): State<AppState>,
    _: Submit,
    headers: HeaderMap,
    body: Bytes,
) -> ApiResult<(StatusCode, Json<wire::SweepCreated>)> {
    let text = std::str::from_utf8(&body).map_err(|_| err(StatusCode::BAD_REQUEST, "the sweep spec is not UTF-8"))?;
    let key = idempotency_key(&headers)?;
    // Below the refusal threshold the room left is for the results of sweeps already
    // running, not for new ones.
    if let (free, crate::storage::DiskLevel::Critical) = st.disk.now() {
        let (_, refuse) = st.disk.thresholds();
        return Err(err(
            StatusCode::INSUFFICIENT_STORAGE,
            format!(
                "the coordinator's disk has {free} bytes free, below the {refuse} (serve --disk-refuse-mib) it keeps \
                 for running sweeps' results: new sweeps are refused until space is freed"
            ),
        ));
    }
    let spec = SweepSpec::from_json(text)
        .map_err(|e| ApiError(StatusCode::BAD_REQUEST, ErrorBody { error: e.to_string(), errors: vec![e] }))?;
    // Validated and enumerated once (issue 29: it was done again to store it), off the
    // async threads: a spec of many large sizes checks each one's packing (seconds).
    let (spec, en) = tokio::task::spawn_blocking(move || {
        let en = spec.enumerate();
        (spec, en)
    })
    .await
    .map_err(internal)?;
    let en = en.map_err(|errors| {
        let msg = errors.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; ");
        ApiError(StatusCode::BAD_REQUEST, ErrorBody { error: msg, errors })
    })?;
    match db::create_sweep(&st, &spec, &en, text, key.as_deref()).await? {
        db::Created::New(created) => {
            tracing::info!("sweep {} {:?}: {} collisions", created.id, spec.name, created.collision_jobs);
            Ok((StatusCode::CREATED, Json(created)))
        }
        db::Created::Again(created) => {
            tracing::info!("sweep {}: submitted again under its idempotency key; not duplicated", created.id);
            Ok((StatusCode::OK, Json(created)))
        }
        db::Created::KeyTaken(id) => Err(err(
            StatusCode::CONFLICT,
            format!("Idempotency-Key: already used by sweep {id} for another spec; give a fresh key for a new sweep"),
        )),
    }
}

/// The longest idempotency key.
const MAX_IDEMPOTENCY_KEY: usize = 200;

/// The optional `Idempotency-Key` header: 1 to 200 visible ASCII characters.
fn idempotency_key(headers: &HeaderMap) -> ApiResult<Option<String>> {
    let Some(v) = headers.get("idempotency-key") else { return Ok(None) };
    let bad = || {
        err(
            StatusCode::BAD_REQUEST,
            format!("Idempotency-Key: 1 to {MAX_IDEMPOTENCY_KEY} visible ASCII characters (a UUID, say)"),
        )
    };
    let s = v.to_str().map_err(|_| bad())?;
    if s.is_empty() || s.len() > MAX_IDEMPOTENCY_KEY || !s.bytes().all(|b| b.is_ascii_graphic()) {
        return Err(bad());
    }
    Ok(Some(s.to_string()))
}

#[utoipa::path(
    get,
    path = "/api/v1/sweeps",
    summary = "All sweeps with their status",
    responses((status = 200, description = "OK", body = Vec<wire::SweepStatus>)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
pub(super) async fn list_sweeps(State(st): State<AppState>, _: Read) -> ApiResult<Json<Vec<wire::SweepStatus>>> {
    let mut out = Vec::new();
    for id in db::sweep_ids(&st.read).await? {
        if let Some(s) = db::sweep_status(&st.read, id).await? {
            out.push(s);
        }
    }
    Ok(Json(out))
}

pub(super) fn no_sweep(id: i64) -> ApiError {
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
pub(super) async fn sweep_status(
    State(st): State<AppState>,
    _: Read,
    Path(id): Path<i64>,
) -> ApiResult<Json<wire::SweepStatus>> {
    db::sweep_status(&st.read, id).await?.map(Json).ok_or_else(|| no_sweep(id))
}

#[utoipa::path(
    get,
    path = "/api/v1/sweeps/{id}/spec",
    summary = "The sweep's spec as submitted and with every default resolved (`SweepSpec::resolved`)",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK: {id, submitted, resolved}", body = Object)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
pub(super) async fn sweep_spec(
    State(st): State<AppState>,
    _: Read,
    Path(id): Path<i64>,
) -> ApiResult<Json<serde_json::Value>> {
    let text = db::sweep_spec(&st.read, id).await?.ok_or_else(|| no_sweep(id))?;
    let spec = SweepSpec::from_json(&text).map_err(|e| internal(format!("sweep {id}'s stored spec: {e}")))?;
    let submitted: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| internal(format!("sweep {id}'s stored spec: {e}")))?;
    // Enumerated as at submission (off the async threads: packing checks take seconds).
    let resolved = tokio::task::spawn_blocking(move || spec.enumerate().map(|en| spec.resolved(&en)))
        .await
        .map_err(internal)?
        .map_err(|e| internal(format!("sweep {id}'s stored spec no longer enumerates: {e:?}")))?;
    Ok(Json(json!({"id": id, "submitted": submitted, "resolved": resolved})))
}

#[utoipa::path(
    post,
    path = "/api/v1/sweeps/{id}/cancel",
    summary = "Cancel the sweep's unfinished jobs",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", body = wire::CancelReply)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("submit")))
)]
pub(super) async fn cancel(
    State(st): State<AppState>,
    _: Submit,
    Path(id): Path<i64>,
) -> ApiResult<Json<wire::CancelReply>> {
    let n = db::cancel_sweep(&st, id).await?.ok_or_else(|| no_sweep(id))?;
    Ok(Json(wire::CancelReply { sweep_id: id, cancelled_jobs: n }))
}

#[utoipa::path(
    post,
    path = "/api/v1/sweeps/{id}/retry",
    summary = "Queue the sweep's dead and failed jobs again",
    params(("id" = i64, Path, description = "the id")),
    responses((status = 200, description = "OK", body = wire::RetryReply)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("submit")))
)]
pub(super) async fn retry(
    State(st): State<AppState>,
    _: Submit,
    Path(id): Path<i64>,
) -> ApiResult<Json<wire::RetryReply>> {
    let n = db::retry_sweep(&st, id).await?.ok_or_else(|| no_sweep(id))?;
    Ok(Json(wire::RetryReply { sweep_id: id, requeued_jobs: n }))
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
pub(super) async fn sweep_map(
    State(st): State<AppState>,
    _: Read,
    Path(id): Path<i64>,
) -> ApiResult<Json<wire::map::Map>> {
    let cells = db::sweep_cells(&st, id).await?.ok_or_else(|| no_sweep(id))?;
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
pub(super) async fn results_csv(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Response> {
    let cells = db::sweep_cells(&st, id).await?.ok_or_else(|| no_sweep(id))?;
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
pub(super) async fn boundaries_csv(State(st): State<AppState>, _: Read, Path(id): Path<i64>) -> ApiResult<Response> {
    let cells = db::sweep_cells(&st, id).await?.ok_or_else(|| no_sweep(id))?;
    let (_, grid, rows) = &*cells;
    let text = map::boundaries_csv(&map::map_of(id, grid, rows));
    Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], text).into_response())
}

#[utoipa::path(
    get,
    path = "/api/v1/sweeps/{id}/model.json",
    summary = "The sweep as a collision model for coagulation codes (docs/model.md): outcome probabilities with Wilson intervals per cell, thresholds per φ with brackets, γ/γ₂/restitution moments, material, recipes, provenance",
    params(("id" = i64, Path, description = "the id"), ModelQuery),
    responses((status = 200, description = "OK", body = wire::model::CollisionModel)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
pub(super) async fn model_json(
    State(st): State<AppState>,
    _: Read,
    Path(id): Path<i64>,
    Query(q): Query<ModelQuery>,
) -> ApiResult<Json<wire::model::CollisionModel>> {
    let cells = db::sweep_cells(&st, id).await?.ok_or_else(|| no_sweep(id))?;
    let inputs = db::sweep_model_inputs(&st.read, id).await?.ok_or_else(|| no_sweep(id))?;
    // The model enumerates the spec for its samples: off the async threads.
    let model = tokio::task::spawn_blocking(move || {
        let (name, grid, rows) = &*cells;
        map::model_of(&map::map_of(id, grid, rows), name, inputs)
    })
    .await
    .map_err(internal)?;
    Ok(Json(model.in_units(q.units.unwrap_or_default())))
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub(super) struct ModelQuery {
    /// `si` (the default: m/s, kg) or `cgs` (cm/s, g).
    #[serde(default)]
    #[param(value_type = Option<String>)]
    units: Option<wire::Units>,
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub(super) struct PlotQuery {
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
    /// A sweep over sizes: the size pair to draw (its `size_index`, default 0), or `all`:
    /// one panel per size pair (their averages over orientations) on shared axes.
    #[serde(default)]
    size: Option<String>,
    /// `paper` (the default: v along x, log; φ up y) or `transposed` (φ along x).
    #[serde(default)]
    #[param(value_type = Option<String>)]
    layout: Option<wire::MapLayout>,
    /// Under the γ rule: `paper` (the default: γ green → yellow → red), `viridis` or
    /// `outcome` (one colour per outcome, apart in greyscale).
    #[serde(default)]
    #[param(value_type = Option<String>)]
    colour: Option<wire::MapColour>,
    /// `full` (the default: id, name, what is drawn and the undecided line), `short` (one
    /// line) or `none`.
    #[serde(default)]
    #[param(value_type = Option<String>)]
    title: Option<wire::MapTitle>,
    /// Velocities in `si` (m/s, the default) or `cgs` (cm/s).
    #[serde(default)]
    #[param(value_type = Option<String>)]
    units: Option<wire::Units>,
    /// What colours the cells: `gamma` (the default: the paper's γ) or `fate` (each
    /// body's fate, docs/collisions.md).
    #[serde(default)]
    #[param(value_type = Option<String>)]
    rule: Option<wire::MapRule>,
}

/// How long a render waits for its turn before it is answered 503 with Retry-After.
const RENDER_WAIT: std::time::Duration = std::time::Duration::from_secs(30);

/// A turn at rendering (`Config::renders` at a time: 8 parallel PNGs of a many-panel
/// sweep took the coordinator from 294 MB to 2.5 GB, issue 37).
pub(super) async fn render_turn(st: &AppState) -> ApiResult<tokio::sync::OwnedSemaphorePermit> {
    match tokio::time::timeout(RENDER_WAIT, st.render_gate.clone().acquire_owned()).await {
        Ok(Ok(p)) => Ok(p),
        _ => Err(err(
            StatusCode::SERVICE_UNAVAILABLE,
            format!("every render slot is busy (serve --renders) for {} s: retry later", RENDER_WAIT.as_secs()),
        )),
    }
}

pub(super) async fn rendered(st: &AppState, id: i64, q: &PlotQuery) -> ApiResult<String> {
    let cells = db::sweep_cells(st, id).await?.ok_or_else(|| no_sweep(id))?;
    let (name, grid, rows) = &*cells;
    let mut map = map::map_of(id, grid, rows);
    // The material in every title: one coordinator runs silicate and ice sweeps.
    let mut title = wire::sweep_title(id, name, &grid.material);
    // One size pair per figure: the asked one of a sweep over sizes (issue 30), or all
    // of them as panels of one figure (issue 43).
    let sizes = crate::plot::Sizes::parse(q.size.as_deref(), &map).map_err(|m| err(StatusCode::BAD_REQUEST, m))?;
    if let crate::plot::Sizes::One(k) = sizes {
        let (one, words) = crate::plot::of_size(&map, k);
        map = one;
        title.push_str(&words);
    }
    if let Some(def) = q.phi.filter(|d| *d != map.filling_factor_definition) {
        // The same collisions on another φ axis: each column at the mean measured φ of
        // its projectile and target by that definition.
        if grid.refine.is_some() {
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
    let style = crate::plot::Style {
        rule: q.rule.unwrap_or_default(),
        layout: q.layout.unwrap_or_default(),
        colour: q.colour.unwrap_or_default(),
        title: q.title.unwrap_or_default(),
        units: q.units.unwrap_or_default(),
    };
    Ok(match sizes {
        crate::plot::Sizes::One(_) => crate::plot::map_svg_styled(&map, &title, q.interactive == Some(1), &style),
        crate::plot::Sizes::All => crate::plot::sizes_svg(&map, &title, q.interactive == Some(1), &style),
    })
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
pub(super) async fn map_svg(
    State(st): State<AppState>,
    _: Read,
    Query(q): Query<PlotQuery>,
    Path(id): Path<i64>,
) -> ApiResult<Response> {
    let _turn = render_turn(&st).await?;
    let svg = rendered(&st, id, &q).await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

#[utoipa::path(
    get,
    path = "/api/v1/sweeps/{id}/map.pdf",
    summary = "The map as PDF (vector, its fonts embedded): the same figure as map.svg",
    params(("id" = i64, Path, description = "the id"), PlotQuery),
    responses((status = 200, description = "OK", content_type = "application/pdf", body = super::Binary)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
pub(super) async fn map_pdf(
    State(st): State<AppState>,
    _: Read,
    Query(q): Query<PlotQuery>,
    Path(id): Path<i64>,
) -> ApiResult<Response> {
    let _turn = render_turn(&st).await?;
    let svg = rendered(&st, id, &PlotQuery { interactive: None, ..q }).await?;
    let pdf = tokio::task::spawn_blocking(move || crate::plot::svg_to_pdf(&svg)).await.map_err(internal)?;
    let pdf = pdf.map_err(internal)?;
    Ok(([(header::CONTENT_TYPE, "application/pdf")], pdf).into_response())
}

#[utoipa::path(
    get,
    path = "/api/v1/sweeps/{id}/map.png",
    summary = "The map as PNG (scale: pixels per SVG unit, default 2)",
    params(("id" = i64, Path, description = "the id"), PlotQuery),
    responses((status = 200, description = "OK", content_type = "image/png", body = super::Binary)),
    security(("bearer" = [])),
    extensions(("x-scope" = json!("read")))
)]
pub(super) async fn map_png(
    State(st): State<AppState>,
    _: Read,
    Query(q): Query<PlotQuery>,
    Path(id): Path<i64>,
) -> ApiResult<Response> {
    let scale = q.scale.unwrap_or(2.0);
    if !(0.25..=8.0).contains(&scale) {
        return Err(err(StatusCode::BAD_REQUEST, format!("scale: must lie in [0.25, 8], got {scale}")));
    }
    let _turn = render_turn(&st).await?;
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
