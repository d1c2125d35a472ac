//! A stored automaton as both shells use it: whether its synthesis succeeded, its compiled
//! automaton, the values of its grids (decoded and checksum-verified), its safety filter, and its
//! JSON document.
//!
//! Owns: these reads and the CPU work behind them (compiling a stored spec, decoding grids,
//! building a filter), which runs off the async runtime. It must not cache: the HTTP layer keeps
//! its filters and decoded grids in memory, the command line reads once.

use crate::filter::SafetyFilter;
use crate::spec::Automaton;
use crate::store::{decode_synthesis, EncodedGrid, JobStatus, Store, StoreError};
use crate::synthesis::GridKey;

use super::views::{automaton_doc, AutomatonDoc};
use super::AppError;

/// `UnknownAutomaton` for `id`, with what the id is instead (a job's id, or not an id at all).
pub async fn unknown_automaton(store: &Store, id: &str) -> AppError {
    match super::ids::automaton_hint(store, id).await {
        Ok(hint) => AppError::UnknownAutomaton { id: id.into(), hint },
        Err(e) => AppError::Store(e),
    }
}

/// Ok when the synthesis of automaton `id` has succeeded; `UnknownAutomaton` when there is no such
/// automaton, `NotReady` (with the job's status and error) otherwise.
pub async fn require_succeeded(store: &Store, id: &str) -> Result<(), AppError> {
    match store.job_for_automaton(id).await? {
        Some(j) if j.status == JobStatus::Succeeded => Ok(()),
        Some(j) => Err(AppError::NotReady { id: id.into(), status: Some(j.status), error: j.error }),
        None => match store.automaton(id).await? {
            None => Err(unknown_automaton(store, id).await),
            Some(_) => Err(AppError::NotReady { id: id.into(), status: None, error: None }),
        },
    }
}

/// Compiles the stored spec of automaton `id` (CPU work: call off the runtime). A stored spec
/// validated once, so an error here means the record is corrupt.
pub fn compile_stored_spec(id: &str, spec: &str) -> Result<Automaton, StoreError> {
    Automaton::from_json(spec.as_bytes())
        .map_err(|e| StoreError::CorruptRecord { what: format!("the spec of {id}"), reason: e.to_string() })
}

/// The automaton `id` as validated and compiled from its stored spec (compiled off the runtime).
pub async fn stored_automaton(store: &Store, id: &str) -> Result<Automaton, AppError> {
    let Some(record) = store.automaton(id).await? else {
        return Err(unknown_automaton(store, id).await);
    };
    let owned = id.to_string();
    tokio::task::spawn_blocking(move || compile_stored_spec(&owned, &record.spec))
        .await
        .map_err(|e| AppError::Internal(format!("compiling a stored spec panicked: {e}")))?
        .map_err(AppError::from)
}

/// The values of the grids `keys` of automaton `id`, in order, verified against their checksums
/// (decoding runs off the async runtime). A grid a succeeded synthesis lacks is `CorruptGrid`.
pub async fn stored_grids(store: &Store, id: &str, keys: &[GridKey]) -> Result<Vec<Vec<f32>>, StoreError> {
    Ok(checked_grids(store, id, keys).await?.into_iter().map(|(_, v)| v).collect())
}

/// As `stored_grids`, each with the checksum it was verified against.
pub async fn checked_grids(store: &Store, id: &str, keys: &[GridKey]) -> Result<Vec<(String, Vec<f32>)>, StoreError> {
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
    tokio::task::spawn_blocking(move || -> Result<Vec<(String, Vec<f32>)>, StoreError> {
        encoded.iter().map(|g| g.decode(&owned).map(|v| (g.meta.checksum.clone(), v.values))).collect()
    })
    .await
    .unwrap_or_else(|e| Err(StoreError::CorruptRecord { what: "grid decoding".into(), reason: e.to_string() }))
}

/// Builds a safety filter from a stored spec, grids and report (CPU work: call off the runtime).
pub fn build_filter(id: &str, spec: &str, grids: &[EncodedGrid], report: &str) -> Result<SafetyFilter, StoreError> {
    let aut = compile_stored_spec(id, spec)?;
    let synthesis = decode_synthesis(&aut, id, grids, report)?;
    Ok(SafetyFilter::new(aut, &synthesis))
}

/// The safety filter of automaton `id`, built from the store (grids decoded and verified,
/// gradients built, off the async runtime); its synthesis must have succeeded.
pub async fn load_filter(store: &Store, id: &str) -> Result<SafetyFilter, AppError> {
    require_succeeded(store, id).await?;
    let Some((record, grids, report)) = store.stored_synthesis(id).await? else {
        return Err(AppError::NoSynthesis { id: id.into() });
    };
    let owned = id.to_string();
    tokio::task::spawn_blocking(move || build_filter(&owned, &record.spec, &grids, &report))
        .await
        .map_err(|e| AppError::Internal(format!("building the filter of {id} panicked: {e}")))?
        .map_err(AppError::from)
}

/// The document of automaton `id` (`GET /v1/automata/{id}`, `hycbf synth`): the stored spec, its
/// job, and the report once the job has succeeded. `None` for an unknown id.
pub async fn automaton_view(store: &Store, id: &str) -> Result<Option<AutomatonDoc>, StoreError> {
    let Some(record) = store.automaton(id).await? else { return Ok(None) };
    let job = store.job_for_automaton(id).await?;
    let report = match &job {
        Some(j) if j.status == JobStatus::Succeeded => store.report(id).await?,
        _ => None,
    };
    automaton_doc(&record, job.as_ref(), report.as_deref()).map(Some)
}
