//! The transitions of a spec checked and compiled: both ends name distinct modes, each pair is
//! given once, the guard is a SET (an expression, `all`, `any`, `not` or `box`) over the states,
//! and a reset, where there is one, is one expression of the states per state, finite at every
//! node of the grid.
//!
//! Owns: the transition checks, the parse of SETs into `ImplicitSet`s and the resets' check on
//! the grid, with a JSON path on every error. It must not evaluate a set on the grid: `sets` does.

use std::collections::HashSet;

use serde_json::Value;

use super::automaton::{Mode, Transition};
use super::compile::Compiler;
use super::doc::SpecDoc;
use super::error::{escape_pointer, SpecError, SpecErrorKind};
use crate::expr::Expr;
use crate::grid::{Grid, MAX_AXES};
use crate::sets::ImplicitSet;

/// Every transition of `doc` between the compiled `modes`, guards nested at most `max_set_depth`
/// levels.
pub(super) fn compile_transitions(
    doc: &SpecDoc,
    modes: &[Mode],
    compiler: &Compiler,
    max_set_depth: usize,
) -> Result<Vec<Transition>, SpecError> {
    use SpecErrorKind as K;
    let n = doc.states.len();
    let mut transitions = Vec::with_capacity(doc.transitions.len());
    let mut pairs: HashSet<(usize, usize)> = HashSet::new();
    for (ti, td) in doc.transitions.iter().enumerate() {
        let base = format!("/transitions/{ti}");
        let find = |name: &str, key: &str| {
            modes.iter().position(|q| q.name == name).ok_or_else(|| {
                let names: Vec<&str> = modes.iter().map(|q| q.name.as_str()).collect();
                let said = format!("there is no mode named `{name}`");
                SpecError::new(
                    K::UnknownMode,
                    format!("{base}/{key}"),
                    crate::suggest::unknown(&said, name, &names, "the modes are"),
                )
            })
        };
        let from = find(&td.from, "from")?;
        let to = find(&td.to, "to")?;
        if from == to {
            return Err(SpecError::new(
                K::SelfTransition,
                format!("{base}/to"),
                format!("a transition must join two distinct modes, this one goes from `{}` to itself", td.from),
            ));
        }
        if !pairs.insert((from, to)) {
            return Err(SpecError::new(
                K::DuplicateName,
                base.clone(),
                format!("the transition `{}` -> `{}` is given twice; join the guards with `any`", td.from, td.to),
            ));
        }
        let guard = parse_set(&td.guard, &format!("{base}/guard"), compiler, n, 1, max_set_depth)?;
        let reset = td.reset.as_ref().map(|r| compile_reset(r, &format!("{base}/reset"), compiler, n)).transpose()?;
        transitions.push(Transition { from, to, guard, reset });
    }
    Ok(transitions)
}

/// A reset: `n` expressions of the states and params (a control has no value at a switch).
fn compile_reset(exprs: &[String], path: &str, compiler: &Compiler, n: usize) -> Result<Vec<Expr>, SpecError> {
    if exprs.len() != n {
        return Err(SpecError::new(
            SpecErrorKind::Dimension,
            path,
            format!("a reset needs {n} expressions (the state after the switch, one per state), got {}", exprs.len()),
        ));
    }
    let states_only = Compiler { scope: compiler.scope, limits: compiler.limits, controls: &[] };
    exprs.iter().enumerate().map(|(i, e)| states_only.compile(e, &format!("{path}/{i}"), "a reset")).collect()
}

/// Every reset is finite at every node of `grid`: the synthesis reads the next mode's sets at
/// `R(x)` on the whole grid.
pub(super) fn check_resets_on_grid(transitions: &[Transition], grid: &Grid) -> Result<(), SpecError> {
    use rayon::prelude::*;
    let n = grid.ndim();
    for (k, t) in transitions.iter().enumerate() {
        let Some(reset) = &t.reset else { continue };
        for (i, e) in reset.iter().enumerate() {
            let bad = (0..grid.len()).into_par_iter().find_first(|&node| {
                let mut x = [0f64; MAX_AXES];
                grid.point(node, &mut x[..n]);
                !e.eval(&x[..n]).is_finite()
            });
            if let Some(node) = bad {
                let mut x = vec![0f64; n];
                grid.point(node, &mut x);
                return Err(SpecError::new(
                    SpecErrorKind::NonFinite,
                    format!("/transitions/{k}/reset/{i}"),
                    format!(
                        "the reset `{}` is not finite at the grid node {x:?} (it gives {})",
                        e.source(),
                        e.eval(&x)
                    ),
                ));
            }
        }
    }
    Ok(())
}

