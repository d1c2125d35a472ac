//! Figures: an automaton and a query become an SVG.
//!
//! Owns: reading a figure query (grid names `MODE.KIND` and `FROM-TO.KIND`, the plane's two
//! states, fixed values snapped to grid nodes, the size) against an automaton, with errors that
//! name the offending query parameter; and the composition of the figures from `plot`'s
//! primitives: a slice of several grids (`slice`) and a simulation (`simulation`: the trajectory
//! and the unfiltered nominal run over the sets of the modes it visits, then states, control and
//! active CBF against time, broken where a reset jumps or a periodic state wraps: `jumps`), both over the automaton's regions (`backdrop`: where each mode's
//! guard holds, where the constraint is violated) and cut where the switch happens (`slicing`).
//! The HTTP routes, the command line and `hycbf demo` all draw through here. It must not do I/O:
//! callers load the grids and run the simulations.

mod backdrop;
mod jumps;
mod simulation;
mod slice;
mod slicing;

use thiserror::Error;

use crate::plot::number;
use crate::spec::Automaton;
use crate::synthesis::{GridKey, GridKind, Synthesis};
use crate::wire::{ControllerDoc, SimulateRequest, SimulateResponse};

pub use backdrop::regions;
pub use jumps::run_points;
pub use simulation::simulation_figure;
pub use slice::slice_figure;
pub use slicing::{plot_cut, run_cut, Cut, SliceChoice};

/// The default size of `plot.svg`, in pixels.
pub const PLOT_SIZE: (u32, u32) = (800, 600);
/// The default size of a simulation figure, in pixels.
pub const SIMULATION_SIZE: (u32, u32) = (1000, 1200);
/// The smallest and largest width or height accepted, in pixels.
pub const MIN_SIDE: u32 = 200;
pub const MAX_SIDE: u32 = 4000;
/// The most grids one slice overlays (one colour each).
pub const MAX_GRIDS: usize = 8;
/// The query parameters of `GET .../plot.svg` and `hycbf plot`.
pub const PLOT_PARAMS: &[&str] = &["grids", "x", "y", "at", "width", "height"];
/// The query parameters of `POST .../simulate`.
pub const SIMULATE_PARAMS: &[&str] = &["format", "x", "y", "at", "width", "height"];

/// Why a figure cannot be drawn.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FigureError {
    /// A query parameter that does not fit the automaton: `param` names it.
    #[error("{message}")]
    Query { param: String, message: String },
    /// The drawing itself failed (a bug of ours, not of the query).
    #[error("cannot draw the figure: {0}")]
    Draw(String),
}

fn query_err(param: &str, message: impl Into<String>) -> FigureError {
    FigureError::Query { param: param.to_string(), message: message.into() }
}

/// A figure query as written: every field optional, each the text of one query parameter.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FigureQuery {
    pub grids: Option<String>,
    pub x: Option<String>,
    pub y: Option<String>,
    pub at: Option<String>,
    pub width: Option<String>,
    pub height: Option<String>,
    pub format: Option<String>,
}

/// What a simulation answers with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Json,
    Svg,
}

impl FigureQuery {
    /// Reads query-string pairs; a parameter outside `allowed`, or given twice, is an error.
    pub fn from_pairs(pairs: &[(String, String)], allowed: &[&str]) -> Result<FigureQuery, FigureError> {
        let mut q = FigureQuery::default();
        for (name, value) in pairs {
            if !allowed.contains(&name.as_str()) {
                return Err(query_err(
                    name,
                    format!("unknown query parameter `{name}`; this route accepts {}", allowed.join(", ")),
                ));
            }
            let slot = match name.as_str() {
                "grids" => &mut q.grids,
                "x" => &mut q.x,
                "y" => &mut q.y,
                "at" => &mut q.at,
                "width" => &mut q.width,
                "height" => &mut q.height,
                _ => &mut q.format,
            };
            if slot.is_some() {
                return Err(query_err(name, format!("the query parameter `{name}` is given twice; give it once")));
            }
            *slot = Some(value.clone());
        }
        Ok(q)
    }

    /// `format`: `json` (the default) or `svg`.
    pub fn format(&self) -> Result<Format, FigureError> {
        match self.format.as_deref() {
            None | Some("json") => Ok(Format::Json),
            Some("svg") => Ok(Format::Svg),
            Some(other) => Err(query_err("format", format!("`format` must be `json` or `svg`, got `{other}`"))),
        }
    }

