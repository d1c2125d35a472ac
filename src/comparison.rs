//! The comparison of controllers on the case studies, as `hycbf demo` prints it: a table with one
//! row per controller run, what each column means, and one sentence per case saying what its rows
//! show.
//!
//! Owns: the columns (each defined once in `COLUMNS`, with its header, width, meaning and cell), the
//! rows' shape, and the wording of the explanation and of the sentences, all computed from the
//! runs. It must not simulate or draw: `demo` runs the controllers and writes the figures. A new
//! column is one entry of `COLUMNS`; a new case or controller is new rows, nothing here.

use std::fmt::Write as _;

use crate::wire::{ControllerDoc, SimulateResponse, SwitchDoc};

/// The state a column reports at the switch (the speed), by its index in the automaton's states.
#[derive(Debug, Clone, PartialEq)]
pub struct Quantity {
    pub axis: usize,
    pub name: String,
    pub unit: Option<String>,
}

/// One row of the comparison table: one controller run on one case.
#[derive(Debug, Clone)]
pub struct Row {
    pub case: &'static str,
    pub controller: ControllerDoc,
    /// `None` where the controller does not apply (`note` says why).
    pub result: Option<SimulateResponse>,
    pub note: Option<String>,
    /// What `speed@sw` shows.
    pub speed: Option<Quantity>,
}

/// A controller's name in the table, the figures and the sentences.
pub fn controller_name(c: ControllerDoc) -> &'static str {
    match c {
        ControllerDoc::SwitchAware => "switch-aware",
        ControllerDoc::SwitchUnaware => "switch-unaware",
        ControllerDoc::Global => "global",
        ControllerDoc::None => "unfiltered",
    }
}

/// One column: its header, width, what it means, and its cell for a run that has a result.
struct Column {
    header: &'static str,
    width: usize,
    /// Left-aligned (names) or right-aligned (numbers).
    left: bool,
    means: &'static str,
    cell: fn(&Row, &SimulateResponse) -> String,
}

/// The switch a row shows: the first outside the safe switching set, else the first.
fn shown_switch(res: &SimulateResponse) -> Option<&SwitchDoc> {
    res.switches.iter().find(|s| !s.in_safe_switching_set).or(res.switches.first())
}

fn first_switch_state(res: &SimulateResponse) -> Option<&[f64]> {
    shown_switch(res).map(|s| s.state.as_slice())
}

const COLUMNS: &[Column] = &[
    Column { header: "case", width: 10, left: true, means: "the case study", cell: |r, _| r.case.to_string() },
    Column {
        header: "controller",
        width: 15,
        left: true,
        means: "switch-aware enforces the refined CBF of each switch ahead; switch-unaware only the current \
                mode's local CBF; global one CBF for every mode",
        cell: |r, _| controller_name(r.controller).to_string(),
    },
    Column {
        header: "min c(x)",
        width: 10,
        left: false,
        means: "the smallest value of the safety constraint c(x) (the mode's `constraint`) along the run; \
                below 0 the state was unsafe",
        cell: |_, res| res.metrics.min_constraint.map(|c| format!("{c:.3}")).unwrap_or("-".into()),
    },
    Column {
        header: "violated",
        width: 9,
        left: false,
        means: "YES when c(x) < 0 at some step",
        cell: |_, res| if res.metrics.violated { "YES".into() } else { "no".into() },
    },
    Column {
        header: "speed@sw",
        width: 9,
        left: false,
        means: "the speed when the mode switched (onto ice, onto wet ground; of several switches, the first \
                outside S, else the first); `-`: no switch",
        cell: |r, res| match (first_switch_state(res), &r.speed) {
            (Some(x), Some(q)) => x.get(q.axis).map(|v| format!("{v:.2}")).unwrap_or("-".into()),
            _ => "-".into(),
        },
    },
    Column {
        header: "h_next@sw",
        width: 10,
        left: false,
        means: "the next mode's local CBF at the switch: below 0 the switch landed outside C_q', where no \
                admissible control is guaranteed to keep the next mode safe",
        cell: |_, res| shown_switch(res).map(|s| format!("{:.3}", s.h_next)).unwrap_or("-".into()),
    },
    Column {
        header: "in S",
        width: 6,
        left: false,
        means: "whether the switch happened in the safe switching set S = Guard ∩ C_q ∩ C_q' (what the \
                switch-aware CBF is built to ensure); of several switches, how many were",
        cell: |_, res| match res.switches.as_slice() {
            [] => "-".into(),
            [s] if s.in_safe_switching_set => "yes".into(),
            [_] => "no".into(),
            all => format!("{}/{}", all.iter().filter(|s| s.in_safe_switching_set).count(), all.len()),
        },
    },
    Column {
        header: "infeasible",
        width: 10,
        left: false,
        means: "steps at which no admissible control met every enforced CBF condition: the filter then \
                applied the control that violates them least (a start or a path outside the certified set)",
        cell: |_, res| res.metrics.infeasible_steps.to_string(),
    },
    Column {
        header: "t goal [s]",
        width: 11,
        left: false,
        means: "when the run reached the scenario's goal (its `stop` expression); `not reached` when it ran \
                out of time or left the grid",
        cell: |_, res| {
            if res.metrics.stopped {
                format!("{:.2}", res.metrics.t_final)
            } else {
                "not reached".into()
            }
        },
    },
];

