//! The handlers of every route of docs/contract.md. Each stays short: parse, ask the store, the
//! job pool or the filter cache, answer. CPU work (large batches, simulations, grid encoding)
//! leaves the async runtime through `spawn_blocking`.

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::extract::{FromRequest, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use crate::app::{automaton_view, ids, read_spec, require_succeeded, unknown_automaton, views};
use crate::filter::FilterOutput;
use crate::grid::ValueGrid;
use crate::jobs::CancelReason;
use crate::spec::SpecDoc;
use crate::store::{Admission, CancelOutcome, JobStatus, Submission};
use crate::synthesis::{GridKey, GridKind};
pub use crate::wire::syntax_error;
use crate::wire::{self, BatchRequest, ErrorCode, FilterRequest, SimulateRequest};

use super::errors::ApiError;
use super::extract::{Path, Query};
use super::AppState;

/// A request body declared as JSON, within the size limit (415 and 413 otherwise).
pub struct JsonBody(pub Bytes);

impl<S: Send + Sync> FromRequest<S> for JsonBody {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let ct = req.headers().get(header::CONTENT_TYPE).map(|v| v.to_str().unwrap_or("(not text)").to_string());
        let is_json = ct.as_deref().is_some_and(|ct| {
            let essence = ct.split(';').next().unwrap_or("").trim().to_ascii_lowercase();
            essence == "application/json" || (essence.starts_with("application/") && essence.ends_with("+json"))
        });
        if !is_json {
            return Err(ApiError::UnsupportedMediaType { found: ct });
        }
        let limit = req.extensions().get::<BodyLimit>().map(|l| l.0).unwrap_or(usize::MAX);
        match Bytes::from_request(req, state).await {
            Ok(b) => Ok(JsonBody(b)),
            Err(rej) if rej.status() == StatusCode::PAYLOAD_TOO_LARGE => Err(ApiError::TooLarge { limit }),
            Err(rej) => {
                Err(ApiError::BadRequest { code: ErrorCode::UnreadableBody, message: rej.body_text(), path: None })
            }
        }
    }
}

/// The configured body limit, placed in request extensions so errors can quote it.
#[derive(Debug, Clone, Copy)]
pub struct BodyLimit(pub usize);

/// Parses a request body into `T`: 400 `malformed_json` for text that is not JSON, 422 with a
/// JSON pointer for JSON of the wrong shape.
pub fn parse_body<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    wire::parse_request(bytes).map_err(ApiError::Wire)
}

/// A JSON response with a status.
pub fn json<T: Serialize>(status: StatusCode, value: &T) -> Response {
    match serde_json::to_vec(value) {
        Ok(bytes) => {
            let mut resp = (status, bytes).into_response();
            resp.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
            resp
        }
        Err(e) => ApiError::Internal(format!("cannot serialise a response: {e}")).into_response(),
    }
}

// ---------------------------------------------------------------------------------------------
// Automata
// ---------------------------------------------------------------------------------------------

