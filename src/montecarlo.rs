//! Monte-Carlo closed-loop safety check.
//!
//! Owns: drawing random initial states inside the certified set `C*_q` of a mode (what the filter
//! enforces there) and random nominal controllers, simulating a controller from each, and counting
//! what a user judges the certificate by: constraint violations, steps whose filter answer was
//! infeasible, switches outside the safe switching set, and chatter (steps at which a control
//! jumps by more than half its range within one mode). It must not change the filter or the
//! simulator.

use crate::barrier::Barrier;
use crate::expr::{Expr, Limits, Scope};
use crate::filter::SafetyFilter;
use crate::simulate::{simulate, Controller, Simulation};

/// A small, seedable, reproducible generator (SplitMix64).
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// What a Monte-Carlo run asks for.
#[derive(Debug, Clone)]
pub struct McConfig {
    pub mode: usize,
    pub samples: usize,
    pub seed: u64,
    pub dt: f64,
    pub t_end: f64,
    /// Stop condition of every run (for example `p - 130`).
    pub stop: Option<String>,
}

/// The figures of one controller.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct McStats {
    pub runs: usize,
    /// Runs whose constraint went below zero (by more than the simulation's tolerance).
    pub violated: usize,
    /// Runs with at least one infeasible filter answer, and those answers in all.
    pub infeasible_runs: usize,
    pub infeasible_steps: usize,
    /// Filter answers in all.
    pub steps: usize,
    pub switches: usize,
    /// Switches outside the safe switching set `Guard ∩ C_q ∩ C_q'`.
    pub switched_outside_safe: usize,
    /// Switches at which the next mode's local CBF was negative.
    pub switched_outside_next: usize,
    /// Steps within one mode at which some control moved by more than half its range.
    pub chatter_steps: usize,
    pub min_constraint: f64,
    pub min_h_next: f64,
}

impl McStats {
    /// `chatter_steps / steps`.
    pub fn chatter_share(&self) -> f64 {
        self.chatter_steps as f64 / self.steps.max(1) as f64
    }
}

/// Steps of a trajectory at which some control moved by more than half its range while the mode
/// stayed the same (a switch changes the box, and with it the control).
pub fn chatter_steps(aut: &crate::spec::Automaton, t: &crate::simulate::Trajectory) -> usize {
    (1..t.u.len())
        .filter(|&k| {
            t.mode[k] == t.mode[k - 1] && {
                let m = &aut.modes[t.mode[k]];
                (0..t.u[k].len()).any(|j| (t.u[k][j] - t.u[k - 1][j]).abs() > 0.5 * (m.u_max[j] - m.u_min[j]))
            }
        })
        .count()
}

/// Draws `samples` initial states uniformly from `C*_q` (the mode's safe set, by rejection on the
/// grid CBFs of `q`) and a random nominal controller for each: a constant control drawn uniformly
/// from the box, or a proportional controller towards a random state component target.
pub fn draw_cases(filter: &SafetyFilter, cfg: &McConfig) -> Vec<(Vec<f64>, Vec<Expr>)> {
    let aut = filter.automaton();
    let n = aut.states.len();
    let mode = &aut.modes[cfg.mode];
    let mut rng = SplitMix64::new(cfg.seed);
    let mut grad = vec![0f64; n];
    let vars: Vec<&str> = aut.states.iter().map(String::as_str).collect();
    let scope = Scope { vars: &vars, params: &[] };
    let mut out = Vec::with_capacity(cfg.samples);
    let safe: Vec<&Barrier> = filter.switch_aware_barriers(cfg.mode);
    let mut attempts = 0usize;
    while out.len() < cfg.samples && attempts < cfg.samples * 10_000 {
        attempts += 1;
        let x: Vec<f64> = aut.grid.axes().iter().map(|a| rng.uniform(a.lo, a.hi)).collect();
        let inside = safe.iter().all(|b| b.value_grad(&x, &mut grad).map(|h| h >= 0.0).unwrap_or(false));
        if !inside {
            continue;
        }
        let nominal: Vec<Expr> = (0..mode.u_min.len())
            .map(|j| {
                let (lo, hi) = (mode.u_min[j], mode.u_max[j]);
                let src = if rng.uniform(0.0, 1.0) < 0.5 {
                    format!("{}", rng.uniform(lo, hi))
                } else {
                    let i = (rng.next_u64() % n as u64) as usize;
                    let a = aut.grid.axis(i);
                    let target = rng.uniform(a.lo, a.hi);
                    let gain = rng.uniform(0.1, 2.0) * (hi - lo) / (a.hi - a.lo);
                    format!("max({lo}, min({hi}, {gain} * ({target} - {})))", aut.states[i])
                };
                Expr::compile(&src, &scope, &Limits::default()).expect("generated expressions are valid")
            })
            .collect();
        out.push((x, nominal));
    }
    out
}

/// Simulates `controller` from every case (in parallel) and counts what went wrong.
pub fn run(filter: &SafetyFilter, cfg: &McConfig, cases: &[(Vec<f64>, Vec<Expr>)], controller: Controller) -> McStats {
    use rayon::prelude::*;
    let aut = filter.automaton();
    let vars: Vec<&str> = aut.states.iter().map(String::as_str).collect();
    let params: Vec<(&str, f64)> = aut.params.iter().map(|(k, v)| (k.as_str(), *v)).collect();
    let stop = cfg
        .stop
        .as_ref()
        .map(|s| Expr::compile(s, &Scope { vars: &vars, params: &params }, &Limits::default()).expect("valid stop"));
    let empty = || McStats { min_constraint: f64::INFINITY, min_h_next: f64::INFINITY, ..McStats::default() };
    cases
        .par_iter()
        .map(|(x, nominal)| {
            let mut stats = empty();
            let sim = Simulation {
                mode: cfg.mode,
                state: x.clone(),
                controller,
                nominal: nominal.clone(),
                dt: cfg.dt,
                t_end: cfg.t_end,
                stop: stop.clone(),
            };
            let Ok(t) = simulate(filter, &sim) else { return stats };
            stats.runs = 1;
            stats.violated = usize::from(t.metrics.violated);
            stats.steps = t.t.len();
            stats.infeasible_steps = t.metrics.infeasible_steps;
            stats.infeasible_runs = usize::from(t.metrics.infeasible_steps > 0);
            stats.chatter_steps = chatter_steps(aut, &t);
            if let Some(c) = t.metrics.min_constraint {
                stats.min_constraint = c;
            }
            for s in &t.switches {
                stats.switches += 1;
                stats.min_h_next = stats.min_h_next.min(s.h_next);
                stats.switched_outside_next += usize::from(s.h_next < 0.0);
                stats.switched_outside_safe += usize::from(!s.in_safe_switching_set);
            }
            stats
        })
        .reduce(empty, |a, b| McStats {
            runs: a.runs + b.runs,
            violated: a.violated + b.violated,
            infeasible_runs: a.infeasible_runs + b.infeasible_runs,
            infeasible_steps: a.infeasible_steps + b.infeasible_steps,
            steps: a.steps + b.steps,
            switches: a.switches + b.switches,
            switched_outside_safe: a.switched_outside_safe + b.switched_outside_safe,
            switched_outside_next: a.switched_outside_next + b.switched_outside_next,
            chatter_steps: a.chatter_steps + b.chatter_steps,
            min_constraint: a.min_constraint.min(b.min_constraint),
            min_h_next: a.min_h_next.min(b.min_h_next),
        })
}
