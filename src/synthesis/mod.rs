//! Switch-aware CBF synthesis: Algorithm 1 of the paper and the checks of Theorem 2.
//!
//! Owns: turning a validated `Automaton` into every grid of docs/contract.md (per mode `initial`,
//! `local`, `safe`; per transition `safe_switching`, `unsafe_switching`, `refined`, `back_unsafe`;
//! the computed global CBF `global`) and the `SynthesisReport` (set volumes, solver convergence,
//! the three Theorem 2 conditions). It is a pure function of the automaton: no storage, no HTTP,
//! no threads beyond rayon.
//!
//! The parts: `grids` (names and containers), `report` (the report's shape), `theorem2` (the
//! checks), `chain` (step 2 under either semantics: the order, the rounds of a cycle), `landing`
//! (the next mode's set read where a reset lands), `global` (the computed global CBF); this file
//! runs the steps in order.

mod certificate;
pub mod chain;
mod global;
mod grids;
pub mod landing;
mod repair;
mod report;
pub mod reserve;
pub mod reuse;
mod solve;
pub mod switching;
mod theorem2;
pub mod tighten;

use std::sync::atomic::AtomicBool;
use std::sync::Mutex;
use std::time::Instant;

use serde::Serialize;
use thiserror::Error;

use crate::grid::{Grid, MAX_AXES};
use crate::levelset::{ControlAffine, SolveError};
use crate::spec::{Automaton, Mode, Semantics};
use solve::{run_solve, ProgressTracker};

pub use grids::{GridKey, GridKind, ModeGrids, Synthesis, TransitionGrids};
pub use report::{
    ChainReport, FeasibilityCheck, GlobalReport, GuardCheck, ModeReport, NonEmptyCheck, RoundReport, SetVolume,
    SignChanges, SolveSummary, SwitchCheck, SynthesisReport, TheoremChecks, TransitionReport,
};

/// Why a synthesis could not be completed.
#[derive(Debug, Error)]
pub enum SynthesisError {
    #[error("mode `{mode}`: {what} is not finite at grid point {point:?} (state {state:?})")]
    NonFinite { mode: String, what: String, point: Vec<usize>, state: Vec<f64> },
    #[error("{stage}: {source}")]
    Solver { stage: String, source: SolveError },
    #[error("cancelled")]
    Cancelled,
}

/// What a running synthesis reports.
#[derive(Debug, Clone, Serialize)]
pub struct SynthesisProgress {
    /// Overall fraction done, 0 to 1.
    pub fraction: f64,
    /// The solve currently running, for example `refine dry-ice`.
    pub stage: String,
    pub step: usize,
    pub residual: Option<f64>,
}

/// Runs Algorithm 1 on `aut`, computing every solve. `on_progress` may be called from several
/// threads; `cancel` stops the synthesis within one solver step.
pub fn synthesize(
    aut: &Automaton,
    on_progress: &(dyn Fn(&SynthesisProgress) + Sync),
    cancel: &AtomicBool,
) -> Result<Synthesis, SynthesisError> {
    synthesize_with(aut, &reuse::Direct, on_progress, cancel)
}

