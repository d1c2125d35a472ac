//! The switching sets of one transition `q -> q'` and the target its refinement is solved against.
//!
//! On the grid, with `h_q` and `h_q'` the two modes' CBFs and `g` the guard (`>= 0` inside, closed):
//!
//! ```text
//!     S  = Guard ∩ C_q ∩ C_q'        min(g, h_q, h_q')
//!     U  = (Guard ∩ C_q) \ C_q'      min(g, h_q, -h_q')
//!     l  = min(h_q, max(-g, h_q'))   before the guard (g < 0): stay in C_q, and avoid U later
//!     l  = min(h_q, h_q')            on the guard (g >= 0): the state has switched, and must lie
//!                                    in both sets
//! ```
//!
//! The guard is closed, so a node on it (the ACC grid has a node layer on `p = 100`) has switched:
//! it must be in `C_q'`, and `l` there is `min(h_q, h_q')`, negative by exactly as much as the node
//! lies outside `C_q'`. That value, not a rounded `-0.0` or a clipped `-eps`, is what the solver
//! carries back and what the multilinear interpolant blends across the guard's face: between a
//! node of `S` and a node of `U` the interpolated target follows `h_q'` itself, so the refined set
//! meets the guard only where the next mode's set does. Every node of `U` has `l < 0`, hence
//! `refined < 0`: the invariant the report checks (`guard_invariant`).
//!
//! A grid need not have a node layer on the guard (the Dubins grid's nodes miss `x = 8` by a
//! quarter of a cell). A node before the guard whose cell the guard crosses (a face neighbour lies
//! strictly inside it) is treated as on it: `l = min(h_q, h_q')` there too. Then at every node of a cell the
//! guard crosses, `refined <= l <= h_q'`; with a grid `h_q'`, multilinear interpolation keeps the
//! order, so a state in such a cell with `refined >= 0` has `h_q' >= 0`: it switches into the next
//! set wherever inside the cell the guard lies. The price is one cell of the next set's
//! requirement before the guard.
//!
//! Owns: building `S`, `U`, `l` and `back_unsafe` from sampled grids. It must not solve anything.

use crate::grid::{Grid, MAX_AXES};

/// The sampled sets of one transition.
#[derive(Debug, Clone)]
pub struct SwitchingSets {
    pub safe_switching: Vec<f32>,
    pub unsafe_switching: Vec<f32>,
    /// The refinement's target `l`.
    pub target: Vec<f32>,
}

/// `S`, `U` and `l` from the sampled `h_q`, `h_q'` and guard (all of one length, on `grid`).
pub fn switching_sets(grid: &Grid, h_q: &[f32], h_next: &[f32], guard: &[f32]) -> SwitchingSets {
    let len = h_q.len();
    let as_seen = target_guard(grid, guard);
    let mut out = SwitchingSets {
        safe_switching: Vec::with_capacity(len),
        unsafe_switching: Vec::with_capacity(len),
        target: Vec::with_capacity(len),
    };
    for i in 0..len {
        let (h, hn, g) = (h_q[i], h_next[i], guard[i]);
        out.safe_switching.push(g.min(h).min(hn));
        out.unsafe_switching.push(g.min(h).min(-hn));
        out.target.push(target_at(h, hn, as_seen[i].max(g)));
    }
    out
}

/// The guard as the target sees it: `g` itself, except `0` (on the guard) at a node before it
/// whose cell the guard crosses, i.e. with a face neighbour strictly inside it (periodic axes
/// wrap). A node layer on the guard (the ACC grid's `p = 100`) leaves the nodes before it as they
/// are. The refined CBF drops where this guard begins, so the filter and the repair take their
/// one-sided differences across it too.
pub fn target_guard(grid: &Grid, guard: &[f32]) -> Vec<f32> {
    crosses_cell(grid, guard).into_iter().zip(guard).map(|(c, &g)| if c { g.max(0.0) } else { g }).collect()
}

/// Whether each node lies on the guard or has a face neighbour strictly inside it.
fn crosses_cell(grid: &Grid, guard: &[f32]) -> Vec<bool> {
    let n = grid.ndim();
    let shape = grid.shape();
    let strides = grid.strides();
    (0..guard.len())
        .map(|i| {
            if guard[i] >= 0.0 {
                return true;
            }
            let mut idx = [0usize; MAX_AXES];
            grid.unravel(i, &mut idx[..n]);
            (0..n).any(|a| {
                let periodic = grid.axis(a).periodic;
                let base = i - idx[a] * strides[a];
                [-1isize, 1].iter().any(|&off| {
                    let k = idx[a] as isize + off;
                    let k = if (0..shape[a] as isize).contains(&k) {
                        k as usize
                    } else if periodic {
                        k.rem_euclid(shape[a] as isize) as usize
                    } else {
                        return false;
                    };
                    guard[base + k * strides[a]] > 0.0
                })
            })
        })
        .collect()
}

