//! `Automaton::validate`: a parsed spec checked and compiled, part by part, in a fixed order (so
//! that a spec with several faults always gets the same first error): sizes, names and
//! identifiers, params, mode names, the modes (`modes`), the transitions, their guards and resets
//! (`transitions`), the global CBF, the grid, the resets on the grid, the solver settings and the
//! units.
//!
//! Owns: the checks of the spec as a whole and of its grid, solver and units, and the order of
//! all checks. It must not compute anything on the grid beyond building the lattice and asking
//! `transitions` whether every reset is finite on it.

use std::collections::HashSet;

use super::automaton::{Automaton, GlobalCbf, Mode, Semantics, Transition};
use super::compile::{check_identifier, Compiler};
use super::doc::{AccuracyDoc, GlobalCbfDoc, SemanticsDoc, SolverDoc, SpecDoc};
use super::error::{escape_pointer, SpecError, SpecErrorKind as K, SpecLimits};
use super::modes::compile_modes;
use super::transitions::{check_resets_on_grid, compile_transitions};
use crate::expr::Scope;
use crate::grid::{Axis, Grid, GridError, MAX_AXES};
use crate::human::human_bytes;
use crate::levelset::{Accuracy, SolverConfig};

impl Automaton {
    /// Validates a parsed spec into an automaton.
    pub fn validate(doc: SpecDoc, limits: &SpecLimits) -> Result<Automaton, SpecError> {
        check_sizes(&doc, limits)?;
        let mut names = check_state_and_control_names(&doc)?;
        check_params(&doc, &mut names)?;
        check_mode_names(&doc)?;

        let vars: Vec<&str> = doc.states.iter().map(String::as_str).collect();
        let params: Vec<(&str, f64)> = doc.params.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        let compiler =
            Compiler { scope: Scope { vars: &vars, params: &params }, limits: &limits.expr, controls: &doc.controls };
        let constants =
            Compiler { scope: Scope { vars: &[], params: &params }, limits: &limits.expr, controls: &doc.controls };

        let modes = compile_modes(&doc, &compiler, &constants)?;
        let transitions = compile_transitions(&doc, &modes, &compiler, limits.max_set_depth)?;
        let global_cbf = compile_global_cbf(&doc, &modes, &compiler)?;
        let grid = build_grid(&doc, limits)?;
        check_resets_on_grid(&transitions, &grid)?;
        let computed_global = matches!(global_cbf, Some(GlobalCbf::Computed));
        check_total_points(&modes, &transitions, computed_global, &grid, limits)?;
        let solver = solver_config(&doc.solver)?;
        check_units(&doc)?;

        Ok(Automaton {
            name: doc.name.clone(),
            states: doc.states.clone(),
            controls: doc.controls.clone(),
            params: doc.params.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            modes,
            transitions,
            global_cbf,
            semantics: match doc.semantics {
                SemanticsDoc::Chained => Semantics::Chained,
                SemanticsDoc::Paper => Semantics::Paper,
            },
            grid,
            solver,
            units: doc.units.clone(),
            doc,
        })
    }
}

/// The name's length and the numbers of states, controls, modes and transitions, against the
/// limits.
fn check_sizes(doc: &SpecDoc, limits: &SpecLimits) -> Result<(), SpecError> {
    // The automaton's name is free text (any Unicode), shown in listings: keep it short.
    let name_chars = doc.name.chars().count();
    if name_chars > limits.max_name_chars {
        return Err(SpecError::new(
            K::InvalidName,
            "/name",
            format!("the name has {name_chars} characters; at most {} are allowed", limits.max_name_chars),
        ));
    }
    if doc.states.is_empty() {
        return Err(SpecError::new(K::Empty, "/states", "a spec needs at least one state"));
    }
    if doc.states.len() > MAX_AXES {
        return Err(SpecError::new(
            K::Dimension,
            "/states",
            format!("at most {MAX_AXES} states are supported (the grid's axes), got {}", doc.states.len()),
        ));
    }
    if doc.controls.is_empty() {
        return Err(SpecError::new(K::Empty, "/controls", "a spec needs at least one control"));
    }
    if doc.modes.is_empty() {
        return Err(SpecError::new(K::Empty, "/modes", "a spec needs at least one mode"));
    }
    if doc.modes.len() > limits.max_modes {
        return Err(SpecError::new(
            K::Dimension,
            "/modes",
            format!("at most {} modes are allowed, got {}", limits.max_modes, doc.modes.len()),
        ));
    }
    if doc.transitions.len() > limits.max_transitions {
        return Err(SpecError::new(
            K::Dimension,
            "/transitions",
            format!("at most {} transitions are allowed, got {}", limits.max_transitions, doc.transitions.len()),
        ));
    }
    Ok(())
}

