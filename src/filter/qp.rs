//! The quadratic program at the heart of the CBF safety filter (MATH.md, "The filter"):
//!
//! ```text
//! minimise    |u - u_nom|^2          over u in R^m
//! subject to  a_k · u >= b_k         for k = 0..K
//!             lo <= u <= hi          (a finite box, lo <= hi)
//! ```
//!
//! When no box point satisfies every constraint, the answer is the box point that minimises the
//! largest violation `t = max_k (b_k - a_k · u)` (a linear program in `(u, t)`) and, among those, the
//! one closest to `u_nom` (the same QP with the constraints `a_k · u >= b_k - t*`).
//!
//! This module owns the numerics of that one problem: input validation, an exact solver without heap
//! allocation for `m <= 3` controls and `K <= 8` constraints (a closed form for `m = 1`; for
//! `m = 2, 3` a few primal active-set steps, backed by an enumeration of every active set with a KKT
//! check, and an enumeration of the LP's vertices), the general path through clarabel, and the
//! scale-aware tolerance that decides what "satisfied" means. Clarabel's interior-point answers are
//! made exact where they can be: the QP's by projecting onto the active set clarabel found, the LP's
//! t* by a dual certificate, whose face then gives stage 2. It must not know what a CBF, a grid, a
//! mode or JSON is: callers hand it plain slices. It never panics on user input, never returns NaN
//! and never returns `u_nom` silently when that is not the answer.
//!
//! Tolerance: constraint `k` counts as satisfied at `u` when `b_k - a_k · u <= tolerance(p, k)`, with
//! `tolerance = REL_TOL * (|b_k| + sum_j |a_kj| max(|lo_j|, |hi_j|))`, so rows of very different
//! scales (the ACC example has `a ~ 6e-4`, `b ~ 10`, `|u| <= 4856`) are judged alike. Every returned
//! `u` lies in the box exactly.

// Index loops over the tiny dense systems read like the mathematics they implement.
#![allow(clippy::needless_range_loop)]

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

/// Relative tolerance within which a constraint counts as satisfied (see [`tolerance`]).
pub const REL_TOL: f64 = 1e-9;
/// The fast path handles at most this many controls.
pub const FAST_MAX_CONTROLS: usize = 3;
/// The fast path handles at most this many constraints; larger problems go through clarabel.
pub const FAST_MAX_CONSTRAINTS: usize = 8;
/// Inputs larger than this in magnitude are rejected, so that no product or sum can overflow.
pub const MAX_MAGNITUDE: f64 = 1e100;

/// How far a candidate may leave the box (relative to the size of the problem's numbers) before
/// it is clamped back and its rows checked again: round-off in a row of large values solved for a
/// control with a small coefficient lands outside by more than a few ulps.
const BOX_REL: f64 = 1e-9;
/// A row whose part orthogonal to the others is below this fraction of its norm is a combination
/// of them.
const DEPENDENT_REL: f64 = 1e-8;
/// A multiplier above `-MULTIPLIER_REL * scale` counts as non-negative in the KKT check.
const MULTIPLIER_REL: f64 = 1e-12;
/// Smallest admissible pivot of a row-equilibrated square solve.
const PIVOT_MIN: f64 = 1e-12;
/// A dual certificate's t* is tried when it lies this far (relative to the rows' scale) below
/// clarabel's own.
const CERTIFICATE_BAND: f64 = 1e-3;
/// Slack thresholds (in clarabel's units; for a bound, as a fraction of its box width) that widen
/// the guess of the active set beyond the ratio test, tried in turn.
const ACTIVE_SLACKS: [f64; 4] = [0.0, 1e-6, 1e-4, 1e-3];
/// Clarabel's tolerances on its second, tight try.
const TIGHT_TOL: f64 = 1e-13;
/// Clarabel's unpolished QP answer is accepted within this multiple of the tolerance.
const LOOSE_FACTOR: f64 = 1e3;
/// Steps of the fast path's warm start before it falls back to enumeration.
const WARM_STEPS: usize = 8;
/// Stage 2's tolerance as a fraction of the usual one (see [`Shift`]).
const STAGE_TWO_FACTOR: f64 = 1e-3;
/// The precision of t*, relative to the largest row's scale: a few dozen ulps of round-off.
const T_STAR_REL: f64 = 1e-14;
/// The LP's dual is enumerated over at most this many rows.
const MAX_CERTIFIED_ROWS: usize = 12;
/// A dual weight above `-DUAL_FLOOR` counts as non-negative (round-off of a zero weight).
const DUAL_FLOOR: f64 = 1e-12;

/// One filter QP, borrowed from the caller. `m = u_nom.len()` controls, `K = b.len()` constraints.
#[derive(Debug, Clone, Copy)]
pub struct BoxQp<'a> {
    /// The nominal control (m entries).
    pub u_nom: &'a [f64],
    /// Lower bounds of the box (m entries).
    pub lo: &'a [f64],
    /// Upper bounds of the box (m entries).
    pub hi: &'a [f64],
    /// K rows of m coefficients, row-major: constraint k reads `a[k*m..(k+1)*m] · u >= b[k]`.
    pub a: &'a [f64],
    /// Right-hand sides (K entries).
    pub b: &'a [f64],
}

/// What the filter did to the nominal control.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// `u_nom` was admissible and is returned bit for bit.
    Unchanged,
    /// `u` is the minimiser of the QP; it satisfies every constraint within tolerance.
    Modified,
    /// No box point satisfies every constraint; `u` minimises the largest violation.
    Infeasible,
}

/// Which path produced the answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpMethod {
    /// One control: intersection of intervals.
    ClosedForm,
    /// Two or three controls: enumeration of active sets with a KKT check.
    ActiveSet,
    /// The general path through the clarabel interior-point solver.
    Clarabel,
}

/// The outcome of one solve; the control itself is written into the caller's slice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpSolution {
    pub status: QpStatus,
    /// `violation(p, u)` of the returned `u`: within tolerance of zero unless `Infeasible`, where it
    /// is the smallest achievable largest violation `t*` (positive).
    pub max_violation: f64,
    pub method: QpMethod,
}

/// Invalid input to the filter QP. A numerical outcome (infeasibility) is a status, not an error.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QpError {
    #[error("the filter QP has no controls: u_nom is empty, but at least one control is needed")]
    NoControls,
    #[error(
        "{what} has {found} entries, but {expected} are needed \
         (m controls come from u_nom, K constraints from b, and a holds K rows of m)"
    )]
    Dimension { what: &'static str, expected: usize, found: usize },
    #[error("{what}[{index}] is not a finite number; every input of the filter QP must be finite")]
    NonFinite { what: &'static str, index: usize },
    #[error(
        "{what}[{index}] exceeds {MAX_MAGNITUDE:e} in magnitude; rescale the problem so that \
         products of coefficients and controls stay representable"
    )]
    TooLarge { what: &'static str, index: usize },
    #[error("the box of control {index} is inverted: lo[{index}] > hi[{index}]")]
    InvertedBox { index: usize },
    #[error("clarabel could not solve the filter QP (status {status})")]
    Solver { status: String },
}

