//! Where a run's drawing lifts the pen: at a switch whose reset moves the state (the curve goes to
//! the state before the switch and starts again where the reset lands) and where a periodic state
//! wraps round its range, so that neither is drawn as a line across the plane.
//!
//! Owns: the points of a run, in the plane or against time, with a non-finite point wherever the
//! curve breaks (`plot` draws the pieces between them). It must not draw.

use crate::spec::Automaton;
use crate::wire::{SimulateResponse, SwitchDoc};

/// The break between two pieces of a curve.
const BREAK: (f64, f64) = (f64::NAN, f64::NAN);

/// Whether a switch moved the state (a reset that is not the identity there).
pub(super) fn jumped(s: &SwitchDoc) -> bool {
    s.state_after.len() == s.state.len() && s.state_after.iter().zip(&s.state).any(|(a, b)| a != b)
}

/// The run's points `pick(t, x)`, broken at every jump and at every wrap of a periodic state in
/// `axes` (the states the picture shows).
pub fn run_points(
    aut: &Automaton,
    sim: &SimulateResponse,
    axes: &[usize],
    pick: impl Fn(f64, &[f64]) -> (f64, f64),
) -> Vec<(f64, f64)> {
    let tr = &sim.trajectory;
    let mut out = Vec::with_capacity(tr.x.len() + 2 * sim.switches.len());
    for (i, (&t, x)) in tr.t.iter().zip(&tr.x).enumerate() {
        if i > 0 {
            let t0 = tr.t[i - 1];
            let mut broken = false;
            for s in sim.switches.iter().filter(|s| s.t > t0 && s.t <= t && jumped(s)) {
                out.push(pick(s.t, &s.state));
                out.push(BREAK);
                broken = true;
            }
            let wrapped = axes.iter().any(|&a| {
                let axis = aut.grid.axis(a);
                axis.periodic && (x[a] - tr.x[i - 1][a]).abs() > 0.5 * (axis.hi - axis.lo)
            });
            if wrapped && !broken {
                out.push(BREAK);
            }
        }
        out.push(pick(t, x));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{ControllerDoc, MetricsDoc, TrajectoryDoc};

    fn automaton() -> Automaton {
        let spec = r#"{"name": "ring", "states": ["s", "v"], "controls": ["u"],
            "modes": [{"name": "a", "f": ["v", "0"], "g": [["0"], ["1"]], "u_min": [-1], "u_max": [1], "cbf": "1"},
                      {"name": "b", "f": ["v", "0"], "g": [["0"], ["1"]], "u_min": [-1], "u_max": [1], "cbf": "1"}],
            "transitions": [{"from": "a", "to": "b", "guard": "s - 2", "reset": ["s", "v / 2"]}],
            "grid": {"lo": [0, 0], "hi": [4, 4], "points": [9, 9], "periodic": ["s"]}}"#;
        Automaton::from_json(spec.as_bytes()).unwrap()
    }

    fn run(x: Vec<Vec<f64>>, switches: Vec<SwitchDoc>) -> SimulateResponse {
        let t: Vec<f64> = (0..x.len()).map(|i| i as f64).collect();
        SimulateResponse {
            controller: ControllerDoc::SwitchAware,
            trajectory: TrajectoryDoc {
                t,
                mode: vec!["a".into(); x.len()],
                u: vec![vec![0.0]; x.len()],
                u_nom: vec![vec![0.0]; x.len()],
                h: vec![0.0; x.len()],
                active_cbf: Vec::new(),
                x,
            },
            switches,
            metrics: MetricsDoc {
                min_constraint: None,
                min_cbf: 0.0,
                violated: false,
                t_final: 3.0,
                stopped: false,
                ended_by: None,
                infeasible_steps: 0,
            },
        }
    }

    #[test]
    fn a_reset_and_a_wrap_break_the_curve_and_a_plain_switch_does_not() {
        let aut = automaton();
        let switch = |state: Vec<f64>, after: Vec<f64>| SwitchDoc {
            t: 2.0,
            from: "a".into(),
            to: "b".into(),
            state,
            state_after: after,
            in_safe_switching_set: true,
            h_next: 1.0,
        };
        let x = vec![vec![1.0, 2.0], vec![1.5, 2.0], vec![2.0, 1.0], vec![3.9, 1.0], vec![0.1, 1.0]];
        let jump = run(x.clone(), vec![switch(vec![2.0, 2.0], vec![2.0, 1.0])]);
        let p = run_points(&aut, &jump, &[0, 1], |_, x| (x[0], x[1]));
        // Flow to the state before the switch, a break, the landing point, then a break at the wrap.
        assert_eq!(p.len(), x.len() + 3, "{p:?}");
        assert_eq!(p[2], (2.0, 2.0));
        assert!(p[3].0.is_nan() && p[6].0.is_nan(), "{p:?}");
        assert_eq!((p[4], p[5], p[7]), ((2.0, 1.0), (3.9, 1.0), (0.1, 1.0)));
        // Against time the jump is a step at the switch's instant.
        let v = run_points(&aut, &jump, &[1], |t, x| (t, x[1]));
        assert_eq!((v[2], v[4]), ((2.0, 2.0), (2.0, 1.0)));
        assert_eq!(v.iter().filter(|p| p.0.is_nan()).count(), 1, "{v:?}");
        // Without a reset the switch is a point on an unbroken curve.
        let plain = run(x.clone(), vec![switch(vec![2.0, 1.0], vec![2.0, 1.0])]);
        let q = run_points(&aut, &plain, &[1], |_, x| (x[0], x[1]));
        assert_eq!(q.len(), x.len());
    }
}
