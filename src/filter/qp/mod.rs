//! The quadratic program at the heart of the CBF safety filter (docs/method.md, "The filter"):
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
//! Owns: the numerics of that one problem: input validation, an exact solver without heap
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
//!
//! The files follow the methods: `rows` (rows, box and tolerance, shared by every path),
//! `projection` (the exact projection onto one active set), `closed_form` (one control),
//! `active_set` (two or three controls), `min_max_violation` (the infeasible case on the fast
//! path), `clarabel` (the general path), `certificate` (the LP's dual certificates) and `polish`
//! (clarabel's QP answers made exact).

// Index loops over the tiny dense systems read like the mathematics they implement.
#![allow(clippy::needless_range_loop)]

mod active_set;
mod certificate;
mod clarabel;
mod closed_form;
mod min_max_violation;
mod polish;
mod projection;
mod rows;

use active_set::active_set;
use clarabel::clarabel_path;
use closed_form::closed_form;
use min_max_violation::min_max_violation;
use rows::{control_scale, dot, finish, is_unchanged, row_of, row_scale, row_tolerance, unchanged, Shift};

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
/// A multiplier above `-MULTIPLIER_REL * scale` counts as non-negative in the KKT check.
const MULTIPLIER_REL: f64 = 1e-12;
/// Slack thresholds (in clarabel's units; for a bound, as a fraction of its box width) that widen
/// the guess of the active set beyond the ratio test, tried in turn.
const ACTIVE_SLACKS: [f64; 4] = [0.0, 1e-6, 1e-4, 1e-3];
/// The LP's dual is enumerated over at most this many rows.
const MAX_CERTIFIED_ROWS: usize = 12;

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
