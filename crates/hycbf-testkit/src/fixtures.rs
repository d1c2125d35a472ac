//! Example specs cut down for tests, and writing them where a command reads files.
//!
//! Owns: the ACC example of `hycbf::examples` on smaller grids and shorter horizons, renamed so
//! that each test stores its own automaton, and the JSON files the command-line tests and tools
//! read. It must not embed a spec of its own: the example text comes from `hycbf::examples`.

use std::path::{Path, PathBuf};

use serde_json::{json, Value};

/// The ACC example named `name` on a `points` grid with the given horizon (seconds; a different
/// horizon gives a different content id).
pub fn acc(name: &str, points: [usize; 3], horizon: impl Into<Value>) -> Value {
    let mut v: Value = serde_json::from_str(hycbf::examples::ACC).expect("the ACC example is JSON");
    v["name"] = json!(name);
    v["grid"]["points"] = json!(points);
    v["solver"]["horizon"] = horizon.into();
    v
}

/// The ACC example on a 16 x 21 x 21 grid with a 5 s horizon.
pub fn small_acc(name: &str) -> Value {
    acc(name, [16, 21, 21], 5)
}

/// Writes `v` pretty-printed to `dir/name`; returns the path.
pub fn write_json(dir: &Path, name: &str, v: &Value) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, serde_json::to_string_pretty(v).expect("a JSON value serialises"))
        .unwrap_or_else(|e| panic!("cannot write {}: {e}", p.display()));
    p
}
