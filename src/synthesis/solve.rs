//! One level-set solve of a synthesis: every refinement (a mode's local CBF, a transition's refined
//! CBF) goes through `run_solve`, and the computed global CBF (several modes at once, not handed to
//! the runner: it is neither stored for reuse nor checkpointed) through `run_solve_over`; the one place where a solve meets the solver, the control reserve,
//! progress reporting and cancellation, and is handed to the synthesis's `SolveRunner` (which may
//! take it from a store of finished solves, or resume it from a checkpoint).
//!
//! Owns: that choke point and the progress shared by parallel solves. It must not decide which
//! solves run or in what order: the synthesis does; nor store anything: the runner does.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use crate::levelset::{self, ControlAffine, SolveError, SolveReport};
use crate::spec::{Automaton, Mode};

use super::reuse::{SolveInputs, SolveRunner};
use super::{reserve, SynthesisError, SynthesisProgress};

pub(super) struct ProgressTracker {
    pub(super) total: usize,
    pub(super) done: Mutex<Vec<f64>>,
}

impl ProgressTracker {
    pub(super) fn update(&self, slot: usize, fraction: f64) -> f64 {
        let mut done = self.done.lock().unwrap_or_else(|e| e.into_inner());
        done[slot] = fraction.clamp(0.0, 1.0);
        done.iter().sum::<f64>() / self.total as f64
    }
}

/// Runs one refinement: `initial` evolved backwards under `mode`'s dynamics (with the control
/// reserve) against `target` by `runner`, reporting progress into `slot` of `tracker`.
#[allow(clippy::too_many_arguments)]
pub(super) fn run_solve(
    runner: &dyn SolveRunner,
    aut: &Automaton,
    mode: &Mode,
    initial: &[f32],
    target: &[f32],
    stage: &str,
    slot: usize,
    tracker: &ProgressTracker,
    on_progress: &(dyn Fn(&SynthesisProgress) + Sync),
    cancel: &AtomicBool,
) -> Result<(Vec<f32>, SolveReport), SynthesisError> {
    let dynamics = reserve::Reserved::new(mode, reserve::RESERVE);
    let inputs = SolveInputs { grid: &aut.grid, mode, dynamics: &dynamics, cfg: &aut.solver, initial, target };
    guarded(stage, slot, tracker, on_progress, cancel, &mut |callback| runner.run(&inputs, callback))
}

/// As `run_solve`, under every mode of `modes` at once: the Hamiltonian is the minimum over the
/// modes' (each with the control reserve), as the computed global CBF needs. One mode is
/// `run_solve`.
#[allow(clippy::too_many_arguments)]
pub(super) fn run_solve_over(
    runner: &dyn SolveRunner,
    aut: &Automaton,
    modes: &[&Mode],
    initial: &[f32],
    target: &[f32],
    stage: &str,
    slot: usize,
    tracker: &ProgressTracker,
    on_progress: &(dyn Fn(&SynthesisProgress) + Sync),
    cancel: &AtomicBool,
) -> Result<(Vec<f32>, SolveReport), SynthesisError> {
    if let [mode] = modes {
        return run_solve(runner, aut, mode, initial, target, stage, slot, tracker, on_progress, cancel);
    }
    let reserved: Vec<reserve::Reserved> = modes.iter().map(|m| reserve::Reserved::new(m, reserve::RESERVE)).collect();
    let dynamics: Vec<&dyn ControlAffine> = reserved.iter().map(|r| r as &dyn ControlAffine).collect();
    guarded(stage, slot, tracker, on_progress, cancel, &mut |callback| {
        levelset::solve_min_over(&aut.grid, &dynamics, initial, target, &aut.solver, callback)
    })
}

/// A solve's values and report.
type Solved = Result<(Vec<f32>, SolveReport), SolveError>;

/// What a solve reports its progress to; `false` cancels it.
type ProgressFn<'a> = dyn FnMut(&levelset::Progress) -> bool + 'a;

/// Runs `solve` with progress into `slot` of `tracker` and cancellation, and names its errors.
fn guarded(
    stage: &str,
    slot: usize,
    tracker: &ProgressTracker,
    on_progress: &(dyn Fn(&SynthesisProgress) + Sync),
    cancel: &AtomicBool,
    solve: &mut dyn FnMut(&mut ProgressFn) -> Solved,
) -> Result<(Vec<f32>, SolveReport), SynthesisError> {
    if cancel.load(Ordering::Relaxed) {
        return Err(SynthesisError::Cancelled);
    }
    let mut callback = |p: &levelset::Progress| {
        let overall = tracker.update(slot, p.fraction);
        on_progress(&SynthesisProgress {
            fraction: overall,
            stage: stage.to_string(),
            step: p.step,
            residual: p.residual,
        });
        !cancel.load(Ordering::Relaxed)
    };
    let result = solve(&mut callback);
    tracker.update(slot, 1.0);
    match result {
        Ok(r) => Ok(r),
        Err(SolveError::Cancelled) => Err(SynthesisError::Cancelled),
        Err(e) => Err(SynthesisError::Solver { stage: stage.to_string(), source: e }),
    }
}
