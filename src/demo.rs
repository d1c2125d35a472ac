//! `hycbf demo`: the paper's two case studies end to end.
//!
//! Owns: the scenarios of the paper's figures (adaptive cruise control from dry road onto ice, and
//! the extended Dubins car from dry onto wet ground), running the three controllers from each,
//! the comparison table and the figures. Synthesis and storage come from the library and the
//! store; this module only orchestrates and reports.

use std::fmt::Write as _;
use std::path::Path;

use crate::figures::{self, SimulationPlan, SlicePlan};
use crate::filter::SafetyFilter;
use crate::plot::{self, Curve, Layer, Slice};
use crate::spec::Automaton;
use crate::synthesis::Synthesis;
use crate::synthesis::{GridKey, GridKind};
use crate::wire::{self, ControllerDoc, SimulateRequest, SimulateResponse};

/// The ACC example (`crate::examples::ACC`).
pub const ACC_SPEC: &str = crate::examples::ACC;
/// The Dubins example (`crate::examples::DUBINS`).
pub const DUBINS_SPEC: &str = crate::examples::DUBINS;

/// The ACC scenario: on dry road at p = 0, faster than the lead car, nominally cruising to 30 m/s;
/// ice from p = 100 m. Stops at p = 150 m.
pub fn acc_scenario(controller: ControllerDoc) -> SimulateRequest {
    SimulateRequest {
        mode: "dry".into(),
        state: vec![0.0, 22.0, 85.0],
        controller,
        nominal: vec!["m*(30 - v)".into()],
        dt: 0.05,
        t_end: 30.0,
        stop: Some("p - 150".into()),
    }
}

/// The Dubins scenario: on dry ground between the obstacles at 3.9 m/s, heading down towards the
/// wet ground and the second obstacle, nominally steering for (18, 5) and cruising at 3 m/s.
pub fn dubins_scenario(controller: ControllerDoc) -> SimulateRequest {
    SimulateRequest {
        mode: "dry".into(),
        state: vec![7.0, 10.0, -1.2, 3.9],
        controller,
        nominal: vec![
            "2*atan2(sin(atan2(5 - y, 18 - x) - theta), cos(atan2(5 - y, 18 - x) - theta))".into(),
            "3 - v".into(),
        ],
        dt: 0.02,
        t_end: 20.0,
        stop: Some("x - 16".into()),
    }
}

/// One row of the comparison table.
#[derive(Debug, Clone)]
pub struct Row {
    pub case: &'static str,
    pub controller: ControllerDoc,
    /// `None` where the controller does not apply (the table says why).
    pub result: Option<SimulateResponse>,
    pub note: Option<String>,
}

fn controller_name(c: ControllerDoc) -> &'static str {
    match c {
        ControllerDoc::SwitchAware => "switch-aware",
        ControllerDoc::SwitchUnaware => "switch-unaware",
        ControllerDoc::Global => "global",
    }
}

/// Each controller's colour in the comparison figures, apart from the sets' palette.
fn controller_colour(c: ControllerDoc) -> plotters::style::RGBColor {
    match c {
        ControllerDoc::SwitchAware => plotters::style::RGBColor(0, 0, 0),
        ControllerDoc::SwitchUnaware => plot::SWITCH_COLOUR,
        ControllerDoc::Global => plotters::style::RGBColor(117, 62, 170),
    }
}

const CONTROLLERS: [ControllerDoc; 3] =
    [ControllerDoc::SwitchAware, ControllerDoc::SwitchUnaware, ControllerDoc::Global];

/// Runs the three controllers of one case.
pub fn run_case(
    case: &'static str,
    filter: &SafetyFilter,
    scenario: fn(ControllerDoc) -> SimulateRequest,
) -> Result<Vec<Row>, String> {
    CONTROLLERS
        .iter()
        .map(|&c| {
            if c == ControllerDoc::Global && !filter.has_global() {
                return Ok(Row {
                    case,
                    controller: c,
                    result: None,
                    note: Some("no global CBF: the modes' safe regions differ, so none exists".into()),
                });
            }
            let r = wire::simulate(filter, &scenario(c)).map_err(|e| format!("{case} {}: {e}", controller_name(c)))?;
            Ok(Row { case, controller: c, result: Some(r), note: None })
        })
        .collect()
}

