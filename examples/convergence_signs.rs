//! Signs at convergence against a run to the horizon: `cargo run --release --example
//! convergence_signs -- SPEC.json` synthesises SPEC twice, stopping on convergence and not, and
//! prints how many grid points of each refined grid differ in sign, and where each solve stopped.
use std::sync::atomic::AtomicBool;
fn main() {
    let path = std::env::args().nth(1).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let a1 = hycbf::Automaton::from_json(v.to_string().as_bytes()).unwrap();
    v["solver"]["stop_on_convergence"] = serde_json::json!(false);
    let a2 = hycbf::Automaton::from_json(v.to_string().as_bytes()).unwrap();
    let s1 = hycbf::synthesize(&a1, &|_| {}, &AtomicBool::new(false)).unwrap();
    let s2 = hycbf::synthesize(&a2, &|_| {}, &AtomicBool::new(false)).unwrap();
    for (k, (t1, t2)) in s1.transitions.iter().zip(&s2.transitions).enumerate() {
        let diff = t1.refined.iter().zip(&t2.refined).filter(|(a, b)| (**a >= 0.0) != (**b >= 0.0)).count();
        println!(
            "transition {k}: sign differences {diff} of {}; stop {} at {:.2}s vs {:.2}s",
            t1.refined.len(),
            s1.report.transitions[k].solve.stop,
            s1.report.transitions[k].solve.time_reached,
            s2.report.transitions[k].solve.time_reached
        );
    }
    for (q, (m1, m2)) in s1.modes.iter().zip(&s2.modes).enumerate() {
        let diff = m1.local.iter().zip(&m2.local).filter(|(a, b)| (**a >= 0.0) != (**b >= 0.0)).count();
        println!(
            "mode {q} local: sign differences {diff}; {:?}",
            s1.report.modes[q].refinement.as_ref().map(|r| (r.stop.clone(), r.time_reached))
        );
    }
    println!("{}", serde_json::to_string(&s1.report.theorem2).unwrap());
    println!("{:.1}s vs {:.1}s", s1.report.seconds, s2.report.seconds);
}
