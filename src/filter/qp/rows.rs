//! The rows, the box and the tolerance that every path of the filter QP shares: row access and
//! norms, the scale-aware tolerance, the classification of an answer, the QP's rows (or those of
//! its stage 2) gathered into caller-provided buffers, the encoding of active sets, combinations.
//!
//! Owns: these shared pieces and the stage-2 shift. It must not solve anything: each method lives in
//! its own file.

use super::{tolerance, violation, BoxQp, QpMethod, QpSolution, QpStatus, REL_TOL};

/// Stage 2's tolerance as a fraction of the usual one (see [`Shift`]).
const STAGE_TWO_FACTOR: f64 = 1e-3;
/// The precision of t*, relative to the largest row's scale: a few dozen ulps of round-off.
const T_STAR_REL: f64 = 1e-14;

/// Row k of a row-major matrix with m columns; empty when out of range.
pub(super) fn row_of(a: &[f64], m: usize, k: usize) -> &[f64] {
    k.checked_mul(m).and_then(|start| a.get(start..start.checked_add(m)?)).unwrap_or(&[])
}

pub(super) fn dot(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| a * b).sum()
}

/// Euclidean norm without underflow or overflow of the squares.
pub(super) fn norm2(x: &[f64]) -> f64 {
    let s = x.iter().fold(0.0, |acc: f64, v| acc.max(v.abs()));
    if s == 0.0 {
        return 0.0;
    }
    s * x.iter().map(|v| (v / s) * (v / s)).sum::<f64>().sqrt()
}

/// Clamps without the panic of `f64::clamp` (callers guarantee `lo <= hi`).
pub(super) fn clamp(x: f64, lo: f64, hi: f64) -> f64 {
    x.max(lo).min(hi)
}

pub(super) fn row_tolerance(a: &[f64], b: f64, lo: &[f64], hi: &[f64]) -> f64 {
    let reach: f64 = a.iter().zip(lo.iter().zip(hi)).map(|(a, (l, h))| a.abs() * l.abs().max(h.abs())).sum();
    REL_TOL * (b.abs() + reach)
}

/// The size of the problem's controls: the largest bound or nominal entry in magnitude.
pub(super) fn control_scale(p: &BoxQp) -> f64 {
    p.lo.iter().chain(p.hi).chain(p.u_nom).fold(0.0, |acc: f64, v| acc.max(v.abs()))
}

/// True when `u_nom` lies in the box exactly and satisfies every constraint within tolerance.
pub(super) fn is_unchanged(p: &BoxQp, m: usize, k: usize) -> bool {
    let in_box = (0..m).all(|j| p.lo[j] <= p.u_nom[j] && p.u_nom[j] <= p.hi[j]);
    in_box && satisfies_all(p, m, k, p.u_nom)
}

pub(super) fn satisfies_all(p: &BoxQp, m: usize, k: usize, u: &[f64]) -> bool {
    (0..k).all(|i| {
        let a = row_of(p.a, m, i);
        p.b[i] - dot(a, u) <= row_tolerance(a, p.b[i], p.lo, p.hi)
    })
}

/// The largest signed violation `max_k (b_k - a_k · u)` (negative when every row has slack).
pub(super) fn largest_violation(p: &BoxQp, m: usize, k: usize, u: &[f64]) -> f64 {
    (0..k).map(|i| p.b[i] - dot(row_of(p.a, m, i), u)).fold(f64::NEG_INFINITY, f64::max)
}

pub(super) fn unchanged(p: &BoxQp, u: &mut [f64], method: QpMethod) -> QpSolution {
    u.copy_from_slice(p.u_nom);
    QpSolution { status: QpStatus::Unchanged, max_violation: violation(p, p.u_nom), method }
}