/// States and controls: identifiers, no name twice. Returns the names taken.
fn check_state_and_control_names(doc: &SpecDoc) -> Result<HashSet<&str>, SpecError> {
    let mut seen: HashSet<&str> = HashSet::new();
    for (list, key) in [(&doc.states, "states"), (&doc.controls, "controls")] {
        for (i, name) in list.iter().enumerate() {
            let path = format!("/{key}/{i}");
            check_identifier(name, &path)?;
            if !seen.insert(name) {
                return Err(SpecError::new(K::DuplicateName, path, format!("the name `{name}` is used twice")));
            }
        }
    }
    Ok(seen)
}

/// Params: identifiers that are not the name of a state or control (`names`), finite values.
fn check_params<'a>(doc: &'a SpecDoc, names: &mut HashSet<&'a str>) -> Result<(), SpecError> {
    for (name, value) in &doc.params {
        let path = format!("/params/{}", escape_pointer(name));
        check_identifier(name, &path)?;
        if !names.insert(name) {
            return Err(SpecError::new(
                K::DuplicateName,
                path,
                format!("the param `{name}` has the name of a state or control"),
            ));
        }
        if !value.is_finite() {
            return Err(SpecError::new(K::NonFinite, path, format!("the param `{name}` is not a finite number")));
        }
    }
    Ok(())
}

/// Mode names: identifiers, each used once.
fn check_mode_names(doc: &SpecDoc) -> Result<(), SpecError> {
    let mut mode_names: HashSet<&str> = HashSet::new();
    for (i, m) in doc.modes.iter().enumerate() {
        let path = format!("/modes/{i}/name");
        check_identifier(&m.name, &path)?;
        if !mode_names.insert(&m.name) {
            return Err(SpecError::new(K::DuplicateName, path, format!("two modes are named `{}`", m.name)));
        }
    }
    Ok(())
}

/// The optional global CBF: an expression of the states and params, or `{"refine": true}`, which
/// needs every mode's `constraint` (the target is their minimum).
fn compile_global_cbf(doc: &SpecDoc, modes: &[Mode], compiler: &Compiler) -> Result<Option<GlobalCbf>, SpecError> {
    match &doc.global_cbf {
        None => Ok(None),
        Some(GlobalCbfDoc::Expr(c)) => Ok(Some(GlobalCbf::Given(compiler.compile(c, "/global_cbf", "global_cbf")?))),
        Some(GlobalCbfDoc::Refine) => {
            if let Some((qi, m)) = modes.iter().enumerate().find(|(_, m)| m.constraint.is_none()) {
                return Err(SpecError::new(
                    K::MissingConstraint,
                    format!("/modes/{qi}"),
                    format!(
                        "mode `{}` has no `constraint`, but global_cbf is {{\"refine\": true}}, which keeps every mode's constraint: give each mode one",
                        m.name
                    ),
                ));
            }
            Ok(Some(GlobalCbf::Computed))
        }
    }
}

