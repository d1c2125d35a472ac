//! Dual certificates of the min-max-violation LP: lower bounds on its optimum t*, equal to it
//! when the optimal dual's rows are among those tried, and the face of the minimisers each
//! describes.
//!
//! Owns: the enumeration of the dual's vertices and the projection of `u_nom` onto a
//! certificate's face. It must not call clarabel: it reads an answer clarabel gave.

use super::clarabel::ConicSolution;
use super::projection::{gauss, solve_active, HeapWork};
use super::rows::{next_combination, row_of, row_scale, Bound, Constraints, Shift};
use super::{tolerance, BoxQp, ACTIVE_SLACKS, BOX_REL, MAX_CERTIFIED_ROWS};

/// A dual weight above `-DUAL_FLOOR` counts as non-negative (round-off of a zero weight).
const DUAL_FLOOR: f64 = 1e-12;

/// The best lower bound on t* from the dual vertices over the rows clarabel found active (over all
/// rows when there are at most [`MAX_CERTIFIED_ROWS`]); it equals t* when the optimal dual's rows
/// are among them. A row whose reduced cost is tiny next to the largest row's scale can fail the
/// ratio test; the slack thresholds catch it.
pub(super) fn certify(p: &BoxQp, m: usize, k: usize, sol: &ConicSolution) -> Option<Certified> {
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

/// The LP's dual restricted to the rows `g`, solved by enumerating its vertices. Any weights
/// `mu >= 0` on the rows with `sum mu = 1` prove, for every box point,
/// `max_k (b_k - a_k · u) >= sum mu_k b_k - sum_j max(w_j lo_j, w_j hi_j)` with `w = sum mu_k a_k`.
/// A vertex of those weights is supported on s rows with `w_j = 0` on s - 1 free controls: solve
/// that square system for each choice and keep the largest bound. `None` when no choice yields
/// non-negative weights.
pub(super) fn dual_vertex_bound(p: &BoxQp, m: usize, g: &[usize]) -> Option<Certified> {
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
pub(super) struct Face {
    pub(super) rows: Vec<usize>,
    pub(super) bounds: Vec<Bound>,
}

/// A certified lower bound on t* and the face its certificate describes.
pub(super) type Certified = (f64, Face);

/// One dual vertex: weights on `rows` with `sum mu = 1` and `w_j = 0` on the `free` controls
/// (one fewer than the rows), the lower bound on t* they prove and the face they describe. `None`
/// when the system is singular or a weight is negative.
pub(super) fn dual_vertex(p: &BoxQp, m: usize, rows: &[usize], free: &[usize]) -> Option<Certified> {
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

/// The projection of `u_nom` onto the affine hull of a certificate's face at t* (its rows tight,
/// its bound controls fixed), when it satisfies every row within stage 2's tolerance and lies in
/// the box: the face contains every minimiser of the largest violation, so that point is the
/// closest of them to `u_nom`.
pub(super) fn project_onto_face(p: &BoxQp, m: usize, k: usize, t: f64, face: &Face, scale: f64) -> Option<Vec<f64>> {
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
