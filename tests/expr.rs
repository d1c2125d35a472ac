//! The expression compiler against its contract: the grammar and its precedence, name resolution,
//! every error kind with its position and token, robustness against hostile input, and exact
//! gradients (forward mode and symbolic) checked against finite differences.

use hycbf::expr::{Expr, ExprError, ExprErrorKind, Limits, Scope};
use proptest::prelude::*;

const VARS: &[&str] = &["x", "y", "z"];
const PARAMS: &[(&str, f64)] = &[("a", 2.0), ("b", 0.5), ("m", 1650.0), ("g", 9.81)];

fn scope() -> Scope<'static> {
    Scope { vars: VARS, params: PARAMS }
}

fn compile(src: &str) -> Expr {
    match Expr::compile(src, &scope(), &Limits::default()) {
        Ok(e) => e,
        Err(e) => panic!("`{src}` should compile: {e}"),
    }
}

fn compile_err(src: &str) -> ExprError {
    match Expr::compile(src, &scope(), &Limits::default()) {
        Ok(_) => panic!("`{src}` should not compile"),
        Err(e) => e,
    }
}

/// Proptest settings: `cases` cases, and no failure files (this file moves between crates).
fn config(cases: u32) -> ProptestConfig {
    ProptestConfig { cases, failure_persistence: None, ..ProptestConfig::default() }
}

/// Equal, both NaN, or within a relative 1e-15.
fn same(a: f64, b: f64) -> bool {
    a == b || (a.is_nan() && b.is_nan()) || (a - b).abs() <= 1e-15 * a.abs().max(b.abs())
}

// ---------------------------------------------------------------------------------------------
// Evaluation

#[test]
fn evaluation_table_precedence_associativity_functions_and_names() {
    use std::f64::consts::{E, PI};
    let (x, y, z) = (0.7, -1.3, 2.5);
    let cases: &[(&str, f64)] = &[
        // Numbers.
        ("3", 3.0),
        ("2.5", 2.5),
        (".5", 0.5),
        ("1e-3", 1e-3),
        ("2.", 2.0),
        ("2.5E+2", 250.0),
        ("1e-400", 0.0),
        // Precedence and associativity.
        ("1 + 2 * 3", 7.0),
        ("(1 + 2) * 3", 9.0),
        ("2 * 3 ^ 2", 18.0),
        ("2 ^ 3 ^ 2", 512.0),
        ("x - y - z", x - y - z),
        ("x / y / z", x / y / z),
        ("x - y + z", x - y + z),
        ("x / y * z", x / y * z),
        ("-x^2", -(x * x)),
        ("(-x)^2", x * x),
        ("-2^2", -4.0),
        ("2^-1", 0.5),
        ("2^-x^2", 2f64.powf(-(x * x))),
        ("-x*y", -x * y),
        ("2*-x", -2.0 * x),
        ("x--y", x + y),
        ("--x", x),
        ("+x", x),
        ("-+-x", x),
        ("x^y^2", x.powf(y * y)),
        (" \t1 +\n 2 ", 3.0),
        // Every function.
        ("sin(x)", x.sin()),
        ("cos(x)", x.cos()),
        ("tan(x)", x.tan()),
        ("asin(x)", x.asin()),
        ("acos(x)", x.acos()),
        ("atan(y)", y.atan()),
        ("atan2(y, x)", y.atan2(x)),
        ("atan2(1, -1)", 0.75 * PI),
        ("sinh(y)", y.sinh()),
        ("cosh(y)", y.cosh()),
        ("tanh(y)", y.tanh()),
        ("exp(z)", z.exp()),
        ("log(z)", z.ln()),
        ("log(exp(1))", 1.0),
        ("exp(1)", E),
        ("sqrt(z)", z.sqrt()),
        ("sqrt(16)", 4.0),
        ("abs(y)", 1.3),
        ("min(x, y)", y),
        ("min(z, x, y)", y),
        ("max(x, y)", x),
        ("max(y, z, x)", z),
        ("pow(z, 3)", z * z * z),
        ("pow(2, 10)", 1024.0),
        ("pow(z, x)", z.powf(x)),
        ("floor(y)", -2.0),
        ("ceil(y)", -1.0),
        ("sign(y)", -1.0),
        ("sign(z)", 1.0),
        ("sign(x - x)", 0.0),
        ("pi", PI),
        ("2*pi*x", 2.0 * PI * x),
        // Parameters are folded in; negative bases with integer exponents are real.
        ("a*x + b", 2.0 * x + 0.5),
        ("m*g", 1650.0 * 9.81),
        ("y^2", y * y),
        ("y^3", y * y * y),
        ("y^-2", 1.0 / (y * y)),
        ("y^40", y.powf(40.0)),
        ("(-8)^(1/3)", f64::NAN),
    ];
    for &(src, want) in cases {
        let got = compile(src).eval(&[x, y, z]);
        assert!(same(got, want), "`{src}` gave {got}, expected {want}");
    }
}

