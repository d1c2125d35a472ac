//! `hycbf demo`: the paper's two case studies end to end, and a third beyond the paper.
//!
//! Owns: the case studies (`CASES`: adaptive cruise control from dry road onto ice, and the
//! extended Dubins car from dry onto wet ground, each with the scenario of the paper's figures;
//! the ring road of asphalt, gravel and ice, a cycle, under chained semantics and under the
//! paper's, where the paper's crashes at the second switch),
//! running the three controllers from each scenario, the figures and the reports it writes, and
//! the text it prints. Synthesis and storage come from the library and the store, the table and
//! its wording from `comparison`; this module only orchestrates. A new case study is one entry of
//! `CASES`.

use std::fmt::Write as _;
use std::path::Path;

use crate::comparison;
pub use crate::comparison::{controller_name, Quantity, Row};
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
/// The ring road (`crate::examples::RING`).
pub const RING_SPEC: &str = crate::examples::RING;

/// The ring road under the paper's semantics (Algorithm 1: each transition against the next
/// mode's local set), for the comparison.
pub fn ring_paper_spec() -> String {
    with_semantics(RING_SPEC, "paper")
}

/// `spec` with its `semantics` set.
fn with_semantics(spec: &str, semantics: &str) -> String {
    match serde_json::from_str::<serde_json::Value>(spec) {
        Ok(mut doc) => {
            doc["semantics"] = semantics.into();
            doc.to_string()
        }
        Err(_) => spec.to_string(),
    }
}

/// The ring scenario: on asphalt at 28 m/s, nominally cruising at 28 m/s all the way round. The
/// gravel (from s = 200 m, entered 10% slower) allows 20 m/s and the ice (from s = 240 m) 10 m/s;
/// 25 s is more than a lap: four switches.
pub fn ring_scenario(controller: ControllerDoc) -> SimulateRequest {
    SimulateRequest {
        mode: "asphalt".into(),
        state: vec![20.0, 28.0],
        controller,
        nominal: vec!["2*(28 - v)".into()],
        dt: 0.05,
        t_end: 25.0,
        stop: None,
    }
}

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

/// A case study of the demo: its spec, its scenario, the plane of its figures and the state the
/// table reports as the speed at the switch.
#[derive(Debug, Clone, Copy)]
pub struct Case {
    /// The short name in the table and in file names (`acc-phase.svg`).
    pub name: &'static str,
    /// What it is, in a few words, for the demo's narration.
    pub title: &'static str,
    pub spec: &'static str,
    pub scenario: fn(ControllerDoc) -> SimulateRequest,
    /// The two states the figures plot.
    pub plane: (usize, usize),
    /// The state `speed@sw` shows.
    pub speed: &'static str,
    /// The scenario in words, as the dashboard shows it beside the start it fills in.
    pub scenario_words: &'static str,
    /// The spec's `semantics` replaced (`"paper"`), or as written.
    pub semantics: Option<&'static str>,
}

impl Case {
    /// The case's automaton: its spec, with `semantics` where the case sets it.
    pub fn automaton(&self) -> Result<Automaton, crate::spec::SpecError> {
        match self.semantics {
            None => Automaton::from_json(self.spec.as_bytes()),
            Some(s) => Automaton::from_json(with_semantics(self.spec, s).as_bytes()),
        }
    }
}

const RING_WORDS: &str = "On asphalt at s = 20 m, 28 m/s, nominally cruising at 28 m/s round the 300 m ring: gravel \
                          from s = 200 m (entered 10% slower, grip for 20 m/s), ice from s = 240 m (10 m/s), then \
                          asphalt again; 25 s is more than a lap.";

