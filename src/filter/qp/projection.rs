//! The exact projection onto one active set: controls fixed at bounds, some rows tight, the free
//! controls moved as little as possible, with the multipliers of the KKT check. Shared by the
//! fast path's enumeration and by the polish of clarabel's answers.
//!
//! Owns: that projection, its scratch space (on the stack or on the heap) and the small dense
//! solves behind it. It must not choose active sets: its callers enumerate them.

use super::rows::{column_scale, dot, norm2, Bound, Constraints};

/// A row whose part orthogonal to the others is below this fraction of its norm is a combination
/// of them.
const DEPENDENT_REL: f64 = 1e-8;
/// Smallest admissible pivot of a row-equilibrated square solve.
const PIVOT_MIN: f64 = 1e-12;

/// Scratch space of one active-set solve with up to `s` tight rows over m controls.
pub(super) struct Work<'a> {
    pub(super) free: &'a mut [usize],  // m
    pub(super) r: &'a mut [f64],       // s * m: the tight rows restricted to the free controls
    pub(super) c: &'a mut [f64],       // s: their residuals at the starting point
    pub(super) norms: &'a mut [f64],   // s
    pub(super) tri: &'a mut [f64],     // s * s
    pub(super) q: &'a mut [f64],       // s * m: orthonormal rows
    pub(super) square: &'a mut [f64],  // m * m
    pub(super) keep: &'a mut [bool],   // s
    pub(super) delta: &'a mut [f64],   // m
    pub(super) lam_raw: &'a mut [f64], // s: multipliers of the raw rows
}

/// The heap-backed scratch of the clarabel path's polish.
pub(super) struct HeapWork {
    pub(super) free: Vec<usize>,
    pub(super) r: Vec<f64>,
    pub(super) c: Vec<f64>,
    pub(super) norms: Vec<f64>,
    pub(super) tri: Vec<f64>,
    pub(super) q: Vec<f64>,
    pub(super) square: Vec<f64>,
    pub(super) keep: Vec<bool>,
    pub(super) delta: Vec<f64>,
    pub(super) lam_raw: Vec<f64>,
}

impl HeapWork {
    pub(super) fn new(m: usize, s: usize) -> Self {
        HeapWork {
            free: vec![0; m],
            r: vec![0.0; s * m],
            c: vec![0.0; s],
            norms: vec![0.0; s],
            tri: vec![0.0; s * s],
            q: vec![0.0; s * m],
            square: vec![0.0; m * m],
            keep: vec![false; s],
            delta: vec![0.0; m],
            lam_raw: vec![0.0; s],
        }
    }

    pub(super) fn work(&mut self) -> Work<'_> {
        Work {
            free: &mut self.free,
            r: &mut self.r,
            c: &mut self.c,
            norms: &mut self.norms,
            tri: &mut self.tri,
            q: &mut self.q,
            square: &mut self.square,
            keep: &mut self.keep,
            delta: &mut self.delta,
            lam_raw: &mut self.lam_raw,
        }
    }
}

/// One active set: the controls at their `bounds` are fixed there exactly, the rows `g` of `cons`
/// are tight, and the free controls move as little from `x0` as possible. Writes the point to `x`,
/// each tight row's multiplier in distance units (multiplier times the row's norm over the free
/// controls) to `lam`, and each bound's multiplier to `mu` (zero for free controls). A square
/// system is solved directly, so that its accuracy depends on the rows' conditioning and not on
/// that of their Gram matrix. With `drop_dependent` a row that is numerically a combination of the
/// others is left out (`lam = 0`); without it the call returns false, as it does when singular.
#[allow(clippy::too_many_arguments)]
pub(super) fn solve_active(
    cons: &Constraints,
    lo: &[f64],
    hi: &[f64],
    bounds: &[Bound],
    g: &[usize],
    x0: &[f64],
    drop_dependent: bool,
    w: &mut Work,
    x: &mut [f64],
    lam: &mut [f64],
    mu: &mut [f64],
) -> bool {
    let m = cons.m;
    let mut f = 0;
    for j in 0..m {
        x[j] = match bounds[j] {
            Bound::Free => {
                w.free[f] = j;
                f += 1;
                x0[j]
            }
            Bound::Lower => lo[j],
            Bound::Upper => hi[j],
        };
    }
    let s = g.len();
    if s > f && !drop_dependent {
        return false;
    }
    for (i, &row) in g.iter().enumerate() {
        let a = cons.row(row);
        w.c[i] = cons.c[row] - dot(a, &x[..m]);
        for q in 0..f {
            w.r[i * f + q] = a[w.free[q]];
        }
        w.norms[i] = norm2(&w.r[i * f..(i + 1) * f]);
    }
    let delta = &mut w.delta[..f];
    if s == 0 {
        delta.fill(0.0);
    } else if s == f && !drop_dependent {
        let scale = |q: usize| column_scale(lo[w.free[q]], hi[w.free[q]]);
        for i in 0..s {
            for q in 0..f {
                w.square[i * f + q] = w.r[i * f + q] * scale(q);
            }
        }
        w.lam_raw[..s].copy_from_slice(&w.c[..s]);
        if !gauss(f, &mut w.square[..f * f], &mut w.lam_raw[..s], delta) {
            return false;
        }
        for (q, d) in delta.iter_mut().enumerate() {
            *d *= scale(q);
        }
        // The multipliers solve r^T lam = delta.
        for i in 0..s {
            for q in 0..f {
                w.square[q * s + i] = w.r[i * f + q];
            }
        }
        w.c[..f].copy_from_slice(delta);
        if !gauss(s, &mut w.square[..s * s], &mut w.c[..s], &mut w.lam_raw[..s]) {
            return false;
        }
    } else {
        for i in 0..s {
            if w.norms[i] > 0.0 {
                let inv = 1.0 / w.norms[i];
                w.r[i * f..(i + 1) * f].iter_mut().for_each(|v| *v *= inv);
                w.c[i] *= inv;
            }
        }
        let ok = min_norm_correction(
            f,
            &w.r[..s * f],
            &w.c[..s],
            drop_dependent,
            &mut w.tri[..s * s],
            &mut w.q[..s * f],
            &mut w.lam_raw[..s],
            &mut w.keep[..s],
            delta,
        );
        if !ok {
            return false;
        }
        for i in 0..s {
            w.lam_raw[i] = if w.norms[i] > 0.0 { w.lam_raw[i] / w.norms[i] } else { 0.0 };
        }
    }
    for q in 0..f {
        x[w.free[q]] += w.delta[q];
    }
    for i in 0..s {
        lam[i] = w.lam_raw[i] * w.norms[i];
    }
    for j in 0..m {
        let pull = x[j] - x0[j] - (0..s).map(|i| w.lam_raw[i] * cons.row(g[i])[j]).sum::<f64>();
        mu[j] = match bounds[j] {
            Bound::Free => 0.0,
            Bound::Lower => pull,
            Bound::Upper => -pull,
        };
    }
    true
}

