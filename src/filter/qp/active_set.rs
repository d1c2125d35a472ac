//! Two or three controls: the exact minimiser by a few warm-started primal active-set steps,
//! backed by an enumeration of every active set with a KKT check.
//!
//! Owns: that search, on the stack. It must not allocate and must not call clarabel: `None`
//! hands the problem to the general path.

use super::projection::{solve_active, Work};
use super::rows::{decode, next_combination, norm2, qp_constraints, squared_distance, Bound, Constraints, Shift};
use super::{BoxQp, BOX_REL, MAX_K, MAX_M, MULTIPLIER_REL};

/// Steps of the fast path's warm start before it falls back to enumeration.
const WARM_STEPS: usize = 8;

/// Two or three controls. The minimiser is the projection of `u_nom` onto the affine set of some
/// active set: controls fixed at bounds plus at most as many independent tight rows as there are
/// free controls. Enumerate those sets (fewest bound controls and rows first); the first admissible
/// projection whose multipliers are all non-negative is the KKT point. Should round-off deny every
/// KKT check, the admissible candidate closest to `u_nom` is the minimiser all the same.
pub(super) fn active_set(p: &BoxQp, m: usize, k: usize, shift: Shift, scale: f64) -> Option<[f64; MAX_M]> {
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
    // The projection of u_nom onto one active set, with the multipliers of its rows and bounds.
    let mut project = |bounds: &[Bound], rows: &[usize]| {
        let (mut x, mut lam, mut mu) = ([0.0; MAX_M], [0.0; MAX_M], [0.0; MAX_M]);
        let (x_m, lam_s, mu_m) = (&mut x[..m], &mut lam[..rows.len()], &mut mu[..m]);
        solve_active(&cons, p.lo, p.hi, bounds, rows, p.u_nom, false, &mut work, x_m, lam_s, mu_m)
            .then_some((x, lam, mu))
    };
    // Warm start: a few primal active-set steps from u_nom (add the most violated bound or row,
    // release the most negative multiplier) find the usual answer in two or three solves.
    let mut tight = 0;
    for _ in 0..WARM_STEPS {
        let Some((x, lam, mu)) = project(&bounds[..m], &idx[..tight]) else {
            break;
        };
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
                    if let Some((mut x, lam, mu)) = project(&bounds[..m], &idx[..s]) {
                        if cons.admissible(p.lo, p.hi, &slop[..m], &mut x[..m]) {
                            let d = squared_distance(&x[..m], p.u_nom);
                            if best.is_none_or(|(best_d, _)| d < best_d) {
                                if kkt(&lam[..s], &mu[..m]) {
                                    return Some(x);
                                }
                                best = Some((d, x));
                            }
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
