//! Consecutive switches, cycles and reset maps against what is known exactly (docs/method.md,
//! "Checking the work"): a chain of brakes before a wall, under chained and paper semantics, and a
//! velocity reset into a weaker brake, each within one cell of its closed form (two and a half,
//! on the conservative side only, for the first-order scheme of `low`);
//! chained `C*_q` inside paper `C*_q` on random chains; and a cyclic automaton that ends in a
//! reported fixed point.
//!
//! Every refinement keeps what a brake of 80% of the mode's could keep (the control reserve), so
//! each closed form has every deceleration `a` replaced by `0.8 a`; the modes' own CBFs are
//! written with that brake too.

use std::sync::atomic::AtomicBool;

use hycbf::{synthesize, Automaton, Synthesis};
use proptest::prelude::*;

const ACCURACIES: [&str; 4] = ["low", "medium", "high", "very_high"];
/// The share of each brake that a refinement keeps (cert-state: the control reserve).
const KEPT: f64 = 0.8;
const WALL: f64 = 0.0;
/// Nodes per axis of the closed-form cases.
const POINTS: usize = 61;

/// A chain of double integrators `x' = v, v' = u, |u| <= a_i` before a wall at 0: mode `i`
/// switches to `i + 1` at `x >= s_i`, its velocity then multiplied by `rho_i`.
struct Brakes {
    brakes: Vec<f64>,
    switches: Vec<f64>,
    rho: Vec<f64>,
    semantics: &'static str,
    accuracy: &'static str,
    points: [usize; 2],
    lo: [f64; 2],
    hi: [f64; 2],
}

impl Brakes {
    fn spec(&self) -> String {
        let modes: Vec<String> = self
            .brakes
            .iter()
            .enumerate()
            .map(|(i, a)| {
                format!(
                    r#"{{"name": "m{i}", "f": ["v", "0"], "g": [["0"], ["1"]], "u_min": [-{a}], "u_max": [{a}],
                        "cbf": "{WALL} - x - v^2/(2*{KEPT}*{a})", "constraint": "{WALL} - x"}}"#
                )
            })
            .collect();
        let transitions: Vec<String> = self
            .switches
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let reset = if self.rho[i] == 1.0 {
                    String::new()
                } else {
                    format!(r#", "reset": ["x", "{} * v"]"#, self.rho[i])
                };
                format!(r#"{{"from": "m{i}", "to": "m{}", "guard": "x - ({s})"{reset}}}"#, i + 1)
            })
            .collect();
        format!(
            r#"{{"name": "brakes", "states": ["x", "v"], "controls": ["u"], "semantics": "{}",
                "modes": [{}], "transitions": [{}],
                "grid": {{"lo": [{}, {}], "hi": [{}, {}], "points": [{}, {}]}},
                "solver": {{"accuracy": "{}", "horizon": 10}}}}"#,
            self.semantics,
            modes.join(","),
            transitions.join(","),
            self.lo[0],
            self.lo[1],
            self.hi[0],
            self.hi[1],
            self.points[0],
            self.points[1],
            self.accuracy
        )
    }

    fn solve(&self) -> (Automaton, Synthesis) {
        let aut = Automaton::from_json(self.spec().as_bytes()).unwrap();
        let syn = synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
        (aut, syn)
    }

    /// The largest `v^2` that mode `q`'s exact certified set allows at `x` (v >= 0), under chained
    /// semantics (`chained`) or the paper's (each transition against the next local set).
    fn allowed(&self, q: usize, x: f64, chained: bool) -> f64 {
        let a = KEPT * self.brakes[q];
        let own = 2.0 * a * (WALL - x);
        if q == self.switches.len() {
            return own;
        }
        let (s, rho2) = (self.switches[q], self.rho[q] * self.rho[q]);
        let next =
            |y: f64| if chained { self.allowed(q + 1, y, true) } else { 2.0 * KEPT * self.brakes[q + 1] * (WALL - y) };
        if x >= s {
            // On the guard the state has switched: it must land in the next set.
            return own.min(next(x) / rho2);
        }
        own.min(2.0 * a * (s - x) + next(s) / rho2)
    }
}

