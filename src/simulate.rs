//! Closed-loop hybrid simulation (docs/contract.md, "Simulate").
//!
//! Owns: integrating the active mode's dynamics under a filtered nominal controller (RK4 with the
//! control held over each step), or under the nominal controller alone (no filter: the baseline a
//! filtered run is compared with), locating guard crossings inside a step by bisection so the switch
//! happens where the state enters the guard, the jump of a reset map at the switch, switching the
//! filter's CBFs with the mode, periodic states wrapped into their range after every step, and the
//! metrics a user judges safety by. It must not know about HTTP or storage.

use thiserror::Error;

use crate::expr::Expr;
use crate::filter::qp::QpStatus;
use crate::filter::{CbfChoice, FilterError, FilterOutput, Query, SafetyFilter};
use crate::levelset::ControlAffine;

/// The controller a simulation runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Controller {
    /// The refined CBFs `h_{q,q'}` of every transition out of the active mode.
    SwitchAware,
    /// The active mode's local CBF only.
    SwitchUnaware,
    /// The global CBF in every mode.
    Global,
    /// No filter: the nominal control, clipped to the active mode's bounds (the actuator's
    /// limits), is applied as it is. The switch-aware CBFs are evaluated along the run and
    /// reported as `h`, but not enforced.
    Unfiltered,
}

impl Controller {
    /// The CBFs the filter evaluates for this controller (enforced by all but `Unfiltered`).
    fn choice(self) -> CbfChoice {
        match self {
            Controller::SwitchAware | Controller::Unfiltered => CbfChoice::SwitchAware,
            Controller::SwitchUnaware => CbfChoice::Local,
            Controller::Global => CbfChoice::Global,
        }
    }
}

/// A simulation to run (compiled).
#[derive(Debug, Clone)]
pub struct Simulation {
    pub mode: usize,
    pub state: Vec<f64>,
    pub controller: Controller,
    /// One expression per control, of the states and params.
    pub nominal: Vec<Expr>,
    pub dt: f64,
    pub t_end: f64,
    pub stop: Option<Expr>,
}

