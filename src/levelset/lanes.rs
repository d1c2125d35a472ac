//! Arithmetic on one value or on eight AVX lanes, so every formula is written once.
//!
//! Owns: the `Real` trait (the few operations the schemes and the Hamiltonian need), implemented
//! for `f32` and, on x86-64, for `Avx8`, eight `f32` lanes in one AVX register. It must not know
//! about grids or schemes.
//!
//! `Avx8` is only sound where the CPU supports AVX: the stepper creates it only inside code
//! compiled with `#[target_feature(enable = "avx2")]`, which it runs only after detecting AVX2.

use std::ops::{Add, Div, Mul, Sub};

/// The SIMD width lines are rounded up to.
pub(crate) const LANES: usize = 8;

/// A number or a bundle of lanes, with the operations the solver uses.
pub(crate) trait Real:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self>
{
    /// Values per bundle.
    const N: usize;
    fn splat(x: f32) -> Self;
    /// `s[at..at + N]`.
    fn load(s: &[f32], at: usize) -> Self;
    /// Writes `s[at..at + N]`.
    fn store(self, s: &mut [f32], at: usize);
    fn abs(self) -> Self;
    /// Per lane: `if a < b { yes } else { no }`.
    fn if_less(a: Self, b: Self, yes: Self, no: Self) -> Self;
    /// Per lane: `if a > b { a } else { b }`.
    #[inline(always)]
    fn larger(a: Self, b: Self) -> Self {
        Self::if_less(b, a, a, b)
    }
}

impl Real for f32 {
    const N: usize = 1;
    #[inline(always)]
    fn splat(x: f32) -> f32 {
        x
    }
    #[inline(always)]
    fn load(s: &[f32], at: usize) -> f32 {
        s[at]
    }
    #[inline(always)]
    fn store(self, s: &mut [f32], at: usize) {
        s[at] = self;
    }
    #[inline(always)]
    fn abs(self) -> f32 {
        f32::abs(self)
    }
    #[inline(always)]
    fn if_less(a: f32, b: f32, yes: f32, no: f32) -> f32 {
        if a < b {
            yes
        } else {
            no
        }
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) use avx::Avx8;

#[cfg(target_arch = "x86_64")]
mod avx {
    use super::{Real, LANES};
    use std::arch::x86_64::*;
    use std::ops::{Add, Div, Mul, Sub};

    /// Eight `f32` lanes in an AVX register. Every operation is an AVX instruction: see the
    /// module comment for where this may be used.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct Avx8(__m256);

    macro_rules! binary {
        ($trait:ident, $method:ident, $intrinsic:ident) => {
            impl $trait for Avx8 {
                type Output = Avx8;
                #[inline(always)]
                fn $method(self, o: Avx8) -> Avx8 {
                    // SAFETY: Avx8 only exists where AVX is available (module comment).
                    Avx8(unsafe { $intrinsic(self.0, o.0) })
                }
            }
        };
    }
    binary!(Add, add, _mm256_add_ps);
    binary!(Sub, sub, _mm256_sub_ps);
    binary!(Mul, mul, _mm256_mul_ps);
    binary!(Div, div, _mm256_div_ps);

    impl Real for Avx8 {
        const N: usize = LANES;
        #[inline(always)]
        fn splat(x: f32) -> Avx8 {
            // SAFETY: as above.
            Avx8(unsafe { _mm256_set1_ps(x) })
        }
        #[inline(always)]
        fn load(s: &[f32], at: usize) -> Avx8 {
            let s = &s[at..at + LANES];
            // SAFETY: `s` holds the eight values read (checked by the slice), and AVX is
            // available as above.
            Avx8(unsafe { _mm256_loadu_ps(s.as_ptr()) })
        }
        #[inline(always)]
        fn store(self, s: &mut [f32], at: usize) {
            let s = &mut s[at..at + LANES];
            // SAFETY: `s` holds the eight values written, and AVX is available as above.
            unsafe { _mm256_storeu_ps(s.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        fn abs(self) -> Avx8 {
            // SAFETY: as above. Clearing the sign bit is `f32::abs`.
            Avx8(unsafe { _mm256_andnot_ps(_mm256_set1_ps(-0.0), self.0) })
        }
        #[inline(always)]
        fn if_less(a: Avx8, b: Avx8, yes: Avx8, no: Avx8) -> Avx8 {
            // SAFETY: as above. `_CMP_LT_OQ` is false on NaN, like `<`.
            Avx8(unsafe { _mm256_blendv_ps(no.0, yes.0, _mm256_cmp_ps::<_CMP_LT_OQ>(a.0, b.0)) })
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn lanes_behave_like_scalars() {
            if !std::is_x86_feature_detected!("avx2") {
                return;
            }
            let xs = [1.0f32, -2.0, 3.0, -4.0, 5.0, 0.0, -0.5, -0.0];
            let ys = [0.25f32, -2.0, 4.0, -5.0, 5.0, -1.5, 0.5, 3.0];
            let (a, b) = (Avx8::load(&xs, 0), Avx8::load(&ys, 0));
            let lanes = |v: Avx8| {
                let mut out = [0f32; 8];
                v.store(&mut out, 0);
                out
            };
            for l in 0..8 {
                let (x, y) = (xs[l], ys[l]);
                assert_eq!(lanes(a + b)[l], x + y);
                assert_eq!(lanes(a - b)[l], x - y);
                assert_eq!(lanes(a * b)[l], x * y);
                assert_eq!(lanes(a / b)[l], x / y);
                assert_eq!(lanes(a.abs())[l], x.abs());
                assert_eq!(lanes(Avx8::larger(a, b))[l], f32::larger(x, y));
                assert_eq!(lanes(Avx8::if_less(a, b, a, b))[l], f32::if_less(x, y, x, y));
                assert_eq!(lanes(Avx8::splat(y))[l], y);
            }
        }
    }
}
