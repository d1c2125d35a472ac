//! Switch-aware CBF synthesis: Algorithm 1 of the paper and the checks of Theorem 2.
//!
//! Owns: turning a validated `Automaton` into every grid of docs/contract.md (per mode `initial`,
//! `local`, `safe`; per transition `safe_switching`, `unsafe_switching`, `refined`, `back_unsafe`)
//! and the `SynthesisReport` (set volumes, solver convergence, the three Theorem 2 conditions). It
//! is a pure function of the automaton: no storage, no HTTP, no threads beyond rayon.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::barrier::GridBarrier;
use crate::filter::qp::{self, BoxQp, QpStatus};
use crate::grid::{Grid, ValueGrid, MAX_AXES};
use crate::levelset::{self, ControlAffine, SolveError, SolveReport, StopReason};
use crate::sets::{count_inside, min_grids};
use crate::spec::{Automaton, Mode};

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

/// The grids of one mode.
#[derive(Debug, Clone)]
pub struct ModeGrids {
    pub initial: Vec<f32>,
    pub local: Vec<f32>,
    pub safe: Vec<f32>,
}

impl ModeGrids {
    /// The values of a mode kind; `None` for a transition kind.
    pub fn get(&self, kind: GridKind) -> Option<&[f32]> {
        match kind {
            GridKind::Initial => Some(&self.initial),
            GridKind::Local => Some(&self.local),
            GridKind::Safe => Some(&self.safe),
            _ => None,
        }
    }
}

/// The grids of one transition.
#[derive(Debug, Clone)]
pub struct TransitionGrids {
    pub refined: Vec<f32>,
    pub safe_switching: Vec<f32>,
    pub unsafe_switching: Vec<f32>,
    pub back_unsafe: Vec<f32>,
}

impl TransitionGrids {
    /// The values of a transition kind; `None` for a mode kind.
    pub fn get(&self, kind: GridKind) -> Option<&[f32]> {
        match kind {
            GridKind::Refined => Some(&self.refined),
            GridKind::SafeSwitching => Some(&self.safe_switching),
            GridKind::UnsafeSwitching => Some(&self.unsafe_switching),
            GridKind::BackUnsafe => Some(&self.back_unsafe),
            _ => None,
        }
    }
}

/// Everything a synthesis computes.
#[derive(Debug, Clone)]
pub struct Synthesis {
    pub shape: Vec<usize>,
    pub modes: Vec<ModeGrids>,
    pub transitions: Vec<TransitionGrids>,
    pub report: SynthesisReport,
}

impl Synthesis {
    /// Every grid with its name (`dry.initial`, `dry-ice.refined`), modes first, each in
    /// the order of `GridKind::MODE` and `GridKind::TRANSITION`.
    pub fn named_grids<'a>(&'a self, aut: &'a Automaton) -> Vec<(GridKey, &'a [f32])> {
        let mut out = Vec::new();
        for (q, g) in self.modes.iter().enumerate() {
            for kind in GridKind::MODE {
                out.push((GridKey::mode(&aut.modes[q].name, kind), g.get(kind).unwrap_or_default()));
            }
        }
        for (k, g) in self.transitions.iter().enumerate() {
            let t = &aut.transitions[k];
            for kind in GridKind::TRANSITION {
                let key = GridKey::transition(&aut.modes[t.from].name, &aut.modes[t.to].name, kind);
                out.push((key, g.get(kind).unwrap_or_default()));
            }
        }
        out
    }

    pub fn value_grid(&self, values: &[f32]) -> ValueGrid {
        ValueGrid::new(self.shape.clone(), values.to_vec())
    }
}

/// What a stored grid holds (docs/contract.md, "What a synthesis computes"): three kinds per mode, four per transition. On
/// the wire, in the store and in file names each is its snake_case name (`safe_switching`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GridKind {
    /// `h_q` sampled on the grid: the mode's CBF as the spec gives it.
    Initial,
    /// The mode's local CBF: `h_q` refined against its `constraint` when `refine_cbf` is set, else `h_q`.
    Local,
    /// The mode's switch-aware CBF: the pointwise minimum of the refined CBFs of its outgoing
    /// transitions (its local CBF when it has none).
    Safe,
    /// `h_{q,q'}`: the local CBF refined by reachability so that its zero-superlevel set avoids the
    /// unsafe switching set.
    Refined,
    /// `min(g_G, h_q, h_q')`: the guard's states inside both `C_q` and `C_q'`.
    SafeSwitching,
    /// `min(g_G, h_q, -h_q')`: the unsafe switching set `U = (Guard ∩ C_q) \ C_q'`.
    UnsafeSwitching,
    /// `min(h_q, -h_{q,q'})`: the states of `C_q` the refinement took out (those that cannot avoid `U`).
    BackUnsafe,
}

