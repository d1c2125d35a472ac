//! Figures: an automaton and a query become an SVG.
//!
//! Owns: reading a figure query (grid names `MODE.KIND` and `FROM-TO.KIND`, the plane's two
//! states, fixed values snapped to grid nodes, the size) against an automaton, with errors that
//! name the offending query parameter; and the composition of the two figures from `plot`'s
//! primitives: a slice of several grids, and a simulation (trajectory over the safe sets of the
//! modes it visits, then states, control and active CBF against time). The HTTP routes, the
//! command line and `hycbf demo` all draw through here. It must not do I/O: callers load the
//! grids and run the simulations.

use thiserror::Error;

use crate::plot::{
    self, colour, draw_header, draw_legend, draw_slice, draw_time_panel, number, slice_legend, text_width, time_legend,
    Curve, Layer, LegendEntry, Marker, Series, Slice, SliceView, TimePanel, SWITCH_COLOUR,
};
use crate::spec::Automaton;
use crate::synthesis::{GridKey, GridKind, Synthesis};
use crate::wire::SimulateResponse;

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
pub const SIMULATE_PARAMS: &[&str] = &["format", "x", "y", "width", "height"];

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
        let figure_only = [("x", &self.x), ("y", &self.y), ("width", &self.width), ("height", &self.height)];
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

/// Every grid name of an automaton: `MODE.KIND`, then `FROM-TO.KIND`.
pub fn grid_names(aut: &Automaton) -> Vec<String> {
    let mut out = Vec::new();
    for m in &aut.modes {
        for k in GridKind::MODE {
            out.push(GridKey::mode(&m.name, k).file_stem());
        }
    }
    for t in &aut.transitions {
        for k in GridKind::TRANSITION {
            out.push(GridKey::transition(&aut.modes[t.from].name, &aut.modes[t.to].name, k).file_stem());
        }
    }
    out
}

