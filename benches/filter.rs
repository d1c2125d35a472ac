//! In-process latency of one safety-filter query on the 3-D ACC grids (docs/operations.md, "Benchmarks"):
//! one control, one to three switch-aware constraints, against the same QP solved by clarabel.

use std::sync::atomic::AtomicBool;

use criterion::{black_box, criterion_group, Criterion};
use hycbf::filter::qp::{self, BoxQp};
use hycbf::filter::{CbfChoice, FilterOutput, Query};
use hycbf::{synthesize, Automaton, SafetyFilter};
use hycbf_testkit::stats::percentile;
use serde_json::{json, Value};

/// The ACC example with up to three road surfaces after the dry one, so that a query in `dry`
/// carries one to three refined CBFs.
fn acc_with_surfaces(k: usize) -> SafetyFilter {
    let mut spec: Value = serde_json::from_str(hycbf::examples::ACC).unwrap();
    let ice = spec["modes"][1].clone();
    let surfaces = [("ice", "ci", "p - 100"), ("wet", "cw", "p - 60"), ("snow", "cs", "p - 80")];
    spec["params"]["cw"] = json!(0.2);
    spec["params"]["cs"] = json!(0.15);
    let mut modes = vec![spec["modes"][0].clone()];
    let mut transitions = Vec::new();
    for &(name, c, guard) in &surfaces[..k] {
        let mut m = ice.clone();
        m["name"] = json!(name);
        m["u_min"] = json!([format!("-{c}*m*g")]);
        m["u_max"] = json!([format!("{c}*m*g")]);
        m["cbf"] = json!(format!("d - Th*v - (v0 - v)^2/(2*{c}*g)"));
        modes.push(m);
        transitions.push(json!({"from": "dry", "to": name, "guard": guard}));
    }
    spec["modes"] = json!(modes);
    spec["transitions"] = json!(transitions);
    let aut = Automaton::from_json(spec.to_string().as_bytes()).unwrap();
    let syn = synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
    SafetyFilter::new(aut, &syn)
}

fn bench(c: &mut Criterion) {
    let state = [50.0, 24.0, 70.0];
    let u_nom = [3000.0];
    for k in 1..=3 {
        let f = acc_with_surfaces(k);
        let mut out = FilterOutput::with_controls(1);
        let q = Query { mode: 0, state: &state, u_nom: &u_nom, next: None, choice: CbfChoice::SwitchAware };
        f.filter(&q, &mut out).unwrap();
        assert_eq!(out.constraints.len(), k);
        c.bench_function(&format!("filter/acc_m1_constraints{k}"), |b| {
            b.iter(|| {
                f.filter(black_box(&q), &mut out).unwrap();
                black_box(out.u[0])
            })
        });
        // The same QP through clarabel (setup included), as a baseline.
        let a: Vec<f64> = out.constraints.iter().map(|c| c.lg_h[0]).collect();
        let b: Vec<f64> = out.constraints.iter().map(|c| -(c.lf_h + 5.0 * c.h)).collect();
        let mode = &f.automaton().modes[0];
        let p = BoxQp { u_nom: &u_nom, lo: &mode.u_min, hi: &mode.u_max, a: &a, b: &b };
        let mut u = [0.0];
        c.bench_function(&format!("clarabel_qp/acc_m1_constraints{k}"), |bch| {
            bch.iter(|| {
                qp::solve_clarabel(black_box(&p), &mut u).unwrap();
                black_box(u[0])
            })
        });
    }
}

/// Median and 99th percentile of single queries timed one by one (criterion reports means and
/// medians of batches, not tails).
fn percentiles() {
    let state = [50.0, 24.0, 70.0];
    let u_nom = [3000.0];
    for k in 1..=3 {
        let f = acc_with_surfaces(k);
        let mut out = FilterOutput::with_controls(1);
        let mut ns = Vec::with_capacity(200_000);
        for i in 0..200_000 {
            let s = [state[0] + (i % 40) as f64, state[1] + (i % 13) as f64 * 0.3, state[2]];
            let q = Query { mode: 0, state: &s, u_nom: &u_nom, next: None, choice: CbfChoice::SwitchAware };
            let t = std::time::Instant::now();
            f.filter(black_box(&q), &mut out).unwrap();
            ns.push(t.elapsed().as_nanos() as u64);
        }
        ns.sort_unstable();
        let at = |p: f64| percentile(&ns, p).expect("200,000 samples");
        println!(
            "filter/acc_m1_constraints{k} single queries: p50 {} ns, p99 {} ns, p99.9 {} ns",
            at(0.5),
            at(0.99),
            at(0.999)
        );
    }
}

criterion_group!(benches, bench);

fn main() {
    benches();
    percentiles();
    Criterion::default().configure_from_args().final_summary();
}
