//! The repair: the last step of a certified set. Where the filter's QP would be infeasible at a
//! state the computed grids call safe (a node, or the centre of a cell), that state is taken out of
//! the set, and the check runs again around it, until no such state is left.
//!
//! The level-set solve is exact only up to its scheme's error, and where the value function has a
//! kink sharper than the grid resolves (a car heading straight at an obstacle's corner can turn
//! either way, and `B` has a ridge or a valley in the heading there) the filter, which only sees
//! interpolated values and gradients, can find no control at a state the solve kept. Such states
//! lie on the zero level; taking one out lowers a node to just below zero, which moves the boundary
//! inwards by at most a cell there and leaves the gradients around it almost unchanged, so the
//! check settles in a few rounds. Lowering a value never adds a state to a set, so everything that
//! holds of the solved grids (the guard invariant, `B <= l`) holds of the repaired ones.
//!
//! Owns: the rounds and the counts. It must not raise a value, and it must not decide what the
//! filter enforces: it checks the same interpolated values, gradients and QP the filter uses.

use rayon::prelude::*;

use crate::barrier::GridBarrier;
use crate::filter::qp::{self, BoxQp, QpStatus};
use crate::grid::{Grid, MAX_AXES};
use crate::levelset::ControlAffine;
use crate::spec::Mode;

/// Rounds of check-and-lower before giving up (the final certificate then reports what is left).
const MAX_ROUNDS: usize = 64;
/// The most constraints a repaired set combines.
const MAX_ROWS: usize = 16;

/// What a repair did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RepairSummary {
    pub rounds: usize,
    /// Nodes whose value was lowered below zero.
    pub nodes_lowered: usize,
    /// Whether the last round found nothing left to take out.
    pub settled: bool,
}

/// One grid of a set and how its gradient is taken.
pub struct RepairGrid<'a> {
    pub values: &'a mut Vec<f32>,
    /// A guard across whose boundary the gradient is one-sided (see `GridBarrier::one_sided_across`).
    pub breaks: Option<&'a [f32]>,
}

/// Takes out of the set `{every grid >= 0}` (in mode `mode`, with gain `alpha`) the states where no
/// admissible control satisfies every grid's CBF condition; `switched(x)` marks states that have
/// left the mode (inside one of its guards), which are not checked.
pub fn repair(
    grid: &Grid,
    mode: &Mode,
    grids: &mut [RepairGrid<'_>],
    switched: &(dyn Fn(&[f64]) -> bool + Sync),
) -> RepairSummary {
    let n = grid.ndim();
    let len = grid.len();
    if grids.is_empty() || grids.len() > MAX_ROWS {
        return RepairSummary { settled: grids.is_empty(), ..RepairSummary::default() };
    }
    let mut summary = RepairSummary::default();
    let mut dirty = vec![true; len];
    for round in 0..MAX_ROUNDS {
        summary.rounds = round + 1;
        let barriers: Vec<GridBarrier> = grids
            .iter()
            .map(|g| {
                let mut b = GridBarrier::new(grid, g.values.clone());
                if let Some(br) = g.breaks {
                    b.one_sided_across(br);
                }
                b
            })
            .collect();
        let checker = Checker { grid, mode, barriers: &barriers };
        let bad_nodes: Vec<usize> = (0..len)
            .into_par_iter()
            .filter(|&node| dirty[node])
            .filter(|&node| {
                if barriers.iter().any(|b| b.values()[node] < 0.0) {
                    return false;
                }
                let mut x = [0f64; MAX_AXES];
                grid.point(node, &mut x[..n]);
                !switched(&x[..n]) && checker.infeasible(&x[..n])
            })
            .collect();
        let bad_cells: Vec<(usize, usize)> = (0..len)
            .into_par_iter()
            .filter_map(|corner| {
                let cell = cell_of(grid, corner)?;
                if !cell.nodes[..1 << n].iter().any(|&c| dirty[c]) {
                    return None;
                }
                let x = &cell.centre[..n];
                if switched(x) || !checker.inside(x) || !checker.infeasible(x) {
                    return None;
                }
                // Take out the corner nearest the zero level of the grid that binds at the centre.
                let k = checker.binding(x);
                let vals = barriers[k].values();
                let c = cell.nodes[..1 << n]
                    .iter()
                    .copied()
                    .filter(|&c| vals[c] >= 0.0)
                    .min_by(|&a, &b| vals[a].total_cmp(&vals[b]))?;
                Some((k, c))
            })
            .collect();
        if bad_nodes.is_empty() && bad_cells.is_empty() {
            summary.settled = true;
            break;
        }
        dirty.iter_mut().for_each(|d| *d = false);
        let mut lowered = Vec::with_capacity(bad_nodes.len() + bad_cells.len());
        for node in bad_nodes {
            let mut x = [0f64; MAX_AXES];
            grid.point(node, &mut x[..n]);
            lowered.push((checker.binding(&x[..n]), node));
        }
        lowered.extend(bad_cells);
        for (k, node) in lowered {
            let v = &mut grids[k].values[node];
            if *v >= 0.0 {
                *v = -below_zero(*v);
                summary.nodes_lowered += 1;
                mark_around(grid, node, &mut dirty);
            }
        }
    }
    summary
}

/// How far below zero a taken-out node goes: a millionth of its former value, at least 1e-6, so
/// the gradients around it barely change.
fn below_zero(v: f32) -> f32 {
    (v.abs() * 1e-6).max(1e-6)
}

/// The nodes within two cells (Chebyshev) of `node` become dirty: their gradients or their cells
/// changed.
fn mark_around(grid: &Grid, node: usize, dirty: &mut [bool]) {
    let n = grid.ndim();
    let shape = grid.shape();
    let strides = grid.strides();
    let mut idx = [0usize; MAX_AXES];
    grid.unravel(node, &mut idx[..n]);
    let span = 5usize.pow(n as u32);
    for code in 0..span {
        let mut at = 0usize;
        let mut ok = true;
        let mut c = code;
        for i in 0..n {
            let off = (c % 5) as isize - 2;
            c /= 5;
            let k = idx[i] as isize + off;
            let len = shape[i] as isize;
            let k = if (0..len).contains(&k) {
                k
            } else if grid.axis(i).periodic {
                k.rem_euclid(len)
            } else {
                ok = false;
                break;
            };
            at += k as usize * strides[i];
        }
        if ok {
            dirty[at] = true;
        }
    }
}

/// A cell by its lower corner: its corner nodes and its centre (`None` past the last node of a
/// non-periodic axis).
struct Cell {
    nodes: [usize; 64],
    centre: [f64; MAX_AXES],
}

fn cell_of(grid: &Grid, corner: usize) -> Option<Cell> {
    let n = grid.ndim();
    let shape = grid.shape();
    let strides = grid.strides();
    let spacings = grid.spacings();
    let mut idx = [0usize; MAX_AXES];
    grid.unravel(corner, &mut idx[..n]);
    let mut upper = [0usize; MAX_AXES];
    let mut centre = [0f64; MAX_AXES];
    for i in 0..n {
        let a = grid.axis(i);
        if idx[i] + 1 == shape[i] && !a.periodic {
            return None;
        }
        upper[i] = if idx[i] + 1 == shape[i] { 0 } else { idx[i] + 1 };
        centre[i] = a.coord(idx[i]) + 0.5 * spacings[i];
    }
    let mut nodes = [0usize; 64];
    for (c, slot) in nodes.iter_mut().enumerate().take(1 << n) {
        *slot = (0..n).map(|i| if c >> i & 1 == 1 { upper[i] } else { idx[i] } * strides[i]).sum();
    }
    Some(Cell { nodes, centre })
}

/// The filter's test at one state, on the grids being repaired.
struct Checker<'a> {
    grid: &'a Grid,
    mode: &'a Mode,
    barriers: &'a [GridBarrier],
}