fn pad(s: &str, width: usize, left: bool) -> String {
    let n = s.chars().count();
    let fill = " ".repeat(width.saturating_sub(n));
    if left {
        format!("{s}{fill}")
    } else {
        format!("{fill}{s}")
    }
}

/// The comparison table, as text: a header line, then one line per row.
pub fn table(rows: &[Row]) -> String {
    let mut s = String::new();
    let header: Vec<String> = COLUMNS.iter().map(|c| pad(c.header, c.width, c.left)).collect();
    let _ = writeln!(s, "{}", header.join(" ").trim_end());
    for r in rows {
        let line: Vec<String> = match &r.result {
            Some(res) => COLUMNS.iter().map(|c| pad(&(c.cell)(r, res), c.width, c.left)).collect(),
            // A run that did not happen: its case and controller, then why.
            None => COLUMNS[..2]
                .iter()
                .map(|c| pad(&(c.cell)(r, &empty_response(r.controller)), c.width, c.left))
                .chain(std::iter::once(r.note.clone().unwrap_or_default()))
                .collect(),
        };
        let _ = writeln!(s, "{}", line.join(" ").trim_end());
    }
    s
}

/// A response with nothing in it, for the name columns of a run that did not happen.
fn empty_response(controller: ControllerDoc) -> SimulateResponse {
    SimulateResponse {
        controller,
        trajectory: crate::wire::TrajectoryDoc {
            t: Vec::new(),
            x: Vec::new(),
            u: Vec::new(),
            u_nom: Vec::new(),
            mode: Vec::new(),
            h: Vec::new(),
            active_cbf: Vec::new(),
        },
        switches: Vec::new(),
        metrics: crate::wire::MetricsDoc {
            min_constraint: None,
            min_cbf: 0.0,
            violated: false,
            t_final: 0.0,
            stopped: false,
            ended_by: None,
            infeasible_steps: 0,
        },
    }
}

/// What each column means, one line per column, for under the table.
pub fn legend() -> String {
    let mut s = String::from("The columns:\n");
    let width = COLUMNS.iter().map(|c| c.header.chars().count()).max().unwrap_or(0);
    for c in COLUMNS {
        let _ = writeln!(s, "  {}  {}", pad(c.header, width, true), c.means);
    }
    s
}