/// Limits on one simulation.
pub const MAX_SIM_STEPS: usize = 200_000;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum SimulationError {
    #[error("dt must be a positive finite number, got {0}")]
    BadStep(f64),
    #[error("t_end must be a positive finite number, got {0}")]
    BadEnd(f64),
    #[error("t_end / dt asks for {0} steps, more than the limit of {MAX_SIM_STEPS}")]
    TooManySteps(f64),
    #[error("nominal needs {expected} expressions (one per control), got {found}")]
    NominalLength { expected: usize, found: usize },
    #[error("{0}")]
    Filter(#[from] FilterError),
}

/// A mode switch that happened.
#[derive(Debug, Clone, PartialEq)]
pub struct Switch {
    pub t: f64,
    pub from: usize,
    pub to: usize,
    /// The state before the switch.
    pub state: Vec<f64>,
    /// The state after the switch: `R(state)` (periodic components wrapped), `state` without a
    /// reset.
    pub state_after: Vec<f64>,
    /// Whether the state lay in `Guard ∩ C_q` and landed in `C_q'` (local CBFs, exact where
    /// analytic; a landing point off the grid is outside).
    pub in_safe_switching_set: bool,
    /// The next mode's local CBF at the switch, read after the reset (NaN off the grid).
    pub h_next: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Metrics {
    /// Smallest `constraint` value seen (over the modes that have one).
    pub min_constraint: Option<f64>,
    /// Smallest value of the enforced CBFs.
    pub min_cbf: f64,
    pub violated: bool,
    pub t_final: f64,
    pub stopped: bool,
    /// Why the run ended early, if it did: `stop`, `left_grid`.
    pub ended_by: Option<String>,
    pub infeasible_steps: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub t: Vec<f64>,
    pub x: Vec<Vec<f64>>,
    pub u: Vec<Vec<f64>>,
    pub u_nom: Vec<Vec<f64>>,
    pub mode: Vec<usize>,
    /// The smallest enforced CBF value at each sample.
    pub h: Vec<f64>,
    /// The filter's barrier (index) that value belongs to: the active CBF.
    pub active: Vec<Option<usize>>,
    pub switches: Vec<Switch>,
    pub metrics: Metrics,
}

/// Runs a closed-loop simulation.
pub fn simulate(filter: &SafetyFilter, sim: &Simulation) -> Result<Trajectory, SimulationError> {
    let aut = filter.automaton();
    let n = aut.states.len();
    let m = aut.controls.len();
    if !(sim.dt.is_finite() && sim.dt > 0.0) {
        return Err(SimulationError::BadStep(sim.dt));
    }
    if !(sim.t_end.is_finite() && sim.t_end > 0.0) {
        return Err(SimulationError::BadEnd(sim.t_end));
    }
    let steps = sim.t_end / sim.dt;
    if steps > MAX_SIM_STEPS as f64 {
        return Err(SimulationError::TooManySteps(steps));
    }
    if sim.nominal.len() != m {
        return Err(SimulationError::NominalLength { expected: m, found: sim.nominal.len() });
    }
    if sim.state.len() != n {
        return Err(FilterError::Dimension { what: "state", expected: n, found: sim.state.len() }.into());
    }
    if sim.mode >= aut.modes.len() {
        return Err(FilterError::UnknownMode(format!("#{}", sim.mode)).into());
    }
    if sim.controller == Controller::Global && !filter.has_global() {
        return Err(FilterError::NoGlobalCbf.into());
    }

    let mut traj = Trajectory {
        t: Vec::new(),
        x: Vec::new(),
        u: Vec::new(),
        u_nom: Vec::new(),
        mode: Vec::new(),
        h: Vec::new(),
        active: Vec::new(),
        switches: Vec::new(),
        metrics: Metrics {
            min_constraint: None,
            min_cbf: f64::INFINITY,
            violated: false,
            t_final: 0.0,
            stopped: false,
            ended_by: None,
            infeasible_steps: 0,
        },
    };
    let mut q = sim.mode;
    let mut x = sim.state.clone();
    aut.grid.wrap(&mut x);
    let mut t = 0.0f64;
    let mut out = FilterOutput::with_controls(m);
    let mut u_nom = vec![0f64; m];
    let mut grad = vec![0f64; n];
    let tolerances: Vec<f64> = (0..aut.modes.len()).map(|q| violation_tolerance(aut, q)).collect();

    // A state already inside a guard switches at once.
    take_switches(filter, &mut q, &mut x, t, &mut traj.switches, &mut grad);

    loop {
        let constraint = aut.modes[q].constraint.as_ref().map(|c| c.eval(&x));
        if let Some(c) = constraint {
            let mc = traj.metrics.min_constraint.get_or_insert(c);
            *mc = mc.min(c);
            if c < -tolerances[q] {
                traj.metrics.violated = true;
            }
        }
        for (j, e) in sim.nominal.iter().enumerate() {
            u_nom[j] = e.eval(&x);
        }
        let query = Query { mode: q, state: &x, u_nom: &u_nom, next: None, choice: sim.controller.choice() };
        match filter.filter(&query, &mut out) {
            Ok(()) => {}
            Err(FilterError::OutsideGrid(_)) => {
                traj.metrics.ended_by = Some("left_grid".into());
                break;
            }
            Err(e) => return Err(e.into()),
        }
        if sim.controller == Controller::Unfiltered {
            // The filter only evaluated the CBFs; the nominal control is applied, within the box.
            let mode = &aut.modes[q];
            for (j, u) in out.u.iter_mut().enumerate() {
                *u = u_nom[j].clamp(mode.u_min[j], mode.u_max[j]);
            }
        } else if out.status == QpStatus::Infeasible {
            traj.metrics.infeasible_steps += 1;
        }
        let active = out.constraints.iter().min_by(|a, b| a.h.total_cmp(&b.h));
        let h_min = active.map(|c| c.h).unwrap_or(f64::INFINITY);
        let active = active.map(|c| c.barrier);
        traj.metrics.min_cbf = traj.metrics.min_cbf.min(h_min);
        traj.t.push(t);
        traj.x.push(x.clone());
        traj.u.push(out.u.clone());
        traj.u_nom.push(u_nom.clone());
        traj.mode.push(q);
        traj.h.push(h_min);
        traj.active.push(active);

        if let Some(stop) = &sim.stop {
            if stop.eval(&x) >= 0.0 {
                traj.metrics.stopped = true;
                traj.metrics.ended_by = Some("stop".into());
                break;
            }
        }
        if t >= sim.t_end - 1e-12 {
            break;
        }
        let h = sim.dt.min(sim.t_end - t);
        let u = out.u.clone();
        let wrapped = |mut y: Vec<f64>| {
            aut.grid.wrap(&mut y);
            y
        };
        let next = wrapped(rk4(&aut.modes[q], &x, &u, h));
        // Did the state enter a guard of the active mode during the step?
        let entered = aut.outgoing(q).find(|&k| {
            let g = &aut.transitions[k].guard;
            g.value(&x) < 0.0 && g.value(&next) >= 0.0
        });
        match entered {
            Some(k) => {
                let guard = &aut.transitions[k].guard;
                let (mut lo, mut hi) = (0.0f64, h);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if guard.value(&wrapped(rk4(&aut.modes[q], &x, &u, mid))) >= 0.0 {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                    if hi - lo <= 1e-12 * h.max(1.0) {
                        break;
                    }
                }
                x = wrapped(rk4(&aut.modes[q], &x, &u, hi));
                t += hi;
                take_switches(filter, &mut q, &mut x, t, &mut traj.switches, &mut grad);
            }
            None => {
                x = next;
                t += h;
            }
        }
        if x.iter().any(|v| !v.is_finite()) {
            traj.metrics.ended_by = Some("diverged".into());
            break;
        }
    }
    traj.metrics.t_final = t;
    Ok(traj)
}

/// Switches while the state lies in a guard of the active mode (at most once per mode, to stop
/// cycles of guards that overlap); each switch applies its reset to `x`.
fn take_switches(
    filter: &SafetyFilter,
    q: &mut usize,
    x: &mut Vec<f64>,
    t: f64,
    switches: &mut Vec<Switch>,
    grad: &mut [f64],
) {
    let aut = filter.automaton();
    let mut visited = vec![false; aut.modes.len()];
    visited[*q] = true;
    while let Some(k) =
        aut.outgoing(*q).find(|&k| aut.transitions[k].guard.value(x) >= 0.0 && !visited[aut.transitions[k].to])
    {
        let tr = &aut.transitions[k];
        let h_from = filter.barrier(filter.local_barrier(tr.from)).barrier.value_grad(x, grad).unwrap_or(f64::NAN);
        let mut after = vec![0f64; x.len()];
        tr.land(&aut.grid, x, &mut after);
        let h_next = filter.barrier(filter.local_barrier(tr.to)).barrier.value_grad(&after, grad).unwrap_or(f64::NAN);
        switches.push(Switch {
            t,
            from: tr.from,
            to: tr.to,
            state: x.clone(),
            state_after: after.clone(),
            in_safe_switching_set: h_from >= 0.0 && h_next >= 0.0,
            h_next,
        });
        *x = after;
        *q = tr.to;
        visited[*q] = true;
    }
}

/// How far below zero a mode's `constraint` may read before a run counts as violating it: a
/// millionth of the constraint's range over the grid's corners and centre. A filter that holds its
/// control for a step can leave the boundary of a set by a few parts in a million where a CBF
/// touches its constraint (the ACC example's local CBFs meet `d - Th v = 0` at `v = v0`); the run's
/// `min_constraint` shows the exact value.
pub fn violation_tolerance(aut: &crate::spec::Automaton, q: usize) -> f64 {
    let Some(c) = aut.modes[q].constraint.as_ref() else { return 0.0 };
    let n = aut.states.len();
    let axes = aut.grid.axes();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut x = vec![0f64; n];
    for corner in 0..=(1usize << n) {
        for (i, a) in axes.iter().enumerate() {
            x[i] = if corner == 1 << n {
                0.5 * (a.lo + a.hi)
            } else if corner >> i & 1 == 1 {
                a.hi
            } else {
                a.lo
            };
        }
        let v = c.eval(&x);
        if v.is_finite() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if hi > lo {
        1e-6 * (hi - lo)
    } else {
        0.0
    }
}

/// One RK4 step of `x' = f(x) + g(x) u` with `u` held.
pub fn rk4(mode: &crate::spec::Mode, x: &[f64], u: &[f64], h: f64) -> Vec<f64> {
    let n = x.len();
    let m = u.len();
    let mut f = vec![0f64; n];
    let mut g = vec![0f64; n * m];
    let mut deriv = |y: &[f64], out: &mut [f64]| {
        mode.eval(y, &mut f, &mut g);
        for i in 0..n {
            out[i] = f[i] + (0..m).map(|j| g[i * m + j] * u[j]).sum::<f64>();
        }
    };
    let mut k1 = vec![0f64; n];
    let mut k2 = vec![0f64; n];
    let mut k3 = vec![0f64; n];
    let mut k4 = vec![0f64; n];
    let mut y = vec![0f64; n];
    deriv(x, &mut k1);
    for i in 0..n {
        y[i] = x[i] + 0.5 * h * k1[i];
    }
    deriv(&y, &mut k2);
    for i in 0..n {
        y[i] = x[i] + 0.5 * h * k2[i];
    }
    deriv(&y, &mut k3);
    for i in 0..n {
        y[i] = x[i] + h * k3[i];
    }
    deriv(&y, &mut k4);
    (0..n).map(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])).collect()
}
