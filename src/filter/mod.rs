//! The CBF-QP safety filter (docs/contract.md, "The filter"; its mathematics in docs/method.md).
//!
//! Owns: `SafetyFilter`, built once per synthesised automaton and then queried without
//! allocation: for a mode, a state and a nominal control it picks the CBFs of the chosen kind
//! (switch-aware `h_{q,q'}`, the local `h_q`, or the global CBF), forms the constraints
//! `grad h (f_q + g_q u) + alpha (h - delta) >= 0` and solves `min |u - u_nom|^2` over the box
//! with them (`qp`). It must not know about HTTP or storage.
//!
//! The filter enforces exactly the CBFs whose superlevel sets the report certifies (`safe`): the
//! grids as stored, with no margin added here; the margins are in the value functions themselves
//! (docs/method.md, "The certified safe set"). A grid CBF's gradient is the multilinear
//! interpolation of central differences, except across a guard's boundary, where the refined CBF
//! drops from its value before the guard to the next mode's value on it: there each side takes the
//! one-sided difference of the cell that meets the guard (`GridBarrier::one_sided_across`).

pub mod qp;

use thiserror::Error;

use crate::barrier::{Barrier, BarrierError, GridBarrier};
use crate::grid::MAX_AXES;
use crate::levelset::ControlAffine;
use crate::spec::{Automaton, GlobalCbf};
use crate::synthesis::{ModeGrids, Synthesis, TransitionGrids};
use qp::{BoxQp, QpError, QpStatus};

/// The largest number of controls a filter handles without allocating.
pub const MAX_CONTROLS: usize = 8;
/// The largest number of constraints one query may carry.
pub const MAX_CONSTRAINTS: usize = 16;

/// Which CBFs a query enforces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CbfChoice {
    /// `h_{q,q'}` for each q' in `next` (the local CBF where q has no transitions).
    SwitchAware,
    /// The mode's local CBF alone (switch-unaware).
    Local,
    /// The automaton's global CBF (given, or the computed grid `global`).
    Global,
}

/// Why a query could not be answered.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FilterError {
    #[error("there is no mode named `{0}`")]
    UnknownMode(String),
    #[error("there is no transition from `{from}` to `{to}`")]
    UnknownNext { from: String, to: String },
    #[error("`{what}` needs {expected} entries, got {found}")]
    Dimension { what: &'static str, expected: usize, found: usize },
    #[error("`{what}[{index}]` is not a finite number")]
    NonFinite { what: &'static str, index: usize },
    #[error("the state lies outside the grid: {0}")]
    OutsideGrid(String),
    #[error("this automaton has no global_cbf")]
    NoGlobalCbf,
    #[error("too many constraints in one query ({0}, at most {MAX_CONSTRAINTS})")]
    TooManyConstraints(usize),
    #[error("`{what}[{index}]` is larger than {max:e} in magnitude", max = qp::MAX_MAGNITUDE)]
    TooLarge { what: &'static str, index: usize },
    /// The CBF or the dynamics at the state give a constraint the QP cannot represent (an infinite
    /// or NaN value, or one beyond `qp::MAX_MAGNITUDE`), typically far outside the grid.
    #[error("the constraint of `{cbf}` is not a finite number at this state ({detail})")]
    Unrepresentable { cbf: String, detail: String },
    #[error("the QP solver failed: {0}")]
    Solver(String),
}

impl From<BarrierError> for FilterError {
    fn from(e: BarrierError) -> Self {
        match e {
            BarrierError::NonFinite { axis } => FilterError::NonFinite { what: "state", index: axis },
            other => FilterError::OutsideGrid(other.to_string()),
        }
    }
}

/// A CBF the filter may enforce, with its name.
#[derive(Debug, Clone)]
pub struct NamedBarrier {
    /// `refined:dry-ice`, `local:dry` or `global`.
    pub name: String,
    pub barrier: Barrier,
}

#[derive(Debug, Clone)]
struct SwitchBarrier {
    to: usize,
    /// Index into `barriers`.
    barrier: usize,
}

#[derive(Debug, Clone)]
struct ModeFilter {
    local: usize,
    switch_aware: Vec<SwitchBarrier>,
}

/// One enforced constraint and its numbers at the query's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstraintReport {
    /// Index of the CBF (see `SafetyFilter::barrier_name`).
    pub barrier: usize,
    pub h: f64,
    pub lf_h: f64,
    pub lg_h: [f64; MAX_CONTROLS],
    /// `lf_h + lg_h u + alpha h` at the returned u: >= 0 when satisfied.
    pub slack: f64,
}

/// The answer to a query.
#[derive(Debug, Clone)]
pub struct FilterOutput {
    pub u: Vec<f64>,
    pub status: QpStatus,
    pub max_violation: f64,
    pub constraints: Vec<ConstraintReport>,
}

impl FilterOutput {
    /// An output buffer that queries on an automaton with `m` controls fill without allocating.
    pub fn with_controls(m: usize) -> FilterOutput {
        FilterOutput {
            u: vec![0.0; m],
            status: QpStatus::Unchanged,
            max_violation: 0.0,
            constraints: Vec::with_capacity(MAX_CONSTRAINTS),
        }
    }
}

/// A query: mode index, state, nominal control, which CBFs.
#[derive(Debug, Clone, Copy)]
pub struct Query<'a> {
    pub mode: usize,
    pub state: &'a [f64],
    pub u_nom: &'a [f64],
    /// Target modes of the transitions to respect (`None`: every transition out of `mode`).
    pub next: Option<&'a [usize]>,
    pub choice: CbfChoice,
}