pub async fn post_automaton(State(app): State<AppState>, body: JsonBody) -> Result<Response, ApiError> {
    if app.is_stopping() {
        return Err(ApiError::ShuttingDown);
    }
    let bytes = body.0;
    // Validation compiles every expression and may build a large lattice: keep it off the runtime
    // for large bodies.
    let limits = app.config.spec_limits;
    let validate = move || -> Result<(String, SpecDoc), ApiError> {
        let aut = read_spec(&bytes, &limits)?;
        Ok((aut.id(), aut.doc))
    };
    let (id, doc) = tokio::task::spawn_blocking(validate)
        .await
        .map_err(|e| ApiError::Internal(format!("validation panicked: {e}")))??;
    // The queue limit is checked and the spec stored in one transaction, which the submissions of
    // every process sharing the store take in turn: concurrent POSTs cannot overshoot it, and a
    // refused spec is not stored, so nothing acknowledged is ever dropped.
    let limit = app.config.max_queued_jobs;
    let submission = match app.store.submit_within(&doc, Some(limit)).await? {
        Admission::Accepted(s) => *s,
        Admission::QueueFull { queued, limit } => {
            tracing::info!(queued, limit, automaton_id = %id, "spec refused: the job queue is full");
            return Err(ApiError::TooManyJobs { limit, retry_after: QUEUE_RETRY_AFTER_SECS });
        }
    };
    let job = submission.job();
    let (status, existing) = match &submission {
        Submission::Created(_) => (StatusCode::ACCEPTED, false),
        Submission::Requeued(_) => (StatusCode::ACCEPTED, true),
        Submission::Existing(_) => (StatusCode::OK, true),
    };
    if job.status == JobStatus::Queued {
        app.jobs.notify();
    }
    tracing::info!(automaton_id = %job.automaton_id, job_id = %job.id, existing, status = %job.status, "spec submitted");
    let doc = views::SubmitDoc { id: job.automaton_id.clone(), job_id: job.id.clone(), status: job.status, existing };
    let mut resp = json(status, &doc);
    if let Ok(loc) = HeaderValue::from_str(&format!("/v1/automata/{}", job.automaton_id)) {
        resp.headers_mut().insert(header::LOCATION, loc);
    }
    Ok(resp)
}

/// `Retry-After` of a 429 `too_many_jobs`, in seconds: a hint, since how soon a worker frees up
/// depends on the jobs ahead.
pub const QUEUE_RETRY_AFTER_SECS: u64 = 5;

#[derive(Debug, Deserialize)]
pub struct ListParams {
    pub limit: Option<String>,
    pub offset: Option<String>,
}

fn parse_param(name: &str, value: Option<&str>, default: i64, max: i64) -> Result<i64, ApiError> {
    match value {
        None => Ok(default),
        Some(v) => match v.parse::<i64>() {
            Ok(n) if (0..=max).contains(&n) => Ok(n),
            _ => Err(ApiError::BadRequest {
                code: ErrorCode::InvalidQuery,
                message: format!("`{name}` must be an integer from 0 to {max}, got `{v}`"),
                path: Some(format!("?{name}")),
            }),
        },
    }
}

pub async fn list_automata(
    State(app): State<AppState>,
    Query(params): Query<ListParams>,
) -> Result<Response, ApiError> {
    let limit = parse_param("limit", params.limit.as_deref(), 50, 1000)?;
    let offset = parse_param("offset", params.offset.as_deref(), 0, i64::MAX / 2)?;
    let (items, total) = app.store.list_automata(limit, offset).await?;
    Ok(json(StatusCode::OK, &views::automaton_list(&items, total, limit, offset)))
}

pub async fn get_automaton(State(app): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    match automaton_view(&app.store, &id).await? {
        Some(doc) => Ok(json(StatusCode::OK, &doc)),
        None => Err(unknown_automaton(&app.store, &id).await.into()),
    }
}

pub async fn delete_automaton(State(app): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    if let Some(job) = app.store.job_for_automaton(&id).await? {
        if job.status == JobStatus::Running {
            app.store.request_cancel(&job.id).await?;
            app.jobs.cancel(&job.id, CancelReason::Gone);
        }
    }
    if !app.store.delete_automaton(&id).await? {
        return Err(unknown_automaton(&app.store, &id).await.into());
    }
    app.filters.remove(&id);
    app.plot_grids.forget(&id);
    tracing::info!(automaton_id = %id, "automaton deleted");
    Ok(StatusCode::NO_CONTENT.into_response())
}

// ---------------------------------------------------------------------------------------------
// Jobs
// ---------------------------------------------------------------------------------------------

pub async fn get_job(State(app): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    match app.store.job(&id).await? {
        Some(j) => Ok(json(StatusCode::OK, &views::job_doc(&j))),
        None => Err(unknown_job(&app, &id).await),
    }
}

/// 404 for a job id that names no job, saying what the id is instead.
async fn unknown_job(app: &AppState, id: &str) -> ApiError {
    match ids::job_hint(&app.store, id).await {
        Ok(hint) => ApiError::NotFound(format!("there is no job {id}{hint}")),
        Err(e) => e.into(),
    }
}