/// How far the computed zero level of `values` lies from the exact set `v^2 <= allowed(x)`, over
/// the nodes with `v >= 0`: the largest distance, in cells, to the exact boundary from a node that
/// the computed set keeps and the exact one does not (`outward`: optimistic) and from one that the
/// exact set keeps and the computed one does not (`inward`: conservative), and the share of nodes
/// whose sign disagrees.
struct Off {
    outward: f64,
    inward: f64,
    share: f64,
}

fn cells_off(aut: &Automaton, values: &[f32], allowed: &dyn Fn(f64) -> f64) -> Off {
    let (ax, av) = (aut.grid.axis(0), aut.grid.axis(1));
    let (dx, dv) = (ax.spacing(), av.spacing());
    // The exact boundary, sampled every 1/32 cell of x: (x, sqrt(allowed)) where allowed >= 0.
    let boundary: Vec<(f64, f64)> = (0..=(ax.points - 1) * 32)
        .map(|k| ax.lo + k as f64 * dx / 32.0)
        .filter(|&x| allowed(x) >= 0.0)
        .map(|x| (x, allowed(x).sqrt()))
        .collect();
    let (mut wrong, mut total) = (0usize, 0usize);
    let mut off = Off { outward: 0.0, inward: 0.0, share: 0.0 };
    for i in 0..ax.points {
        for j in 0..av.points {
            let (x, v) = (ax.coord(i), av.coord(j));
            if v < 0.0 {
                continue;
            }
            total += 1;
            let exact = v * v <= allowed(x);
            if (values[i * av.points + j] >= 0.0) != exact {
                wrong += 1;
                let d = boundary
                    .iter()
                    .map(|&(bx, bv)| (((bx - x) / dx).powi(2) + ((bv - v) / dv).powi(2)).sqrt())
                    .fold(f64::INFINITY, f64::min);
                let side = if exact { &mut off.inward } else { &mut off.outward };
                *side = side.max(d);
            }
        }
    }
    off.share = wrong as f64 / total as f64;
    off
}

/// The bound on `off` at `accuracy`: never more than one cell optimistic; one cell conservative,
/// except for the first-order scheme of `low`, whose numerical dissipation shrinks a set that is
/// refined twice in a chain by up to two and a half cells where the boundary is steep. Where the
/// repair of the certified set lowered nodes (`lowered`: states where the filter's QP was
/// infeasible, taken out), the set is only asked not to be optimistic: the repair only shrinks it.
fn check_off(what: &str, accuracy: &str, off: &Off, lowered: usize) {
    println!(
        "{what} {accuracy}: {:.3}% of nodes off, at most {:.2} cells outward, {:.2} cells inward \
         ({lowered} nodes lowered by the repair)",
        100.0 * off.share,
        off.outward,
        off.inward
    );
    assert!(off.outward <= 1.0, "{what} {accuracy}: {:.2} cells outside the closed form", off.outward);
    let inward = if accuracy == "low" { 2.5 } else { 1.0 };
    assert!(lowered > 0 || off.inward <= inward, "{what} {accuracy}: {:.2} cells inside the closed form", off.inward);
}

fn three_brakes(semantics: &'static str, accuracy: &'static str) -> Brakes {
    Brakes {
        brakes: vec![2.0, 1.0, 0.5],
        switches: vec![-3.0, -1.5],
        rho: vec![1.0, 1.0],
        semantics,
        accuracy,
        points: [POINTS, POINTS],
        lo: [-5.0, -0.5],
        hi: [1.0, 3.5],
    }
}

