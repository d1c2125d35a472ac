//! Replays the committed fuzz corpus (`fuzz/corpus/TARGET/`) and the minimised crashers
//! (`fuzz/regressions/TARGET/`) through the entry points in `hycbf_testkit::fuzz`, which check each
//! target's properties and panic when one fails. Every regression file is listed in its directory's
//! `EXPECTED` file with the outcome it must now get (`ok` or the clean error code), so a crasher
//! that silently starts to be accepted, or rejected for another reason, fails here.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

fn dir(parts: &[&str]) -> PathBuf {
    let mut p = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    for part in parts {
        p = p.join(part);
    }
    p
}

/// The input files of a directory (not the `EXPECTED` list), sorted; none if it does not exist.
fn inputs(path: &Path) -> Vec<PathBuf> {
    let Ok(entries) = fs::read_dir(path) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .map(|e| e.expect("a readable directory entry").path())
        .filter(|p| p.is_file() && p.file_name().is_some_and(|n| n != "EXPECTED"))
        .collect();
    files.sort();
    files
}

/// `FILE: OUTCOME` lines of `EXPECTED` (`#` starts a comment line).
fn expected(path: &Path) -> BTreeMap<String, String> {
    let Ok(text) = fs::read_to_string(path.join("EXPECTED")) else {
        return BTreeMap::new();
    };
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let (file, outcome) = l.split_once(": ").unwrap_or_else(|| panic!("bad EXPECTED line `{l}`"));
            (file.trim().to_string(), outcome.trim().to_string())
        })
        .collect()
}

fn replay(target: &str, run: fn(&[u8]) -> String) {
    let corpus = inputs(&dir(&["corpus", target]));
    assert!(!corpus.is_empty(), "fuzz/corpus/{target} is empty");
    let mut outcomes: BTreeMap<String, usize> = BTreeMap::new();
    for file in &corpus {
        let data = fs::read(file).expect("a readable corpus file");
        let outcome = run(&data);
        *outcomes.entry(outcome).or_default() += 1;
    }
    // A corpus that only ever fails to parse would test little.
    assert!(
        outcomes.keys().any(|o| o.split(' ').any(|part| part.ends_with("ok"))),
        "no input of fuzz/corpus/{target} is accepted: {outcomes:?}"
    );
    eprintln!("{target}: replayed {} corpus files: {outcomes:?}", corpus.len());

    let reg_dir = dir(&["regressions", target]);
    let regressions = inputs(&reg_dir);
    let mut want = expected(&reg_dir);
    let mut wrong = Vec::new();
    for file in &regressions {
        let name = file.file_name().and_then(|n| n.to_str()).expect("a UTF-8 file name").to_string();
        let data = fs::read(file).expect("a readable regression file");
        let outcome = run(&data);
        let expected =
            want.remove(&name).unwrap_or_else(|| panic!("fuzz/regressions/{target}/{name} is not in EXPECTED"));
        if outcome != expected {
            wrong.push(format!("{name}: {outcome} (EXPECTED says {expected})"));
        }
    }
    assert!(wrong.is_empty(), "fuzz/regressions/{target} gets other outcomes:\n{}", wrong.join("\n"));
    assert!(want.is_empty(), "EXPECTED of {target} lists missing files: {:?}", want.keys());
    eprintln!("{target}: replayed {} regression files", regressions.len());
}

#[test]
fn spec_corpus_and_regressions_replay() {
    replay("spec", hycbf_testkit::fuzz::spec);
}

#[test]
fn expr_corpus_and_regressions_replay() {
    replay("expr", hycbf_testkit::fuzz::expr);
}

#[test]
fn filter_request_corpus_and_regressions_replay() {
    replay("filter_request", hycbf_testkit::fuzz::filter_request);
}

/// The entry points hold their properties on the examples the documentation promises work.
#[test]
fn entry_points_accept_the_examples() {
    assert_eq!(hycbf_testkit::fuzz::spec(hycbf::examples::ACC.as_bytes()), "ok");
    assert_eq!(hycbf_testkit::fuzz::spec(b"{\"name\": 1}"), "wrong_type");
    assert_eq!(hycbf_testkit::fuzz::expr(b"d - Th*v - (v0 - v)^2/(2*cd*g)"), "ok");
    assert_eq!(hycbf_testkit::fuzz::expr(b"sin(x"), "UnexpectedEnd");
    let q = br#"{"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0]}"#;
    assert_eq!(hycbf_testkit::fuzz::filter_request(q), "acc:ok plane:unknown_mode batch:invalid_request");
}

/// The planar fuzz automaton has a constant control column (`g = [[1, 0], [0, 1]]`) beside a drift
/// that varies along the last axis (`f = [w y, -w x]`); its synthesis indexed past a one-value
/// coefficient line in the level-set stepper until the coefficients were kept per point.
#[test]
fn a_constant_control_column_beside_a_varying_drift_synthesises() {
    let filters = hycbf_testkit::fuzz::fuzz_filters();
    let (name, plane) = &filters[1];
    assert_eq!(*name, "plane");
    for q in 0..plane.automaton().modes.len() {
        for barrier in plane.switch_aware_barriers(q) {
            let mut grad = [0.0; 2];
            let h = barrier.value_grad(&[0.0, 0.0], &mut grad).expect("the origin lies in the grid");
            assert!(h.is_finite() && grad.iter().all(|g| g.is_finite()), "h = {h}, grad = {grad:?}");
        }
    }
}
