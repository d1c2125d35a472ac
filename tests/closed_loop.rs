//! Closed-loop safety on the paper's ACC case study, from the certified set: the switch-aware
//! filter never violates the constraint, never has an infeasible step and never switches outside
//! the safe switching set, while the local CBFs alone crash at the switch onto ice, and a global
//! CBF is safe but slower. `hycbf montecarlo` runs the same check at any size.

use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;

use hycbf::demo::acc_scenario;
use hycbf::montecarlo::{draw_cases, run, McConfig};
use hycbf::simulate::Controller;
use hycbf::wire::{self, ControllerDoc};
use hycbf::{synthesize, Automaton, SafetyFilter, Synthesis};

fn acc() -> &'static (Automaton, Synthesis) {
    static CELL: OnceLock<(Automaton, Synthesis)> = OnceLock::new();
    CELL.get_or_init(|| {
        let aut = Automaton::from_json(hycbf::examples::ACC.as_bytes()).unwrap();
        let syn = synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
        (aut, syn)
    })
}

fn filter() -> SafetyFilter {
    let (aut, syn) = acc();
    SafetyFilter::new(aut.clone(), syn)
}

#[test]
fn acc_report_certifies_the_switch_and_theorem2() {
    let (_, syn) = acc();
    let r = &syn.report;
    println!("{}", serde_json::to_string_pretty(r).unwrap());
    let t = &r.transitions[0];
    assert!(t.unsafe_switching.count > 0, "dry ∩ guard must contain states outside C_ice");
    assert!(t.refined.count < r.modes[0].local.count, "refinement must shrink C_dry");
    assert!(t.back_unsafe.count > 0);
    let th = &r.theorem2;
    assert!(th.guard_invariant.iter().all(|g| g.holds && g.unsafe_nodes_inside == 0), "{:?}", th.guard_invariant);
    assert!(th.nonempty_safe_sets.iter().all(|c| c.holds));
    assert!(th.switching.iter().all(|c| c.holds));
    for c in &th.control_feasibility {
        assert!(c.cells_checked > 0 && c.checked > 0, "{c:?}");
        assert_eq!((c.infeasible, c.cells_failed), (0, 0), "condition 3 fails in {}: {c:?}", c.mode);
    }
    assert!(th.holds);
    assert_eq!(t.solve.stop, "converged", "{}", t.solve.reason);
}

#[test]
fn acc_switch_unaware_violates_and_switch_aware_does_not() {
    let f = filter();
    let unaware = wire::simulate(&f, &acc_scenario(ControllerDoc::SwitchUnaware)).unwrap();
    let aware = wire::simulate(&f, &acc_scenario(ControllerDoc::SwitchAware)).unwrap();
    let global = wire::simulate(&f, &acc_scenario(ControllerDoc::Global)).unwrap();
    for (name, r) in [("unaware", &unaware), ("aware", &aware), ("global", &global)] {
        println!(
            "{name}: min c {:?} violated {} infeasible {} switches {:?} t {} stopped {}",
            r.metrics.min_constraint,
            r.metrics.violated,
            r.metrics.infeasible_steps,
            r.switches,
            r.metrics.t_final,
            r.metrics.stopped
        );
    }
    assert!(unaware.metrics.violated, "switch-unaware must violate d - Th*v >= 0 on ice");
    assert_eq!(unaware.switches.len(), 1);
    assert!(!unaware.switches[0].in_safe_switching_set);
    assert!(!aware.metrics.violated, "switch-aware must stay safe");
    assert_eq!(aware.metrics.infeasible_steps, 0, "the switch-aware QP must stay feasible from the certified set");
    assert_eq!(aware.switches.len(), 1);
    assert!(aware.switches[0].in_safe_switching_set, "switch-aware must land in S: {:?}", aware.switches[0]);
    assert!(!global.metrics.violated);
    assert!(aware.metrics.stopped && global.metrics.stopped);
    assert!(global.metrics.t_final > aware.metrics.t_final, "global must reach the goal later");
}

#[test]
fn acc_monte_carlo_from_the_certified_set() {
    let f = filter();
    let cfg = McConfig { mode: 0, samples: 400, seed: 7, dt: 0.05, t_end: 20.0, stop: None };
    let cases = draw_cases(&f, &cfg);
    assert_eq!(cases.len(), 400);
    let aware = run(&f, &cfg, &cases, Controller::SwitchAware);
    let unaware = run(&f, &cfg, &cases, Controller::SwitchUnaware);
    println!("switch-aware:   {aware:?}");
    println!("switch-unaware: {unaware:?}");
    assert_eq!(aware.runs, 400);
    assert_eq!(aware.violated, 0, "switch-aware violated the constraint");
    assert_eq!(aware.infeasible_steps, 0, "switch-aware had infeasible steps");
    assert_eq!(aware.switched_outside_safe, 0, "switch-aware switched outside S");
    assert!(aware.chatter_share() < 1e-3, "chatter share {}", aware.chatter_share());
    assert!(aware.switches > 200, "most runs must reach the ice");
    assert!(unaware.violated >= 10, "switch-unaware must violate on a measurable fraction");
    assert!(unaware.switched_outside_next >= 10);
}