/// Clamps `x` into the box, writes it to `u` and classifies it.
pub(super) fn finish(p: &BoxQp, m: usize, k: usize, x: &[f64], u: &mut [f64], method: QpMethod) -> QpSolution {
    for j in 0..m {
        u[j] = clamp(x[j], p.lo[j], p.hi[j]);
    }
    let status = if satisfies_all(p, m, k, u) { QpStatus::Modified } else { QpStatus::Infeasible };
    QpSolution { status, max_violation: violation(p, u), method }
}

/// The largest `|b_k| + sum_j |a_kj| max(|lo_j|, |hi_j|)`: the size of the rows' values.
pub(super) fn row_scale(p: &BoxQp, k: usize) -> f64 {
    (0..k).map(|i| tolerance(p, i) / REL_TOL).fold(0.0, f64::max)
}

// Constraints `a_k · u >= c_k` (within `tol_k`) in caller-provided buffers: the fast path keeps
// them on the stack, the clarabel path on the heap.

#[derive(Clone, Copy)]
pub(super) struct Constraints<'a> {
    pub(super) m: usize,
    pub(super) a: &'a [f64],
    pub(super) c: &'a [f64],
    pub(super) tol: &'a [f64],
}

impl Constraints<'_> {
    pub(super) fn len(&self) -> usize {
        self.c.len()
    }

    pub(super) fn row(&self, i: usize) -> &[f64] {
        &self.a[i * self.m..(i + 1) * self.m]
    }

    pub(super) fn slack(&self, i: usize, x: &[f64]) -> f64 {
        dot(self.row(i), x) - self.c[i]
    }

    /// `x` lies within `slop` of the box (see [`Constraints::box_slop`]) and, once clamped into it
    /// (in place), every row holds within half its tolerance (false on NaN).
    pub(super) fn admissible(&self, lo: &[f64], hi: &[f64], slop: &[f64], x: &mut [f64]) -> bool {
        if !clamp_near_box(lo, hi, slop, x) {
            return false;
        }
        (0..self.len()).all(|i| self.slack(i, x) >= -0.5 * self.tol[i])
    }

    /// How far each control of a candidate may overshoot the box before it is clamped back:
    /// `box_tol` for round-off, or more where every row that involves the control fixes it no
    /// better than that, `0.5 tol_k / |a_kj|` (a row of large values solved for a control with a
    /// tiny coefficient places it only that well, and a clamp by that much is within tolerance).
    pub(super) fn box_slop(&self, box_tol: f64, slop: &mut [f64]) {
        for (j, out) in slop.iter_mut().enumerate().take(self.m) {
            let mut loosest = f64::INFINITY;
            let mut involved = false;
            for i in 0..self.len() {
                let a = self.row(i)[j].abs();
                if a > 0.0 {
                    involved = true;
                    loosest = loosest.min(0.5 * self.tol[i] / a);
                }
            }
            *out = if involved { loosest.max(box_tol) } else { box_tol };
        }
    }
}

/// Clamps `x` into the box when control j lies within `slop[j]` of it; false (with `x` partly
/// clamped) when it does not, or on NaN.
pub(super) fn clamp_near_box(lo: &[f64], hi: &[f64], slop: &[f64], x: &mut [f64]) -> bool {
    for j in 0..lo.len() {
        if !(x[j] >= lo[j] - slop[j] && x[j] <= hi[j] + slop[j]) {
            return false;
        }
        x[j] = clamp(x[j], lo[j], hi[j]);
    }
    true
}

/// Which QP the rows describe: the filter's own, or stage 2 of an infeasible one (the box point
/// closest to `u_nom` among those whose largest violation is `t*`: rows `a_k · u >= b_k - t*`).
/// Stage 2 needs a tolerance only for the round-off in t*, so its tolerance is a fraction of the
/// usual one (a control whose effect on a row is below the usual tolerance is still placed
/// exactly) plus the precision of t* itself, which is relative to the largest row's scale.
#[derive(Debug, Clone, Copy)]
pub(super) struct Shift {
    pub(super) t: f64,
    pub(super) factor: f64,
    pub(super) absolute: f64,
}