impl Checker<'_> {
    fn inside(&self, x: &[f64]) -> bool {
        let mut g = [0f64; MAX_AXES];
        let n = self.grid.ndim();
        self.barriers.iter().all(|b| b.value_grad(x, &mut g[..n]).map(|h| h >= 0.0).unwrap_or(false))
    }

    /// The grid with the smallest value at `x` (the constraint nearest its boundary).
    fn binding(&self, x: &[f64]) -> usize {
        let mut g = [0f64; MAX_AXES];
        let n = self.grid.ndim();
        (0..self.barriers.len())
            .min_by(|&a, &b| {
                let va = self.barriers[a].value_grad(x, &mut g[..n]).unwrap_or(f64::INFINITY);
                let vb = self.barriers[b].value_grad(x, &mut g[..n]).unwrap_or(f64::INFINITY);
                va.total_cmp(&vb)
            })
            .unwrap_or(0)
    }

    /// Whether the filter's QP at `x`, with every grid's constraint, is infeasible.
    fn infeasible(&self, x: &[f64]) -> bool {
        let n = self.grid.ndim();
        let m = self.mode.n_controls();
        let k = self.barriers.len();
        let mut f = [0f64; MAX_AXES];
        let mut g = [0f64; MAX_AXES * 8];
        if m > 8 {
            return false;
        }
        self.mode.eval(x, &mut f[..n], &mut g[..n * m]);
        let mut a = [0f64; MAX_ROWS * 8];
        let mut b = [0f64; MAX_ROWS];
        let mut grad = [0f64; MAX_AXES];
        for (r, bar) in self.barriers.iter().enumerate() {
            let Ok(h) = bar.value_grad(x, &mut grad[..n]) else { return false };
            let lf: f64 = (0..n).map(|i| grad[i] * f[i]).sum();
            for j in 0..m {
                a[r * m + j] = (0..n).map(|i| grad[i] * g[i * m + j]).sum();
            }
            b[r] = -(lf + self.mode.alpha * h);
        }
        let u_nom: Vec<f64> = (0..m).map(|j| 0.5 * (self.mode.u_min[j] + self.mode.u_max[j])).collect();
        let mut u = vec![0f64; m];
        let p = BoxQp { u_nom: &u_nom, lo: &self.mode.u_min, hi: &self.mode.u_max, a: &a[..k * m], b: &b[..k] };
        match qp::solve(&p, &mut u) {
            Ok(s) => s.status == QpStatus::Infeasible,
            Err(_) => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_node_goes_just_below_zero() {
        assert!(-below_zero(5.0) < 0.0 && -below_zero(5.0) > -1e-4);
        assert!(-below_zero(0.0) < 0.0);
    }
}
