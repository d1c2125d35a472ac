//! The picture routes: `GET /v1/automata/{id}/plot.svg` and `POST /v1/automata/{id}/simulate`
//! with `format=svg` (the JSON simulate is `routes::simulate`, unchanged).
//!
//! Owns: reading the query string into a `figures::FigureQuery`, loading exactly the grids a
//! figure needs from the store (decoded and checksum-verified, off the async runtime) and keeping
//! the decoded grids in a small least-recently-used cache keyed by their checksum (so a dashboard
//! moving a slider does not decode the same grids again, and a stale entry can never be served),
//! and answering `image/svg+xml`. Grids are read through `app::checked_grids`, as `hycbf plot`
//! reads them. It must not draw: composition lives in `figures`, drawing in `plot`.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use axum::extract::State;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use crate::app::{checked_grids, require_succeeded};
use crate::figures::{self, FigureError, FigureQuery, Format};
use crate::spec::Automaton;
use crate::synthesis::GridKey;
use crate::wire::{self, ErrorCode, SimulateRequest, WireError};

use super::errors::ApiError;
use super::extract::{Path, Query};
use super::routes::{self, parse_body, JsonBody};
use super::AppState;

/// A figure error as the API reports it: 422 `invalid_query` with `path` the parameter's name.
pub fn figure_error(e: FigureError) -> ApiError {
    match e {
        FigureError::Query { param, message } => {
            ApiError::Wire(WireError::new(ErrorCode::InvalidFigureQuery, message, Some(param)))
        }
        FigureError::Draw(m) => ApiError::Internal(m),
    }
}

/// The automaton `id` as validated and compiled: from the filter cache when it holds it, else
/// from the stored spec (compiled off the runtime).
pub async fn stored_automaton(app: &AppState, id: &str) -> Result<Automaton, ApiError> {
    if let Some(f) = app.filters.lookup(id) {
        return Ok(f.automaton().clone());
    }
    Ok(crate::app::stored_automaton(&app.store, id).await?)
}

/// A cached grid: automaton id, grid name (`GridKey::file_stem`) and checksum.
type CacheKey = (String, String, String);
/// The cached grids, each with the clock reading of its last use.
type CacheEntries = HashMap<CacheKey, (Arc<Vec<f32>>, u64)>;

/// Decoded grids for figures, least recently used out beyond a byte budget. An entry is keyed by
/// automaton, grid name and checksum: a grid recomputed under the same id never matches an old
/// entry.
pub struct GridCache {
    budget: usize,
    clock: AtomicU64,
    entries: Mutex<CacheEntries>,
}

impl GridCache {
    pub fn new(budget_bytes: usize) -> GridCache {
        GridCache { budget: budget_bytes, clock: AtomicU64::new(0), entries: Mutex::new(HashMap::new()) }
    }

    fn key(id: &str, grid: &GridKey, checksum: &str) -> CacheKey {
        (id.to_string(), grid.file_stem(), checksum.to_string())
    }

    /// The cached values of a grid with this checksum.
    pub fn get(&self, id: &str, grid: &GridKey, checksum: &str) -> Option<Arc<Vec<f32>>> {
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        let stamp = self.clock.fetch_add(1, Ordering::Relaxed);
        entries.get_mut(&Self::key(id, grid, checksum)).map(|e| {
            e.1 = stamp;
            e.0.clone()
        })
    }

    /// Keeps a grid, dropping the least recently used ones to stay within the budget (a grid
    /// larger than the whole budget is not kept).
    pub fn insert(&self, id: &str, grid: &GridKey, checksum: &str, values: Arc<Vec<f32>>) {
        let bytes = |v: &Vec<f32>| v.len() * 4;
        if bytes(&values) > self.budget {
            return;
        }
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        let mut used: usize = entries.values().map(|e| bytes(&e.0)).sum();
        while used + bytes(&values) > self.budget {
            let Some(oldest) = entries.iter().min_by_key(|(_, e)| e.1).map(|(k, _)| k.clone()) else { break };
            if let Some(e) = entries.remove(&oldest) {
                used -= bytes(&e.0);
            }
        }
        let stamp = self.clock.fetch_add(1, Ordering::Relaxed);
        entries.insert(Self::key(id, grid, checksum), (values, stamp));
    }

    /// Drops every grid of an automaton (it was deleted).
    pub fn forget(&self, id: &str) {
        self.entries.lock().unwrap_or_else(|e| e.into_inner()).retain(|k, _| k.0 != id);
    }

    /// Grids held and their bytes.
    pub fn usage(&self) -> (usize, usize) {
        let entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        (entries.len(), entries.values().map(|e| e.0.len() * 4).sum())
    }
}

