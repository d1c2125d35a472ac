//! The fuzz properties: one function per cargo-fuzz target in `fuzz/`, shared with
//! `tests/fuzz_corpus.rs`, which replays the committed corpus and regressions through them on the
//! stable toolchain.
//!
//! Owns: what each target feeds to the library and the properties it checks. Every entry point
//! takes arbitrary bytes, must return normally on any input the library handles correctly, and
//! panics (which the fuzzer reports as a crash) only when a property fails. It returns a short
//! outcome (`ok` or the error code) so that a regression test can pin the clean error an input
//! now gets. It must not be used by the service, the command line or the core, and it must not
//! reimplement what it checks: it calls the library's own parsing, validation and `wire` code.
//!
//! - `spec`: JSON bytes through `Automaton::from_json`, as `POST /v1/automata` does. A spec that
//!   validates has a canonical JSON that validates again to the same document and content id, and
//!   every compiled expression evaluates at the grid's corners and centre; an error names a JSON
//!   pointer that exists in the input.
//! - `expr`: UTF-8 text compiled in three scopes (the ACC and Dubins states, and a wide scope that
//!   takes the flat-tangent path). Value and gradient agree across the interpreters and scopes,
//!   a constant is constant, a variable the expression does not read has a zero symbolic
//!   derivative, and an error's position lies within the source.
//! - `filter_request`: JSON bytes through the same parsing and `wire` code as the HTTP filter
//!   routes, against two small synthesised automata (the ACC example on a coarse grid, one control;
//!   a planar two-mode automaton, two controls), both with grid CBFs on the switch-aware path. An
//!   answer has `u` in the mode's box, a known status, finite numbers and a JSON round trip; an
//!   error has a known code that is not a server error.

use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;

use serde_json::Value;

use hycbf::expr::{Expr, Limits, Scope};
use hycbf::filter::{FilterOutput, SafetyFilter};
use hycbf::levelset::ControlAffine;
use hycbf::spec::{Automaton, GlobalCbf, SpecErrorKind};
use hycbf::wire::{self, BatchRequest, FilterRequest, FilterResponse, WireError};

/// The outcome string of an accepted input.
pub const OK: &str = "ok";

// ---------------------------------------------------------------------------------------------
// spec
// ---------------------------------------------------------------------------------------------

/// Parses and validates `data` as a spec; returns `ok` or the error kind (`bad_grid`, ...).
pub fn spec(data: &[u8]) -> String {
    match Automaton::from_json(data) {
        Ok(aut) => {
            check_valid_spec(&aut);
            OK.to_string()
        }
        Err(e) => {
            assert!(!e.message.is_empty(), "an empty message for {e:?}");
            assert!(e.path.starts_with('/'), "the path {:?} is not a JSON pointer", e.path);
            if e.kind != SpecErrorKind::MalformedJson {
                if let Ok(input) = serde_json::from_slice::<Value>(data) {
                    // A `Value` keeps the last of duplicate keys, the spec parser meets the first.
                    let pointer = if e.path == "/" { "" } else { e.path.as_str() };
                    assert!(
                        input.pointer(pointer).is_some() || has_duplicate_keys(data),
                        "the error path {} does not exist in the input: {e:?}",
                        e.path
                    );
                }
            }
            kind_name(e.kind)
        }
    }
}

/// Whether some JSON object in `data` has a key twice.
fn has_duplicate_keys(data: &[u8]) -> bool {
    struct Unique;
    impl<'de> serde::Deserialize<'de> for Unique {
        fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Unique, D::Error> {
            d.deserialize_any(UniqueVisitor)
        }
    }
    struct UniqueVisitor;
    impl<'de> serde::de::Visitor<'de> for UniqueVisitor {
        type Value = Unique;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("any JSON value")
        }
        fn visit_bool<E>(self, _: bool) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_i64<E>(self, _: i64) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_u64<E>(self, _: u64) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_f64<E>(self, _: f64) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_str<E>(self, _: &str) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_unit<E>(self) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Unique, A::Error> {
            while seq.next_element::<Unique>()?.is_some() {}
            Ok(Unique)
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Unique, A::Error> {
            let mut keys = std::collections::HashSet::new();
            while let Some(key) = map.next_key::<String>()? {
                map.next_value::<Unique>()?;
                if !keys.insert(key) {
                    return Err(serde::de::Error::custom("a duplicate key"));
                }
            }
            Ok(Unique)
        }
    }
    serde_json::from_slice::<Unique>(data).is_err()
}

