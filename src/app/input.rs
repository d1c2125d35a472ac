//! Reading what a user hands in as both shells do: a spec is checked for JSON syntax before its
//! other errors are reported, so text that is not JSON at all is always `malformed_json`.
//!
//! Owns: `read_spec` and `SpecRejection`. It must not answer: the HTTP layer turns a rejection
//! into a 400 or 422, the command line into exit code 2.

use crate::spec::{Automaton, SpecDoc, SpecError, SpecLimits};
use crate::wire::{syntax_error, WireError};

/// Why a spec was refused.
#[derive(Debug)]
pub enum SpecRejection {
    /// The text is not JSON at all (`malformed_json` at `/`).
    NotJson(WireError),
    /// JSON that is not a valid spec.
    Invalid(SpecError),
}

/// Parses and validates a spec within `limits` (CPU work for a large spec: expressions are
/// compiled and the lattice built).
pub fn read_spec(bytes: &[u8], limits: &SpecLimits) -> Result<Automaton, SpecRejection> {
    let doc = SpecDoc::from_json(bytes).map_err(|e| match syntax_error(bytes) {
        Some(w) => SpecRejection::NotJson(w),
        None => SpecRejection::Invalid(e),
    })?;
    Automaton::validate(doc, limits).map_err(SpecRejection::Invalid)
}