/// How long `DELETE /v1/jobs/{id}` waits for a running job to stop before answering 202.
const CANCEL_WAIT: Duration = Duration::from_secs(3);

pub async fn delete_job(State(app): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    match app.store.request_cancel(&id).await? {
        CancelOutcome::NotFound => Err(unknown_job(&app, &id).await),
        CancelOutcome::Finished(JobStatus::Cancelled) | CancelOutcome::Cancelled => {
            let job = app.store.job(&id).await?.ok_or_else(|| ApiError::NotFound(format!("there is no job {id}")))?;
            tracing::info!(job_id = %id, "job cancelled");
            Ok(json(StatusCode::OK, &views::job_doc(&job)))
        }
        CancelOutcome::Finished(status) => Err(ApiError::Conflict {
            code: ErrorCode::AlreadyFinished,
            message: format!("job {id} has already finished ({status}); it cannot be cancelled"),
        }),
        CancelOutcome::Requested => {
            app.jobs.cancel(&id, CancelReason::User);
            let started = Instant::now();
            loop {
                let job =
                    app.store.job(&id).await?.ok_or_else(|| ApiError::NotFound(format!("there is no job {id}")))?;
                if job.status != JobStatus::Running {
                    tracing::info!(job_id = %id, status = %job.status, "running job stopped on request");
                    return Ok(json(StatusCode::OK, &views::job_doc(&job)));
                }
                if started.elapsed() > CANCEL_WAIT {
                    return Ok(json(StatusCode::ACCEPTED, &views::job_doc(&job)));
                }
                tokio::time::sleep(Duration::from_millis(25)).await;
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Grids
// ---------------------------------------------------------------------------------------------

pub async fn list_grids(State(app): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    grid_listing(&app, &id, |_| true, None).await
}

/// `GET /v1/automata/{id}/grids/{kind}`: one of the automaton's own grids (`global`).
pub async fn automaton_grid(
    State(app): State<AppState>,
    Path((id, kind)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let name = strip_npy(&kind);
    let Some(kind) = GridKind::parse_automaton(name) else {
        return Err(ApiError::NotFound(format!(
            "there is no automaton grid `{name}`; an automaton may have {} (mode and transition grids are under \
             /modes/{{mode}}/grids and /transitions/{{from}}/{{to}}/grids)",
            GridKind::list(&GridKind::AUTOMATON)
        )));
    };
    serve_grid(&app, &id, GridKey::automaton(kind)).await
}

pub async fn list_mode_grids(
    State(app): State<AppState>,
    Path((id, mode)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let what = format!("mode `{mode}`");
    grid_listing(&app, &id, |k| k.to.is_none() && !k.kind.of_automaton() && k.mode == mode, Some(what)).await
}

pub async fn list_transition_grids(
    State(app): State<AppState>,
    Path((id, from, to)): Path<(String, String, String)>,
) -> Result<Response, ApiError> {
    let what = format!("transition `{from}` -> `{to}`");
    grid_listing(&app, &id, |k| k.mode == from && k.to.as_deref() == Some(to.as_str()), Some(what)).await
}

/// The grids of `id` that `keep` selects; 404 naming `what` when it selects none.
async fn grid_listing(
    app: &AppState,
    id: &str,
    keep: impl Fn(&GridKey) -> bool,
    what: Option<String>,
) -> Result<Response, ApiError> {
    require_succeeded(&app.store, id).await?;
    let grids: Vec<views::GridDoc> =
        app.store.grid_list(id).await?.iter().filter(|m| keep(&m.key)).map(|m| views::grid_doc(id, m)).collect();
    if let (true, Some(what)) = (grids.is_empty(), what) {
        return Err(ApiError::NotFound(format!(
            "automaton {id} has no {what}; GET /v1/automata/{id}/grids lists its grids"
        )));
    }
    Ok(json(StatusCode::OK, &views::GridList { automaton_id: id.to_string(), grids }))
}

fn strip_npy(kind: &str) -> &str {
    kind.strip_suffix(".npy").unwrap_or(kind)
}

pub async fn mode_grid(
    State(app): State<AppState>,
    Path((id, mode, kind)): Path<(String, String, String)>,
) -> Result<Response, ApiError> {
    let name = strip_npy(&kind);
    let Some(kind) = GridKind::parse_mode(name) else {
        let mut message = unknown_kind("mode", name, &GridKind::MODE);
        if GridKind::parse_transition(name).is_some() {
            message.push_str(&format!(
                "; `{name}` is a transition's grid: GET /v1/automata/{id}/transitions/{mode}/TO/grids/{name}"
            ));
        }
        return Err(ApiError::NotFound(message));
    };
    serve_grid(&app, &id, GridKey::mode(&mode, kind)).await
}

pub async fn transition_grid(
    State(app): State<AppState>,
    Path((id, from, to, kind)): Path<(String, String, String, String)>,
) -> Result<Response, ApiError> {
    let name = strip_npy(&kind);
    let Some(kind) = GridKind::parse_transition(name) else {
        let mut message = unknown_kind("transition", name, &GridKind::TRANSITION);
        if GridKind::parse_mode(name).is_some() {
            message.push_str(&format!("; `{name}` is a mode's grid: GET /v1/automata/{id}/modes/{from}/grids/{name}"));
        }
        return Err(ApiError::NotFound(message));
    };
    serve_grid(&app, &id, GridKey::transition(&from, &to, kind)).await
}

/// "there is no mode grid `saf`: did you mean `safe`? A mode has `initial`, `local`, `safe`".
fn unknown_kind(of: &str, name: &str, kinds: &[GridKind]) -> String {
    let names: Vec<&str> = kinds.iter().map(|k| k.as_str()).collect();
    crate::suggest::unknown(&format!("there is no {of} grid `{name}`"), name, &names, &format!("a {of} has"))
}

async fn serve_grid(app: &AppState, id: &str, key: GridKey) -> Result<Response, ApiError> {
    require_succeeded(&app.store, id).await?;
    let Some(encoded) = app.store.grid(id, &key).await? else {
        return Err(ApiError::NotFound(missing_grid(app, id, &key).await?));
    };
    let owned = id.to_string();
    let checksum = encoded.meta.checksum.clone();
    let npy = tokio::task::spawn_blocking(move || -> Result<Vec<u8>, ApiError> {
        let grid: ValueGrid = encoded.decode(&owned)?;
        Ok(grid.to_npy_bytes())
    })
    .await
    .map_err(|e| ApiError::Internal(format!("encoding a grid panicked: {e}")))??;
    let filename = format!("{}.npy", key.file_stem());
    let mut resp = (StatusCode::OK, npy).into_response();
    let h = resp.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static("application/octet-stream"));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{filename}\"")) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    if let Ok(v) = HeaderValue::from_str(&checksum) {
        h.insert("x-checksum-sha256", v);
    }
    if let Ok(v) = HeaderValue::from_str(&format!("\"{checksum}\"")) {
        h.insert(header::ETAG, v);
    }
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("private, max-age=31536000, immutable"));
    Ok(resp)
}

/// Why automaton `id` has no grid `key`: the mode or transition it names does not exist; the
/// message names those that do (and the nearest one).
async fn missing_grid(app: &AppState, id: &str, key: &GridKey) -> Result<String, ApiError> {
    let metas = app.store.grid_list(id).await?;
    let (mut modes, mut pairs): (Vec<&str>, Vec<String>) = (Vec::new(), Vec::new());
    for m in &metas {
        match &m.key.to {
            None if m.key.kind.of_automaton() => {}
            None if !modes.contains(&m.key.mode.as_str()) => modes.push(&m.key.mode),
            Some(to) if !pairs.contains(&format!("{}/{to}", m.key.mode)) => pairs.push(format!("{}/{to}", m.key.mode)),
            _ => {}
        }
    }
    let lists = format!("GET /v1/automata/{id}/grids lists its grids");
    Ok(match &key.to {
        None if key.kind.of_automaton() => format!(
            "automaton {id} has no grid `{}`: its spec does not ask for it (`global_cbf: {{\"refine\": true}}`); {lists}",
            key.kind
        ),
        None => {
            let said = format!("automaton {id} has no mode `{}`", key.mode);
            format!("{}; {lists}", crate::suggest::unknown(&said, &key.mode, &modes, "its modes are"))
        }
        Some(to) => {
            let pair = format!("{}/{to}", key.mode);
            let pairs: Vec<&str> = pairs.iter().map(String::as_str).collect();
            let said = format!("automaton {id} has no transition `{}` -> `{to}`", key.mode);
            if pairs.is_empty() {
                return Ok(format!("{said}: it has no transitions; {lists}"));
            }
            let listed = "its transitions (FROM/TO) are";
            format!("{}; {lists}", crate::suggest::unknown(&said, &pair, &pairs, listed))
        }
    })
}

#[derive(Debug, Deserialize)]
pub struct ValuesParams {
    pub state: Option<String>,
}

/// `GET /v1/automata/{id}/modes/{mode}/values?state=x1,x2,...`: the mode's grids at a state, so a
/// user (or the dashboard) can see whether a start lies in the certified set before simulating.
pub async fn mode_values(
    State(app): State<AppState>,
    Path((id, mode)): Path<(String, String)>,
    Query(params): Query<ValuesParams>,
) -> Result<Response, ApiError> {
    require_succeeded(&app.store, &id).await?;
    let aut = super::plots::stored_automaton(&app, &id).await?;
    if aut.mode_index(&mode).is_none() {
        return Err(ApiError::NotFound(format!(
            "automaton {id}: {}",
            wire::unknown_mode_message(&aut, &mode).replacen("there is no mode", "has no mode", 1)
        )));
    }
    let state = query_state(&aut, params.state.as_deref())?;
    let keys: Vec<GridKey> = GridKind::MODE.iter().map(|&k| GridKey::mode(&mode, k)).collect();
    let values = super::plots::cached_grids(&app, &id, &keys).await?;
    let at = |k: usize| {
        aut.grid.interpolate(&values[k], &state).ok_or_else(|| ApiError::Internal(format!("grid {k} cannot be read")))
    };
    let (initial, local, safe) = (at(0)?, at(1)?, at(2)?);
    let doc = views::ValuesDoc { mode, state, initial, local, safe, in_safe_set: safe >= 0.0 };
    Ok(json(StatusCode::OK, &doc))
}

/// The `state` query parameter: one number per state, comma-separated, inside the grid's box.
fn query_state(aut: &crate::spec::Automaton, text: Option<&str>) -> Result<Vec<f64>, ApiError> {
    let names = aut.states.join(",");
    let at = Some("?state".to_string());
    let Some(text) = text else {
        return Err(ApiError::BadRequest {
            code: ErrorCode::InvalidQuery,
            message: format!("give the state as `?state=` and one number per state ({names}), comma-separated"),
            path: at,
        });
    };
    let state: Vec<f64> = match text.split(',').map(|v| v.trim().parse::<f64>()).collect() {
        Ok(s) => s,
        Err(_) => {
            return Err(ApiError::BadRequest {
                code: ErrorCode::InvalidQuery,
                message: format!("`state` must be numbers separated by commas, one per state ({names}), got `{text}`"),
                path: at,
            })
        }
    };
    let wire_err = |code, message: String| ApiError::Wire(wire::WireError::new(code, message, at.clone()));
    if state.len() != aut.states.len() {
        let message = format!("`state` needs {} numbers ({names}), got {}", aut.states.len(), state.len());
        return Err(wire_err(ErrorCode::WrongDimension, message));
    }
    if let Some(i) = state.iter().position(|v| !v.is_finite()) {
        return Err(wire_err(ErrorCode::NonFinite, format!("state {} is not a finite number", aut.states[i])));
    }
    if let Some(i) = aut.grid.axes().iter().zip(&state).position(|(a, &v)| !a.periodic && (v < a.lo || v > a.hi)) {
        let a = aut.grid.axis(i);
        let message =
            format!("state {} = {} lies outside the grid's range [{}, {}]", aut.states[i], state[i], a.lo, a.hi);
        return Err(wire_err(ErrorCode::OutsideGrid, message));
    }
    Ok(state)
}

// ---------------------------------------------------------------------------------------------
// Filter and simulate
// ---------------------------------------------------------------------------------------------

pub async fn filter(State(app): State<AppState>, Path(id): Path<String>, body: JsonBody) -> Result<Response, ApiError> {
    let filter = app.filters.get(&app.store, &id).await?;
    let req: FilterRequest = parse_body(&body.0)?;
    let mut out = FilterOutput::with_controls(filter.automaton().controls.len());
    let resp = wire::filter_one(&filter, &req, &mut out, "")?;
    Ok(json(StatusCode::OK, &resp))
}

pub async fn filter_batch(
    State(app): State<AppState>,
    Path(id): Path<String>,
    body: JsonBody,
) -> Result<Response, ApiError> {
    let filter = app.filters.get(&app.store, &id).await?;
    let limit = app.config.max_batch;
    let bytes = body.0;
    let inline = bytes.len() <= app.config.inline_batch_bytes;
    let run = move |filter: Arc<crate::filter::SafetyFilter>| -> Result<Vec<u8>, ApiError> {
        let batch: BatchRequest = parse_body(&bytes)?;
        let resp = wire::filter_batch(&filter, &batch, limit)?;
        serde_json::to_vec(&resp).map_err(|e| ApiError::Internal(format!("cannot serialise a batch: {e}")))
    };
    // Small batches answer inline; large ones would hold a runtime thread for milliseconds.
    let bytes_out = if inline {
        run(filter)?
    } else {
        tokio::task::spawn_blocking(move || run(filter))
            .await
            .map_err(|e| ApiError::Internal(format!("a batch panicked: {e}")))??
    };
    let mut resp = (StatusCode::OK, bytes_out).into_response();
    resp.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    Ok(resp)
}

pub async fn simulate(
    State(app): State<AppState>,
    Path(id): Path<String>,
    body: JsonBody,
) -> Result<Response, ApiError> {
    let filter = app.filters.get(&app.store, &id).await?;
    let req: SimulateRequest = parse_body(&body.0)?;
    let resp = tokio::task::spawn_blocking(move || wire::simulate(&filter, &req))
        .await
        .map_err(|e| ApiError::Internal(format!("a simulation panicked: {e}")))??;
    Ok(json(StatusCode::OK, &resp))
}

// ---------------------------------------------------------------------------------------------
// Operations
// ---------------------------------------------------------------------------------------------

pub async fn healthz(State(app): State<AppState>) -> Response {
    #[derive(Serialize)]
    struct Health {
        status: &'static str,
        version: &'static str,
        workers: usize,
        jobs_running_here: usize,
    }
    let status = if app.is_stopping() { "stopping" } else { "ok" };
    let code = if app.is_stopping() { StatusCode::SERVICE_UNAVAILABLE } else { StatusCode::OK };
    json(
        code,
        &Health {
            status,
            version: env!("CARGO_PKG_VERSION"),
            workers: app.jobs.workers(),
            jobs_running_here: app.jobs.running_here(),
        },
    )
}

pub async fn metrics(State(app): State<AppState>) -> Result<Response, ApiError> {
    let body = super::render_metrics(&app).await?;
    let mut resp = (StatusCode::OK, body).into_response();
    resp.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"));
    Ok(resp)
}

pub async fn openapi() -> Response {
    let mut resp = (StatusCode::OK, super::openapi::DOCUMENT).into_response();
    resp.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    resp
}

pub async fn no_route(method: axum::http::Method, uri: axum::http::Uri) -> ApiError {
    ApiError::NoRoute(format!("no route serves {method} {}; GET /openapi.json lists the API", uri.path()))
}

pub async fn method_not_allowed(method: axum::http::Method, uri: axum::http::Uri, _h: HeaderMap) -> ApiError {
    ApiError::MethodNotAllowed(format!("{} does not accept {method}; GET /openapi.json lists the API", uri.path()))
}
