//! The automaton spec: the JSON wire format of CONTRACT section 1 and its validation.
//!
//! Owns: the serde types that accept exactly the documented JSON (`SpecDoc`), the typed
//! `SpecError` (kind, JSON pointer path, message), the canonical form and content id of a spec,
//! and `Automaton`, the validated and compiled automaton that nothing downstream re-checks.
//! It must not compute anything on the grid beyond building the lattice.

use std::collections::{BTreeMap, HashSet};
use std::fmt;

use serde::de::{self, Deserializer, Visitor};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use sha2::{Digest, Sha256};
use thiserror::Error;

use crate::expr::{Expr, ExprError, ExprErrorKind, Limits as ExprLimits, Scope};
use crate::grid::{Axis, Grid, GridError, MAX_AXES};
use crate::levelset::{Accuracy, ControlAffine, SolverConfig};
use crate::sets::ImplicitSet;

// ---------------------------------------------------------------------------------------------
// Wire format
// ---------------------------------------------------------------------------------------------

/// The spec exactly as POSTed (CONTRACT section 1). Unknown fields are refused.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SpecDoc {
    pub name: String,
    pub states: Vec<String>,
    pub controls: Vec<String>,
    #[serde(default)]
    pub params: BTreeMap<String, f64>,
    pub modes: Vec<ModeDoc>,
    #[serde(default)]
    pub transitions: Vec<TransitionDoc>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub global_cbf: Option<String>,
    pub grid: GridDoc,
    #[serde(default)]
    pub solver: SolverDoc,
    /// Optional units per state or control name, used to label plots (an extension).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub units: BTreeMap<String, String>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModeDoc {
    pub name: String,
    pub f: Vec<String>,
    pub g: Vec<Vec<String>>,
    pub u_min: Vec<NumberOrExpr>,
    pub u_max: Vec<NumberOrExpr>,
    pub cbf: String,
    #[serde(default = "default_alpha")]
    pub alpha: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub constraint: Option<String>,
    #[serde(default)]
    pub refine_cbf: bool,
}

