//! Condition 3 of Theorem 2 over every cell: from every state of the certified set `C*_q`, some
//! admissible control meets every constraint the filter enforces in mode `q`.
//!
//! The check asks the filter itself, built from the grids the synthesis stores, so what it
//! certifies is what `/filter` enforces: the same interpolated values and gradients, the same QP.
//! Every node of `C*_q` and the centre of every cell whose centre lies in `C*_q` is a query with
//! the box's centre as the nominal control; a point is infeasible when the QP answers
//! `infeasible`. A cell counts as checked when its centre or one of its corners is in `C*_q`, and
//! as failed when any of those points is infeasible. States inside a guard of `q` are left out: the
//! state has switched there, and the next mode's filter answers.
//!
//! Owns: the points and the counts. It must not change a grid or the filter.

use rayon::prelude::*;

use crate::filter::qp::QpStatus;
use crate::filter::{CbfChoice, FilterOutput, Query, SafetyFilter};
use crate::grid::MAX_AXES;

use super::report::FeasibilityCheck;

/// Condition 3 for mode `q` of `filter`'s automaton; `safe` is `C*_q` on the grid.
pub(super) fn control_feasibility(filter: &SafetyFilter, q: usize, safe: &[f32]) -> FeasibilityCheck {
    let aut = filter.automaton();
    let grid = &aut.grid;
    let mode = &aut.modes[q];
    let n = grid.ndim();
    let m = mode.u_min.len();
    let u_nom: Vec<f64> = (0..m).map(|j| 0.5 * (mode.u_min[j] + mode.u_max[j])).collect();
    let in_guard = |x: &[f64]| aut.outgoing(q).any(|k| aut.transitions[k].guard.value(x) >= 0.0);
    let barriers = filter.switch_aware_barriers(q);
    // 0: not in C*_q (or switched), 1: in and feasible, 2: in and infeasible.
    let verdict = |x: &[f64], out: &mut FilterOutput| -> u8 {
        if in_guard(x) {
            return 0;
        }
        let mut grad = [0f64; MAX_AXES];
        let inside = barriers.iter().all(|b| b.value_grad(x, &mut grad[..n]).map(|h| h >= 0.0).unwrap_or(false));
        if !inside {
            return 0;
        }
        let query = Query { mode: q, state: x, u_nom: &u_nom, next: None, choice: CbfChoice::SwitchAware };
        match filter.filter(&query, out) {
            Ok(()) if out.status != QpStatus::Infeasible => 1,
            _ => 2,
        }
    };
    let nodes: Vec<u8> = (0..grid.len())
        .into_par_iter()
        .map_init(
            || FilterOutput::with_controls(m),
            |out, node| {
                if safe[node] < 0.0 {
                    return 0;
                }
                let mut x = [0f64; MAX_AXES];
                grid.point(node, &mut x[..n]);
                verdict(&x[..n], out)
            },
        )
        .collect();
    let shape = grid.shape();
    let strides = grid.strides();
    let spacings = grid.spacings();
    let (cells_checked, cells_failed) = (0..grid.len())
        .into_par_iter()
        .map_init(
            || FilterOutput::with_controls(m),
            |out, node| {
                let mut idx = [0usize; MAX_AXES];
                grid.unravel(node, &mut idx[..n]);
                let mut x = [0f64; MAX_AXES];
                let mut upper = [0usize; MAX_AXES];
                for i in 0..n {
                    let a = grid.axis(i);
                    if idx[i] + 1 == shape[i] && !a.periodic {
                        return (0usize, 0usize);
                    }
                    upper[i] = if idx[i] + 1 == shape[i] { 0 } else { idx[i] + 1 };
                    x[i] = a.coord(idx[i]) + 0.5 * spacings[i];
                }
                let mut any_in = false;
                let mut any_bad = false;
                for c in 0..(1usize << n) {
                    let at: usize = (0..n).map(|i| if c >> i & 1 == 1 { upper[i] } else { idx[i] } * strides[i]).sum();
                    any_in |= nodes[at] != 0;
                    any_bad |= nodes[at] == 2;
                }
                let centre = verdict(&x[..n], out);
                any_in |= centre != 0;
                any_bad |= centre == 2;
                (usize::from(any_in), usize::from(any_in && any_bad))
            },
        )
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    let checked = nodes.iter().filter(|&&v| v != 0).count();
    let infeasible = nodes.iter().filter(|&&v| v == 2).count();
    FeasibilityCheck {
        mode: mode.name.clone(),
        holds: infeasible == 0 && cells_failed == 0,
        checked,
        infeasible,
        infeasible_fraction: infeasible as f64 / checked.max(1) as f64,
        cells_checked,
        cells_failed,
    }
}