/// The safety filter of one synthesised automaton.
#[derive(Debug, Clone)]
pub struct SafetyFilter {
    automaton: Automaton,
    barriers: Vec<NamedBarrier>,
    modes: Vec<ModeFilter>,
    global: Option<usize>,
}

impl SafetyFilter {
    /// Builds the filter of a synthesis: a gradient grid for every grid CBF.
    pub fn new(automaton: Automaton, synthesis: &Synthesis) -> SafetyFilter {
        let global = synthesis.global.as_deref();
        SafetyFilter::from_grids(automaton, &synthesis.modes, &synthesis.transitions, global)
    }

    /// Builds the filter from the grids of a synthesis (the checks of Theorem 2 build the same
    /// filter before the report exists); `global` is the computed global CBF, if there is one.
    pub fn from_grids(
        automaton: Automaton,
        modes: &[ModeGrids],
        transitions: &[TransitionGrids],
        global: Option<&[f32]>,
    ) -> SafetyFilter {
        let grid = automaton.grid.clone();
        let mut barriers = Vec::new();
        let mut locals = Vec::with_capacity(automaton.modes.len());
        for (q, mode) in automaton.modes.iter().enumerate() {
            let barrier = if mode.refine_cbf {
                Barrier::Grid(GridBarrier::new(&grid, modes[q].local.clone()))
            } else {
                Barrier::Analytic(mode.cbf.clone())
            };
            locals.push(barriers.len());
            barriers.push(NamedBarrier { name: format!("local:{}", mode.name), barrier });
        }
        let mut mode_filters: Vec<ModeFilter> =
            locals.iter().map(|&l| ModeFilter { local: l, switch_aware: Vec::new() }).collect();
        for (k, t) in automaton.transitions.iter().enumerate() {
            let mut gb = GridBarrier::new(&grid, transitions[k].refined.clone());
            gb.one_sided_across(&crate::synthesis::switching::target_guard(&grid, &t.guard.sample(&grid)));
            let idx = barriers.len();
            barriers.push(NamedBarrier {
                name: format!("refined:{}-{}", automaton.modes[t.from].name, automaton.modes[t.to].name),
                barrier: Barrier::Grid(gb),
            });
            mode_filters[t.from].switch_aware.push(SwitchBarrier { to: t.to, barrier: idx });
        }
        // A given global CBF is exact; a computed one is a grid like the refined CBFs.
        let global = automaton.global_cbf.as_ref().and_then(|g| {
            let barrier = match g {
                GlobalCbf::Given(e) => Barrier::Analytic(e.clone()),
                GlobalCbf::Computed => Barrier::Grid(GridBarrier::new(&grid, global?.to_vec())),
            };
            barriers.push(NamedBarrier { name: "global".into(), barrier });
            Some(barriers.len() - 1)
        });
        SafetyFilter { automaton, barriers, modes: mode_filters, global }
    }

    pub fn automaton(&self) -> &Automaton {
        &self.automaton
    }
    pub fn barrier_name(&self, index: usize) -> &str {
        &self.barriers[index].name
    }
    pub fn barrier(&self, index: usize) -> &NamedBarrier {
        &self.barriers[index]
    }
    /// Index of mode `q`'s local CBF.
    pub fn local_barrier(&self, q: usize) -> usize {
        self.modes[q].local
    }
    /// The CBFs whose intersection is `C*_q`: the refined CBF of every transition out of `q`, or
    /// the local CBF where there is none.
    pub fn switch_aware_barriers(&self, q: usize) -> Vec<&Barrier> {
        let mf = &self.modes[q];
        if mf.switch_aware.is_empty() {
            vec![&self.barriers[mf.local].barrier]
        } else {
            mf.switch_aware.iter().map(|s| &self.barriers[s.barrier].barrier).collect()
        }
    }

    pub fn has_global(&self) -> bool {
        self.global.is_some()
    }
    /// Bytes held by the grid CBFs.
    pub fn bytes(&self) -> usize {
        self.barriers
            .iter()
            .map(|b| match &b.barrier {
                Barrier::Grid(g) => g.bytes(),
                Barrier::Analytic(_) => 0,
            })
            .sum()
    }

    /// Resolves mode and next-mode names for a query.
    pub fn resolve(&self, mode: &str, next: Option<&[String]>) -> Result<(usize, Option<Vec<usize>>), FilterError> {
        let q = self.automaton.mode_index(mode).ok_or_else(|| FilterError::UnknownMode(mode.into()))?;
        let next = match next {
            None => None,
            Some(names) => Some(
                names
                    .iter()
                    .map(|n| {
                        // An unknown name in `next` is a transition that does not exist, reported at `/next`.
                        let unknown = || FilterError::UnknownNext { from: mode.into(), to: n.clone() };
                        let to = self.automaton.mode_index(n).ok_or_else(unknown)?;
                        if self.modes[q].switch_aware.iter().any(|s| s.to == to) {
                            Ok(to)
                        } else {
                            Err(FilterError::UnknownNext { from: mode.into(), to: n.clone() })
                        }
                    })
                    .collect::<Result<Vec<_>, _>>()?,
            ),
        };
        Ok((q, next))
    }

