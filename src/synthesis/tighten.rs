//! The tightened constraint: what a computed CBF is solved against in place of a mode's
//! `constraint`, so that the multilinear interpolant of the result keeps inside the constraint
//! between the nodes too, and a filter that holds its control for a sample does not cross it.
//!
//! At every node `x` the constraint `c` is lowered by
//!
//! ```text
//!     delta(x) = overshoot(x) + KAPPA * sum_i |dc/dx_i(x)| dx_i
//! ```
//!
//! where `overshoot(x)` is the largest amount by which the multilinear interpolant of `c`'s node
//! values exceeds `c` at the centre of a cell around `x` (a convex kink, such as the corner of a box
//! obstacle, is where the interpolant rises above the function), and the second term keeps the
//! certified set a tenth of a cell inside the constraint's zero level, measured by the constraint's
//! own slope. Both vanish as the grid is refined. The refined CBF `B` satisfies `B <= c - delta` at
//! the nodes, so its interpolant is at most the interpolant of `c - delta`, and that is below `c`
//! wherever the overshoot estimate holds.
//!
//! Owns: `delta` and the tightened target. It must not solve anything.

use rayon::prelude::*;

use crate::expr::Expr;
use crate::grid::{Grid, MAX_AXES};

/// The share of a cell (along the constraint's slope) kept between the certified set and the
/// constraint's zero level.
pub const KAPPA: f64 = 0.1;

/// `c - delta` on the grid, from the constraint and its samples at the nodes.
pub fn tightened(grid: &Grid, constraint: &Expr, samples: &[f32]) -> Vec<f32> {
    let delta = margin(grid, constraint, samples);
    samples.iter().zip(&delta).map(|(c, d)| c - d).collect()
}

/// `delta` at every node.
pub fn margin(grid: &Grid, constraint: &Expr, samples: &[f32]) -> Vec<f32> {
    let n = grid.ndim();
    let spacings = grid.spacings();
    let shape = grid.shape().to_vec();
    let strides = grid.strides().to_vec();
    // The interpolation overshoot of every cell, indexed by its lower corner.
    let overshoot: Vec<f32> = (0..grid.len())
        .into_par_iter()
        .map(|node| {
            let mut idx = [0usize; MAX_AXES];
            grid.unravel(node, &mut idx[..n]);
            let mut centre = [0f64; MAX_AXES];
            let mut upper = [0usize; MAX_AXES];
            for i in 0..n {
                let a = grid.axis(i);
                if idx[i] + 1 == shape[i] && !a.periodic {
                    return 0.0;
                }
                upper[i] = if idx[i] + 1 == shape[i] { 0 } else { idx[i] + 1 };
                centre[i] = a.coord(idx[i]) + 0.5 * spacings[i];
            }
            let corners = 1usize << n;
            let mut mean = 0f64;
            for c in 0..corners {
                let at: usize = (0..n).map(|i| if c >> i & 1 == 1 { upper[i] } else { idx[i] } * strides[i]).sum();
                mean += samples[at] as f64;
            }
            mean /= corners as f64;
            (mean - constraint.eval(&centre[..n])).max(0.0) as f32
        })
        .collect();
    (0..grid.len())
        .into_par_iter()
        .map(|node| {
            let mut idx = [0usize; MAX_AXES];
            grid.unravel(node, &mut idx[..n]);
            let mut x = [0f64; MAX_AXES];
            grid.point(node, &mut x[..n]);
            let mut grad = [0f64; MAX_AXES];
            constraint.eval_grad(&x[..n], &mut grad[..n]);
            let slope: f64 = (0..n).map(|i| grad[i].abs() * spacings[i]).sum();
            // The cells with this node as a corner: lower corners at idx - {0,1} per axis.
            let mut worst = 0f32;
            for c in 0..(1usize << n) {
                let mut at = 0usize;
                let mut ok = true;
                for i in 0..n {
                    let k = if c >> i & 1 == 1 {
                        if idx[i] > 0 {
                            idx[i] - 1
                        } else if grid.axis(i).periodic {
                            shape[i] - 1
                        } else {
                            ok = false;
                            0
                        }
                    } else {
                        idx[i]
                    };
                    at += k * strides[i];
                }
                if ok {
                    worst = worst.max(overshoot[at]);
                }
            }
            let d = worst as f64 + KAPPA * if slope.is_finite() { slope } else { 0.0 };
            d as f32
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::expr::{Limits, Scope};
    use crate::grid::Axis;

    fn grid() -> Grid {
        Grid::new(vec![Axis { lo: 0.0, hi: 4.0, points: 9, periodic: false }; 2], 1000).unwrap()
    }

    fn expr(src: &str) -> Expr {
        Expr::compile(src, &Scope { vars: &["x", "y"], params: &[] }, &Limits::default()).unwrap()
    }

    #[test]
    fn an_affine_constraint_is_lowered_by_a_tenth_of_a_cell_of_its_slope_only() {
        let g = grid();
        let c = expr("2*x - y + 1");
        let s = g.sample(|x| c.eval(x));
        let d = margin(&g, &c, &s);
        // No overshoot: the interpolant of an affine function is exact.
        for v in d {
            assert!((v as f64 - KAPPA * (2.0 * 0.5 + 1.0 * 0.5)).abs() < 1e-6, "{v}");
        }
    }

    #[test]
    fn the_interpolants_rise_over_a_convex_kink_is_taken_off() {
        let g = grid();
        // A box corner: max(|x - 2|, |y - 2|) - 1 has a kink along the diagonals.
        let c = expr("max(abs(x - 2.25), abs(y - 2.25)) - 1");
        let s = g.sample(|x| c.eval(x));
        let t = tightened(&g, &c, &s);
        // Wherever the interpolant of the tightened samples is >= 0 at a cell centre, c is >= 0.
        for i in 0..8 {
            for j in 0..8 {
                let at = |a: usize, b: usize| t[a * 9 + b] as f64;
                let interp = (at(i, j) + at(i + 1, j) + at(i, j + 1) + at(i + 1, j + 1)) / 4.0;
                let centre = [0.5 * i as f64 + 0.25, 0.5 * j as f64 + 0.25];
                if interp >= 0.0 {
                    assert!(c.eval(&centre) >= 0.0, "cell ({i}, {j}): interpolant {interp}, c {}", c.eval(&centre));
                }
            }
        }
    }
}
