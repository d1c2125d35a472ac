//! The picture routes against a real server (bound to a random loopback port, on a temporary
//! SQLite file, driven with reqwest), and `hycbf plot` / `hycbf simulate --format svg` through the
//! built binary. The ACC example on a 16 x 21 x 21 grid keeps the syntheses fast.

mod common;

use std::sync::atomic::Ordering;

use serde_json::{json, Value};

use common::{hycbf, text};
use hycbf_testkit::fixtures::{small_acc, write_json};
use hycbf_testkit::server::{Server, TestSynth};

/// A run from dry road onto the ice at p = 100 m.
fn crossing() -> Value {
    json!({"mode": "dry", "state": [0.0, 22.0, 85.0], "controller": "switch_aware",
           "nominal": ["m*(30 - v)"], "dt": 0.05, "t_end": 20.0, "stop": "p - 130"})
}

/// Checks that `svg` is one well-formed SVG element: it opens with `<svg`, closes with `</svg>`,
/// and every tag in between is closed in order.
fn assert_well_formed(svg: &str) {
    let svg = svg.trim();
    assert!(svg.starts_with("<svg"), "does not start with <svg: {}", &svg[..svg.len().min(80)]);
    assert!(svg.ends_with("</svg>"), "does not end with </svg>");
    let mut open: Vec<&str> = Vec::new();
    let mut rest = svg;
    while let Some(start) = rest.find('<') {
        let end = rest[start..].find('>').expect("a tag is not closed") + start;
        let tag = &rest[start + 1..end];
        assert!(!tag.contains('<'), "a `<` inside a tag: {tag}");
        if tag.starts_with('?') || tag.starts_with('!') {
        } else if let Some(name) = tag.strip_prefix('/') {
            assert_eq!(open.pop(), Some(name.trim()), "a closing tag out of order");
        } else if !tag.ends_with('/') {
            open.push(tag.split_whitespace().next().unwrap());
        }
        rest = &rest[end + 1..];
    }
    assert!(open.is_empty(), "tags left open: {open:?}");
}

/// The texts of every `<text>` element.
fn texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|t| t.split_once('>').and_then(|(_, r)| r.split_once("</text>")).map(|(s, _)| s.to_string()))
        .map(|s| s.replace("&gt;", ">").replace("&lt;", "<").replace("&amp;", "&"))
        .collect()
}

fn has_text(svg: &str, wanted: &str) -> bool {
    texts(svg).iter().any(|t| t.contains(wanted))
}

/// The text right after the legend label `label`: its note, when it has one.
fn note_of(svg: &str, label: &str) -> Option<String> {
    let all: Vec<String> = texts(svg).iter().map(|t| t.trim().to_string()).collect();
    let k = all.iter().position(|t| t == label).unwrap_or_else(|| panic!("no legend entry `{label}` in {all:?}"));
    all.get(k + 1).cloned()
}

/// The value of attribute `name` in each element `<tag ...>` of `svg`.
fn attributes<'a>(svg: &'a str, tag: &str, name: &str) -> Vec<&'a str> {
    let needle = format!(" {name}=\"");
    svg.split(&format!("<{tag} "))
        .skip(1)
        .filter_map(|el| {
            let el = &el[..el.find('>').unwrap_or(el.len())];
            let start = el.find(&needle)? + needle.len();
            Some(&el[start..start + el[start..].find('"')?])
        })
        .collect()
}

/// The colours of the figures' regions and sets (`hycbf::plot`), as the SVG writes them.
const GUARD_TINT: &str = "#DDE7F3";
const VIOLATED_FILL: &str = "#FAD2D2";
const GUARD_EDGE: &str = "#464646";
const HATCHED: &str = "#CC79A7";
const UNFILTERED: &str = "#969696";

/// Every filled polygon is opaque and in a colour the legend shows (here: a guard's region, the
/// violated constraint): nothing blends into a colour the legend does not have.
fn assert_fills_are_the_legends(svg: &str) {
    for fill in attributes(svg, "polygon", "fill") {
        assert!([GUARD_TINT, VIOLATED_FILL].contains(&fill), "a polygon filled {fill}, which no legend entry shows");
    }
    for opacity in attributes(svg, "polygon", "opacity").into_iter().chain(attributes(svg, "polyline", "opacity")) {
        assert_eq!(opacity, "1", "a translucent element");
    }
}

