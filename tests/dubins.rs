//! Closed-loop safety on the paper's extended Dubins car: on wet ground the car cannot turn as
//! sharply, so local CBFs alone collide with the obstacle beyond the switch; the switch-aware
//! refined CBFs do not, and the computed global CBF (`global_cbf: {"refine": true}`: the set the
//! wet mode's weaker controls keep, valid in both modes) does not either. The full 50 x 50 x 41 x
//! 20 example takes about two minutes even in a release build, so it is `#[ignore]`d and run by
//! `cargo test --release --test dubins -- --ignored`.

use std::sync::atomic::AtomicBool;

use hycbf::demo::{dubins_scenario, DUBINS_SPEC};
use hycbf::wire::{self, ControllerDoc};
use hycbf::{synthesize, Automaton, SafetyFilter};

fn check(spec: &str) {
    let aut = Automaton::from_json(spec.as_bytes()).unwrap();
    let started = std::time::Instant::now();
    let syn = synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
    println!("synthesis of {:?}: {:.1} s", aut.grid.shape(), started.elapsed().as_secs_f64());
    println!("{}", serde_json::to_string(&syn.report).unwrap());
    let f = SafetyFilter::new(aut, &syn);
    let unaware = wire::simulate(&f, &dubins_scenario(ControllerDoc::SwitchUnaware)).unwrap();
    let aware = wire::simulate(&f, &dubins_scenario(ControllerDoc::SwitchAware)).unwrap();
    let global = wire::simulate(&f, &dubins_scenario(ControllerDoc::Global)).unwrap();
    for (name, r) in [("unaware", &unaware), ("aware", &aware), ("global", &global)] {
        println!("{name}: {:?} switches {:?}", r.metrics, r.switches);
    }
    assert!(f.has_global(), "the example computes its global CBF");
    // The global controller is safe in either mode. Its set is the wet mode's kernel (the same
    // drift, U_wet inside U_dry): the nodes where they differ lie on its zero level, a fraction of
    // a percent of the grid.
    assert!(!global.metrics.violated, "the global CBF must not collide");
    let (global_set, wet) = (syn.global.as_ref().unwrap(), &syn.modes[1].local);
    let differ = global_set.iter().zip(wet).filter(|(g, w)| (**g >= 0.0) != (**w >= 0.0)).count();
    println!("global vs wet's kernel: {differ} of {} nodes differ in sign", wet.len());
    assert!(differ * 200 < wet.len(), "{differ} nodes differ");
    println!(
        "switch-aware: stopped {} at {:.2} s; global: stopped {} at {:.2} s",
        aware.metrics.stopped, aware.metrics.t_final, global.metrics.stopped, global.metrics.t_final
    );
    assert_eq!(unaware.switches.len(), 1, "switch-unaware must enter the wet surface");
    assert!(unaware.metrics.violated, "switch-unaware must collide after entering the wet surface");
    let t_switch = unaware.switches[0].t;
    let first_hit = unaware
        .trajectory
        .t
        .iter()
        .zip(&unaware.trajectory.x)
        .find(|(_, x)| {
            (x[0] - 10.0).abs().max((x[1] - 5.0).abs()) < 1.0 || (x[0] - 5.0).abs().max((x[1] - 5.0).abs()) < 1.0
        })
        .map(|(t, _)| *t);
    assert!(first_hit.is_some_and(|t| t > t_switch), "the collision must come after the switch");
    assert!(!aware.metrics.violated, "switch-aware must not collide");
    assert!(!unaware.switches[0].in_safe_switching_set);
    assert!(aware.switches.iter().all(|s| s.in_safe_switching_set && s.h_next >= 0.0));
    assert!(aware.metrics.stopped, "switch-aware must still reach the goal");
}

#[test]
#[ignore]
fn dubins_full_grid_switch_aware_avoids_the_wet_collision() {
    check(DUBINS_SPEC);
}