/// Solves the filter QP, writing the answer into `u` (m entries). Problems with at most
/// [`FAST_MAX_CONTROLS`] controls and [`FAST_MAX_CONSTRAINTS`] constraints are solved exactly without
/// heap allocation; larger ones, and the rare case where the fast path meets numerical trouble, go
/// through [`solve_clarabel`]. On error `u` is left untouched.
pub fn solve(p: &BoxQp, u: &mut [f64]) -> Result<QpSolution, QpError> {
    let (m, k) = validate(p, u)?;
    let fast = m <= FAST_MAX_CONTROLS && k <= FAST_MAX_CONSTRAINTS;
    let method = match (fast, m) {
        (false, _) => QpMethod::Clarabel,
        (true, 1) => QpMethod::ClosedForm,
        (true, _) => QpMethod::ActiveSet,
    };
    if is_unchanged(p, m, k) {
        return Ok(unchanged(p, u, method));
    }
    if fast {
        if let Some(solution) = solve_fast(p, m, k, method, u) {
            return Ok(solution);
        }
    }
    clarabel_path(p, m, k, u)
}

/// Solves the filter QP through clarabel whatever its size (the general path, and the reference the
/// fast path is tested against). The interior-point answer is polished by an exact projection onto
/// the constraints it found active, when that projection passes the KKT check.
pub fn solve_clarabel(p: &BoxQp, u: &mut [f64]) -> Result<QpSolution, QpError> {
    let (m, k) = validate(p, u)?;
    if is_unchanged(p, m, k) {
        return Ok(unchanged(p, u, QpMethod::Clarabel));
    }
    clarabel_path(p, m, k, u)
}

/// The largest constraint violation `max_k (b_k - a_k · u)^+` (zero when every constraint holds).
/// Meant for a valid problem and `u` of length m; extra entries on either side are ignored.
pub fn violation(p: &BoxQp, u: &[f64]) -> f64 {
    let m = u.len();
    p.b.iter().enumerate().map(|(k, &b)| b - dot(row_of(p.a, m, k), u)).fold(0.0, f64::max)
}

/// The scale-aware tolerance of constraint `k`:
/// `REL_TOL * (|b_k| + sum_j |a_kj| max(|lo_j|, |hi_j|))`. Zero for an index out of range.
pub fn tolerance(p: &BoxQp, k: usize) -> f64 {
    match p.b.get(k) {
        Some(&b) => row_tolerance(row_of(p.a, p.u_nom.len(), k), b, p.lo, p.hi),
        None => 0.0,
    }
}

// ---------------------------------------------------------------------------------------------
// Validation and shared helpers.

fn validate(p: &BoxQp, u: &[f64]) -> Result<(usize, usize), QpError> {
    let m = p.u_nom.len();
    let k = p.b.len();
    if m == 0 {
        return Err(QpError::NoControls);
    }
    let lengths =
        [("lo", m, p.lo.len()), ("hi", m, p.hi.len()), ("u", m, u.len()), ("a", k.saturating_mul(m), p.a.len())];
    for (what, expected, found) in lengths {
        if expected != found {
            return Err(QpError::Dimension { what, expected, found });
        }
    }
    let inputs = [("u_nom", p.u_nom), ("lo", p.lo), ("hi", p.hi), ("a", p.a), ("b", p.b)];
    for (what, values) in inputs {
        for (index, &v) in values.iter().enumerate() {
            if !v.is_finite() {
                return Err(QpError::NonFinite { what, index });
            }
            if v.abs() > MAX_MAGNITUDE {
                return Err(QpError::TooLarge { what, index });
            }
        }
    }
    if let Some(index) = (0..m).find(|&j| p.lo[j] > p.hi[j]) {
        return Err(QpError::InvertedBox { index });
    }
    Ok((m, k))
}

/// Row k of a row-major matrix with m columns; empty when out of range.
fn row_of(a: &[f64], m: usize, k: usize) -> &[f64] {
    k.checked_mul(m).and_then(|start| a.get(start..start.checked_add(m)?)).unwrap_or(&[])
}

fn dot(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| a * b).sum()
}

/// Euclidean norm without underflow or overflow of the squares.
fn norm2(x: &[f64]) -> f64 {
    let s = x.iter().fold(0.0, |acc: f64, v| acc.max(v.abs()));
    if s == 0.0 {
        return 0.0;
    }
    s * x.iter().map(|v| (v / s) * (v / s)).sum::<f64>().sqrt()
}

/// Clamps without the panic of `f64::clamp` (callers guarantee `lo <= hi`).
fn clamp(x: f64, lo: f64, hi: f64) -> f64 {
    x.max(lo).min(hi)
}

fn row_tolerance(a: &[f64], b: f64, lo: &[f64], hi: &[f64]) -> f64 {
    let reach: f64 = a.iter().zip(lo.iter().zip(hi)).map(|(a, (l, h))| a.abs() * l.abs().max(h.abs())).sum();
    REL_TOL * (b.abs() + reach)
}

/// The size of the problem's controls: the largest bound or nominal entry in magnitude.
fn control_scale(p: &BoxQp) -> f64 {
    p.lo.iter().chain(p.hi).chain(p.u_nom).fold(0.0, |acc: f64, v| acc.max(v.abs()))
}

/// True when `u_nom` lies in the box exactly and satisfies every constraint within tolerance.
fn is_unchanged(p: &BoxQp, m: usize, k: usize) -> bool {
    let in_box = (0..m).all(|j| p.lo[j] <= p.u_nom[j] && p.u_nom[j] <= p.hi[j]);
    in_box && satisfies_all(p, m, k, p.u_nom)
}

fn satisfies_all(p: &BoxQp, m: usize, k: usize, u: &[f64]) -> bool {
    (0..k).all(|i| {
        let a = row_of(p.a, m, i);
        p.b[i] - dot(a, u) <= row_tolerance(a, p.b[i], p.lo, p.hi)
    })
}

/// The largest signed violation `max_k (b_k - a_k · u)` (negative when every row has slack).
fn largest_violation(p: &BoxQp, m: usize, k: usize, u: &[f64]) -> f64 {
    (0..k).map(|i| p.b[i] - dot(row_of(p.a, m, i), u)).fold(f64::NEG_INFINITY, f64::max)
}

fn unchanged(p: &BoxQp, u: &mut [f64], method: QpMethod) -> QpSolution {
    u.copy_from_slice(p.u_nom);
    QpSolution { status: QpStatus::Unchanged, max_violation: violation(p, p.u_nom), method }
}