#[test]
fn folded_constants_equal_what_the_tape_computes() {
    // The same function once on variables and once with the values folded in as literals.
    let (x, y) = (0.3, 1.7);
    for body in ["sin(x)*y", "atan2(x, y)", "x^y", "y^7", "x/y - y", "min(x, y)", "sqrt(x + y)", "tanh(x)^3"] {
        let on_vars = compile(body).eval(&[x, y, 0.0]);
        let literal = body.replace('x', &format!("({x})")).replace('y', &format!("({y})"));
        let folded = compile(&literal);
        assert_eq!(folded.constant_value(), Some(on_vars), "`{literal}`");
    }
}

#[test]
fn names_resolve_to_variables_then_parameters_then_pi() {
    let s = Scope { vars: &["pi", "a"], params: &[("a", 10.0), ("k", 4.0)] };
    let e = Expr::compile("pi + a + k", &s, &Limits::default()).unwrap();
    assert_eq!(e.eval(&[1.0, 2.0]), 7.0);
    assert!(e.depends_on(0) && e.depends_on(1));
}

#[test]
fn constant_value_depends_on_and_metadata() {
    let e = compile("m*g*b + 0*x");
    assert_eq!(e.constant_value(), Some(1650.0 * 9.81 * 0.5));
    assert!(!e.depends_on(0) && !e.depends_on(1) && !e.depends_on(3));
    let e = compile("x*y + 1");
    assert_eq!(e.constant_value(), None);
    assert!(e.depends_on(0) && e.depends_on(1) && !e.depends_on(2));
    assert_eq!(e.n_vars(), 3);
    assert_eq!(e.source(), "x*y + 1");
    // floor has derivative 0 but its value still reads x.
    assert!(compile("floor(x)").depends_on(0));
    // A bare variable and a bare number need no instructions.
    assert_eq!(compile("y").eval(&[1.0, 2.0, 3.0]), 2.0);
    assert_eq!(compile("y").tape_len(), 0);
}

#[test]
fn short_inputs_read_missing_variables_as_nan() {
    let e = compile("x + z");
    assert!(e.eval(&[1.0]).is_nan());
    assert_eq!(e.eval(&[1.0, 2.0, 3.0, 99.0]), 4.0);
}

#[test]
fn expressions_are_send_sync_and_evaluate_in_parallel() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Expr>();
    let e = compile("sin(x)*exp(y) - z^2");
    let want: Vec<f64> = (0..4).map(|t| e.eval(&[t as f64, 0.5, 1.0])).collect();
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..4)
            .map(|t| {
                let e = &e;
                s.spawn(move || {
                    let mut g = [0.0; 3];
                    (0..1000).map(|_| e.eval_grad(&[t as f64, 0.5, 1.0], &mut g)).last().unwrap()
                })
            })
            .collect();
        for (t, h) in handles.into_iter().enumerate() {
            assert_eq!(h.join().unwrap(), want[t]);
        }
    });
}

// ---------------------------------------------------------------------------------------------
// Errors