    /// With `format=json` the figure's parameters have nothing to do: naming one is an error.
    pub fn check_json(&self) -> Result<(), FigureError> {
        let figure_only =
            [("x", &self.x), ("y", &self.y), ("at", &self.at), ("width", &self.width), ("height", &self.height)];
        match figure_only.iter().find(|(_, v)| v.is_some()) {
            Some((name, _)) => Err(query_err(name, format!("`{name}` applies to the figure only; add `format=svg`"))),
            None => Ok(()),
        }
    }

    /// `width` and `height`, each defaulting to `default`'s.
    pub fn size(&self, default: (u32, u32)) -> Result<(u32, u32), FigureError> {
        let side = |param: &str, value: &Option<String>, default: u32| -> Result<u32, FigureError> {
            let Some(text) = value else { return Ok(default) };
            match text.trim().parse::<u32>() {
                Ok(n) if (MIN_SIDE..=MAX_SIDE).contains(&n) => Ok(n),
                _ => Err(query_err(
                    param,
                    format!("`{param}` must be a whole number of pixels from {MIN_SIDE} to {MAX_SIDE}, got `{text}`"),
                )),
            }
        };
        Ok((side("width", &self.width, default.0)?, side("height", &self.height, default.1)?))
    }

    /// The plane's axes `x` and `y` (names or indices), defaulting to `default`.
    pub fn plane(&self, aut: &Automaton, default: (usize, usize)) -> Result<(usize, usize), FigureError> {
        let named_y = self.y.as_deref().map(|s| state_index(aut, "y", s)).transpose()?;
        let x = match &self.x {
            Some(s) => state_index(aut, "x", s)?,
            // Only y is given, and it is the default x: swap the defaults.
            None if named_y == Some(default.0) => default.1,
            None => default.0,
        };
        let y = match named_y {
            Some(y) => y,
            None if x == default.1 => default.0,
            None => default.1,
        };
        if x == y {
            let param = if self.y.is_some() { "y" } else { "x" };
            return Err(query_err(
                param,
                format!("x and y are both `{}`; a plot needs two different states", aut.states[x]),
            ));
        }
        Ok((x, y))
    }
}

/// The index of state `text` (its name, or its index from 0).
fn state_index(aut: &Automaton, param: &str, text: &str) -> Result<usize, FigureError> {
    let text = text.trim();
    if let Some(i) = aut.states.iter().position(|s| s == text) {
        return Ok(i);
    }
    match text.parse::<usize>() {
        Ok(i) if i < aut.states.len() => Ok(i),
        _ => Err(query_err(
            param,
            format!("`{param}` names no state: `{text}`; the states are {}", aut.states.join(", ")),
        )),
    }
}

/// Every grid an automaton's synthesis stores: each mode's, then each transition's, then
/// `global` when the synthesis computes it.
pub fn grid_keys(aut: &Automaton) -> Vec<GridKey> {
    let mut out = Vec::new();
    for m in &aut.modes {
        for k in GridKind::MODE {
            out.push(GridKey::mode(&m.name, k));
        }
    }
    for t in &aut.transitions {
        for k in GridKind::TRANSITION {
            out.push(GridKey::transition(&aut.modes[t.from].name, &aut.modes[t.to].name, k));
        }
    }
    if aut.computes_global_cbf() {
        out.push(GridKey::automaton(GridKind::Global));
    }
    out
}

/// Every grid name of an automaton: `MODE.KIND`, then `FROM-TO.KIND`, then `global`.
pub fn grid_names(aut: &Automaton) -> Vec<String> {
    grid_keys(aut).iter().map(GridKey::file_stem).collect()
}