/// The case studies, in the order the demo runs them.
pub const CASES: &[Case] = &[
    Case {
        name: "acc",
        title: "adaptive cruise control, from dry road onto ice at p = 100 m",
        spec: ACC_SPEC,
        scenario: acc_scenario,
        plane: (1, 2),
        speed: "v",
        scenario_words: "On dry road at p = 0 m, 22 m/s, 85 m behind the lead car, nominally speeding up to 30 m/s; \
                         ice from p = 100 m; the run stops at p = 150 m.",
        semantics: None,
    },
    Case {
        name: "dubins",
        title: "an extended Dubins car, from dry onto wet ground at x = 8 m, between two obstacles",
        spec: DUBINS_SPEC,
        scenario: dubins_scenario,
        plane: (0, 1),
        speed: "v",
        scenario_words: "On dry ground at (7, 10) between the obstacles at 3.9 m/s, heading down towards the wet \
                         ground (x >= 8) and the second obstacle, nominally steering for (18, 5) at 3 m/s; the run \
                         stops at x = 16.",
        semantics: None,
    },
    Case {
        name: "ring",
        title: "a ring road of asphalt, gravel and ice (a cycle), chained semantics",
        spec: RING_SPEC,
        scenario: ring_scenario,
        plane: (0, 1),
        speed: "v",
        scenario_words: RING_WORDS,
        semantics: None,
    },
    Case {
        name: "ring-paper",
        title: "the same ring road under the paper's semantics (Algorithm 1)",
        spec: RING_SPEC,
        scenario: ring_scenario,
        plane: (0, 1),
        speed: "v",
        scenario_words: RING_WORDS,
        semantics: Some("paper"),
    },
];

/// The case studies' scenarios as the dashboard's simulation opens on them
/// (`/ui/example-scenarios.json`): per case the example's name, states and content id (so the page
/// knows which automaton it fits), the scenario in words, the plane of its figures, and the
/// simulate request.
pub fn scenarios_json() -> String {
    let list: Vec<serde_json::Value> = CASES
        .iter()
        .filter_map(|c| {
            let aut = c.automaton().ok()?;
            Some(serde_json::json!({
                "case": c.name,
                "name": aut.name,
                "automaton_id": aut.id(),
                "states": aut.states,
                "description": c.scenario_words,
                "plane": [&aut.states[c.plane.0], &aut.states[c.plane.1]],
                "request": (c.scenario)(ControllerDoc::SwitchAware),
            }))
        })
        .collect();
    serde_json::to_string_pretty(&list).unwrap_or_else(|_| "[]".into())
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

/// Runs the three controllers of one case (the rows' `speed` is left for the caller to name).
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
                    note: Some("no global CBF: the spec has no global_cbf".into()),
                    speed: None,
                });
            }
            let r = wire::simulate(filter, &scenario(c)).map_err(|e| format!("{case} {}: {e}", controller_name(c)))?;
            Ok(Row { case, controller: c, result: Some(r), note: None, speed: None })
        })
        .collect()
}