/// The lattice: one axis per state with finite bounds, periodic axes named among the states, and
/// no more points than the limit.
fn build_grid(doc: &SpecDoc, limits: &SpecLimits) -> Result<Grid, SpecError> {
    let n = doc.states.len();
    let gd = &doc.grid;
    for (key, len) in [("lo", gd.lo.len()), ("hi", gd.hi.len()), ("points", gd.points.len())] {
        if len != n {
            return Err(SpecError::new(
                K::Dimension,
                format!("/grid/{key}"),
                format!("grid.{key} needs {n} entries (one per state), got {len}"),
            ));
        }
    }
    let mut periodic = vec![false; n];
    for (i, name) in gd.periodic.iter().enumerate() {
        match doc.states.iter().position(|s| s == name) {
            Some(k) => periodic[k] = true,
            None => {
                return Err(SpecError::new(
                    K::UnknownPeriodicAxis,
                    format!("/grid/periodic/{i}"),
                    crate::suggest::unknown(
                        &format!("`{name}` is not a state, so it cannot be a periodic axis"),
                        name,
                        &doc.states.iter().map(String::as_str).collect::<Vec<_>>(),
                        "the states are",
                    ),
                ))
            }
        }
    }
    let mut axes = Vec::with_capacity(n);
    for (i, &periodic) in periodic.iter().enumerate() {
        let (lo, hi) = (gd.lo[i], gd.hi[i]);
        if !lo.is_finite() || !hi.is_finite() {
            return Err(SpecError::new(K::NonFinite, format!("/grid/lo/{i}"), "grid bounds must be finite"));
        }
        let points = usize::try_from(gd.points[i]).unwrap_or(usize::MAX);
        axes.push(Axis { lo, hi, points, periodic });
    }
    Grid::new(axes, limits.max_grid_points).map_err(|e| match e {
        GridError::TooFewPoints { axis, points } => SpecError::new(
            K::BadGrid,
            format!("/grid/points/{axis}"),
            format!("axis `{}` needs at least 3 points, got {points}", doc.states[axis]),
        ),
        GridError::EmptyRange { axis, lo, hi } => SpecError::new(
            K::BadGrid,
            format!("/grid/hi/{axis}"),
            format!("axis `{}` needs lo < hi, got lo = {lo}, hi = {hi}", doc.states[axis]),
        ),
        GridError::TooManyPoints { points, limit } => SpecError::new(
            K::GridTooLarge,
            "/grid/points",
            format!(
                "the grid has {points} points ({} per grid), more than this server's limit of {limit}: use fewer \
                 points per axis, or start the server with a larger --max-grid-points",
                human_bytes(points.saturating_mul(4))
            ),
        ),
        GridError::AxisCount(c) => {
            SpecError::new(K::Dimension, "/grid", format!("a grid needs 1 to {MAX_AXES} axes, got {c}"))
        }
    })
}

/// The points over every grid a synthesis stores (three per mode, four per transition, and the
/// computed global CBF), against the limit.
fn check_total_points(
    modes: &[Mode],
    transitions: &[Transition],
    computed_global: bool,
    grid: &Grid,
    limits: &SpecLimits,
) -> Result<(), SpecError> {
    let grids_stored = (2 * modes.len() + 4 * transitions.len() + modes.len() + usize::from(computed_global)) as u128;
    let total = grids_stored * grid.len() as u128;
    if total > limits.max_total_points as u128 {
        return Err(SpecError::new(
            K::GridTooLarge,
            "/grid/points",
            format!(
                "the synthesis would store {grids_stored} grids of {} points ({} in all), more than this server's limit \
                 of {} points: use fewer points per axis, or start the server with a larger --max-total-points",
                grid.len(),
                human_bytes(total * 4),
                limits.max_total_points
            ),
        ));
    }
    Ok(())
}

/// The solver settings: a positive horizon (at most 1e6 s), a positive tolerance, a CFL number in
/// (0, 1].
fn solver_config(s: &SolverDoc) -> Result<SolverConfig, SpecError> {
    let bad = |key: &str, msg: &str| SpecError::new(K::BadSolver, format!("/solver/{key}"), msg.to_string());
    if !s.horizon.is_finite() || s.horizon <= 0.0 || s.horizon > 1e6 {
        return Err(bad("horizon", "horizon must be a positive number of seconds (at most 1e6)"));
    }
    if !s.tolerance.is_finite() || s.tolerance <= 0.0 {
        return Err(bad("tolerance", "tolerance must be a positive number"));
    }
    if !s.cfl.is_finite() || s.cfl <= 0.0 || s.cfl > 1.0 {
        return Err(bad("cfl", "cfl must lie in (0, 1]"));
    }
    Ok(SolverConfig {
        accuracy: match s.accuracy {
            AccuracyDoc::Low => Accuracy::Low,
            AccuracyDoc::Medium => Accuracy::Medium,
            AccuracyDoc::High => Accuracy::High,
            AccuracyDoc::VeryHigh => Accuracy::VeryHigh,
        },
        cfl: s.cfl,
        horizon: s.horizon,
        tolerance: s.tolerance,
        stop_on_convergence: s.stop_on_convergence,
    })
}

/// Units label states and controls only.
fn check_units(doc: &SpecDoc) -> Result<(), SpecError> {
    for key in doc.units.keys() {
        if !doc.states.contains(key) && !doc.controls.contains(key) {
            return Err(SpecError::new(
                K::UnknownName,
                format!("/units/{}", escape_pointer(key)),
                crate::suggest::unknown(
                    &format!("`{key}` is neither a state nor a control"),
                    key,
                    &doc.states.iter().chain(&doc.controls).map(String::as_str).collect::<Vec<_>>(),
                    "units label",
                ),
            ));
        }
    }
    Ok(())
}
