//! Timing of the filter QP: the fast path (`solve`) against the clarabel path (`solve_clarabel`)
//! on filter-sized problems with ACC-like scales, each with one constraint active.

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use hycbf::filter::qp::{solve, solve_clarabel, BoxQp, QpError, QpSolution, QpStatus};

struct Case {
    name: &'static str,
    u_nom: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    a: Vec<f64>,
    b: Vec<f64>,
    status: QpStatus,
}

fn cases() -> Vec<Case> {
    let acc = 4856.0;
    vec![
        // The ACC brake: 6.1e-4 u >= 1.2, then rows that hold with slack.
        Case {
            name: "m1_k1",
            u_nom: vec![0.0],
            lo: vec![-acc],
            hi: vec![acc],
            a: vec![6.1e-4],
            b: vec![1.2],
            status: QpStatus::Modified,
        },
        Case {
            name: "m1_k2",
            u_nom: vec![0.0],
            lo: vec![-acc],
            hi: vec![acc],
            a: vec![6.1e-4, -3e-4],
            b: vec![1.2, -2.0],
            status: QpStatus::Modified,
        },
        Case {
            name: "m1_k3",
            u_nom: vec![0.0],
            lo: vec![-acc],
            hi: vec![acc],
            a: vec![6.1e-4, -3e-4, 2e-3],
            b: vec![1.2, -2.0, -1.0],
            status: QpStatus::Modified,
        },
        Case {
            name: "m2_k2",
            u_nom: vec![0.0, 0.5],
            lo: vec![-acc, -1.0],
            hi: vec![acc, 1.0],
            a: vec![6e-4, 1e-4, 0.0, 50.0],
            b: vec![1.0, -20.0],
            status: QpStatus::Modified,
        },
        Case {
            name: "m2_k2_infeasible",
            u_nom: vec![0.0, 0.5],
            lo: vec![-acc, -1.0],
            hi: vec![acc, 1.0],
            a: vec![6e-4, 0.0, 0.0, 50.0],
            b: vec![10.0, 80.0],
            status: QpStatus::Infeasible,
        },
        // The worst case of the fast path: eight rows that cannot hold together, so that both
        // stages run and the enumerations are long.
        Case {
            name: "m3_k8_infeasible",
            u_nom: vec![0.3, -0.2, 0.1],
            lo: vec![-1.0; 3],
            hi: vec![1.0; 3],
            a: vec![
                1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 1.0, 1.0,
                1.0, -1.0, -1.0, -1.0,
            ],
            b: vec![0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 2.0, 2.0],
            status: QpStatus::Infeasible,
        },
        Case {
            name: "m3_k4",
            u_nom: vec![0.0, 0.0, 0.0],
            lo: vec![-2.0; 3],
            hi: vec![2.0; 3],
            a: vec![1.0, 1.0, 1.0, 1.0, -1.0, 0.0, 0.0, 1.0, -1.0, -1.0, 0.0, 0.0],
            b: vec![1.5, -3.0, -3.0, -3.0],
            status: QpStatus::Modified,
        },
    ]
}

fn bench_path(c: &mut Criterion, group: &str, f: fn(&BoxQp, &mut [f64]) -> Result<QpSolution, QpError>, only: &[&str]) {
    let mut g = c.benchmark_group(group);
    for case in cases().iter().filter(|c| only.is_empty() || only.contains(&c.name)) {
        let p = BoxQp { u_nom: &case.u_nom, lo: &case.lo, hi: &case.hi, a: &case.a, b: &case.b };
        let mut u = vec![0.0; case.u_nom.len()];
        // The bench times what it claims: the expected outcome, before timing.
        let solution = f(&p, &mut u).expect("bench problems are valid");
        assert_eq!(solution.status, case.status, "{}", case.name);
        g.bench_with_input(BenchmarkId::from_parameter(case.name), &p, |bench, p| {
            bench.iter(|| f(black_box(p), black_box(&mut u)))
        });
    }
    g.finish();
}

fn benches(c: &mut Criterion) {
    bench_path(c, "solve", solve, &[]);
    bench_path(c, "solve_clarabel", solve_clarabel, &["m1_k1", "m1_k2", "m1_k3", "m2_k2", "m2_k2_infeasible"]);
}

criterion_group!(qp, benches);
criterion_main!(qp);
