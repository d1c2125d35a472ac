//! The synthesis report: set volumes per mode and transition, how each solve stopped, and the
//! checks of Theorem 2 with the counts behind them.
//!
//! Owns: the report's shape (serde, as `GET /v1/automata/{id}` shows it). It must not compute the
//! checks: `theorem2` and `certificate` do.

use serde::{Deserialize, Serialize};

use crate::levelset::{Resumed, SolveReport, StopReason};
use crate::sets::count_inside;

pub use super::repair::RepairSummary;

/// Grid counts of one set.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SetVolume {
    pub count: usize,
    pub fraction: f64,
}

impl SetVolume {
    pub fn of(values: &[f32]) -> SetVolume {
        let count = count_inside(values);
        SetVolume { count, fraction: count as f64 / values.len().max(1) as f64 }
    }
}

/// How one level-set solve ended.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SolveSummary {
    /// `converged` or `horizon_reached`.
    pub stop: String,
    /// Why, in a sentence.
    pub reason: String,
    pub steps: usize,
    pub rk_stages: usize,
    pub time_reached: f64,
    pub dt: f64,
    /// The largest change of B near its zero level over the last checked second.
    pub residual: Option<f64>,
    /// What the residual was held to: the spec's `tolerance` times the value's scale.
    pub threshold: f64,
    /// Grid points whose sign changed over the last checked second.
    pub sign_changes_last_second: Option<usize>,
    pub seconds: f64,
    /// Grid points updated over every Euler stage of every step.
    #[serde(default)]
    pub cell_updates: u64,
    /// Taken from the store of finished solves (computed earlier, for this automaton or another
    /// with the same solve) instead of computed.
    #[serde(default)]
    pub reused: bool,
    /// Where the solve continued from a checkpoint after an interruption.
    #[serde(default)]
    pub resumed: Option<Resumed>,
}

impl From<&SolveReport> for SolveSummary {
    fn from(r: &SolveReport) -> Self {
        let residual = r.residual.map(|x| format!("{x:.3e}")).unwrap_or_else(|| "none".into());
        let (stop, reason) = match r.stop {
            StopReason::Converged => (
                "converged",
                format!(
                    "the zero level was still for the last {} s ({} of its {} points changed sign in the \
                     last second, at most {} allowed) and moved by {residual} in it, below {:.3e}",
                    r.stable_seconds,
                    r.sign_changes_last_second.unwrap_or(0),
                    r.zero_level_points.unwrap_or(0),
                    r.allowed_sign_changes.unwrap_or(0),
                    r.threshold
                ),
            ),
            StopReason::HorizonReached => (
                "horizon_reached",
                match r.sign_changes_last_second {
                    Some(c) if c > r.allowed_sign_changes.unwrap_or(0) => format!(
                        "the horizon came first: {c} grid points still changed sign in its last second \
                         (at most {} of the zero level's {} may)",
                        r.allowed_sign_changes.unwrap_or(0),
                        r.zero_level_points.unwrap_or(0)
                    ),
                    Some(_) if r.residual.is_some_and(|x| x > r.threshold) => format!(
                        "the horizon came first: the zero level still moved by {residual} per second, above {:.3e}",
                        r.threshold
                    ),
                    Some(_) => "the horizon came first, before the zero level had been stable long enough".into(),
                    None => "the horizon is shorter than the first convergence check (1 s)".into(),
                },
            ),
        };
        SolveSummary {
            stop: stop.into(),
            reason,
            steps: r.steps,
            rk_stages: r.rk_stages,
            time_reached: r.time_reached,
            dt: r.dt,
            residual: r.residual,
            threshold: r.threshold,
            sign_changes_last_second: r.sign_changes_last_second,
            seconds: r.seconds,
            cell_updates: r.cell_updates,
            reused: r.reused,
            resumed: r.resumed,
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
    /// What certifying the computed local CBF took out (with `refine_cbf`).
    #[serde(default)]
    pub local_repair: Option<RepairSummary>,
    /// What certifying `C*_q` took out (when the mode has outgoing transitions).
    #[serde(default)]
    pub safe_repair: Option<RepairSummary>,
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

/// Condition 3 for one mode: from every state of `C*_q` some admissible control meets every
/// constraint the filter enforces there; asked of the filter at every node of `C*_q` and at the
/// centre of every cell that meets it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FeasibilityCheck {
    pub mode: String,
    pub holds: bool,
    /// Nodes of `C*_q` (outside the mode's guards) asked, and those whose QP was infeasible.
    pub checked: usize,
    pub infeasible: usize,
    pub infeasible_fraction: f64,
    /// Cells whose centre or a corner lies in `C*_q`, and those with an infeasible point.
    pub cells_checked: usize,
    pub cells_failed: usize,
}

/// The guard invariant of one transition: no node of the unsafe switching set `U` lies in the
/// refined set (`refined >= 0`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct GuardCheck {
    pub from: String,
    pub to: String,
    pub holds: bool,
    pub unsafe_nodes_inside: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TheoremChecks {
    pub holds: bool,
    pub nonempty_safe_sets: Vec<NonEmptyCheck>,
    pub switching: Vec<SwitchCheck>,
    pub control_feasibility: Vec<FeasibilityCheck>,
    pub guard_invariant: Vec<GuardCheck>,
}

/// How many nodes of one mode's `C*_q` changed sign in a round.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SignChanges {
    pub mode: String,
    pub count: usize,
}

/// One round of the fixed point of a cyclic automaton.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RoundReport {
    pub round: usize,
    /// The transitions solved in this round (`dry-ice`), all of them in the first.
    pub solved: Vec<String>,
    /// Per mode with transitions: the nodes of `C*_q` whose sign this round changed.
    pub sign_changes: Vec<SignChanges>,
    pub total_sign_changes: usize,
}

/// How chained semantics solved the transitions: in an order (no cycle) or in rounds.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ChainReport {
    /// True when the transitions form a cycle (then `rounds`), false for an `order`.
    pub cyclic: bool,
    /// Without cycles: the transitions in reverse topological order, in waves solved in parallel.
    pub order: Vec<Vec<String>>,
    /// With cycles: the rounds, from `C*_q = C_q` to the fixed point.
    pub rounds: Vec<RoundReport>,
    /// Whether the sets reached the fixed point (false only when the rounds ran out).
    pub fixed_point: bool,
}

/// The computed global CBF: its set and its solve.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct GlobalReport {
    pub safe: SetVolume,
    pub solve: SolveSummary,
    /// What certifying it in every mode took out.
    #[serde(default)]
    pub repair: RepairSummary,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SynthesisReport {
    /// `chained` or `paper`: what each transition was refined against.
    #[serde(default = "paper")]
    pub semantics: String,
    /// For chained semantics: the order or the rounds.
    #[serde(default)]
    pub chain: Option<ChainReport>,
    pub grid_points: usize,
    pub shape: Vec<usize>,
    pub modes: Vec<ModeReport>,
    pub transitions: Vec<TransitionReport>,
    /// With `global_cbf: {"refine": true}`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub global: Option<GlobalReport>,
    pub theorem2: TheoremChecks,
    pub seconds: f64,
}

/// A report stored before `semantics` existed was computed as the paper's Algorithm 1.
fn paper() -> String {
    "paper".into()
}