/// The comparison table, as text.
pub fn table(rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<8} {:<15} {:>10} {:>9} {:>9} {:>10} {:>8} {:>10}",
        "case", "controller", "min c(x)", "violated", "speed@sw", "h_next@sw", "in S", "t goal [s]"
    );
    for r in rows {
        match &r.result {
            None => {
                let _ = writeln!(
                    s,
                    "{:<8} {:<15} {}",
                    r.case,
                    controller_name(r.controller),
                    r.note.as_deref().unwrap_or("")
                );
            }
            Some(res) => {
                let sw = res.switches.first();
                let speed = sw.map(|s| format!("{:.2}", *s.state.last().unwrap_or(&f64::NAN))).unwrap_or("-".into());
                let speed = if r.case == "acc" {
                    sw.map(|s| format!("{:.2}", s.state[1])).unwrap_or("-".into())
                } else {
                    speed
                };
                let h_next = sw.map(|s| format!("{:.3}", s.h_next)).unwrap_or("-".into());
                let in_s = sw.map(|s| if s.in_safe_switching_set { "yes" } else { "no" }).unwrap_or("-");
                let goal =
                    if res.metrics.stopped { format!("{:.2}", res.metrics.t_final) } else { "not reached".into() };
                let _ = writeln!(
                    s,
                    "{:<8} {:<15} {:>10.3} {:>9} {:>9} {:>10} {:>8} {:>10}",
                    r.case,
                    controller_name(r.controller),
                    res.metrics.min_constraint.unwrap_or(f64::NAN),
                    if res.metrics.violated { "YES" } else { "no" },
                    speed,
                    h_next,
                    in_s,
                    goal
                );
            }
        }
    }
    s
}

/// Writes the figures of one case into `dir`; returns the files written.
pub fn figures(
    case: &str,
    aut: &Automaton,
    synthesis: &Synthesis,
    rows: &[Row],
    plane: (usize, usize),
    dir: &Path,
) -> Result<Vec<String>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let units = |n: &str| aut.units.get(n).cloned();
    let mut written = Vec::new();
    let first = rows.iter().find_map(|r| r.result.as_ref()).ok_or("no simulation to plot")?;
    // The slice through the scenario's starting state (or, for ACC, just before the guard).
    let x0 = &first.trajectory.x[0];
    let mut at: Vec<Option<f64>> = x0.iter().map(|&v| Some(v)).collect();
    at[plane.0] = None;
    at[plane.1] = None;
    if case == "acc" {
        at[0] = Some(96.0);
    }
    let slice = Slice::new(&aut.grid, plane.0, plane.1, &at);
    let mut layers = vec![
        Layer { label: format!("{} local", aut.modes[0].name), values: &synthesis.modes[0].local },
        Layer { label: format!("{} safe (C*)", aut.modes[0].name), values: &synthesis.modes[0].safe },
    ];
    if aut.modes.len() > 1 {
        layers.push(Layer { label: format!("{} local", aut.modes[1].name), values: &synthesis.modes[1].local });
    }
    if let Some(t) = synthesis.transitions.first() {
        layers.push(Layer { label: "unsafe switching".into(), values: &t.unsafe_switching });
    }
    let curves: Vec<Curve> = rows
        .iter()
        .filter_map(|r| {
            r.result.as_ref().map(|res| Curve {
                colour: Some(controller_colour(r.controller)),
                ..Curve::line(
                    controller_name(r.controller),
                    res.trajectory.x.iter().map(|x| (x[plane.0], x[plane.1])).collect(),
                    res.switches.iter().map(|s| (s.state[plane.0], s.state[plane.1])).collect(),
                )
            })
        })
        .collect();
    let svg = plot::slice_svg(
        &format!("{case}: trajectories over the safe sets"),
        &aut.grid,
        &aut.states,
        &units,
        &slice,
        &layers,
        &curves,
        (900, 650),
    )?;
    let mut write = |name: String, svg: String| -> Result<(), String> {
        let file = dir.join(name);
        std::fs::write(&file, svg).map_err(|e| format!("cannot write {}: {e}", file.display()))?;
        written.push(file.display().to_string());
        Ok(())
    };
    write(format!("{case}-phase.svg"), svg)?;

    // The sets on the same slice, through the figure the API's plot.svg draws.
    let mut keys =
        vec![GridKey::mode(&aut.modes[0].name, GridKind::Local), GridKey::mode(&aut.modes[0].name, GridKind::Safe)];
    if aut.modes.len() > 1 {
        keys.push(GridKey::mode(&aut.modes[1].name, GridKind::Local));
    }
    if let Some(t) = aut.transitions.first() {
        keys.push(GridKey::transition(&aut.modes[t.from].name, &aut.modes[t.to].name, GridKind::UnsafeSwitching));
    }
    let values = keys
        .iter()
        .map(|k| figures::synthesis_grid(aut, synthesis, k).ok_or_else(|| format!("no grid {}", k.file_stem())))
        .collect::<Result<Vec<_>, _>>()?;
    let sets = SlicePlan { grids: keys, x: plane.0, y: plane.1, at: at.clone(), size: (900, 650) };
    write(format!("{case}-sets.svg"), figures::slice_figure(aut, &sets, &values).map_err(|e| e.to_string())?)?;

    // One simulation figure per controller, as `POST .../simulate?format=svg` draws it.
    let sim_plan = SimulationPlan { x: plane.0, y: plane.1, size: figures::SIMULATION_SIZE };
    for r in rows {
        let Some(res) = &r.result else { continue };
        let safe: Vec<(usize, &[f32])> =
            figures::visited_modes(aut, res).into_iter().map(|q| (q, synthesis.modes[q].safe.as_slice())).collect();
        let svg = figures::simulation_figure(aut, &sim_plan, res, &safe).map_err(|e| e.to_string())?;
        write(format!("{case}-{}.svg", controller_name(r.controller)), svg)?;
    }

    // Constraint and CBF against time, switch times marked.
    let constraint = aut.modes[0].constraint.as_ref();
    if let Some(c) = constraint {
        let series: Vec<(String, Vec<(f64, f64)>)> = rows
            .iter()
            .filter_map(|r| {
                r.result.as_ref().map(|res| {
                    (
                        controller_name(r.controller).to_string(),
                        res.trajectory.t.iter().zip(&res.trajectory.x).map(|(&t, x)| (t, c.eval(x))).collect(),
                    )
                })
            })
            .collect();
        let marks: Vec<f64> =
            rows.iter().filter_map(|r| r.result.as_ref()).flat_map(|r| r.switches.iter().map(|s| s.t)).collect();
        let svg = plot::time_series_svg(
            &format!("{case}: safety constraint c(x) = {} (switches marked)", c.source()),
            "c(x)",
            &series,
            &marks,
            true,
            (900, 420),
        )?;
        write(format!("{case}-constraint.svg"), svg)?;
    }
    Ok(written)
}

