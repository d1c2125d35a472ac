//! The Hamilton-Jacobi level-set solver: the backward control barrier-value function (CBVF) of
//! docs/method.md on a lattice.
//!
//! Owns: `solve`, which integrates `dB/dt = -H(x, grad B)` from `B(x, 0) = initial` to
//! `t = -horizon` with the control maximising,
//! `H(x, p) = p·f(x) + sum_j max((p·g_j(x)) u_min_j, (p·g_j(x)) u_max_j)`, applying
//! `B <- min(B, target)` after every full Runge-Kutta step, and stopping early on convergence if
//! asked. The numerics follow hj_reachability 0.7.0: one-sided upwind/ENO2/WENO3/WENO5
//! derivatives (`derivatives`), the Lax-Friedrichs Hamiltonian with pointwise dissipation
//! (`hamiltonian`), TVD-RK1/2/3 with a constant CFL time step (`time`), extrapolating or periodic
//! boundaries (`lines`) and the near-zero-level convergence rule (`convergence`). A solve can hand
//! its state to a `Checkpointer` after any step and be resumed from it bit for bit (`checkpoint`).
//! `solve_min_over` (`min_over`) is the same solve with the Hamiltonian minimised over several
//! modes' dynamics.
//! It must not know about specs, modes, expressions, storage or HTTP: dynamics come in through the
//! `ControlAffine` trait, values as flat C-order `f32` slices.
//!
//! Time in `Progress` and `SolveReport` is backward time elapsed, in seconds (`0..=horizon`): the
//! values returned are `B(x, -time_reached)`.

mod checkpoint;
mod convergence;
mod derivatives;
mod hamiltonian;
mod lanes;
mod lines;
mod min_over;
mod time;

use std::time::Instant;

use thiserror::Error;

use crate::grid::Grid;
pub use checkpoint::{Checkpoint, CheckpointError, CheckpointView, Checkpointer, NoCheckpoints, Resumed};
use derivatives::{Eno2, Scheme, Upwind1, Weno3, Weno5};
use hamiltonian::Hamiltonian;
use lines::Lines;
use time::Stepper;

pub use min_over::solve_min_over;

/// The accuracy ladder of the level-set toolboxes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Accuracy {
    /// First-order upwind differences, forward Euler.
    Low,
    /// ENO2 differences, TVD-RK2.
    Medium,
    /// WENO3 differences, TVD-RK3.
    High,
    /// WENO5 differences, TVD-RK3.
    VeryHigh,
}

impl Accuracy {
    /// Euler stages per time step.
    pub fn rk_stages(self) -> usize {
        match self {
            Accuracy::Low => 1,
            Accuracy::Medium => 2,
            Accuracy::High | Accuracy::VeryHigh => 3,
        }
    }

    /// The scheme in words, e.g. `"ENO2 + TVD-RK2"`.
    pub fn scheme(self) -> &'static str {
        match self {
            Accuracy::Low => "upwind1 + TVD-RK1",
            Accuracy::Medium => "ENO2 + TVD-RK2",
            Accuracy::High => "WENO3 + TVD-RK3",
            Accuracy::VeryHigh => "WENO5 + TVD-RK3",
        }
    }
}

/// Control-affine dynamics `x' = f(x) + g(x) u` with a box of admissible controls.
pub trait ControlAffine: Sync {
    fn n_states(&self) -> usize;
    fn n_controls(&self) -> usize;
    /// f (n) and g (n rows of m, row-major) at state x.
    fn eval(&self, x: &[f64], f: &mut [f64], g: &mut [f64]);
    fn u_min(&self) -> &[f64];
    fn u_max(&self) -> &[f64];
}

/// Settings of one solve.
#[derive(Clone, Debug)]
pub struct SolverConfig {
    pub accuracy: Accuracy,
    /// CFL number, in `(0, 1]`.
    pub cfl: f64,
    /// Backward time to integrate, seconds, `> 0`.
    pub horizon: f64,
    /// Convergence threshold, relative to the value's scale (the largest `|target|` on the grid):
    /// the largest change of B near its zero level over one second must stay below
    /// `tolerance * scale` (see `convergence`).
    pub tolerance: f64,
    /// Stop as soon as the convergence rule holds instead of integrating to the horizon.
    pub stop_on_convergence: bool,
}