/// The smallest `delta` (n entries) with `r_i · delta = c_i` for the s rows of `r` (row-major), as
/// `delta = sum lam_i r_i`. The rows are orthonormalised by modified Gram-Schmidt with a second
/// pass (`q`: s*n scratch, `tri`: s*s for `r = tri q`), so that the error grows with the rows'
/// condition number, not with its square as through their Gram matrix. A row that is numerically a
/// combination of earlier ones makes the call return false, or is left out (`keep[i] = false`,
/// `lam[i] = 0`) when `drop_dependent`.
#[allow(clippy::too_many_arguments)]
pub(super) fn min_norm_correction(
    n: usize,
    r: &[f64],
    c: &[f64],
    drop_dependent: bool,
    tri: &mut [f64],
    q: &mut [f64],
    lam: &mut [f64],
    keep: &mut [bool],
    delta: &mut [f64],
) -> bool {
    let s = c.len();
    tri[..s * s].fill(0.0);
    for i in 0..s {
        let (done, rest) = q.split_at_mut(i * n);
        let v = &mut rest[..n];
        v.copy_from_slice(&r[i * n..(i + 1) * n]);
        let size = norm2(v);
        for _pass in 0..2 {
            for j in (0..i).filter(|&j| keep[j]) {
                let qj = &done[j * n..(j + 1) * n];
                let h = dot(qj, v);
                v.iter_mut().zip(qj).for_each(|(x, y)| *x -= h * y);
                tri[i * s + j] += h;
            }
        }
        let rest_norm = norm2(v);
        if size > 0.0 && rest_norm > DEPENDENT_REL * size {
            v.iter_mut().for_each(|x| *x /= rest_norm);
            tri[i * s + i] = rest_norm;
            keep[i] = true;
        } else if drop_dependent {
            keep[i] = false;
        } else {
            return false;
        }
    }
    // delta = sum y_j q_j with tri y = c (forward), and tri^T lam = y (backward).
    for i in 0..s {
        if !keep[i] {
            lam[i] = 0.0;
            continue;
        }
        let mut v = c[i];
        for j in (0..i).filter(|&j| keep[j]) {
            v -= tri[i * s + j] * lam[j];
        }
        lam[i] = v / tri[i * s + i];
    }
    delta[..n].fill(0.0);
    for j in (0..s).filter(|&j| keep[j]) {
        for (d, qj) in delta.iter_mut().zip(&q[j * n..(j + 1) * n]) {
            *d += lam[j] * qj;
        }
    }
    for i in (0..s).rev() {
        if !keep[i] {
            continue;
        }
        let mut v = lam[i];
        for j in (i + 1..s).filter(|&j| keep[j]) {
            v -= tri[j * s + i] * lam[j];
        }
        lam[i] = v / tri[i * s + i];
    }
    true
}

/// Solves the n x n system `mat x = rhs` (row-major; both are overwritten) by Gaussian elimination
/// with row equilibration and partial pivoting. False when numerically singular.
pub(super) fn gauss(n: usize, mat: &mut [f64], rhs: &mut [f64], x: &mut [f64]) -> bool {
    for i in 0..n {
        let s = mat[i * n..(i + 1) * n].iter().fold(0.0, |acc: f64, v| acc.max(v.abs()));
        if s == 0.0 {
            return false;
        }
        mat[i * n..(i + 1) * n].iter_mut().for_each(|v| *v /= s);
        rhs[i] /= s;
    }
    for col in 0..n {
        let mut pivot = col;
        for i in col + 1..n {
            if mat[i * n + col].abs() > mat[pivot * n + col].abs() {
                pivot = i;
            }
        }
        let size = mat[pivot * n + col].abs();
        if size.is_nan() || size < PIVOT_MIN {
            return false;
        }
        if pivot != col {
            for j in 0..n {
                mat.swap(pivot * n + j, col * n + j);
            }
            rhs.swap(pivot, col);
        }
        for i in col + 1..n {
            let factor = mat[i * n + col] / mat[col * n + col];
            for j in col..n {
                mat[i * n + j] -= factor * mat[col * n + j];
            }
            rhs[i] -= factor * rhs[col];
        }
    }
    for i in (0..n).rev() {
        let mut v = rhs[i];
        for j in i + 1..n {
            v -= mat[i * n + j] * x[j];
        }
        x[i] = v / mat[i * n + i];
    }
    x[..n].iter().all(|v| v.is_finite())
}