/// One sentence per case saying what its rows show, in the order the cases first appear: the
/// runs grouped by where they switched and whether they stayed safe.
pub fn summary(rows: &[Row]) -> String {
    let mut cases: Vec<&str> = Vec::new();
    for r in rows {
        if !cases.contains(&r.case) {
            cases.push(r.case);
        }
    }
    let mut s = String::new();
    for case in cases {
        let runs: Vec<&Row> = rows.iter().filter(|r| r.case == case).collect();
        // Groups of runs with the same outcome, in the order they first appear.
        let mut groups: Vec<(Outcome, Vec<&Row>)> = Vec::new();
        for r in &runs {
            let o = outcome(r);
            match groups.iter_mut().find(|(g, _)| *g == o) {
                Some((_, members)) => members.push(r),
                None => groups.push((o, vec![r])),
            }
        }
        let clauses: Vec<String> = groups.iter().map(|(o, members)| clause(*o, members)).collect();
        let _ = writeln!(s, "{case}: {}.", clauses.join("; "));
    }
    s
}

/// What a run came to: whether it ran, where it switched, whether it stayed safe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    NotRun,
    /// (switched inside the safe switching set: `None` when it never switched, violated)
    Ran(Option<bool>, bool),
}

fn outcome(r: &Row) -> Outcome {
    match &r.result {
        None => Outcome::NotRun,
        Some(res) => Outcome::Ran(shown_switch(res).map(|s| s.in_safe_switching_set), res.metrics.violated),
    }
}

/// "switch-aware (v = 18.08 m/s at the switch, goal at 7.28 s) and global (...) switch inside the
/// safe switching set and stay safe".
fn clause(o: Outcome, members: &[&Row]) -> String {
    let names: Vec<String> =
        members.iter().map(|r| format!("{}{}", controller_name(r.controller), details(r))).collect();
    let who = match names.len() {
        1 => names[0].clone(),
        n => format!("{} and {}", names[..n - 1].join(", "), names[n - 1]),
    };
    let (verb_s, stays, violates) =
        if members.len() == 1 { ("es", "stays", "violates") } else { ("", "stay", "violate") };
    match o {
        Outcome::NotRun => {
            let why = members.first().and_then(|r| r.note.as_deref()).unwrap_or("it does not apply");
            format!("{who} did not run ({why})")
        }
        Outcome::Ran(Some(true), false) => {
            format!("{who} switch{verb_s} inside the safe switching set and {stays} safe")
        }
        Outcome::Ran(Some(false), true) => {
            format!("{who} switch{verb_s} outside the safe switching set and {violates} the constraint")
        }
        Outcome::Ran(Some(false), false) => {
            format!("{who} switch{verb_s} outside the safe switching set yet {stays} safe")
        }
        Outcome::Ran(Some(true), true) => {
            format!("{who} switch{verb_s} inside the safe switching set yet {violates} the constraint")
        }
        Outcome::Ran(None, false) => format!("{who} never switch{verb_s} and {stays} safe"),
        Outcome::Ran(None, true) => format!("{who} never switch{verb_s} and {violates} the constraint"),
    }
}