/// The comparison table, as text (`comparison::table`).
pub fn table(rows: &[Row]) -> String {
    comparison::table(rows)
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
    if aut.modes.len() > 2 {
        // A chain: the next mode's certified set too, which the first must land in.
        keys.push(GridKey::mode(&aut.modes[1].name, GridKind::Safe));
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
                figures::run_points(aut, u, &[plane.0, plane.1], |_, x| (x[plane.0], x[plane.1])),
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
                figures::run_points(aut, res, &[plane.0, plane.1], |_, x| (x[plane.0], x[plane.1])),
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
    let fixed = choice.describe(aut);
    let subtitle = if fixed.is_empty() {
        "crosses mark the switches".to_string()
    } else {
        format!("sets sliced at {at}{fixed}; crosses mark the switches")
    };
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

    // Constraint (of the mode in force) against time, the band where it is violated, switch
    // times marked.
    if let Some(c) = aut.modes[0].constraint.as_ref() {
        let constraint =
            |mode: &str| aut.modes.iter().find(|m| m.name == mode).and_then(|m| m.constraint.as_ref()).unwrap_or(c);
        let along = |res: &SimulateResponse| -> Vec<(f64, f64)> {
            let tr = &res.trajectory;
            tr.t.iter().zip(&tr.x).zip(&tr.mode).map(|((&t, x), q)| (t, constraint(q).eval(x))).collect()
        };
        let same = aut.modes.iter().all(|m| m.constraint.as_ref().is_none_or(|d| d.source() == c.source()));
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
        let subtitle = if same {
            format!("c(x) = {}", c.source())
        } else {
            "c(x): the constraint of the mode in force".to_string()
        };
        write(format!("{case}-constraint.svg"), plot::time_series_svg(&title, &subtitle, &panel, (900, 440))?)?;
    }
    Ok(written)
}

/// The whole demo: obtains each case's synthesis through `obtain` (the command line stores it in
/// SQLite like a POST would), simulates the three controllers, writes the figures and each case's
/// synthesis report (`CASE-report.json`) into `out`, and returns the text to print: the table,
/// what its columns mean, one sentence per case, and where the files went.
pub fn run_with(obtain: &mut dyn FnMut(&Automaton) -> Result<Synthesis, String>, out: &Path) -> Result<String, String> {
    let mut text = String::new();
    let mut rows = Vec::new();
    let mut files = Vec::new();
    let mut reports = Vec::new();
    for case in CASES {
        let aut = case.automaton().map_err(|e| format!("{}: {e}", case.name))?;
        let synthesis = obtain(&aut)?;
        let checks = &synthesis.report.theorem2;
        let _ = writeln!(
            text,
            "{}: {} ({} grid points), synthesis {:.1} s, Theorem 2 {}",
            case.name,
            case.title,
            crate::human::thousands(synthesis.report.grid_points as u128),
            synthesis.report.seconds,
            if checks.holds {
                "holds".to_string()
            } else {
                format!(
                    "does not hold on every node (see {})",
                    out.join(format!("{}-report.json", case.name)).display()
                )
            }
        );
        if let Some(chain) = &synthesis.report.chain {
            let how = if chain.cyclic {
                format!("a cycle, fixed point after {} rounds", chain.rounds.len())
            } else {
                format!("{} wave(s) of solves", chain.order.len())
            };
            let _ = writeln!(text, "  chained semantics ({how})");
        } else if aut.transitions.len() > 1 {
            // Theorem 2's switching condition asks for one safe switch; the guard nodes of a C*_q
            // that land outside the next C*_q' are what decide a second switch.
            let outside: usize =
                synthesis.report.theorem2.switching.iter().map(|c| c.safe_from_in_guard - c.safe_both_in_guard).sum();
            let _ = writeln!(
                text,
                "  the paper's semantics: {outside} guard nodes of a C*_q land outside the next mode's C*_q'"
            );
        }
        let filter = SafetyFilter::new(aut.clone(), &synthesis);
        let speed = aut.states.iter().position(|s| s == case.speed).map(|axis| Quantity {
            axis,
            name: case.speed.to_string(),
            unit: aut.units.get(case.speed).cloned(),
        });
        let mut case_rows = run_case(case.name, &filter, case.scenario)?;
        case_rows.iter_mut().for_each(|r| r.speed = speed.clone());
        let (name, plane) = (case.name, case.plane);
        let unfiltered = wire::simulate(&filter, &(case.scenario)(ControllerDoc::None))
            .map_err(|e| format!("{name} unfiltered: {e}"))?;
        files.extend(figures(name, &aut, &synthesis, &case_rows, Some(&unfiltered), plane, out)?);
        reports.push(write_report(case.name, &synthesis, out)?);
        rows.extend(case_rows);
    }
    let _ = writeln!(text, "\n{}", comparison::table(&rows));
    let _ = writeln!(text, "{}", comparison::legend());
    let _ = writeln!(text, "What the rows show:\n{}", comparison::summary(&rows));
    let _ = writeln!(text, "The synthesis reports (set volumes, Theorem 2's checks, how each solve stopped):");
    for f in reports {
        let _ = writeln!(text, "  {f}");
    }
    let _ = writeln!(text, "The figures (SVG: the sets with the trajectories, each controller's run, c(x) over time):");
    for f in files {
        let _ = writeln!(text, "  {f}");
    }
    Ok(text)
}

/// Writes a case's synthesis report as `CASE-report.json` into `dir`; returns the file's path.
fn write_report(case: &str, synthesis: &Synthesis, dir: &Path) -> Result<String, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let file = dir.join(format!("{case}-report.json"));
    let json = serde_json::to_string_pretty(&synthesis.report).map_err(|e| format!("cannot write a report: {e}"))?;
    std::fs::write(&file, json + "\n").map_err(|e| format!("cannot write {}: {e}", file.display()))?;
    Ok(file.display().to_string())
}