/// Reads one grid name (`dry.safe`, `dry-ice.unsafe_switching`) against the automaton.
pub fn parse_grid_name(aut: &Automaton, name: &str) -> Result<GridKey, String> {
    let known = || {
        let names = grid_names(aut);
        let shown: Vec<&str> = names.iter().map(String::as_str).take(14).collect();
        let more = if names.len() > shown.len() { ", ..." } else { "" };
        format!("this automaton has {}{more}", shown.join(", "))
    };
    let Some((stem, kind)) = name.rsplit_once('.') else {
        return Err(format!("`{name}` is not a grid name (MODE.KIND or FROM-TO.KIND); {}", known()));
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
/// axis; snapped to nodes when drawn) and the size.
#[derive(Debug, Clone, PartialEq)]
pub struct SlicePlan {
    pub grids: Vec<GridKey>,
    pub x: usize,
    pub y: usize,
    pub at: Vec<Option<f64>>,
    pub size: (u32, u32),
}

/// Resolves a plot query: by default the `safe` grid of every mode, the first two states, the
/// other axes at the middle of their range, 800 x 600.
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

fn labelled(aut: &Automaton, name: &str) -> String {
    match aut.units.get(name) {
        Some(u) => format!("{name} [{u}]"),
        None => name.to_string(),
    }
}

/// `d = 50 (the node nearest 52)`, for each axis the slice fixes; `note` names what a missing
/// requested value defaulted to.
fn describe_fixed(aut: &Automaton, slice: &Slice, requested: &[Option<f64>], note: &str) -> String {
    let grid = &aut.grid;
    slice
        .fixed_values(grid)
        .iter()
        .enumerate()
        .filter_map(|(i, used)| {
            let used = (*used)?;
            let name = &aut.states[i];
            Some(match requested.get(i).copied().flatten() {
                Some(r) if (r - used).abs() <= 1e-9 * (1.0 + used.abs()) => format!("{name} = {}", number(used)),
                Some(r) => format!("{name} = {} (the node nearest {})", number(used), number(r)),
                None => format!("{name} = {} ({note})", number(used)),
            })
        })
        .collect::<Vec<_>>()
        .join(", ")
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

/// The slice figure: `values[k]` are the values of `plan.grids[k]`.
pub fn slice_figure(aut: &Automaton, plan: &SlicePlan, values: &[&[f32]]) -> Result<String, FigureError> {
    if values.len() != plan.grids.len() {
        return Err(FigureError::Draw(format!("{} grids planned, {} given", plan.grids.len(), values.len())));
    }
    let names: Vec<String> = plan.grids.iter().map(GridKey::file_stem).collect();
    for (n, v) in names.iter().zip(values) {
        check_len(aut, n, v)?;
    }
    let slice = Slice::new(&aut.grid, plan.x, plan.y, &plan.at);
    let layers: Vec<Layer> = names.iter().zip(values).map(|(n, v)| Layer { label: n.clone(), values: v }).collect();
    let plane = format!("{}–{} plane", aut.states[plan.x], aut.states[plan.y]);
    let fixed = describe_fixed(aut, &slice, &plan.at, "middle of its range");
    let subtitle =
        if fixed.is_empty() { format!("{plane}, the whole state space") } else { format!("{plane} at {fixed}") };
    let mut title = format!("{}: {}", aut.name, names.join(", "));
    if text_width(&title, 18) + 20 > plan.size.0 {
        title = format!("{}: {} grids", aut.name, names.len());
    }
    let view = SliceView {
        title: None,
        grid: &aut.grid,
        slice: &slice,
        x_label: state_label(aut, plan.x),
        y_label: state_label(aut, plan.y),
        layers: &layers,
        curves: &[],
    };
    plot::render(plan.size, |root| {
        let body = draw_header(root, &title, &subtitle)?;
        let legend = slice_legend(&view);
        let (data, side) = plot::split_for_legend(&body, Some(plot::SET_HEADING), &legend);
        draw_slice(&data, &view)?;
        draw_legend(&side, Some(plot::SET_HEADING), &legend)
    })
    .map_err(FigureError::Draw)
}

/// A resolved simulation figure: the plane and the size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimulationPlan {
    pub x: usize,
    pub y: usize,
    pub size: (u32, u32),
}

/// Resolves the figure part of a simulate query: by default the first two states, 1000 x 1200.
pub fn resolve_simulation(aut: &Automaton, q: &FigureQuery) -> Result<SimulationPlan, FigureError> {
    let (x, y) = q.plane(aut, (0, 1.min(aut.states.len().saturating_sub(1))))?;
    Ok(SimulationPlan { x, y, size: q.size(SIMULATION_SIZE)? })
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

/// The `safe` grid of each of `modes` (the modes a simulation visits): what the simulation figure
/// draws under the trajectory.
pub fn safe_grids(aut: &Automaton, modes: &[usize]) -> Vec<GridKey> {
    modes.iter().map(|&q| GridKey::mode(&aut.modes[q].name, GridKind::Safe)).collect()
}

fn controller_name(sim: &SimulateResponse) -> String {
    serde_json::to_value(sim.controller).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default()
}

/// The simulation figure: the trajectory in the plane over the `safe` sets of the modes it
/// visits (`safe[k] = (mode, values)`, sliced at the snapped initial values of the other axes),
/// start and switch points marked; then states, control (filtered and nominal) and the active
/// CBF against time, switch times marked.
pub fn simulation_figure(
    aut: &Automaton,
    plan: &SimulationPlan,
    sim: &SimulateResponse,
    safe: &[(usize, &[f32])],
) -> Result<String, FigureError> {
    for (q, v) in safe {
        check_len(aut, &format!("{}.safe", aut.modes.get(*q).map(|m| m.name.as_str()).unwrap_or("?")), v)?;
    }
    let tr = &sim.trajectory;
    let (px, py) = (plan.x, plan.y);
    let x0: Vec<Option<f64>> = match tr.x.first() {
        Some(x) => x.iter().map(|&v| Some(v)).collect(),
        None => vec![None; aut.states.len()],
    };
    let slice = Slice::new(&aut.grid, px, py, &x0);
    let fixed = describe_fixed(aut, &slice, &x0, "middle of its range");
    let fixed: String = fixed.replace("(the node nearest ", "(the node nearest the initial ");

    // The phase plane.
    let layers: Vec<Layer> =
        safe.iter().map(|(q, v)| Layer { label: format!("{}.safe", aut.modes[*q].name), values: v }).collect();
    let mut curves = vec![Curve {
        label: format!("trajectory ({})", controller_name(sim)),
        points: tr.x.iter().map(|x| (x[px], x[py])).collect(),
        marks: Vec::new(),
        colour: Some(plot::colour(7)),
        marker: Marker::Cross,
    }];
    if let Some(x) = tr.x.first() {
        curves.push(Curve {
            label: "start".into(),
            points: Vec::new(),
            marks: vec![(x[px], x[py])],
            colour: Some(plot::colour(7)),
            marker: Marker::Circle,
        });
    }
    const LISTED_SWITCHES: usize = 5;
    if sim.switches.len() <= LISTED_SWITCHES {
        for s in &sim.switches {
            curves.push(Curve {
                label: format!("switch {} → {} at t = {} s", s.from, s.to, number(s.t)),
                points: Vec::new(),
                marks: vec![(s.state[px], s.state[py])],
                colour: Some(SWITCH_COLOUR),
                marker: Marker::Cross,
            });
        }
    } else {
        curves.push(Curve {
            label: format!("switches ({})", sim.switches.len()),
            points: Vec::new(),
            marks: sim.switches.iter().map(|s| (s.state[px], s.state[py])).collect(),
            colour: Some(SWITCH_COLOUR),
            marker: Marker::Cross,
        });
    }
    let visited: Vec<&str> = safe.iter().map(|(q, _)| aut.modes[*q].name.as_str()).collect();
    let phase_title = format!(
        "trajectory in the {}–{} plane over the safe sets of {}",
        aut.states[px],
        aut.states[py],
        if visited.is_empty() { "no mode".into() } else { visited.join(", ") }
    );
    let phase = SliceView {
        title: Some(&phase_title),
        grid: &aut.grid,
        slice: &slice,
        x_label: state_label(aut, px),
        y_label: state_label(aut, py),
        layers: &layers,
        curves: &curves,
    };

    // The time series.
    let marks: Vec<f64> = sim.switches.iter().map(|s| s.t).collect();
    let states: Vec<Series> = (0..aut.states.len())
        .map(|i| Series {
            label: state_label(aut, i),
            points: tr.t.iter().zip(&tr.x).map(|(&t, x)| (t, x[i])).collect(),
            colour: colour(i),
            dashed: false,
        })
        .collect();
    let mut controls = Vec::new();
    for (j, name) in aut.controls.iter().enumerate() {
        let label = labelled(aut, name);
        controls.push(Series {
            label: format!("{label} filtered"),
            points: tr.t.iter().zip(&tr.u).filter_map(|(&t, u)| u.get(j).map(|&v| (t, v))).collect(),
            colour: colour(j),
            dashed: false,
        });
        controls.push(Series {
            label: format!("{label} nominal"),
            points: tr.t.iter().zip(&tr.u_nom).filter_map(|(&t, u)| u.get(j).map(|&v| (t, v))).collect(),
            colour: colour(j),
            dashed: true,
        });
    }
    let cbf = active_cbf_series(sim);

    let states_title = "states";
    let control_title = "control: filtered (solid) and nominal (dashed)";
    let cbf_title = "active CBF: the smallest enforced value h";
    let panels = [
        TimePanel { title: Some(states_title), y_label: "state", series: &states, marks: &marks, zero_line: false },
        TimePanel {
            title: Some(control_title),
            y_label: "control",
            series: &controls,
            marks: &marks,
            zero_line: false,
        },
        TimePanel { title: Some(cbf_title), y_label: "h", series: &cbf, marks: &marks, zero_line: true },
    ];
    let phase_legend = slice_legend(&phase);
    let legends: Vec<Vec<LegendEntry>> = panels.iter().map(|p| time_legend(p, Some("switch"))).collect();
    let heading = Some(plot::SET_HEADING);
    let legend_w = legends
        .iter()
        .map(|l| plot::legend_width(None, l))
        .chain(std::iter::once(plot::legend_width(heading, &phase_legend)))
        .max()
        .unwrap_or(0)
        .min((plan.size.0 as f64 * 0.4) as u32);

    let title = format!("{}: {} simulation", aut.name, controller_name(sim));
    let m = &sim.metrics;
    let mut subtitle = format!(
        "{} samples to t = {} s, {} switch{}, {}",
        tr.t.len(),
        number(m.t_final),
        sim.switches.len(),
        if sim.switches.len() == 1 { "" } else { "es" },
        match (m.violated, m.min_constraint) {
            (true, Some(c)) => format!("constraint VIOLATED (min {})", number(c)),
            (false, Some(c)) => format!("constraint kept (min {})", number(c)),
            (_, None) => "no constraint".into(),
        }
    );
    if !fixed.is_empty() {
        subtitle.push_str(&format!("; sets sliced at {fixed}"));
    }
    plot::render(plan.size, |root| {
        let body = draw_header(root, &title, &subtitle)?;
        let (_, h) = body.dim_in_pixel();
        let (phase_area, rest) = body.split_vertically((h as f64 * 0.4) as u32);
        let (w, _) = rest.dim_in_pixel();
        let data_w = w.saturating_sub(legend_w);
        let (data, side) = phase_area.split_horizontally(data_w);
        draw_slice(&data, &phase)?;
        draw_legend(&side, heading, &phase_legend)?;
        let rows = rest.split_evenly((3, 1));
        for ((area, panel), legend) in rows.iter().zip(&panels).zip(&legends) {
            let (data, side) = area.split_horizontally(data_w);
            draw_time_panel(&data, panel)?;
            draw_legend(&side, None, legend)?;
        }
        Ok(())
    })
    .map_err(FigureError::Draw)
}

/// The active CBF's value against time, one colour per CBF, split where the active one changes.
fn active_cbf_series(sim: &SimulateResponse) -> Vec<Series> {
    let tr = &sim.trajectory;
    let mut names: Vec<String> = Vec::new();
    let mut out: Vec<Series> = Vec::new();
    let mut current: Option<usize> = None;
    for (k, (&t, &h)) in tr.t.iter().zip(&tr.h).enumerate() {
        let name = tr.active_cbf.get(k).cloned().flatten().unwrap_or_else(|| "h".into());
        let idx = match names.iter().position(|n| *n == name) {
            Some(i) => i,
            None => {
                names.push(name.clone());
                names.len() - 1
            }
        };
        if current != Some(idx) {
            // Start a new piece where the active CBF changes, joined to the previous one.
            let joint = out.last().and_then(|s| s.points.last().copied());
            out.push(Series { label: name, points: joint.into_iter().collect(), colour: colour(idx), dashed: false });
            current = Some(idx);
        }
        if let Some(s) = out.last_mut() {
            s.points.push((t, h));
        }
    }
    out
}