/// " (v = 18.08 m/s, h_next = 6.73 at the switch; c(x) >= 5.39; goal at 7.28 s)".
fn details(r: &Row) -> String {
    let Some(res) = &r.result else { return String::new() };
    let mut parts = Vec::new();
    if let Some(sw) = shown_switch(res) {
        let which = match res.switches.iter().position(|s| std::ptr::eq(s, sw)) {
            Some(k) if res.switches.len() > 1 => format!(" {} of {}", k + 1, res.switches.len()),
            _ => String::new(),
        };
        let speed = r.speed.as_ref().and_then(|q| sw.state.get(q.axis).map(|v| (q, v))).map(|(q, v)| {
            let unit = q.unit.as_deref().map(|u| format!(" {u}")).unwrap_or_default();
            format!("{} = {v:.2}{unit}, ", q.name)
        });
        parts.push(format!("{}h_next = {:.2} at the switch{which}", speed.unwrap_or_default(), sw.h_next));
    }
    match res.metrics.min_constraint {
        Some(c) if res.metrics.violated => parts.push(format!("c(x) down to {c:.2}")),
        Some(c) => parts.push(format!("c(x) >= {c:.2}")),
        None => {}
    }
    parts.push(if res.metrics.stopped {
        format!("goal at {:.2} s", res.metrics.t_final)
    } else {
        "goal not reached".into()
    });
    format!(" ({})", parts.join("; "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::SwitchDoc;

    fn run(controller: ControllerDoc, min_c: f64, switch: Option<(f64, bool, f64)>, goal: Option<f64>) -> Row {
        let mut res = empty_response(controller);
        res.metrics.min_constraint = Some(min_c);
        res.metrics.violated = min_c < 0.0;
        if let Some((v, inside, h_next)) = switch {
            res.switches.push(SwitchDoc {
                t: 4.0,
                from: "dry".into(),
                to: "ice".into(),
                state: vec![100.0, v, 40.0],
                state_after: vec![100.0, v, 40.0],
                in_safe_switching_set: inside,
                h_next,
            });
        }
        res.metrics.stopped = goal.is_some();
        res.metrics.t_final = goal.unwrap_or(30.0);
        let speed = Some(Quantity { axis: 1, name: "v".into(), unit: Some("m/s".into()) });
        Row { case: "acc", controller, result: Some(res), note: None, speed }
    }

    #[test]
    fn the_table_has_one_line_per_run_and_the_legend_one_per_column() {
        let rows = vec![
            run(ControllerDoc::SwitchAware, 5.39, Some((18.08, true, 6.73)), Some(7.28)),
            run(ControllerDoc::SwitchUnaware, -4.5, Some((21.5, false, -3.25)), None),
            Row {
                case: "dubins",
                controller: ControllerDoc::Global,
                result: None,
                note: Some("no global CBF".into()),
                speed: None,
            },
        ];
        let t = table(&rows);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 4, "{t}");
        assert!(lines[0].starts_with("case       controller") && lines[0].ends_with("t goal [s]"), "{t}");
        assert!(lines[1].contains("5.390") && lines[1].contains("18.08") && lines[1].contains("yes"), "{t}");
        assert!(lines[2].contains("YES") && lines[2].contains("-3.250") && lines[2].contains("not reached"), "{t}");
        assert!(lines[3].starts_with("dubins     global") && lines[3].ends_with("no global CBF"), "{t}");
        let legend = legend();
        assert_eq!(legend.lines().count(), COLUMNS.len() + 1, "{legend}");
        for c in COLUMNS {
            assert!(legend.contains(c.header), "{legend}");
        }
    }

    #[test]
    fn the_summary_groups_the_runs_by_what_they_came_to() {
        let rows = vec![
            run(ControllerDoc::SwitchAware, 5.39, Some((18.08, true, 6.73)), Some(7.28)),
            run(ControllerDoc::SwitchUnaware, -0.94, Some((20.69, false, -15.19)), Some(6.87)),
            run(ControllerDoc::Global, 6.71, Some((19.53, true, 0.0)), Some(7.4)),
        ];
        assert_eq!(
            summary(&rows),
            "acc: switch-aware (v = 18.08 m/s, h_next = 6.73 at the switch; c(x) >= 5.39; goal at 7.28 s) and global \
             (v = 19.53 m/s, h_next = 0.00 at the switch; c(x) >= 6.71; goal at 7.40 s) switch inside the safe \
             switching set and stay safe; switch-unaware (v = 20.69 m/s, h_next = -15.19 at the switch; c(x) down \
             to -0.94; goal at 6.87 s) switches outside the safe switching set and violates the constraint.\n"
        );
        let rows = vec![
            run(ControllerDoc::SwitchAware, 1.0, None, None),
            Row {
                case: "dubins",
                controller: ControllerDoc::Global,
                result: None,
                note: Some("no global CBF".into()),
                speed: None,
            },
        ];
        assert_eq!(
            summary(&rows),
            "acc: switch-aware (c(x) >= 1.00; goal not reached) never switches and stays safe.\n\
             dubins: global did not run (no global CBF).\n"
        );
    }
}