/// Reported after every time step.
#[derive(Clone, Debug)]
pub struct Progress {
    /// `time / horizon`.
    pub fraction: f64,
    /// Time steps done.
    pub step: usize,
    /// Backward time reached, seconds.
    pub time: f64,
    /// The residual of the latest convergence check (none before the first second).
    pub residual: Option<f64>,
}

/// Why a solve stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    Converged,
    HorizonReached,
}

/// What a finished solve reports.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SolveReport {
    pub stop: StopReason,
    /// Time steps taken.
    pub steps: usize,
    /// Euler stages per step.
    pub rk_stages: usize,
    /// Backward time reached, seconds.
    pub time_reached: f64,
    /// The (constant) full time step.
    pub dt: f64,
    /// Largest change of B within two cells of its zero level over the last checked second.
    pub residual: Option<f64>,
    /// The threshold the residual was held to: `tolerance` times the value's scale.
    pub threshold: f64,
    /// Grid points whose sign changed over the last checked second.
    pub sign_changes_last_second: Option<usize>,
    /// Grid points on the zero level at the last check.
    pub zero_level_points: Option<usize>,
    /// The sign changes a second may have with the zero level still: `tolerance` times its points.
    pub allowed_sign_changes: Option<usize>,
    /// Consecutive checked seconds with the zero level still, at the end.
    pub stable_seconds: usize,
    /// Wall time of the solve, setup included.
    pub seconds: f64,
    /// Grid points updated, summed over every Euler stage of every step (those before a
    /// checkpoint the solve resumed from included).
    pub cell_updates: u64,
    /// Where the solve resumed, when it continued from a checkpoint.
    pub resumed: Option<Resumed>,
    /// Whether these values were taken from a store of finished solves instead of computed.
    #[serde(default)]
    pub reused: bool,
}