/// Clamps `x` into the box, writes it to `u` and classifies it.
fn finish(p: &BoxQp, m: usize, k: usize, x: &[f64], u: &mut [f64], method: QpMethod) -> QpSolution {
    for j in 0..m {
        u[j] = clamp(x[j], p.lo[j], p.hi[j]);
    }
    let status = if satisfies_all(p, m, k, u) { QpStatus::Modified } else { QpStatus::Infeasible };
    QpSolution { status, max_violation: violation(p, u), method }
}

// ---------------------------------------------------------------------------------------------
// Constraints `a_k · u >= c_k` (within `tol_k`) in caller-provided buffers: the fast path keeps
// them on the stack, the clarabel path on the heap.

#[derive(Clone, Copy)]
struct Constraints<'a> {
    m: usize,
    a: &'a [f64],
    c: &'a [f64],
    tol: &'a [f64],
}

impl Constraints<'_> {
    fn len(&self) -> usize {
        self.c.len()
    }

    fn row(&self, i: usize) -> &[f64] {
        &self.a[i * self.m..(i + 1) * self.m]
    }

    fn slack(&self, i: usize, x: &[f64]) -> f64 {
        dot(self.row(i), x) - self.c[i]
    }

    /// `x` lies within `slop` of the box (see [`Constraints::box_slop`]) and, once clamped into it
    /// (in place), every row holds within half its tolerance (false on NaN).
    fn admissible(&self, lo: &[f64], hi: &[f64], slop: &[f64], x: &mut [f64]) -> bool {
        if !clamp_near_box(lo, hi, slop, x) {
            return false;
        }
        (0..self.len()).all(|i| self.slack(i, x) >= -0.5 * self.tol[i])
    }

    /// How far each control of a candidate may overshoot the box before it is clamped back:
    /// `box_tol` for round-off, or more where every row that involves the control fixes it no
    /// better than that, `0.5 tol_k / |a_kj|` (a row of large values solved for a control with a
    /// tiny coefficient places it only that well, and a clamp by that much is within tolerance).
    fn box_slop(&self, box_tol: f64, slop: &mut [f64]) {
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
fn clamp_near_box(lo: &[f64], hi: &[f64], slop: &[f64], x: &mut [f64]) -> bool {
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
struct Shift {
    t: f64,
    factor: f64,
    absolute: f64,
}

impl Shift {
    const NONE: Shift = Shift { t: 0.0, factor: 1.0, absolute: 0.0 };

    /// Stage 2 at `t`, for rows whose values reach `row_scale` (see [`row_scale`]).
    fn stage_two(t: f64, row_scale: f64) -> Shift {
        Shift { t, factor: STAGE_TWO_FACTOR, absolute: T_STAR_REL * row_scale.max(t.abs()) }
    }

    fn is_stage_two(&self) -> bool {
        self.factor != 1.0
    }

    /// The tolerance of a row whose usual tolerance is `row_tol`.
    fn tol(&self, row_tol: f64) -> f64 {
        self.factor * row_tol + self.absolute
    }
}

/// Writes the QP's rows for right-hand sides `b_k - shift.t` into `a`, `c`, `tol` and returns how
/// many there are. Rows that every box point satisfies are left out.
/// `None` when some row holds nowhere in the box, so that the QP is infeasible.
#[allow(clippy::too_many_arguments)]
fn qp_constraints(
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
enum Bound {
    Free,
    Lower,
    Upper,
}

/// Reads `pattern` as m base-3 digits (free, lower, upper). False when the number of bound
/// controls is not `fixed` (any number when `None`), or when a control with `lo == hi` sits at its
/// upper bound (the same point as its lower bound).
fn decode(pattern: usize, fixed: Option<usize>, lo: &[f64], hi: &[f64], bounds: &mut [Bound]) -> bool {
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
fn column_scale(lo: f64, hi: f64) -> f64 {
    let s = lo.abs().max(hi.abs());
    if s > 0.0 {
        s
    } else {
        1.0
    }
}

/// Scratch space of one active-set solve with up to `s` tight rows over m controls.
struct Work<'a> {
    free: &'a mut [usize],  // m
    r: &'a mut [f64],       // s * m: the tight rows restricted to the free controls
    c: &'a mut [f64],       // s: their residuals at the starting point
    norms: &'a mut [f64],   // s
    tri: &'a mut [f64],     // s * s
    q: &'a mut [f64],       // s * m: orthonormal rows
    square: &'a mut [f64],  // m * m
    keep: &'a mut [bool],   // s
    delta: &'a mut [f64],   // m
    lam_raw: &'a mut [f64], // s: multipliers of the raw rows
}

/// The heap-backed scratch of the clarabel path's polish.
struct HeapWork {
    free: Vec<usize>,
    r: Vec<f64>,
    c: Vec<f64>,
    norms: Vec<f64>,
    tri: Vec<f64>,
    q: Vec<f64>,
    square: Vec<f64>,
    keep: Vec<bool>,
    delta: Vec<f64>,
    lam_raw: Vec<f64>,
}

impl HeapWork {
    fn new(m: usize, s: usize) -> Self {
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

    fn work(&mut self) -> Work<'_> {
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
fn solve_active(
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
fn min_norm_correction(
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
fn gauss(n: usize, mat: &mut [f64], rhs: &mut [f64], x: &mut [f64]) -> bool {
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

/// Advances `idx` (strictly increasing indices below `total`) to the next combination; false after
/// the last one (at once for the empty combination).
fn next_combination(idx: &mut [usize], total: usize) -> bool {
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

fn squared_distance(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| (a - b) * (a - b)).sum()
}

// ---------------------------------------------------------------------------------------------
// The fast path: m <= 3, K <= 8, everything on the stack.

const MAX_M: usize = FAST_MAX_CONTROLS;
const MAX_K: usize = FAST_MAX_CONSTRAINTS;
const MAX_DIM: usize = MAX_M + 1;

/// Solves a problem that is not unchanged; `None` means numerical trouble (clarabel takes over).
fn solve_fast(p: &BoxQp, m: usize, k: usize, method: QpMethod, u: &mut [f64]) -> Option<QpSolution> {
    let scale = control_scale(p);
    let feasible = if m == 1 { closed_form(p, k, Shift::NONE) } else { active_set(p, m, k, Shift::NONE, scale) };
    if let Some(x) = feasible {
        let solution = finish(p, m, k, &x[..m], u, method);
        return (solution.status == QpStatus::Modified).then_some(solution);
    }
    let (x_lp, t) = min_max_violation(p, m, k, scale)?;
    let closest = if m == 1 {
        closed_form(p, k, Shift::stage_two(t, row_scale(p, k)))
    } else {
        active_set(p, m, k, Shift::stage_two(t, row_scale(p, k)), scale)
    };
    let x = closest.unwrap_or(x_lp);
    let solution = finish(p, m, k, &x[..m], u, method);
    // A problem that turns out feasible within tolerance is left to clarabel, which finds its
    // minimiser instead of a merely admissible point.
    (solution.status == QpStatus::Infeasible).then_some(solution)
}

/// One control: intersect the intervals `a_k u >= b_k - shift` with the box and clamp `u_nom` into
/// the result. `None` when the intersection is empty beyond tolerance.
fn closed_form(p: &BoxQp, k: usize, shift: Shift) -> Option<[f64; MAX_M]> {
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

/// Two or three controls. The minimiser is the projection of `u_nom` onto the affine set of some
/// active set: controls fixed at bounds plus at most as many independent tight rows as there are
/// free controls. Enumerate those sets (fewest bound controls and rows first); the first admissible
/// projection whose multipliers are all non-negative is the KKT point. Should round-off deny every
/// KKT check, the admissible candidate closest to `u_nom` is the minimiser all the same.
fn active_set(p: &BoxQp, m: usize, k: usize, shift: Shift, scale: f64) -> Option<[f64; MAX_M]> {
    let (mut a, mut c, mut tol) = ([0.0; MAX_K * MAX_M], [0.0; MAX_K], [0.0; MAX_K]);
    let len = qp_constraints(p, m, k, shift, &mut a, &mut c, &mut tol)?;
    let cons = Constraints { m, a: &a[..len * m], c: &c[..len], tol: &tol[..len] };
    let mut slop = [0.0; MAX_M];
    cons.box_slop(BOX_REL * scale, &mut slop[..m]);
    let floor = -MULTIPLIER_REL * scale;
    let mut free = [0usize; MAX_M];
    let (mut r, mut rc, mut norms, mut lam_raw) = ([0.0; MAX_M * MAX_M], [0.0; MAX_M], [0.0; MAX_M], [0.0; MAX_M]);
    let (mut tri, mut q, mut square, mut delta) =
        ([0.0; MAX_M * MAX_M], [0.0; MAX_M * MAX_M], [0.0; MAX_M * MAX_M], [0.0; MAX_M]);
    let mut keep = [false; MAX_M];
    let mut work = Work {
        free: &mut free,
        r: &mut r,
        c: &mut rc,
        norms: &mut norms,
        tri: &mut tri,
        q: &mut q,
        square: &mut square,
        keep: &mut keep,
        delta: &mut delta,
        lam_raw: &mut lam_raw,
    };
    let mut bounds = [Bound::Free; MAX_M];
    let mut idx = [0usize; MAX_M];
    let kkt = |lam: &[f64], mu: &[f64]| {
        lam.iter().all(|&l| l >= floor) && (0..m).all(|j| p.lo[j] == p.hi[j] || mu[j] >= floor)
    };
    // Warm start: a few primal active-set steps from u_nom (add the most violated bound or row,
    // release the most negative multiplier) find the usual answer in two or three solves.
    let mut tight = 0;
    for _ in 0..WARM_STEPS {
        let (mut x, mut lam, mut mu) = ([0.0; MAX_M], [0.0; MAX_M], [0.0; MAX_M]);
        let solved = solve_active(
            &cons,
            p.lo,
            p.hi,
            &bounds[..m],
            &idx[..tight],
            p.u_nom,
            false,
            &mut work,
            &mut x[..m],
            &mut lam[..tight],
            &mut mu[..m],
        );
        if !solved {
            break;
        }
        let mut clamped = x;
        if kkt(&lam[..tight], &mu[..m]) && cons.admissible(p.lo, p.hi, &slop[..m], &mut clamped[..m]) {
            return Some(clamped);
        }
        let row_worst = (0..tight).min_by(|&a, &b| lam[a].total_cmp(&lam[b])).filter(|&i| lam[i] < floor);
        let bound_worst = (0..m)
            .filter(|&j| bounds[j] != Bound::Free && p.lo[j] < p.hi[j])
            .min_by(|&a, &b| mu[a].total_cmp(&mu[b]))
            .filter(|&j| mu[j] < floor);
        match (row_worst, bound_worst) {
            (Some(i), Some(j)) if lam[i] <= mu[j] => {
                idx.copy_within(i + 1..tight, i);
                tight -= 1;
                continue;
            }
            (Some(i), None) => {
                idx.copy_within(i + 1..tight, i);
                tight -= 1;
                continue;
            }
            (_, Some(j)) => {
                bounds[j] = Bound::Free;
                continue;
            }
            (None, None) => {}
        }
        // The most violated bound (by distance) or row (by distance to its hyperplane).
        let mut worst: Option<(f64, usize, bool)> = None;
        for j in (0..m).filter(|&j| bounds[j] == Bound::Free) {
            let excess = (p.lo[j] - x[j]).max(x[j] - p.hi[j]);
            if excess > slop[j] && worst.is_none_or(|(w, _, _)| excess > w) {
                worst = Some((excess, j, true));
            }
        }
        for i in (0..len).filter(|i| !idx[..tight].contains(i)) {
            let slack = cons.slack(i, &x[..m]);
            let excess = -slack / norm2(cons.row(i));
            if slack < -0.5 * cons.tol[i] && worst.is_none_or(|(w, _, _)| excess > w) {
                worst = Some((excess, i, false));
            }
        }
        let free = bounds[..m].iter().filter(|&&b| b == Bound::Free).count();
        match worst {
            Some((_, j, true)) => bounds[j] = if x[j] < p.lo[j] { Bound::Lower } else { Bound::Upper },
            Some((_, i, false)) if tight < free => {
                idx[tight] = i;
                tight += 1;
            }
            _ => break,
        }
    }
    bounds = [Bound::Free; MAX_M];
    let mut best: Option<(f64, [f64; MAX_M])> = None;
    let patterns = 3usize.pow(m as u32);
    for fixed in 0..=m {
        for pattern in 0..patterns {
            if !decode(pattern, Some(fixed), p.lo, p.hi, &mut bounds[..m]) {
                continue;
            }
            for s in 0..=(m - fixed).min(len) {
                for (i, slot) in idx[..s].iter_mut().enumerate() {
                    *slot = i;
                }
                loop {
                    let (mut x, mut lam, mut mu) = ([0.0; MAX_M], [0.0; MAX_M], [0.0; MAX_M]);
                    let solved = solve_active(
                        &cons,
                        p.lo,
                        p.hi,
                        &bounds[..m],
                        &idx[..s],
                        p.u_nom,
                        false,
                        &mut work,
                        &mut x[..m],
                        &mut lam[..s],
                        &mut mu[..m],
                    );
                    if solved && cons.admissible(p.lo, p.hi, &slop[..m], &mut x[..m]) {
                        let d = squared_distance(&x[..m], p.u_nom);
                        if best.is_none_or(|(best_d, _)| d < best_d) {
                            if kkt(&lam[..s], &mu[..m]) {
                                return Some(x);
                            }
                            best = Some((d, x));
                        }
                    }
                    if !next_combination(&mut idx[..s], len) {
                        break;
                    }
                }
            }
        }
    }
    best.map(|(_, x)| x)
}

/// The LP `min t  s.t.  a_k · u + t >= b_k, lo <= u <= hi` by enumeration of its vertices (its
/// feasible set contains no line, so a vertex is optimal): each vertex fixes some controls at
/// bounds and makes one more row tight than there are free controls. Returns `u` and `t*`.
fn min_max_violation(p: &BoxQp, m: usize, k: usize, scale: f64) -> Option<([f64; MAX_M], f64)> {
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

// ---------------------------------------------------------------------------------------------
// The general path through clarabel.

fn clarabel_path(p: &BoxQp, m: usize, k: usize, u: &mut [f64]) -> Result<QpSolution, QpError> {
    let scale = control_scale(p);
    // Clarabel's answer is taken when it meets the tolerance (polished, it does), or a looser one
    // when the polish failed. A reduced-accuracy answer that violates more, a failed solve and
    // infeasibility all go through the min-max-violation LP, whose second stage is the QP's own
    // answer when t* turns out to be zero.
    let qp_error = match clarabel_qp(p, m, k, Shift::NONE, scale) {
        Ok(Some(mut x)) => {
            for j in 0..m {
                x[j] = clamp(x[j], p.lo[j], p.hi[j]);
            }
            let loose = (0..k).all(|i| p.b[i] - dot(row_of(p.a, m, i), &x) <= LOOSE_FACTOR * tolerance(p, i));
            if loose {
                let mut solution = finish(p, m, k, &x, u, QpMethod::Clarabel);
                solution.status = QpStatus::Modified;
                return Ok(solution);
            }
            None
        }
        Ok(None) => None,
        Err(e) => Some(e),
    };
    let (mut x_lp, certified) = match clarabel_lp(p, m, k) {
        Ok(found) => found,
        Err(e) => return Err(qp_error.unwrap_or(e)),
    };
    x_lp.truncate(m);
    for j in 0..m {
        x_lp[j] = clamp(x_lp[j], p.lo[j], p.hi[j]);
    }
    // The largest violation at the LP's answer bounds t* from above. The best dual certificate
    // (over all rows, or those active there) bounds it from below and equals it when those rows
    // include the optimal dual's; stage 2 is then feasible, which is what tells. Try it first.
    let t_upper = largest_violation(p, m, k, &x_lp).max(0.0);
    let band = CERTIFICATE_BAND * row_scale(p, k);
    let (t_exact, face) = match certified {
        Some((t, face)) if t > 0.0 && t <= t_upper + band * REL_TOL && t >= t_upper - band => (Some(t), Some(face)),
        _ => (None, None),
    };
    // Every minimiser lies on the certificate's face: when the projection of u_nom onto it is
    // admissible, it is the answer, exactly.
    if let (Some(t), Some(face)) = (t_exact, &face) {
        if let Some(x) = project_onto_face(p, m, k, t, face, scale) {
            return Ok(finish(p, m, k, &x, u, QpMethod::Clarabel));
        }
    }
    let largest_tol = (0..k).map(|i| tolerance(p, i)).fold(0.0, f64::max);
    for t in t_exact.into_iter().chain([t_upper]) {
        let extra = REL_TOL * t;
        // Stage 2 only improves closeness to u_nom; any failure leaves the LP's answer.
        if let Ok(Some(mut x)) = clarabel_qp(p, m, k, Shift::stage_two(t, row_scale(p, k)), scale) {
            for j in 0..m {
                x[j] = clamp(x[j], p.lo[j], p.hi[j]);
            }
            if largest_violation(p, m, k, &x) <= t + extra + largest_tol {
                return Ok(finish(p, m, k, &x, u, QpMethod::Clarabel));
            }
        }
    }
    Ok(finish(p, m, k, &x_lp, u, QpMethod::Clarabel))
}

/// The projection of `u_nom` onto the affine hull of a certificate's face at t* (its rows tight,
/// its bound controls fixed), when it satisfies every row within stage 2's tolerance and lies in
/// the box: the face contains every minimiser of the largest violation, so that point is the
/// closest of them to `u_nom`.
fn project_onto_face(p: &BoxQp, m: usize, k: usize, t: f64, face: &Face, scale: f64) -> Option<Vec<f64>> {
    let shift = Shift::stage_two(t, row_scale(p, k));
    let c: Vec<f64> = p.b.iter().map(|b| b - t).collect();
    let tol: Vec<f64> = (0..k).map(|i| shift.tol(tolerance(p, i))).collect();
    let cons = Constraints { m, a: p.a, c: &c, tol: &tol };
    let mut slop = vec![0.0; m];
    cons.box_slop(BOX_REL * scale, &mut slop);
    // The face's tight rows may outnumber its free controls (a vertex where more rows meet than
    // needed); the projection is the same for every independent choice of them, but not its
    // round-off, so try each and keep the first that is admissible.
    // A tight row that involves no free control holds by the bounds alone.
    let involving: Vec<usize> = face
        .rows
        .iter()
        .copied()
        .filter(|&r| (0..m).any(|j| face.bounds[j] == Bound::Free && row_of(p.a, m, r)[j] != 0.0))
        .collect();
    let free = face.bounds.iter().filter(|&&b| b == Bound::Free).count();
    let size = involving.len().min(free);
    let mut heap = HeapWork::new(m, size);
    let (mut x, mut lam, mut mu) = (vec![0.0; m], vec![0.0; size], vec![0.0; m]);
    let mut pick: Vec<usize> = (0..size).collect();
    let mut rows = Vec::with_capacity(size);
    loop {
        rows.clear();
        rows.extend(pick.iter().map(|&i| involving[i]));
        let mut work = heap.work();
        let solved =
            solve_active(&cons, p.lo, p.hi, &face.bounds, &rows, p.u_nom, false, &mut work, &mut x, &mut lam, &mut mu);
        if solved && cons.admissible(p.lo, p.hi, &slop, &mut x) {
            return Some(x);
        }
        if !next_combination(&mut pick, involving.len()) {
            return None;
        }
    }
}

/// The largest `|b_k| + sum_j |a_kj| max(|lo_j|, |hi_j|)`: the size of the rows' values.
fn row_scale(p: &BoxQp, k: usize) -> f64 {
    (0..k).map(|i| tolerance(p, i) / REL_TOL).fold(0.0, f64::max)
}

/// Clarabel's settings: its defaults, or with `tight` tolerances near round-off for a second try
/// when the first answer could not be made exact.
fn clarabel_settings(tight: bool) -> Result<clarabel::solver::DefaultSettings<f64>, QpError> {
    let mut builder = DefaultSettingsBuilder::default();
    builder.verbose(false);
    if tight {
        builder.tol_gap_abs(TIGHT_TOL).tol_gap_rel(TIGHT_TOL).tol_feas(TIGHT_TOL).tol_ktratio(TIGHT_TOL).max_iter(400);
    }
    builder.build().map_err(|e| QpError::Solver { status: e.to_string() })
}

/// Dense row-major `nrows x ncols` to clarabel's CSC form, dropping zeros.
fn csc_from_dense(nrows: usize, ncols: usize, dense: &[f64]) -> CscMatrix<f64> {
    let mut colptr = Vec::with_capacity(ncols + 1);
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    colptr.push(0);
    for j in 0..ncols {
        for i in 0..nrows {
            let v = dense[i * ncols + j];
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(nrows, ncols, colptr, rowval, nzval)
}

/// Clarabel's answer: the point, and the duals `z` and slacks `s` of the inequality rows in the
/// order given: `general` rows, then a lower and an upper row per control with `lo < hi` (see
/// [`ConicRows::bounds`]), whose box widths in clarabel's units are `widths`.
struct ConicSolution {
    x: Vec<f64>,
    z: Vec<f64>,
    s: Vec<f64>,
    general: usize,
    widths: Vec<f64>,
    lo_equals_hi: Vec<bool>,
}

impl ConicSolution {
    /// A guess of the active rows and bounds. A row counts as active by the interior-point ratio
    /// test `z_i >= s_i` (at convergence `z_i s_i` is tiny, so an active row has a small slack and
    /// a large dual, an inactive one the reverse), or by a slack at most `slack` in clarabel's
    /// units (for a bound: that fraction of its box width). A control with both bounds flagged
    /// keeps the nearer one; a control with `lo == hi` is an equality, listed at its lower bound.
    fn guess(&self, slack: f64) -> (Vec<bool>, Vec<Option<Bound>>) {
        let flagged = |i: usize, limit: f64| self.z[i] >= self.s[i] || self.s[i] <= limit;
        let rows = (0..self.general).map(|i| flagged(i, slack)).collect();
        let mut next = self.general;
        let mut widths = self.widths.iter();
        let bounds = self
            .lo_equals_hi
            .iter()
            .map(|&fixed| {
                if fixed {
                    return Some(Bound::Lower);
                }
                let width = widths.next().copied().unwrap_or(1.0);
                let (l, u) = (next, next + 1);
                next += 2;
                match (flagged(l, slack * width), flagged(u, slack * width)) {
                    (true, true) if self.s[u] < self.s[l] => Some(Bound::Upper),
                    (true, _) => Some(Bound::Lower),
                    (false, true) => Some(Bound::Upper),
                    (false, false) => None,
                }
            })
            .collect();
        (rows, bounds)
    }
}

/// Conic constraints `A x + s = b`: equality rows first (zero cone), then inequality rows.
#[derive(Clone)]
struct ConicRows {
    ncols: usize,
    eq: Vec<f64>,
    eq_b: Vec<f64>,
    ineq: Vec<f64>,
    ineq_b: Vec<f64>,
    /// Inequality rows added before the bounds.
    general: usize,
    widths: Vec<f64>,
    lo_equals_hi: Vec<bool>,
}

impl ConicRows {
    fn new(ncols: usize) -> Self {
        ConicRows {
            ncols,
            eq: Vec::new(),
            eq_b: Vec::new(),
            ineq: Vec::new(),
            ineq_b: Vec::new(),
            general: 0,
            widths: Vec::new(),
            lo_equals_hi: Vec::new(),
        }
    }

    /// `coef · x >= c`, i.e. `-coef · x + s = -c` with `s >= 0`.
    fn at_least(&mut self, coef: &[f64], c: f64) {
        self.ineq.extend(coef.iter().map(|v| -v));
        self.ineq_b.push(-c);
    }

    /// The box `lo_j / unit_j <= x_j <= hi_j / unit_j` of the first m variables; a degenerate
    /// interval becomes an equality.
    fn bounds(&mut self, lo: &[f64], hi: &[f64], unit: &[f64]) {
        self.general = self.ineq_b.len();
        for j in 0..lo.len() {
            self.lo_equals_hi.push(lo[j] == hi[j]);
            let e: Vec<f64> = (0..self.ncols).map(|i| if i == j { 1.0 } else { 0.0 }).collect();
            if lo[j] == hi[j] {
                self.eq.extend_from_slice(&e);
                self.eq_b.push(lo[j] / unit[j]);
            } else {
                self.widths.push((hi[j] - lo[j]) / unit[j]);
                self.at_least(&e, lo[j] / unit[j]);
                let minus: Vec<f64> = e.iter().map(|v| -v).collect();
                self.at_least(&minus, -hi[j] / unit[j]);
            }
        }
    }

    /// Runs clarabel on `min 1/2 x'Px + q'x` under these rows; `Ok(None)` when primal infeasible.
    fn solve(self, pmat: &CscMatrix<f64>, q: &[f64], tight: bool) -> Result<Option<ConicSolution>, QpError> {
        let (n_eq, n_ineq) = (self.eq_b.len(), self.ineq_b.len());
        let mut dense = self.eq;
        dense.extend_from_slice(&self.ineq);
        let mut b = self.eq_b;
        b.extend_from_slice(&self.ineq_b);
        let a = csc_from_dense(n_eq + n_ineq, self.ncols, &dense);
        let mut cones = Vec::with_capacity(2);
        if n_eq > 0 {
            cones.push(SupportedConeT::ZeroConeT(n_eq));
        }
        if n_ineq > 0 {
            cones.push(SupportedConeT::NonnegativeConeT(n_ineq));
        }
        let mut solver = DefaultSolver::new(pmat, q, &a, &b, &cones, clarabel_settings(tight)?)
            .map_err(|e| QpError::Solver { status: e.to_string() })?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let sol = &solver.solution;
                Ok(Some(ConicSolution {
                    x: sol.x.clone(),
                    z: sol.z[n_eq..].to_vec(),
                    s: sol.s[n_eq..].to_vec(),
                    general: self.general,
                    widths: self.widths,
                    lo_equals_hi: self.lo_equals_hi,
                }))
            }
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => Ok(None),
            other => Err(QpError::Solver { status: format!("{other:?}") }),
        }
    }
}

/// The QP with right-hand sides `b_k - shift.t` through clarabel, then polished. In stage 2
/// clarabel sees the rows relaxed by half their usual tolerance, so that a set shrunk to a point
/// keeps an interior; the polish restores the tight one. Clarabel solves for `z = u / scale`: its absolute tolerances then mean
/// the same for a box of width 1e-2 as for one of width 1e4. `Ok(None)` when infeasible.
fn clarabel_qp(p: &BoxQp, m: usize, k: usize, shift: Shift, scale: f64) -> Result<Option<Vec<f64>>, QpError> {
    let (mut a, mut c, mut tol) = (vec![0.0; k * m], vec![0.0; k], vec![0.0; k]);
    let Some(len) = qp_constraints(p, m, k, shift, &mut a, &mut c, &mut tol) else {
        return Ok(None);
    };
    let cons = Constraints { m, a: &a[..len * m], c: &c[..len], tol: &tol[..len] };
    let mut first_error = None;
    for unit in units(scale) {
        let mut conic = ConicRows::new(m);
        for i in 0..len {
            let row = cons.row(i);
            let s = 1.0 / norm2(row);
            let relax = if shift.is_stage_two() { 0.5 * (cons.tol[i] - shift.absolute) / shift.factor } else { 0.0 };
            let scaled: Vec<f64> = row.iter().map(|v| v * s).collect();
            conic.at_least(&scaled, (cons.c[i] - relax) * s / unit);
        }
        conic.bounds(p.lo, p.hi, &vec![unit; m]);
        let q: Vec<f64> = p.u_nom.iter().map(|v| -v / unit).collect();
        let pmat = CscMatrix::identity(m);
        let mut sol = match conic.clone().solve(&pmat, &q, false) {
            Ok(Some(sol)) => sol,
            Ok(None) => return Ok(None),
            Err(e) => {
                first_error.get_or_insert(e);
                continue;
            }
        };
        sol.x.iter_mut().for_each(|v| *v *= unit);
        if let Some(x) = polish(&cons, p.lo, p.hi, p.u_nom, &sol, scale) {
            return Ok(Some(x));
        }
        // A control whose box is tiny next to the others' barely moves clarabel's objective, so
        // its default tolerances may leave it unresolved; a tight second solve usually settles it.
        if let Ok(Some(mut tight)) = conic.solve(&pmat, &q, true) {
            tight.x.iter_mut().for_each(|v| *v *= unit);
            return Ok(Some(polish(&cons, p.lo, p.hi, p.u_nom, &tight, scale).unwrap_or(tight.x)));
        }
        return Ok(Some(sol.x));
    }
    Err(first_error.unwrap_or(QpError::Solver { status: "no formulation was tried".to_string() }))
}

/// The units clarabel's variables are measured in, in the order tried: the problem's own scale
/// (so that its absolute tolerances mean the same at any scale), then none, for the problems
/// where that scaling squeezes one control's box below clarabel's resolution.
fn units(scale: f64) -> impl Iterator<Item = f64> {
    let own = if scale > 0.0 { scale } else { 1.0 };
    [own].into_iter().chain((own != 1.0).then_some(1.0))
}

/// The LP `min t  s.t.  a_k · u + t >= b_k, lo <= u <= hi` through clarabel: `(u, t)`, and the
/// largest t* among the dual certificates of a few guesses of its active set (each a lower bound).
/// Clarabel solves for `u / scale` and `t / row_scale`, numbers of order 1.
fn clarabel_lp(p: &BoxQp, m: usize, k: usize) -> Result<(Vec<f64>, Option<Certified>), QpError> {
    let n = m + 1;
    let row_unit = match row_scale(p, k) {
        s if s > 0.0 => s,
        _ => 1.0,
    };
    // An LP keeps its solution under any scaling of its variables: measure each control in its
    // own box's units and t in the rows', then try the raw form.
    let own: Vec<f64> = (0..m).map(|j| column_scale(p.lo[j], p.hi[j])).collect();
    let raw = vec![1.0; m];
    let mut first_error = None;
    for (unit, t_unit) in [(&own, row_unit), (&raw, 1.0)] {
        let mut conic = ConicRows::new(n);
        let mut coef = vec![0.0; n];
        for i in 0..k {
            for ((c, a), w) in coef.iter_mut().zip(row_of(p.a, m, i)).zip(unit.iter()) {
                *c = a * w;
            }
            coef[m] = t_unit;
            let s = 1.0 / norm2(&coef);
            let scaled: Vec<f64> = coef.iter().map(|v| v * s).collect();
            conic.at_least(&scaled, p.b[i] * s);
        }
        conic.bounds(p.lo, p.hi, unit);
        let mut q = vec![0.0; n];
        q[m] = 1.0;
        let pmat = CscMatrix::zeros((n, n));
        let unscale = |mut sol: ConicSolution| {
            sol.x[..m].iter_mut().zip(unit.iter()).for_each(|(v, w)| *v *= w);
            sol.x[m] *= t_unit;
            sol
        };
        let sol = match conic.clone().solve(&pmat, &q, false) {
            Ok(Some(sol)) => unscale(sol),
            Ok(None) => {
                first_error
                    .get_or_insert(QpError::Solver { status: "PrimalInfeasible (min-max-violation LP)".to_string() });
                continue;
            }
            Err(e) => {
                first_error.get_or_insert(e);
                continue;
            }
        };
        if let Some(certified) = certify(p, m, k, &sol) {
            return Ok((sol.x, Some(certified)));
        }
        // A control or row whose effect on t is tiny next to the largest row's scale may be left
        // unresolved by the default tolerances; a tight second solve usually settles it.
        if let Ok(Some(tight)) = conic.solve(&pmat, &q, true) {
            let tight = unscale(tight);
            let t = certify(p, m, k, &tight);
            return Ok((tight.x, t));
        }
        return Ok((sol.x, None));
    }
    Err(first_error.unwrap_or(QpError::Solver { status: "no formulation was tried".to_string() }))
}

/// The best lower bound on t* from the dual vertices over the rows clarabel found active (over all
/// rows when there are at most [`MAX_CERTIFIED_ROWS`]); it equals t* when the optimal dual's rows
/// are among them. A row whose reduced cost is tiny next to the largest row's scale can fail the
/// ratio test; the slack thresholds catch it.
fn certify(p: &BoxQp, m: usize, k: usize, sol: &ConicSolution) -> Option<Certified> {
    if k <= MAX_CERTIFIED_ROWS {
        let all: Vec<usize> = (0..k).collect();
        return dual_vertex_bound(p, m, &all);
    }
    let mut g: Vec<usize> = Vec::new();
    for &slack in &ACTIVE_SLACKS {
        let (rows, _) = sol.guess(slack);
        g = (0..k).filter(|&i| rows[i]).collect();
        if g.len() >= MAX_CERTIFIED_ROWS {
            break;
        }
    }
    g.truncate(MAX_CERTIFIED_ROWS);
    dual_vertex_bound(p, m, &g)
}

/// Refines an interior-point answer to the exact minimiser. The minimiser's active set is a subset
/// of the bounds and rows that clarabel found active, when the guess is generous enough: enumerate
/// the subsets with at most m members (as the fast path does over all of them) and return the first
/// admissible projection of `x0` whose multipliers pass the KKT check. Guesses are the ratio test,
/// then ever larger slack thresholds; `None` when none yields a KKT point.
#[allow(clippy::too_many_arguments)]
fn polish(cons: &Constraints, lo: &[f64], hi: &[f64], x0: &[f64], sol: &ConicSolution, scale: f64) -> Option<Vec<f64>> {
    let m = cons.m;
    let mut slop = vec![0.0; m];
    cons.box_slop(BOX_REL * scale, &mut slop);
    let floor = -MULTIPLIER_REL * scale;
    let mut heap = HeapWork::new(m, m);
    let (mut x, mut lam, mut mu) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
    let mut bounds = vec![Bound::Free; m];
    let mut g = Vec::with_capacity(m);
    let mut tried = Vec::new();
    for slack in ACTIVE_SLACKS {
        let guess = sol.guess(slack);
        if tried.contains(&guess) {
            continue;
        }
        tried.push(guess.clone());
        // Candidate members: (control, bound) pairs and rows.
        let (active, at_bound) = guess;
        // A control that clarabel left inside its box while u_nom lies beyond it may belong at
        // that bound: it is a candidate too.
        let guessed: Vec<(usize, Bound)> = (0..m)
            .filter_map(|j| match at_bound[j] {
                Some(b) => Some((j, b)),
                None if x0[j] < lo[j] => Some((j, Bound::Lower)),
                None if x0[j] > hi[j] => Some((j, Bound::Upper)),
                None => None,
            })
            .collect();
        // So is a row that clarabel's answer violates: a reduced-accuracy answer can sit
        // outside a row that binds.
        let rows: Vec<usize> =
            (0..cons.len()).filter(|&i| active[i] || cons.slack(i, &sol.x) < -0.5 * cons.tol[i]).collect();
        let members = guessed.len() + rows.len();
        if members > MAX_CERTIFIED_ROWS {
            continue;
        }
        for size in 0..=m.min(members) {
            let mut idx: Vec<usize> = (0..size).collect();
            loop {
                bounds.fill(Bound::Free);
                g.clear();
                for &i in &idx {
                    if i < guessed.len() {
                        let (j, b) = guessed[i];
                        bounds[j] = b;
                    } else {
                        g.push(rows[i - guessed.len()]);
                    }
                }
                let mut work = heap.work();
                let s = g.len();
                let solved =
                    solve_active(cons, lo, hi, &bounds, &g, x0, false, &mut work, &mut x, &mut lam[..s], &mut mu);
                let kkt =
                    solved && lam[..s].iter().all(|&l| l >= floor) && (0..m).all(|j| lo[j] == hi[j] || mu[j] >= floor);
                if kkt && cons.admissible(lo, hi, &slop, &mut x) {
                    return Some(x);
                }
                if !next_combination(&mut idx, members) {
                    break;
                }
            }
        }
    }
    None
}

/// The LP's dual restricted to the rows `g`, solved by enumerating its vertices. Any weights
/// `mu >= 0` on the rows with `sum mu = 1` prove, for every box point,
/// `max_k (b_k - a_k · u) >= sum mu_k b_k - sum_j max(w_j lo_j, w_j hi_j)` with `w = sum mu_k a_k`.
/// A vertex of those weights is supported on s rows with `w_j = 0` on s - 1 free controls: solve
/// that square system for each choice and keep the largest bound. `None` when no choice yields
/// non-negative weights.
fn dual_vertex_bound(p: &BoxQp, m: usize, g: &[usize]) -> Option<Certified> {
    let mut best: Option<Certified> = None;
    let mut rows = Vec::new();
    let mut free = Vec::new();
    let mut involved = Vec::new();
    for size in 1..=g.len().min(m + 1) {
        let mut pick: Vec<usize> = (0..size).collect();
        loop {
            rows.clear();
            rows.extend(pick.iter().map(|&i| g[i]));
            // Only controls that some chosen row involves can be free (else the system is singular).
            involved.clear();
            involved.extend((0..m).filter(|&j| rows.iter().any(|&r| row_of(p.a, m, r)[j] != 0.0)));
            if involved.len() >= size - 1 {
                let mut choice: Vec<usize> = (0..size - 1).collect();
                loop {
                    free.clear();
                    free.extend(choice.iter().map(|&q| involved[q]));
                    if let Some((t, face)) = dual_vertex(p, m, &rows, &free) {
                        if best.as_ref().is_none_or(|(b, _)| t > *b) {
                            best = Some((t, face));
                        }
                    }
                    if !next_combination(&mut choice, involved.len()) {
                        break;
                    }
                }
            }
            if !next_combination(&mut pick, g.len()) {
                break;
            }
        }
    }
    best
}

/// What a dual certificate says of every minimiser of the largest violation (complementary
/// slackness): the rows with positive weight are tight at t*, and each control outside the free
/// set with non-zero `w_j` sits at the bound that maximises `w_j u_j`.
#[derive(Debug, Clone, Default)]
struct Face {
    rows: Vec<usize>,
    bounds: Vec<Bound>,
}

/// A certified lower bound on t* and the face its certificate describes.
type Certified = (f64, Face);

/// One dual vertex: weights on `rows` with `sum mu = 1` and `w_j = 0` on the `free` controls
/// (one fewer than the rows), the lower bound on t* they prove and the face they describe. `None`
/// when the system is singular or a weight is negative.
fn dual_vertex(p: &BoxQp, m: usize, rows: &[usize], free: &[usize]) -> Option<Certified> {
    let n = rows.len();
    let mut mat = vec![0.0; n * n];
    let mut rhs = vec![0.0; n];
    let mut mu = vec![0.0; n];
    for (i, &j) in free.iter().enumerate() {
        for (c, &r) in rows.iter().enumerate() {
            mat[i * n + c] = row_of(p.a, m, r)[j];
        }
    }
    mat[(n - 1) * n..].fill(1.0);
    rhs[n - 1] = 1.0;
    if !gauss(n, &mut mat, &mut rhs, &mut mu) {
        return None;
    }
    if mu.iter().any(|&w| w < -DUAL_FLOOR) {
        return None;
    }
    let mut bound: f64 = rows.iter().zip(&mu).map(|(&r, w)| w.max(0.0) * p.b[r]).sum();
    let mut face = Face {
        rows: rows.iter().zip(&mu).filter(|(_, &w)| w > DUAL_FLOOR).map(|(&r, _)| r).collect(),
        bounds: vec![Bound::Free; m],
    };
    for j in (0..m).filter(|j| !free.contains(j)) {
        let (w, size) = rows.iter().zip(&mu).fold((0.0, 0.0), |(w, size), (&r, mu)| {
            let v = mu.max(0.0) * row_of(p.a, m, r)[j];
            (w + v, size + v.abs())
        });
        bound -= (w * p.lo[j]).max(w * p.hi[j]);
        if w.abs() > DUAL_FLOOR * size.max(f64::MIN_POSITIVE) {
            face.bounds[j] = if w > 0.0 { Bound::Upper } else { Bound::Lower };
        }
    }
    bound.is_finite().then_some((bound, face))
}
