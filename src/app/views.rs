//! The JSON documents of automata, jobs and grids, built from store records. The HTTP routes and
//! the command line (`hycbf synth` prints an automaton as `GET /v1/automata/{id}` does) share them.
//!
//! Owns: the shape of those documents and the links in them. It must not read the store: callers
//! hand it records (`stored::automaton_view` reads the ones an automaton's document needs).

use serde::Serialize;
use serde_json::Value;

use crate::store::{rfc3339, AutomatonRecord, AutomatonSummary, GridMeta, JobRecord, JobStatus, StoreError};
use crate::synthesis::GridKind;

/// `GET /v1/jobs/{id}`.
#[derive(Debug, Clone, Serialize)]
pub struct JobDoc {
    pub id: String,
    pub automaton_id: String,
    pub status: JobStatus,
    pub progress: ProgressDoc,
    pub error: Option<String>,
    pub attempts: i64,
    pub cancel_requested: bool,
    pub created_at: String,
    pub queued_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
    pub heartbeat_at: Option<String>,
    /// Seconds from the latest start to the end (or to now, while running).
    pub elapsed_seconds: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ProgressDoc {
    pub fraction: f64,
    pub stage: Option<String>,
    pub step: Option<i64>,
    pub residual: Option<f64>,
}

pub fn job_doc(j: &JobRecord) -> JobDoc {
    let elapsed = j.started_at.map(|s| {
        let end = j.finished_at.unwrap_or_else(crate::store::now_ms);
        ((end - s).max(0)) as f64 / 1000.0
    });
    JobDoc {
        id: j.id.clone(),
        automaton_id: j.automaton_id.clone(),
        status: j.status,
        progress: ProgressDoc { fraction: j.fraction, stage: j.stage.clone(), step: j.step, residual: j.residual },
        error: j.error.clone(),
        attempts: j.attempts,
        cancel_requested: j.cancel_requested,
        created_at: rfc3339(j.created_at),
        queued_at: rfc3339(j.queued_at),
        started_at: j.started_at.map(rfc3339),
        finished_at: j.finished_at.map(rfc3339),
        heartbeat_at: j.heartbeat_at.map(rfc3339),
        elapsed_seconds: if j.status == JobStatus::Queued { None } else { elapsed },
    }
}

/// `POST /v1/automata`.
#[derive(Debug, Clone, Serialize)]
pub struct SubmitDoc {
    pub id: String,
    pub job_id: String,
    pub status: JobStatus,
    /// True when the spec was stored already (nothing new was queued unless its job had failed).
    pub existing: bool,
}

/// `GET /v1/automata/{id}/modes/{mode}/values?state=...`: the mode's grids interpolated at a
/// state (multilinear, as the filter interpolates); `>= 0` is inside the set.
#[derive(Debug, Clone, Serialize)]
pub struct ValuesDoc {
    pub mode: String,
    pub state: Vec<f64>,
    /// The spec's CBF `h_q`: inside `C_q` when `>= 0`.
    pub initial: f64,
    /// The local CBF (refined against the constraint when `refine_cbf` is set).
    pub local: f64,
    /// The switch-aware CBF: inside the certified set `C*_q` when `>= 0`.
    pub safe: f64,
    /// `safe >= 0`.
    pub in_safe_set: bool,
}

/// `GET /v1/automata/{id}`.
#[derive(Debug, Clone, Serialize)]
pub struct AutomatonDoc {
    pub id: String,
    pub name: String,
    pub created_at: String,
    /// The job's status (`queued` ... `cancelled`).
    pub status: Option<JobStatus>,
    pub job_id: Option<String>,
    pub job: Option<JobDoc>,
    /// The canonical spec (defaults filled in).
    pub spec: Value,
    /// The synthesis report, once the job has succeeded.
    pub report: Option<Value>,
    pub links: Links,
}

#[derive(Debug, Clone, Serialize)]
pub struct Links {
    #[serde(rename = "self")]
    pub self_: String,
    pub job: Option<String>,
    pub grids: String,
    pub filter: String,
    pub filter_batch: String,
    pub simulate: String,
}

pub fn links(id: &str, job_id: Option<&str>) -> Links {
    Links {
        self_: format!("/v1/automata/{id}"),
        job: job_id.map(|j| format!("/v1/jobs/{j}")),
        grids: format!("/v1/automata/{id}/grids"),
        filter: format!("/v1/automata/{id}/filter"),
        filter_batch: format!("/v1/automata/{id}/filter/batch"),
        simulate: format!("/v1/automata/{id}/simulate"),
    }
}

pub fn automaton_doc(
    a: &AutomatonRecord,
    job: Option<&JobRecord>,
    report: Option<&str>,
) -> Result<AutomatonDoc, StoreError> {
    let spec: Value = serde_json::from_str(&a.spec)
        .map_err(|e| StoreError::CorruptRecord { what: format!("the spec of {}", a.id), reason: e.to_string() })?;
    let report = report
        .map(serde_json::from_str::<Value>)
        .transpose()
        .map_err(|e| StoreError::CorruptRecord { what: format!("the report of {}", a.id), reason: e.to_string() })?;
    Ok(AutomatonDoc {
        id: a.id.clone(),
        name: a.name.clone(),
        created_at: rfc3339(a.created_at),
        status: job.map(|j| j.status),
        job_id: job.map(|j| j.id.clone()),
        job: job.map(job_doc),
        spec,
        report,
        links: links(&a.id, job.map(|j| j.id.as_str())),
    })
}

/// One item of `GET /v1/automata`.
#[derive(Debug, Clone, Serialize)]
pub struct AutomatonItem {
    pub id: String,
    pub name: String,
    pub created_at: String,
    pub status: Option<JobStatus>,
    pub job_id: Option<String>,
    pub url: String,
}

/// `GET /v1/automata`.
#[derive(Debug, Clone, Serialize)]
pub struct AutomatonList {
    pub items: Vec<AutomatonItem>,
    pub total: i64,
    pub limit: i64,
    pub offset: i64,
    /// The offset of the next page, absent on the last page.
    pub next_offset: Option<i64>,
}

pub fn automaton_list(items: &[AutomatonSummary], total: i64, limit: i64, offset: i64) -> AutomatonList {
    let next = offset + items.len() as i64;
    AutomatonList {
        items: items
            .iter()
            .map(|s| AutomatonItem {
                id: s.id.clone(),
                name: s.name.clone(),
                created_at: rfc3339(s.created_at),
                status: s.status,
                job_id: s.job_id.clone(),
                url: format!("/v1/automata/{}", s.id),
            })
            .collect(),
        total,
        limit,
        offset,
        next_offset: if next < total && !items.is_empty() { Some(next) } else { None },
    }
}

/// One item of `GET /v1/automata/{id}/grids`.
#[derive(Debug, Clone, Serialize)]
pub struct GridDoc {
    /// The mode of a mode or transition grid; none for the automaton's own (`global`).
    pub mode: Option<String>,
    /// The target mode of a transition grid.
    pub to: Option<String>,
    pub kind: GridKind,
    pub shape: Vec<usize>,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    pub periodic: Vec<bool>,
    pub dtype: &'static str,
    /// SHA-256 (hex) of the raw little-endian float32 values in C order.
    pub checksum: String,
    pub bytes: usize,
    pub stored_bytes: usize,
    /// The export file name (`dry.initial.npy`, `dry-ice.refined.npy`, `global.npy`).
    pub file: String,
    pub url: String,
}

/// The download path of a grid.
pub fn grid_url(id: &str, m: &GridMeta) -> String {
    match &m.key.to {
        None if m.key.kind.of_automaton() => format!("/v1/automata/{id}/grids/{}", m.key.kind),
        None => format!("/v1/automata/{id}/modes/{}/grids/{}", m.key.mode, m.key.kind),
        Some(to) => format!("/v1/automata/{id}/transitions/{}/{to}/grids/{}", m.key.mode, m.key.kind),
    }
}

pub fn grid_doc(id: &str, m: &GridMeta) -> GridDoc {
    GridDoc {
        mode: (!m.key.kind.of_automaton()).then(|| m.key.mode.clone()),
        to: m.key.to.clone(),
        kind: m.key.kind,
        shape: m.shape.clone(),
        lo: m.bounds.lo.clone(),
        hi: m.bounds.hi.clone(),
        periodic: m.bounds.periodic.clone(),
        dtype: "<f4",
        checksum: m.checksum.clone(),
        bytes: m.raw_bytes,
        stored_bytes: m.stored_bytes,
        file: format!("{}.npy", m.key.file_stem()),
        url: grid_url(id, m),
    }
}

/// `GET /v1/automata/{id}/grids`.
#[derive(Debug, Clone, Serialize)]
pub struct GridList {
    pub automaton_id: String,
    pub grids: Vec<GridDoc>,
}
