//! Implicit sets: a set is a function that is `>= 0` inside.
//!
//! Owns: the `ImplicitSet` algebra (intersection = min, union = max, complement = negation, boxes)
//! and its evaluation at a state or on a grid. It must not parse JSON; `spec` builds sets from the
//! wire format and hands over compiled ones.

use crate::expr::Expr;
use crate::grid::Grid;

/// A set `{x : value(x) >= 0}` described by a function of the state.
#[derive(Debug, Clone)]
pub enum ImplicitSet {
    /// `{x : e(x) >= 0}`.
    Expr(Expr),
    /// Intersection: the minimum of the members.
    All(Vec<ImplicitSet>),
    /// Union: the maximum of the members.
    Any(Vec<ImplicitSet>),
    /// Complement: the negation.
    Not(Box<ImplicitSet>),
    /// An axis-aligned box; `None` is unbounded on that side.
    Box { lo: Vec<Option<f64>>, hi: Vec<Option<f64>> },
}

/// The value a box with no bounded side takes everywhere (inside).
const UNBOUNDED_BOX_VALUE: f64 = 1.0;

impl ImplicitSet {
    /// The implicit function at `x`: `>= 0` exactly on the set.
    pub fn value(&self, x: &[f64]) -> f64 {
        match self {
            ImplicitSet::Expr(e) => e.eval(x),
            ImplicitSet::All(sets) => sets.iter().map(|s| s.value(x)).fold(f64::INFINITY, f64::min),
            ImplicitSet::Any(sets) => sets.iter().map(|s| s.value(x)).fold(f64::NEG_INFINITY, f64::max),
            ImplicitSet::Not(s) => -s.value(x),
            ImplicitSet::Box { lo, hi } => {
                let mut v = f64::INFINITY;
                for (i, &xi) in x.iter().enumerate() {
                    if let Some(l) = lo[i] {
                        v = v.min(xi - l);
                    }
                    if let Some(h) = hi[i] {
                        v = v.min(h - xi);
                    }
                }
                if v.is_infinite() {
                    UNBOUNDED_BOX_VALUE
                } else {
                    v
                }
            }
        }
    }

    /// Whether `x` lies in the set.
    pub fn contains(&self, x: &[f64]) -> bool {
        self.value(x) >= 0.0
    }

    /// The intersection of two sets.
    pub fn intersection(self, other: ImplicitSet) -> ImplicitSet {
        ImplicitSet::All(vec![self, other])
    }

    /// The union of two sets.
    pub fn union(self, other: ImplicitSet) -> ImplicitSet {
        ImplicitSet::Any(vec![self, other])
    }

    /// The complement of a set.
    pub fn complement(self) -> ImplicitSet {
        ImplicitSet::Not(Box::new(self))
    }

    /// The implicit function sampled at every node of `grid`.
    pub fn sample(&self, grid: &Grid) -> Vec<f32> {
        grid.sample(|x| self.value(x))
    }

    /// Nesting depth of the set description (a plain expression or box is 1).
    pub fn depth(&self) -> usize {
        match self {
            ImplicitSet::Expr(_) | ImplicitSet::Box { .. } => 1,
            ImplicitSet::All(s) | ImplicitSet::Any(s) => 1 + s.iter().map(ImplicitSet::depth).max().unwrap_or(0),
            ImplicitSet::Not(s) => 1 + s.depth(),
        }
    }
}

/// Pointwise minimum of two sampled implicit functions (intersection on the grid).
pub fn min_grids(a: &[f32], b: &[f32]) -> Vec<f32> {
    a.iter().zip(b).map(|(x, y)| x.min(*y)).collect()
}

/// Pointwise maximum of two sampled implicit functions (union on the grid).
pub fn max_grids(a: &[f32], b: &[f32]) -> Vec<f32> {
    a.iter().zip(b).map(|(x, y)| x.max(*y)).collect()
}

/// Pointwise negation of a sampled implicit function (complement on the grid).
pub fn negate_grid(a: &[f32]) -> Vec<f32> {
    a.iter().map(|x| -x).collect()
}

/// Number of grid nodes inside a sampled set (`value >= 0`).
pub fn count_inside(a: &[f32]) -> usize {
    a.iter().filter(|v| **v >= 0.0).count()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::expr::{Limits, Scope};
    use crate::grid::{Axis, Grid};

    fn e(src: &str) -> ImplicitSet {
        let vars = ["x", "y"];
        ImplicitSet::Expr(Expr::compile(src, &Scope { vars: &vars, params: &[] }, &Limits::default()).unwrap())
    }

    #[test]
    fn algebra_is_min_max_negation() {
        let disc = e("1 - x^2 - y^2");
        let half = e("x");
        assert!(disc.clone().intersection(half.clone()).contains(&[0.5, 0.0]));
        assert!(!disc.clone().intersection(half.clone()).contains(&[-0.5, 0.0]));
        assert!(disc.clone().union(half.clone()).contains(&[3.0, 0.0]));
        assert!(!disc.clone().union(half.clone()).contains(&[-3.0, 0.0]));
        assert!(disc.clone().complement().contains(&[2.0, 2.0]));
        assert_eq!(disc.clone().complement().value(&[0.0, 0.0]), -1.0);
    }

    #[test]
    fn box_distances_respect_unbounded_sides() {
        let b = ImplicitSet::Box { lo: vec![Some(0.0), None], hi: vec![Some(2.0), Some(1.0)] };
        assert_eq!(b.value(&[0.5, -100.0]), 0.5);
        assert_eq!(b.value(&[1.5, 0.75]), 0.25);
        assert!(b.value(&[3.0, 0.0]) < 0.0);
        let open = ImplicitSet::Box { lo: vec![None, None], hi: vec![None, None] };
        assert!(open.contains(&[1e9, -1e9]));
    }

    #[test]
    fn sampling_matches_pointwise_values() {
        let g = Grid::new(vec![Axis { lo: -2.0, hi: 2.0, points: 5, periodic: false }; 2], 100).unwrap();
        let s = e("1 - x^2 - y^2").intersection(e("x"));
        let v = s.sample(&g);
        assert_eq!(v.len(), 25);
        assert_eq!(count_inside(&v), 4); // (0,0), (1,0), (0,1), (0,-1)
        assert_eq!(s.depth(), 2);
    }
}
