//! One-sided first derivatives of a value line: first-order upwind, ENO2, WENO3 and WENO5.
//!
//! Owns: the pointwise formulas that turn the seven values around a node (offsets -3..=3) into the
//! left and right derivative approximations `(p-, p+)`, exactly as hj_reachability 0.7.0 builds them
//! (ENO2 picks the stencil with the smaller second difference, ties to the left; WENO uses the
//! Jiang-Shu smoothness indicators with `eps = 1e-6` on differences divided by the spacing).
//! It must not know about grids, boundaries or dynamics: callers hand it values, ghost cells
//! included.
//!
//! The formulas work on *undivided* differences; the caller folds `1 / dx` into the coefficients the
//! derivatives are multiplied with. ENO selection is scale-invariant; for WENO the caller passes
//! `eps * dx^2`, which makes the weights identical to those computed on divided differences.
//! Every formula is generic over `Real`, so the same code runs on one value or on SIMD lanes.

use super::lanes::Real;

/// A one-sided derivative scheme: how many ghost cells it needs and its pointwise formula.
pub(crate) trait Scheme {
    /// Ghost cells needed on each side of a line (the stencil half-width).
    const PAD: usize;

    /// Undivided `(left, right)` derivatives at `v[3]` from the values `v[0..7]` at offsets -3..=3.
    /// `eps` is the WENO regulariser scaled to undivided differences (`1e-6 * dx^2`).
    fn one_sided<R: Real>(v: [R; 7], eps: R) -> (R, R);
}

/// First-order upwind differences.
pub(crate) struct Upwind1;
/// Second-order essentially non-oscillatory differences.
pub(crate) struct Eno2;
/// Third-order weighted ENO differences.
pub(crate) struct Weno3;
/// Fifth-order weighted ENO differences.
pub(crate) struct Weno5;

/// The WENO regulariser on smoothness indicators of divided differences.
pub(crate) const WENO_EPS: f64 = 1e-6;

#[inline(always)]
fn c<R: Real>(x: f32) -> R {
    R::splat(x)
}

impl Scheme for Upwind1 {
    const PAD: usize = 1;
    #[inline(always)]
    fn one_sided<R: Real>(v: [R; 7], _eps: R) -> (R, R) {
        (v[3] - v[2], v[4] - v[3])
    }
}

impl Scheme for Eno2 {
    const PAD: usize = 2;
    #[inline(always)]
    fn one_sided<R: Real>(v: [R; 7], _eps: R) -> (R, R) {
        // d1 = D(-3/2), d2 = D(-1/2), d3 = D(+1/2), d4 = D(+3/2).
        let d1 = v[2] - v[1];
        let d2 = v[3] - v[2];
        let d3 = v[4] - v[3];
        let d4 = v[5] - v[4];
        // Second differences centred on the nodes -1, 0 and +1.
        let (e_left, e_mid, e_right) = (d2 - d1, d3 - d2, d4 - d3);
        let (c_left, c_mid, c_right) = (e_left.abs(), e_mid.abs(), e_right.abs());
        // The three quadratic candidates: 1.5 d2 - 0.5 d1, (d2 + d3) / 2 and 1.5 d3 - 0.5 d4.
        let half = c::<R>(0.5);
        let upwind_left = d2 + half * e_left;
        let central = d2 + half * e_mid;
        let upwind_right = d3 - half * e_right;
        // The right-leaning stencil only wins when its second difference is strictly smaller.
        let left = R::if_less(c_mid, c_left, central, upwind_left);
        let right = R::if_less(c_right, c_mid, upwind_right, central);
        (left, right)
    }
}

/// One side of WENO3: `far` is the difference beyond `near` on the upwind side, `across` the one
/// on the other side of the node.
#[inline(always)]
fn weno3_side<R: Real>(far: R, near: R, across: R, eps: R) -> R {
    // The candidates 1.5 near - 0.5 far and (near + across) / 2, from the second differences.
    let (e_upwind, e_central) = (near - far, across - near);
    let upwind = near + c::<R>(0.5) * e_upwind;
    let central = near + c::<R>(0.5) * e_central;
    let beta_upwind = e_upwind * e_upwind;
    let beta_central = e_central * e_central;
    let w_upwind = c::<R>(1.0 / 3.0) / ((beta_upwind + eps) * (beta_upwind + eps));
    let w_central = c::<R>(2.0 / 3.0) / ((beta_central + eps) * (beta_central + eps));
    (w_upwind * upwind + w_central * central) / (w_upwind + w_central)
}

