//! One control: the filter QP as an intersection of intervals.
//!
//! Owns: the closed form for `m = 1`, for the QP and for its stage 2 under a shift. It must not
//! allocate.

use super::rows::{clamp, row_tolerance, Shift};
use super::{BoxQp, MAX_M};

/// One control: intersect the intervals `a_k u >= b_k - shift` with the box and clamp `u_nom` into
/// the result. `None` when the intersection is empty beyond tolerance.
pub(super) fn closed_form(p: &BoxQp, k: usize, shift: Shift) -> Option<[f64; MAX_M]> {
    let (lo, hi) = (p.lo[0], p.hi[0]);
    let tol = |i: usize| shift.tol(row_tolerance(&p.a[i..i + 1], p.b[i], p.lo, p.hi));
    let (mut left, mut right) = (lo, hi);
    for i in 0..k {
        let (a, c) = (p.a[i], p.b[i] - shift.t);
        if a > 0.0 {
            left = left.max(c / a);
        } else if a < 0.0 {
            right = right.min(c / a);
        } else if c > tol(i) {
            return None;
        }
    }
    // An interval inverted by round-off still yields its nearest point; the check below decides.
    let x = clamp(clamp(p.u_nom[0], left.min(right), left.max(right)), lo, hi);
    let holds = (0..k).all(|i| p.a[i] * x - (p.b[i] - shift.t) >= -0.5 * tol(i));
    holds.then_some([x, 0.0, 0.0])
}
