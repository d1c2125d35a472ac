//! Where a figure cuts the state space: the nodes of the axes outside the plane.
//!
//! Owns: choosing, for each axis a figure does not draw, the node layer it is cut at, and saying
//! why in words. A value asked for (`at`) is snapped to its nearest node. Otherwise a slice of
//! grids is cut where the switch happens: on the first node layer inside the guard when the guard
//! depends on that axis (for the ACC example the guard p = 100 is a node layer, and the unsafe
//! switching set lives there), else where a listed unsafe switching set has the most nodes, else
//! at the middle of the axis. A simulation is cut at the state where it first switches (or where
//! it starts). It must not draw.

use crate::grid::MAX_AXES;
use crate::plot::{nearest_node, number, Slice};
use crate::spec::Automaton;
use crate::synthesis::{GridKey, GridKind};
use crate::wire::SimulateResponse;

/// Why an axis is cut where it is.
#[derive(Debug, Clone, PartialEq)]
pub enum Cut {
    /// Asked for: the value asked.
    Asked(f64),
    /// The first node layer inside the guard of `from -> to`.
    Guard { from: String, to: String },
    /// Where the grid named here has the most nodes inside.
    Largest(String),
    /// At a run's state (its first switch, or its start): the state's value.
    Run(f64),
    /// The middle node of the axis.
    Middle,
}

/// A slice and why each of its fixed axes is cut where it is (`None` for the plane's axes).
#[derive(Debug, Clone)]
pub struct SliceChoice {
    pub slice: Slice,
    pub cuts: Vec<Option<Cut>>,
}

impl SliceChoice {
    fn new(aut: &Automaton, x: usize, y: usize, cuts: Vec<Option<Cut>>, fixed: Vec<usize>) -> SliceChoice {
        let mut slice = Slice::new(&aut.grid, x, y, &[]);
        slice.fixed = fixed;
        SliceChoice { slice, cuts }
    }

