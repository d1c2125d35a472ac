//! The shell-neutral layer between the core and its two shells, the HTTP service and the command
//! line: what both do with a spec and with a stored automaton, written once.
//!
//! Owns: reading a spec as both shells accept it (`input`), what an unknown id is instead (`ids`),
//! where a stored synthesis stands and
//! loading what it computed (`stored`: the automaton, its grids, its safety filter, its document),
//! and the JSON documents of automata, jobs and grids (`views`). It must not know about HTTP
//! (statuses, extractors, responses, caches) or the terminal (flags, exit codes, progress bars):
//! each shell turns an `AppError` into its own words.

pub mod ids;
pub mod input;
pub mod stored;
pub mod views;

use thiserror::Error;

use crate::store::{JobStatus, StoreError};

pub use input::{read_spec, SpecRejection};
pub use stored::{
    automaton_view, build_filter, checked_grids, load_filter, require_succeeded, stored_automaton, stored_grids,
    unknown_automaton,
};

/// Why what was asked of a stored automaton cannot be done.
#[derive(Debug, Error)]
pub enum AppError {
    /// No automaton has this id; `hint` says what the id is instead (`ids::automaton_hint`).
    #[error("there is no automaton {id}{hint}")]
    UnknownAutomaton { id: String, hint: String },
    /// Its synthesis has not succeeded: its job's status and error (no status: it has no job).
    #[error("automaton {id} is not ready")]
    NotReady { id: String, status: Option<JobStatus>, error: Option<String> },
    /// Its synthesis succeeded, but its grids or report are gone (it was deleted meanwhile).
    #[error("automaton {id} has no synthesis")]
    NoSynthesis { id: String },
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A failure of ours, such as a panic in work moved off the async runtime.
    #[error("{0}")]
    Internal(String),
}