/// Why a solve could not run or did not finish.
#[derive(Debug, Error)]
pub enum SolveError {
    #[error(
        "the dynamics' {what} is not finite (or too large for f32) at grid point {point} (flat C-order index); \
         check the expressions for divisions by zero or overflow on the grid"
    )]
    NonFiniteDynamics { point: usize, what: &'static str },
    #[error("the {which} values are not finite at grid point {point} (flat C-order index)")]
    NonFiniteValue { point: usize, which: &'static str },
    #[error("{what} has {found} entries but {expected} are needed")]
    Shape { what: &'static str, expected: usize, found: usize },
    #[error("invalid solver settings: {0}")]
    Config(String),
    #[error("the solve was cancelled")]
    Cancelled,
}

/// Backward CBVF computation of docs/method.md: start from `initial`, dB/dt = -H(x, grad B) with the
/// control MAXIMISING, after every full RK step B <- min(B, target). Integrate to t = -horizon or
/// stop at convergence.
///
/// `on_progress` is called before the first step and after every step; returning `false` cancels
/// the solve, which then returns `Err(SolveError::Cancelled)`.
pub fn solve(
    grid: &Grid,
    dynamics: &dyn ControlAffine,
    initial: &[f32],
    target: &[f32],
    cfg: &SolverConfig,
    on_progress: &mut dyn FnMut(&Progress) -> bool,
) -> Result<(Vec<f32>, SolveReport), SolveError> {
    solve_resumable(grid, dynamics, initial, target, cfg, None, &mut NoCheckpoints, on_progress)
}

/// `solve`, continued from `resume` when it is given and belongs to this solve (same number of
/// points and the same time step; otherwise the solve starts over), offering a checkpoint to
/// `checkpoints` after every step. The values and the report (but `resumed` and `seconds`) are
/// those of an uninterrupted `solve`, bit for bit.
#[allow(clippy::too_many_arguments)]
pub fn solve_resumable(
    grid: &Grid,
    dynamics: &dyn ControlAffine,
    initial: &[f32],
    target: &[f32],
    cfg: &SolverConfig,
    resume: Option<&Checkpoint>,
    checkpoints: &mut dyn Checkpointer,
    on_progress: &mut dyn FnMut(&Progress) -> bool,
) -> Result<(Vec<f32>, SolveReport), SolveError> {
    let started = Instant::now();
    check_inputs(grid, dynamics, initial, target, cfg)?;
    let ham = Hamiltonian::build(grid, dynamics)?;
    let dt = time_step(ham.max_speed, cfg)?;
    let stepper = Stepper::new(Lines::new(grid), ham, &grid.spacings(), cfg.accuracy.rk_stages());
    let resume = resume.filter(|c| {
        c.values.len() == grid.len()
            && c.snapshot.len() == grid.len()
            && c.dt.to_bits() == dt.to_bits()
            && c.time < cfg.horizon
            && c.values.iter().all(|v| v.is_finite())
    });
    let hooks = Hooks { resume, checkpoints, on_progress };
    Run { lines: Lines::new(grid), dt, cfg, started }.run(stepper, initial, target, hooks)
}

/// The constant CFL time step for the largest speed `max_speed` (`max_x sum_i a_i(x) / dx_i`).
fn time_step(max_speed: f64, cfg: &SolverConfig) -> Result<f64, SolveError> {
    let dt = if max_speed > 0.0 { cfg.cfl / max_speed } else { cfg.horizon };
    if !dt.is_finite() || dt <= 0.0 {
        return Err(SolveError::Config(format!("the time step {dt} s is not usable; rescale the states")));
    }
    Ok(dt)
}

/// What a running integration talks to besides its inputs.
struct Hooks<'a> {
    resume: Option<&'a Checkpoint>,
    checkpoints: &'a mut dyn Checkpointer,
    on_progress: &'a mut dyn FnMut(&Progress) -> bool,
}

/// Refuses inputs the solver cannot work with, before anything is allocated.
fn check_inputs(
    grid: &Grid,
    dynamics: &dyn ControlAffine,
    initial: &[f32],
    target: &[f32],
    cfg: &SolverConfig,
) -> Result<(), SolveError> {
    let shape = |what, expected: usize, found: usize| {
        if expected == found {
            Ok(())
        } else {
            Err(SolveError::Shape { what, expected, found })
        }
    };
    shape("the dynamics' state vector", grid.ndim(), dynamics.n_states())?;
    shape("the initial value grid", grid.len(), initial.len())?;
    shape("the target value grid", grid.len(), target.len())?;
    let m = dynamics.n_controls();
    shape("u_min", m, dynamics.u_min().len())?;
    shape("u_max", m, dynamics.u_max().len())?;
    for (j, (&lo, &hi)) in dynamics.u_min().iter().zip(dynamics.u_max()).enumerate() {
        if !lo.is_finite() || !hi.is_finite() || lo > hi {
            return Err(SolveError::Config(format!(
                "control {j} needs finite bounds with u_min <= u_max, got [{lo}, {hi}]"
            )));
        }
    }
    if !(cfg.cfl > 0.0 && cfg.cfl <= 1.0) {
        return Err(SolveError::Config(format!("cfl must be in (0, 1], got {}", cfg.cfl)));
    }
    if !(cfg.horizon > 0.0 && cfg.horizon.is_finite()) {
        return Err(SolveError::Config(format!("horizon must be a positive number of seconds, got {}", cfg.horizon)));
    }
    if !(cfg.tolerance >= 0.0 && cfg.tolerance.is_finite()) {
        return Err(SolveError::Config(format!("tolerance must be a finite number >= 0, got {}", cfg.tolerance)));
    }
    for (values, which) in [(initial, "initial"), (target, "target")] {
        if let Some(point) = first_non_finite(values) {
            return Err(SolveError::NonFiniteValue { point, which });
        }
    }
    Ok(())
}

fn first_non_finite(values: &[f32]) -> Option<usize> {
    use rayon::prelude::*;
    values.par_iter().position_first(|v| !v.is_finite())
}

/// The fixed parts of one integration.
struct Run<'a> {
    lines: Lines,
    dt: f64,
    cfg: &'a SolverConfig,
    started: Instant,
}