    /// The fixed axes in words: `p = 101.3333 (at the guard dry → ice), d = 50 (middle of its
    /// range)`; a value asked for or taken from a run says which node it was snapped to.
    pub fn describe(&self, aut: &Automaton) -> String {
        let grid = &aut.grid;
        self.slice
            .fixed_values(grid)
            .iter()
            .zip(&self.cuts)
            .enumerate()
            .filter_map(|(i, (used, cut))| {
                let (used, cut) = ((*used)?, cut.as_ref()?);
                let name = &aut.states[i];
                let value = number(used);
                Some(match cut {
                    Cut::Asked(r) | Cut::Run(r) if (r - used).abs() <= 1e-9 * (1.0 + used.abs()) => {
                        format!("{name} = {value}")
                    }
                    Cut::Asked(r) | Cut::Run(r) => format!("{name} = {value} (the node nearest {})", number(*r)),
                    Cut::Guard { from, to } => format!("{name} = {value} (at the guard {from} → {to})"),
                    Cut::Largest(g) => format!("{name} = {value} (where {g} is largest)"),
                    Cut::Middle => format!("{name} = {value} (middle of its range)"),
                })
            })
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The state at a point `(x, y)` of the plane.
    pub fn state(&self, aut: &Automaton, x: f64, y: f64) -> Vec<f64> {
        self.slice.state(&aut.grid, x, y)
    }
}

/// The cuts before any choice: asked values where given, the middle elsewhere.
fn asked_cuts(aut: &Automaton, x: usize, y: usize, at: &[Option<f64>]) -> (Vec<Option<Cut>>, Vec<usize>) {
    let grid = &aut.grid;
    (0..grid.ndim())
        .map(|i| {
            let axis = grid.axis(i);
            match at.get(i).copied().flatten() {
                _ if i == x || i == y => (None, 0),
                Some(v) => (Some(Cut::Asked(v)), nearest_node(axis, v)),
                None => (Some(Cut::Middle), axis.points / 2),
            }
        })
        .unzip()
}

/// The transition a slice of `grids` is about: the first listed transition's, else the first out
/// of a listed mode, else the first into one, else the automaton's first.
fn transition_of(aut: &Automaton, grids: &[(GridKey, &[f32])]) -> Option<usize> {
    let named = |from: &str, to: &str| {
        aut.transitions.iter().position(|t| aut.modes[t.from].name == from && aut.modes[t.to].name == to)
    };
    let listed = grids.iter().find_map(|(k, _)| k.to.as_deref().and_then(|to| named(&k.mode, to)));
    let modes: Vec<usize> = grids.iter().filter_map(|(k, _)| aut.mode_index(&k.mode)).collect();
    listed
        .or_else(|| modes.iter().find_map(|&q| aut.transitions.iter().position(|t| t.from == q)))
        .or_else(|| modes.iter().find_map(|&q| aut.transitions.iter().position(|t| t.to == q)))
        .or(if aut.transitions.is_empty() { None } else { Some(0) })
}

/// The node where a count along an axis changes: the first node with some count that has a
/// neighbour with less. `None` when the count is the same everywhere.
fn boundary_node(counts: &[usize]) -> Option<usize> {
    (0..counts.len()).find(|&k| {
        counts[k] > 0 && ((k > 0 && counts[k - 1] < counts[k]) || (k + 1 < counts.len() && counts[k + 1] < counts[k]))
    })
}

/// How many nodes of the plane lie in transition `t`'s guard with the fixed axes at `fixed`.
fn guard_count(aut: &Automaton, t: usize, x: usize, y: usize, fixed: &[usize]) -> usize {
    let grid = &aut.grid;
    let n = grid.ndim();
    let mut s = [0f64; MAX_AXES];
    for i in 0..n {
        s[i] = grid.axis(i).coord(fixed[i]);
    }
    let guard = &aut.transitions[t].guard;
    let mut count = 0;
    for j in 0..grid.axis(y).points {
        s[y] = grid.axis(y).coord(j);
        for i in 0..grid.axis(x).points {
            s[x] = grid.axis(x).coord(i);
            count += (guard.value(&s[..n]) >= 0.0) as usize;
        }
    }
    count
}

/// For the axes in `free`, the combination of nodes where `values` has the most nodes `>= 0`
/// (the other fixed axes at `fixed`); ties go to the combination nearest the middle. The first
/// and last node of an axis that does not wrap, where the solver's boundary shapes the values,
/// are taken only when no other node is inside. `None` when no node is inside.
fn largest_cut(
    aut: &Automaton,
    x: usize,
    y: usize,
    free: &[usize],
    fixed: &[usize],
    values: &[f32],
) -> Option<Vec<usize>> {
    let grid = &aut.grid;
    let n = grid.ndim();
    let dims: Vec<usize> = free.iter().map(|&i| grid.axis(i).points).collect();
    let mut counts = vec![0u32; dims.iter().product()];
    let mut idx = [0usize; MAX_AXES];
    for (flat, &v) in values.iter().enumerate() {
        if v < 0.0 {
            continue;
        }
        grid.unravel(flat, &mut idx[..n]);
        if (0..n).any(|i| i != x && i != y && !free.contains(&i) && idx[i] != fixed[i]) {
            continue;
        }
        let combo = free.iter().zip(&dims).fold(0, |acc, (&i, &d)| acc * d + idx[i]);
        counts[combo] += 1;
    }
    let nodes = |mut combo: usize| -> Vec<usize> {
        let mut out = vec![0; dims.len()];
        for (k, &d) in dims.iter().enumerate().rev() {
            out[k] = combo % d;
            combo /= d;
        }
        out
    };
    let off_middle = |nodes: &[usize]| -> usize { nodes.iter().zip(&dims).map(|(&k, &d)| k.abs_diff(d / 2)).sum() };
    let on_edge = |nodes: &[usize]| {
        free.iter().zip(nodes).zip(&dims).any(|((&i, &k), &d)| !grid.axis(i).periodic && (k == 0 || k + 1 == d))
    };
    let best = |edges: bool| {
        (0..counts.len())
            .filter(|&c| counts[c] > 0 && (edges || !on_edge(&nodes(c))))
            .max_by(|&a, &b| counts[a].cmp(&counts[b]).then(off_middle(&nodes(b)).cmp(&off_middle(&nodes(a)))))
    };
    best(false).or_else(|| best(true)).map(nodes)
}

/// Where a slice of `grids` in the plane `(x, y)` is cut: `at` where asked; else on the first node
/// layer inside the guard of the transition the grids are about, on the axes the guard depends on;
/// else where a listed `unsafe_switching` grid has the most nodes; else the middle.
pub fn plot_cut(aut: &Automaton, x: usize, y: usize, at: &[Option<f64>], grids: &[(GridKey, &[f32])]) -> SliceChoice {
    let (mut cuts, mut fixed) = asked_cuts(aut, x, y, at);
    let free =
        |cuts: &[Option<Cut>]| -> Vec<usize> { (0..cuts.len()).filter(|&i| cuts[i] == Some(Cut::Middle)).collect() };
    if let Some(t) = transition_of(aut, grids) {
        let tr = &aut.transitions[t];
        let (from, to) = (aut.modes[tr.from].name.clone(), aut.modes[tr.to].name.clone());
        for i in free(&cuts) {
            let counts: Vec<usize> = (0..aut.grid.axis(i).points)
                .map(|k| {
                    let mut at_k = fixed.clone();
                    at_k[i] = k;
                    guard_count(aut, t, x, y, &at_k)
                })
                .collect();
            if let Some(k) = boundary_node(&counts) {
                fixed[i] = k;
                cuts[i] = Some(Cut::Guard { from: from.clone(), to: to.clone() });
            }
        }
    }
    let rest = free(&cuts);
    let unsafe_grid = grids.iter().find(|(k, _)| k.kind == GridKind::UnsafeSwitching);
    if let (false, Some((key, values))) = (rest.is_empty(), unsafe_grid) {
        if values.len() == aut.grid.len() {
            if let Some(nodes) = largest_cut(aut, x, y, &rest, &fixed, values) {
                for (&i, k) in rest.iter().zip(nodes) {
                    fixed[i] = k;
                    cuts[i] = Some(Cut::Largest(key.file_stem()));
                }
            }
        }
    }
    SliceChoice::new(aut, x, y, cuts, fixed)
}

/// Where a simulation figure is cut: `at` where asked, else at the state where the run first
/// switches (or its first state when it never switches). Also returns that moment in words:
/// `the switch dry → ice` or `the start` (empty when every axis was asked for).
pub fn run_cut(
    aut: &Automaton,
    x: usize,
    y: usize,
    at: &[Option<f64>],
    sim: &SimulateResponse,
) -> (SliceChoice, String) {
    let (mut cuts, mut fixed) = asked_cuts(aut, x, y, at);
    let (state, when) = match sim.switches.first() {
        Some(s) => (Some(&s.state), format!("the switch {} → {}", s.from, s.to)),
        None => (sim.trajectory.x.first(), "the start".to_string()),
    };
    if let Some(state) = state {
        for i in 0..cuts.len() {
            if cuts[i] == Some(Cut::Middle) {
                if let Some(&v) = state.get(i) {
                    fixed[i] = nearest_node(aut.grid.axis(i), v);
                    cuts[i] = Some(Cut::Run(v));
                }
            }
        }
    }
    let from_run = cuts.iter().any(|c| matches!(c, Some(Cut::Run(_))));
    (SliceChoice::new(aut, x, y, cuts, fixed), if from_run { when } else { String::new() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_boundary_node_is_where_the_count_changes() {
        assert_eq!(boundary_node(&[0, 0, 5, 5]), Some(2), "a guard entered from below");
        assert_eq!(boundary_node(&[5, 5, 5, 0]), Some(2), "a guard entered from above");
        assert_eq!(boundary_node(&[3, 3, 3]), None, "a guard that does not depend on the axis");
        assert_eq!(boundary_node(&[0, 0, 0]), None);
        assert_eq!(boundary_node(&[0, 2, 4, 4]), Some(1), "a slanted guard begins where it first appears");
    }
}
