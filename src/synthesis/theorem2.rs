//! The three conditions of Theorem 2, checked on the grids a synthesis computed: every `C*_q` is
//! non-empty; every transition can be taken safely (or is never reached from `C*_q`); from every
//! state of `C*_q` some admissible control meets every constraint the filter enforces there.
//!
//! Owns: the checks and their counts. It must not change a grid.

use crate::barrier::GridBarrier;
use crate::filter::qp::{self, BoxQp, QpStatus};
use crate::grid::MAX_AXES;
use crate::levelset::ControlAffine;
use crate::sets::count_inside;
use crate::spec::Automaton;

use super::grids::{ModeGrids, TransitionGrids};
use super::report::{FeasibilityCheck, NonEmptyCheck, SwitchCheck, TheoremChecks};

pub(super) fn theorem2_checks(
    aut: &Automaton,
    modes: &[ModeGrids],
    transitions: &[TransitionGrids],
    guards: &[Vec<f32>],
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
            let (sq, sn, g) = (&modes[t.from].safe, &modes[t.to].safe, &guards[k]);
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
    let feasibility: Vec<FeasibilityCheck> =
        (0..aut.modes.len()).map(|q| control_feasibility(aut, q, modes, transitions)).collect();
    let holds =
        nonempty.iter().all(|c| c.holds) && switching.iter().all(|c| c.holds) && feasibility.iter().all(|c| c.holds);
    TheoremChecks { holds, nonempty_safe_sets: nonempty, switching, control_feasibility: feasibility }
}

/// At every node of `C*_q`, whether some admissible control satisfies
/// `grad h (f + g u) + alpha h >= 0` for every CBF of `K*_q` (an LP feasibility, solved exactly by
/// the filter's QP, which reports infeasibility).
fn control_feasibility(
    aut: &Automaton,
    q: usize,
    modes: &[ModeGrids],
    transitions: &[TransitionGrids],
) -> FeasibilityCheck {
    use rayon::prelude::*;
    let grid = &aut.grid;
    let mode = &aut.modes[q];
    let n = grid.ndim();
    let m = mode.n_controls();
    let barriers: Vec<GridBarrier> = {
        let outgoing: Vec<usize> = aut.outgoing(q).collect();
        if outgoing.is_empty() {
            vec![GridBarrier::new(grid, modes[q].local.clone())]
        } else {
            outgoing.iter().map(|&k| GridBarrier::new(grid, transitions[k].refined.clone())).collect()
        }
    };
    let safe = &modes[q].safe;
    let (checked, infeasible) = (0..grid.len())
        .into_par_iter()
        .filter(|&node| safe[node] >= 0.0)
        .map(|node| {
            let mut x = [0f64; MAX_AXES];
            grid.point(node, &mut x[..n]);
            let mut f = vec![0f64; n];
            let mut g = vec![0f64; n * m];
            mode.eval(&x[..n], &mut f, &mut g);
            let k = barriers.len();
            let mut a = vec![0f64; k * m];
            let mut b = vec![0f64; k];
            for (r, bar) in barriers.iter().enumerate() {
                let h = bar.values()[node] as f64;
                let grad = bar.node_gradient(node);
                let lf: f64 = (0..n).map(|i| grad[i] as f64 * f[i]).sum();
                for j in 0..m {
                    a[r * m + j] = (0..n).map(|i| grad[i] as f64 * g[i * m + j]).sum();
                }
                b[r] = -(lf + mode.alpha * h);
            }
            let u_nom: Vec<f64> = (0..m).map(|j| 0.5 * (mode.u_min[j] + mode.u_max[j])).collect();
            let mut u = vec![0f64; m];
            let p = BoxQp { u_nom: &u_nom, lo: &mode.u_min, hi: &mode.u_max, a: &a, b: &b };
            let bad = match qp::solve(&p, &mut u) {
                Ok(s) => s.status == QpStatus::Infeasible,
                Err(_) => true,
            };
            (1usize, bad as usize)
        })
        .reduce(|| (0, 0), |x, y| (x.0 + y.0, x.1 + y.1));
    FeasibilityCheck {
        mode: mode.name.clone(),
        holds: infeasible == 0,
        checked,
        infeasible,
        infeasible_fraction: infeasible as f64 / checked.max(1) as f64,
    }
}
