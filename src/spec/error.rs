//! What is wrong with a spec, and how much a spec may ask for.
//!
//! Owns: `SpecErrorKind`, `SpecError` (kind, JSON pointer path, message), the escaping of keys
//! into JSON pointers, and `SpecLimits`. It must not decide what is wrong: `validate` does.

use serde::Serialize;
use thiserror::Error;

use crate::expr::Limits as ExprLimits;

/// What is wrong with a spec.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SpecErrorKind {
    /// Not JSON at all, or JSON cut short.
    MalformedJson,
    /// A value of the wrong JSON type, a missing field, or a number out of range.
    WrongType,
    /// A field the format does not have.
    UnknownField,
    /// An expression that does not parse.
    Expression,
    /// A name that is neither a state nor a param.
    UnknownName,
    /// A control used inside `f` or `g` (the flow must be control-affine).
    ControlInDynamics,
    /// A list of the wrong length.
    Dimension,
    /// A name used twice.
    DuplicateName,
    /// A name that is not an identifier.
    InvalidName,
    /// A transition naming a mode that does not exist.
    UnknownMode,
    /// A transition from a mode to itself.
    SelfTransition,
    /// A control bound that depends on the state.
    NonConstantBound,
    /// `u_min > u_max`.
    InvertedBounds,
    /// A number that is NaN or infinite.
    NonFinite,
    /// A grid axis with too few points or an empty range.
    BadGrid,
    /// A grid with more points than the configured limit.
    GridTooLarge,
    /// A periodic axis that is not a state.
    UnknownPeriodicAxis,
    /// A negative `alpha`.
    BadAlpha,
    /// `refine_cbf` without a `constraint`.
    MissingConstraint,
    /// A SET that is not one of the documented shapes.
    BadSet,
    /// Solver settings out of range.
    BadSolver,
    /// A spec with no modes or no states.
    Empty,
}

/// A spec error: what is wrong (`kind`), where (`path`, a JSON pointer such as `/modes/1/g/0/0`)
/// and a message for the person who wrote the spec.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{message} (at {path})")]
pub struct SpecError {
    pub kind: SpecErrorKind,
    pub path: String,
    pub message: String,
}

impl SpecError {
    pub(super) fn new(kind: SpecErrorKind, path: impl Into<String>, message: impl Into<String>) -> SpecError {
        let path = path.into();
        SpecError { kind, path: if path.is_empty() { "/".into() } else { path }, message: message.into() }
    }
}

/// Escapes a key for a JSON pointer (RFC 6901).
pub(super) fn escape_pointer(key: &str) -> String {
    key.replace('~', "~0").replace('/', "~1")
}

/// Limits on what a spec may ask for.
#[derive(Debug, Clone, Copy)]
pub struct SpecLimits {
    /// Points per grid.
    pub max_grid_points: u64,
    /// Points over all the grids a synthesis stores (2 per mode, 4 per transition, plus one per mode).
    pub max_total_points: u64,
    pub expr: ExprLimits,
    pub max_modes: usize,
    pub max_transitions: usize,
    pub max_set_depth: usize,
    /// Most characters in the automaton's `name` (free text).
    pub max_name_chars: usize,
}

impl SpecLimits {
    /// No bound but the grid's own (`grid::MAX_AXES` axes, sizes that fit in memory arithmetic): for
    /// specs admitted already, such as a stored spec a job runs.
    pub fn unbounded() -> SpecLimits {
        SpecLimits {
            max_grid_points: u64::MAX,
            max_total_points: u64::MAX,
            expr: ExprLimits { max_len: usize::MAX, max_depth: usize::MAX },
            max_modes: usize::MAX,
            max_transitions: usize::MAX,
            max_set_depth: usize::MAX,
            max_name_chars: usize::MAX,
        }
    }
}

impl Default for SpecLimits {
    fn default() -> Self {
        SpecLimits {
            max_grid_points: 20_000_000,
            max_total_points: 400_000_000,
            expr: ExprLimits::default(),
            max_modes: 32,
            max_transitions: 128,
            max_set_depth: 32,
            max_name_chars: 256,
        }
    }
}
