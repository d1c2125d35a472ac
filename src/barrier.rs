//! Control barrier functions as the filter and the checks evaluate them.
//!
//! Owns: `Barrier`, a CBF `h` with its gradient, either analytic (a compiled expression with its
//! exact gradient) or a value grid (multilinear interpolation of the values, and of a precomputed
//! central-difference gradient grid, docs/method.md, "The filter"). It must not solve anything: it only
//! answers `h(x)` and `grad h(x)`.

use thiserror::Error;

use crate::expr::Expr;
use crate::grid::{Grid, MAX_AXES};

/// A state the barrier cannot be evaluated at.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum BarrierError {
    #[error("state component {axis} = {value} lies outside the grid's range [{lo}, {hi}]")]
    OutsideGrid { axis: usize, value: f64, lo: f64, hi: f64 },
    #[error("state component {axis} is not a finite number")]
    NonFinite { axis: usize },
}

/// A CBF on a lattice: values and their central-difference gradient, interleaved per node.
#[derive(Debug, Clone)]
pub struct GridBarrier {
    grid: Grid,
    values: Vec<f32>,
    /// `grads[node * n + i]` = dB/dx_i at the node.
    grads: Vec<f32>,
}

impl GridBarrier {
    /// Precomputes the gradient grid of `values`: central differences inside, one-sided at the
    /// edges of non-periodic axes, wrapped on periodic ones.
    pub fn new(grid: &Grid, values: Vec<f32>) -> GridBarrier {
        assert_eq!(values.len(), grid.len(), "values must match the grid");
        let n = grid.ndim();
        let mut grads = vec![0f32; values.len() * n];
        let spacings = grid.spacings();
        let strides = grid.strides().to_vec();
        let shape = grid.shape().to_vec();
        let mut idx = [0usize; MAX_AXES];
        for node in 0..values.len() {
            grid.unravel(node, &mut idx[..n]);
            for i in 0..n {
                let (k, len, s) = (idx[i], shape[i], strides[i]);
                let base = node - k * s;
                let at = |j: usize| values[base + j * s] as f64;
                let d = if grid.axis(i).periodic {
                    (at((k + 1) % len) - at((k + len - 1) % len)) / (2.0 * spacings[i])
                } else if k == 0 {
                    (at(1) - at(0)) / spacings[i]
                } else if k == len - 1 {
                    (at(k) - at(k - 1)) / spacings[i]
                } else {
                    (at(k + 1) - at(k - 1)) / (2.0 * spacings[i])
                };
                grads[node * n + i] = d as f32;
            }
        }
        GridBarrier { grid: grid.clone(), values, grads }
    }

    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    pub fn values(&self) -> &[f32] {
        &self.values
    }
    /// The gradient at a node (no interpolation).
    pub fn node_gradient(&self, node: usize) -> &[f32] {
        let n = self.grid.ndim();
        &self.grads[node * n..(node + 1) * n]
    }

    /// Bytes held (values and gradients).
    pub fn bytes(&self) -> usize {
        (self.values.len() + self.grads.len()) * 4
    }

    /// Across the boundary of a set (`breaks >= 0` inside, sampled on the grid; a guard), takes
    /// one-sided differences instead of central ones: along an axis where a node and its
    /// neighbour lie on different sides, the node's derivative is the difference towards that
    /// neighbour, so that the gradient in the cell that meets the boundary is the slope of that
    /// cell. A refined CBF drops across its guard (from the value before the switch to the next
    /// mode's value on it); a central difference would average the drop with the slope beyond it
    /// and let the filter see it half as steep as it is. Nodes with a neighbour across on both
    /// sides of an axis keep their central difference.
    pub fn one_sided_across(&mut self, breaks: &[f32]) {
        assert_eq!(breaks.len(), self.values.len(), "the boundary must be sampled on the grid");
        let grid = &self.grid;
        let n = grid.ndim();
        let spacings = grid.spacings();
        let strides = grid.strides().to_vec();
        let shape = grid.shape().to_vec();
        let mut idx = [0usize; MAX_AXES];
        for node in 0..self.values.len() {
            grid.unravel(node, &mut idx[..n]);
            let inside = breaks[node] >= 0.0;
            for i in 0..n {
                let (k, len, st) = (idx[i], shape[i], strides[i]);
                let periodic = grid.axis(i).periodic;
                let up = if k + 1 < len {
                    Some(node + st)
                } else if periodic {
                    Some(node + st - len * st)
                } else {
                    None
                };
                let down = if k > 0 {
                    Some(node - st)
                } else if periodic {
                    Some(node + (len - 1) * st)
                } else {
                    None
                };
                let across = |j: Option<usize>| j.filter(|&j| (breaks[j] >= 0.0) != inside);
                let v = |j: usize| self.values[j] as f64;
                let d = match (across(up), across(down)) {
                    (Some(j), None) => (v(j) - v(node)) / spacings[i],
                    (None, Some(j)) => (v(node) - v(j)) / spacings[i],
                    _ => continue,
                };
                self.grads[node * n + i] = d as f32;
            }
        }
    }

