//! The global CBF, computed (`global_cbf: {"refine": true}`; docs/method.md, "The global CBF,
//! computed"): one CBF valid in every mode, the paper's baseline, computed by the same solver.
//!
//! From `B = l = min_q c_q` (each mode's constraint, tightened as every refinement's is), the CBVF
//! whose Hamiltonian is the minimum over the modes of each mode's
//! `H(x, p) = min_q max_{u in U_q} p·(f_q + g_q u)`: the mode may change at any instant and the
//! controller knows it, so its zero-superlevel set is the largest set that every mode can keep.
//! The filter enforces it with the current mode's dynamics, so it is then repaired in every mode
//! (`repair`), mode after mode until no mode takes anything out.
//!
//! Owns: the global solve's target, its call through `solve::run_solve_over` and its repair. It
//! must not know about the other solves of a synthesis, storage or the filter.

use std::sync::atomic::AtomicBool;

use crate::levelset::SolveReport;
use crate::sets::min_grids;
use crate::spec::{Automaton, Mode};

use super::repair::{self, RepairGrid, RepairSummary};
use super::reuse::SolveRunner;
use super::solve::{run_solve_over, ProgressTracker};
use super::{check_finite, tighten, GlobalReport, SetVolume, SolveSummary, SynthesisError, SynthesisProgress};

/// The progress stage of the global solve.
pub const STAGE: &str = "global";

/// Passes of the repair over every mode before giving up (the summary then says it did not settle).
const MAX_PASSES: usize = 8;

/// The computed global CBF: the grid `global`, its solve and its repair.
pub(super) struct ComputedGlobal {
    pub values: Vec<f32>,
    pub solve: SolveReport,
    pub repair: RepairSummary,
}

impl ComputedGlobal {
    pub fn report(&self) -> GlobalReport {
        GlobalReport {
            safe: SetVolume::of(&self.values),
            solve: SolveSummary::from(&self.solve),
            repair: self.repair.clone(),
        }
    }
}

/// Computes the grid `global` (solved, then repaired in every mode), reporting progress into
/// `slot`.
pub(super) fn global_cbf(
    runner: &dyn SolveRunner,
    aut: &Automaton,
    slot: usize,
    tracker: &ProgressTracker,
    on_progress: &(dyn Fn(&SynthesisProgress) + Sync),
    cancel: &AtomicBool,
) -> Result<ComputedGlobal, SynthesisError> {
    let grid = &aut.grid;
    let mut target: Option<Vec<f32>> = None;
    for mode in &aut.modes {
        let constraint = mode.constraint.as_ref().expect("validated: a computed global CBF has every constraint");
        let samples = grid.sample(|x| constraint.eval(x));
        check_finite(grid, &samples, &mode.name, "constraint")?;
        let c = tighten::tightened(grid, constraint, &samples);
        target = Some(match target {
            None => c,
            Some(t) => min_grids(&t, &c),
        });
    }
    let target = target.expect("validated: an automaton has a mode");
    let modes: Vec<&Mode> = aut.modes.iter().collect();
    let (mut values, solve) =
        run_solve_over(runner, aut, &modes, &target, &target, STAGE, slot, tracker, on_progress, cancel)?;
    let repair = repair_in_every_mode(aut, &mut values);
    Ok(ComputedGlobal { values, solve, repair })
}

/// Repairs `values` in each mode in turn, passing over the modes again while some mode lowers a
/// node (lowering never raises a value, so a later mode cannot undo an earlier one's work, but it
/// can change the gradients an earlier mode's check saw).
fn repair_in_every_mode(aut: &Automaton, values: &mut Vec<f32>) -> RepairSummary {
    let mut total = RepairSummary { settled: true, ..RepairSummary::default() };
    for _ in 0..MAX_PASSES {
        let mut lowered = 0;
        let mut settled = true;
        for mode in &aut.modes {
            let mut grids = [RepairGrid { values: &mut *values, breaks: None }];
            let r = repair::repair(&aut.grid, mode, &mut grids, &|_| false);
            total.rounds += r.rounds;
            lowered += r.nodes_lowered;
            settled &= r.settled;
        }
        total.nodes_lowered += lowered;
        total.settled = settled && lowered == 0;
        if lowered == 0 || aut.modes.len() == 1 {
            total.settled = settled;
            break;
        }
    }
    total
}
