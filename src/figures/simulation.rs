//! The simulation figure: a run in a plane over the sets of the modes it visits, then states,
//! control and the active CBF against time.
//!
//! Owns: composing `POST .../simulate?format=svg` (and `hycbf simulate --format svg`, and the
//! demo's per-controller figures): the filtered trajectory beside the unfiltered nominal run in
//! grey, start and switch points (and where a reset lands), over the modes' regions, the violated constraint and the grids
//! given (the safe sets, the unsafe switching sets), all cut where the run switches; then the
//! three time panels. It must not run simulations or read grids: the caller gives them.

use super::jumps::{jumped, run_points};
use super::{
    backdrop, check_len, labelled, same_unit, slicing, state_label, visited_modes, FigureError, SimulationPlan,
};
use crate::plot::{
    self, colour, draw_header, draw_legend, draw_slice, draw_time_panel, number, slice_legend, time_legend, Curve,
    Layer, LegendEntry, Marker, Series, SliceView, TimePanel, SWITCH_COLOUR, UNFILTERED_COLOUR,
};
use crate::spec::Automaton;
use crate::synthesis::{GridKey, GridKind};
use crate::wire::{ControllerDoc, SimulateResponse};

/// The controller's name on the wire (`switch_aware`).
pub(super) fn controller_name(c: ControllerDoc) -> String {
    serde_json::to_value(c).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default()
}

/// Whether a run kept its constraint, in words.
fn constraint_outcome(sim: &SimulateResponse) -> String {
    match (sim.metrics.violated, sim.metrics.min_constraint) {
        (true, Some(c)) => format!("constraint VIOLATED (min {})", number(c)),
        (false, Some(c)) => format!("constraint kept (min {})", number(c)),
        (_, None) => "no constraint".into(),
    }
}

/// The unfiltered run as a grey curve, its switches marked on it.
pub(super) fn unfiltered_curve(aut: &Automaton, sim: &SimulateResponse, (px, py): (usize, usize)) -> Curve {
    Curve {
        label: "unfiltered nominal run".into(),
        points: run_points(aut, sim, &[px, py], |_, x| (x[px], x[py])),
        marks: sim.switches.iter().map(|s| (s.state[px], s.state[py])).collect(),
        colour: Some(UNFILTERED_COLOUR),
        marker: Marker::Cross,
    }
}

