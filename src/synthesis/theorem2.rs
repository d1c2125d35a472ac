//! The three conditions of Theorem 2, checked on the grids a synthesis computed: every `C*_q` is
//! non-empty; every transition can be taken safely, landing in `C*_q'` after its reset (or is
//! never reached from `C*_q`); from every
//! state of `C*_q` some admissible control meets every constraint the filter enforces there.
//!
//! Owns: the checks and their counts. It must not change a grid.

use crate::filter::SafetyFilter;
use crate::sets::count_inside;
use crate::spec::Automaton;

use super::certificate::control_feasibility;
use super::grids::{ModeGrids, TransitionGrids};
use super::report::{FeasibilityCheck, GuardCheck, NonEmptyCheck, SwitchCheck, TheoremChecks};
use super::switching::unsafe_nodes_inside;

pub(super) fn theorem2_checks(
    aut: &Automaton,
    modes: &[ModeGrids],
    transitions: &[TransitionGrids],
    guards: &[Vec<f32>],
    landings: &[std::borrow::Cow<[f32]>],
) -> TheoremChecks {
    let nonempty: Vec<NonEmptyCheck> = aut
        .modes
        .iter()
        .enumerate()
        .map(|(q, m)| {
            let c = count_inside(&modes[q].safe);
            NonEmptyCheck { mode: m.name.clone(), holds: c > 0, safe_count: c }
        })
        .collect();
    let switching: Vec<SwitchCheck> = aut
        .transitions
        .iter()
        .enumerate()
        .map(|(k, t)| {
            // The next set where the switch lands (`C*_q'(R(x))`; `C*_q'` itself without a reset).
            let (sq, sn, g) = (&modes[t.from].safe, &landings[k], &guards[k]);
            let mut both = 0;
            let mut from = 0;
            for i in 0..g.len() {
                if g[i] >= 0.0 && sq[i] >= 0.0 {
                    from += 1;
                    if sn[i] >= 0.0 {
                        both += 1;
                    }
                }
            }
            SwitchCheck {
                from: aut.modes[t.from].name.clone(),
                to: aut.modes[t.to].name.clone(),
                holds: both > 0 || from == 0,
                safe_both_in_guard: both,
                safe_from_in_guard: from,
            }
        })
        .collect();
    let filter = SafetyFilter::from_grids(aut.clone(), modes, transitions, None);
    let feasibility: Vec<FeasibilityCheck> =
        (0..aut.modes.len()).map(|q| control_feasibility(&filter, q, &modes[q].safe)).collect();
    let guard_invariant: Vec<GuardCheck> = aut
        .transitions
        .iter()
        .enumerate()
        .map(|(k, t)| {
            let inside = unsafe_nodes_inside(&transitions[k].unsafe_switching, &transitions[k].refined);
            GuardCheck {
                from: aut.modes[t.from].name.clone(),
                to: aut.modes[t.to].name.clone(),
                holds: inside == 0,
                unsafe_nodes_inside: inside,
            }
        })
        .collect();
    let holds = nonempty.iter().all(|c| c.holds)
        && switching.iter().all(|c| c.holds)
        && feasibility.iter().all(|c| c.holds)
        && guard_invariant.iter().all(|c| c.holds);
    TheoremChecks { holds, nonempty_safe_sets: nonempty, switching, control_feasibility: feasibility, guard_invariant }
}
