//! The JSON of the filter and simulate requests and answers (docs/contract.md), shared by the
//! HTTP service and the command line so both answer alike.
//!
//! Owns: the wire types, their conversion to and from the core's plain types, and `WireError`
//! (a code, a message and a JSON pointer path). It must not do I/O.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

pub use crate::error_code::{ErrorCode, JobErrorCode};
use crate::expr::{Expr, Scope};
use crate::filter::qp::QpStatus;
use crate::filter::{CbfChoice, FilterError, FilterOutput, Query, SafetyFilter};
use crate::simulate::{Controller, Simulation, SimulationError, Trajectory};
use crate::spec::Automaton;

/// A request error: a machine-readable code, a message for a person, and where (JSON pointer).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WireError {
    /// The code as the error body carries it: `error_code().as_str()`.
    pub code: &'static str,
    pub message: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    #[serde(skip)]
    error_code: ErrorCode,
}

impl WireError {
    pub fn new(code: ErrorCode, message: impl Into<String>, path: Option<String>) -> WireError {
        WireError { code: code.as_str(), message: message.into(), path, error_code: code }
    }

    /// The code, with the HTTP status it is answered with.
    pub fn error_code(&self) -> ErrorCode {
        self.error_code
    }
}

impl std::fmt::Display for WireError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.path {
            Some(p) => write!(f, "{} (at {p})", self.message),
            None => write!(f, "{}", self.message),
        }
    }
}

/// Parses JSON into `T`, with a JSON pointer on every error: `malformed_json` for bad syntax,
/// `invalid_request` for a wrong shape.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, WireError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = crate::spec::pointer_from_path(e.path());
        let inner = e.into_inner();
        let code = match inner.classify() {
            // Valid JSON whose number does not fit a 64-bit float: 422, as in a spec.
            _ if inner.to_string().starts_with("number out of range") => ErrorCode::NonFinite,
            serde_json::error::Category::Syntax | serde_json::error::Category::Eof => ErrorCode::MalformedJson,
            _ => ErrorCode::InvalidRequest,
        };
        WireError::new(code, crate::json_errors::describe(&inner), Some(path))
    })?;
    de.end().map_err(|e| WireError::new(ErrorCode::MalformedJson, e.to_string(), Some("/".into())))?;
    Ok(value)
}

/// Why `bytes` is not JSON at all, if it is not. Called only after a typed parse failed: a
/// typed parse may meet a wrong type before it meets the syntax error, and the user should hear
/// about the syntax first.
pub fn syntax_error(bytes: &[u8]) -> Option<WireError> {
    match serde_json::from_slice::<serde::de::IgnoredAny>(bytes) {
        Ok(_) => None,
        Err(e) => Some(WireError::new(ErrorCode::MalformedJson, e.to_string(), Some("/".into()))),
    }
}

/// Parses a request body into `T` as both shells do: `malformed_json` for text that is not JSON
/// (even where a typed parse met a wrong type first), else the typed parse's error with its path.
pub fn parse_request<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, WireError> {
    parse_json(bytes).map_err(|e| syntax_error(bytes).unwrap_or(e))
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum CbfChoiceDoc {
    #[default]
    SwitchAware,
    Local,
    Global,
}

/// `POST /v1/automata/{id}/filter`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FilterRequest {
    pub mode: String,
    pub state: Vec<f64>,
    pub u_nom: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next: Option<Vec<String>>,
    #[serde(default)]
    pub cbf: CbfChoiceDoc,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ConstraintDoc {
    pub cbf: String,
    pub h: f64,
    pub lf_h: f64,
    pub lg_h: Vec<f64>,
    pub slack: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FilterResponse {
    pub u: Vec<f64>,
    pub status: String,
    /// The largest constraint violation at `u` (0 unless infeasible).
    pub max_violation: f64,
    pub constraints: Vec<ConstraintDoc>,
}

/// `POST /v1/automata/{id}/filter/batch`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BatchRequest {
    pub queries: Vec<FilterRequest>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct BatchResponse {
    pub results: Vec<FilterResponse>,
}

/// A filter request file for the command line: one request or a batch.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum FilterFile {
    Batch(BatchRequest),
    One(FilterRequest),
}

fn status_name(s: QpStatus) -> &'static str {
    match s {
        QpStatus::Unchanged => "unchanged",
        QpStatus::Modified => "modified",
        QpStatus::Infeasible => "infeasible",
    }
}