/// The simulation figure: the trajectory in the plane over `grids` (each `(key, values)`), cut
/// where the run first switches (or starts, or at `plan.at`), with the unfiltered nominal run in
/// grey when given; then states, control (filtered and nominal) and the active CBF against time,
/// switch times marked.
pub fn simulation_figure(
    aut: &Automaton,
    plan: &SimulationPlan,
    sim: &SimulateResponse,
    unfiltered: Option<&SimulateResponse>,
    grids: &[(GridKey, &[f32])],
) -> Result<String, FigureError> {
    for (k, v) in grids {
        check_len(aut, &k.file_stem(), v)?;
    }
    let tr = &sim.trajectory;
    let (px, py) = (plan.x, plan.y);
    let (choice, when) = slicing::run_cut(aut, px, py, &plan.at, sim);
    let fixed = choice.describe(aut);
    let visited = visited_modes(aut, sim);
    let regions = backdrop::regions(aut, &visited, &choice);

    // The phase plane.
    let layers: Vec<Layer> = grids
        .iter()
        .map(|(k, v)| Layer { label: k.file_stem(), values: v, hatched: k.kind == GridKind::UnsafeSwitching })
        .collect();
    let mut curves: Vec<Curve> = unfiltered.map(|u| unfiltered_curve(aut, u, (px, py))).into_iter().collect();
    curves.push(Curve {
        label: format!("trajectory ({})", controller_name(sim.controller)),
        points: run_points(aut, sim, &[px, py], |_, x| (x[px], x[py])),
        marks: Vec::new(),
        colour: Some(plot::colour(7)),
        marker: Marker::Cross,
    });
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
    let landings: Vec<(f64, f64)> =
        sim.switches.iter().filter(|s| jumped(s)).map(|s| (s.state_after[px], s.state_after[py])).collect();
    if !landings.is_empty() {
        curves.push(Curve {
            label: "where a reset lands".into(),
            points: Vec::new(),
            marks: landings,
            colour: Some(SWITCH_COLOUR),
            marker: Marker::Circle,
        });
    }
    let names: Vec<&str> = visited.iter().map(|&q| aut.modes[q].name.as_str()).collect();
    let phase_title = format!(
        "trajectory in the {}–{} plane over the sets of {}",
        aut.states[px],
        aut.states[py],
        if names.is_empty() { "no mode".into() } else { names.join(", ") }
    );
    let phase = SliceView {
        title: Some(&phase_title),
        grid: &aut.grid,
        slice: &choice.slice,
        x_label: state_label(aut, px),
        y_label: state_label(aut, py),
        regions: &regions,
        layers: &layers,
        curves: &curves,
        fit: true,
        same_scale: same_unit(aut, px, py),
    };

    // The time series.
    let marks: Vec<f64> = sim.switches.iter().map(|s| s.t).collect();
    let states: Vec<Series> = (0..aut.states.len())
        .map(|i| Series {
            label: state_label(aut, i),
            points: run_points(aut, sim, &[i], |t, x| (t, x[i])),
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
    let mut cbf = active_cbf_series(sim);
    if let Some(u) = unfiltered {
        cbf.insert(
            0,
            Series {
                label: "unfiltered run (not enforced)".into(),
                points: u.trajectory.t.iter().zip(&u.trajectory.h).map(|(&t, &h)| (t, h)).collect(),
                colour: UNFILTERED_COLOUR,
                dashed: false,
            },
        );
    }

    let control_title = "control: filtered (solid) and nominal (dashed)";
    let cbf_title = "active CBF: the smallest enforced value h";
    let panels = [
        TimePanel {
            title: Some("states"),
            y_label: "state",
            series: &states,
            marks: &marks,
            zero_line: false,
            negative: None,
        },
        TimePanel {
            title: Some(control_title),
            y_label: "control",
            series: &controls,
            marks: &marks,
            zero_line: false,
            negative: None,
        },
        TimePanel {
            title: Some(cbf_title),
            y_label: "h",
            series: &cbf,
            marks: &marks,
            zero_line: true,
            negative: None,
        },
    ];
    let phase_legend = slice_legend(&phase);
    let legends: Vec<Vec<LegendEntry>> = panels.iter().map(|p| time_legend(p, Some("switch"))).collect();
    let legend_w = legends
        .iter()
        .chain(std::iter::once(&phase_legend))
        .map(|l| plot::legend_width(l))
        .max()
        .unwrap_or(0)
        .min((plan.size.0 as f64 * 0.4) as u32);

    let title = format!("{}: {} simulation", aut.name, controller_name(sim.controller));
    let mut subtitle = format!(
        "{} samples to t = {} s, {} switch{}, {}",
        tr.t.len(),
        number(sim.metrics.t_final),
        sim.switches.len(),
        if sim.switches.len() == 1 { "" } else { "es" },
        constraint_outcome(sim)
    );
    if let Some(u) = unfiltered {
        subtitle.push_str(&format!("; unfiltered: {}", constraint_outcome(u)));
    }
    if !fixed.is_empty() {
        let at = if when.is_empty() { String::new() } else { format!("{when}: ") };
        subtitle.push_str(&format!("; sets sliced at {at}{fixed}"));
    }
    plot::render(plan.size, |root| {
        let body = draw_header(root, &title, &subtitle)?;
        let (_, h) = body.dim_in_pixel();
        let (phase_area, rest) = body.split_vertically((h as f64 * 0.42) as u32);
        let (w, _) = rest.dim_in_pixel();
        let data_w = w.saturating_sub(legend_w);
        let (data, side) = phase_area.split_horizontally(data_w);
        draw_slice(&data, &phase)?;
        draw_legend(&side, &phase_legend)?;
        let rows = rest.split_evenly((3, 1));
        for ((area, panel), legend) in rows.iter().zip(&panels).zip(&legends) {
            let (data, side) = area.split_horizontally(data_w);
            draw_time_panel(&data, panel)?;
            draw_legend(&side, legend)?;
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
