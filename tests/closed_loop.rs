//! Closed-loop safety on the paper's ACC case study: local CBFs alone crash at the switch onto
//! ice, the switch-aware refined CBFs do not, and a global CBF is safe but slower.

use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;

use hycbf::demo::{acc_scenario, ACC_SPEC};
use hycbf::wire::{self, ControllerDoc};
use hycbf::{synthesize, Automaton, FilterConfig, SafetyFilter, Synthesis};

fn acc() -> &'static (Automaton, Synthesis) {
    static CELL: OnceLock<(Automaton, Synthesis)> = OnceLock::new();
    CELL.get_or_init(|| {
        let aut = Automaton::from_json(ACC_SPEC.as_bytes()).unwrap();
        let syn = synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
        (aut, syn)
    })
}

fn filter(config: FilterConfig) -> SafetyFilter {
    let (aut, syn) = acc();
    SafetyFilter::new(aut.clone(), syn, config)
}

#[test]
fn acc_report_shows_the_unsafe_switching_set_and_theorem2() {
    let (_, syn) = acc();
    let r = &syn.report;
    println!("{}", serde_json::to_string_pretty(r).unwrap());
    let t = &r.transitions[0];
    assert!(t.unsafe_switching.count > 0, "dry ∩ guard must contain states outside C_ice");
    assert!(t.refined.count < r.modes[0].local.count, "refinement must shrink C_dry");
    assert!(t.back_unsafe.count > 0);
    assert!(r.theorem2.nonempty_safe_sets.iter().all(|c| c.holds));
    assert!(r.theorem2.switching.iter().all(|c| c.holds));
}

#[test]
fn acc_switch_unaware_violates_and_switch_aware_does_not() {
    let f = filter(FilterConfig::default());
    let unaware = wire::simulate(&f, &acc_scenario(ControllerDoc::SwitchUnaware)).unwrap();
    let aware = wire::simulate(&f, &acc_scenario(ControllerDoc::SwitchAware)).unwrap();
    let global = wire::simulate(&f, &acc_scenario(ControllerDoc::Global)).unwrap();
    for (name, r) in [("unaware", &unaware), ("aware", &aware), ("global", &global)] {
        println!(
            "{name}: min c {:?} violated {} switches {:?} t {} stopped {}",
            r.metrics.min_constraint, r.metrics.violated, r.switches, r.metrics.t_final, r.metrics.stopped
        );
    }
    assert!(unaware.metrics.violated, "switch-unaware must violate d - Th*v >= 0 on ice");
    assert_eq!(unaware.switches.len(), 1);
    assert!(!unaware.switches[0].in_safe_switching_set);
    assert!(!aware.metrics.violated, "switch-aware must stay safe");
    assert_eq!(aware.switches.len(), 1);
    assert!(aware.switches[0].h_next >= 0.0, "switch-aware must land in C_ice: {}", aware.switches[0].h_next);
    assert!(!global.metrics.violated);
    assert!(aware.metrics.stopped && global.metrics.stopped);
    assert!(global.metrics.t_final > aware.metrics.t_final, "global must reach the goal later");
}

#[test]
fn acc_monte_carlo_switch_aware_is_safe_and_unaware_is_not() {
    use hycbf::montecarlo::{draw_cases, run, McConfig};
    use hycbf::simulate::Controller;
    let f = filter(FilterConfig::default());
    let cfg = McConfig { mode: 0, samples: 1000, seed: 7, dt: 0.05, t_end: 20.0, stop: None };
    let cases = draw_cases(&f, &cfg);
    assert_eq!(cases.len(), 1000);
    let aware = run(&f, &cfg, &cases, Controller::SwitchAware);
    let unaware = run(&f, &cfg, &cases, Controller::SwitchUnaware);
    let bare = run(&filter(FilterConfig { grid_margin: false }), &cfg, &cases, Controller::SwitchAware);
    println!("switch-aware:   {aware:?}");
    println!("switch-unaware: {unaware:?}");
    println!("switch-aware without the grid margin: {bare:?}");
    let refined = f.barrier(2);
    let (_, syn) = acc();
    let kept = syn.transitions[0].refined.iter().filter(|&&v| v as f64 >= refined.delta).count();
    let all = syn.transitions[0].refined.iter().filter(|&&v| v >= 0.0).count();
    println!(
        "{}: delta = {:.3}, C*_dry nodes {all}, with h >= delta {kept} ({:.1}% lost)",
        refined.name,
        refined.delta,
        100.0 * (all - kept) as f64 / all as f64
    );
    assert_eq!(aware.runs, 1000);
    assert_eq!(aware.violated, 0, "switch-aware violated the constraint");
    assert_eq!(aware.switched_outside_next, 0, "switch-aware switched outside C_ice");
    assert!(aware.switches > 500, "most runs must reach the ice");
    assert!(unaware.violated >= 20, "switch-unaware must violate on a measurable fraction");
    assert!(unaware.switched_outside_next >= 20);
    // Without the margin, interpolation across the guard cell lets switches land outside C_ice.
    assert!(bare.switched_outside_next > 0 && bare.min_h_next < 0.0);
    assert!(refined.delta > 0.0 && kept < all);
}