    /// Answers a query into `out` (no allocation once `out` has been used for this automaton).
    pub fn filter(&self, query: &Query, out: &mut FilterOutput) -> Result<(), FilterError> {
        let aut = &self.automaton;
        let n = aut.states.len();
        let m = aut.controls.len();
        if query.mode >= aut.modes.len() {
            return Err(FilterError::UnknownMode(format!("#{}", query.mode)));
        }
        if query.state.len() != n {
            return Err(FilterError::Dimension { what: "state", expected: n, found: query.state.len() });
        }
        if query.u_nom.len() != m {
            return Err(FilterError::Dimension { what: "u_nom", expected: m, found: query.u_nom.len() });
        }
        if let Some(i) = query.state.iter().position(|v| !v.is_finite()) {
            return Err(FilterError::NonFinite { what: "state", index: i });
        }
        if let Some(i) = query.u_nom.iter().position(|v| !v.is_finite()) {
            return Err(FilterError::NonFinite { what: "u_nom", index: i });
        }
        if let Some(i) = query.u_nom.iter().position(|v| v.abs() > qp::MAX_MAGNITUDE) {
            return Err(FilterError::TooLarge { what: "u_nom", index: i });
        }
        if m > MAX_CONTROLS {
            return Err(FilterError::Dimension { what: "controls", expected: MAX_CONTROLS, found: m });
        }
        let mode = &aut.modes[query.mode];
        let mut chosen = [0usize; MAX_CONSTRAINTS];
        let mut count = 0usize;
        let mut push = |b: usize, count: &mut usize| -> Result<(), FilterError> {
            if *count >= MAX_CONSTRAINTS {
                return Err(FilterError::TooManyConstraints(*count + 1));
            }
            if !chosen[..*count].contains(&b) {
                chosen[*count] = b;
                *count += 1;
            }
            Ok(())
        };
        match query.choice {
            CbfChoice::Local => push(self.modes[query.mode].local, &mut count)?,
            CbfChoice::Global => push(self.global.ok_or(FilterError::NoGlobalCbf)?, &mut count)?,
            CbfChoice::SwitchAware => {
                let mf = &self.modes[query.mode];
                for s in &mf.switch_aware {
                    if query.next.is_none_or(|nx| nx.contains(&s.to)) {
                        push(s.barrier, &mut count)?;
                    }
                }
                if count == 0 {
                    push(mf.local, &mut count)?;
                }
            }
        }
        // Dynamics at the state.
        let mut f = [0f64; MAX_AXES];
        let mut g = [0f64; MAX_AXES * MAX_CONTROLS];
        mode.eval(query.state, &mut f[..n], &mut g[..n * m]);
        let mut a = [0f64; MAX_CONSTRAINTS * MAX_CONTROLS];
        let mut b = [0f64; MAX_CONSTRAINTS];
        out.constraints.clear();
        let mut grad = [0f64; MAX_AXES];
        for (r, &bi) in chosen[..count].iter().enumerate() {
            let nb = &self.barriers[bi];
            let h = nb.barrier.value_grad(query.state, &mut grad[..n])?;
            let lf: f64 = (0..n).map(|i| grad[i] * f[i]).sum();
            let mut lg = [0f64; MAX_CONTROLS];
            for j in 0..m {
                lg[j] = (0..n).map(|i| grad[i] * g[i * m + j]).sum();
                a[r * m + j] = lg[j];
            }
            b[r] = -(lf + mode.alpha * h);
            let representable = |v: f64| v.is_finite() && v.abs() <= qp::MAX_MAGNITUDE;
            if !representable(b[r]) || !a[r * m..(r + 1) * m].iter().all(|&v| representable(v)) {
                return Err(FilterError::Unrepresentable {
                    cbf: nb.name.clone(),
                    detail: format!("h = {h}, lf_h = {lf}, lg_h = {:?}", &lg[..m]),
                });
            }
            out.constraints.push(ConstraintReport { barrier: bi, h, lf_h: lf, lg_h: lg, slack: 0.0 });
        }
        out.u.resize(m, 0.0);
        let p = BoxQp { u_nom: query.u_nom, lo: &mode.u_min, hi: &mode.u_max, a: &a[..count * m], b: &b[..count] };
        let sol = qp::solve(&p, &mut out.u).map_err(|e: QpError| FilterError::Solver(e.to_string()))?;
        out.status = sol.status;
        out.max_violation = sol.max_violation;
        for (r, c) in out.constraints.iter_mut().enumerate() {
            let au: f64 = (0..m).map(|j| a[r * m + j] * out.u[j]).sum();
            c.slack = au - b[r];
        }
        Ok(())
    }
}