#[test]
fn error_table_kind_position_and_token() {
    use ExprErrorKind::*;
    let long = "x+".repeat(3000);
    let arity = |e: &str, f| WrongArity { expected: e.to_string(), found: f };
    let cases: Vec<(&str, ExprErrorKind, usize, &str)> = vec![
        ("", Empty, 0, ""),
        ("  \t ", Empty, 0, ""),
        ("x +", UnexpectedEnd, 3, ""),
        ("-", UnexpectedEnd, 1, ""),
        ("(x", UnexpectedEnd, 2, "("),
        ("sin(x", UnexpectedEnd, 5, "("),
        ("min(x, ", UnexpectedEnd, 7, ""),
        ("x + w", UnknownName, 4, "w"),
        ("u * 2", UnknownName, 0, "u"),
        ("sin + 1", UnknownName, 0, "sin"),
        ("foo(x)", UnknownFunction, 0, "foo"),
        ("2 * x(3)", UnknownFunction, 4, "x"),
        ("1e", BadNumber, 0, "1e"),
        ("1e+", BadNumber, 0, "1e+"),
        ("x * 1e-)", BadNumber, 4, "1e-"),
        ("1e400", BadNumber, 0, "1e400"),
        ("1.2.3", BadNumber, 0, "1.2.3"),
        (".", BadNumber, 0, "."),
        ("atan2(x)", arity("2", 1), 0, "atan2"),
        ("pow(x, 2, 3)", arity("2", 3), 0, "pow"),
        ("1 + sin(x, y)", arity("1", 2), 4, "sin"),
        ("min(x)", arity("at least 2", 1), 0, "min"),
        ("sin()", arity("1", 0), 0, "sin"),
        ("x + y)", UnexpectedToken, 5, ")"),
        ("(x + y))", UnexpectedToken, 7, ")"),
        ("x y", UnexpectedToken, 2, "y"),
        ("2x", UnexpectedToken, 1, "x"),
        ("2 (x)", UnexpectedToken, 2, "("),
        ("x $ y", UnexpectedToken, 2, "$"),
        ("x, y", UnexpectedToken, 1, ","),
        ("* x", UnexpectedToken, 0, "*"),
        ("x ^ * y", UnexpectedToken, 4, "*"),
        ("()", UnexpectedToken, 1, ")"),
        ("sin(x,)", UnexpectedToken, 6, ")"),
        ("(x, y)", UnexpectedToken, 2, ","),
        ("é + x", UnexpectedToken, 0, "é"),
        // Positions count characters, not bytes: two no-break spaces before the name.
        ("\u{a0}\u{a0}w", UnknownName, 2, "w"),
        ("x + é", UnexpectedToken, 4, "é"),
        (long.as_str(), TooLong { max: 4096 }, 4096, ""),
    ];
    for (src, kind, pos, token) in cases {
        let e = compile_err(src);
        let shown = if src.len() > 40 { &src[..40] } else { src };
        assert_eq!((&e.kind, e.pos, e.token.as_str()), (&kind, pos, token), "`{shown}`: {e}");
    }
}

#[test]
fn error_messages_read_as_documented() {
    assert_eq!(compile_err("x + w").to_string(), "unknown name `w` at position 4");
    assert_eq!(compile_err("(x + y))").to_string(), "unexpected `)` at position 7");
    assert_eq!(compile_err("atan2(x)").to_string(), "`atan2` takes 2 arguments, found 1 at position 0");
    assert_eq!(compile_err("sin(x, y)").to_string(), "`sin` takes 1 argument, found 2 at position 0");
    let deep = format!("{}x{}", "(".repeat(101), ")".repeat(101));
    assert_eq!(compile_err(&deep).to_string(), "expression nests deeper than 100 levels");
    assert!(compile_err("1e400").to_string().contains("too large"));
    assert!(compile_err("sin + 1").to_string().contains("is a function"));
    assert!(compile_err("(x").to_string().contains("still open"));
}

