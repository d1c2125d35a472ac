//! The regions behind a slice: where each mode's guard holds, and where the constraint is
//! violated.
//!
//! Owns: turning an automaton's guards and constraints into `plot::Region`s on a slice: for each
//! transition out of the figure's modes, the region where its guard holds (filled in a pale tint
//! of the mode it enters, its edge, the guard's zero level, dashed), then the region where the
//! constraint of the mode in force is negative (red). The mode in force at a point is the one a
//! guard that holds there leads to, else the figure's first mode. It must not draw or choose
//! the slice.

use crate::grid::MAX_AXES;
use crate::plot::{mode_tint, Region, GUARD_EDGE, VIOLATED_EDGE, VIOLATED_FILL};
use crate::sets::ImplicitSet;
use crate::spec::Automaton;

use super::slicing::SliceChoice;

/// The most mode regions one figure shades (one legend entry each).
const MAX_MODE_REGIONS: usize = 4;
/// The longest guard or constraint written out in a legend note.
const MAX_NOTE_CHARS: usize = 34;

/// A state on the slice, without allocating: the fixed axes at their nodes, `(x, y)` in the plane.
#[derive(Clone, Copy)]
struct Plane {
    state: [f64; MAX_AXES],
    n: usize,
    x: usize,
    y: usize,
}

impl Plane {
    fn new(aut: &Automaton, choice: &SliceChoice) -> Plane {
        let s = choice.state(aut, 0.0, 0.0);
        let mut state = [0f64; MAX_AXES];
        state[..s.len()].copy_from_slice(&s);
        Plane { state, n: s.len(), x: choice.slice.x, y: choice.slice.y }
    }

    fn at(mut self, x: f64, y: f64) -> ([f64; MAX_AXES], usize) {
        self.state[self.x] = x;
        self.state[self.y] = y;
        (self.state, self.n)
    }
}

/// The source of a set given by one expression, when it is short enough to write in a legend.
fn short_source(set: &ImplicitSet) -> Option<&str> {
    match set {
        ImplicitSet::Expr(e) if e.source().chars().count() <= MAX_NOTE_CHARS - 4 => Some(e.source()),
        _ => None,
    }
}

/// The regions behind a slice of `modes` (the figure's modes, the first in force where no guard
/// holds): each guard out of them, then where the constraint is violated.
pub fn regions<'a>(aut: &'a Automaton, modes: &[usize], choice: &SliceChoice) -> Vec<Region<'a>> {
    let plane = Plane::new(aut, choice);
    let outgoing: Vec<usize> = (0..aut.transitions.len())
        .filter(|&k| modes.contains(&aut.transitions[k].from))
        .take(MAX_MODE_REGIONS)
        .collect();
    let mut targets: Vec<usize> = Vec::new();
    let mut out: Vec<Region<'a>> = Vec::new();
    for &k in &outgoing {
        let t = &aut.transitions[k];
        let tint = match targets.iter().position(|&q| q == t.to) {
            Some(i) => i,
            None => {
                targets.push(t.to);
                targets.len() - 1
            }
        };
        let (from, to) = (&aut.modes[t.from].name, &aut.modes[t.to].name);
        let guard = &t.guard;
        out.push(Region {
            label: format!("{to}: guard {from} → {to} holds"),
            note: short_source(guard).map(|s| format!("{s} ≥ 0")),
            value: Box::new(move |x, y| {
                let (s, n) = plane.at(x, y);
                guard.value(&s[..n])
            }),
            fill: mode_tint(tint),
            edge: GUARD_EDGE,
            dashed: true,
        });
    }
    let Some(&base) = modes.first() else { return out };
    let constraints: Vec<_> = aut.modes.iter().map(|m| m.constraint.as_ref()).collect();
    if constraints.iter().all(Option::is_none) {
        return out;
    }
    // One expression everywhere: write it; else say it is each mode's own.
    let sources: Vec<&str> = constraints.iter().flatten().map(|c| c.source()).collect();
    let note = match sources.first() {
        Some(s) if sources.iter().all(|o| o == s) && s.chars().count() <= MAX_NOTE_CHARS - 4 => format!("{s} < 0"),
        Some(_) if sources.iter().all(|o| o == &sources[0]) => "constraint < 0".to_string(),
        _ => "the mode's constraint < 0".to_string(),
    };
    let violated = move |x: f64, y: f64| -> f64 {
        let (s, n) = plane.at(x, y);
        let state = &s[..n];
        let in_force = outgoing
            .iter()
            .map(|&k| &aut.transitions[k])
            .find(|t| t.guard.value(state) >= 0.0)
            .map(|t| t.to)
            .unwrap_or(base);
        match &aut.modes[in_force].constraint {
            Some(c) => -c.eval(state),
            None => -1.0,
        }
    };
    out.push(Region {
        label: "constraint violated".into(),
        note: Some(note),
        value: Box::new(violated),
        fill: VIOLATED_FILL,
        edge: VIOLATED_EDGE,
        dashed: false,
    });
    out
}
