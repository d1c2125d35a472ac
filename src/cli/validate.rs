//! `hycbf validate`: a spec read and checked as a POST would be, and a one-screen summary of it.
//!
//! Owns: reading a spec file and the summary's text. It must not store anything.

use std::path::Path;

use super::{read_file, write_stdout, CliError};
use crate::app::{read_spec, SpecRejection};
use crate::human::{human_bytes, thousands};
use crate::spec::{Automaton, GlobalCbf, SpecLimits};
use crate::synthesis::GridKind;

/// Reads and validates a spec file with the default limits, as `POST /v1/automata` does.
pub(super) fn load_spec(path: &Path) -> Result<Automaton, CliError> {
    let text = read_file(path)?;
    read_spec(&text, &SpecLimits::default()).map_err(|e| match e {
        SpecRejection::NotJson(w) => CliError::from(w),
        SpecRejection::Invalid(e) => CliError::from(e),
    })
}

/// The one-screen summary `hycbf validate` prints.
pub fn summary(aut: &Automaton) -> String {
    let d = &aut.doc;
    let shape = aut.grid.shape();
    let points = aut.grid.len() as u128;
    let per_grid = points * 4;
    let global = usize::from(aut.computes_global_cbf());
    let stored =
        (GridKind::MODE.len() * aut.modes.len() + GridKind::TRANSITION.len() * aut.transitions.len() + global) as u128;
    let mut s = String::new();
    let line = |s: &mut String, k: &str, v: String| s.push_str(&format!("  {k:<12}{v}\n"));
    s.push_str(&format!("{}: valid\n", d.name));
    line(&mut s, "id", aut.id());
    line(&mut s, "states", d.states.join(", "));
    line(&mut s, "controls", d.controls.join(", "));
    let params: Vec<String> = d.params.iter().map(|(k, v)| format!("{k} = {v}")).collect();
    line(&mut s, "params", if params.is_empty() { "none".into() } else { params.join(", ") });
    let modes: Vec<String> =
        aut.modes.iter().map(|m| format!("{}{}", m.name, if m.refine_cbf { " (cbf refined)" } else { "" })).collect();
    line(&mut s, "modes", format!("{}: {}", modes.len(), modes.join(", ")));
    let trans: Vec<String> = aut
        .transitions
        .iter()
        .map(|t| {
            let reset = if t.reset.is_some() { " (reset)" } else { "" };
            format!("{} -> {}{reset}", aut.modes[t.from].name, aut.modes[t.to].name)
        })
        .collect();
    line(
        &mut s,
        "transitions",
        if trans.is_empty() { "none".into() } else { format!("{}: {}", trans.len(), trans.join(", ")) },
    );
    let semantics = match (aut.semantics, crate::synthesis::chain::waves(aut)) {
        (crate::spec::Semantics::Paper, _) => "paper (each transition against the next local set)".to_string(),
        (_, Some(w)) => format!("chained, in {} wave{} of solves", w.len(), if w.len() == 1 { "" } else { "s" }),
        (_, None) => "chained, a cycle: rounds to the fixed point".to_string(),
    };
    line(&mut s, "semantics", semantics);
    let global_cbf = match &aut.global_cbf {
        None => "no",
        Some(GlobalCbf::Given(_)) => "yes",
        Some(GlobalCbf::Computed) => "computed (grid `global`)",
    };
    line(&mut s, "global cbf", global_cbf.into());
    let axes: Vec<String> = aut
        .grid
        .axes()
        .iter()
        .zip(&d.states)
        .map(|(a, n)| format!("{n} in [{}, {}]{}", a.lo, a.hi, if a.periodic { " periodic" } else { "" }))
        .collect();
    line(
        &mut s,
        "grid",
        format!(
            "{} = {} points, {} per grid (float32)",
            shape.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(" x "),
            thousands(points),
            human_bytes(per_grid)
        ),
    );
    line(&mut s, "axes", axes.join(", "));
    line(
        &mut s,
        "grids",
        format!(
            "{stored} stored ({} per mode, {} per transition{}): {} in all",
            GridKind::MODE.len(),
            GridKind::TRANSITION.len(),
            if global > 0 { ", the global CBF" } else { "" },
            human_bytes(per_grid * stored)
        ),
    );
    let sv = &d.solver;
    let accuracy =
        serde_json::to_value(sv.accuracy).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default();
    line(
        &mut s,
        "solver",
        format!(
            "{accuracy} accuracy, horizon {} s, tolerance {}, CFL {}{}",
            sv.horizon,
            sv.tolerance,
            sv.cfl,
            if sv.stop_on_convergence { ", stops on convergence" } else { "" }
        ),
    );
    s
}

pub(super) fn validate(path: &Path) -> Result<(), CliError> {
    let aut = load_spec(path)?;
    write_stdout(&summary(&aut))?;
    Ok(())
}