#[test]
fn depth_limit_counts_parentheses_calls_unary_and_pending_operators() {
    use ExprErrorKind::TooDeep;
    let ok = |s: &str| assert!(Expr::compile(s, &scope(), &Limits::default()).is_ok(), "{s}");
    ok(&format!("{}x{}", "(".repeat(100), ")".repeat(100)));
    ok(&format!("{}x", "-".repeat(100)));
    ok(&format!("{}x", "x^".repeat(100)));
    let cases = [
        (format!("{}x{}", "(".repeat(101), ")".repeat(101)), 100, "("),
        (format!("{}x{}", "sin(".repeat(101), ")".repeat(101)), 400, "sin"),
        (format!("{}x", "-".repeat(101)), 100, "-"),
        (format!("{}x", "x^".repeat(101)), 201, "^"),
    ];
    for (src, pos, token) in cases {
        let e = compile_err(&src);
        assert_eq!((e.kind, e.pos, e.token.as_str()), (TooDeep { max: 100 }, pos, token), "{}", &src[..20]);
    }
    // Left-associative chains do not nest, however long.
    ok(&format!("{}x", "x*y^2+".repeat(600)));
    ok(&format!("{}x", "x+".repeat(1500)));
}

#[test]
fn hostile_sizes_fail_cleanly_without_overflowing_the_stack() {
    let unlimited_len = Limits { max_len: usize::MAX, max_depth: 100 };
    for src in [
        format!("{}x{}", "(".repeat(100_000), ")".repeat(100_000)),
        format!("{}x", "-".repeat(100_000)),
        format!("{}x", "x^".repeat(100_000)),
        "sin(".repeat(100_000),
    ] {
        let e = Expr::compile(&src, &scope(), &unlimited_len).unwrap_err();
        assert_eq!(e.kind, ExprErrorKind::TooDeep { max: 100 });
    }
    let megabyte = "x".repeat(1 << 20);
    let e = Expr::compile(&megabyte, &scope(), &Limits::default()).unwrap_err();
    assert_eq!(e.kind, ExprErrorKind::TooLong { max: 4096 });
}

#[test]
fn lifting_the_depth_limit_still_never_recurses() {
    // Every stage is a loop, so even 20k levels of nesting parse, evaluate and differentiate.
    let open = Limits { max_len: usize::MAX, max_depth: usize::MAX };
    let parens = format!("{}x{}", "(".repeat(20_000), ")".repeat(20_000));
    assert_eq!(Expr::compile(&parens, &scope(), &open).unwrap().eval(&[3.0, 0.0, 0.0]), 3.0);
    let negs = format!("{}x", "-".repeat(20_001));
    assert_eq!(Expr::compile(&negs, &scope(), &open).unwrap().eval(&[3.0, 0.0, 0.0]), -3.0);
    let sines = format!("{}x{}", "sin(".repeat(20_000), ")".repeat(20_000));
    let e = Expr::compile(&sines, &scope(), &open).unwrap();
    let d = e.derivative(0).derivative(0);
    let (v, mut g) = (e.eval(&[0.5, 0.0, 0.0]), [0.0; 3]);
    assert!(v.is_finite() && d.eval(&[0.5, 0.0, 0.0]).is_finite());
    assert_eq!(e.eval_grad(&[0.5, 0.0, 0.0], &mut g), v);
    assert!(g[0] > 0.0 && g[0] < 1.0);
}

