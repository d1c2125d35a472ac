//! The automaton spec: the JSON wire format of docs/contract.md and its validation.
//!
//! Owns: the serde types that accept exactly the documented JSON (`SpecDoc`), the typed
//! `SpecError` (kind, JSON pointer path, message), the canonical form and content id of a spec,
//! and `Automaton`, the validated and compiled automaton that nothing downstream re-checks.
//! It must not compute anything on the grid beyond building the lattice.
//!
//! The files: `doc` (the wire document and its parse), `error` (errors and limits), `canonical`
//! (canonical JSON and the content id), `automaton` (the compiled types), `compile` (expressions
//! in a spec's scope), and `validate` with `modes` and `transitions` (the checks, by what they
//! check).

mod automaton;
mod canonical;
mod compile;
mod doc;
mod error;
mod modes;
mod transitions;
mod validate;

pub use automaton::{Automaton, GlobalCbf, Mode, Semantics, Transition};
pub use doc::{
    AccuracyDoc, GlobalCbfDoc, GridDoc, ModeDoc, NumberOrExpr, SemanticsDoc, SolverDoc, SpecDoc, TransitionDoc,
};
pub use error::{SpecError, SpecErrorKind, SpecLimits};

pub(crate) use doc::pointer_from_path;