/// `NAME = NODE (the node nearest VALUE)` for a value on an axis from `lo` in steps of `step`, as
/// the figures write it (without the note when the value is a node).
fn snapped(name: &str, value: f64, lo: f64, step: f64) -> String {
    let node = lo + ((value - lo) / step).round() * step;
    let n = hycbf::plot::number;
    if (node - value).abs() < 1e-9 {
        format!("{name} = {}", n(node))
    } else {
        format!("{name} = {} (the node nearest {})", n(node), n(value))
    }
}

fn error_of(body: &str) -> (String, Option<String>) {
    let v: Value = serde_json::from_str(body).unwrap_or_else(|_| panic!("not JSON: {body}"));
    (v["error"]["code"].as_str().unwrap_or("").to_string(), v["error"]["path"].as_str().map(String::from))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plot_svg_draws_the_grids_asked_for_at_snapped_values() {
    let mut srv = Server::start(&TestSynth::default(), |_| {}).await;
    let (id, _) = srv.synthesised(&small_acc("plots-acc")).await;

    // Defaults: every mode's safe set, p against v, d at the middle of its range.
    let (s, ct, svg) = srv.get_text(&format!("/v1/automata/{id}/plot.svg")).await;
    assert_eq!(s, 200, "{svg}");
    assert_eq!(ct, "image/svg+xml");
    assert_well_formed(&svg);
    assert!(svg.contains("width=\"800\"") && svg.contains("height=\"600\""), "the default size is 800 x 600");
    for label in ["dry.safe", "ice.safe", "p [m]", "v [m/s]", "d = 50 (middle of its range)"] {
        assert!(has_text(&svg, label), "`{label}` missing from {:?}", texts(&svg));
    }
    assert!(!has_text(&svg, "dry.local"), "only the default grids are drawn");
    assert!(svg.contains("<polygon"), "the superlevel sets are shaded");
    assert!(svg.contains("<polyline"), "the zero levels are drawn");

    // Explicit grids, including a transition's, another plane, a value between two nodes.
    let q = "grids=dry.initial,dry.local,dry.safe,dry-ice.unsafe_switching&x=v&y=d&at=p=97&width=1000&height=700";
    let (s, _, svg) = srv.get_text(&format!("/v1/automata/{id}/plot.svg?{q}")).await;
    assert_eq!(s, 200, "{svg}");
    assert_well_formed(&svg);
    assert!(svg.contains("width=\"1000\"") && svg.contains("height=\"700\""));
    for label in ["dry.initial", "dry.local", "dry.safe", "dry-ice.unsafe_switching", "v [m/s]", "d [m]"] {
        assert!(has_text(&svg, label), "`{label}` missing from {:?}", texts(&svg));
    }
    // p runs over [-20, 120] in 15 steps of 9.3333: the nodes around 97 are 92 and 101.3333.
    assert!(has_text(&svg, "p = 101.3333 (the node nearest 97)"), "{:?}", texts(&svg));
    assert!(!has_text(&svg, "ice.safe"));

    // A value on a node is reported as it is; states may be named by index.
    let (s, _, svg) = srv.get_text(&format!("/v1/automata/{id}/plot.svg?x=0&y=2&at=v=25")).await;
    assert_eq!(s, 200, "{svg}");
    assert!(has_text(&svg, "v = 25") && !has_text(&svg, "nearest"), "{:?}", texts(&svg));
    assert!(has_text(&svg, "d [m]"));
    // d = 52 lies between the nodes 50 and 55.
    let (_, _, svg) = srv.get_text(&format!("/v1/automata/{id}/plot.svg?at=d=52")).await;
    assert!(has_text(&svg, "d = 50 (the node nearest 52)"), "{:?}", texts(&svg));
    let (_, _, svg) = srv.get_text(&format!("/v1/automata/{id}/plot.svg?at=d%3D53.5")).await;
    assert!(has_text(&svg, "d = 55 (the node nearest 53.5)"), "{:?}", texts(&svg));

    // Every bad parameter is a 422 naming it.
    let cases = [
        ("grids=dry.nope", "grids"),
        ("grids=snow.safe", "grids"),
        ("grids=ice-dry.refined", "grids"),
        ("grids=dry-ice.safe", "grids"),
        ("grids=drysafe", "grids"),
        ("grids=", "grids"),
        ("grids=dry.safe&grids=ice.safe", "grids"),
        ("x=w", "x"),
        ("x=7", "x"),
        ("x=p&y=p", "y"),
        ("x=d&y=d", "y"),
        ("at=d=abc", "at"),
        ("at=d=inf", "at"),
        ("at=d=500", "at"),
        ("at=d", "at"),
        ("at=p=50", "at"),
        ("at=q=5", "at"),
        ("width=10", "width"),
        ("width=abc", "width"),
        ("width=-800", "width"),
        ("height=99999", "height"),
        ("colour=red", "colour"),
    ];
    for (query, path) in cases {
        let (s, ct, body) = srv.get_text(&format!("/v1/automata/{id}/plot.svg?{query}")).await;
        assert_eq!(s, 422, "{query}: {body}");
        assert_eq!(ct, "application/json");
        let (code, p) = error_of(&body);
        assert_eq!(code, "invalid_query", "{query}: {body}");
        assert_eq!(p.as_deref(), Some(path), "{query}: {body}");
    }
    let (_, _, body) = srv.get_text(&format!("/v1/automata/{id}/plot.svg?grids=dry.nope")).await;
    assert!(body.contains("initial, local, safe"), "the message lists what exists: {body}");
    let (s, _, _) = srv.get_text("/v1/automata/nothing/plot.svg").await;
    assert_eq!(s, 404);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plots_and_figures_are_not_ready_before_the_synthesis_succeeds() {
    let synth = TestSynth::default();
    let mut srv = Server::start(&synth, |_| {}).await;
    let (id, job) = srv.submit(&small_acc("gate-plots")).await;
    let (s, _, body) = srv.get_text(&format!("/v1/automata/{id}/plot.svg")).await;
    assert_eq!((s, error_of(&body).0.as_str()), (409, "not_ready"), "{body}");
    let (s, _, body) = srv.post_text(&format!("/v1/automata/{id}/simulate?format=svg"), &crossing()).await;
    assert_eq!((s, error_of(&body).0.as_str()), (409, "not_ready"), "{body}");
    synth.gate.store(true, Ordering::SeqCst);
    let done = srv.wait_job(&job, &["succeeded", "failed", "cancelled"]).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    let (s, _, _) = srv.get_text(&format!("/v1/automata/{id}/plot.svg")).await;
    assert_eq!(s, 200);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulate_as_svg_draws_the_run_over_the_safe_sets_and_json_is_unchanged() {
    let mut srv = Server::start(&TestSynth::default(), |_| {}).await;
    let (id, _) = srv.synthesised(&small_acc("plots-sim")).await;
    let path = format!("/v1/automata/{id}/simulate");

    let (s, ct, json_default) = srv.post_text(&path, &crossing()).await;
    assert_eq!((s, ct.as_str()), (200, "application/json"), "{json_default}");
    let (s, _, json_explicit) = srv.post_text(&format!("{path}?format=json"), &crossing()).await;
    assert_eq!(s, 200);
    assert_eq!(json_default, json_explicit, "format=json is the default answer");
    let out: Value = serde_json::from_str(&json_default).unwrap();
    let tr = &out["trajectory"];
    let n = tr["t"].as_array().unwrap().len();
    assert_eq!(tr["u_nom"].as_array().unwrap().len(), n, "the nominal control is recorded");
    let active = tr["active_cbf"].as_array().unwrap();
    assert_eq!(active.len(), n);
    assert_eq!(active[0], "refined:dry-ice");
    assert_eq!(active[n - 1], "local:ice", "after the switch the ice mode's CBF is active");
    assert_eq!(out["switches"].as_array().unwrap().len(), 1, "{}", out["switches"]);
    let t_switch = out["switches"][0]["t"].as_f64().unwrap();

    let (s, ct, svg) = srv.post_text(&format!("{path}?format=svg"), &crossing()).await;
    assert_eq!(s, 200, "{svg}");
    assert_eq!(ct, "image/svg+xml");
    assert_well_formed(&svg);
    assert!(svg.contains("width=\"1000\"") && svg.contains("height=\"1200\""));
    let switch = format!("switch dry → ice at t = {} s", hycbf::plot::number(t_switch));
    let d_switch = out["switches"][0]["state"][2].as_f64().unwrap();
    let cut = format!("sets sliced at the switch dry → ice: {}", snapped("d", d_switch, 0.0, 5.0));
    for label in [
        "dry.safe",
        "ice.safe",
        "trajectory (switch_aware)",
        "start",
        switch.as_str(),
        "states",
        "control: filtered (solid) and nominal (dashed)",
        "active CBF",
        "u [N] filtered",
        "u [N] nominal",
        "refined:dry-ice",
        "local:ice",
        "p [m]",
        "v [m/s]",
        "dry-ice.unsafe_switching",
        "unfiltered nominal run",
        "unfiltered run (not enforced)",
        "ice: guard dry → ice holds",
        "constraint violated",
        "unfiltered: constraint VIOLATED",
        cut.as_str(),
    ] {
        assert!(has_text(&svg, label), "`{label}` missing from {:?}", texts(&svg));
    }
    // The unfiltered run in grey, the guard dashed, the violated region and the guard's filled.
    assert!(attributes(&svg, "polyline", "stroke").contains(&UNFILTERED), "the unfiltered run is drawn");
    assert!(attributes(&svg, "polyline", "stroke").contains(&GUARD_EDGE), "the guard is drawn");
    assert!(attributes(&svg, "polygon", "fill").contains(&VIOLATED_FILL), "the violated region is drawn");
    assert_fills_are_the_legends(&svg);

    // Asked for, the cut is where `at` says, snapped; a run that never switches is cut at its start.
    let (s, _, svg) = srv.post_text(&format!("{path}?format=svg&at=d=83"), &crossing()).await;
    assert_eq!(s, 200, "{svg}");
    assert!(has_text(&svg, "sets sliced at d = 85 (the node nearest 83)"), "{:?}", texts(&svg));
    let mut short = crossing();
    short["state"] = json!([0.0, 22.0, 83.0]);
    short["t_end"] = json!(1.0);
    let (s, _, svg) = srv.post_text(&format!("{path}?format=svg"), &short).await;
    assert_eq!(s, 200, "{svg}");
    assert!(has_text(&svg, "sets sliced at the start: d = 85 (the node nearest 83)"), "{:?}", texts(&svg));
    // Another plane cuts v where the run switches.
    let v_switch = out["switches"][0]["state"][1].as_f64().unwrap();
    let (s, _, svg) = srv.post_text(&format!("{path}?format=svg&x=p&y=d&width=800&height=900"), &crossing()).await;
    assert_eq!(s, 200, "{svg}");
    assert!(svg.contains("width=\"800\"") && svg.contains("height=\"900\""));
    assert!(has_text(&svg, "p–d plane") && has_text(&svg, "d [m]"), "{:?}", texts(&svg));
    let cut = format!("sets sliced at the switch dry → ice: {}", snapped("v", v_switch, 10.0, 1.5));
    assert!(has_text(&svg, &cut), "`{cut}` missing from {:?}", texts(&svg));

    // Bad query parameters: 422 naming them; a bad body keeps its JSON path.
    for (query, param) in [
        ("format=xml", "format"),
        ("format=svg&x=w", "x"),
        ("format=svg&x=p&y=p", "y"),
        ("format=svg&width=100", "width"),
        ("format=svg&height=5000", "height"),
        ("x=p", "x"),
        ("at=d=50", "at"),
        ("format=svg&at=d=abc", "at"),
        ("format=svg&at=d=500", "at"),
        ("format=svg&at=p=5", "at"),
        ("format=svg&grids=dry.safe", "grids"),
    ] {
        let (s, _, body) = srv.post_text(&format!("{path}?{query}"), &crossing()).await;
        assert_eq!(s, 422, "{query}: {body}");
        assert_eq!(error_of(&body), ("invalid_query".to_string(), Some(param.to_string())), "{query}: {body}");
    }
    let mut bad = crossing();
    bad["mode"] = json!("snow");
    let (s, _, body) = srv.post_text(&format!("{path}?format=svg"), &bad).await;
    assert_eq!((s, error_of(&body)), (422, ("unknown_mode".to_string(), Some("/mode".to_string()))), "{body}");
    srv.shutdown().await;
}

#[test]
fn the_command_line_writes_the_same_figures() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("cli.db");
    let spec = write_json(dir.path(), "spec.json", &small_acc("plots-cli"));
    let out = hycbf(&db, &["synth", spec.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let id = serde_json::from_slice::<Value>(&out.stdout).unwrap()["id"].as_str().unwrap().to_string();

    // To standard output.
    let out = hycbf(&db, &["plot", &id]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let svg = text(&out.stdout);
    assert_well_formed(&svg);
    assert!(has_text(&svg, "dry.safe") && has_text(&svg, "ice.safe") && has_text(&svg, "d = 50 (middle of its range)"));

    // To a file, with every flag.
    let file = dir.path().join("sets.svg");
    let out = hycbf(
        &db,
        &[
            "plot",
            &id,
            "--grids",
            "dry.local,dry-ice.refined",
            "--x",
            "v",
            "--y",
            "d",
            "--at",
            "p=97",
            "--width",
            "640",
            "--height",
            "480",
            "-o",
            file.to_str().unwrap(),
        ],
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(out.stdout.is_empty());
    let svg = std::fs::read_to_string(&file).unwrap();
    assert_well_formed(&svg);
    assert!(svg.contains("width=\"640\""));
    for label in ["dry.local", "dry-ice.refined", "p = 101.3333 (the node nearest 97)", "v [m/s]", "d [m]"] {
        assert!(has_text(&svg, label), "`{label}` missing from {:?}", texts(&svg));
    }

    // The API's errors, at the flag, exit 2.
    for (args, message, flag) in [
        (vec!["--grids", "dry.nope"], "a mode has no grid `nope`", "--grids"),
        (vec!["--at", "d=500"], "d = 500 lies outside the grid; its range is [0, 100]", "--at"),
        (vec!["--x", "w"], "names no state", "--x"),
        (vec!["--height", "1"], "from 200 to 4000", "--height"),
    ] {
        let mut all = vec!["plot", id.as_str()];
        all.extend(args);
        let out = hycbf(&db, &all);
        assert_eq!(out.status.code(), Some(2), "{all:?}");
        let err = text(&out.stderr);
        assert!(err.contains(message) && err.contains(&format!("  at {flag}")), "{all:?}: {err}");
    }
    let out = hycbf(&db, &["plot", "nothing"]);
    assert_eq!(out.status.code(), Some(1));

    // The simulation figure.
    let req = write_json(dir.path(), "run.json", &crossing());
    let fig = dir.path().join("run.svg");
    let out = hycbf(&db, &["simulate", &id, req.to_str().unwrap(), "--format", "svg", "-o", fig.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let svg = std::fs::read_to_string(&fig).unwrap();
    assert_well_formed(&svg);
    assert!(has_text(&svg, "switch dry → ice") && has_text(&svg, "active CBF"), "{:?}", texts(&svg));
    assert!(
        has_text(&svg, "unfiltered nominal run") && has_text(&svg, "sets sliced at the switch"),
        "{:?}",
        texts(&svg)
    );
    let out = hycbf(
        &db,
        &["simulate", &id, req.to_str().unwrap(), "--format", "svg", "--at", "d=83", "-o", fig.to_str().unwrap()],
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let svg = std::fs::read_to_string(&fig).unwrap();
    assert!(has_text(&svg, "sets sliced at d = 85 (the node nearest 83)"), "{:?}", texts(&svg));
    let out = hycbf(&db, &["simulate", &id, req.to_str().unwrap(), "--format", "svg", "--at", "d=500"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("at --at"), "{}", text(&out.stderr));
    let out = hycbf(&db, &["simulate", &id, req.to_str().unwrap(), "--format", "png"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("at --format"), "{}", text(&out.stderr));
    let out = hycbf(&db, &["simulate", &id, req.to_str().unwrap()]);
    assert!(out.status.success());
    let json: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["switches"][0]["from"], "dry", "without --format the answer is the JSON");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plot_svg_cuts_at_the_guard_and_draws_the_regions_and_the_empty_sets() {
    let mut srv = Server::start(&TestSynth::default(), |_| {}).await;
    let (id, _) = srv.synthesised(&small_acc("plots-guard")).await;
    let grids = "grids=dry.local,dry.safe,ice.local,dry-ice.unsafe_switching";

    // In the v-d plane p is free: the cut is the first node layer inside the guard p >= 100
    // (the nodes of p are -20 + 9.3333 k: 92, then 101.3333), where the unsafe switching set lives.
    let (s, _, svg) = srv.get_text(&format!("/v1/automata/{id}/plot.svg?{grids}&x=v&y=d")).await;
    assert_eq!(s, 200, "{svg}");
    assert_well_formed(&svg);
    assert!(has_text(&svg, "v–d plane at p = 101.3333 (at the guard dry → ice)"), "{:?}", texts(&svg));
    assert_ne!(note_of(&svg, "dry-ice.unsafe_switching").as_deref(), Some("empty in this slice"));
    // The whole slice lies in the guard; the constraint d - Th*v < 0 is written out.
    assert_eq!(note_of(&svg, "ice: guard dry → ice holds").as_deref(), Some("p - 100 ≥ 0"));
    assert!(has_text(&svg, "all of this slice"), "{:?}", texts(&svg));
    assert_eq!(note_of(&svg, "constraint violated").as_deref(), Some("d - Th*v < 0"));
    let fills = attributes(&svg, "polygon", "fill");
    assert!(fills.contains(&GUARD_TINT) && fills.contains(&VIOLATED_FILL), "{fills:?}");
    assert!(attributes(&svg, "polyline", "stroke").contains(&HATCHED), "the unsafe switching set is hatched");
    assert_fills_are_the_legends(&svg);
    // The legend says what the lines and ticks are; nothing in it speaks of shading.
    assert!(has_text(&svg, "sets (value ≥ 0)") && has_text(&svg, "ticks or hatching: inside"));
    assert!(!has_text(&svg, "shaded"), "{:?}", texts(&svg));

    // Before the guard the unsafe switching set, and the guard's region, are empty: the legend
    // says so instead of listing them silently.
    let (s, _, svg) = srv.get_text(&format!("/v1/automata/{id}/plot.svg?{grids}&x=v&y=d&at=p=60")).await;
    assert_eq!(s, 200, "{svg}");
    assert!(has_text(&svg, "p = 64 (the node nearest 60)"), "{:?}", texts(&svg));
    assert_eq!(note_of(&svg, "dry-ice.unsafe_switching").as_deref(), Some("empty in this slice"));
    assert_eq!(texts(&svg).iter().filter(|t| t.trim() == "empty in this slice").count(), 2, "the set and the region");
    assert!(!attributes(&svg, "polygon", "fill").contains(&GUARD_TINT), "no guard region before the guard");
    assert_fills_are_the_legends(&svg);

    // In the default p-v plane the guard is a line: drawn dashed, with the region beyond it.
    let (s, _, svg) = srv.get_text(&format!("/v1/automata/{id}/plot.svg")).await;
    assert_eq!(s, 200, "{svg}");
    assert!(attributes(&svg, "polyline", "stroke").contains(&GUARD_EDGE), "the guard p = 100 is drawn");
    assert_eq!(note_of(&svg, "ice: guard dry → ice holds").as_deref(), Some("p - 100 ≥ 0"), "partly in the slice");
    assert_fills_are_the_legends(&svg);

    // Without a transition's grid, or with the guard along the plane, d stays in the middle.
    let (_, _, svg) = srv.get_text(&format!("/v1/automata/{id}/plot.svg?grids=ice.safe&x=p&y=v")).await;
    assert!(has_text(&svg, "d = 50 (middle of its range)"), "{:?}", texts(&svg));
    // In the p-d plane v is free and the guard does not depend on it: the cut is where the unsafe
    // switching set has the most nodes.
    let (_, _, svg) = srv.get_text(&format!("/v1/automata/{id}/plot.svg?grids=dry-ice.unsafe_switching&x=p&y=d")).await;
    assert!(has_text(&svg, "(where dry-ice.unsafe_switching is largest)"), "{:?}", texts(&svg));
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_unfiltered_controller_applies_the_nominal_control_within_the_bounds() {
    let mut srv = Server::start(&TestSynth::default(), |_| {}).await;
    let (id, _) = srv.synthesised(&small_acc("plots-none")).await;
    let path = format!("/v1/automata/{id}/simulate");
    let mut run = crossing();
    run["controller"] = json!("none");
    let (s, _, body) = srv.post_text(&path, &run).await;
    assert_eq!(s, 200, "{body}");
    let out: Value = serde_json::from_str(&body).unwrap();
    assert_eq!(out["controller"], "none");
    let tr = &out["trajectory"];
    // The bounds of u: +-cd*m*g on dry road, +-ci*m*g on ice.
    let bound = |mode: &str| if mode == "dry" { 0.3 * 1650.0 * 9.81 } else { 0.1 * 1650.0 * 9.81 };
    let n = tr["t"].as_array().unwrap().len();
    assert!(n > 10);
    let mut clipped = 0;
    for k in 0..n {
        let (u, u_nom) = (tr["u"][k][0].as_f64().unwrap(), tr["u_nom"][k][0].as_f64().unwrap());
        let b = bound(tr["mode"][k].as_str().unwrap());
        assert!((u - u_nom.clamp(-b, b)).abs() < 1e-9, "sample {k}: u = {u}, u_nom = {u_nom}, bound {b}");
        clipped += (u_nom.abs() > b) as usize;
    }
    assert!(clipped > 0, "the nominal control exceeds the bounds somewhere, and is clipped there");
    // The CBFs are evaluated, not enforced: the run leaves the certified set and violates the
    // constraint, and no QP is counted as infeasible.
    assert_eq!(tr["active_cbf"][0], "refined:dry-ice");
    assert!(out["metrics"]["min_cbf"].as_f64().unwrap() < 0.0, "{}", out["metrics"]);
    assert_eq!(out["metrics"]["violated"], true, "{}", out["metrics"]);
    assert_eq!(out["metrics"]["infeasible_steps"], 0);
    // Its figure is the run itself: no second, grey baseline.
    let (s, _, svg) = srv.post_text(&format!("{path}?format=svg"), &run).await;
    assert_eq!(s, 200, "{svg}");
    assert_well_formed(&svg);
    assert!(has_text(&svg, "trajectory (none)") && !has_text(&svg, "unfiltered nominal run"), "{:?}", texts(&svg));
    let mut bad = crossing();
    bad["controller"] = json!("nothing");
    let (s, _, body) = srv.post_text(&path, &bad).await;
    assert_eq!(s, 422, "{body}");
    assert_eq!(error_of(&body).1.as_deref(), Some("/controller"), "{body}");
    srv.shutdown().await;
}

/// The OpenAPI document lists exactly the figure parameters the routes accept, and every
/// controller a simulation takes.
#[test]
fn the_openapi_document_lists_the_figure_parameters_and_the_controllers() {
    let file = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/api/openapi.json")).unwrap();
    let doc: Value = serde_json::from_str(&file).unwrap();
    let params = |path: &str, method: &str| -> Vec<String> {
        let mut names: Vec<String> = doc["paths"][path][method]["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| p["in"] == "query")
            .map(|p| p["name"].as_str().unwrap().to_string())
            .collect();
        names.sort();
        names
    };
    let sorted = |names: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        v.sort();
        v
    };
    assert_eq!(params("/v1/automata/{id}/plot.svg", "get"), sorted(hycbf::figures::PLOT_PARAMS));
    assert_eq!(params("/v1/automata/{id}/simulate", "post"), sorted(hycbf::figures::SIMULATE_PARAMS));
    let listed = doc["components"]["schemas"]["SimulateRequest"]["properties"]["controller"]["enum"].clone();
    use hycbf::wire::ControllerDoc;
    let all = [ControllerDoc::SwitchAware, ControllerDoc::SwitchUnaware, ControllerDoc::Global, ControllerDoc::None];
    assert_eq!(listed, serde_json::to_value(all).unwrap());
}

/// `hycbf demo`'s figures of one case, on the small ACC grid: each well formed, the unfiltered
/// run beside the controllers, the phase figure cut where the switch-aware run switches (p = 100,
/// the node 101.3333 of this grid), the sets figure at the guard, the violated band in the
/// constraint figure, and no fill the legend does not show.
#[test]
fn the_demo_draws_every_run_beside_the_unfiltered_one_cut_at_the_switch() {
    use hycbf::demo::{acc_scenario, figures, run_case};
    use hycbf::wire::{self, ControllerDoc};
    use hycbf::{synthesize, Automaton, SafetyFilter};
    let spec = serde_json::to_vec(&small_acc("plots-demo")).unwrap();
    let aut = Automaton::from_json(&spec).unwrap();
    let syn = synthesize(&aut, &|_| {}, &std::sync::atomic::AtomicBool::new(false)).unwrap();
    let filter = SafetyFilter::new(aut.clone(), &syn);
    let rows = run_case("acc", &filter, acc_scenario).unwrap();
    let unfiltered = wire::simulate(&filter, &acc_scenario(ControllerDoc::None)).unwrap();
    assert!(unfiltered.metrics.violated, "the nominal controller alone crashes: {:?}", unfiltered.metrics);
    let dir = tempfile::tempdir().unwrap();
    let written = figures("acc", &aut, &syn, &rows, Some(&unfiltered), (1, 2), dir.path()).unwrap();
    let names: Vec<String> =
        written.iter().map(|f| std::path::Path::new(f).file_name().unwrap().to_string_lossy().into_owned()).collect();
    for name in ["phase", "sets", "switch-aware", "switch-unaware", "global", "constraint"] {
        assert!(names.contains(&format!("acc-{name}.svg")), "acc-{name}.svg missing from {names:?}");
    }
    let read = |name: &str| {
        let svg = std::fs::read_to_string(dir.path().join(format!("acc-{name}.svg"))).unwrap();
        assert_well_formed(&svg);
        assert_fills_are_the_legends(&svg);
        svg
    };
    let phase = read("phase");
    for label in [
        "unfiltered nominal",
        "switch-aware",
        "switch-unaware",
        "unsafe switching dry → ice",
        "ice: guard dry → ice holds",
        "constraint violated",
        "sets sliced at the switch dry → ice of the switch-aware run: p = 101.3333 (the node nearest 100)",
    ] {
        assert!(has_text(&phase, label), "`{label}` missing from {:?}", texts(&phase));
    }
    assert!(attributes(&phase, "polyline", "stroke").contains(&UNFILTERED), "the unfiltered run is drawn");
    assert!(attributes(&phase, "polyline", "stroke").contains(&HATCHED), "the unsafe switching set is hatched");
    let sets = read("sets");
    assert!(has_text(&sets, "v–d plane at p = 101.3333 (at the guard dry → ice)"), "{:?}", texts(&sets));
    let aware = read("switch-aware");
    assert!(has_text(&aware, "unfiltered nominal run") && has_text(&aware, "unfiltered: constraint VIOLATED"));
    let constraint = read("constraint");
    assert!(has_text(&constraint, "constraint violated (c < 0)") && has_text(&constraint, "unfiltered nominal"));
    assert!(attributes(&constraint, "rect", "fill").contains(&VIOLATED_FILL), "the violated band is filled");
}