/// "there is no mode named `Ice`: did you mean `ice`? The modes are `dry`, `ice`".
pub fn unknown_mode_message(aut: &Automaton, name: &str) -> String {
    let modes: Vec<&str> = aut.modes.iter().map(|m| m.name.as_str()).collect();
    crate::suggest::unknown(&format!("there is no mode named `{}`", clip_name(name)), name, &modes, "the modes are")
}

/// "there is no transition from `dry` to `snow`; from `dry` the automaton switches to `ice`".
fn unknown_next_message(aut: &Automaton, from: &str, to: &str) -> String {
    let said = format!("there is no transition from `{from}` to `{}`", clip_name(to));
    let targets: Vec<&str> = match aut.mode_index(from) {
        Some(q) => aut.transitions.iter().filter(|t| t.from == q).map(|t| aut.modes[t.to].name.as_str()).collect(),
        None => Vec::new(),
    };
    if targets.is_empty() {
        return format!("{said}: `{from}` has no transition, so `next` can only be left out");
    }
    crate::suggest::unknown(&said, to, &targets, &format!("from `{from}` the automaton switches to"))
}

/// A name quoted in a message, cut short if it is long (a message must not echo a megabyte).
fn clip_name(name: &str) -> String {
    if name.chars().count() > 64 {
        format!("{}...", name.chars().take(61).collect::<String>())
    } else {
        name.to_string()
    }
}

/// Maps a filter error to a wire error whose path lies under `prefix` (`""` or `/queries/3`); an
/// unknown mode's message names the modes of `aut` (and the nearest one).
pub fn filter_error(e: &FilterError, aut: &Automaton, prefix: &str) -> WireError {
    let at = |p: &str| Some(format!("{prefix}{p}"));
    match e {
        FilterError::UnknownMode(name) => {
            WireError::new(ErrorCode::UnknownMode, unknown_mode_message(aut, name), at("/mode"))
        }
        FilterError::UnknownNext { from, to } => {
            WireError::new(ErrorCode::UnknownMode, unknown_next_message(aut, from, to), at("/next"))
        }
        FilterError::Dimension { what, .. } => {
            WireError::new(ErrorCode::WrongDimension, e.to_string(), at(&format!("/{what}")))
        }
        FilterError::NonFinite { what, index } => {
            WireError::new(ErrorCode::NonFinite, e.to_string(), at(&format!("/{what}/{index}")))
        }
        FilterError::TooLarge { what, index } => {
            WireError::new(ErrorCode::InvalidRequest, e.to_string(), at(&format!("/{what}/{index}")))
        }
        FilterError::Unrepresentable { .. } => WireError::new(ErrorCode::NonFinite, e.to_string(), at("/state")),
        FilterError::OutsideGrid(_) => WireError::new(ErrorCode::OutsideGrid, e.to_string(), at("/state")),
        FilterError::NoGlobalCbf => WireError::new(ErrorCode::NoGlobalCbf, e.to_string(), at("/cbf")),
        FilterError::TooManyConstraints(_) => WireError::new(ErrorCode::TooManyConstraints, e.to_string(), at("/next")),
        FilterError::Solver(_) => WireError::new(ErrorCode::SolverFailed, e.to_string(), None),
    }
}