/// The grids `keys` of automaton `id`, from the figure cache where it holds their current
/// checksum, else from the store (and then cached).
pub async fn cached_grids(app: &AppState, id: &str, keys: &[GridKey]) -> Result<Vec<Arc<Vec<f32>>>, ApiError> {
    let metas = app.store.grid_list(id).await?;
    let checksum = |key: &GridKey| metas.iter().find(|m| m.key == *key).map(|m| m.checksum.clone());
    let mut out: Vec<Option<Arc<Vec<f32>>>> = Vec::with_capacity(keys.len());
    let mut missing = Vec::new();
    for key in keys {
        let hit = checksum(key).and_then(|c| app.plot_grids.get(id, key, &c));
        if hit.is_none() {
            missing.push(key.clone());
        }
        out.push(hit);
    }
    if !missing.is_empty() {
        let loaded = checked_grids(&app.store, id, &missing).await?;
        for (key, (sum, values)) in missing.iter().zip(loaded) {
            let values = Arc::new(values);
            app.plot_grids.insert(id, key, &sum, values.clone());
            if let Some(k) = keys.iter().position(|k| k == key) {
                out[k] = Some(values);
            }
        }
    }
    Ok(out.into_iter().map(|v| v.unwrap_or_default()).collect())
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
    Query(pairs): Query<Vec<(String, String)>>,
) -> Result<Response, ApiError> {
    require_succeeded(&app.store, &id).await?;
    let q = FigureQuery::from_pairs(&pairs, figures::PLOT_PARAMS).map_err(figure_error)?;
    let aut = stored_automaton(&app, &id).await?;
    let plan = figures::resolve_plot(&aut, &q).map_err(figure_error)?;
    let values = cached_grids(&app, &id, &plan.grids).await?;
    let svg = tokio::task::spawn_blocking(move || {
        let refs: Vec<&[f32]> = values.iter().map(|v| v.as_slice()).collect();
        figures::slice_figure(&aut, &plan, &refs)
    })
    .await
    .map_err(|e| ApiError::Internal(format!("drawing a plot panicked: {e}")))?
    .map_err(figure_error)?;
    Ok(svg_response(svg))
}

/// `POST /v1/automata/{id}/simulate?format=json|svg&x=&y=&at=&width=&height=`: the JSON answer,
/// or the simulation figure (the run beside its unfiltered baseline).
pub async fn simulate(
    State(app): State<AppState>,
    Path(id): Path<String>,
    Query(pairs): Query<Vec<(String, String)>>,
    body: JsonBody,
) -> Result<Response, ApiError> {
    let q = FigureQuery::from_pairs(&pairs, figures::SIMULATE_PARAMS).map_err(figure_error)?;
    if q.format().map_err(figure_error)? == Format::Json {
        q.check_json().map_err(figure_error)?;
        return routes::simulate(State(app), Path(id), body).await;
    }
    let filter = app.filters.get(&app.store, &id).await?;
    let plan = figures::resolve_simulation(filter.automaton(), &q).map_err(figure_error)?;
    let req: SimulateRequest = parse_body(&body.0)?;
    let sim_filter = filter.clone();
    let (resp, unfiltered) = tokio::task::spawn_blocking(move || {
        let resp = wire::simulate(&sim_filter, &req)?;
        // The baseline drawn beside the run; a figure without it is still the run's figure.
        let unfiltered = figures::unfiltered_baseline(&req).and_then(|r| wire::simulate(&sim_filter, &r).ok());
        Ok::<_, WireError>((resp, unfiltered))
    })
    .await
    .map_err(|e| ApiError::Internal(format!("a simulation panicked: {e}")))??;
    let keys = figures::simulation_grids(filter.automaton(), &resp);
    let values = cached_grids(&app, &id, &keys).await?;
    let svg = tokio::task::spawn_blocking(move || {
        let grids: Vec<(GridKey, &[f32])> = keys.into_iter().zip(values.iter().map(|v| v.as_slice())).collect();
        figures::simulation_figure(filter.automaton(), &plan, &resp, unfiltered.as_ref(), &grids)
    })
    .await
    .map_err(|e| ApiError::Internal(format!("drawing a simulation panicked: {e}")))?
    .map_err(figure_error)?;
    Ok(svg_response(svg))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthesis::GridKind;

    #[test]
    fn the_grid_cache_keys_on_the_checksum_and_evicts_the_least_recently_used() {
        let cache = GridCache::new(3 * 400);
        let (a, b, c) = (
            GridKey::mode("dry", GridKind::Safe),
            GridKey::mode("ice", GridKind::Safe),
            GridKey::mode("dry", GridKind::Local),
        );
        cache.insert("id", &a, "s1", Arc::new(vec![1.0; 100]));
        cache.insert("id", &b, "s2", Arc::new(vec![2.0; 100]));
        cache.insert("id", &c, "s3", Arc::new(vec![3.0; 100]));
        assert_eq!(cache.usage(), (3, 1200));
        assert!(cache.get("id", &a, "other").is_none(), "a new checksum never meets an old entry");
        assert!(cache.get("other", &a, "s1").is_none());
        assert_eq!(cache.get("id", &a, "s1").unwrap()[0], 1.0);
        // b is now the least recently used.
        cache.insert("id", &GridKey::mode("wet", GridKind::Safe), "s4", Arc::new(vec![4.0; 100]));
        assert_eq!(cache.usage(), (3, 1200));
        assert!(cache.get("id", &b, "s2").is_none());
        assert!(cache.get("id", &a, "s1").is_some() && cache.get("id", &c, "s3").is_some());
        cache.insert("id", &b, "s5", Arc::new(vec![0.0; 1000]));
        assert!(cache.get("id", &b, "s5").is_none(), "a grid larger than the budget is not kept");
    }
}