/// `synthesize` with every solve handed to `runner` (which may reuse or resume it).
pub fn synthesize_with(
    aut: &Automaton,
    runner: &dyn reuse::SolveRunner,
    on_progress: &(dyn Fn(&SynthesisProgress) + Sync),
    cancel: &AtomicBool,
) -> Result<Synthesis, SynthesisError> {
    let started = Instant::now();
    let grid = &aut.grid;
    let refine_count = aut.modes.iter().filter(|m| m.refine_cbf).count();
    // A cyclic automaton's later rounds are counted as one more round's worth of solves.
    let rounds_counted = if chain::iterates(aut) { 2 } else { 1 };
    let global_slot = aut.computes_global_cbf().then_some(refine_count + rounds_counted * aut.transitions.len());
    let total_solves =
        (refine_count + rounds_counted * aut.transitions.len() + usize::from(global_slot.is_some())).max(1);
    let tracker = ProgressTracker { total: total_solves, done: Mutex::new(vec![0.0; total_solves]) };

    // Dynamics must be finite everywhere on the grid before anything is solved.
    for mode in &aut.modes {
        check_dynamics(grid, mode)?;
    }

    // Step 1: local CBFs, the modes in parallel; the global CBF, when computed, beside them.
    let mut refine_slots = vec![None; aut.modes.len()];
    for (slot, q) in aut.modes.iter().enumerate().filter(|(_, m)| m.refine_cbf).map(|(q, _)| q).enumerate() {
        refine_slots[q] = Some(slot);
    }
    let local_cbfs = || -> Vec<Result<(ModeGrids, Option<SolveSummary>), SynthesisError>> {
        use rayon::prelude::*;
        aut.modes
            .par_iter()
            .enumerate()
            .map(|(q, mode)| {
                let initial = grid.sample(|x| mode.cbf.eval(x));
                check_finite(grid, &initial, &mode.name, "cbf")?;
                match (mode.refine_cbf, refine_slots[q]) {
                    (true, Some(slot)) => {
                        let constraint = mode.constraint.as_ref().expect("validated: refine_cbf has a constraint");
                        let samples = grid.sample(|x| constraint.eval(x));
                        check_finite(grid, &samples, &mode.name, "constraint")?;
                        let target = tighten::tightened(grid, constraint, &samples);
                        let stage = format!("refine {}", mode.name);
                        let (local, report) = run_solve(
                            runner,
                            aut,
                            mode,
                            &initial,
                            &target,
                            &stage,
                            slot,
                            &tracker,
                            on_progress,
                            cancel,
                        )?;
                        Ok((ModeGrids { initial, local, safe: Vec::new() }, Some(SolveSummary::from(&report))))
                    }
                    _ => Ok((ModeGrids { local: initial.clone(), initial, safe: Vec::new() }, None)),
                }
            })
            .collect()
    };
    let global_cbf =
        || global_slot.map(|slot| global::global_cbf(runner, aut, slot, &tracker, on_progress, cancel)).transpose();
    let (step1, global) = rayon::join(local_cbfs, global_cbf);
    let mut modes = Vec::with_capacity(aut.modes.len());
    let mut refinements = Vec::with_capacity(aut.modes.len());
    for r in step1 {
        let (g, rep) = r?;
        modes.push(g);
        refinements.push(rep);
    }
    let global = global?;
    // Computed local CBFs are certified in their own mode before anything is refined against them.
    let mut local_repairs: Vec<Option<repair::RepairSummary>> = vec![None; aut.modes.len()];
    for (q, mode) in aut.modes.iter().enumerate().filter(|(_, m)| m.refine_cbf) {
        let mut grids = [repair::RepairGrid { values: &mut modes[q].local, breaks: None }];
        local_repairs[q] = Some(repair::repair(grid, mode, &mut grids, &|_| false));
    }

    // Step 2: every transition, against the next mode's local set (paper) or certified set
    // (chained), in parallel where the order allows.
    let guards: Vec<Vec<f32>> = aut.transitions.iter().map(|t| t.guard.sample(grid)).collect();
    for (k, g) in guards.iter().enumerate() {
        check_finite(grid, g, &aut.modes[aut.transitions[k].from].name, "the guard")?;
    }
    let breaks: Vec<Vec<f32>> = guards.iter().map(|g| switching::target_guard(grid, g)).collect();
    let step2 = chain::Step2 {
        runner,
        aut,
        modes: &modes,
        guards: &guards,
        breaks: &breaks,
        first_slot: refine_count,
        tracker: &tracker,
        on_progress,
        cancel,
    }
    .run()?;
    let (mut transitions, solves, safe_repairs) = (step2.transitions, step2.solves, step2.repairs);
    for (mode_grids, safe) in modes.iter_mut().zip(step2.safe) {
        mode_grids.safe = safe;
    }
    // `back_unsafe` from the certified (repaired) grids.
    for (k, t) in aut.transitions.iter().enumerate() {
        transitions[k].back_unsafe = switching::back_unsafe(&modes[t.from].local, &transitions[k].refined);
    }

    let landings = chain::landings(aut, &modes);
    let theorem2 = theorem2::theorem2_checks(aut, &modes, &transitions, &guards, &landings);
    let report = SynthesisReport {
        semantics: match aut.semantics {
            Semantics::Chained => "chained".into(),
            Semantics::Paper => "paper".into(),
        },
        chain: step2.chain,
        grid_points: grid.len(),
        shape: grid.shape().to_vec(),
        modes: aut
            .modes
            .iter()
            .enumerate()
            .map(|(q, m)| ModeReport {
                name: m.name.clone(),
                initial: SetVolume::of(&modes[q].initial),
                local: SetVolume::of(&modes[q].local),
                safe: SetVolume::of(&modes[q].safe),
                refinement: refinements[q].clone(),
                local_repair: local_repairs[q].clone(),
                safe_repair: safe_repairs[q].clone(),
            })
            .collect(),
        transitions: aut
            .transitions
            .iter()
            .enumerate()
            .map(|(k, t)| TransitionReport {
                from: aut.modes[t.from].name.clone(),
                to: aut.modes[t.to].name.clone(),
                guard: SetVolume::of(&guards[k]),
                safe_switching: SetVolume::of(&transitions[k].safe_switching),
                unsafe_switching: SetVolume::of(&transitions[k].unsafe_switching),
                refined: SetVolume::of(&transitions[k].refined),
                back_unsafe: SetVolume::of(&transitions[k].back_unsafe),
                solve: SolveSummary::from(&solves[k]),
            })
            .collect(),
        global: global.as_ref().map(global::ComputedGlobal::report),
        theorem2,
        seconds: started.elapsed().as_secs_f64(),
    };
    on_progress(&SynthesisProgress { fraction: 1.0, stage: "done".into(), step: 0, residual: None });
    Ok(Synthesis { shape: grid.shape().to_vec(), modes, transitions, global: global.map(|g| g.values), report })
}