/// Answers one filter request.
pub fn filter_one(
    filter: &SafetyFilter,
    req: &FilterRequest,
    out: &mut FilterOutput,
    prefix: &str,
) -> Result<FilterResponse, WireError> {
    let aut = filter.automaton();
    let (mode, next) = filter.resolve(&req.mode, req.next.as_deref()).map_err(|e| filter_error(&e, aut, prefix))?;
    // The grid's box is the automaton's domain (docs/contract.md): a state outside it is refused
    // whichever CBF the query picks, analytic ones included. States of the wrong length or with
    // non-finite components get the filter's own errors below.
    let grid = &filter.automaton().grid;
    if req.state.len() == grid.ndim() && req.state.iter().all(|v| v.is_finite()) {
        if let Some(i) = outside_axis(filter, &req.state) {
            let a = grid.axis(i);
            let name = &filter.automaton().states[i];
            return Err(WireError::new(
                ErrorCode::OutsideGrid,
                format!("state {name} = {} lies outside the grid's range [{}, {}]", req.state[i], a.lo, a.hi),
                Some(format!("{prefix}/state/{i}")),
            ));
        }
    }
    let choice = match req.cbf {
        CbfChoiceDoc::SwitchAware => CbfChoice::SwitchAware,
        CbfChoiceDoc::Local => CbfChoice::Local,
        CbfChoiceDoc::Global => CbfChoice::Global,
    };
    let query = Query { mode, state: &req.state, u_nom: &req.u_nom, next: next.as_deref(), choice };
    filter.filter(&query, out).map_err(|e| match e {
        FilterError::OutsideGrid(ref msg) => {
            // Name the offending component when we can.
            let axis = outside_axis(filter, &req.state);
            WireError::new(
                ErrorCode::OutsideGrid,
                msg.clone(),
                Some(match axis {
                    Some(i) => format!("{prefix}/state/{i}"),
                    None => format!("{prefix}/state"),
                }),
            )
        }
        other => filter_error(&other, aut, prefix),
    })?;
    let m = filter.automaton().controls.len();
    Ok(FilterResponse {
        u: out.u.clone(),
        status: status_name(out.status).into(),
        max_violation: out.max_violation,
        constraints: out
            .constraints
            .iter()
            .map(|c| ConstraintDoc {
                cbf: filter.barrier_name(c.barrier).to_string(),
                h: c.h,
                lf_h: c.lf_h,
                lg_h: c.lg_h[..m].to_vec(),
                slack: c.slack,
            })
            .collect(),
    })
}

fn outside_axis(filter: &SafetyFilter, state: &[f64]) -> Option<usize> {
    let grid = &filter.automaton().grid;
    grid.axes().iter().zip(state).position(|(a, &v)| !a.periodic && (v < a.lo || v > a.hi))
}