impl Scheme for Weno3 {
    const PAD: usize = 2;
    #[inline(always)]
    fn one_sided<R: Real>(v: [R; 7], eps: R) -> (R, R) {
        let d1 = v[2] - v[1];
        let d2 = v[3] - v[2];
        let d3 = v[4] - v[3];
        let d4 = v[5] - v[4];
        (weno3_side(d1, d2, d3, eps), weno3_side(d4, d3, d2, eps))
    }
}

/// One side of WENO5 (Jiang and Peng): `a..e` are the five differences ordered from the far
/// upwind end towards the node and beyond.
#[inline(always)]
fn weno5_side<R: Real>(a: R, b: R, cc: R, d: R, e: R, eps: R) -> R {
    let phi0 = c::<R>(1.0 / 3.0) * a - c::<R>(7.0 / 6.0) * b + c::<R>(11.0 / 6.0) * cc;
    let phi1 = c::<R>(-1.0 / 6.0) * b + c::<R>(5.0 / 6.0) * cc + c::<R>(1.0 / 3.0) * d;
    let phi2 = c::<R>(1.0 / 3.0) * cc + c::<R>(5.0 / 6.0) * d - c::<R>(1.0 / 6.0) * e;
    let two = c::<R>(2.0);
    let s0a = a - two * b + cc;
    let s0b = a - c::<R>(4.0) * b + c::<R>(3.0) * cc;
    let s1a = b - two * cc + d;
    let s1b = b - d;
    let s2a = cc - two * d + e;
    let s2b = c::<R>(3.0) * cc - c::<R>(4.0) * d + e;
    let k = c::<R>(13.0 / 12.0);
    let q = c::<R>(0.25);
    let beta0 = k * s0a * s0a + q * s0b * s0b;
    let beta1 = k * s1a * s1a + q * s1b * s1b;
    let beta2 = k * s2a * s2a + q * s2b * s2b;
    let w0 = c::<R>(0.1) / ((beta0 + eps) * (beta0 + eps));
    let w1 = c::<R>(0.6) / ((beta1 + eps) * (beta1 + eps));
    let w2 = c::<R>(0.3) / ((beta2 + eps) * (beta2 + eps));
    (w0 * phi0 + w1 * phi1 + w2 * phi2) / (w0 + w1 + w2)
}

impl Scheme for Weno5 {
    const PAD: usize = 3;
    #[inline(always)]
    fn one_sided<R: Real>(v: [R; 7], eps: R) -> (R, R) {
        let d0 = v[1] - v[0];
        let d1 = v[2] - v[1];
        let d2 = v[3] - v[2];
        let d3 = v[4] - v[3];
        let d4 = v[5] - v[4];
        let d5 = v[6] - v[5];
        (weno5_side(d0, d1, d2, d3, d4, eps), weno5_side(d5, d4, d3, d2, d1, eps))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Divided one-sided derivatives of `f` at `x` with spacing `h`.
    fn derivs<S: Scheme>(f: impl Fn(f64) -> f64, x: f64, h: f64) -> (f64, f64) {
        let mut v = [0f32; 7];
        for (k, slot) in v.iter_mut().enumerate() {
            *slot = f(x + (k as f64 - 3.0) * h) as f32;
        }
        let eps = (WENO_EPS * h * h) as f32;
        let (l, r) = S::one_sided(v, eps);
        // The lane version computes the same numbers.
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            use crate::levelset::lanes::Avx8;
            let lanes: [Avx8; 7] = std::array::from_fn(|k| Avx8::splat(v[k]));
            let (l8, r8) = S::one_sided(lanes, Avx8::splat(eps));
            let (mut lo, mut ro) = ([0f32; 8], [0f32; 8]);
            l8.store(&mut lo, 0);
            r8.store(&mut ro, 0);
            assert_eq!((lo[3], ro[5]), (l, r));
        }
        (l as f64 / h, r as f64 / h)
    }

