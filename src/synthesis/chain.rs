//! Step 2 of the synthesis under both semantics: which set each transition is refined against,
//! and in what order the transitions are solved (docs/method.md, "Consecutive switches").
//!
//! - `paper` (Algorithm 1 as published): every transition against the next mode's local set
//!   `C_q'`, all in parallel.
//! - `chained`: every transition against the next mode's certified set `C*_q'`. Without cycles
//!   in reverse topological order, in waves: a transition is solved once every transition out of
//!   its target has been (its target's `C*` is final), the transitions of one wave in parallel.
//!   With cycles in rounds, from `C*_q = C_q`: a round solves, against the `C*` of the round
//!   before, every transition whose target's `C*` changed sign (all of them in the first round),
//!   warm-started from its previous refined CBF, and keeps the pointwise minimum with that CBF, so
//!   that the sets only shrink. The rounds end at the greatest fixed point on the grid: when a
//!   round changes the sign of no node of any `C*` (or changes only sets that no transition is
//!   refined against).
//!
//! A reset map is read in every case: the next set is taken at `R(x)` (`landing`). Once every
//! transition out of a mode has been refined (in a wave, in a round), the mode's refined CBFs are
//! repaired together (`repair`: states where the filter's QP would be infeasible are taken out)
//! before its `C*` is formed and read by the transitions into it.
//!
//! Owns: the order, the rounds, their report and the target of each solve. It must not reach the
//! solver but through `run_solve`.

use std::sync::atomic::AtomicBool;
use std::sync::Mutex;

use rayon::prelude::*;

use crate::levelset::SolveReport;
use crate::sets::min_grids;
use crate::spec::{Automaton, Semantics};

use super::grids::{ModeGrids, TransitionGrids};
use super::landing::{landing, NextSet};
use super::repair::{self, RepairGrid, RepairSummary};
use super::report::{ChainReport, RoundReport, SignChanges};
use super::solve::{run_solve, ProgressTracker};
use super::{switching, SynthesisError, SynthesisProgress};

/// The most rounds a cyclic automaton is given to reach its fixed point.
pub const MAX_ROUNDS: usize = 64;

/// What step 2 needs: the automaton, its modes' local CBFs and its sampled guards, and where
/// progress goes.
pub(super) struct Step2<'a> {
    /// Where every solve goes (computed, or taken from a store of finished solves).
    pub runner: &'a dyn super::reuse::SolveRunner,
    pub aut: &'a Automaton,
    pub modes: &'a [ModeGrids],
    pub guards: &'a [Vec<f32>],
    /// Each guard as its refined CBF sees it (`switching::target_guard`): where the gradient is
    /// taken one-sided.
    pub breaks: &'a [Vec<f32>],
    /// The tracker slot of transition 0 (transition k reports into `first_slot + k`).
    pub first_slot: usize,
    pub tracker: &'a ProgressTracker,
    pub on_progress: &'a (dyn Fn(&SynthesisProgress) + Sync),
    pub cancel: &'a AtomicBool,
}

/// What step 2 computes: every transition's grids and last solve, every mode's `C*_q`, and how
/// the chain was solved (`None` for the paper's semantics).
pub(super) struct Refined {
    pub transitions: Vec<TransitionGrids>,
    pub solves: Vec<SolveReport>,
    pub safe: Vec<Vec<f32>>,
    pub chain: Option<ChainReport>,
    /// Per mode with transitions: what its last repair took out.
    pub repairs: Vec<Option<RepairSummary>>,
}

/// The transitions in reverse topological order, in waves that can be solved in parallel; `None`
/// when they form a cycle.
pub fn waves(aut: &Automaton) -> Option<Vec<Vec<usize>>> {
    let count = aut.transitions.len();
    let mut final_mode: Vec<bool> = (0..aut.modes.len()).map(|q| aut.outgoing(q).next().is_none()).collect();
    let mut done = vec![false; count];
    let mut out = Vec::new();
    while done.iter().any(|d| !d) {
        let wave: Vec<usize> = (0..count).filter(|&k| !done[k] && final_mode[aut.transitions[k].to]).collect();
        if wave.is_empty() {
            return None;
        }
        for &k in &wave {
            done[k] = true;
        }
        for (q, f) in final_mode.iter_mut().enumerate() {
            *f = *f || aut.outgoing(q).all(|k| done[k]);
        }
        out.push(wave);
    }
    Some(out)
}