#[test]
fn three_brakes_in_a_row_match_their_closed_forms_under_both_semantics_at_every_accuracy() {
    for accuracy in ACCURACIES {
        for semantics in ["chained", "paper"] {
            let case = three_brakes(semantics, accuracy);
            let (aut, syn) = case.solve();
            let chained = semantics == "chained";
            for q in 0..2 {
                let off = cells_off(&aut, &syn.modes[q].safe, &|x| case.allowed(q, x, chained));
                let lowered = syn.report.modes[q].safe_repair.as_ref().map_or(0, |r| r.nodes_lowered);
                check_off(&format!("{semantics} C*_m{q}"), accuracy, &off, lowered);
            }
            let r = &syn.report;
            assert_eq!(r.semantics, semantics);
            if chained {
                let chain = r.chain.as_ref().expect("chained semantics reports its order");
                assert!(!chain.cyclic && chain.fixed_point && chain.rounds.is_empty());
                assert_eq!(chain.order, vec![vec!["m1-m2".to_string()], vec!["m0-m1".to_string()]]);
            } else {
                assert!(r.chain.is_none());
            }
        }
        // Before the first switch the two semantics differ by far more than a cell: at x = s1 the
        // paper allows v^2 = 2 (0.8 a2) (x_w - s1) = 4.8, chained 3.6 (the third brake).
        let case = three_brakes("chained", accuracy);
        assert!((case.allowed(0, -3.0, true) - 3.6).abs() < 1e-9);
        assert!((case.allowed(0, -3.0, false) - 4.8).abs() < 1e-9);
    }
}

#[test]
fn a_velocity_reset_into_a_weaker_brake_is_one_switch_with_the_brake_over_rho_squared() {
    for accuracy in ACCURACIES {
        let reset = Brakes {
            brakes: vec![1.0, 0.32],
            switches: vec![-1.0],
            rho: vec![0.8],
            semantics: "chained",
            accuracy,
            points: [61, 61],
            lo: [-4.0, -0.5],
            hi: [1.0, 2.5],
        };
        let (aut, syn) = reset.solve();
        // The same switch without the reset, into a brake of a2 / rho^2 = 0.5.
        let (a, a_eff, xs) = (KEPT, KEPT * 0.32 / 0.64, -1.0);
        let closed = |x: f64| {
            let after = 2.0 * a_eff * (WALL - x);
            if x >= xs {
                after.min(2.0 * a * (WALL - x))
            } else {
                (2.0 * a * (WALL - x)).min(2.0 * a * (xs - x) + 2.0 * a_eff * (WALL - xs))
            }
        };
        for x in [-3.5, -2.0, -1.0, -0.5] {
            assert!((reset.allowed(0, x, true) - closed(x)).abs() < 1e-9, "at {x}");
        }
        let lowered = syn.report.modes[0].safe_repair.as_ref().map_or(0, |r| r.nodes_lowered);
        check_off("reset", accuracy, &cells_off(&aut, &syn.modes[0].safe, &closed), lowered);
        // Without the reset the set is larger: a2 = 0.32 < 0.5 is the weaker brake.
        assert!(reset.allowed(0, -2.0, true) > 2.0 * a * 1.0 + 2.0 * KEPT * 0.32 * 1.0);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 8, ..ProptestConfig::default() })]

    /// Chained semantics refines against sets inside the local ones, so every `C*_q` it computes
    /// lies inside the paper's, node by node.
    #[test]
    fn chained_certified_sets_lie_inside_the_papers_on_random_chains(
        brakes in prop::collection::vec(0.3f64..2.0, 2..=4),
        gaps in prop::collection::vec(0.3f64..1.2, 3),
        rho in prop::collection::vec(prop_oneof![Just(1.0f64), 0.6f64..1.0], 3),
    ) {
        let n = brakes.len();
        // The switches, from the wall backwards.
        let mut switches = Vec::new();
        let mut s = WALL;
        for g in gaps.iter().take(n - 1) {
            s -= g;
            switches.insert(0, s);
        }
        let case = |semantics| Brakes {
            brakes: brakes.clone(),
            switches: switches.clone(),
            rho: rho[..n - 1].to_vec(),
            semantics,
            accuracy: "low",
            points: [31, 31],
            lo: [-4.0, -0.5],
            hi: [1.0, 3.5],
        };
        let (_, chained) = case("chained").solve();
        let (_, paper) = case("paper").solve();
        for q in 0..n {
            let (c, p) = (&chained.modes[q].safe, &paper.modes[q].safe);
            let outside = c.iter().zip(p).filter(|(c, p)| **c >= 0.0 && **p < 0.0).count();
            prop_assert_eq!(outside, 0, "C*_m{} of chained semantics has {} nodes outside the paper's", q, outside);
            prop_assert!(c.iter().filter(|v| **v >= 0.0).count() <= p.iter().filter(|v| **v >= 0.0).count());
        }
    }
}