fn parse_set(
    v: &Value,
    path: &str,
    compiler: &Compiler,
    n: usize,
    depth: usize,
    max_depth: usize,
) -> Result<ImplicitSet, SpecError> {
    use SpecErrorKind as K;
    if depth > max_depth {
        return Err(SpecError::new(K::BadSet, path, format!("the set nests deeper than {max_depth} levels")));
    }
    let shapes = "a SET is an expression string, {\"all\": [..]}, {\"any\": [..]}, {\"not\": SET} or {\"box\": {\"lo\": [..], \"hi\": [..]}}";
    match v {
        Value::String(s) => Ok(ImplicitSet::Expr(compiler.compile(s, path, "a set")?)),
        Value::Object(map) if map.len() == 1 => {
            let (key, inner) = map.iter().next().expect("one entry");
            let sub = format!("{path}/{}", escape_pointer(key));
            match key.as_str() {
                "all" | "any" => {
                    let items = inner.as_array().ok_or_else(|| {
                        SpecError::new(K::BadSet, sub.clone(), format!("`{key}` takes a list of sets"))
                    })?;
                    if items.is_empty() {
                        return Err(SpecError::new(K::BadSet, sub, format!("`{key}` needs at least one set")));
                    }
                    let sets = items
                        .iter()
                        .enumerate()
                        .map(|(i, s)| parse_set(s, &format!("{sub}/{i}"), compiler, n, depth + 1, max_depth))
                        .collect::<Result<Vec<_>, _>>()?;
                    Ok(if key == "all" { ImplicitSet::All(sets) } else { ImplicitSet::Any(sets) })
                }
                "not" => Ok(ImplicitSet::Not(Box::new(parse_set(inner, &sub, compiler, n, depth + 1, max_depth)?))),
                "box" => {
                    let obj = inner.as_object().ok_or_else(|| {
                        SpecError::new(K::BadSet, sub.clone(), "`box` takes {\"lo\": [..], \"hi\": [..]}")
                    })?;
                    if let Some(k) = obj.keys().find(|k| *k != "lo" && *k != "hi") {
                        return Err(SpecError::new(
                            K::UnknownField,
                            format!("{sub}/{}", escape_pointer(k)),
                            format!("unknown field `{k}` in a box, expected `lo` and `hi`"),
                        ));
                    }
                    let side = |k: &str| -> Result<Vec<Option<f64>>, SpecError> {
                        let p = format!("{sub}/{k}");
                        let list = obj.get(k).and_then(Value::as_array).ok_or_else(|| {
                            SpecError::new(
                                K::BadSet,
                                p.clone(),
                                format!("a box needs `{k}`, a list of {n} numbers or nulls"),
                            )
                        })?;
                        if list.len() != n {
                            return Err(SpecError::new(
                                K::Dimension,
                                p,
                                format!("a box's `{k}` needs {n} entries (one per state), got {}", list.len()),
                            ));
                        }
                        list.iter()
                            .enumerate()
                            .map(|(i, x)| match x {
                                Value::Null => Ok(None),
                                Value::Number(num) => match num.as_f64() {
                                    Some(f) if f.is_finite() => Ok(Some(f)),
                                    _ => Err(SpecError::new(K::NonFinite, format!("{p}/{i}"), "not a finite number")),
                                },
                                _ => Err(SpecError::new(K::WrongType, format!("{p}/{i}"), "expected a number or null")),
                            })
                            .collect()
                    };
                    let lo = side("lo")?;
                    let hi = side("hi")?;
                    for i in 0..n {
                        if let (Some(l), Some(h)) = (lo[i], hi[i]) {
                            if l > h {
                                return Err(SpecError::new(
                                    K::BadSet,
                                    format!("{sub}/lo/{i}"),
                                    format!("a box needs lo <= hi, got lo = {l}, hi = {h}"),
                                ));
                            }
                        }
                    }
                    Ok(ImplicitSet::Box { lo, hi })
                }
                other => Err(SpecError::new(K::BadSet, sub, format!("unknown set operator `{other}`: {shapes}"))),
            }
        }
        _ => Err(SpecError::new(K::BadSet, path, shapes)),
    }
}
