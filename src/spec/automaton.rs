//! The validated and compiled automaton: modes with compiled dynamics, bounds and CBFs,
//! transitions with compiled guards, the lattice and the solver settings. Nothing downstream
//! re-checks it.
//!
//! Owns: `Automaton`, `Mode`, `Transition` and their accessors. It must not hold anything
//! unchecked: every value in it comes through `Automaton::validate`.

use std::collections::BTreeMap;

use super::doc::SpecDoc;
use super::error::{SpecError, SpecLimits};
use crate::expr::Expr;
use crate::grid::Grid;
use crate::levelset::{ControlAffine, SolverConfig};
use crate::sets::ImplicitSet;

/// One mode, compiled: `x' = f(x) + g(x) u`, `u_min <= u <= u_max`, local CBF `h_q`.
#[derive(Debug, Clone)]
pub struct Mode {
    pub name: String,
    pub f: Vec<Expr>,
    /// `g[i][j]`: row i (state), column j (control).
    pub g: Vec<Vec<Expr>>,
    pub u_min: Vec<f64>,
    pub u_max: Vec<f64>,
    pub cbf: Expr,
    pub alpha: f64,
    pub constraint: Option<Expr>,
    pub refine_cbf: bool,
}

impl ControlAffine for Mode {
    fn n_states(&self) -> usize {
        self.f.len()
    }
    fn n_controls(&self) -> usize {
        self.u_min.len()
    }
    fn eval(&self, x: &[f64], f: &mut [f64], g: &mut [f64]) {
        let m = self.u_min.len();
        for (i, fi) in self.f.iter().enumerate() {
            f[i] = fi.eval(x);
            for (j, gij) in self.g[i].iter().enumerate() {
                g[i * m + j] = gij.eval(x);
            }
        }
    }
    fn u_min(&self) -> &[f64] {
        &self.u_min
    }
    fn u_max(&self) -> &[f64] {
        &self.u_max
    }
}

/// A transition `from -> to`, taken when the state enters `guard`; the state then jumps to
/// `reset(x)` (the identity when there is none).
#[derive(Debug, Clone)]
pub struct Transition {
    pub from: usize,
    pub to: usize,
    pub guard: ImplicitSet,
    /// `x+ = R(x)`: one expression of the state before the switch per state.
    pub reset: Option<Vec<Expr>>,
}

impl Transition {
    /// The state after the switch from `x`, periodic components wrapped into `grid`'s range.
    pub fn land(&self, grid: &Grid, x: &[f64], out: &mut [f64]) {
        match &self.reset {
            None => out.copy_from_slice(x),
            Some(r) => {
                for (o, e) in out.iter_mut().zip(r) {
                    *o = e.eval(x);
                }
            }
        }
        grid.wrap(out);
    }
}

/// What each transition's refinement is solved against (docs/contract.md, `semantics`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Semantics {
    /// The next mode's certified set `C*_q'`, in reverse topological order or, with cycles, in
    /// rounds to the greatest fixed point.
    Chained,
    /// The next mode's local set `C_q'`: Algorithm 1 as published.
    Paper,
}

/// The automaton's global CBF (one CBF for every mode, the paper's baseline).
#[derive(Debug, Clone)]
pub enum GlobalCbf {
    /// An expression the spec gives, trusted as a CBF in every mode.
    Given(Expr),
    /// Computed by the synthesis (`{"refine": true}`): the grid `global`, the largest set every
    /// mode can keep inside every mode's `constraint` (each mode has one).
    Computed,
}

/// A validated, compiled hybrid automaton.
#[derive(Debug, Clone)]
pub struct Automaton {
    pub name: String,
    pub states: Vec<String>,
    pub controls: Vec<String>,
    pub params: Vec<(String, f64)>,
    pub modes: Vec<Mode>,
    pub transitions: Vec<Transition>,
    pub global_cbf: Option<GlobalCbf>,
    pub semantics: Semantics,
    pub grid: Grid,
    pub solver: SolverConfig,
    pub units: BTreeMap<String, String>,
    /// The spec it came from, with defaults filled in.
    pub doc: SpecDoc,
}

impl Automaton {
    /// Parses and validates a spec from JSON text with the default limits.
    pub fn from_json(text: &[u8]) -> Result<Automaton, SpecError> {
        Automaton::from_json_with(text, &SpecLimits::default())
    }

    pub fn from_json_with(text: &[u8], limits: &SpecLimits) -> Result<Automaton, SpecError> {
        let doc = SpecDoc::from_json(text)?;
        Automaton::validate(doc, limits)
    }

    /// Index of the mode named `name`.
    pub fn mode_index(&self, name: &str) -> Option<usize> {
        self.modes.iter().position(|m| m.name == name)
    }

    /// Indices of the transitions out of mode `q`.
    pub fn outgoing(&self, q: usize) -> impl Iterator<Item = usize> + '_ {
        self.transitions.iter().enumerate().filter(move |(_, t)| t.from == q).map(|(k, _)| k)
    }

    /// Whether the synthesis computes the global CBF (the grid `global`).
    pub fn computes_global_cbf(&self) -> bool {
        matches!(self.global_cbf, Some(GlobalCbf::Computed))
    }

    /// The content id of this automaton (the hash of its canonical spec).
    pub fn id(&self) -> String {
        self.doc.content_id()
    }
}