/// A ring road of three surfaces (`s` periodic over 3): a fast one, a slow zone and a medium one,
/// each with a speed limit and a brake. Entering the slow zone limits the fast surface's exit;
/// that reaches back round the ring to the medium surface's exit only in the second round, and
/// the third round changes nothing.
fn ring(semantics: &str) -> String {
    format!(
        r#"{{"name": "ring", "states": ["s", "v"], "controls": ["u"], "semantics": "{semantics}",
        "modes": [
          {{"name": "fast", "f": ["v", "0"], "g": [["0"], ["1"]], "u_min": [-1], "u_max": [1], "cbf": "3 - v", "constraint": "3 - v"}},
          {{"name": "slow", "f": ["v", "0"], "g": [["0"], ["1"]], "u_min": [-1], "u_max": [1], "cbf": "1 - v", "constraint": "1 - v"}},
          {{"name": "medium", "f": ["v", "0"], "g": [["0"], ["1"]], "u_min": [-1], "u_max": [1], "cbf": "2.5 - v", "constraint": "2.5 - v"}}],
        "transitions": [
          {{"from": "fast", "to": "slow", "guard": "s - 1"}},
          {{"from": "slow", "to": "medium", "guard": "s - 2"}},
          {{"from": "medium", "to": "fast", "guard": "1 - s"}}],
        "grid": {{"lo": [0, -0.5], "hi": [3, 3.5], "points": [60, 41], "periodic": ["s"]}},
        "solver": {{"accuracy": "medium", "horizon": 10}}}}"#
    )
}

#[test]
fn a_cyclic_automaton_ends_in_a_reported_fixed_point() {
    let aut = Automaton::from_json(ring("chained").as_bytes()).unwrap();
    let syn = synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
    let chain = syn.report.chain.as_ref().expect("chained semantics reports its rounds");
    for r in &chain.rounds {
        println!("round {}: solved {:?}, sign changes {:?}", r.round, r.solved, r.sign_changes);
    }
    assert!(chain.cyclic && chain.fixed_point && chain.order.is_empty());
    assert!(chain.rounds.len() >= 3, "the slow zone must reach round the ring: {chain:?}");
    assert_eq!(chain.rounds[0].solved.len(), 3, "the first round solves every transition");
    assert!(chain.rounds[..chain.rounds.len() - 1].iter().all(|r| r.total_sign_changes > 0));
    assert_eq!(chain.rounds.last().unwrap().total_sign_changes, 0, "the last round changes nothing");
    // Each later round redoes exactly the transitions into a mode whose C* changed sign.
    for pair in chain.rounds.windows(2) {
        let changed: Vec<&str> = pair[0].sign_changes.iter().filter(|c| c.count > 0).map(|c| c.mode.as_str()).collect();
        let expected: Vec<String> = aut
            .transitions
            .iter()
            .filter(|t| changed.contains(&aut.modes[t.to].name.as_str()))
            .map(|t| format!("{}-{}", aut.modes[t.from].name, aut.modes[t.to].name))
            .collect();
        assert_eq!(pair[1].solved, expected, "round {}", pair[1].round);
    }
    assert_eq!(chain.rounds[1].solved, vec!["medium-fast".to_string()], "only the transition into fast is redone");
    for r in &chain.rounds {
        assert_eq!(r.total_sign_changes, r.sign_changes.iter().map(|c| c.count).sum::<usize>());
    }

    // The fixed point reaches round the ring: late on the medium surface a speed of 2 is outside
    // C*_medium (it cannot slow to what C*_fast allows on entry, v^2 <= 1 + 2 (0.8) 1 = 2.6), while
    // the paper's semantics keeps it (it only asks for fast's limit of 3).
    let paper_aut = Automaton::from_json(ring("paper").as_bytes()).unwrap();
    let paper = synthesize(&paper_aut, &|_| {}, &AtomicBool::new(false)).unwrap();
    assert!(paper.report.chain.is_none() && paper.report.semantics == "paper");
    let (a0, a1) = (aut.grid.axis(0), aut.grid.axis(1));
    let node = |s: f64, v: f64| {
        let i = ((s - a0.lo) / a0.spacing()).round() as usize;
        let j = ((v - a1.lo) / a1.spacing()).round() as usize;
        i * a1.points + j
    };
    let late = node(2.9, 2.0);
    assert!(syn.modes[2].safe[late] < 0.0 && paper.modes[2].safe[late] >= 0.0);
    // Chained C* lies inside the paper's, mode by mode.
    for q in 0..3 {
        let (c, p) = (&syn.modes[q].safe, &paper.modes[q].safe);
        assert_eq!(c.iter().zip(p).filter(|(c, p)| **c >= 0.0 && **p < 0.0).count(), 0, "C*_{q}");
    }
    // At rest every surface is safe under both.
    for q in 0..3 {
        assert!(syn.modes[q].safe[node(0.5, 0.0)] >= 0.0 && paper.modes[q].safe[node(0.5, 0.0)] >= 0.0);
    }
    assert!(syn.report.theorem2.switching.iter().all(|c| c.holds), "{:?}", syn.report.theorem2.switching);
}