fn kind_name(kind: SpecErrorKind) -> String {
    match serde_json::to_value(kind) {
        Ok(Value::String(s)) => s,
        other => panic!("a spec error kind serialises as {other:?}"),
    }
}

fn check_valid_spec(aut: &Automaton) {
    let canonical = aut.doc.canonical_json();
    let again = match Automaton::from_json(canonical.as_bytes()) {
        Ok(a) => a,
        Err(e) => panic!("the canonical JSON of a valid spec does not validate: {e}\n{canonical}"),
    };
    assert_eq!(again.doc, aut.doc, "the canonical JSON parses into a different spec");
    assert_eq!(again.id(), aut.id(), "the content id changes through the canonical JSON");
    assert_eq!(again.doc.canonical_json(), canonical, "the canonical JSON is not a fixed point");

    // Every compiled expression at the grid's corners (up to 8) and centre.
    let n = aut.states.len();
    let m = aut.controls.len();
    let axes = aut.grid.axes();
    let mut points: Vec<Vec<f64>> = (0..8usize.min(1 << n))
        .map(|c| axes.iter().enumerate().map(|(i, a)| if c >> i & 1 == 1 { a.hi } else { a.lo }).collect())
        .collect();
    points.push(axes.iter().map(|a| 0.5 * (a.lo + a.hi)).collect());
    let mut f = vec![0.0; n];
    let mut g = vec![0.0; n * m];
    let mut grad = vec![0.0; n];
    for x in &points {
        for mode in &aut.modes {
            mode.eval(x, &mut f, &mut g);
            let _ = mode.cbf.eval_grad(x, &mut grad);
            if let Some(c) = &mode.constraint {
                let _ = c.eval(x);
            }
            for j in 0..m {
                assert!(mode.u_min[j].is_finite() && mode.u_max[j].is_finite() && mode.u_min[j] <= mode.u_max[j]);
            }
        }
        for t in &aut.transitions {
            assert!(t.from != t.to && t.from < aut.modes.len() && t.to < aut.modes.len());
            let _ = t.guard.value(x);
        }
        if let Some(GlobalCbf::Given(e)) = &aut.global_cbf {
            let _ = e.eval_grad(x, &mut grad);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// expr
// ---------------------------------------------------------------------------------------------

const ACC_VARS: [&str; 3] = ["p", "v", "d"];
const DUBINS_VARS: [&str; 4] = ["x", "y", "theta", "v"];
/// More than six variables: `eval_grad` takes the flat-tangent path.
const WIDE_VARS: [&str; 9] = ["p", "v", "d", "x", "y", "theta", "z", "w", "t"];
const PARAMS: [(&str, f64); 12] = [
    ("m", 1650.0),
    ("g", 9.81),
    ("v0", 14.0),
    ("Th", 1.8),
    ("cd", 0.3),
    ("ci", 0.1),
    ("w_dry", 0.5),
    ("a_dry", 2.0),
    ("w_wet", 0.2),
    ("a_wet", 0.5),
    ("x_wet", 8.0),
    ("k", 3.0),
];

/// Values of the wide scope's variables at the evaluation points (row per point).
const POINTS: [[f64; 9]; 7] = [
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
    [50.0, 25.0, 60.0, 5.0, -5.0, std::f64::consts::FRAC_PI_2, -1.0, 2.0, 0.25],
    [-1.0, -0.5, 2.0, -3.0, 0.5, -3.0, 1e-300, -0.0, 7.0],
    [1e10, -1e10, 1e-10, 1e300, -1e300, 100.0, 3.0, -2.0, 0.5],
    [-20.0, 10.0, 0.0, 8.0, 5.0, 0.0, -7.5, 1e6, -1e-6],
    [120.0, 40.0, 100.0, 0.5, 10.0, -std::f64::consts::FRAC_PI_4, 0.0, 4.0, -3.0],
];

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

/// Compiles `data` (UTF-8, else nothing) in three scopes; returns `ok` when it compiles in the
/// wide scope, else the error kind there (`UnknownName`, `TooDeep`, ...).
pub fn expr(data: &[u8]) -> String {
    let Ok(src) = std::str::from_utf8(data) else {
        return "not_utf8".to_string();
    };
    let limits = Limits::default();
    let compile = |vars: &[&str]| Expr::compile(src, &Scope { vars, params: &PARAMS }, &limits);
    let wide = compile(&WIDE_VARS);
    let outcome = match &wide {
        Ok(e) => {
            check_expr(e, &POINTS.map(|p| p.to_vec()));
            OK.to_string()
        }
        Err(err) => {
            let chars = src.chars().count();
            assert!(err.pos <= chars, "error position {} past the end ({chars} characters): {err:?}", err.pos);
            assert!(!err.to_string().is_empty());
            let kind = format!("{:?}", err.kind);
            kind.split([' ', '{']).next().unwrap_or_default().to_string()
        }
    };
    // The narrow scopes see a subset of the names: where they compile, so does the wide scope, and
    // the two agree bit for bit on every shared variable.
    for vars in [&ACC_VARS[..], &DUBINS_VARS[..]] {
        let Ok(narrow) = compile(vars) else { continue };
        let Ok(wide) = &wide else {
            panic!("`{src}` compiles with the variables {vars:?} but not with {WIDE_VARS:?}");
        };
        let map: Vec<usize> = vars.iter().map(|v| WIDE_VARS.iter().position(|w| w == v).unwrap_or(0)).collect();
        let points: Vec<Vec<f64>> = POINTS.iter().map(|p| map.iter().map(|&i| p[i]).collect()).collect();
        check_expr(&narrow, &points);
        let mut g_narrow = vec![0.0; vars.len()];
        let mut g_wide = vec![0.0; WIDE_VARS.len()];
        for (x, xw) in points.iter().zip(POINTS.iter()) {
            let v = narrow.eval_grad(x, &mut g_narrow);
            let vw = wide.eval_grad(xw, &mut g_wide);
            assert!(same(v, vw), "`{src}`: {v} with {vars:?}, {vw} with the wide scope at {xw:?}");
            for (k, &i) in map.iter().enumerate() {
                assert!(
                    same(g_narrow[k], g_wide[i]),
                    "`{src}`: d/d{} is {} with {vars:?}, {} with the wide scope at {xw:?}",
                    vars[k],
                    g_narrow[k],
                    g_wide[i]
                );
            }
        }
    }
    outcome
}

fn check_expr(e: &Expr, points: &[Vec<f64>]) {
    let n = e.n_vars();
    let src = e.source();
    let constant = e.constant_value();
    let derivatives: Vec<Expr> = (0..n).map(|i| e.derivative(i)).collect();
    let mut grad = vec![0.0; n];
    for x in points {
        let v = e.eval(x);
        let vg = e.eval_grad(x, &mut grad);
        assert!(same(v, vg), "`{src}`: eval gives {v}, eval_grad {vg} at {x:?}");
        if let Some(c) = constant {
            assert!(same(v, c), "`{src}` folds to {c} but evaluates to {v} at {x:?}");
        }
        for (i, d) in derivatives.iter().enumerate() {
            let dv = d.eval(x);
            if !e.depends_on(i) {
                assert!(dv == 0.0, "`{src}` does not read variable {i} but its derivative is {dv} at {x:?}");
            }
        }
    }
    // Extra and missing entries are allowed: missing variables read as NaN, a short gradient
    // buffer gets the first entries.
    let _ = e.eval(&[]);
    let _ = e.eval_grad(&[], &mut []);
    let long: Vec<f64> = (0..n + 3).map(|i| i as f64).collect();
    let _ = e.eval_grad(&long, &mut grad[..n / 2]);
    let _ = e.derivative(n + 5).eval(&long);
}

// ---------------------------------------------------------------------------------------------
// filter_request
// ---------------------------------------------------------------------------------------------

/// A planar automaton with two controls: a rotation field, disks as CBFs, a guard each way.
const PLANE_SPEC: &str = r#"{
  "name": "fuzz-plane",
  "states": ["x", "y"],
  "controls": ["ux", "uy"],
  "params": {"w": 0.5},
  "modes": [
    {"name": "a", "f": ["w*y", "-w*x"], "g": [["1", "0"], ["0", "1"]],
     "u_min": [-1, -1], "u_max": [1, "2*w"], "cbf": "9 - x^2 - y^2", "alpha": 2},
    {"name": "b", "f": ["0", "0"], "g": [["1", "0"], ["0", "0.5"]],
     "u_min": [-0.5, -0.5], "u_max": [0.5, 0.5], "cbf": "4 - (x - 1)^2 - y^2",
     "constraint": "4 - (x - 1)^2 - y^2", "refine_cbf": true}
  ],
  "transitions": [
    {"from": "a", "to": "b", "guard": "x - 1"},
    {"from": "b", "to": "a", "guard": {"all": ["-x - 0.5", {"box": {"lo": [null, -2], "hi": [null, 2]}}]}}
  ],
  "global_cbf": "4 - x^2 - y^2",
  "grid": {"lo": [-4, -4], "hi": [4, 4], "points": [21, 21]},
  "solver": {"accuracy": "low", "horizon": 2}
}"#;

/// The largest batch the target sends (the service's default is 10,000).
const BATCH_LIMIT: usize = 64;

fn build_filter(spec: &Value) -> SafetyFilter {
    let aut = match Automaton::from_json(spec.to_string().as_bytes()) {
        Ok(a) => a,
        Err(e) => panic!("the fuzz automaton does not validate: {e}"),
    };
    let syn = match hycbf::synthesis::synthesize(&aut, &|_| {}, &AtomicBool::new(false)) {
        Ok(s) => s,
        Err(e) => panic!("the fuzz automaton does not synthesise: {e}"),
    };
    SafetyFilter::new(aut, &syn)
}

/// The two filters, built once per process.
pub fn fuzz_filters() -> &'static [(&'static str, SafetyFilter); 2] {
    static FILTERS: OnceLock<[(&'static str, SafetyFilter); 2]> = OnceLock::new();
    FILTERS.get_or_init(|| {
        // The ACC example (dry -> ice) on a 12 x 13 x 13 grid, the ice mode's local CBF refined on
        // the grid: one control, grid CBFs on both the switch-aware and the local path.
        let mut acc = crate::fixtures::acc("fuzz-acc", [12, 13, 13], 5);
        acc["solver"]["accuracy"] = "low".into();
        acc["modes"][1]["refine_cbf"] = true.into();
        let plane: Value = serde_json::from_str(PLANE_SPEC).expect("the plane spec is JSON");
        [("acc", build_filter(&acc)), ("plane", build_filter(&plane))]
    })
}

/// The error codes the filter routes may answer with a 4xx status.
const CLIENT_CODES: [&str; 10] = [
    "malformed_json",
    "invalid_request",
    "unknown_mode",
    "wrong_dimension",
    "non_finite",
    "outside_grid",
    "no_global_cbf",
    "too_many_constraints",
    "batch_too_large",
    "out_of_range",
];

fn check_error(e: &WireError, input: &[u8]) {
    assert!(
        CLIENT_CODES.contains(&e.code),
        "a filter request gets the error `{}` ({}), input {:?}",
        e.code,
        e.message,
        String::from_utf8_lossy(input)
    );
    assert!(!e.message.is_empty(), "an empty message for {e:?}");
    if let Some(p) = &e.path {
        assert!(p.starts_with('/'), "the path {p:?} is not a JSON pointer");
    }
}

fn check_response(filter: &SafetyFilter, req: &FilterRequest, resp: &FilterResponse) {
    let aut = filter.automaton();
    let q = aut.mode_index(&req.mode).expect("an answered request names a mode");
    let mode = &aut.modes[q];
    let m = aut.controls.len();
    assert_eq!(resp.u.len(), m, "u has the wrong length");
    for j in 0..m {
        let u = resp.u[j];
        assert!(
            u.is_finite() && mode.u_min[j] <= u && u <= mode.u_max[j],
            "u[{j}] = {u} lies outside [{}, {}] for {req:?}",
            mode.u_min[j],
            mode.u_max[j]
        );
    }
    match resp.status.as_str() {
        "unchanged" => assert!(
            resp.u.iter().zip(&req.u_nom).all(|(a, b)| a.to_bits() == b.to_bits()),
            "status unchanged but u = {:?} differs from u_nom = {:?}",
            resp.u,
            req.u_nom
        ),
        "modified" | "infeasible" => {}
        other => panic!("unknown status `{other}`"),
    }
    assert!(resp.max_violation.is_finite() && resp.max_violation >= 0.0, "max_violation = {}", resp.max_violation);
    assert!(!resp.constraints.is_empty(), "an answer without constraints for {req:?}");
    for c in &resp.constraints {
        assert!(!c.cbf.is_empty());
        assert_eq!(c.lg_h.len(), m);
        let numbers = [c.h, c.lf_h, c.slack].into_iter().chain(c.lg_h.iter().copied());
        for v in numbers {
            assert!(v.is_finite(), "a non-finite number in {c:?} for {req:?}");
        }
    }
    let text = serde_json::to_vec(resp).expect("a response serialises");
    let back: FilterResponse = serde_json::from_slice(&text).expect("a response parses back");
    assert_eq!(&back, resp, "the response changes through JSON");
}

/// Parses `data` as the filter routes do (one request, then a batch) and answers it with both
/// filters; returns `acc:OUTCOME plane:OUTCOME batch:OUTCOME` (each `ok` or an error code, the
/// batch's against the ACC filter).
pub fn filter_request(data: &[u8]) -> String {
    let filters = fuzz_filters();
    let mut outcomes = Vec::with_capacity(3);
    let single: Result<FilterRequest, WireError> = parse_body(data);
    for (name, filter) in filters {
        let result = single.as_ref().map_err(Clone::clone).and_then(|req| {
            let mut out = FilterOutput::with_controls(filter.automaton().controls.len());
            wire::filter_one(filter, req, &mut out, "").map(|resp| (req, resp))
        });
        outcomes.push(match result {
            Ok((req, resp)) => {
                check_response(filter, req, &resp);
                format!("{name}:{OK}")
            }
            Err(e) => {
                check_error(&e, data);
                format!("{name}:{}", e.code)
            }
        });
    }
    let batch: Result<BatchRequest, WireError> = parse_body(data);
    let mut batch_outcome = String::new();
    for (name, filter) in filters {
        let result = batch.as_ref().map_err(Clone::clone).and_then(|b| wire::filter_batch(filter, b, BATCH_LIMIT));
        let outcome = match result {
            Ok(resp) => {
                let b = batch.as_ref().expect("an answered batch parsed");
                assert_eq!(resp.results.len(), b.queries.len(), "a batch answer of the wrong length");
                for (req, r) in b.queries.iter().zip(&resp.results) {
                    check_response(filter, req, r);
                }
                OK
            }
            Err(e) => {
                check_error(&e, data);
                e.code
            }
        };
        if *name == "acc" {
            batch_outcome = format!("batch:{outcome}");
        }
    }
    outcomes.push(batch_outcome);
    outcomes.join(" ")
}

/// `service::routes::parse_body` without the HTTP error type: a syntax error first, else the
/// typed parse's error.
fn parse_body<T: serde::de::DeserializeOwned>(data: &[u8]) -> Result<T, WireError> {
    wire::parse_json(data).map_err(|e| hycbf::service::routes::syntax_error(data).unwrap_or(e))
}