impl GridKind {
    /// The kinds kept for every mode, in storage order.
    pub const MODE: [GridKind; 3] = [GridKind::Initial, GridKind::Local, GridKind::Safe];
    /// The kinds kept for every transition, in storage order.
    pub const TRANSITION: [GridKind; 4] =
        [GridKind::Refined, GridKind::SafeSwitching, GridKind::UnsafeSwitching, GridKind::BackUnsafe];

    /// The name on the wire, in the store and in file names.
    pub fn as_str(self) -> &'static str {
        match self {
            GridKind::Initial => "initial",
            GridKind::Local => "local",
            GridKind::Safe => "safe",
            GridKind::Refined => "refined",
            GridKind::SafeSwitching => "safe_switching",
            GridKind::UnsafeSwitching => "unsafe_switching",
            GridKind::BackUnsafe => "back_unsafe",
        }
    }

    /// The kind named `name`, if there is one.
    pub fn parse(name: &str) -> Option<GridKind> {
        GridKind::MODE.into_iter().chain(GridKind::TRANSITION).find(|k| k.as_str() == name)
    }

    /// The mode kind named `name`: `None` for a transition kind or no kind at all.
    pub fn parse_mode(name: &str) -> Option<GridKind> {
        GridKind::parse(name).filter(|k| k.of_mode())
    }

    /// The transition kind named `name`: `None` for a mode kind or no kind at all.
    pub fn parse_transition(name: &str) -> Option<GridKind> {
        GridKind::parse(name).filter(|k| !k.of_mode())
    }

    /// True for the kinds a mode has, false for those of a transition.
    pub fn of_mode(self) -> bool {
        GridKind::MODE.contains(&self)
    }

    /// The names of `kinds`, comma-separated (`initial, local, safe`), for messages.
    pub fn list(kinds: &[GridKind]) -> String {
        kinds.iter().map(|k| k.as_str()).collect::<Vec<_>>().join(", ")
    }
}

impl std::fmt::Display for GridKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for GridKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        GridKind::parse(s).ok_or_else(|| format!("unknown grid kind `{s}`"))
    }
}

/// The name of one stored grid: a mode's (`to` is `None`) or a transition's.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct GridKey {
    pub mode: String,
    /// The target mode for transition grids.
    pub to: Option<String>,
    pub kind: GridKind,
}

impl GridKey {
    pub fn mode(mode: &str, kind: GridKind) -> GridKey {
        GridKey { mode: mode.into(), to: None, kind }
    }
    pub fn transition(from: &str, to: &str, kind: GridKind) -> GridKey {
        GridKey { mode: from.into(), to: Some(to.into()), kind }
    }
    /// The export file stem: `dry.initial` or `dry-ice.refined`.
    pub fn file_stem(&self) -> String {
        match &self.to {
            None => format!("{}.{}", self.mode, self.kind),
            Some(to) => format!("{}-{}.{}", self.mode, to, self.kind),
        }
    }
}

/// Grid counts of one set.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SetVolume {
    pub count: usize,
    pub fraction: f64,
}

impl SetVolume {
    fn of(values: &[f32]) -> SetVolume {
        let count = count_inside(values);
        SetVolume { count, fraction: count as f64 / values.len().max(1) as f64 }
    }
}

/// How one level-set solve ended.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SolveSummary {
    pub stop: String,
    pub steps: usize,
    pub rk_stages: usize,
    pub time_reached: f64,
    pub dt: f64,
    pub residual: Option<f64>,
    pub seconds: f64,
}