/// Whether the synthesis of `aut` iterates rounds (chained semantics over a cycle).
pub fn iterates(aut: &Automaton) -> bool {
    aut.semantics == Semantics::Chained && waves(aut).is_none()
}

/// `dry-ice`: a transition's name in the report.
fn name(aut: &Automaton, k: usize) -> String {
    let t = &aut.transitions[k];
    format!("{}-{}", aut.modes[t.from].name, aut.modes[t.to].name)
}

/// `C*_q` from the refined CBFs of `q`'s outgoing transitions (`h_q` where there is none).
fn certified(aut: &Automaton, q: usize, modes: &[ModeGrids], refined: &[Option<TransitionGrids>]) -> Vec<f32> {
    let mut safe: Option<Vec<f32>> = None;
    for k in aut.outgoing(q) {
        let r = &refined[k].as_ref().expect("every outgoing transition is refined before C*").refined;
        safe = Some(match safe {
            None => r.clone(),
            Some(s) => min_grids(&s, r),
        });
    }
    safe.unwrap_or_else(|| modes[q].local.clone())
}

/// The next mode's local set as the synthesis reads it: the analytic CBF where the spec's is
/// used as given, else the grid.
fn local_set<'a>(aut: &'a Automaton, modes: &'a [ModeGrids], q: usize) -> NextSet<'a> {
    let mode = &aut.modes[q];
    if mode.refine_cbf {
        NextSet::Grid(&modes[q].local)
    } else {
        NextSet::Analytic { cbf: &mode.cbf, samples: &modes[q].local }
    }
}

