//! The picture routes: `GET /v1/automata/{id}/plot.svg` and `POST /v1/automata/{id}/simulate`
//! with `format=svg` (the JSON simulate is `routes::simulate`, unchanged).
//!
//! Owns: reading the query string into a `figures::FigureQuery`, loading exactly the grids a
//! figure needs from the store (decoded and checksum-verified, off the async runtime), and
//! answering `image/svg+xml`. The command line's `hycbf plot` loads through the same functions.
//! It must not draw: composition lives in `figures`, drawing in `plot`.

use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use crate::figures::{self, FigureError, FigureQuery, Format};
use crate::spec::Automaton;
use crate::store::{Store, StoreError};
use crate::synthesis::GridKey;
use crate::wire::{self, SimulateRequest, WireError};

use super::errors::ApiError;
use super::extract::Path;
use super::routes::{self, parse_body, JsonBody};
use super::AppState;

/// A figure error as the API reports it: 422 `invalid_query` with `path` the parameter's name.
pub fn figure_error(e: FigureError) -> ApiError {
    match e {
        FigureError::Query { param, message } => ApiError::Wire(WireError::new("invalid_query", message, Some(param))),
        FigureError::Draw(m) => ApiError::Internal(m),
    }
}

/// The query string as pairs; an unreadable one is 422 `invalid_query`.
fn query_pairs(query: Result<Query<Vec<(String, String)>>, QueryRejection>) -> Result<Vec<(String, String)>, ApiError> {
    query.map(|Query(pairs)| pairs).map_err(|e| {
        ApiError::Wire(WireError::new(
            "invalid_query",
            format!("the query string cannot be read: {}", e.body_text()),
            None,
        ))
    })
}

/// The automaton `id` as validated and compiled: from the filter cache when it holds it, else
/// from the stored spec (compiled off the runtime).
pub async fn stored_automaton(app: &AppState, id: &str) -> Result<Automaton, ApiError> {
    if let Some(f) = app.filters.lookup(id) {
        return Ok(f.automaton().clone());
    }
    let record =
        app.store.automaton(id).await?.ok_or_else(|| ApiError::NotFound(format!("there is no automaton {id}")))?;
    let owned = id.to_string();
    tokio::task::spawn_blocking(move || {
        Automaton::from_json(record.spec.as_bytes()).map_err(|e| {
            ApiError::Store(StoreError::CorruptRecord { what: format!("the spec of {owned}"), reason: e.to_string() })
        })
    })
    .await
    .map_err(|e| ApiError::Internal(format!("compiling a stored spec panicked: {e}")))?
}

/// The values of the grids `keys` of automaton `id`, in order, verified against their checksums
/// (decoding runs off the async runtime). A grid a succeeded synthesis lacks is `CorruptGrid`.
pub async fn stored_grids(store: &Store, id: &str, keys: &[GridKey]) -> Result<Vec<Vec<f32>>, StoreError> {
    let mut encoded = Vec::with_capacity(keys.len());
    for key in keys {
        let g = store.grid(id, key).await?.ok_or_else(|| StoreError::CorruptGrid {
            automaton: id.to_string(),
            grid: key.file_stem(),
            reason: "it is missing".into(),
        })?;
        encoded.push(g);
    }
    let owned = id.to_string();
    tokio::task::spawn_blocking(move || -> Result<Vec<Vec<f32>>, StoreError> {
        encoded.iter().map(|g| g.decode(&owned).map(|v| v.values)).collect()
    })
    .await
    .unwrap_or_else(|e| Err(StoreError::CorruptRecord { what: "grid decoding".into(), reason: e.to_string() }))
}

fn svg_response(svg: String) -> Response {
    let mut resp = (StatusCode::OK, svg).into_response();
    resp.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("image/svg+xml"));
    resp
}

/// `GET /v1/automata/{id}/plot.svg?grids=&x=&y=&at=&width=&height=`.
pub async fn plot_svg(
    State(app): State<AppState>,
    Path(id): Path<String>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Response, ApiError> {
    routes::require_succeeded(&app, &id).await?;
    let q = FigureQuery::from_pairs(&query_pairs(query)?, figures::PLOT_PARAMS).map_err(figure_error)?;
    let aut = stored_automaton(&app, &id).await?;
    let plan = figures::resolve_plot(&aut, &q).map_err(figure_error)?;
    let values = stored_grids(&app.store, &id, &plan.grids).await?;
    let svg = tokio::task::spawn_blocking(move || {
        let refs: Vec<&[f32]> = values.iter().map(Vec::as_slice).collect();
        figures::slice_figure(&aut, &plan, &refs)
    })
    .await
    .map_err(|e| ApiError::Internal(format!("drawing a plot panicked: {e}")))?
    .map_err(figure_error)?;
    Ok(svg_response(svg))
}

/// `POST /v1/automata/{id}/simulate?format=json|svg&x=&y=&width=&height=`: JSON as before, or
/// the simulation figure.
pub async fn simulate(
    State(app): State<AppState>,
    Path(id): Path<String>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
    body: JsonBody,
) -> Result<Response, ApiError> {
    let q = FigureQuery::from_pairs(&query_pairs(query)?, figures::SIMULATE_PARAMS).map_err(figure_error)?;
    if q.format().map_err(figure_error)? == Format::Json {
        q.check_json().map_err(figure_error)?;
        return routes::simulate(State(app), Path(id), body).await;
    }
    let filter = app.filters.get(&app.store, &id).await?;
    let plan = figures::resolve_simulation(filter.automaton(), &q).map_err(figure_error)?;
    let req: SimulateRequest = parse_body(&body.0)?;
    let sim_filter = filter.clone();
    let resp = tokio::task::spawn_blocking(move || wire::simulate(&sim_filter, &req))
        .await
        .map_err(|e| ApiError::Internal(format!("a simulation panicked: {e}")))??;
    let aut = filter.automaton();
    let visited = figures::visited_modes(aut, &resp);
    let keys: Vec<GridKey> = visited.iter().map(|&q| GridKey::mode(&aut.modes[q].name, "safe")).collect();
    let values = stored_grids(&app.store, &id, &keys).await?;
    let svg = tokio::task::spawn_blocking(move || {
        let safe: Vec<(usize, &[f32])> = visited.iter().copied().zip(values.iter().map(Vec::as_slice)).collect();
        figures::simulation_figure(filter.automaton(), &plan, &resp, &safe)
    })
    .await
    .map_err(|e| ApiError::Internal(format!("drawing a simulation panicked: {e}")))?
    .map_err(figure_error)?;
    Ok(svg_response(svg))
}
