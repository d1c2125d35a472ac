//! The modes of a spec checked and compiled: the control-affine dynamics `f` and `g`, the
//! constant control bounds, the local CBF with its `alpha`, and the optional constraint that
//! `refine_cbf` refines against.
//!
//! Owns: the checks of one mode, in order (dimensions of `f` and `g`, their expressions, the
//! bounds, the CBF, `alpha`, the constraint). It must not look at other modes or transitions.

use super::automaton::Mode;
use super::compile::Compiler;
use super::doc::{ModeDoc, NumberOrExpr, SpecDoc};
use super::error::{SpecError, SpecErrorKind as K};
use crate::expr::Expr;

/// Every mode of `doc`, compiled with `compiler` (states and params in scope); control bounds
/// with `constants` (params only).
pub(super) fn compile_modes(doc: &SpecDoc, compiler: &Compiler, constants: &Compiler) -> Result<Vec<Mode>, SpecError> {
    doc.modes.iter().enumerate().map(|(qi, md)| compile_mode(doc, qi, md, compiler, constants)).collect()
}

fn compile_mode(
    doc: &SpecDoc,
    qi: usize,
    md: &ModeDoc,
    compiler: &Compiler,
    constants: &Compiler,
) -> Result<Mode, SpecError> {
    let base = format!("/modes/{qi}");
    let (f, g) = dynamics(doc, &base, md, compiler)?;
    let u_min = control_bounds(doc, &base, md, &md.u_min, "u_min", constants)?;
    let u_max = control_bounds(doc, &base, md, &md.u_max, "u_max", constants)?;
    for j in 0..doc.controls.len() {
        if u_min[j] > u_max[j] {
            return Err(SpecError::new(
                K::InvertedBounds,
                format!("{base}/u_min/{j}"),
                format!(
                    "mode `{}`: u_min of control `{}` ({}) is above u_max ({})",
                    md.name, doc.controls[j], u_min[j], u_max[j]
                ),
            ));
        }
    }
    let cbf = compiler.compile(&md.cbf, &format!("{base}/cbf"), "cbf")?;
    if !md.alpha.is_finite() || md.alpha < 0.0 {
        return Err(SpecError::new(
            K::BadAlpha,
            format!("{base}/alpha"),
            format!("alpha must be a finite number >= 0, got {}", md.alpha),
        ));
    }
    let constraint =
        md.constraint.as_ref().map(|c| compiler.compile(c, &format!("{base}/constraint"), "constraint")).transpose()?;
    if md.refine_cbf && constraint.is_none() {
        return Err(SpecError::new(
            K::MissingConstraint,
            format!("{base}/refine_cbf"),
            format!("mode `{}` sets refine_cbf but has no `constraint` to refine against", md.name),
        ));
    }
    Ok(Mode { name: md.name.clone(), f, g, u_min, u_max, cbf, alpha: md.alpha, constraint, refine_cbf: md.refine_cbf })
}

/// The flow `f` (one entry per state) and the input matrix `g` (one row per state, one column per
/// control), compiled; a control inside them is an error of its own (`compile` names it).
fn dynamics(
    doc: &SpecDoc,
    base: &str,
    md: &ModeDoc,
    compiler: &Compiler,
) -> Result<(Vec<Expr>, Vec<Vec<Expr>>), SpecError> {
    let n = doc.states.len();
    let m = doc.controls.len();
    if md.f.len() != n {
        return Err(SpecError::new(
            K::Dimension,
            format!("{base}/f"),
            format!("mode `{}`: f needs {n} entries (one per state), got {}", md.name, md.f.len()),
        ));
    }
    if md.g.len() != n {
        return Err(SpecError::new(
            K::Dimension,
            format!("{base}/g"),
            format!("mode `{}`: g needs {n} rows (one per state), got {}", md.name, md.g.len()),
        ));
    }
    let f =
        md.f.iter()
            .enumerate()
            .map(|(i, e)| compiler.compile(e, &format!("{base}/f/{i}"), "f"))
            .collect::<Result<Vec<_>, _>>()?;
    let mut g = Vec::with_capacity(n);
    for (i, row) in md.g.iter().enumerate() {
        if row.len() != m {
            return Err(SpecError::new(
                K::Dimension,
                format!("{base}/g/{i}"),
                format!("mode `{}`: row {i} of g needs {m} entries (one per control), got {}", md.name, row.len()),
            ));
        }
        g.push(
            row.iter()
                .enumerate()
                .map(|(j, e)| compiler.compile(e, &format!("{base}/g/{i}/{j}"), "g"))
                .collect::<Result<Vec<_>, _>>()?,
        );
    }
    Ok((f, g))
}

/// One side of the control box (`key` is `u_min` or `u_max`): one finite number per control, each
/// a number or a constant expression of the params.
fn control_bounds(
    doc: &SpecDoc,
    base: &str,
    md: &ModeDoc,
    list: &[NumberOrExpr],
    key: &str,
    constants: &Compiler,
) -> Result<Vec<f64>, SpecError> {
    let m = doc.controls.len();
    if list.len() != m {
        return Err(SpecError::new(
            K::Dimension,
            format!("{base}/{key}"),
            format!("mode `{}`: {key} needs {m} entries (one per control), got {}", md.name, list.len()),
        ));
    }
    list.iter()
        .enumerate()
        .map(|(j, b)| {
            let path = format!("{base}/{key}/{j}");
            let v = match b {
                NumberOrExpr::Number(x) => *x,
                NumberOrExpr::Expr(src) => constant_bound(src, &path, constants)?,
            };
            if !v.is_finite() {
                return Err(SpecError::new(K::NonFinite, path, format!("{key} is not a finite number ({v})")));
            }
            Ok(v)
        })
        .collect()
}

/// The value of a bound written as an expression, which may name params but no state.
fn constant_bound(src: &str, path: &str, constants: &Compiler) -> Result<f64, SpecError> {
    let e = constants.compile(src, path, "a control bound").map_err(|e| {
        if e.kind == K::UnknownName {
            SpecError::new(
                K::NonConstantBound,
                e.path.clone(),
                format!("control bounds must be constant: {}", e.message),
            )
        } else {
            e
        }
    })?;
    e.constant_value().ok_or_else(|| SpecError::new(K::NonConstantBound, path, "control bounds must be constant"))
}