/// Reads one grid name (`dry.safe`, `dry-ice.unsafe_switching`, `global`) against the automaton.
pub fn parse_grid_name(aut: &Automaton, name: &str) -> Result<GridKey, String> {
    let known = || {
        let names = grid_names(aut);
        let shown: Vec<&str> = names.iter().map(String::as_str).take(14).collect();
        let more = if names.len() > shown.len() { ", ..." } else { "" };
        format!("this automaton has {}{more}", shown.join(", "))
    };
    if let Some(key) = grid_keys(aut).into_iter().find(|k| k.file_stem() == name) {
        return Ok(key);
    }
    if let Some(kind) = GridKind::parse_automaton(name) {
        // `global`, the one automaton grid, exists only when the synthesis computes it.
        return Err(format!(
            "this automaton has no grid `{kind}` (its spec does not set `global_cbf: {{\"refine\": true}}`); {}",
            known()
        ));
    }
    let Some((stem, kind)) = name.rsplit_once('.') else {
        return Err(format!("`{name}` is not a grid name (MODE.KIND, FROM-TO.KIND or global); {}", known()));
    };
    let has_mode = |m: &str| aut.mode_index(m).is_some();
    match stem.split_once('-') {
        None => {
            if !has_mode(stem) {
                return Err(format!("there is no mode `{stem}` (in `{name}`); {}", known()));
            }
            let Some(kind) = GridKind::parse_mode(kind) else {
                return Err(format!(
                    "a mode has no grid `{kind}` (in `{name}`); its grids are {}",
                    GridKind::list(&GridKind::MODE)
                ));
            };
            Ok(GridKey::mode(stem, kind))
        }
        Some((from, to)) => {
            let exists = aut.transitions.iter().any(|t| aut.modes[t.from].name == from && aut.modes[t.to].name == to);
            if !exists {
                return Err(format!("there is no transition `{from}` -> `{to}` (in `{name}`); {}", known()));
            }
            let Some(kind) = GridKind::parse_transition(kind) else {
                return Err(format!(
                    "a transition has no grid `{kind}` (in `{name}`); its grids are {}",
                    GridKind::list(&GridKind::TRANSITION)
                ));
            };
            Ok(GridKey::transition(from, to, kind))
        }
    }
}

/// A resolved slice figure: the grids to overlay, the plane, the requested fixed values (by
/// axis; snapped to nodes when drawn; where none is asked, `slicing::plot_cut` chooses) and the
/// size.
#[derive(Debug, Clone, PartialEq)]
pub struct SlicePlan {
    pub grids: Vec<GridKey>,
    pub x: usize,
    pub y: usize,
    pub at: Vec<Option<f64>>,
    pub size: (u32, u32),
}

/// Resolves a plot query: by default the `safe` grid of every mode, the first two states, the
/// other axes where `slicing::plot_cut` puts them (at the guard, or where the unsafe switching set
/// is largest, or the middle of their range), 800 x 600.
pub fn resolve_plot(aut: &Automaton, q: &FigureQuery) -> Result<SlicePlan, FigureError> {
    let grids = match &q.grids {
        None => aut.modes.iter().map(|m| GridKey::mode(&m.name, GridKind::Safe)).collect(),
        Some(text) => {
            let mut keys: Vec<GridKey> = Vec::new();
            for name in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
                let key = parse_grid_name(aut, name).map_err(|m| query_err("grids", m))?;
                if !keys.contains(&key) {
                    keys.push(key);
                }
            }
            if keys.is_empty() {
                return Err(query_err("grids", "`grids` is empty; name one or more grids, e.g. `grids=dry.safe`"));
            }
            if keys.len() > MAX_GRIDS {
                return Err(query_err(
                    "grids",
                    format!("`grids` names {} grids; one plot overlays at most {MAX_GRIDS}", keys.len()),
                ));
            }
            keys
        }
    };
    let (x, y) = q.plane(aut, (0, 1.min(aut.states.len().saturating_sub(1))))?;
    let at = fixed_values(aut, q.at.as_deref(), (x, y))?;
    Ok(SlicePlan { grids, x, y, at, size: q.size(PLOT_SIZE)? })
}

/// Reads `at` (`STATE=VALUE,STATE=VALUE`): values of axes other than the plane's, inside the grid.
fn fixed_values(aut: &Automaton, text: Option<&str>, plane: (usize, usize)) -> Result<Vec<Option<f64>>, FigureError> {
    let mut at = vec![None; aut.states.len()];
    let Some(text) = text else { return Ok(at) };
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let Some((name, value)) = item.split_once('=') else {
            return Err(query_err("at", format!("`{item}` in `at` is not STATE=VALUE (e.g. `at=d=50,v=25`)")));
        };
        let i = state_index(aut, "at", name)?;
        let v: f64 = match value.trim().parse::<f64>() {
            Ok(v) if v.is_finite() => v,
            _ => return Err(query_err("at", format!("`{value}` in `at` (for {name}) is not a finite number"))),
        };
        if i == plane.0 || i == plane.1 {
            return Err(query_err(
                "at",
                format!("`at` fixes {} but it is an axis of the plot; fix only the other states", aut.states[i]),
            ));
        }
        if at[i].is_some() {
            return Err(query_err("at", format!("`at` fixes {} twice", aut.states[i])));
        }
        let a = aut.grid.axis(i);
        if !a.periodic && (v < a.lo || v > a.hi) {
            return Err(query_err(
                "at",
                format!(
                    "{} = {} lies outside the grid; its range is [{}, {}]",
                    aut.states[i],
                    number(v),
                    number(a.lo),
                    number(a.hi)
                ),
            ));
        }
        at[i] = Some(v);
    }
    Ok(at)
}

