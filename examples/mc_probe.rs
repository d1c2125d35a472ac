use hycbf::montecarlo::{draw_cases, McConfig};
use hycbf::simulate::{simulate, Controller, Simulation};
use std::sync::atomic::AtomicBool;
fn main() {
    let path = std::env::args().nth(1).unwrap();
    let n: usize = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(400);
    let dt: f64 = std::env::args().nth(3).map(|s| s.parse().unwrap()).unwrap_or(0.05);
    let t_end: f64 = std::env::args().nth(4).map(|s| s.parse().unwrap()).unwrap_or(20.0);
    let aut = hycbf::Automaton::from_json(&std::fs::read(&path).unwrap()).unwrap();
    let syn = hycbf::synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
    eprintln!("{}", serde_json::to_string(&syn.report.theorem2).unwrap());
    let f = hycbf::SafetyFilter::new(aut.clone(), &syn);
    let cfg = McConfig { mode: 0, samples: n, seed: 7, dt, t_end, stop: None };
    let cases = draw_cases(&f, &cfg);
    let st = hycbf::montecarlo::run(&f, &cfg, &cases, Controller::SwitchAware);
    println!("{st:?}");
    let mut shown = 0;
    for (x, nominal) in &cases {
        let sim = Simulation {
            mode: 0,
            state: x.clone(),
            controller: Controller::SwitchAware,
            nominal: nominal.clone(),
            dt,
            t_end,
            stop: None,
        };
        let t = simulate(&f, &sim).unwrap();
        if t.metrics.infeasible_steps == 0 && !t.metrics.violated && t.switches.iter().all(|s| s.in_safe_switching_set)
        {
            continue;
        }
        let mut out = hycbf::filter::FilterOutput::with_controls(aut.controls.len());
        for k in 0..t.t.len() {
            let q = hycbf::filter::Query {
                mode: t.mode[k],
                state: &t.x[k],
                u_nom: &t.u_nom[k],
                next: None,
                choice: hycbf::CbfChoice::SwitchAware,
            };
            f.filter(&q, &mut out).unwrap();
            let c = aut.modes[t.mode[k]].constraint.as_ref().map(|c| c.eval(&t.x[k])).unwrap_or(1.0);
            if out.status == hycbf::filter::qp::QpStatus::Infeasible || c < 0.0 {
                println!(
                    "  mode {} t={:.2} x={:?} h={:.4} viol={:.4} c={:.4}",
                    t.mode[k],
                    t.t[k],
                    t.x[k].iter().map(|v| (v * 100.0).round() / 100.0).collect::<Vec<_>>(),
                    out.constraints[0].h,
                    out.max_violation,
                    c
                );
            }
        }
        for s in &t.switches {
            if !s.in_safe_switching_set {
                println!("  switch outside S at {:?} h_next {:.4}", s.state, s.h_next);
            }
        }
        shown += 1;
        if shown > 12 {
            break;
        }
    }
}