/// `l` at one point: `min(h_q, max(-g, h_q'))` before the guard, `min(h_q, h_q')` on it.
pub fn target_at(h_q: f32, h_next: f32, guard: f32) -> f32 {
    if guard >= 0.0 {
        h_q.min(h_next)
    } else {
        h_q.min((-guard).max(h_next))
    }
}

/// `back_unsafe = min(h_q, -h_{q,q'})`: the states of `C_q` the refinement took out.
pub fn back_unsafe(h_q: &[f32], refined: &[f32]) -> Vec<f32> {
    h_q.iter().zip(refined).map(|(h, r)| h.min(-r)).collect()
}

/// Nodes of `U` (`unsafe_switching >= 0`) whose refined value is `>= 0`: none, on a sound grid.
pub fn unsafe_nodes_inside(unsafe_switching: &[f32], refined: &[f32]) -> usize {
    unsafe_switching.iter().zip(refined).filter(|(u, r)| **u >= 0.0 && **r >= 0.0).count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_guard_node_outside_the_next_set_is_as_negative_as_it_lies_outside() {
        // On the guard (g = 0 exactly) with h_q' = -3: l = -3, not -0.0.
        assert_eq!(target_at(5.0, -3.0, 0.0), -3.0);
        assert!(target_at(5.0, -3.0, 0.0).is_sign_negative());
        // Before the guard the next set does not bind yet: l = min(h_q, -g).
        assert_eq!(target_at(5.0, -3.0, -2.0), 2.0);
        assert_eq!(target_at(1.0, -3.0, -2.0), 1.0);
        // Inside the guard and inside both sets: the smaller of the two.
        assert_eq!(target_at(5.0, 2.0, 4.0), 2.0);
        // U's nodes have l < 0, and S's l >= 0.
        let line = |k| Grid::new(vec![crate::grid::Axis { lo: 0.0, hi: 1.0, points: k, periodic: false }], 64).unwrap();
        let s = switching_sets(&line(4), &[5.0; 4], &[-3.0, 2.0, -1.0, -1.0], &[1.0, 0.5, -1.0, -2.0]);
        assert!(s.unsafe_switching[0] >= 0.0 && s.target[0] < 0.0);
        assert!(s.safe_switching[1] >= 0.0 && s.target[1] >= 0.0);
        // The guard crosses node 2's cell (node 1 is inside it): it must be in the next set already.
        assert!(s.unsafe_switching[2] < 0.0 && s.target[2] == -1.0);
        // Node 3 is a cell further: the next set does not bind yet.
        assert!(s.unsafe_switching[3] < 0.0 && s.target[3] == 2.0);
    }

    #[test]
    fn a_guard_between_nodes_keeps_the_interpolated_refined_set_inside_the_next_set() {
        // The guard x >= 0.45 lies inside the cell [0.4, 0.5] of an 11-node grid on [0, 1]; h_q' is
        // negative before x = 0.5 and steep. Wherever the interpolated target is >= 0 past the
        // guard, the interpolated h_q' is too (the rule before the guard alone gives l = 0.025 at
        // x = 0.45, where h_q' = -0.5).
        let g = Grid::new(vec![crate::grid::Axis { lo: 0.0, hi: 1.0, points: 11, periodic: false }], 64).unwrap();
        let xs: Vec<f64> = (0..11).map(|k| k as f64 / 10.0).collect();
        let h_next: Vec<f32> = xs.iter().map(|x| (10.0 * (x - 0.5)) as f32).collect();
        let guard: Vec<f32> = xs.iter().map(|x| (x - 0.45) as f32).collect();
        let s = switching_sets(&g, &[1.0; 11], &h_next, &guard);
        for i in 0..10 {
            for t in [0.0f32, 0.25, 0.5, 0.75, 1.0] {
                let l = s.target[i] * (1.0 - t) + s.target[i + 1] * t;
                let hn = h_next[i] * (1.0 - t) + h_next[i + 1] * t;
                let x = (xs[i] + t as f64 * 0.1) as f32;
                if x >= 0.45 && l >= 0.0 {
                    assert!(hn >= 0.0, "x = {x}: l = {l} but h_q' = {hn}");
                }
            }
        }
        assert!(s.target[4] < 0.0, "the node before the guard in its cell takes h_q'");
    }

    #[test]
    fn unsafe_nodes_inside_counts_only_nodes_in_both() {
        assert_eq!(unsafe_nodes_inside(&[0.0, 1.0, -1.0, 2.0], &[0.0, -1.0, 3.0, 0.5]), 2);
    }
}
