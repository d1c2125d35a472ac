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
use crate::plot::{self, Curve, Layer, Series, SliceView, TimePanel};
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
        ControllerDoc::None => "unfiltered",
    }
}

/// Each controller's colour in the comparison figures, apart from the sets' palette.
fn controller_colour(c: ControllerDoc) -> plotters::style::RGBColor {
    match c {
        ControllerDoc::SwitchAware => plotters::style::RGBColor(0, 0, 0),
        ControllerDoc::SwitchUnaware => plot::SWITCH_COLOUR,
        ControllerDoc::Global => plotters::style::RGBColor(117, 62, 170),
        ControllerDoc::None => plot::UNFILTERED_COLOUR,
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

/// Writes the figures of one case into `dir`; returns the files written. `unfiltered` is the
/// scenario's nominal controller run without a filter, drawn in grey beside the filtered runs.
pub fn figures(
    case: &str,
    aut: &Automaton,
    synthesis: &Synthesis,
    rows: &[Row],
    unfiltered: Option<&SimulateResponse>,
    plane: (usize, usize),
    dir: &Path,
) -> Result<Vec<String>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let mut written = Vec::new();
    let mut write = |name: String, svg: String| -> Result<(), String> {
        let file = dir.join(name);
        std::fs::write(&file, svg).map_err(|e| format!("cannot write {}: {e}", file.display()))?;
        written.push(file.display().to_string());
        Ok(())
    };
    let grid =
        |k: &GridKey| figures::synthesis_grid(aut, synthesis, k).ok_or_else(|| format!("no grid {}", k.file_stem()));
    let first = rows.iter().find_map(|r| r.result.as_ref()).ok_or("no simulation to plot")?;

    // The sets that tell the story: the first mode's local and certified sets, the next mode's
    // local set, and where switching into it is unsafe.
    let mut keys =
        vec![GridKey::mode(&aut.modes[0].name, GridKind::Local), GridKey::mode(&aut.modes[0].name, GridKind::Safe)];
    if aut.modes.len() > 1 {
        keys.push(GridKey::mode(&aut.modes[1].name, GridKind::Local));
    }
    if let Some(t) = aut.transitions.first() {
        keys.push(GridKey::transition(&aut.modes[t.from].name, &aut.modes[t.to].name, GridKind::UnsafeSwitching));
    }
    let values = keys.iter().map(grid).collect::<Result<Vec<_>, _>>()?;

    // Every controller's run and the unfiltered one over those sets, cut where the first run
    // (switch-aware) switches.
    let none = vec![None; aut.states.len()];
    let (choice, when) = figures::run_cut(aut, plane.0, plane.1, &none, first);
    let labels = |k: &GridKey| match (k.kind, &k.to) {
        (GridKind::Local, _) => format!("{} local", k.mode),
        (GridKind::Safe, _) => format!("{} safe (C*)", k.mode),
        (_, Some(to)) => format!("unsafe switching {} → {to}", k.mode),
        _ => k.file_stem(),
    };
    let layers: Vec<Layer> = keys
        .iter()
        .zip(&values)
        .map(|(k, v)| Layer { label: labels(k), values: v, hatched: k.kind == GridKind::UnsafeSwitching })
        .collect();
    let regions = figures::regions(aut, &[0], &choice);
    let mut curves: Vec<Curve> = unfiltered
        .map(|u| Curve {
            colour: Some(plot::UNFILTERED_COLOUR),
            ..Curve::line(
                "unfiltered nominal",
                u.trajectory.x.iter().map(|x| (x[plane.0], x[plane.1])).collect(),
                u.switches.iter().map(|s| (s.state[plane.0], s.state[plane.1])).collect(),
            )
        })
        .into_iter()
        .collect();
    curves.extend(rows.iter().filter_map(|r| {
        r.result.as_ref().map(|res| Curve {
            colour: Some(controller_colour(r.controller)),
            ..Curve::line(
                controller_name(r.controller),
                res.trajectory.x.iter().map(|x| (x[plane.0], x[plane.1])).collect(),
                res.switches.iter().map(|s| (s.state[plane.0], s.state[plane.1])).collect(),
            )
        })
    }));
    let view = SliceView {
        title: None,
        grid: &aut.grid,
        slice: &choice.slice,
        x_label: figures::state_label(aut, plane.0),
        y_label: figures::state_label(aut, plane.1),
        regions: &regions,
        layers: &layers,
        curves: &curves,
        fit: true,
        same_scale: figures::same_unit(aut, plane.0, plane.1),
    };
    let at = if when.is_empty() { String::new() } else { format!("{when} of the switch-aware run: ") };
    let subtitle = format!("sets sliced at {at}{}; crosses mark the switches", choice.describe(aut));
    let title = format!("{case}: trajectories over the sets");
    write(format!("{case}-phase.svg"), plot::slice_svg(&title, &subtitle, &view, (900, 680))?)?;

    // The sets alone, through the figure the API's plot.svg draws (cut at the guard, or where
    // the unsafe switching set is largest).
    let sets = SlicePlan { grids: keys, x: plane.0, y: plane.1, at: none.clone(), size: (900, 650) };
    let refs: Vec<&[f32]> = values.to_vec();
    write(format!("{case}-sets.svg"), figures::slice_figure(aut, &sets, &refs).map_err(|e| e.to_string())?)?;

    // One simulation figure per controller, as `POST .../simulate?format=svg` draws it.
    let sim_plan = SimulationPlan { x: plane.0, y: plane.1, at: none, size: figures::SIMULATION_SIZE };
    for r in rows {
        let Some(res) = &r.result else { continue };
        let keys = figures::simulation_grids(aut, res);
        let values = keys.iter().map(grid).collect::<Result<Vec<_>, _>>()?;
        let grids: Vec<(GridKey, &[f32])> = keys.into_iter().zip(values).collect();
        let svg = figures::simulation_figure(aut, &sim_plan, res, unfiltered, &grids).map_err(|e| e.to_string())?;
        write(format!("{case}-{}.svg", controller_name(r.controller)), svg)?;
    }

    // Constraint against time, the band where it is violated, switch times marked.
    if let Some(c) = aut.modes[0].constraint.as_ref() {
        let along = |res: &SimulateResponse| -> Vec<(f64, f64)> {
            res.trajectory.t.iter().zip(&res.trajectory.x).map(|(&t, x)| (t, c.eval(x))).collect()
        };
        let mut series: Vec<Series> = unfiltered
            .map(|u| Series {
                label: "unfiltered nominal".into(),
                points: along(u),
                colour: plot::UNFILTERED_COLOUR,
                dashed: false,
            })
            .into_iter()
            .collect();
        series.extend(rows.iter().filter_map(|r| {
            r.result.as_ref().map(|res| Series {
                label: controller_name(r.controller).to_string(),
                points: along(res),
                colour: controller_colour(r.controller),
                dashed: false,
            })
        }));
        let marks: Vec<f64> =
            rows.iter().filter_map(|r| r.result.as_ref()).flat_map(|r| r.switches.iter().map(|s| s.t)).collect();
        let panel = TimePanel {
            title: None,
            y_label: "c(x)",
            series: &series,
            marks: &marks,
            zero_line: true,
            negative: Some("constraint violated (c < 0)"),
        };
        let title = format!("{case}: the safety constraint against time, switches marked");
        let subtitle = format!("c(x) = {}", c.source());
        write(format!("{case}-constraint.svg"), plot::time_series_svg(&title, &subtitle, &panel, (900, 440))?)?;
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
        let unfiltered =
            wire::simulate(&filter, &scenario(ControllerDoc::None)).map_err(|e| format!("{case} unfiltered: {e}"))?;
        files.extend(figures(case, &aut, &synthesis, &case_rows, Some(&unfiltered), plane, out)?);
        rows.extend(case_rows);
    }
    let _ = writeln!(text, "\n{}", table(&rows));
    let _ = writeln!(text, "figures written to {}:", out.display());
    for f in files {
        let _ = writeln!(text, "  {f}");
    }
    Ok(text)
}
