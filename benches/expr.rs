//! Evaluation cost of compiled expressions: value only, and value with the exact gradient, on the
//! expressions the filter evaluates most (the ACC CBF and dynamics, a Dubins-like obstacle CBF).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use hycbf::expr::{Expr, Limits, Scope};

const ACC_PARAMS: &[(&str, f64)] = &[("m", 1650.0), ("g", 9.81), ("v0", 14.0), ("Th", 1.8), ("cd", 0.3)];

fn cases() -> Vec<(&'static str, Expr, Vec<f64>)> {
    let acc = Scope { vars: &["p", "v", "d"], params: ACC_PARAMS };
    let dubins = Scope { vars: &["x", "y", "theta"], params: &[] };
    let limits = Limits::default();
    let compile = |src: &str, scope: &Scope| match Expr::compile(src, scope, &limits) {
        Ok(e) => e,
        Err(e) => panic!("{src}: {e}"),
    };
    vec![
        ("acc_cbf", compile("d - Th*v - (v0 - v)^2/(2*cd*g)", &acc), vec![50.0, 20.0, 80.0]),
        ("acc_drag", compile("-(0.3 + 15*v + 0.75*v^2)/m", &acc), vec![50.0, 20.0, 80.0]),
        ("dubins_cbf", compile("sqrt((x-5)^2 + (y-5)^2) - 1.5", &dubins), vec![1.0, 2.0, 0.3]),
    ]
}

fn bench(c: &mut Criterion) {
    for (name, e, x) in cases() {
        let mut group = c.benchmark_group(name);
        group.bench_function("eval", |b| b.iter(|| e.eval(black_box(&x))));
        let mut grad = vec![0.0; e.n_vars()];
        group.bench_function("eval_grad", |b| b.iter(|| e.eval_grad(black_box(&x), black_box(&mut grad))));
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