impl Run<'_> {
    /// Integrates with the scheme of the configured accuracy.
    fn run(
        &self,
        stepper: Stepper,
        initial: &[f32],
        target: &[f32],
        hooks: Hooks,
    ) -> Result<(Vec<f32>, SolveReport), SolveError> {
        match self.cfg.accuracy {
            Accuracy::Low => self.integrate::<Upwind1>(stepper, initial, target, hooks),
            Accuracy::Medium => self.integrate::<Eno2>(stepper, initial, target, hooks),
            Accuracy::High => self.integrate::<Weno3>(stepper, initial, target, hooks),
            Accuracy::VeryHigh => self.integrate::<Weno5>(stepper, initial, target, hooks),
        }
    }

    fn integrate<S: Scheme>(
        &self,
        mut stepper: Stepper,
        initial: &[f32],
        target: &[f32],
        hooks: Hooks,
    ) -> Result<(Vec<f32>, SolveReport), SolveError> {
        let Hooks { resume, checkpoints, on_progress } = hooks;
        let horizon = self.cfg.horizon;
        let len = initial.len();
        let per_step = (len * stepper.stages()) as u64;
        let threshold = self.cfg.tolerance * convergence::value_scale(target);
        // The stepper reads whole SIMD widths past the end of a line: every array it reads carries
        // `TAIL` spare values.
        let (mut values, mut monitor);
        let (mut stable, mut time, mut steps, mut next_check, mut last, mut cell_updates);
        match resume {
            Some(c) => {
                values = padded(&c.values);
                monitor = convergence::Monitor::from_snapshot(c.snapshot.clone());
                (stable, time, steps, next_check, cell_updates) =
                    (c.stable, c.time, c.step, c.next_check, c.cell_updates);
                last = c.last.map(|(sign_changes, zero_level, residual)| convergence::Check {
                    sign_changes,
                    zero_level,
                    residual,
                });
            }
            None => {
                values = padded(initial);
                monitor = convergence::Monitor::new(initial);
                (stable, time, steps, next_check, last, cell_updates) = (0, 0.0, 0, 1.0, None, 0);
            }
        }
        let mut stop = StopReason::HorizonReached;
        let progress = |time: f64, steps: usize, last: Option<convergence::Check>| Progress {
            fraction: (time / horizon).min(1.0),
            step: steps,
            time,
            residual: last.map(|c| c.residual),
        };
        if !on_progress(&progress(time, steps, last)) {
            return Err(SolveError::Cancelled);
        }
        while time < horizon {
            let remaining = horizon - time;
            // The last step lands exactly on the horizon; a sliver shorter than a millionth of a
            // step is folded into the step before it.
            let h = if remaining <= self.dt * (1.0 + 1e-6) { remaining } else { self.dt };
            stepper.step::<S>(&mut values, h as f32, target);
            steps += 1;
            cell_updates += per_step;
            time = if h == remaining { horizon } else { time + h };
            let mut converged = false;
            if time >= next_check - 1e-9 * self.dt {
                let check = monitor
                    .check(&self.lines, &values[..len])
                    .map_err(|point| SolveError::NonFiniteValue { point, which: "computed" })?;
                stable = if convergence::still(&check, self.cfg.tolerance) { stable + 1 } else { 0 };
                converged = convergence::converged(stable, check.residual, threshold);
                last = Some(check);
                while next_check <= time + 1e-9 * self.dt {
                    next_check += 1.0;
                }
            }
            if !on_progress(&progress(time, steps, last)) {
                return Err(SolveError::Cancelled);
            }
            if converged && self.cfg.stop_on_convergence {
                stop = StopReason::Converged;
                break;
            }
            if time < horizon && checkpoints.due() {
                checkpoints.save(CheckpointView {
                    step: steps,
                    time,
                    dt: self.dt,
                    next_check,
                    stable,
                    last: last.map(|c| (c.sign_changes, c.zero_level, c.residual)),
                    cell_updates,
                    values: &values[..len],
                    snapshot: monitor.snapshot(),
                });
            }
        }
        let report = SolveReport {
            stop,
            steps,
            rk_stages: stepper.stages(),
            time_reached: time,
            dt: self.dt,
            residual: last.map(|c| c.residual),
            threshold,
            sign_changes_last_second: last.map(|c| c.sign_changes),
            zero_level_points: last.map(|c| c.zero_level),
            allowed_sign_changes: last.map(|c| convergence::allowed(&c, self.cfg.tolerance)),
            stable_seconds: stable,
            seconds: self.started.elapsed().as_secs_f64(),
            cell_updates,
            resumed: resume.map(|c| Resumed { step: c.step, time: c.time }),
            reused: false,
        };
        values.truncate(len);
        Ok((values, report))
    }
}

/// A copy of `values` followed by `TAIL` zeros.
fn padded(values: &[f32]) -> Vec<f32> {
    let mut v = Vec::with_capacity(values.len() + lines::TAIL);
    v.extend_from_slice(values);
    v.resize(values.len() + lines::TAIL, 0.0);
    v
}
