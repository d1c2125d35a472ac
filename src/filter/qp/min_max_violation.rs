//! The infeasible case on the fast path: the box point that minimises the largest violation
//! `t = max_k (b_k - a_k · u)`, a linear program in `(u, t)` solved by enumerating its vertices.
//!
//! Owns: that enumeration, on the stack. It must not allocate; stage 2 (the closest such point
//! to `u_nom`) is the QP of `closed_form` or `active_set` under a shift.

use super::projection::gauss;
use super::rows::{clamp_near_box, column_scale, decode, dot, next_combination, row_of, row_tolerance, Bound};
use super::{BoxQp, BOX_REL, MAX_DIM, MAX_K, MAX_M};

/// The LP `min t  s.t.  a_k · u + t >= b_k, lo <= u <= hi` by enumeration of its vertices (its
/// feasible set contains no line, so a vertex is optimal): each vertex fixes some controls at
/// bounds and makes one more row tight than there are free controls. Returns `u` and `t*`.
pub(super) fn min_max_violation(p: &BoxQp, m: usize, k: usize, scale: f64) -> Option<([f64; MAX_M], f64)> {
    if k == 0 {
        return None;
    }
    let mut tol = [0.0; MAX_K];
    let mut col = [1.0; MAX_DIM];
    for j in 0..m {
        col[j] = column_scale(p.lo[j], p.hi[j]);
    }
    let mut t_scale: f64 = 0.0;
    for i in 0..k {
        let a = row_of(p.a, m, i);
        tol[i] = row_tolerance(a, p.b[i], p.lo, p.hi);
        let reach: f64 = (0..m).map(|j| a[j].abs() * col[j]).sum();
        t_scale = t_scale.max(p.b[i].abs() + reach);
    }
    let t_scale = if t_scale > 0.0 { t_scale } else { 1.0 };
    let box_tol = BOX_REL * scale;
    let slop = [box_tol; MAX_M];
    let admissible = |x: &mut [f64], t: f64| {
        clamp_near_box(p.lo, p.hi, &slop[..m], x)
            && (0..k).all(|i| dot(row_of(p.a, m, i), x) + t - p.b[i] >= -0.5 * tol[i])
    };
    let mut bounds = [Bound::Free; MAX_M];
    let mut free = [0usize; MAX_M];
    let mut idx = [0usize; MAX_DIM];
    let mut best: Option<(f64, [f64; MAX_M])> = None;
    for pattern in 0..3usize.pow(m as u32) {
        if !decode(pattern, None, p.lo, p.hi, &mut bounds[..m]) {
            continue;
        }
        let mut base = [0.0; MAX_M];
        let mut f = 0;
        for j in 0..m {
            match bounds[j] {
                Bound::Free => {
                    free[f] = j;
                    f += 1;
                }
                Bound::Lower => base[j] = p.lo[j],
                Bound::Upper => base[j] = p.hi[j],
            }
        }
        let n = f + 1;
        if k < n {
            continue;
        }
        for (i, slot) in idx[..n].iter_mut().enumerate() {
            *slot = i;
        }
        loop {
            let (mut mat, mut rhs, mut z) = ([0.0; MAX_DIM * MAX_DIM], [0.0; MAX_DIM], [0.0; MAX_DIM]);
            for (i, &row) in idx[..n].iter().enumerate() {
                let a = row_of(p.a, m, row);
                for q in 0..f {
                    mat[i * n + q] = a[free[q]] * col[free[q]];
                }
                mat[i * n + f] = t_scale;
                rhs[i] = p.b[row] - dot(a, &base[..m]);
            }
            if gauss(n, &mut mat[..n * n], &mut rhs[..n], &mut z[..n]) {
                let mut x = base;
                for q in 0..f {
                    x[free[q]] = z[q] * col[free[q]];
                }
                let t = z[f] * t_scale;
                let better = best.is_none_or(|(best_t, _)| t < best_t);
                if better && admissible(&mut x[..m], t) {
                    best = Some((t, x));
                }
            }
            if !next_combination(&mut idx[..n], k) {
                break;
            }
        }
    }
    best.map(|(t, x)| (x, t))
}