/// The ring road of `hycbf demo` (asphalt, gravel entered 10% slower, ice, round again) from its
/// scenario: under chained semantics the switch-aware filter goes round more than once and lands
/// in a safe switching set every time; under the paper's semantics it lands on gravel inside
/// `C_gravel` but outside `C*_gravel`, cannot slow down to the ice's limit in time and crashes at
/// the second switch.
#[test]
fn a_closed_loop_through_the_ring_is_safe_under_chained_semantics_and_crashes_at_the_second_switch_under_the_papers() {
    use hycbf::demo::{ring_paper_spec, ring_scenario, RING_SPEC};
    use hycbf::wire::{self, ControllerDoc};
    use hycbf::SafetyFilter;
    let run = |spec: &str| {
        let aut = Automaton::from_json(spec.as_bytes()).unwrap();
        let syn = synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
        let filter = SafetyFilter::new(aut, &syn);
        (wire::simulate(&filter, &ring_scenario(ControllerDoc::SwitchAware)).unwrap(), syn)
    };
    let (chained, syn) = run(RING_SPEC);
    let (paper, _) = run(&ring_paper_spec());
    for (name, r) in [("chained", &chained), ("paper", &paper)] {
        println!(
            "{name}: violated {} infeasible {} min c {:?}",
            r.metrics.violated, r.metrics.infeasible_steps, r.metrics.min_constraint
        );
        for s in &r.switches {
            println!(
                "  t {:.2} {} -> {} at {:?} to {:?}: h_next {:.3} in S {}",
                s.t, s.from, s.to, s.state, s.state_after, s.h_next, s.in_safe_switching_set
            );
        }
    }
    println!("{}", serde_json::to_string(&syn.report.chain).unwrap());
    assert!(chained.switches.len() >= 3, "{:?}", chained.switches);
    assert!(!chained.metrics.violated && chained.metrics.infeasible_steps == 0);
    assert!(chained.switches.iter().all(|s| s.in_safe_switching_set));
    // The reset: gravel is entered 10% slower.
    let first = &chained.switches[0];
    assert!((first.state_after[1] - 0.9 * first.state[1]).abs() < 1e-9);
    assert!(paper.switches.len() >= 2 && paper.switches[0].in_safe_switching_set);
    assert!(!paper.switches[1].in_safe_switching_set, "the paper's semantics must fail at the second switch");
    assert!(paper.metrics.violated);
    assert!(syn.report.chain.as_ref().is_some_and(|c| c.cyclic && c.fixed_point));
    assert!(syn.report.theorem2.holds, "{:?}", syn.report.theorem2);
}