impl Shift {
    pub(super) const NONE: Shift = Shift { t: 0.0, factor: 1.0, absolute: 0.0 };

    /// Stage 2 at `t`, for rows whose values reach `row_scale` (see [`row_scale`]).
    pub(super) fn stage_two(t: f64, row_scale: f64) -> Shift {
        Shift { t, factor: STAGE_TWO_FACTOR, absolute: T_STAR_REL * row_scale.max(t.abs()) }
    }

    pub(super) fn is_stage_two(&self) -> bool {
        self.factor != 1.0
    }

    /// The tolerance of a row whose usual tolerance is `row_tol`.
    pub(super) fn tol(&self, row_tol: f64) -> f64 {
        self.factor * row_tol + self.absolute
    }
}

/// Writes the QP's rows for right-hand sides `b_k - shift.t` into `a`, `c`, `tol` and returns how
/// many there are. Rows that every box point satisfies are left out.
/// `None` when some row holds nowhere in the box, so that the QP is infeasible.
#[allow(clippy::too_many_arguments)]
pub(super) fn qp_constraints(
    p: &BoxQp,
    m: usize,
    k: usize,
    shift: Shift,
    a: &mut [f64],
    c: &mut [f64],
    tol: &mut [f64],
) -> Option<usize> {
    let mut len = 0;
    for i in 0..k {
        let row = row_of(p.a, m, i);
        let rhs = p.b[i] - shift.t;
        let row_tol = shift.tol(row_tolerance(row, p.b[i], p.lo, p.hi));
        let (mut least, mut most) = (0.0, 0.0);
        for j in 0..m {
            let (x, y) = (row[j] * p.lo[j], row[j] * p.hi[j]);
            least += x.min(y);
            most += x.max(y);
        }
        if most < rhs - row_tol {
            return None;
        }
        // A zero row that got this far holds within its tolerance everywhere.
        if least >= rhs || row.iter().all(|&v| v == 0.0) {
            continue;
        }
        a[len * m..(len + 1) * m].copy_from_slice(row);
        c[len] = rhs;
        tol[len] = row_tol;
        len += 1;
    }
    Some(len)
}

/// Where a control sits in an active set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Bound {
    Free,
    Lower,
    Upper,
}

/// Reads `pattern` as m base-3 digits (free, lower, upper). False when the number of bound
/// controls is not `fixed` (any number when `None`), or when a control with `lo == hi` sits at its
/// upper bound (the same point as its lower bound).
pub(super) fn decode(pattern: usize, fixed: Option<usize>, lo: &[f64], hi: &[f64], bounds: &mut [Bound]) -> bool {
    let mut rest = pattern;
    let mut count = 0;
    for j in 0..bounds.len() {
        bounds[j] = match rest % 3 {
            0 => Bound::Free,
            1 => Bound::Lower,
            _ => Bound::Upper,
        };
        rest /= 3;
        if bounds[j] != Bound::Free {
            count += 1;
        }
        if bounds[j] == Bound::Upper && lo[j] == hi[j] {
            return false;
        }
    }
    fixed.is_none_or(|f| f == count)
}

/// The magnitude of control j used to scale columns: its largest bound, or 1 for a box at zero.
pub(super) fn column_scale(lo: f64, hi: f64) -> f64 {
    let s = lo.abs().max(hi.abs());
    if s > 0.0 {
        s
    } else {
        1.0
    }
}

/// Advances `idx` (strictly increasing indices below `total`) to the next combination; false after
/// the last one (at once for the empty combination).
pub(super) fn next_combination(idx: &mut [usize], total: usize) -> bool {
    let s = idx.len();
    let mut i = s;
    while i > 0 {
        i -= 1;
        if idx[i] < total - s + i {
            idx[i] += 1;
            for j in i + 1..s {
                idx[j] = idx[j - 1] + 1;
            }
            return true;
        }
    }
    false
}

pub(super) fn squared_distance(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| (a - b) * (a - b)).sum()
}