/// The whole demo: obtains each case's synthesis through `obtain` (the command line stores it in
/// SQLite like a POST would), simulates the three controllers, prints the table and writes the
/// figures into `out`. Returns the text it printed.
pub fn run_with(obtain: &mut dyn FnMut(&Automaton) -> Result<Synthesis, String>, out: &Path) -> Result<String, String> {
    let mut text = String::new();
    let mut rows = Vec::new();
    let mut files = Vec::new();
    for (case, spec, scenario, plane) in [
        ("acc", ACC_SPEC, acc_scenario as fn(ControllerDoc) -> SimulateRequest, (1usize, 2usize)),
        ("dubins", DUBINS_SPEC, dubins_scenario as fn(ControllerDoc) -> SimulateRequest, (0, 1)),
    ] {
        let aut = Automaton::from_json(spec.as_bytes()).map_err(|e| format!("{case}: {e}"))?;
        let synthesis = obtain(&aut)?;
        let checks = &synthesis.report.theorem2;
        let _ = writeln!(
            text,
            "{case}: {} grid points, synthesis {:.1} s, Theorem 2 {}",
            synthesis.report.grid_points,
            synthesis.report.seconds,
            if checks.holds { "holds" } else { "does not hold on every node (see the report)" }
        );
        let filter = SafetyFilter::new(aut.clone(), &synthesis);
        let case_rows = run_case(if case == "acc" { "acc" } else { "dubins" }, &filter, scenario)?;
        files.extend(figures(case, &aut, &synthesis, &case_rows, plane, out)?);
        rows.extend(case_rows);
    }
    let _ = writeln!(text, "\n{}", table(&rows));
    let _ = writeln!(text, "figures written to {}:", out.display());
    for f in files {
        let _ = writeln!(text, "  {f}");
    }
    Ok(text)
}