impl From<&SolveReport> for SolveSummary {
    fn from(r: &SolveReport) -> Self {
        SolveSummary {
            stop: match r.stop {
                StopReason::Converged => "converged".into(),
                StopReason::HorizonReached => "horizon_reached".into(),
            },
            steps: r.steps,
            rk_stages: r.rk_stages,
            time_reached: r.time_reached,
            dt: r.dt,
            residual: r.residual,
            seconds: r.seconds,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ModeReport {
    pub name: String,
    pub initial: SetVolume,
    pub local: SetVolume,
    pub safe: SetVolume,
    /// The step-1 refinement, when `refine_cbf` is set.
    pub refinement: Option<SolveSummary>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TransitionReport {
    pub from: String,
    pub to: String,
    pub guard: SetVolume,
    pub safe_switching: SetVolume,
    pub unsafe_switching: SetVolume,
    pub refined: SetVolume,
    pub back_unsafe: SetVolume,
    pub solve: SolveSummary,
}

/// Condition 1 of Theorem 2 for one mode: its safe set `C*_q` is non-empty.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct NonEmptyCheck {
    pub mode: String,
    pub holds: bool,
    pub safe_count: usize,
}

/// Condition 2 for one transition: `C*_q ∩ C*_q' ∩ Guard` non-empty, or `C*_q ∩ Guard` empty.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SwitchCheck {
    pub from: String,
    pub to: String,
    pub holds: bool,
    pub safe_both_in_guard: usize,
    pub safe_from_in_guard: usize,
}

/// Condition 3 for one mode: at every node of `C*_q` some admissible control meets every
/// constraint of `K*_q`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FeasibilityCheck {
    pub mode: String,
    pub holds: bool,
    pub checked: usize,
    pub infeasible: usize,
    pub infeasible_fraction: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TheoremChecks {
    pub holds: bool,
    pub nonempty_safe_sets: Vec<NonEmptyCheck>,
    pub switching: Vec<SwitchCheck>,
    pub control_feasibility: Vec<FeasibilityCheck>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SynthesisReport {
    pub grid_points: usize,
    pub shape: Vec<usize>,
    pub modes: Vec<ModeReport>,
    pub transitions: Vec<TransitionReport>,
    pub theorem2: TheoremChecks,
    pub seconds: f64,
}

/// Runs Algorithm 1 on `aut`. `on_progress` may be called from several threads; `cancel` stops
/// the synthesis within one solver step.
pub fn synthesize(
    aut: &Automaton,
    on_progress: &(dyn Fn(&SynthesisProgress) + Sync),
    cancel: &AtomicBool,
) -> Result<Synthesis, SynthesisError> {
    let started = Instant::now();
    let grid = &aut.grid;
    let refine_count = aut.modes.iter().filter(|m| m.refine_cbf).count();
    let total_solves = (refine_count + aut.transitions.len()).max(1);
    let tracker = ProgressTracker { total: total_solves, done: Mutex::new(vec![0.0; total_solves]) };

    // Dynamics must be finite everywhere on the grid before anything is solved.
    for mode in &aut.modes {
        check_dynamics(grid, mode)?;
    }

    // Step 1: local CBFs, the modes in parallel.
    let mut refine_slots = vec![None; aut.modes.len()];
    for (slot, q) in aut.modes.iter().enumerate().filter(|(_, m)| m.refine_cbf).map(|(q, _)| q).enumerate() {
        refine_slots[q] = Some(slot);
    }
    let step1: Vec<Result<(ModeGrids, Option<SolveSummary>), SynthesisError>> = {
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
                        let target = grid.sample(|x| constraint.eval(x));
                        check_finite(grid, &target, &mode.name, "constraint")?;
                        let stage = format!("refine {}", mode.name);
                        let (local, report) =
                            run_solve(aut, mode, &initial, &target, &stage, slot, &tracker, on_progress, cancel)?;
                        Ok((ModeGrids { initial, local, safe: Vec::new() }, Some(SolveSummary::from(&report))))
                    }
                    _ => Ok((ModeGrids { local: initial.clone(), initial, safe: Vec::new() }, None)),
                }
            })
            .collect()
    };
    let mut modes = Vec::with_capacity(aut.modes.len());
    let mut refinements = Vec::with_capacity(aut.modes.len());
    for r in step1 {
        let (g, rep) = r?;
        modes.push(g);
        refinements.push(rep);
    }

    // Step 2: every transition, in parallel where cores allow.
    let guards: Vec<Vec<f32>> = aut.transitions.iter().map(|t| t.guard.sample(grid)).collect();
    for (k, g) in guards.iter().enumerate() {
        check_finite(grid, g, &aut.modes[aut.transitions[k].from].name, "the guard")?;
    }
    let results: Vec<Result<(TransitionGrids, SolveReport), SynthesisError>> = {
        use rayon::prelude::*;
        (0..aut.transitions.len())
            .into_par_iter()
            .map(|k| {
                let t = &aut.transitions[k];
                let h_q = &modes[t.from].local;
                let h_next = &modes[t.to].local;
                let guard = &guards[k];
                let mut l = vec![0f32; grid.len()];
                let mut safe_switching = vec![0f32; grid.len()];
                let mut unsafe_switching = vec![0f32; grid.len()];
                for i in 0..grid.len() {
                    l[i] = h_q[i].min((-guard[i]).max(h_next[i]));
                    safe_switching[i] = guard[i].min(h_q[i]).min(h_next[i]);
                    unsafe_switching[i] = guard[i].min(h_q[i]).min(-h_next[i]);
                }
                let initial = min_grids(h_q, &l);
                let stage = format!("refine {}-{}", aut.modes[t.from].name, aut.modes[t.to].name);
                let (refined, report) = run_solve(
                    aut,
                    &aut.modes[t.from],
                    &initial,
                    &l,
                    &stage,
                    refine_count + k,
                    &tracker,
                    on_progress,
                    cancel,
                )?;
                let back_unsafe: Vec<f32> = h_q.iter().zip(&refined).map(|(h, r)| h.min(-r)).collect();
                Ok((TransitionGrids { refined, safe_switching, unsafe_switching, back_unsafe }, report))
            })
            .collect()
    };
    let mut transitions = Vec::with_capacity(results.len());
    let mut solves = Vec::with_capacity(results.len());
    for r in results {
        let (g, rep) = r?;
        transitions.push(g);
        solves.push(rep);
    }

    // C*_q: the pointwise minimum of the refined CBFs of q's outgoing transitions.
    for (q, mode_grids) in modes.iter_mut().enumerate() {
        let mut safe: Option<Vec<f32>> = None;
        for k in aut.outgoing(q) {
            safe = Some(match safe {
                None => transitions[k].refined.clone(),
                Some(s) => min_grids(&s, &transitions[k].refined),
            });
        }
        mode_grids.safe = safe.unwrap_or_else(|| mode_grids.local.clone());
    }

    let theorem2 = theorem2_checks(aut, &modes, &transitions, &guards);
    let report = SynthesisReport {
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
        theorem2,
        seconds: started.elapsed().as_secs_f64(),
    };
    on_progress(&SynthesisProgress { fraction: 1.0, stage: "done".into(), step: 0, residual: None });
    Ok(Synthesis { shape: grid.shape().to_vec(), modes, transitions, report })
}