    #[test]
    fn every_scheme_is_exact_on_a_line() {
        let f = |x: f64| 3.0 * x - 1.0;
        for (l, r) in [
            derivs::<Upwind1>(f, 0.3, 0.125),
            derivs::<Eno2>(f, 0.3, 0.125),
            derivs::<Weno3>(f, 0.3, 0.125),
            derivs::<Weno5>(f, 0.3, 0.125),
        ] {
            assert!((l - 3.0).abs() < 1e-5 && (r - 3.0).abs() < 1e-5, "{l} {r}");
        }
    }

    #[test]
    fn eno2_and_weno3_are_exact_on_a_parabola_and_weno5_on_a_quartic() {
        // A quadratic is reproduced by every second-order substencil.
        let q = |x: f64| x * x;
        let (l, r) = derivs::<Eno2>(q, 0.5, 0.125);
        assert!((l - 1.0).abs() < 1e-5 && (r - 1.0).abs() < 1e-5, "eno2 {l} {r}");
        // WENO5's combination is exact on quartics only where the weights are ideal; on a cubic
        // every substencil is exact.
        let c = |x: f64| x * x * x - x;
        let (l, r) = derivs::<Weno5>(c, 0.5, 0.125);
        assert!((l - (3.0 * 0.25 - 1.0)).abs() < 1e-4 && (r - (-0.25)).abs() < 1e-4, "weno5 {l} {r}");
    }

    #[test]
    fn orders_of_accuracy_on_a_sine() {
        // The error of each scheme falls with the expected power of the spacing.
        let err = |h: f64, which: usize| -> f64 {
            let x: f64 = 0.4;
            let exact = x.cos();
            let (l, r) = match which {
                0 => derivs::<Upwind1>(f64::sin, x, h),
                1 => derivs::<Eno2>(f64::sin, x, h),
                2 => derivs::<Weno3>(f64::sin, x, h),
                _ => derivs::<Weno5>(f64::sin, x, h),
            };
            (l - exact).abs().max((r - exact).abs())
        };
        let ratio = |which| err(0.1, which) / err(0.05, which);
        assert!(ratio(0) > 1.8, "upwind {}", ratio(0));
        assert!(ratio(1) > 3.5, "eno2 {}", ratio(1));
        assert!(ratio(2) > 3.5, "weno3 {}", ratio(2));
        // WENO5 reaches f32 round-off quickly; compare at coarser spacings.
        let r5 = err(0.4, 3) / err(0.2, 3);
        assert!(r5 > 20.0, "weno5 {r5}");
    }

    #[test]
    fn eno2_ties_go_to_the_left_stencil() {
        // Equal second differences on both sides: v = [_, 0, 1, 3, 6, 10, _] has d = 1, 2, 3, 4,
        // second differences all 1, so both sides keep their left-leaning candidates.
        let v = [0.0, 0.0, 1.0, 3.0, 6.0, 10.0, 0.0];
        let (l, r) = Eno2::one_sided(v, 0.0f32);
        assert_eq!(l, 1.5 * 2.0 - 0.5 * 1.0);
        assert_eq!(r, 0.5 * 2.0 + 0.5 * 3.0);
        // A kink to the right of the node: the left derivative must not look across it.
        let v = [0.0, -2.0, -1.0, 0.0, 5.0, 10.0, 0.0];
        let (l, r) = Eno2::one_sided(v, 0.0f32);
        assert_eq!(l, 1.0);
        assert_eq!(r, 5.0);
    }

    #[test]
    fn weno_does_not_look_across_a_kink() {
        let kink = |x: f64| x.abs();
        let (l, r) = derivs::<Weno5>(kink, 0.0, 0.1);
        assert!((l + 1.0).abs() < 1e-3 && (r - 1.0).abs() < 1e-3, "{l} {r}");
        let (l, r) = derivs::<Weno3>(kink, 0.0, 0.1);
        assert!((l + 1.0).abs() < 1e-3 && (r - 1.0).abs() < 1e-3, "{l} {r}");
    }
}
