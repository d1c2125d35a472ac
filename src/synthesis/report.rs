//! The synthesis report: set volumes per mode and transition, how each solve stopped, and the
//! checks of Theorem 2 with the counts behind them.
//!
//! Owns: the report's shape (serde, as `GET /v1/automata/{id}` shows it). It must not compute the
//! checks: `theorem2` and `certificate` do.

use serde::{Deserialize, Serialize};

use crate::levelset::{SolveReport, StopReason};
use crate::sets::count_inside;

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
