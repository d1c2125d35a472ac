//! The general path through clarabel: any number of controls and constraints, and the fallback
//! of the fast path. The QP first; when it is infeasible, or clarabel's answer misses the
//! tolerance, the min-max-violation LP, made exact by a dual certificate where one is found, then
//! stage 2 (the minimiser of the largest violation closest to `u_nom`).
//!
//! Owns: the conic formulation (scaled variables, rows and bounds), clarabel's settings and the
//! reading of its answers. It must not return an answer it has not checked against the
//! tolerance; making answers exact is the work of `polish` and `certificate`.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

use super::certificate::{certify, project_onto_face, Certified};
use super::polish::polish;
use super::rows::{
    clamp, column_scale, control_scale, dot, finish, largest_violation, norm2, qp_constraints, row_of, row_scale,
    Bound, Constraints, Shift,
};
use super::{tolerance, BoxQp, QpError, QpMethod, QpSolution, QpStatus, REL_TOL};

/// A dual certificate's t* is tried when it lies this far (relative to the rows' scale) below
/// clarabel's own.
const CERTIFICATE_BAND: f64 = 1e-3;
/// Clarabel's tolerances on its second, tight try.
const TIGHT_TOL: f64 = 1e-13;
/// Clarabel's unpolished QP answer is accepted within this multiple of the tolerance.
const LOOSE_FACTOR: f64 = 1e3;

pub(super) fn clarabel_path(p: &BoxQp, m: usize, k: usize, u: &mut [f64]) -> Result<QpSolution, QpError> {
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

/// Clarabel's settings: its defaults, or with `tight` tolerances near round-off for a second try
/// when the first answer could not be made exact.
pub(super) fn clarabel_settings(tight: bool) -> Result<clarabel::solver::DefaultSettings<f64>, QpError> {
    let mut builder = DefaultSettingsBuilder::default();
    builder.verbose(false);
    if tight {
        builder.tol_gap_abs(TIGHT_TOL).tol_gap_rel(TIGHT_TOL).tol_feas(TIGHT_TOL).tol_ktratio(TIGHT_TOL).max_iter(400);
    }
    builder.build().map_err(|e| QpError::Solver { status: e.to_string() })
}

/// Dense row-major `nrows x ncols` to clarabel's CSC form, dropping zeros.
pub(super) fn csc_from_dense(nrows: usize, ncols: usize, dense: &[f64]) -> CscMatrix<f64> {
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
pub(super) struct ConicSolution {
    pub(super) x: Vec<f64>,
    pub(super) z: Vec<f64>,
    pub(super) s: Vec<f64>,
    pub(super) general: usize,
    pub(super) widths: Vec<f64>,
    pub(super) lo_equals_hi: Vec<bool>,
}

impl ConicSolution {
    /// A guess of the active rows and bounds. A row counts as active by the interior-point ratio
    /// test `z_i >= s_i` (at convergence `z_i s_i` is tiny, so an active row has a small slack and
    /// a large dual, an inactive one the reverse), or by a slack at most `slack` in clarabel's
    /// units (for a bound: that fraction of its box width). A control with both bounds flagged
    /// keeps the nearer one; a control with `lo == hi` is an equality, listed at its lower bound.
    pub(super) fn guess(&self, slack: f64) -> (Vec<bool>, Vec<Option<Bound>>) {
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
pub(super) struct ConicRows {
    pub(super) ncols: usize,
    pub(super) eq: Vec<f64>,
    pub(super) eq_b: Vec<f64>,
    pub(super) ineq: Vec<f64>,
    pub(super) ineq_b: Vec<f64>,
    /// Inequality rows added before the bounds.
    pub(super) general: usize,
    pub(super) widths: Vec<f64>,
    pub(super) lo_equals_hi: Vec<bool>,
}

impl ConicRows {
    pub(super) fn new(ncols: usize) -> Self {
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
    pub(super) fn at_least(&mut self, coef: &[f64], c: f64) {
        self.ineq.extend(coef.iter().map(|v| -v));
        self.ineq_b.push(-c);
    }

    /// The box `lo_j / unit_j <= x_j <= hi_j / unit_j` of the first m variables; a degenerate
    /// interval becomes an equality.
    pub(super) fn bounds(&mut self, lo: &[f64], hi: &[f64], unit: &[f64]) {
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
    pub(super) fn solve(self, pmat: &CscMatrix<f64>, q: &[f64], tight: bool) -> Result<Option<ConicSolution>, QpError> {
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
pub(super) fn clarabel_qp(
    p: &BoxQp,
    m: usize,
    k: usize,
    shift: Shift,
    scale: f64,
) -> Result<Option<Vec<f64>>, QpError> {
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
pub(super) fn units(scale: f64) -> impl Iterator<Item = f64> {
    let own = if scale > 0.0 { scale } else { 1.0 };
    [own].into_iter().chain((own != 1.0).then_some(1.0))
}

/// The LP `min t  s.t.  a_k · u + t >= b_k, lo <= u <= hi` through clarabel: `(u, t)`, and the
/// largest t* among the dual certificates of a few guesses of its active set (each a lower bound).
/// Clarabel solves for `u / scale` and `t / row_scale`, numbers of order 1.
pub(super) fn clarabel_lp(p: &BoxQp, m: usize, k: usize) -> Result<(Vec<f64>, Option<Certified>), QpError> {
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