fn locate(grid: &Grid, node: usize) -> (Vec<usize>, Vec<f64>) {
    let n = grid.ndim();
    let mut idx = vec![0usize; n];
    let mut x = vec![0f64; n];
    grid.unravel(node, &mut idx);
    grid.point(node, &mut x);
    (idx, x)
}

fn check_finite(grid: &Grid, values: &[f32], mode: &str, what: &str) -> Result<(), SynthesisError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(node) => {
            let (point, state) = locate(grid, node);
            Err(SynthesisError::NonFinite { mode: mode.into(), what: what.into(), point, state })
        }
    }
}

fn check_dynamics(grid: &Grid, mode: &Mode) -> Result<(), SynthesisError> {
    use rayon::prelude::*;
    let n = grid.ndim();
    let m = mode.n_controls();
    let bad = (0..grid.len()).into_par_iter().find_first(|&node| {
        let mut x = [0f64; MAX_AXES];
        grid.point(node, &mut x[..n]);
        let mut f = [0f64; MAX_AXES];
        let mut g = vec![0f64; n * m];
        mode.eval(&x[..n], &mut f[..n], &mut g);
        !(f[..n].iter().all(|v| v.is_finite()) && g.iter().all(|v| v.is_finite()))
    });
    match bad {
        None => Ok(()),
        Some(node) => {
            let (point, state) = locate(grid, node);
            let mut f = vec![0f64; n];
            let mut g = vec![0f64; n * m];
            mode.eval(&state, &mut f, &mut g);
            let what = match f.iter().position(|v| !v.is_finite()) {
                Some(i) => format!("f[{i}]"),
                None => {
                    let k = g.iter().position(|v| !v.is_finite()).unwrap_or(0);
                    format!("g[{}][{}]", k / m.max(1), k % m.max(1))
                }
            };
            Err(SynthesisError::NonFinite { mode: mode.name.clone(), what, point, state })
        }
    }
}
