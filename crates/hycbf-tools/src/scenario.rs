//! What bench-load and soak query: the spec, its mode, and seeded random `/filter` requests.
//!
//! Owns: reading and validating the spec file with the library's own parser, choosing the mode the
//! load queries, drawing query states and nominal controls from a seed (`SplitMix64` of the
//! library, so a run can be repeated), and the machine's load average for the reports. It must
//! not talk to a server.

use std::path::Path;

use hycbf::montecarlo::SplitMix64;
use hycbf::spec::Automaton;
use serde_json::{json, Value};

/// `count` filter requests in `mode`: states inside the grid (2% in from each edge), nominal
/// controls inside the mode's box, all drawn from `seed`.
pub fn queries(aut: &Automaton, mode: &str, count: usize, seed: u64) -> Vec<Value> {
    let q = aut.mode_index(mode).unwrap_or(0);
    let m = &aut.modes[q];
    let mut rng = SplitMix64::new(seed);
    (0..count)
        .map(|_| {
            let state: Vec<f64> = aut
                .grid
                .axes()
                .iter()
                .map(|a| {
                    let margin = 0.02 * (a.hi - a.lo);
                    rng.uniform(a.lo + margin, a.hi - margin)
                })
                .collect();
            let u_nom: Vec<f64> = m.u_min.iter().zip(&m.u_max).map(|(&lo, &hi)| rng.uniform(lo, hi)).collect();
            json!({"mode": m.name, "state": state, "u_nom": u_nom})
        })
        .collect()
}

/// The one-, five- and fifteen-minute load averages of /proc/loadavg (empty where there is none).
pub fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

/// The spec file's bytes, its automaton, and the mode the load queries: `mode`, or by default the
/// source of the first transition (the first mode where there is none).
pub fn load_scenario(spec: &Path, mode: Option<&str>) -> Result<(Vec<u8>, Automaton, String), String> {
    let text = std::fs::read(spec).map_err(|e| format!("cannot read {}: {e}", spec.display()))?;
    let aut = Automaton::from_json(&text).map_err(|e| format!("{}: {e}", spec.display()))?;
    let mode = match mode {
        Some(m) => m.to_string(),
        None => {
            aut.transitions.first().map(|t| aut.modes[t.from].name.clone()).unwrap_or_else(|| aut.modes[0].name.clone())
        }
    };
    if aut.mode_index(&mode).is_none() {
        return Err(format!("--mode {mode}: the spec has no such mode"));
    }
    Ok((text, aut, mode))
}