    /// Multilinear value and gradient at `x`; `grad` has `n` entries.
    pub fn value_grad(&self, x: &[f64], grad: &mut [f64]) -> Result<f64, BarrierError> {
        let n = self.grid.ndim();
        let mut base = [0usize; MAX_AXES];
        let mut frac = [0f64; MAX_AXES];
        let mut step = [0usize; MAX_AXES]; // stride to the upper corner (wraps on periodic axes)
        for i in 0..n {
            let a = self.grid.axis(i);
            let v = x[i];
            if !v.is_finite() {
                return Err(BarrierError::NonFinite { axis: i });
            }
            let h = a.spacing();
            let s = self.grid.strides()[i];
            if a.periodic {
                let period = a.hi - a.lo;
                let t = (v - a.lo).rem_euclid(period) / h;
                let k = (t.floor() as usize).min(a.points - 1);
                base[i] = k;
                frac[i] = t - k as f64;
                step[i] = if k + 1 == a.points { 0usize.wrapping_sub(k * s) } else { s };
            } else {
                if v < a.lo || v > a.hi {
                    return Err(BarrierError::OutsideGrid { axis: i, value: v, lo: a.lo, hi: a.hi });
                }
                let t = (v - a.lo) / h;
                let k = (t.floor() as usize).min(a.points - 2);
                base[i] = k;
                frac[i] = t - k as f64;
                step[i] = s;
            }
        }
        let origin: usize = (0..n).map(|i| base[i] * self.grid.strides()[i]).sum();
        let mut value = 0f64;
        grad[..n].iter_mut().for_each(|g| *g = 0.0);
        for corner in 0..(1usize << n) {
            let mut w = 1f64;
            let mut node = origin;
            for i in 0..n {
                if corner & (1 << i) != 0 {
                    w *= frac[i];
                    node = node.wrapping_add(step[i]);
                } else {
                    w *= 1.0 - frac[i];
                }
            }
            if w == 0.0 {
                continue;
            }
            value += w * self.values[node] as f64;
            let g = &self.grads[node * n..node * n + n];
            for i in 0..n {
                grad[i] += w * g[i] as f64;
            }
        }
        Ok(value)
    }
}

/// A CBF: analytic or on a grid.
#[derive(Debug, Clone)]
pub enum Barrier {
    Analytic(Expr),
    Grid(GridBarrier),
}

impl Barrier {
    /// `h(x)`, with `grad h(x)` written into `grad`.
    pub fn value_grad(&self, x: &[f64], grad: &mut [f64]) -> Result<f64, BarrierError> {
        match self {
            Barrier::Analytic(e) => {
                if let Some(axis) = x.iter().position(|v| !v.is_finite()) {
                    return Err(BarrierError::NonFinite { axis });
                }
                Ok(e.eval_grad(x, grad))
            }
            Barrier::Grid(g) => g.value_grad(x, grad),
        }
    }

    pub fn is_grid(&self) -> bool {
        matches!(self, Barrier::Grid(_))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Axis;

    fn grid2(periodic: bool) -> Grid {
        Grid::new(
            vec![
                Axis { lo: 0.0, hi: 4.0, points: 5, periodic: false },
                Axis { lo: 0.0, hi: 2.0 * std::f64::consts::PI, points: 16, periodic },
            ],
            1000,
        )
        .unwrap()
    }

    #[test]
    fn affine_functions_are_reproduced_exactly() {
        let g = grid2(false);
        let b = GridBarrier::new(&g, g.sample(|x| 2.0 * x[0] - 0.5 * x[1] + 1.0));
        let mut grad = [0.0; 2];
        for x in [[0.3, 1.1], [3.99, 6.2], [4.0, 0.0], [2.5, 3.3]] {
            let v = b.value_grad(&x, &mut grad).unwrap();
            assert!((v - (2.0 * x[0] - 0.5 * x[1] + 1.0)).abs() < 1e-5, "{v} at {x:?}");
            assert!((grad[0] - 2.0).abs() < 1e-5 && (grad[1] + 0.5).abs() < 1e-5, "{grad:?}");
        }
    }

    #[test]
    fn outside_the_grid_is_an_error_not_a_clamp() {
        let g = grid2(false);
        let b = GridBarrier::new(&g, vec![0.0; g.len()]);
        let mut grad = [0.0; 2];
        assert!(matches!(b.value_grad(&[4.5, 1.0], &mut grad), Err(BarrierError::OutsideGrid { axis: 0, .. })));
        assert!(matches!(b.value_grad(&[1.0, f64::NAN], &mut grad), Err(BarrierError::NonFinite { axis: 1 })));
    }

    #[test]
    fn periodic_axes_wrap() {
        let g = grid2(true);
        let b = GridBarrier::new(&g, g.sample(|x| x[1].sin()));
        let mut grad = [0.0; 2];
        let a = b.value_grad(&[1.0, 0.1], &mut grad).unwrap();
        let c = b.value_grad(&[1.0, 0.1 + 2.0 * std::f64::consts::PI], &mut grad).unwrap();
        assert!((a - c).abs() < 1e-9);
        // Between the last node and the first (across the seam).
        let v = b.value_grad(&[1.0, 2.0 * std::f64::consts::PI - 0.05], &mut grad).unwrap();
        assert!((v - (-0.05f64).sin()).abs() < 0.02, "{v}");
        assert!((grad[1] - 1.0).abs() < 0.05, "{grad:?}");
    }
}
