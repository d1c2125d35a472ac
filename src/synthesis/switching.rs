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
//! Owns: building `S`, `U`, `l` and `back_unsafe` from sampled grids. It must not solve anything.

/// The sampled sets of one transition.
#[derive(Debug, Clone)]
pub struct SwitchingSets {
    pub safe_switching: Vec<f32>,
    pub unsafe_switching: Vec<f32>,
    /// The refinement's target `l`.
    pub target: Vec<f32>,
}

/// `S`, `U` and `l` from the sampled `h_q`, `h_q'` and guard (all of one length).
pub fn switching_sets(h_q: &[f32], h_next: &[f32], guard: &[f32]) -> SwitchingSets {
    let len = h_q.len();
    let mut out = SwitchingSets {
        safe_switching: Vec::with_capacity(len),
        unsafe_switching: Vec::with_capacity(len),
        target: Vec::with_capacity(len),
    };
    for i in 0..len {
        let (h, hn, g) = (h_q[i], h_next[i], guard[i]);
        out.safe_switching.push(g.min(h).min(hn));
        out.unsafe_switching.push(g.min(h).min(-hn));
        out.target.push(target_at(h, hn, g));
    }
    out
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
        let s = switching_sets(&[5.0, 5.0, 5.0], &[-3.0, 2.0, -1.0], &[0.0, 0.0, -1.0]);
        assert!(s.unsafe_switching[0] >= 0.0 && s.target[0] < 0.0);
        assert!(s.safe_switching[1] >= 0.0 && s.target[1] >= 0.0);
        assert!(s.unsafe_switching[2] < 0.0 && s.target[2] > 0.0);
    }

    #[test]
    fn unsafe_nodes_inside_counts_only_nodes_in_both() {
        assert_eq!(unsafe_nodes_inside(&[0.0, 1.0, -1.0, 2.0], &[0.0, -1.0, 3.0, 0.5]), 2);
    }
}
