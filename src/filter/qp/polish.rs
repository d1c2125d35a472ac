//! The polish of clarabel's QP answers: the exact minimiser, found among the active sets that an
//! interior-point answer suggests.
//!
//! Owns: the guesses of the active set and their KKT check. It must not call clarabel: `None`
//! leaves clarabel's answer as it is.

use super::clarabel::ConicSolution;
use super::projection::{solve_active, HeapWork};
use super::rows::{next_combination, Bound, Constraints};
use super::{ACTIVE_SLACKS, BOX_REL, MAX_CERTIFIED_ROWS, MULTIPLIER_REL};

/// Refines an interior-point answer to the exact minimiser. The minimiser's active set is a subset
/// of the bounds and rows that clarabel found active, when the guess is generous enough: enumerate
/// the subsets with at most m members (as the fast path does over all of them) and return the first
/// admissible projection of `x0` whose multipliers pass the KKT check. Guesses are the ratio test,
/// then ever larger slack thresholds; `None` when none yields a KKT point.
#[allow(clippy::too_many_arguments)]
pub(super) fn polish(
    cons: &Constraints,
    lo: &[f64],
    hi: &[f64],
    x0: &[f64],
    sol: &ConicSolution,
    scale: f64,
) -> Option<Vec<f64>> {
    let m = cons.m;
    let mut slop = vec![0.0; m];
    cons.box_slop(BOX_REL * scale, &mut slop);
    let floor = -MULTIPLIER_REL * scale;
    let mut heap = HeapWork::new(m, m);
    let (mut x, mut lam, mut mu) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
    let mut bounds = vec![Bound::Free; m];
    let mut g = Vec::with_capacity(m);
    let mut tried = Vec::new();
    for slack in ACTIVE_SLACKS {
        let guess = sol.guess(slack);
        if tried.contains(&guess) {
            continue;
        }
        tried.push(guess.clone());
        // Candidate members: (control, bound) pairs and rows.
        let (active, at_bound) = guess;
        // A control that clarabel left inside its box while u_nom lies beyond it may belong at
        // that bound: it is a candidate too.
        let guessed: Vec<(usize, Bound)> = (0..m)
            .filter_map(|j| match at_bound[j] {
                Some(b) => Some((j, b)),
                None if x0[j] < lo[j] => Some((j, Bound::Lower)),
                None if x0[j] > hi[j] => Some((j, Bound::Upper)),
                None => None,
            })
            .collect();
        // So is a row that clarabel's answer violates: a reduced-accuracy answer can sit
        // outside a row that binds.
        let rows: Vec<usize> =
            (0..cons.len()).filter(|&i| active[i] || cons.slack(i, &sol.x) < -0.5 * cons.tol[i]).collect();
        let members = guessed.len() + rows.len();
        if members > MAX_CERTIFIED_ROWS {
            continue;
        }
        for size in 0..=m.min(members) {
            let mut idx: Vec<usize> = (0..size).collect();
            loop {
                bounds.fill(Bound::Free);
                g.clear();
                for &i in &idx {
                    if i < guessed.len() {
                        let (j, b) = guessed[i];
                        bounds[j] = b;
                    } else {
                        g.push(rows[i - guessed.len()]);
                    }
                }
                let mut work = heap.work();
                let s = g.len();
                let solved =
                    solve_active(cons, lo, hi, &bounds, &g, x0, false, &mut work, &mut x, &mut lam[..s], &mut mu);
                let kkt =
                    solved && lam[..s].iter().all(|&l| l >= floor) && (0..m).all(|j| lo[j] == hi[j] || mu[j] >= floor);
                if kkt && cons.admissible(lo, hi, &slop, &mut x) {
                    return Some(x);
                }
                if !next_combination(&mut idx, members) {
                    break;
                }
            }
        }
    }
    None
}