struct ProgressTracker {
    total: usize,
    done: Mutex<Vec<f64>>,
}

impl ProgressTracker {
    fn update(&self, slot: usize, fraction: f64) -> f64 {
        let mut done = self.done.lock().unwrap_or_else(|e| e.into_inner());
        done[slot] = fraction.clamp(0.0, 1.0);
        done.iter().sum::<f64>() / self.total as f64
    }
}

#[allow(clippy::too_many_arguments)]
fn run_solve(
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
    let result = levelset::solve(&aut.grid, mode, initial, target, &aut.solver, &mut callback);
    tracker.update(slot, 1.0);
    match result {
        Ok(r) => Ok(r),
        Err(SolveError::Cancelled) => Err(SynthesisError::Cancelled),
        Err(e) => Err(SynthesisError::Solver { stage: stage.to_string(), source: e }),
    }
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

fn theorem2_checks(
    aut: &Automaton,
    modes: &[ModeGrids],
    transitions: &[TransitionGrids],
    guards: &[Vec<f32>],
) -> TheoremChecks {
    let nonempty: Vec<NonEmptyCheck> = aut
        .modes
        .iter()
        .enumerate()
        .map(|(q, m)| {
            let c = count_inside(&modes[q].safe);
            NonEmptyCheck { mode: m.name.clone(), holds: c > 0, safe_count: c }
        })
        .collect();
    let switching: Vec<SwitchCheck> = aut
        .transitions
        .iter()
        .enumerate()
        .map(|(k, t)| {
            let (sq, sn, g) = (&modes[t.from].safe, &modes[t.to].safe, &guards[k]);
            let mut both = 0;
            let mut from = 0;
            for i in 0..g.len() {
                if g[i] >= 0.0 && sq[i] >= 0.0 {
                    from += 1;
                    if sn[i] >= 0.0 {
                        both += 1;
                    }
                }
            }
            SwitchCheck {
                from: aut.modes[t.from].name.clone(),
                to: aut.modes[t.to].name.clone(),
                holds: both > 0 || from == 0,
                safe_both_in_guard: both,
                safe_from_in_guard: from,
            }
        })
        .collect();
    let feasibility: Vec<FeasibilityCheck> =
        (0..aut.modes.len()).map(|q| control_feasibility(aut, q, modes, transitions)).collect();
    let holds =
        nonempty.iter().all(|c| c.holds) && switching.iter().all(|c| c.holds) && feasibility.iter().all(|c| c.holds);
    TheoremChecks { holds, nonempty_safe_sets: nonempty, switching, control_feasibility: feasibility }
}

/// At every node of `C*_q`, whether some admissible control satisfies
/// `grad h (f + g u) + alpha h >= 0` for every CBF of `K*_q` (an LP feasibility, solved exactly by
/// the filter's QP, which reports infeasibility).
fn control_feasibility(
    aut: &Automaton,
    q: usize,
    modes: &[ModeGrids],
    transitions: &[TransitionGrids],
) -> FeasibilityCheck {
    use rayon::prelude::*;
    let grid = &aut.grid;
    let mode = &aut.modes[q];
    let n = grid.ndim();
    let m = mode.n_controls();
    let barriers: Vec<GridBarrier> = {
        let outgoing: Vec<usize> = aut.outgoing(q).collect();
        if outgoing.is_empty() {
            vec![GridBarrier::new(grid, modes[q].local.clone())]
        } else {
            outgoing.iter().map(|&k| GridBarrier::new(grid, transitions[k].refined.clone())).collect()
        }
    };
    let safe = &modes[q].safe;
    let (checked, infeasible) = (0..grid.len())
        .into_par_iter()
        .filter(|&node| safe[node] >= 0.0)
        .map(|node| {
            let mut x = [0f64; MAX_AXES];
            grid.point(node, &mut x[..n]);
            let mut f = vec![0f64; n];
            let mut g = vec![0f64; n * m];
            mode.eval(&x[..n], &mut f, &mut g);
            let k = barriers.len();
            let mut a = vec![0f64; k * m];
            let mut b = vec![0f64; k];
            for (r, bar) in barriers.iter().enumerate() {
                let h = bar.values()[node] as f64;
                let grad = bar.node_gradient(node);
                let lf: f64 = (0..n).map(|i| grad[i] as f64 * f[i]).sum();
                for j in 0..m {
                    a[r * m + j] = (0..n).map(|i| grad[i] as f64 * g[i * m + j]).sum();
                }
                b[r] = -(lf + mode.alpha * h);
            }
            let u_nom: Vec<f64> = (0..m).map(|j| 0.5 * (mode.u_min[j] + mode.u_max[j])).collect();
            let mut u = vec![0f64; m];
            let p = BoxQp { u_nom: &u_nom, lo: &mode.u_min, hi: &mode.u_max, a: &a, b: &b };
            let bad = match qp::solve(&p, &mut u) {
                Ok(s) => s.status == QpStatus::Infeasible,
                Err(_) => true,
            };
            (1usize, bad as usize)
        })
        .reduce(|| (0, 0), |x, y| (x.0 + y.0, x.1 + y.1));
    FeasibilityCheck {
        mode: mode.name.clone(),
        holds: infeasible == 0,
        checked,
        infeasible,
        infeasible_fraction: infeasible as f64 / checked.max(1) as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_kinds_read_back_from_their_names_and_belong_to_modes_or_transitions() {
        for kind in GridKind::MODE.into_iter().chain(GridKind::TRANSITION) {
            assert_eq!(GridKind::parse(kind.as_str()), Some(kind));
            assert_eq!(kind.to_string().parse::<GridKind>(), Ok(kind));
            assert_eq!(serde_json::to_value(kind).unwrap(), kind.as_str());
        }
        assert!(GridKind::MODE.iter().all(|k| k.of_mode()));
        assert!(GridKind::TRANSITION.iter().all(|k| !k.of_mode()));
        assert_eq!(GridKind::parse_mode("safe"), Some(GridKind::Safe));
        assert_eq!(GridKind::parse_mode("refined"), None);
        assert_eq!(GridKind::parse_transition("back_unsafe"), Some(GridKind::BackUnsafe));
        assert_eq!(GridKind::parse_transition("local"), None);
        assert_eq!(GridKind::parse("Safe"), None);
        assert_eq!(GridKind::list(&GridKind::MODE), "initial, local, safe");
        assert_eq!(GridKind::list(&GridKind::TRANSITION), "refined, safe_switching, unsafe_switching, back_unsafe");
        let key = GridKey::transition("dry", "ice", GridKind::UnsafeSwitching);
        assert_eq!(key.file_stem(), "dry-ice.unsafe_switching");
        assert_eq!(GridKey::mode("dry", GridKind::Initial).file_stem(), "dry.initial");
    }
}
