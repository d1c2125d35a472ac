//! The command line through the built binary: exit codes, messages, and the store it shares
//! with the service (synth stores what a POST would; export writes loadable grids).

mod common;

use std::path::{Path, PathBuf};

use hycbf::ValueGrid;
use serde_json::{json, Value};

use common::{hycbf, text};
use hycbf_testkit::fixtures::{small_acc, write_json};

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("api/examples").join(name)
}

/// An edit that breaks a spec.
type Edit = Box<dyn Fn(&mut Value)>;

#[test]
fn validate_summarises_the_examples() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("unused.db");
    let out = hycbf(&db, &["validate", example("acc.json").to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let s = text(&out.stdout);
    assert!(s.starts_with("acc-dry-ice: valid\n"), "{s}");
    assert!(s.contains("p, v, d"), "{s}");
    assert!(s.contains("2: dry, ice"), "{s}");
    assert!(s.contains("dry -> ice"), "{s}");
    assert!(s.contains("36 x 51 x 51 = 93,636 points, 374.5 kB per grid"), "{s}");
    assert!(s.contains("10 stored"), "{s}");
    assert!(s.contains("medium accuracy, horizon 20 s"), "{s}");
    assert!(s.lines().count() <= 24, "one screen: {s}");
    assert!(!db.exists(), "validate does not touch the database");

    let out = hycbf(&db, &["validate", example("dubins.json").to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let s = text(&out.stdout);
    assert!(s.contains("x, y, theta, v"), "{s}");
    assert!(s.contains("periodic"), "{s}");

    let out = hycbf(&db, &["validate", example("ring.json").to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let s = text(&out.stdout);
    assert!(s.contains("asphalt -> gravel (reset), gravel -> ice, ice -> asphalt"), "{s}");
    assert!(s.contains("chained, a cycle: rounds to the fixed point"), "{s}");
}

#[test]
fn validate_reports_spec_errors_with_their_path_and_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("unused.db");
    let base = small_acc("broken");
    let cases: Vec<(&str, Edit, &str, &str)> = vec![
        ("unknown name", Box::new(|v| v["modes"][0]["f"][1] = json!("-(0.1 + 5*w)/m")), "/modes/0/f/1", "`w`"),
        ("wrong rows", Box::new(|v| v["modes"][1]["g"] = json!([["0"], ["1/m"]])), "/modes/1/g", ""),
        ("unknown mode", Box::new(|v| v["transitions"][0]["from"] = json!("snow")), "/transitions/0/from", "snow"),
        ("unknown field", Box::new(|v| v["solver"]["speed"] = json!(3)), "/solver", "speed"),
    ];
    for (what, edit, path, mention) in cases {
        let mut spec = base.clone();
        edit(&mut spec);
        let file = write_json(dir.path(), "broken.json", &spec);
        let out = hycbf(&db, &["validate", file.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(2), "{what}: {}", text(&out.stderr));
        let err = text(&out.stderr);
        let mut lines = err.lines();
        let first = lines.next().unwrap_or("");
        assert!(first.starts_with("error: "), "{what}: {err}");
        assert!(first.contains(mention), "{what}: {err}");
        let at = lines.next().unwrap_or("");
        assert!(at.starts_with(&format!("  at {path}")), "{what}: expected `  at {path}`, got {err}");
        assert!(out.stdout.is_empty());
    }
    // Not JSON: exit 2 too (a spec error), with a position.
    let file = dir.path().join("cut.json");
    std::fs::write(&file, "{\"name\": \"x\", ").unwrap();
    let out = hycbf(&db, &["validate", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("line 1"), "{}", text(&out.stderr));
    // A missing file is an I/O error: exit 1.
    let out = hycbf(&db, &["validate", dir.path().join("missing.json").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).starts_with("error: cannot read"), "{}", text(&out.stderr));
}

#[test]
fn synth_stores_the_result_and_export_writes_loadable_grids() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("hycbf.db");
    let spec = write_json(dir.path(), "small.json", &small_acc("acc-cli"));
    let out = hycbf(&db, &["synth", spec.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let aut: Value = serde_json::from_slice(&out.stdout).expect("synth prints the automaton JSON");
    assert_eq!(aut["status"], "succeeded");
    assert_eq!(aut["job"]["attempts"], 1);
    // Standard error is not a terminal here: the progress is lines, from the start to the end.
    let log = text(&out.stderr);
    let lines: Vec<&str> = log.lines().collect();
    assert_eq!(lines.first().copied(), Some("acc-cli: started"), "{log}");
    assert!(lines.last().is_some_and(|l| l.starts_with("acc-cli: succeeded after ")), "{log}");
    assert!(!log.contains('\r') && !log.contains('\u{1b}'), "no bar drawn into a pipe: {log:?}");
    assert_eq!(aut["report"]["shape"], json!([16, 21, 21]));
    let id = aut["id"].as_str().unwrap().to_string();

    // Again: nothing computed, the same document.
    let out = hycbf(&db, &["synth", spec.to_str().unwrap()]);
    assert!(out.status.success());
    assert!(text(&out.stderr).contains("nothing to compute"), "{}", text(&out.stderr));
    let again: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(again["id"], aut["id"]);
    assert_eq!(again["job"]["finished_at"], aut["job"]["finished_at"]);
    assert_eq!(again["report"], aut["report"]);

    let out_dir = dir.path().join("export");
    let out = hycbf(&db, &["export", &id, out_dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let mut files: Vec<String> =
        std::fs::read_dir(&out_dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    files.sort();
    let mut expected: Vec<String> = ["dry", "ice"]
        .iter()
        .flat_map(|m| ["initial", "local", "safe"].iter().map(move |k| format!("{m}.{k}.npy")))
        .chain(
            ["refined", "safe_switching", "unsafe_switching", "back_unsafe"].iter().map(|k| format!("dry-ice.{k}.npy")),
        )
        .chain(["report.json".to_string()])
        .collect();
    expected.sort();
    assert_eq!(files, expected);
    for f in files.iter().filter(|f| f.ends_with(".npy")) {
        let g = ValueGrid::read_npy(&out_dir.join(f)).unwrap();
        assert_eq!(g.shape, vec![16, 21, 21], "{f}");
        assert!(g.values.iter().all(|v| v.is_finite()), "{f}");
    }
    let report: Value = serde_json::from_str(&std::fs::read_to_string(out_dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(report, aut["report"]);
    // The exported safe set of `ice` (no transitions) is its local CBF.
    let local = ValueGrid::read_npy(&out_dir.join("ice.local.npy")).unwrap();
    let safe = ValueGrid::read_npy(&out_dir.join("ice.safe.npy")).unwrap();
    assert_eq!(local, safe);

    // Filter and simulate answer from the same store.
    let q = json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0]});
    let one = write_json(dir.path(), "q.json", &q);
    let out = hycbf(&db, &["filter", &id, one.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let f: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(f["constraints"][0]["cbf"], "refined:dry-ice");
    let batch = write_json(dir.path(), "b.json", &json!({"queries": [q, q, q]}));
    let out = hycbf(&db, &["filter", &id, batch.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let b: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(b["results"].as_array().unwrap().len(), 3);
    assert_eq!(b["results"][2], f);
    let bad = write_json(dir.path(), "bad.json", &json!({"mode": "dry", "state": [50.0], "u_nom": [0.0]}));
    let out = hycbf(&db, &["filter", &id, bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("  at /state"), "{}", text(&out.stderr));

    let sim = write_json(
        dir.path(),
        "sim.json",
        &json!({"mode": "dry", "state": [0.0, 30.0, 80.0], "controller": "switch_aware", "nominal": ["0"], "dt": 0.05, "t_end": 1.0}),
    );
    let out = hycbf(&db, &["simulate", &id, sim.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let s: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(s["controller"], "switch_aware");
    assert!(s["trajectory"]["t"].as_array().unwrap().len() > 10);

    // Unknown ids fail with exit 1 and say so.
    let out = hycbf(&db, &["export", "000000", out_dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).contains("there is no automaton 000000"), "{}", text(&out.stderr));
}

#[test]
fn synth_refuses_an_invalid_spec_with_exit_2_and_stores_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("hycbf.db");
    let mut spec = small_acc("bad");
    spec["modes"][0]["cbf"] = json!("d - Th*q");
    let file = write_json(dir.path(), "bad.json", &spec);
    let out = hycbf(&db, &["synth", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(err.contains("  at /modes/0/cbf"), "{err}");
    assert!(!db.exists(), "nothing stored for an invalid spec");
}

#[test]
fn a_computed_global_cbf_is_validated_synthesised_and_exported_as_global_npy() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("hycbf.db");
    let mut spec = small_acc("acc-cli-global");
    spec["global_cbf"] = json!({"refine": true});
    let file = write_json(dir.path(), "global.json", &spec);
    let out = hycbf(&db, &["validate", file.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let s = text(&out.stdout);
    assert!(s.contains("computed (grid `global`)"), "{s}");
    assert!(s.contains("11 stored"), "{s}");

    let out = hycbf(&db, &["synth", file.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let aut: Value = serde_json::from_slice(&out.stdout).unwrap();
    let id = aut["id"].as_str().unwrap().to_string();
    let out_dir = dir.path().join("export");
    let out = hycbf(&db, &["export", &id, out_dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("wrote 11 grids"), "{}", text(&out.stdout));
    let global = ValueGrid::read_npy(&out_dir.join("global.npy")).unwrap();
    assert_eq!(global.shape, vec![16, 21, 21]);
    let inside = global.values.iter().filter(|v| **v >= 0.0).count();
    assert_eq!(json!(inside), aut["report"]["global"]["safe"]["count"]);

    let q = write_json(
        dir.path(),
        "q.json",
        &json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0], "cbf": "global"}),
    );
    let out = hycbf(&db, &["filter", &id, q.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let f: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(f["constraints"][0]["cbf"], "global");
}