/// A state's axis label: its name, with its unit where the spec gives one.
pub fn state_label(aut: &Automaton, i: usize) -> String {
    labelled(aut, &aut.states[i])
}

/// Whether two states share a unit (then a figure draws them to the same scale).
pub fn same_unit(aut: &Automaton, x: usize, y: usize) -> bool {
    matches!((aut.units.get(&aut.states[x]), aut.units.get(&aut.states[y])), (Some(a), Some(b)) if a == b)
}

fn labelled(aut: &Automaton, name: &str) -> String {
    match aut.units.get(name) {
        Some(u) => format!("{name} [{u}]"),
        None => name.to_string(),
    }
}

/// The values of a named grid of a synthesis.
pub fn synthesis_grid<'a>(aut: &'a Automaton, synthesis: &'a Synthesis, key: &GridKey) -> Option<&'a [f32]> {
    synthesis.named_grids(aut).into_iter().find(|(k, _)| k == key).map(|(_, v)| v)
}

fn check_len(aut: &Automaton, what: &str, values: &[f32]) -> Result<(), FigureError> {
    if values.len() != aut.grid.len() {
        return Err(FigureError::Draw(format!(
            "grid {what} holds {} values, the lattice has {}",
            values.len(),
            aut.grid.len()
        )));
    }
    Ok(())
}

/// A resolved simulation figure: the plane, the requested fixed values of the other axes (where
/// none is asked the sets are cut where the run switches) and the size.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationPlan {
    pub x: usize,
    pub y: usize,
    pub at: Vec<Option<f64>>,
    pub size: (u32, u32),
}

/// Resolves the figure part of a simulate query: by default the first two states, the sets cut
/// at the run's first switch (or its start), 1000 x 1200.
pub fn resolve_simulation(aut: &Automaton, q: &FigureQuery) -> Result<SimulationPlan, FigureError> {
    let (x, y) = q.plane(aut, (0, 1.min(aut.states.len().saturating_sub(1))))?;
    let at = fixed_values(aut, q.at.as_deref(), (x, y))?;
    Ok(SimulationPlan { x, y, at, size: q.size(SIMULATION_SIZE)? })
}

/// The modes a simulation visits, in the order it first enters them.
pub fn visited_modes(aut: &Automaton, sim: &SimulateResponse) -> Vec<usize> {
    let mut out: Vec<usize> = Vec::new();
    let names = sim.trajectory.mode.iter().chain(sim.switches.iter().flat_map(|s| [&s.from, &s.to]));
    for name in names {
        if let Some(q) = aut.mode_index(name) {
            if !out.contains(&q) {
                out.push(q);
            }
        }
    }
    out
}

/// The grids the simulation figure draws under a run: the `safe` set of each mode it visits,
/// then the `unsafe_switching` set of each transition it takes (where switching is unsafe).
pub fn simulation_grids(aut: &Automaton, sim: &SimulateResponse) -> Vec<GridKey> {
    let mut keys: Vec<GridKey> =
        visited_modes(aut, sim).iter().map(|&q| GridKey::mode(&aut.modes[q].name, GridKind::Safe)).collect();
    for s in &sim.switches {
        let key = GridKey::transition(&s.from, &s.to, GridKind::UnsafeSwitching);
        if !keys.contains(&key) && keys.len() < MAX_GRIDS {
            keys.push(key);
        }
    }
    keys
}

/// The same simulation without a filter (`controller: "none"`), the baseline the figure draws in
/// grey beside the filtered run; `None` when the request is that baseline already.
pub fn unfiltered_baseline(req: &SimulateRequest) -> Option<SimulateRequest> {
    (req.controller != ControllerDoc::None).then(|| SimulateRequest { controller: ControllerDoc::None, ..req.clone() })
}