fn default_alpha() -> f64 {
    1.0
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TransitionDoc {
    pub from: String,
    pub to: String,
    /// A SET (string, all, any, not, box); parsed during validation so that errors carry paths.
    pub guard: Value,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GridDoc {
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    pub points: Vec<u64>,
    #[serde(default)]
    pub periodic: Vec<String>,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum AccuracyDoc {
    Low,
    Medium,
    High,
    VeryHigh,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SolverDoc {
    #[serde(default = "default_accuracy")]
    pub accuracy: AccuracyDoc,
    #[serde(default = "default_horizon")]
    pub horizon: f64,
    #[serde(default = "default_tolerance")]
    pub tolerance: f64,
    #[serde(default = "default_cfl")]
    pub cfl: f64,
    /// Stop a solve once it has converged (MATH.md); false runs every solve to `horizon`.
    #[serde(default = "default_true")]
    pub stop_on_convergence: bool,
}

fn default_accuracy() -> AccuracyDoc {
    AccuracyDoc::High
}
fn default_horizon() -> f64 {
    20.0
}
fn default_tolerance() -> f64 {
    1e-3
}
fn default_cfl() -> f64 {
    0.75
}
fn default_true() -> bool {
    true
}

impl Default for SolverDoc {
    fn default() -> Self {
        SolverDoc {
            accuracy: default_accuracy(),
            horizon: default_horizon(),
            tolerance: default_tolerance(),
            cfl: default_cfl(),
            stop_on_convergence: true,
        }
    }
}

/// A control bound: a number or a constant expression of the params.
#[derive(Debug, Clone, PartialEq)]
pub enum NumberOrExpr {
    Number(f64),
    Expr(String),
}

impl Serialize for NumberOrExpr {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            NumberOrExpr::Number(x) => s.serialize_f64(*x),
            NumberOrExpr::Expr(e) => s.serialize_str(e),
        }
    }
}

impl<'de> Deserialize<'de> for NumberOrExpr {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = NumberOrExpr;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number or a constant expression string")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<NumberOrExpr, E> {
                Ok(NumberOrExpr::Number(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<NumberOrExpr, E> {
                Ok(NumberOrExpr::Number(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<NumberOrExpr, E> {
                Ok(NumberOrExpr::Number(v as f64))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<NumberOrExpr, E> {
                Ok(NumberOrExpr::Expr(v.to_string()))
            }
        }
        d.deserialize_any(V)
    }
}

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// What is wrong with a spec.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SpecErrorKind {
    /// Not JSON at all, or JSON cut short.
    MalformedJson,
    /// A value of the wrong JSON type, a missing field, or a number out of range.
    WrongType,
    /// A field the format does not have.
    UnknownField,
    /// An expression that does not parse.
    Expression,
    /// A name that is neither a state nor a param.
    UnknownName,
    /// A control used inside `f` or `g` (the flow must be control-affine).
    ControlInDynamics,
    /// A list of the wrong length.
    Dimension,
    /// A name used twice.
    DuplicateName,
    /// A name that is not an identifier.
    InvalidName,
    /// A transition naming a mode that does not exist.
    UnknownMode,
    /// A transition from a mode to itself.
    SelfTransition,
    /// A control bound that depends on the state.
    NonConstantBound,
    /// `u_min > u_max`.
    InvertedBounds,
    /// A number that is NaN or infinite.
    NonFinite,
    /// A grid axis with too few points or an empty range.
    BadGrid,
    /// A grid with more points than the configured limit.
    GridTooLarge,
    /// A periodic axis that is not a state.
    UnknownPeriodicAxis,
    /// A negative `alpha`.
    BadAlpha,
    /// `refine_cbf` without a `constraint`.
    MissingConstraint,
    /// A SET that is not one of the documented shapes.
    BadSet,
    /// Solver settings out of range.
    BadSolver,
    /// A spec with no modes or no states.
    Empty,
}

/// A spec error: what is wrong (`kind`), where (`path`, a JSON pointer such as `/modes/1/g/0/0`)
/// and a message for the person who wrote the spec.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{message} (at {path})")]
pub struct SpecError {
    pub kind: SpecErrorKind,
    pub path: String,
    pub message: String,
}

impl SpecError {
    fn new(kind: SpecErrorKind, path: impl Into<String>, message: impl Into<String>) -> SpecError {
        let path = path.into();
        SpecError { kind, path: if path.is_empty() { "/".into() } else { path }, message: message.into() }
    }
}

/// Limits on what a spec may ask for.
#[derive(Debug, Clone, Copy)]
pub struct SpecLimits {
    /// Points per grid.
    pub max_grid_points: u64,
    /// Points over all the grids a synthesis stores (2 per mode, 4 per transition, plus one per mode).
    pub max_total_points: u64,
    pub expr: ExprLimits,
    pub max_modes: usize,
    pub max_transitions: usize,
    pub max_set_depth: usize,
    /// Most characters in the automaton's `name` (free text).
    pub max_name_chars: usize,
}

impl SpecLimits {
    /// No bound but the grid's own (`grid::MAX_AXES` axes, sizes that fit in memory arithmetic): for
    /// specs admitted already, such as a stored spec a job runs.
    pub fn unbounded() -> SpecLimits {
        SpecLimits {
            max_grid_points: u64::MAX,
            max_total_points: u64::MAX,
            expr: ExprLimits { max_len: usize::MAX, max_depth: usize::MAX },
            max_modes: usize::MAX,
            max_transitions: usize::MAX,
            max_set_depth: usize::MAX,
            max_name_chars: usize::MAX,
        }
    }
}

impl Default for SpecLimits {
    fn default() -> Self {
        SpecLimits {
            max_grid_points: 20_000_000,
            max_total_points: 400_000_000,
            expr: ExprLimits::default(),
            max_modes: 32,
            max_transitions: 128,
            max_set_depth: 32,
            max_name_chars: 256,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The validated automaton
// ---------------------------------------------------------------------------------------------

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

/// A transition `from -> to`, taken when the state enters `guard`.
#[derive(Debug, Clone)]
pub struct Transition {
    pub from: usize,
    pub to: usize,
    pub guard: ImplicitSet,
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
    pub global_cbf: Option<Expr>,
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

    /// The content id of this automaton (the hash of its canonical spec).
    pub fn id(&self) -> String {
        self.doc.content_id()
    }

    /// Validates a parsed spec into an automaton.
    pub fn validate(doc: SpecDoc, limits: &SpecLimits) -> Result<Automaton, SpecError> {
        use SpecErrorKind as K;
        // The automaton's name is free text (any Unicode), shown in listings: keep it short.
        let name_chars = doc.name.chars().count();
        if name_chars > limits.max_name_chars {
            return Err(SpecError::new(
                K::InvalidName,
                "/name",
                format!("the name has {name_chars} characters; at most {} are allowed", limits.max_name_chars),
            ));
        }
        if doc.states.is_empty() {
            return Err(SpecError::new(K::Empty, "/states", "a spec needs at least one state"));
        }
        if doc.states.len() > MAX_AXES {
            return Err(SpecError::new(
                K::Dimension,
                "/states",
                format!("at most {MAX_AXES} states are supported (the grid's axes), got {}", doc.states.len()),
            ));
        }
        if doc.controls.is_empty() {
            return Err(SpecError::new(K::Empty, "/controls", "a spec needs at least one control"));
        }
        if doc.modes.is_empty() {
            return Err(SpecError::new(K::Empty, "/modes", "a spec needs at least one mode"));
        }
        if doc.modes.len() > limits.max_modes {
            return Err(SpecError::new(
                K::Dimension,
                "/modes",
                format!("at most {} modes are allowed, got {}", limits.max_modes, doc.modes.len()),
            ));
        }
        if doc.transitions.len() > limits.max_transitions {
            return Err(SpecError::new(
                K::Dimension,
                "/transitions",
                format!("at most {} transitions are allowed, got {}", limits.max_transitions, doc.transitions.len()),
            ));
        }

        // Names: identifiers, unique across states, controls and params.
        let mut seen: HashSet<&str> = HashSet::new();
        for (list, key) in [(&doc.states, "states"), (&doc.controls, "controls")] {
            for (i, name) in list.iter().enumerate() {
                let path = format!("/{key}/{i}");
                check_identifier(name, &path)?;
                if !seen.insert(name) {
                    return Err(SpecError::new(K::DuplicateName, path, format!("the name `{name}` is used twice")));
                }
            }
        }
        for (name, value) in &doc.params {
            let path = format!("/params/{}", escape_pointer(name));
            check_identifier(name, &path)?;
            if !seen.insert(name) {
                return Err(SpecError::new(
                    K::DuplicateName,
                    path,
                    format!("the param `{name}` has the name of a state or control"),
                ));
            }
            if !value.is_finite() {
                return Err(SpecError::new(K::NonFinite, path, format!("the param `{name}` is not a finite number")));
            }
        }
        let mut mode_names: HashSet<&str> = HashSet::new();
        for (i, m) in doc.modes.iter().enumerate() {
            let path = format!("/modes/{i}/name");
            check_identifier(&m.name, &path)?;
            if !mode_names.insert(&m.name) {
                return Err(SpecError::new(K::DuplicateName, path, format!("two modes are named `{}`", m.name)));
            }
        }

        let n = doc.states.len();
        let m = doc.controls.len();
        let vars: Vec<&str> = doc.states.iter().map(String::as_str).collect();
        let params: Vec<(&str, f64)> = doc.params.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        let compiler =
            Compiler { scope: Scope { vars: &vars, params: &params }, limits: &limits.expr, controls: &doc.controls };
        let no_vars =
            Compiler { scope: Scope { vars: &[], params: &params }, limits: &limits.expr, controls: &doc.controls };

        // Modes.
        let mut modes = Vec::with_capacity(doc.modes.len());
        for (qi, md) in doc.modes.iter().enumerate() {
            let base = format!("/modes/{qi}");
            if md.f.len() != n {
                return Err(SpecError::new(
                    K::Dimension,
                    format!("{base}/f"),
                    format!("mode `{}`: f needs {n} entries (one per state), got {}", md.name, md.f.len()),
                ));
            }
            if md.g.len() != n {
                return Err(SpecError::new(
                    K::Dimension,
                    format!("{base}/g"),
                    format!("mode `{}`: g needs {n} rows (one per state), got {}", md.name, md.g.len()),
                ));
            }
            let f =
                md.f.iter()
                    .enumerate()
                    .map(|(i, e)| compiler.compile(e, &format!("{base}/f/{i}"), "f"))
                    .collect::<Result<Vec<_>, _>>()?;
            let mut g = Vec::with_capacity(n);
            for (i, row) in md.g.iter().enumerate() {
                if row.len() != m {
                    return Err(SpecError::new(
                        K::Dimension,
                        format!("{base}/g/{i}"),
                        format!(
                            "mode `{}`: row {i} of g needs {m} entries (one per control), got {}",
                            md.name,
                            row.len()
                        ),
                    ));
                }
                g.push(
                    row.iter()
                        .enumerate()
                        .map(|(j, e)| compiler.compile(e, &format!("{base}/g/{i}/{j}"), "g"))
                        .collect::<Result<Vec<_>, _>>()?,
                );
            }
            let bound = |list: &Vec<NumberOrExpr>, key: &str| -> Result<Vec<f64>, SpecError> {
                if list.len() != m {
                    return Err(SpecError::new(
                        K::Dimension,
                        format!("{base}/{key}"),
                        format!("mode `{}`: {key} needs {m} entries (one per control), got {}", md.name, list.len()),
                    ));
                }
                list.iter()
                    .enumerate()
                    .map(|(j, b)| {
                        let path = format!("{base}/{key}/{j}");
                        let v = match b {
                            NumberOrExpr::Number(x) => *x,
                            NumberOrExpr::Expr(src) => {
                                let e = no_vars.compile(src, &path, "a control bound").map_err(|e| {
                                    if e.kind == K::UnknownName {
                                        SpecError::new(
                                            K::NonConstantBound,
                                            e.path.clone(),
                                            format!("control bounds must be constant: {}", e.message),
                                        )
                                    } else {
                                        e
                                    }
                                })?;
                                e.constant_value().ok_or_else(|| {
                                    SpecError::new(K::NonConstantBound, path.clone(), "control bounds must be constant")
                                })?
                            }
                        };
                        if !v.is_finite() {
                            return Err(SpecError::new(
                                K::NonFinite,
                                path,
                                format!("{key} is not a finite number ({v})"),
                            ));
                        }
                        Ok(v)
                    })
                    .collect()
            };
            let u_min = bound(&md.u_min, "u_min")?;
            let u_max = bound(&md.u_max, "u_max")?;
            for j in 0..m {
                if u_min[j] > u_max[j] {
                    return Err(SpecError::new(
                        K::InvertedBounds,
                        format!("{base}/u_min/{j}"),
                        format!(
                            "mode `{}`: u_min of control `{}` ({}) is above u_max ({})",
                            md.name, doc.controls[j], u_min[j], u_max[j]
                        ),
                    ));
                }
            }
            let cbf = compiler.compile(&md.cbf, &format!("{base}/cbf"), "cbf")?;
            if !md.alpha.is_finite() || md.alpha < 0.0 {
                return Err(SpecError::new(
                    K::BadAlpha,
                    format!("{base}/alpha"),
                    format!("alpha must be a finite number >= 0, got {}", md.alpha),
                ));
            }
            let constraint = md
                .constraint
                .as_ref()
                .map(|c| compiler.compile(c, &format!("{base}/constraint"), "constraint"))
                .transpose()?;
            if md.refine_cbf && constraint.is_none() {
                return Err(SpecError::new(
                    K::MissingConstraint,
                    format!("{base}/refine_cbf"),
                    format!("mode `{}` sets refine_cbf but has no `constraint` to refine against", md.name),
                ));
            }
            modes.push(Mode {
                name: md.name.clone(),
                f,
                g,
                u_min,
                u_max,
                cbf,
                alpha: md.alpha,
                constraint,
                refine_cbf: md.refine_cbf,
            });
        }

        // Transitions.
        let mut transitions = Vec::with_capacity(doc.transitions.len());
        let mut pairs: HashSet<(usize, usize)> = HashSet::new();
        for (ti, td) in doc.transitions.iter().enumerate() {
            let base = format!("/transitions/{ti}");
            let find = |name: &str, key: &str| {
                modes.iter().position(|q| q.name == name).ok_or_else(|| {
                    SpecError::new(K::UnknownMode, format!("{base}/{key}"), format!("there is no mode named `{name}`"))
                })
            };
            let from = find(&td.from, "from")?;
            let to = find(&td.to, "to")?;
            if from == to {
                return Err(SpecError::new(
                    K::SelfTransition,
                    format!("{base}/to"),
                    format!("a transition must join two distinct modes, this one goes from `{}` to itself", td.from),
                ));
            }
            if !pairs.insert((from, to)) {
                return Err(SpecError::new(
                    K::DuplicateName,
                    base.clone(),
                    format!("the transition `{}` -> `{}` is given twice; join the guards with `any`", td.from, td.to),
                ));
            }
            let guard = parse_set(&td.guard, &format!("{base}/guard"), &compiler, n, 1, limits.max_set_depth)?;
            transitions.push(Transition { from, to, guard });
        }

        let global_cbf =
            doc.global_cbf.as_ref().map(|c| compiler.compile(c, "/global_cbf", "global_cbf")).transpose()?;

        // Grid.
        let gd = &doc.grid;
        for (key, len) in [("lo", gd.lo.len()), ("hi", gd.hi.len()), ("points", gd.points.len())] {
            if len != n {
                return Err(SpecError::new(
                    K::Dimension,
                    format!("/grid/{key}"),
                    format!("grid.{key} needs {n} entries (one per state), got {len}"),
                ));
            }
        }
        let mut periodic = vec![false; n];
        for (i, name) in gd.periodic.iter().enumerate() {
            match doc.states.iter().position(|s| s == name) {
                Some(k) => periodic[k] = true,
                None => {
                    return Err(SpecError::new(
                        K::UnknownPeriodicAxis,
                        format!("/grid/periodic/{i}"),
                        format!("`{name}` is not a state, so it cannot be a periodic axis"),
                    ))
                }
            }
        }
        let mut axes = Vec::with_capacity(n);
        for i in 0..n {
            let (lo, hi) = (gd.lo[i], gd.hi[i]);
            if !lo.is_finite() || !hi.is_finite() {
                return Err(SpecError::new(K::NonFinite, format!("/grid/lo/{i}"), "grid bounds must be finite"));
            }
            let points = usize::try_from(gd.points[i]).unwrap_or(usize::MAX);
            axes.push(Axis { lo, hi, points, periodic: periodic[i] });
        }
        let grid = Grid::new(axes, limits.max_grid_points).map_err(|e| match e {
            GridError::TooFewPoints { axis, points } => SpecError::new(
                K::BadGrid,
                format!("/grid/points/{axis}"),
                format!("axis `{}` needs at least 3 points, got {points}", doc.states[axis]),
            ),
            GridError::EmptyRange { axis, lo, hi } => SpecError::new(
                K::BadGrid,
                format!("/grid/hi/{axis}"),
                format!("axis `{}` needs lo < hi, got lo = {lo}, hi = {hi}", doc.states[axis]),
            ),
            GridError::TooManyPoints { points, limit } => SpecError::new(
                K::GridTooLarge,
                "/grid/points",
                format!(
                    "the grid has {points} points ({} per grid), more than this server's limit of {limit}",
                    human_bytes(points.saturating_mul(4))
                ),
            ),
            GridError::AxisCount(c) => {
                SpecError::new(K::Dimension, "/grid", format!("a grid needs 1 to {MAX_AXES} axes, got {c}"))
            }
        })?;
        let grids_stored = (2 * modes.len() + 4 * transitions.len() + modes.len()) as u128;
        let total = grids_stored * grid.len() as u128;
        if total > limits.max_total_points as u128 {
            return Err(SpecError::new(
                K::GridTooLarge,
                "/grid/points",
                format!(
                    "the synthesis would store {grids_stored} grids of {} points ({} in all), more than this server's limit of {} points",
                    grid.len(),
                    human_bytes(total * 4),
                    limits.max_total_points
                ),
            ));
        }

        // Solver.
        let s = &doc.solver;
        let bad = |key: &str, msg: &str| SpecError::new(K::BadSolver, format!("/solver/{key}"), msg.to_string());
        if !s.horizon.is_finite() || s.horizon <= 0.0 || s.horizon > 1e6 {
            return Err(bad("horizon", "horizon must be a positive number of seconds (at most 1e6)"));
        }
        if !s.tolerance.is_finite() || s.tolerance <= 0.0 {
            return Err(bad("tolerance", "tolerance must be a positive number"));
        }
        if !s.cfl.is_finite() || s.cfl <= 0.0 || s.cfl > 1.0 {
            return Err(bad("cfl", "cfl must lie in (0, 1]"));
        }
        let solver = SolverConfig {
            accuracy: match s.accuracy {
                AccuracyDoc::Low => Accuracy::Low,
                AccuracyDoc::Medium => Accuracy::Medium,
                AccuracyDoc::High => Accuracy::High,
                AccuracyDoc::VeryHigh => Accuracy::VeryHigh,
            },
            cfl: s.cfl,
            horizon: s.horizon,
            tolerance: s.tolerance,
            stop_on_convergence: s.stop_on_convergence,
        };
        for (key, _) in &doc.units {
            if !doc.states.contains(key) && !doc.controls.contains(key) {
                return Err(SpecError::new(
                    K::UnknownName,
                    format!("/units/{}", escape_pointer(key)),
                    format!("`{key}` is neither a state nor a control"),
                ));
            }
        }

        Ok(Automaton {
            name: doc.name.clone(),
            states: doc.states.clone(),
            controls: doc.controls.clone(),
            params: doc.params.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            modes,
            transitions,
            global_cbf,
            grid,
            solver,
            units: doc.units.clone(),
            doc,
        })
    }
}

/// Compiles expressions of one spec, turning expression errors into spec errors with paths.
struct Compiler<'a> {
    scope: Scope<'a>,
    limits: &'a ExprLimits,
    controls: &'a [String],
}

impl Compiler<'_> {
    fn compile(&self, src: &str, path: &str, what: &str) -> Result<Expr, SpecError> {
        Expr::compile(src, &self.scope, self.limits).map_err(|e| self.explain(e, src, path, what))
    }

    fn explain(&self, e: ExprError, src: &str, path: &str, what: &str) -> SpecError {
        use SpecErrorKind as K;
        let kind = match e.kind {
            ExprErrorKind::UnknownName if self.controls.iter().any(|c| *c == e.token) => {
                return SpecError::new(
                    K::ControlInDynamics,
                    path,
                    format!(
                        "the control `{}` appears in {what} at position {} of `{}`; the flow must be control-affine, so controls belong only in g's columns",
                        e.token, e.pos, clip(src)
                    ),
                );
            }
            ExprErrorKind::UnknownName => K::UnknownName,
            _ => K::Expression,
        };
        let hint = if kind == K::UnknownName {
            if self.scope.vars.is_empty() {
                " (only params may appear here)"
            } else {
                " (it is neither a state nor a param)"
            }
        } else {
            ""
        };
        SpecError::new(kind, path, format!("in {what} `{}`: {e}{hint}", clip(src)))
    }
}

fn clip(s: &str) -> String {
    if s.chars().count() > 80 {
        format!("{}...", s.chars().take(77).collect::<String>())
    } else {
        s.to_string()
    }
}

fn check_identifier(name: &str, path: &str) -> Result<(), SpecError> {
    let mut chars = name.chars();
    let ok = matches!(chars.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
        && name.len() <= 64;
    if ok {
        Ok(())
    } else {
        Err(SpecError::new(
            SpecErrorKind::InvalidName,
            path,
            format!(
                "`{}` is not a valid name: use letters, digits and _, not starting with a digit, at most 64 characters",
                clip(name)
            ),
        ))
    }
}

fn parse_set(
    v: &Value,
    path: &str,
    compiler: &Compiler,
    n: usize,
    depth: usize,
    max_depth: usize,
) -> Result<ImplicitSet, SpecError> {
    use SpecErrorKind as K;
    if depth > max_depth {
        return Err(SpecError::new(K::BadSet, path, format!("the set nests deeper than {max_depth} levels")));
    }
    let shapes = "a SET is an expression string, {\"all\": [..]}, {\"any\": [..]}, {\"not\": SET} or {\"box\": {\"lo\": [..], \"hi\": [..]}}";
    match v {
        Value::String(s) => Ok(ImplicitSet::Expr(compiler.compile(s, path, "a set")?)),
        Value::Object(map) if map.len() == 1 => {
            let (key, inner) = map.iter().next().expect("one entry");
            let sub = format!("{path}/{}", escape_pointer(key));
            match key.as_str() {
                "all" | "any" => {
                    let items = inner.as_array().ok_or_else(|| {
                        SpecError::new(K::BadSet, sub.clone(), format!("`{key}` takes a list of sets"))
                    })?;
                    if items.is_empty() {
                        return Err(SpecError::new(K::BadSet, sub, format!("`{key}` needs at least one set")));
                    }
                    let sets = items
                        .iter()
                        .enumerate()
                        .map(|(i, s)| parse_set(s, &format!("{sub}/{i}"), compiler, n, depth + 1, max_depth))
                        .collect::<Result<Vec<_>, _>>()?;
                    Ok(if key == "all" { ImplicitSet::All(sets) } else { ImplicitSet::Any(sets) })
                }
                "not" => Ok(ImplicitSet::Not(Box::new(parse_set(inner, &sub, compiler, n, depth + 1, max_depth)?))),
                "box" => {
                    let obj = inner.as_object().ok_or_else(|| {
                        SpecError::new(K::BadSet, sub.clone(), "`box` takes {\"lo\": [..], \"hi\": [..]}")
                    })?;
                    if let Some(k) = obj.keys().find(|k| *k != "lo" && *k != "hi") {
                        return Err(SpecError::new(
                            K::UnknownField,
                            format!("{sub}/{}", escape_pointer(k)),
                            format!("unknown field `{k}` in a box, expected `lo` and `hi`"),
                        ));
                    }
                    let side = |k: &str| -> Result<Vec<Option<f64>>, SpecError> {
                        let p = format!("{sub}/{k}");
                        let list = obj.get(k).and_then(Value::as_array).ok_or_else(|| {
                            SpecError::new(
                                K::BadSet,
                                p.clone(),
                                format!("a box needs `{k}`, a list of {n} numbers or nulls"),
                            )
                        })?;
                        if list.len() != n {
                            return Err(SpecError::new(
                                K::Dimension,
                                p,
                                format!("a box's `{k}` needs {n} entries (one per state), got {}", list.len()),
                            ));
                        }
                        list.iter()
                            .enumerate()
                            .map(|(i, x)| match x {
                                Value::Null => Ok(None),
                                Value::Number(num) => match num.as_f64() {
                                    Some(f) if f.is_finite() => Ok(Some(f)),
                                    _ => Err(SpecError::new(K::NonFinite, format!("{p}/{i}"), "not a finite number")),
                                },
                                _ => Err(SpecError::new(K::WrongType, format!("{p}/{i}"), "expected a number or null")),
                            })
                            .collect()
                    };
                    let lo = side("lo")?;
                    let hi = side("hi")?;
                    for i in 0..n {
                        if let (Some(l), Some(h)) = (lo[i], hi[i]) {
                            if l > h {
                                return Err(SpecError::new(
                                    K::BadSet,
                                    format!("{sub}/lo/{i}"),
                                    format!("a box needs lo <= hi, got lo = {l}, hi = {h}"),
                                ));
                            }
                        }
                    }
                    Ok(ImplicitSet::Box { lo, hi })
                }
                other => Err(SpecError::new(K::BadSet, sub, format!("unknown set operator `{other}`: {shapes}"))),
            }
        }
        _ => Err(SpecError::new(K::BadSet, path, shapes)),
    }
}

/// Escapes a key for a JSON pointer (RFC 6901).
fn escape_pointer(key: &str) -> String {
    key.replace('~', "~0").replace('/', "~1")
}

fn human_bytes(bytes: u128) -> String {
    let b = bytes as f64;
    if b >= 1e12 {
        format!("{:.1} TB", b / 1e12)
    } else if b >= 1e9 {
        format!("{:.1} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.1} MB", b / 1e6)
    } else {
        format!("{:.1} kB", b / 1e3)
    }
}

impl SpecDoc {
    /// Parses JSON text into the wire format, with JSON-pointer paths on every error.
    pub fn from_json(text: &[u8]) -> Result<SpecDoc, SpecError> {
        let mut de = serde_json::Deserializer::from_slice(text);
        let doc: SpecDoc = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let path = pointer_from_path(e.path());
            let inner = e.into_inner();
            let kind = match inner.classify() {
                _ if inner.to_string().starts_with("number out of range") => SpecErrorKind::NonFinite,
                serde_json::error::Category::Syntax | serde_json::error::Category::Eof => SpecErrorKind::MalformedJson,
                _ if inner.to_string().starts_with("unknown field") => SpecErrorKind::UnknownField,
                _ => SpecErrorKind::WrongType,
            };
            SpecError::new(kind, path, strip_position(&inner))
        })?;
        de.end().map_err(|e| SpecError::new(SpecErrorKind::MalformedJson, "/", strip_position(&e)))?;
        Ok(doc)
    }

    /// The canonical JSON form: defaults filled, keys sorted, numbers in one format. It parses
    /// back into the same spec.
    pub fn canonical_json(&self) -> String {
        let v = serde_json::to_value(self).expect("a spec always serialises");
        canonical(&v)
    }

    /// The content id: the first 24 hex digits of the SHA-256 of the canonical JSON.
    pub fn content_id(&self) -> String {
        let digest = Sha256::digest(self.canonical_json().as_bytes());
        digest.iter().take(12).map(|b| format!("{b:02x}")).collect()
    }
}

/// Serialises a JSON value with sorted keys and every number as an `f64` in shortest form.
fn canonical(v: &Value) -> String {
    match v {
        Value::Object(map) => {
            let mut keys: Vec<&String> = map.keys().collect();
            keys.sort();
            let body: Vec<String> = keys
                .iter()
                .map(|k| format!("{}:{}", serde_json::to_string(k).expect("string"), canonical(&map[k.as_str()])))
                .collect();
            format!("{{{}}}", body.join(","))
        }
        Value::Array(items) => format!("[{}]", items.iter().map(canonical).collect::<Vec<_>>().join(",")),
        Value::Number(n) => match (n.as_u64(), n.as_i64()) {
            // Integer fields (grid points) stay integers; every f64 field serialises as a float.
            (Some(u), _) => u.to_string(),
            (None, Some(i)) => i.to_string(),
            _ => format!("{:?}", n.as_f64().unwrap_or(0.0)),
        },
        other => other.to_string(),
    }
}

/// A serde path as a JSON pointer (RFC 6901), `/` for the root.
pub(crate) fn pointer_from_path(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for seg in path.iter() {
        match seg {
            Segment::Seq { index } => out.push_str(&format!("/{index}")),
            Segment::Map { key } => out.push_str(&format!("/{}", escape_pointer(key))),
            Segment::Enum { variant } => out.push_str(&format!("/{}", escape_pointer(variant))),
            Segment::Unknown => {}
        }
    }
    if out.is_empty() {
        "/".into()
    } else {
        out
    }
}

/// serde_json's message without its "at line L column C" suffix, which we replace by the path.
fn strip_position(e: &serde_json::Error) -> String {
    let s = e.to_string();
    let msg = match s.rfind(" at line ") {
        Some(i) => s[..i].to_string(),
        None => s,
    };
    if e.line() > 0 {
        format!("{msg} (line {}, column {})", e.line(), e.column())
    } else {
        msg
    }
}
