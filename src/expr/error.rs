//! Why an expression could not be compiled, with the character position and the token at fault.
//!
//! Owns: `ExprError`, `ExprErrorKind` and the wording of their messages. It must not know about
//! JSON paths or specs: the caller adds where the expression came from.

use thiserror::Error;

use super::functions::{Builtin, FUNCTION_NAMES};
use super::Scope;

/// An expression that could not be compiled: what went wrong, where (a 0-based character offset
/// into the source) and the token found there (the bare name for `UnknownName`, so that a caller
/// can recognise, say, a control name and say so in its own words).
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{}", self.message())]
pub struct ExprError {
    pub kind: ExprErrorKind,
    pub pos: usize,
    pub token: String,
}

/// The kinds of mistakes an expression can hold.
#[derive(Debug, Clone, PartialEq)]
pub enum ExprErrorKind {
    /// Nothing but whitespace.
    Empty,
    /// A token where it cannot stand, such as `)` with no `(` or two operators in a row.
    UnexpectedToken,
    /// The input stopped where an operand or a `)` was still needed. `token` is `(` when a
    /// parenthesis or call was left open, else empty.
    UnexpectedEnd,
    /// A name that is neither a variable, a parameter nor `pi`.
    UnknownName,
    /// A name followed by `(` that is not a function of the grammar.
    UnknownFunction,
    /// A malformed or out-of-range number literal, such as `1e` or `1e400`.
    BadNumber,
    /// A function called with the wrong number of arguments; `expected` reads like "2" or
    /// "at least 2".
    WrongArity { expected: String, found: usize },
    /// The source is longer than `max` characters.
    TooLong { max: usize },
    /// Parentheses, calls and operators nest deeper than `max` levels.
    TooDeep { max: usize },
}

impl ExprError {
    pub(crate) fn new(kind: ExprErrorKind, pos: usize, token: impl Into<String>) -> Self {
        ExprError { kind, pos, token: token.into() }
    }

    /// "; did you mean `v`?" when the unknown name or function is near one of `scope`'s names
    /// (or of the grammar's functions), else nothing. The message itself stays scope-free.
    pub fn suggestion(&self, scope: &Scope) -> String {
        match self.kind {
            ExprErrorKind::UnknownName if Builtin::lookup(&self.token).is_none() => {
                let names = scope.vars.iter().copied().chain(scope.params.iter().map(|p| p.0)).chain(["pi"]);
                let names: Vec<&str> = names.collect();
                crate::suggest::did_you_mean(&self.token, &names)
            }
            ExprErrorKind::UnknownFunction => crate::suggest::did_you_mean(&self.token, &FUNCTION_NAMES),
            _ => String::new(),
        }
    }

    fn message(&self) -> String {
        let (pos, token) = (self.pos, &self.token);
        match &self.kind {
            ExprErrorKind::Empty => "the expression is empty".to_string(),
            ExprErrorKind::UnexpectedToken => format!("unexpected `{token}` at position {pos}"),
            ExprErrorKind::UnexpectedEnd if token.is_empty() => {
                format!("the expression ends too early at position {pos}")
            }
            ExprErrorKind::UnexpectedEnd => {
                format!("the expression ends at position {pos} with a `{token}` still open")
            }
            ExprErrorKind::UnknownName if Builtin::lookup(token).is_some() => format!(
                "unknown name `{token}` at position {pos} \
                 (`{token}` is a function: write `{token}(...)`)"
            ),
            ExprErrorKind::UnknownName => format!("unknown name `{token}` at position {pos}"),
            ExprErrorKind::UnknownFunction => {
                format!("unknown function `{token}` at position {pos}")
            }
            ExprErrorKind::BadNumber if token.parse::<f64>().is_ok_and(f64::is_infinite) => {
                format!("number `{token}` at position {pos} is too large for a 64-bit float")
            }
            ExprErrorKind::BadNumber => format!("malformed number `{token}` at position {pos}"),
            ExprErrorKind::WrongArity { expected, found } => {
                let noun = if expected == "1" { "argument" } else { "arguments" };
                format!("`{token}` takes {expected} {noun}, found {found} at position {pos}")
            }
            ExprErrorKind::TooLong { max } => format!("expression is longer than {max} characters"),
            ExprErrorKind::TooDeep { max } => format!("expression nests deeper than {max} levels"),
        }
    }
}
