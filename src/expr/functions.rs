//! The built-in functions: their names, arities, values and local derivatives.
//!
//! Owns: the single definition of what each operation computes, used alike by constant folding,
//! the tape interpreter and the forward-mode gradient, so that a folded constant is bit-for-bit
//! what the tape would have computed. It must not know about parsing or tapes.

/// Functions of one argument.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Func1 {
    Sin,
    Cos,
    Tan,
    Asin,
    Acos,
    Atan,
    Sinh,
    Cosh,
    Tanh,
    Exp,
    Log,
    Sqrt,
    Abs,
    Floor,
    Ceil,
    Sign,
}

/// Functions of two arguments other than `pow`, which is the `^` operator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Func2 {
    Atan2,
    Min,
    Max,
}

/// What a function name in the source stands for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Builtin {
    One(Func1),
    Two(Func2),
    Pow,
    /// `min` or `max` with two or more arguments, folded from the left.
    Variadic(Func2),
}

/// The names of every function of the grammar, as `Builtin::lookup` knows them.
pub(crate) const FUNCTION_NAMES: [&str; 20] = [
    "sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh", "tanh", "exp", "log", "sqrt", "abs", "floor", "ceil",
    "sign", "atan2", "pow", "min", "max",
];

impl Builtin {
    /// The function named `name`, if the grammar has one.
    pub(crate) fn lookup(name: &str) -> Option<Builtin> {
        use Func1::*;
        Some(match name {
            "sin" => Builtin::One(Sin),
            "cos" => Builtin::One(Cos),
            "tan" => Builtin::One(Tan),
            "asin" => Builtin::One(Asin),
            "acos" => Builtin::One(Acos),
            "atan" => Builtin::One(Atan),
            "sinh" => Builtin::One(Sinh),
            "cosh" => Builtin::One(Cosh),
            "tanh" => Builtin::One(Tanh),
            "exp" => Builtin::One(Exp),
            "log" => Builtin::One(Log),
            "sqrt" => Builtin::One(Sqrt),
            "abs" => Builtin::One(Abs),
            "floor" => Builtin::One(Floor),
            "ceil" => Builtin::One(Ceil),
            "sign" => Builtin::One(Sign),
            "atan2" => Builtin::Two(Func2::Atan2),
            "pow" => Builtin::Pow,
            "min" => Builtin::Variadic(Func2::Min),
            "max" => Builtin::Variadic(Func2::Max),
            _ => return None,
        })
    }

    /// Whether `n` arguments are accepted, and if not, the expected count in words.
    pub(crate) fn check_arity(self, n: usize) -> Result<(), String> {
        match self {
            Builtin::One(_) if n == 1 => Ok(()),
            Builtin::One(_) => Err("1".to_string()),
            Builtin::Two(_) | Builtin::Pow if n == 2 => Ok(()),
            Builtin::Two(_) | Builtin::Pow => Err("2".to_string()),
            Builtin::Variadic(_) if n >= 2 => Ok(()),
            Builtin::Variadic(_) => Err("at least 2".to_string()),
        }
    }
}

/// The sign of `x`: -1, 0 or 1, and NaN for NaN (unlike `f64::signum`, which gives 1 at 0).
#[inline]
pub(crate) fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else if x == 0.0 {
        0.0
    } else {
        f64::NAN
    }
}

/// The largest integer exponent that `pow` computes by repeated multiplication (`powi`); beyond it
/// `powf` is more accurate.
const MAX_POWI: f64 = 16.0;

/// The exponent `b` as an integer when `pow` uses `powi` for it.
#[inline]
pub(crate) fn small_int_exponent(b: f64) -> Option<i32> {
    if b.fract() == 0.0 && b.abs() <= MAX_POWI {
        Some(b as i32)
    } else {
        None
    }
}

/// `a^b`. Small integer exponents use `powi` (exact squaring, sensible for negative bases); the
/// others `powf`, which also gives the real result for a negative base and an integer exponent.
#[inline]
pub(crate) fn pow(a: f64, b: f64) -> f64 {
    match small_int_exponent(b) {
        Some(2) => a * a,
        Some(n) => a.powi(n),
        None => a.powf(b),
    }
}

/// `min` that propagates NaN instead of ignoring it; on a tie it is the first argument.
#[inline]
pub(crate) fn min(a: f64, b: f64) -> f64 {
    if a <= b {
        a
    } else if b < a {
        b
    } else {
        f64::NAN
    }
}

/// `max` that propagates NaN instead of ignoring it; on a tie it is the first argument.
#[inline]
pub(crate) fn max(a: f64, b: f64) -> f64 {
    if a >= b {
        a
    } else if b > a {
        b
    } else {
        f64::NAN
    }
}

impl Func1 {
    /// The value at `a`.
    #[inline]
    pub(crate) fn apply(self, a: f64) -> f64 {
        match self {
            Func1::Sin => a.sin(),
            Func1::Cos => a.cos(),
            Func1::Tan => a.tan(),
            Func1::Asin => a.asin(),
            Func1::Acos => a.acos(),
            Func1::Atan => a.atan(),
            Func1::Sinh => a.sinh(),
            Func1::Cosh => a.cosh(),
            Func1::Tanh => a.tanh(),
            Func1::Exp => a.exp(),
            Func1::Log => a.ln(),
            Func1::Sqrt => a.sqrt(),
            Func1::Abs => a.abs(),
            Func1::Floor => a.floor(),
            Func1::Ceil => a.ceil(),
            Func1::Sign => sign(a),
        }
    }

    /// The derivative at `a`, given the value `v = self.apply(a)`. At the kinks: `abs' = sign`, and
    /// `floor`, `ceil` and `sign` have derivative 0 everywhere.
    #[inline]
    pub(crate) fn slope(self, a: f64, v: f64) -> f64 {
        match self {
            Func1::Sin => a.cos(),
            Func1::Cos => -a.sin(),
            Func1::Tan => 1.0 + v * v,
            Func1::Asin => 1.0 / (1.0 - a * a).sqrt(),
            Func1::Acos => -1.0 / (1.0 - a * a).sqrt(),
            Func1::Atan => 1.0 / (1.0 + a * a),
            Func1::Sinh => a.cosh(),
            Func1::Cosh => a.sinh(),
            Func1::Tanh => 1.0 - v * v,
            Func1::Exp => v,
            Func1::Log => 1.0 / a,
            Func1::Sqrt => 0.5 / v,
            Func1::Abs => sign(a),
            Func1::Floor | Func1::Ceil | Func1::Sign => 0.0,
        }
    }
}

impl Func2 {
    /// The value at `(a, b)`.
    #[inline]
    pub(crate) fn apply(self, a: f64, b: f64) -> f64 {
        match self {
            Func2::Atan2 => a.atan2(b),
            Func2::Min => min(a, b),
            Func2::Max => max(a, b),
        }
    }

    /// The partial derivatives with respect to `a` and `b`. `min` and `max` follow the argument
    /// they select (the first on a tie).
    #[inline]
    pub(crate) fn slopes(self, a: f64, b: f64) -> (f64, f64) {
        match self {
            Func2::Atan2 => {
                let r2 = a * a + b * b;
                (b / r2, -a / r2)
            }
            Func2::Min => {
                if a <= b {
                    (1.0, 0.0)
                } else {
                    (0.0, 1.0)
                }
            }
            Func2::Max => {
                if a >= b {
                    (1.0, 0.0)
                } else {
                    (0.0, 1.0)
                }
            }
        }
    }
}
