//! The expressions of one spec compiled in its scope (its states and params), with expression
//! errors turned into spec errors that carry the JSON path and say what to do; and the rule for
//! names.
//!
//! Owns: `Compiler` and `check_identifier`. It must not know where in a spec an expression
//! stands: callers pass the path.

use super::error::{SpecError, SpecErrorKind};
use crate::expr::{Expr, ExprError, ExprErrorKind, Limits as ExprLimits, Scope};

/// Compiles expressions of one spec, turning expression errors into spec errors with paths.
pub(super) struct Compiler<'a> {
    pub(super) scope: Scope<'a>,
    pub(super) limits: &'a ExprLimits,
    pub(super) controls: &'a [String],
}

impl Compiler<'_> {
    pub(super) fn compile(&self, src: &str, path: &str, what: &str) -> Result<Expr, SpecError> {
        Expr::compile(src, &self.scope, self.limits).map_err(|e| self.explain(e, src, path, what))
    }

    fn explain(&self, e: ExprError, src: &str, path: &str, what: &str) -> SpecError {
        use SpecErrorKind as K;
        let kind = match e.kind {
            ExprErrorKind::UnknownName if self.controls.contains(&e.token) => {
                return SpecError::new(
                    K::ControlInDynamics,
                    path,
                    format!(
                        "the control `{}` appears in {what} at position {} of `{}`; the flow must be control-affine, so controls belong only in g's columns",
                        e.token, e.pos, clip(src)
                    ),
                );
            }
            ExprErrorKind::UnknownName => K::UnknownName,
            _ => K::Expression,
        };
        let near = e.suggestion(&self.scope);
        let hint = if kind == K::UnknownName {
            let what = if self.scope.vars.is_empty() {
                "only params may appear here"
            } else {
                "it is neither a state nor a param"
            };
            format!(" ({what}{near})")
        } else {
            near
        };
        SpecError::new(kind, path, format!("in {what} `{}`: {e}{hint}", clip(src)))
    }
}

fn clip(s: &str) -> String {
    if s.chars().count() > 80 {
        format!("{}...", s.chars().take(77).collect::<String>())
    } else {
        s.to_string()
    }
}

pub(super) fn check_identifier(name: &str, path: &str) -> Result<(), SpecError> {
    let mut chars = name.chars();
    let ok = matches!(chars.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
        && name.len() <= 64;
    if ok {
        Ok(())
    } else {
        Err(SpecError::new(
            SpecErrorKind::InvalidName,
            path,
            format!(
                "`{}` is not a valid name: use letters, digits and _, not starting with a digit, at most 64 characters",
                clip(name)
            ),
        ))
    }
}