/// Answers a batch, in order; the first bad query fails the batch with its path.
pub fn filter_batch(filter: &SafetyFilter, batch: &BatchRequest, limit: usize) -> Result<BatchResponse, WireError> {
    if batch.queries.len() > limit {
        return Err(WireError::new(
            ErrorCode::BatchTooLarge,
            format!(
                "a batch may hold at most {limit} queries, this one has {}: split it into batches of at most {limit} \
                 (answers come back in order, so results concatenate), or start the server with a larger --max-batch",
                batch.queries.len()
            ),
            Some("/queries".into()),
        ));
    }
    let mut out = FilterOutput::with_controls(filter.automaton().controls.len());
    let results = batch
        .queries
        .iter()
        .enumerate()
        .map(|(i, q)| filter_one(filter, q, &mut out, &format!("/queries/{i}")))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(BatchResponse { results })
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ControllerDoc {
    SwitchAware,
    SwitchUnaware,
    Global,
    /// No filter: the nominal control clipped to the mode's bounds (`Controller::Unfiltered`).
    None,
}

/// `POST /v1/automata/{id}/simulate`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SimulateRequest {
    pub mode: String,
    pub state: Vec<f64>,
    pub controller: ControllerDoc,
    pub nominal: Vec<String>,
    pub dt: f64,
    pub t_end: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop: Option<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrajectoryDoc {
    pub t: Vec<f64>,
    pub x: Vec<Vec<f64>>,
    pub u: Vec<Vec<f64>>,
    pub u_nom: Vec<Vec<f64>>,
    pub mode: Vec<String>,
    /// The smallest enforced CBF value at each sample.
    pub h: Vec<f64>,
    /// The CBF that value belongs to (the active constraint), e.g. `refined:dry-ice`.
    #[serde(default)]
    pub active_cbf: Vec<Option<String>>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SwitchDoc {
    pub t: f64,
    pub from: String,
    pub to: String,
    pub state: Vec<f64>,
    /// The state after the reset (`state` where the transition has none).
    #[serde(default)]
    pub state_after: Vec<f64>,
    pub in_safe_switching_set: bool,
    pub h_next: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MetricsDoc {
    pub min_constraint: Option<f64>,
    pub min_cbf: f64,
    pub violated: bool,
    pub t_final: f64,
    pub stopped: bool,
    pub ended_by: Option<String>,
    pub infeasible_steps: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SimulateResponse {
    pub controller: ControllerDoc,
    pub trajectory: TrajectoryDoc,
    pub switches: Vec<SwitchDoc>,
    pub metrics: MetricsDoc,
}

/// Compiles a simulate request against the filter's automaton.
pub fn compile_simulation(filter: &SafetyFilter, req: &SimulateRequest) -> Result<Simulation, WireError> {
    let aut = filter.automaton();
    let mode = aut.mode_index(&req.mode).ok_or_else(|| {
        WireError::new(ErrorCode::UnknownMode, unknown_mode_message(aut, &req.mode), Some("/mode".into()))
    })?;
    let vars: Vec<&str> = aut.states.iter().map(String::as_str).collect();
    let params: Vec<(&str, f64)> = aut.params.iter().map(|(k, v)| (k.as_str(), *v)).collect();
    let scope = Scope { vars: &vars, params: &params };
    let limits = crate::expr::Limits::default();
    let compile = |src: &str, path: String| {
        Expr::compile(src, &scope, &limits).map_err(|e| {
            let near = e.suggestion(&scope);
            WireError::new(ErrorCode::InvalidExpression, format!("in `{src}`: {e}{near}"), Some(path))
        })
    };
    let nominal = req
        .nominal
        .iter()
        .enumerate()
        .map(|(j, s)| compile(s, format!("/nominal/{j}")))
        .collect::<Result<Vec<_>, _>>()?;
    let stop = req.stop.as_deref().map(|s| compile(s, "/stop".into())).transpose()?;
    Ok(Simulation {
        mode,
        state: req.state.clone(),
        controller: match req.controller {
            ControllerDoc::SwitchAware => Controller::SwitchAware,
            ControllerDoc::SwitchUnaware => Controller::SwitchUnaware,
            ControllerDoc::Global => Controller::Global,
            ControllerDoc::None => Controller::Unfiltered,
        },
        nominal,
        dt: req.dt,
        t_end: req.t_end,
        stop,
    })
}

/// Runs a simulate request.
pub fn simulate(filter: &SafetyFilter, req: &SimulateRequest) -> Result<SimulateResponse, WireError> {
    let sim = compile_simulation(filter, req)?;
    if let Some(i) = outside_axis(filter, &req.state) {
        return Err(WireError::new(
            ErrorCode::OutsideGrid,
            format!("the initial state's component {i} lies outside the grid"),
            Some(format!("/state/{i}")),
        ));
    }
    let traj = crate::simulate::simulate(filter, &sim).map_err(|e| match e {
        SimulationError::BadStep(_) => WireError::new(ErrorCode::InvalidRequest, e.to_string(), Some("/dt".into())),
        SimulationError::BadEnd(_) | SimulationError::TooManySteps(_) => {
            WireError::new(ErrorCode::InvalidRequest, e.to_string(), Some("/t_end".into()))
        }
        SimulationError::NominalLength { .. } => {
            WireError::new(ErrorCode::WrongDimension, e.to_string(), Some("/nominal".into()))
        }
        SimulationError::Filter(FilterError::NoGlobalCbf) => {
            WireError::new(ErrorCode::NoGlobalCbf, "this automaton has no global_cbf", Some("/controller".into()))
        }
        SimulationError::Filter(f) => filter_error(&f, filter.automaton(), ""),
    })?;
    Ok(trajectory_doc(filter, req.controller, &traj))
}

pub fn trajectory_doc(filter: &SafetyFilter, controller: ControllerDoc, t: &Trajectory) -> SimulateResponse {
    let aut = filter.automaton();
    let name = |q: usize| aut.modes[q].name.clone();
    SimulateResponse {
        controller,
        trajectory: TrajectoryDoc {
            t: t.t.clone(),
            x: t.x.clone(),
            u: t.u.clone(),
            u_nom: t.u_nom.clone(),
            mode: t.mode.iter().map(|&q| name(q)).collect(),
            h: t.h.clone(),
            active_cbf: t.active.iter().map(|a| a.map(|b| filter.barrier_name(b).to_string())).collect(),
        },
        switches: t
            .switches
            .iter()
            .map(|s| SwitchDoc {
                t: s.t,
                from: name(s.from),
                to: name(s.to),
                state: s.state.clone(),
                state_after: s.state_after.clone(),
                in_safe_switching_set: s.in_safe_switching_set,
                h_next: s.h_next,
            })
            .collect(),
        metrics: MetricsDoc {
            min_constraint: t.metrics.min_constraint,
            min_cbf: t.metrics.min_cbf,
            violated: t.metrics.violated,
            t_final: t.metrics.t_final,
            stopped: t.metrics.stopped,
            ended_by: t.metrics.ended_by.clone(),
            infeasible_steps: t.metrics.infeasible_steps,
        },
    }
}
