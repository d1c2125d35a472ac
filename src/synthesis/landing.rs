//! The next mode's set where a switch lands: `h_q'(R(x))` on the grid of the mode before the
//! switch, for a transition with a reset map `x+ = R(x)` (docs/method.md, "Reset maps").
//!
//! Without a reset the next mode's samples are used as they are (`R(x) = x` is a node). With one,
//! an analytic CBF is evaluated exactly at `R(x)` and a grid one is interpolated multilinearly
//! there; periodic components of `R(x)` wrap into their range. A point that `R` maps off the grid
//! counts as outside the next set: its value is `min(h_q'(y), -d)` with `y` the nearest point of
//! the grid and `d > 0` the distance to it, negative and continuous across the grid's edge.
//!
//! Owns: that read. It must not decide which set is read (local or certified): `chain` does.

use std::borrow::Cow;

use rayon::prelude::*;

use crate::expr::Expr;
use crate::grid::{Grid, MAX_AXES};
use crate::spec::Transition;

/// The next mode's set as the synthesis reads it.
#[derive(Debug, Clone, Copy)]
pub enum NextSet<'a> {
    /// An analytic CBF with its samples at the nodes.
    Analytic { cbf: &'a Expr, samples: &'a [f32] },
    /// A grid: the values at the nodes, interpolated between them.
    Grid(&'a [f32]),
}

impl<'a> NextSet<'a> {
    fn samples(&self) -> &'a [f32] {
        match *self {
            NextSet::Analytic { samples, .. } => samples,
            NextSet::Grid(values) => values,
        }
    }

    fn at(&self, grid: &Grid, y: &[f64]) -> f64 {
        match self {
            NextSet::Analytic { cbf, .. } => cbf.eval(y),
            NextSet::Grid(values) => grid.interpolate(values, y).unwrap_or(f64::NAN),
        }
    }
}

/// `next` read where transition `t` lands from every node: `next(R(x))`.
pub fn landing<'a>(grid: &Grid, t: &Transition, next: NextSet<'a>) -> Cow<'a, [f32]> {
    if t.reset.is_none() {
        return Cow::Borrowed(next.samples());
    }
    let n = grid.ndim();
    let values: Vec<f32> = (0..grid.len())
        .into_par_iter()
        .map(|node| {
            let (mut x, mut y) = ([0f64; MAX_AXES], [0f64; MAX_AXES]);
            grid.point(node, &mut x[..n]);
            t.land(grid, &x[..n], &mut y[..n]);
            value_at(grid, next, &mut y[..n]) as f32
        })
        .collect();
    Cow::Owned(values)
}

/// `next` at `y`, or below zero by the distance to the grid where `y` lies off it (`y` is
/// clamped onto the grid).
fn value_at(grid: &Grid, next: NextSet, y: &mut [f64]) -> f64 {
    if y.iter().any(|v| !v.is_finite()) {
        return f64::NEG_INFINITY;
    }
    let mut off = 0f64;
    for (a, v) in grid.axes().iter().zip(y.iter_mut()) {
        if !a.periodic {
            let c = v.clamp(a.lo, a.hi);
            off += (*v - c).powi(2);
            *v = c;
        }
    }
    let inside = next.at(grid, y);
    if off > 0.0 {
        inside.min(-off.sqrt())
    } else {
        inside
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::Automaton;

    fn automaton(reset: &str) -> Automaton {
        let spec = format!(
            r#"{{"name": "reset", "states": ["x", "v"], "controls": ["u"],
            "modes": [{{"name": "a", "f": ["v", "0"], "g": [["0"], ["1"]], "u_min": [-1], "u_max": [1], "cbf": "1 - x"}},
                      {{"name": "b", "f": ["v", "0"], "g": [["0"], ["1"]], "u_min": [-1], "u_max": [1], "cbf": "4 - v^2"}}],
            "transitions": [{{"from": "a", "to": "b", "guard": "x", "reset": {reset}}}],
            "grid": {{"lo": [-2, -2], "hi": [2, 2], "points": [9, 9]}}}}"#
        );
        Automaton::from_json(spec.as_bytes()).unwrap()
    }

    #[test]
    fn the_next_set_is_read_after_the_reset_and_off_the_grid_is_outside() {
        let aut = automaton(r#"["x", "2*v"]"#);
        let grid = &aut.grid;
        let cbf = &aut.modes[1].cbf;
        let samples = grid.sample(|x| cbf.eval(x));
        let analytic = landing(grid, &aut.transitions[0], NextSet::Analytic { cbf, samples: &samples });
        let interpolated = landing(grid, &aut.transitions[0], NextSet::Grid(&samples));
        let mut x = [0f64; 2];
        for node in 0..grid.len() {
            grid.point(node, &mut x);
            let v2 = 2.0 * x[1];
            if v2.abs() <= 2.0 {
                assert!((analytic[node] as f64 - (4.0 - v2 * v2)).abs() < 1e-5, "at {x:?}");
                // Interpolating a quadratic between nodes overestimates it by at most a cell's curvature.
                assert!((interpolated[node] as f64 - (4.0 - v2 * v2)).abs() <= 0.25 + 1e-5, "at {x:?}");
            } else {
                // 2v off the grid: outside, by at least the distance to the grid.
                assert!(analytic[node] < 0.0 && interpolated[node] < 0.0, "at {x:?}");
                assert!(analytic[node] as f64 <= -(v2.abs() - 2.0) + 1e-6);
            }
        }
        // Without a reset the samples are used as they are.
        let plain = automaton("null");
        assert!(matches!(landing(grid, &plain.transitions[0], NextSet::Grid(&samples)), Cow::Borrowed(_)));
    }
}