impl Step2<'_> {
    /// Runs step 2 as `aut.semantics` says.
    pub(super) fn run(&self) -> Result<Refined, SynthesisError> {
        let aut = self.aut;
        match (aut.semantics, waves(aut)) {
            (Semantics::Paper, _) => {
                let all: Vec<usize> = (0..aut.transitions.len()).collect();
                let mut refined = vec![None; all.len()];
                let mut solves = vec![None; all.len()];
                let safe: Vec<Vec<f32>> = self.modes.iter().map(|m| m.local.clone()).collect();
                self.solve_wave(&all, &safe, false, &mut refined, &mut solves, 1, None)?;
                let mut repairs = vec![None; aut.modes.len()];
                self.repair_solved(&all, &mut refined, &mut repairs);
                Ok(self.finish(refined, solves, None, repairs))
            }
            (Semantics::Chained, Some(order)) => {
                let mut refined = vec![None; aut.transitions.len()];
                let mut solves = vec![None; aut.transitions.len()];
                let mut safe: Vec<Vec<f32>> = self.modes.iter().map(|m| m.local.clone()).collect();
                let mut repairs = vec![None; aut.modes.len()];
                for wave in &order {
                    self.solve_wave(wave, &safe, true, &mut refined, &mut solves, 1, None)?;
                    for q in self.repair_solved(wave, &mut refined, &mut repairs) {
                        safe[q] = certified(aut, q, self.modes, &refined);
                    }
                }
                let order = order.iter().map(|w| w.iter().map(|&k| name(aut, k)).collect()).collect();
                let chain = ChainReport { cyclic: false, order, rounds: Vec::new(), fixed_point: true };
                Ok(self.finish(refined, solves, Some(chain), repairs))
            }
            (Semantics::Chained, None) => self.rounds(),
        }
    }

    /// The rounds of a cyclic automaton, to the greatest fixed point.
    fn rounds(&self) -> Result<Refined, SynthesisError> {
        let aut = self.aut;
        let mut refined: Vec<Option<TransitionGrids>> = vec![None; aut.transitions.len()];
        let mut solves = vec![None; aut.transitions.len()];
        let mut safe: Vec<Vec<f32>> = self.modes.iter().map(|m| m.local.clone()).collect();
        let mut todo: Vec<usize> = (0..aut.transitions.len()).collect();
        let mut rounds = Vec::new();
        let mut fixed_point = false;
        let mut repairs = vec![None; aut.modes.len()];
        // Round 1 reports into the synthesis' tracker, which counts one round more; each later
        // round takes half of the progress still to go.
        let mut base = 0f64;
        for round in 1..=MAX_ROUNDS {
            let progress = (round > 1).then(|| {
                let tracker = ProgressTracker { total: todo.len(), done: Mutex::new(vec![0.0; todo.len()]) };
                (tracker, base)
            });
            let progress = progress.as_ref().map(|(t, b)| (t, *b));
            self.solve_wave(&todo, &safe, true, &mut refined, &mut solves, round, progress)?;
            self.repair_solved(&todo, &mut refined, &mut repairs);
            base = if round == 1 { self.tracker.update(self.first_slot, 1.0) } else { base + 0.5 * (1.0 - base) };
            let mut sign_changes = Vec::new();
            let mut changed = vec![false; aut.modes.len()];
            for q in 0..aut.modes.len() {
                if aut.outgoing(q).next().is_none() {
                    continue;
                }
                let next = certified(aut, q, self.modes, &refined);
                let count = next.iter().zip(&safe[q]).filter(|(a, b)| (**a >= 0.0) != (**b >= 0.0)).count();
                changed[q] = count > 0;
                sign_changes.push(SignChanges { mode: aut.modes[q].name.clone(), count });
                safe[q] = next;
            }
            let total = sign_changes.iter().map(|c| c.count).sum();
            rounds.push(RoundReport {
                round,
                solved: todo.iter().map(|&k| name(aut, k)).collect(),
                sign_changes,
                total_sign_changes: total,
            });
            todo = (0..aut.transitions.len()).filter(|&k| changed[aut.transitions[k].to]).collect();
            if total == 0 || todo.is_empty() {
                fixed_point = true;
                break;
            }
        }
        let chain = ChainReport { cyclic: true, order: Vec::new(), rounds, fixed_point };
        Ok(self.finish(refined, solves, Some(chain), repairs))
    }

    /// Repairs every mode all of whose outgoing transitions are refined and one of which is in
    /// `solved`; returns those modes.
    fn repair_solved(
        &self,
        solved: &[usize],
        refined: &mut [Option<TransitionGrids>],
        repairs: &mut [Option<RepairSummary>],
    ) -> Vec<usize> {
        let aut = self.aut;
        let modes: Vec<usize> = (0..aut.modes.len())
            .filter(|&q| aut.outgoing(q).all(|k| refined[k].is_some()) && aut.outgoing(q).any(|k| solved.contains(&k)))
            .collect();
        for &q in &modes {
            repairs[q] = Some(self.repair_mode(q, refined));
        }
        modes
    }

    /// Certifies mode `q`'s refined CBFs together, as the filter enforces them (`repair`).
    fn repair_mode(&self, q: usize, refined: &mut [Option<TransitionGrids>]) -> RepairSummary {
        let aut = self.aut;
        let outgoing: Vec<usize> = aut.outgoing(q).collect();
        let mut taken: Vec<Vec<f32>> = outgoing
            .iter()
            .map(|&k| refined[k].as_mut().map(|g| std::mem::take(&mut g.refined)).unwrap_or_default())
            .collect();
        let summary = {
            let mut grids: Vec<RepairGrid<'_>> = taken
                .iter_mut()
                .zip(&outgoing)
                .map(|(values, &k)| RepairGrid { values, breaks: Some(&self.breaks[k][..]) })
                .collect();
            let switched = |x: &[f64]| outgoing.iter().any(|&k| aut.transitions[k].guard.value(x) >= 0.0);
            repair::repair(&aut.grid, &aut.modes[q], &mut grids, &switched)
        };
        for (values, &k) in taken.into_iter().zip(&outgoing) {
            if let Some(g) = refined[k].as_mut() {
                g.refined = values;
            }
        }
        summary
    }

    /// Solves the transitions `wave` in parallel against `safe` (chained) or the local sets,
    /// into `refined` and `solves`. A transition solved before is warm-started from its refined
    /// CBF and kept below it. `progress`: a later round's own tracker and the overall fraction
    /// it starts from (`None`: the synthesis' tracker).
    #[allow(clippy::too_many_arguments)]
    fn solve_wave(
        &self,
        wave: &[usize],
        safe: &[Vec<f32>],
        chained: bool,
        refined: &mut [Option<TransitionGrids>],
        solves: &mut [Option<SolveReport>],
        round: usize,
        progress: Option<(&ProgressTracker, f64)>,
    ) -> Result<(), SynthesisError> {
        let aut = self.aut;
        let results: Vec<Result<(TransitionGrids, SolveReport), SynthesisError>> = wave
            .par_iter()
            .enumerate()
            .map(|(i, &k)| {
                let t = &aut.transitions[k];
                let terminal = aut.outgoing(t.to).next().is_none();
                let next =
                    if chained && !terminal { NextSet::Grid(&safe[t.to]) } else { local_set(aut, self.modes, t.to) };
                let previous = refined[k].as_ref().map(|g| g.refined.as_slice());
                let stage = match round {
                    1 => format!("refine {}", name(aut, k)),
                    r => format!("refine {} (round {r})", name(aut, k)),
                };
                match progress {
                    None => {
                        self.solve_one(k, next, previous, &stage, self.tracker, self.first_slot + k, self.on_progress)
                    }
                    Some((tracker, base)) => {
                        let scaled = |p: &SynthesisProgress| {
                            (self.on_progress)(&SynthesisProgress {
                                fraction: base + 0.5 * (1.0 - base) * p.fraction,
                                ..p.clone()
                            })
                        };
                        self.solve_one(k, next, previous, &stage, tracker, i, &scaled)
                    }
                }
            })
            .collect();
        for (&k, r) in wave.iter().zip(results) {
            let (grids, report) = r?;
            refined[k] = Some(grids);
            solves[k] = Some(report);
        }
        Ok(())
    }

    /// One transition's refinement against `next` read where it lands, from `previous` where it
    /// was solved before (then kept below it).
    #[allow(clippy::too_many_arguments)]
    fn solve_one(
        &self,
        k: usize,
        next: NextSet,
        previous: Option<&[f32]>,
        stage: &str,
        tracker: &ProgressTracker,
        slot: usize,
        on_progress: &(dyn Fn(&SynthesisProgress) + Sync),
    ) -> Result<(TransitionGrids, SolveReport), SynthesisError> {
        let aut = self.aut;
        let t = &aut.transitions[k];
        let h_q = &self.modes[t.from].local;
        let next_at_landing = landing(&aut.grid, t, next);
        let sets = switching::switching_sets(&aut.grid, h_q, &next_at_landing, &self.guards[k]);
        let l = sets.target;
        let initial = min_grids(previous.unwrap_or(h_q), &l);
        let mode = &aut.modes[t.from];
        let (mut refined, report) =
            run_solve(self.runner, aut, mode, &initial, &l, stage, slot, tracker, on_progress, self.cancel)?;
        if let Some(p) = previous {
            refined = min_grids(&refined, p);
        }
        // `back_unsafe` is formed once the mode's grids are repaired (`synthesize`).
        let back_unsafe = Vec::new();
        let (safe_switching, unsafe_switching) = (sets.safe_switching, sets.unsafe_switching);
        Ok((TransitionGrids { refined, safe_switching, unsafe_switching, back_unsafe }, report))
    }

    fn finish(
        &self,
        refined: Vec<Option<TransitionGrids>>,
        solves: Vec<Option<SolveReport>>,
        chain: Option<ChainReport>,
        repairs: Vec<Option<RepairSummary>>,
    ) -> Refined {
        let aut = self.aut;
        let safe = (0..aut.modes.len()).map(|q| certified(aut, q, self.modes, &refined)).collect();
        Refined {
            transitions: refined.into_iter().map(|g| g.expect("every transition is refined")).collect(),
            solves: solves.into_iter().map(|s| s.expect("every transition is solved")).collect(),
            safe,
            chain,
            repairs,
        }
    }
}

/// Where each transition lands in its next mode's final certified set: `C*_q'(R(x))`, for the
/// switching check of Theorem 2.
pub(super) fn landings<'a>(aut: &'a Automaton, modes: &'a [ModeGrids]) -> Vec<std::borrow::Cow<'a, [f32]>> {
    aut.transitions
        .iter()
        .map(|t| {
            let terminal = aut.outgoing(t.to).next().is_none();
            let next = if terminal { local_set(aut, modes, t.to) } else { NextSet::Grid(&modes[t.to].safe) };
            landing(&aut.grid, t, next)
        })
        .collect()
}