proptest! {
    #![proptest_config(config(3000))]

    #[test]
    fn compile_never_panics_on_token_soup(
        parts in prop::collection::vec(
            prop::sample::select(vec![
                "x", "y", "w", "a", "pi", "sin", "atan2", "min", "pow", "(", ")", ",", "+", "-",
                "*", "/", "^", "2", ".5", "1e", "1e400", "3.", " ", "é", "$", "((", "))",
            ]),
            0..40,
        )
    ) {
        let src: String = parts.concat();
        let limits = Limits { max_len: 4096, max_depth: 8 };
        if let Ok(e) = Expr::compile(&src, &scope(), &limits) {
            let mut g = [0.0; 3];
            let v = e.eval_grad(&[0.5, -0.5, 1.5], &mut g);
            prop_assert!(same(v, e.eval(&[0.5, -0.5, 1.5])));
            let _ = e.derivative(0).eval(&[0.5, -0.5, 1.5]);
        }
    }

    #[test]
    fn compile_never_panics_on_byte_soup(bytes in prop::collection::vec(any::<u8>(), 0..200)) {
        let src = String::from_utf8_lossy(&bytes);
        let _ = Expr::compile(&src, &scope(), &Limits { max_len: 100, max_depth: 5 });
    }

    #[test]
    fn compile_never_panics_on_printable_strings(src in "[ -~]{0,60}") {
        if let Err(e) = Expr::compile(&src, &scope(), &Limits::default()) {
            // The position points into the source (or just past its end).
            prop_assert!(e.pos <= src.chars().count());
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Gradients

/// The value and gradient from `eval_grad`, and the gradient from the symbolic partials.
fn both_gradients(e: &Expr, x: &[f64; 3]) -> (f64, [f64; 3], [f64; 3]) {
    let mut g = [f64::NAN; 3];
    let v = e.eval_grad(x, &mut g);
    let s = [0, 1, 2].map(|i| e.derivative(i).eval(x));
    (v, g, s)
}

#[test]
fn gradients_at_kinks_and_special_points() {
    let cases: &[(&str, [f64; 3], [f64; 3])] = &[
        // A negative base with a constant integer exponent differentiates as n x^(n-1).
        ("x^2", [-3.0, 0.0, 0.0], [-6.0, 0.0, 0.0]),
        ("x^3", [-2.0, 0.0, 0.0], [12.0, 0.0, 0.0]),
        ("pow(x, 2)", [-3.0, 0.0, 0.0], [-6.0, 0.0, 0.0]),
        ("x^-1", [-2.0, 0.0, 0.0], [-0.25, 0.0, 0.0]),
        ("(x - 5)^2 + (y - 5)^2", [4.0, 7.0, 0.0], [-2.0, 4.0, 0.0]),
        // abs' = sign, so 0 at 0.
        ("abs(x)", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
        ("abs(x)", [-2.0, 0.0, 0.0], [-1.0, 0.0, 0.0]),
        // min and max follow the selected argument, the first on a tie.
        ("min(x, 2*y)", [1.0, 3.0, 0.0], [1.0, 0.0, 0.0]),
        ("min(x, 2*y)", [9.0, 3.0, 0.0], [0.0, 2.0, 0.0]),
        ("min(x, 2*y)", [6.0, 3.0, 0.0], [1.0, 0.0, 0.0]),
        ("max(x, 2*y)", [6.0, 3.0, 0.0], [1.0, 0.0, 0.0]),
        ("max(x, 2*y, 3*z)", [1.0, 1.0, 1.0], [0.0, 0.0, 3.0]),
        // Piecewise-constant functions have derivative 0.
        ("floor(x) + ceil(y) + sign(z)", [1.5, 2.5, 0.0], [0.0, 0.0, 0.0]),
        ("x*floor(y)", [3.0, 2.5, 0.0], [2.0, 0.0, 0.0]),
        // The general power rule, and an exponent that does not depend on x leaves d/dx clean.
        ("x^y", [2.0, 3.0, 0.0], [12.0, 8.0 * 2f64.ln(), 0.0]),
        ("2^x", [3.0, 0.0, 0.0], [8.0 * 2f64.ln(), 0.0, 0.0]),
        ("x^(y^2)", [-2.0, 1.0, 0.0], [1.0, f64::NAN, 0.0]),
        ("atan2(y, x)", [1.0, 1.0, 0.0], [-0.5, 0.5, 0.0]),
        ("sqrt(x^2 + y^2)", [3.0, 4.0, 0.0], [0.6, 0.8, 0.0]),
        // An infinite local slope stays in its own direction: d/dx is exactly 1 here.
        ("sqrt(y) + x", [1.0, 0.0, 0.0], [1.0, f64::INFINITY, 0.0]),
        ("x*sqrt(y)", [2.0, 0.0, 0.0], [0.0, f64::INFINITY, 0.0]),
        ("log(x) + exp(y) + tanh(z)", [2.0, 0.0, 0.0], [0.5, 1.0, 1.0]),
        ("asin(x) + acos(y)", [0.6, 0.8, 0.0], [1.25, -1.0 / 0.6, 0.0]),
        ("tan(x) + sinh(y) + cosh(z)", [0.0, 0.0, 0.0], [1.0, 1.0, 0.0]),
    ];
    for (src, x, want) in cases {
        let e = compile(src);
        let (_, g, s) = both_gradients(&e, x);
        for i in 0..3 {
            assert!(
                same(g[i], want[i]) || (g[i] - want[i]).abs() < 1e-14,
                "{src} eval_grad d/dx{i}: {} vs {}",
                g[i],
                want[i]
            );
            assert!(
                same(s[i], want[i]) || (s[i] - want[i]).abs() < 1e-14,
                "{src} derivative d/dx{i}: {} vs {}",
                s[i],
                want[i]
            );
        }
    }
}

#[test]
fn acc_cbf_gradient_matches_the_hand_derivation() {
    let s =
        Scope { vars: &["p", "v", "d"], params: &[("m", 1650.0), ("g", 9.81), ("v0", 14.0), ("Th", 1.8), ("cd", 0.3)] };
    let e = Expr::compile("d - Th*v - (v0 - v)^2/(2*cd*g)", &s, &Limits::default()).unwrap();
    let x = [50.0, 20.0, 80.0];
    let mut g = [f64::NAN; 3];
    let h = e.eval_grad(&x, &mut g);
    let cg2 = 2.0 * 0.3 * 9.81;
    assert_eq!(h, 80.0 - 1.8 * 20.0 - 36.0 / cg2);
    assert_eq!(g[0], 0.0);
    // dh/dv = -Th + 2 (v0 - v) / (2 cd g).
    assert!((g[1] - (-1.8 + 2.0 * (14.0 - 20.0) / cg2)).abs() < 1e-14, "{}", g[1]);
    assert_eq!(g[2], 1.0);
    assert!(!e.depends_on(0) && e.depends_on(1) && e.depends_on(2));
    assert_eq!(e.derivative(0).constant_value(), Some(0.0));
    assert_eq!(e.derivative(2).constant_value(), Some(1.0));
    assert_eq!(e.derivative(1).source(), "d(d - Th*v - (v0 - v)^2/(2*cd*g))/dv");
}

#[test]
fn symbolic_derivatives_are_simplified() {
    assert_eq!(compile("3*x + y").derivative(0).constant_value(), Some(3.0));
    assert_eq!(compile("3*x + y").derivative(1).constant_value(), Some(1.0));
    assert_eq!(compile("sin(y)*z").derivative(0).constant_value(), Some(0.0));
    assert_eq!(compile("x*y").derivative(0).tape_len(), 0);
    // d/dx x^3 = 3 x^2: a square and a multiply.
    let d = compile("x^3").derivative(0);
    assert_eq!(d.tape_len(), 2);
    assert_eq!(d.eval(&[2.0, 0.0, 0.0]), 12.0);
    // Second derivatives work on derivatives: d2/dx2 x^3 = 6x.
    let dd = d.derivative(0);
    assert_eq!(dd.eval(&[2.0, 0.0, 0.0]), 12.0);
    assert_eq!(dd.derivative(0).constant_value(), Some(6.0));
    // The partial of a min in a direction neither argument reads is exactly 0.
    assert_eq!(compile("min(x, y)").derivative(2).constant_value(), Some(0.0));
    // A derivative past the last variable is 0.
    assert_eq!(compile("x").derivative(7).constant_value(), Some(0.0));
}

/// A random expression over x, y, z, at most `depth` operations deep, that is smooth (and finite)
/// everywhere on `[-2, 2]^3`, as source text.
fn smooth_tree(depth: u32) -> BoxedStrategy<String> {
    let leaf = prop_oneof![
        prop::sample::select(vec!["x", "y", "z"]).prop_map(str::to_string),
        (-2.0..2.0f64).prop_map(|c| format!("({c:.3})")),
    ];
    if depth == 0 {
        return leaf.boxed();
    }
    let inner = smooth_tree(depth - 1);
    let pair = (inner.clone(), inner.clone());
    let ops = prop_oneof![
        3 => pair.clone().prop_map(|(a, b)| format!("({a} + {b})")),
        3 => pair.clone().prop_map(|(a, b)| format!("({a} - {b})")),
        3 => pair.clone().prop_map(|(a, b)| format!("{a} * {b}")),
        1 => inner.clone().prop_map(|a| format!("-{a}")),
        1 => inner.clone().prop_map(|a| format!("sin({a})")),
        1 => inner.clone().prop_map(|a| format!("cos({a})")),
        1 => inner.clone().prop_map(|a| format!("atan({a})")),
        1 => inner.clone().prop_map(|a| format!("tanh({a})")),
        1 => inner.clone().prop_map(|a| format!("exp(sin({a}))")),
        1 => inner.clone().prop_map(|a| format!("exp(tanh({a}))")),
        1 => inner.clone().prop_map(|a| format!("log(1 + ({a})^2)")),
        1 => inner.clone().prop_map(|a| format!("sqrt(1 + ({a})^2)")),
        3 => pair.clone().prop_map(|(a, b)| format!("{a} / (2 + sin({b}))")),
        1 => (inner.clone(), 2..5i32).prop_map(|(a, n)| format!("tanh({a})^{n}")),
        1 => (inner.clone(), 2..4i32).prop_map(|(a, n)| format!("pow(sin({a}), {n})")),
        1 => inner.clone().prop_map(|a| format!("({a})^2")),
        1 => inner.clone().prop_map(|a| format!("(2 + cos({a}))^-2")),
        3 => pair.clone().prop_map(|(a, b)| format!("atan2({a}, 2 + sin({b}))")),
        1 => inner.clone().prop_map(|a| format!("sinh(tanh({a}))")),
        1 => inner.clone().prop_map(|a| format!("cosh(sin({a}))")),
        1 => inner.clone().prop_map(|a| format!("asin(tanh({a})/2)")),
        1 => inner.clone().prop_map(|a| format!("acos(tanh({a})/2)")),
        1 => inner.clone().prop_map(|a| format!("tan(atan({a})/2)")),
        1 => inner.clone().prop_map(|a| format!("2^sin({a})")),
        3 => pair.prop_map(|(a, b)| format!("pow(2 + sin({a}), cos({b}))")),
    ];
    prop_oneof![1 => leaf, 6 => ops].boxed()
}

fn smooth_expr() -> BoxedStrategy<String> {
    smooth_tree(5)
}

/// The derivative along axis `i` by the fourth-order central difference.
fn central_difference(e: &Expr, x: &[f64; 3], i: usize) -> f64 {
    let h = 1e-4;
    let at = |k: f64| {
        let mut p = *x;
        p[i] += k * h;
        e.eval(&p)
    };
    (at(-2.0) - 8.0 * at(-1.0) + 8.0 * at(1.0) - at(2.0)) / (12.0 * h)
}

proptest! {
    #![proptest_config(config(3000))]

    #[test]
    fn exact_gradients_match_finite_differences_and_each_other(
        src in smooth_expr(),
        x in prop::array::uniform3(-2.0..2.0f64),
    ) {
        let e = compile(&src);
        let (v, g, s) = both_gradients(&e, &x);
        prop_assert!(v.is_finite(), "{src}: value {v}");
        prop_assert!(same(v, e.eval(&x)), "{src}: eval_grad value differs from eval");
        for i in 0..3 {
            let fd = central_difference(&e, &x, i);
            let tol = 1e-6 * g[i].abs().max(1.0);
            let at = format!("{src} at {x:?}, d/dx{i}");
            prop_assert!((g[i] - fd).abs() <= tol, "{at}: eval_grad {} but fd {fd}", g[i]);
            prop_assert!((s[i] - fd).abs() <= tol, "{at}: derivative {} but fd {fd}", s[i]);
            prop_assert!((s[i] - g[i]).abs() <= 1e-12 * g[i].abs().max(1.0),
                "{src} at {x:?}: derivative {} vs eval_grad {}", s[i], g[i]);
            prop_assert_eq!(e.depends_on(i) || g[i] == 0.0, true);
        }
    }

    #[test]
    fn folding_a_parameter_gives_what_the_tape_gives(
        src in smooth_expr(),
        x in prop::array::uniform3(-2.0..2.0f64),
    ) {
        let on_tape = compile(&src).eval(&x);
        let params = [("x", x[0]), ("y", x[1]), ("z", x[2])];
        let constants = Scope { vars: &[], params: &params };
        let folded = Expr::compile(&src, &constants, &Limits::default()).unwrap();
        prop_assert_eq!(folded.constant_value(), Some(on_tape), "{}", src);
    }
}
