//! Hostile and mistaken requests against one running `hycbf serve` process: every one must get a
//! 4xx (never a 5xx, never a hang: the client gives each 30 s) with the error code asserted, a
//! message naming the problem and, where the mistake is inside the body, its JSON path. After all
//! of them the server is healthy, a good request still works, and its resident memory has not
//! grown by more than 64 MiB over its value after warm-up. It runs on a SQLite file
//! (`sqlite::NAME`) and on a PostgreSQL database (`postgres::NAME`).
//!
//! The memory bound: the largest body the server reads is 2 MiB (`--max-body-bytes`), and the
//! worst case of one request (a 2 MiB array parsed into a `serde_json::Value`, about 32 bytes a
//! number plus the body) stays within 64 MiB; the requests run one at a time, so a server that
//! frees what each request allocates ends well within the bound, and one that leaks a large part
//! of every body (the suite sends over 10 MiB in all) goes beyond it.

mod common;
#[path = "bad_input/suggest.rs"]
mod suggest;

use std::path::Path;
use std::time::{Duration, Instant};

use common::BIN;
use hycbf_testkit::db::TestDb;
use hycbf_testkit::fixtures::small_acc;
use hycbf_testkit::openapi::Document;
use hycbf_testkit::server::ServerProcess;
use reqwest::Method;
use serde_json::{json, Value};

/// One bad request and what it must get.
struct Case {
    what: String,
    method: Method,
    path: String,
    content_type: Option<&'static str>,
    body: Vec<u8>,
    status: u16,
    code: &'static str,
    /// A piece of the message that names the problem (lower case comparison).
    mention: String,
    /// The JSON pointer (or query parameter) the error must name.
    at: Option<&'static str>,
}

const JSON: Option<&str> = Some("application/json");

fn raw(
    what: &str,
    method: Method,
    path: &str,
    content_type: Option<&'static str>,
    body: impl Into<Vec<u8>>,
    expect: (u16, &'static str, &'static str, Option<&'static str>),
) -> Case {
    Case {
        what: what.to_string(),
        method,
        path: path.to_string(),
        content_type,
        body: body.into(),
        status: expect.0,
        code: expect.1,
        mention: expect.2.to_string(),
        at: expect.3,
    }
}

fn post_json(
    what: &str,
    path: &str,
    body: &Value,
    expect: (u16, &'static str, &'static str, Option<&'static str>),
) -> Case {
    raw(what, Method::POST, path, JSON, serde_json::to_vec(body).unwrap(), expect)
}

/// A spec edited by `edit`, POSTed to /v1/automata.
fn spec(
    what: &str,
    edit: impl Fn(&mut Value),
    expect: (u16, &'static str, &'static str, Option<&'static str>),
) -> Case {
    let mut v = small_acc(&format!("bad-{}", what.replace(' ', "-")));
    edit(&mut v);
    post_json(what, "/v1/automata", &v, expect)
}

fn spec_text(what: &str, text: String, expect: (u16, &'static str, &'static str, Option<&'static str>)) -> Case {
    raw(what, Method::POST, "/v1/automata", JSON, text, expect)
}

/// `case` with a message to mention that is known only at run time (an id).
fn mentioning(mut case: Case, mention: String) -> Case {
    case.mention = mention;
    case
}

const INVALID: u16 = 422;

fn cases(id: &str, job: &str) -> Vec<Case> {
    let filter = format!("/v1/automata/{id}/filter");
    let batch = format!("/v1/automata/{id}/filter/batch");
    let simulate = format!("/v1/automata/{id}/simulate");
    let good_q = json!({"mode": "dry", "state": [20, 22.5, 60], "u_nom": [3000]});
    let good_sim = json!({"mode": "dry", "state": [0, 30, 80], "controller": "switch_aware",
                          "nominal": ["0"], "dt": 0.05, "t_end": 1});
    let acc = serde_json::to_string(&small_acc("text")).unwrap();
    let q = |edit: &dyn Fn(&mut Value)| {
        let mut v = good_q.clone();
        edit(&mut v);
        v
    };
    let sim = |edit: &dyn Fn(&mut Value)| {
        let mut v = good_sim.clone();
        edit(&mut v);
        v
    };
    let mut all = vec![
        // --- Transport: bodies that are not JSON, not declared as JSON, or too large.
        raw("empty body", Method::POST, "/v1/automata", JSON, "", (400, "malformed_json", "eof", Some("/"))),
        raw(
            "truncated JSON",
            Method::POST,
            "/v1/automata",
            JSON,
            &acc[..acc.len() / 2],
            (400, "malformed_json", "eof", Some("/")),
        ),
        raw(
            "100k [",
            Method::POST,
            "/v1/automata",
            JSON,
            "[".repeat(100_000),
            (400, "malformed_json", "eof while parsing a list", Some("/")),
        ),
        raw(
            "100k [ closed",
            Method::POST,
            "/v1/automata",
            JSON,
            "[".repeat(100_000) + &"]".repeat(100_000),
            (INVALID, "invalid_spec", "expected a string", Some("/0")),
        ),
        raw(
            "100k [ in a field",
            Method::POST,
            "/v1/automata",
            JSON,
            format!("{{\"name\": {}{}}}", "[".repeat(100_000), "]".repeat(100_000)),
            (INVALID, "invalid_spec", "expected a string", Some("/name")),
        ),
        raw(
            "100k {\"a\":",
            Method::POST,
            "/v1/automata",
            JSON,
            "{\"a\":".repeat(100_000),
            (400, "malformed_json", "eof", Some("/")),
        ),
        raw(
            "deep filter body",
            Method::POST,
            &filter,
            JSON,
            "[".repeat(50_000) + &"]".repeat(50_000),
            (INVALID, "invalid_request", "expected a string", Some("/0")),
        ),
        raw(
            "text/plain",
            Method::POST,
            "/v1/automata",
            Some("text/plain"),
            acc.clone(),
            (415, "unsupported_media_type", "text/plain", None),
        ),
        raw(
            "no content type",
            Method::POST,
            "/v1/automata",
            None,
            acc.clone(),
            (415, "unsupported_media_type", "content-type", None),
        ),
        raw(
            "form content type",
            Method::POST,
            &filter,
            Some("application/x-www-form-urlencoded"),
            "mode=dry",
            (415, "unsupported_media_type", "json", None),
        ),
        raw(
            "body over 2 MiB",
            Method::POST,
            "/v1/automata",
            JSON,
            vec![b' '; 3 << 20],
            (413, "payload_too_large", "2097152 bytes (2.1 MB): send less", None),
        ),
        raw(
            "not UTF-8",
            Method::POST,
            "/v1/automata",
            JSON,
            vec![b'{', b'"', 0xff, 0xfe, b'"', b':', b'1', b'}'],
            (400, "malformed_json", "", Some("/")),
        ),
        raw(
            "trailing garbage",
            Method::POST,
            "/v1/automata",
            JSON,
            format!("{acc} x"),
            (400, "malformed_json", "trailing", Some("/")),
        ),
        spec_text(
            "1e400 in params",
            acc.replacen("\"params\":{", "\"params\":{\"huge\":1e400,", 1),
            (INVALID, "invalid_spec", "number out of range", Some("/params/huge")),
        ),
        spec_text(
            "NaN literal",
            acc.replacen("\"params\":{", "\"params\":{\"nan\":NaN,", 1),
            (400, "malformed_json", "", Some("/")),
        ),
        spec_text(
            "Infinity literal",
            acc.replacen("\"params\":{", "\"params\":{\"inf\":Infinity,", 1),
            (400, "malformed_json", "", Some("/")),
        ),
        raw("a JSON array", Method::POST, "/v1/automata", JSON, "[]", (INVALID, "invalid_spec", "", Some("/"))),
        raw("JSON null", Method::POST, "/v1/automata", JSON, "null", (INVALID, "invalid_spec", "", Some("/"))),
        spec_text(
            "duplicate key",
            acc.replacen("{", "{\"name\":\"twice\",", 1),
            (INVALID, "invalid_spec", "duplicate field `name`", Some("/")),
        ),
        // --- Specs of the wrong shape.
        spec(
            "name is a number",
            |v| v["name"] = json!(5),
            (INVALID, "invalid_spec", "expected a string, got the number 5", Some("/name")),
        ),
        spec(
            "states is a string",
            |v| v["states"] = json!("p"),
            (INVALID, "invalid_spec", "expected a list (a JSON array), got the string \"p\"", Some("/states")),
        ),
        spec(
            "unknown top field",
            |v| v["colour"] = json!("red"),
            (INVALID, "invalid_spec", "unknown field `colour`", Some("/colour")),
        ),
        spec(
            "unknown mode field",
            |v| v["modes"][0]["speed"] = json!(1),
            (INVALID, "invalid_spec", "unknown field `speed`", Some("/modes/0/speed")),
        ),
        spec(
            "duplicate mode",
            |v| {
                let m = v["modes"][0].clone();
                v["modes"][1]["name"] = m["name"].clone();
            },
            (INVALID, "invalid_spec", "two modes", Some("/modes/1/name")),
        ),
        spec(
            "duplicate state",
            |v| v["states"][1] = v["states"][0].clone(),
            (INVALID, "invalid_spec", "used twice", Some("/states/1")),
        ),
        spec(
            "state named like a control",
            |v| v["states"][2] = v["controls"][0].clone(),
            (INVALID, "invalid_spec", "used twice", Some("/controls/0")),
        ),
        spec(
            "unicode state name",
            |v| v["states"][0] = json!("pösition"),
            (INVALID, "invalid_spec", "not a valid name", Some("/states/0")),
        ),
        spec(
            "unicode mode name",
            |v| v["modes"][0]["name"] = json!("trocken☀"),
            (INVALID, "invalid_spec", "not a valid name", Some("/modes/0/name")),
        ),
        spec(
            "state name of 65 chars",
            |v| v["states"][0] = json!("p".repeat(65)),
            (INVALID, "invalid_spec", "at most 64", Some("/states/0")),
        ),
        spec(
            "empty state name",
            |v| v["states"][0] = json!(""),
            (INVALID, "invalid_spec", "not a valid name", Some("/states/0")),
        ),
        spec(
            "huge name string",
            |v| v["name"] = json!("n".repeat(1_500_000)),
            (INVALID, "invalid_spec", "at most 256", Some("/name")),
        ),
        spec(
            "200k states",
            |v| v["states"] = json!(vec!["s"; 200_000]),
            (INVALID, "invalid_spec", "at most 6 states", Some("/states")),
        ),
        spec(
            "no states",
            |v| v["states"] = json!([]),
            (INVALID, "invalid_spec", "at least one state", Some("/states")),
        ),
        spec("no modes", |v| v["modes"] = json!([]), (INVALID, "invalid_spec", "at least one mode", Some("/modes"))),
        spec(
            "negative alpha",
            |v| v["modes"][0]["alpha"] = json!(-1),
            (INVALID, "invalid_spec", "alpha", Some("/modes/0/alpha")),
        ),
        spec(
            "f of the wrong length",
            |v| v["modes"][0]["f"] = json!(["v"]),
            (INVALID, "invalid_spec", "needs 3 entries", Some("/modes/0/f")),
        ),
        spec(
            "g of the wrong width",
            |v| v["modes"][0]["g"] = json!([["0", "1"], ["0", "1"], ["0", "1"]]),
            (INVALID, "invalid_spec", "one per control", Some("/modes/0/g/0")),
        ),
        spec(
            "guard nested 60 deep",
            |v| {
                v["transitions"][0]["guard"] =
                    serde_json::from_str(&format!("{}\"p - 100\"{}", "{\"all\":[".repeat(60), "]}".repeat(60))).unwrap()
            },
            (INVALID, "invalid_spec", "deeper than 32", None),
        ),
        spec(
            "periodic as booleans",
            |v| v["grid"]["periodic"] = json!([true, false, false]),
            (INVALID, "invalid_spec", "expected a string", Some("/grid/periodic/0")),
        ),
        spec(
            "a 1 MB mode name",
            |v| v["modes"][0]["name"] = json!("m".repeat(1 << 20)),
            (INVALID, "invalid_spec", "not a valid name", Some("/modes/0/name")),
        ),
        spec(
            "unknown mode in transition",
            |v| v["transitions"][0]["to"] = json!("snow"),
            (INVALID, "invalid_spec", "snow", Some("/transitions/0/to")),
        ),
        // --- Expressions.
        spec(
            "expression overflows",
            |v| v["modes"][0]["cbf"] = json!("d - 1e400*v"),
            (INVALID, "invalid_spec", "too large for a 64-bit float", Some("/modes/0/cbf")),
        ),
        spec(
            "expression 2000 deep",
            |v| v["modes"][0]["cbf"] = json!(format!("{}d{}", "(".repeat(2000), ")".repeat(2000))),
            (INVALID, "invalid_spec", "deeper than 100", Some("/modes/0/cbf")),
        ),
        spec(
            "expression of nested calls",
            |v| v["modes"][0]["cbf"] = json!(format!("{}d{}", "sin(".repeat(600), ")".repeat(600))),
            (INVALID, "invalid_spec", "deeper than 100", Some("/modes/0/cbf")),
        ),
        spec(
            "expression 100k long",
            |v| v["modes"][0]["cbf"] = json!("d+".repeat(50_000) + "d"),
            (INVALID, "invalid_spec", "longer than 4096", Some("/modes/0/cbf")),
        ),
        spec(
            "unary minus chain",
            |v| v["modes"][0]["cbf"] = json!(format!("{}d", "-".repeat(4000))),
            (INVALID, "invalid_spec", "", Some("/modes/0/cbf")),
        ),
        spec(
            "power tower",
            |v| v["modes"][0]["cbf"] = json!(vec!["d"; 1500].join("^")),
            (INVALID, "invalid_spec", "", Some("/modes/0/cbf")),
        ),
        spec(
            "unknown name in f",
            |v| v["modes"][0]["f"][1] = json!("w*2"),
            (INVALID, "invalid_spec", "`w`", Some("/modes/0/f/1")),
        ),
        spec(
            "empty expression",
            |v| v["modes"][0]["cbf"] = json!("  "),
            (INVALID, "invalid_spec", "empty", Some("/modes/0/cbf")),
        ),
        // --- Grids, bounds, solver.
        spec(
            "10^12 grid points",
            |v| v["grid"]["points"] = json!([10000, 10000, 10000]),
            (INVALID, "invalid_spec", "more than this server's limit", Some("/grid/points")),
        ),
        spec(
            "zero points",
            |v| v["grid"]["points"][1] = json!(0),
            (INVALID, "invalid_spec", "at least 3 points", Some("/grid/points/1")),
        ),
        spec(
            "negative points",
            |v| v["grid"]["points"][0] = json!(-5),
            (INVALID, "invalid_spec", "", Some("/grid/points/0")),
        ),
        spec(
            "points as 1e30",
            |v| v["grid"]["points"][0] = json!(1e30),
            (INVALID, "invalid_spec", "", Some("/grid/points/0")),
        ),
        spec(
            "points too few entries",
            |v| v["grid"]["points"] = json!([16, 21]),
            (INVALID, "invalid_spec", "needs 3 entries", Some("/grid/points")),
        ),
        spec(
            "grid lo above hi",
            |v| {
                v["grid"]["lo"][0] = json!(200);
            },
            (INVALID, "invalid_spec", "lo < hi", Some("/grid/hi/0")),
        ),
        spec(
            "inverted control bounds",
            |v| {
                v["modes"][0]["u_min"] = json!([100]);
                v["modes"][0]["u_max"] = json!([-100]);
            },
            (INVALID, "invalid_spec", "above u_max", Some("/modes/0/u_min/0")),
        ),
        spec(
            "negative horizon",
            |v| v["solver"]["horizon"] = json!(-1),
            (INVALID, "invalid_spec", "horizon", Some("/solver/horizon")),
        ),
        spec("cfl of 2", |v| v["solver"]["cfl"] = json!(2), (INVALID, "invalid_spec", "cfl", Some("/solver/cfl"))),
        spec(
            "unknown accuracy",
            |v| v["solver"]["accuracy"] = json!("extreme"),
            (INVALID, "invalid_spec", "extreme", Some("/solver/accuracy")),
        ),
        // --- Filter requests.
        post_json(
            "state of the wrong length",
            &filter,
            &q(&|v| v["state"] = json!([1, 2])),
            (INVALID, "wrong_dimension", "", Some("/state")),
        ),
        post_json(
            "state outside the grid",
            &filter,
            &q(&|v| v["state"] = json!([20, 22.5, 1e6])),
            (INVALID, "outside_grid", "", Some("/state/2")),
        ),
        raw(
            "state 1e400",
            Method::POST,
            &filter,
            JSON,
            r#"{"mode":"dry","state":[1e400,22.5,60],"u_nom":[0]}"#,
            (INVALID, "non_finite", "number out of range", Some("/state/0")),
        ),
        raw(
            "state NaN",
            Method::POST,
            &filter,
            JSON,
            r#"{"mode":"dry","state":[NaN,22.5,60],"u_nom":[0]}"#,
            (400, "malformed_json", "", Some("/")),
        ),
        post_json(
            "state null entry",
            &filter,
            &q(&|v| v["state"][0] = Value::Null),
            (INVALID, "", "", Some("/state/0")),
        ),
        post_json(
            "state of strings",
            &filter,
            &q(&|v| v["state"] = json!(["NaN", "inf", "1"])),
            (INVALID, "", "", Some("/state/0")),
        ),
        post_json(
            "unknown mode",
            &filter,
            &q(&|v| v["mode"] = json!("snow")),
            (INVALID, "unknown_mode", "snow", Some("/mode")),
        ),
        post_json(
            "u_nom of the wrong length",
            &filter,
            &q(&|v| v["u_nom"] = json!([1, 2, 3])),
            (INVALID, "wrong_dimension", "", Some("/u_nom")),
        ),
        post_json(
            "a 1 MB mode name",
            &filter,
            &q(&|v| v["mode"] = json!("x".repeat(1 << 20))),
            (INVALID, "unknown_mode", "no mode", Some("/mode")),
        ),
        post_json(
            "state of 200k numbers",
            &filter,
            &q(&|v| v["state"] = json!(vec![1.0; 200_000])),
            (INVALID, "wrong_dimension", "", Some("/state")),
        ),
        post_json(
            "u_nom of 200k numbers",
            &filter,
            &q(&|v| v["u_nom"] = json!(vec![1.0; 200_000])),
            (INVALID, "wrong_dimension", "", Some("/u_nom")),
        ),
        post_json(
            "unknown filter field",
            &filter,
            &q(&|v| v["speed"] = json!(3)),
            (INVALID, "invalid_request", "unknown field `speed`", Some("/speed")),
        ),
        post_json(
            "unknown cbf choice",
            &filter,
            &q(&|v| v["cbf"] = json!("banana")),
            (INVALID, "", "banana", Some("/cbf")),
        ),
        post_json(
            "filter of an unknown automaton",
            "/v1/automata/doesnotexist/filter",
            &good_q,
            (404, "not_found", "doesnotexist", None),
        ),
        // --- Batches.
        post_json(
            "batch beyond the limit",
            &batch,
            &json!({"queries": vec![good_q.clone(); 10_001]}),
            (413, "batch_too_large", "at most 10000", Some("/queries")),
        ),
        post_json(
            "batch beyond the limit says how to split it",
            &batch,
            &json!({"queries": vec![good_q.clone(); 10_001]}),
            (413, "batch_too_large", "split it into batches of at most 10000", Some("/queries")),
        ),
        raw(
            "body over 2 MiB names the flag",
            Method::POST,
            &batch,
            JSON,
            vec![b' '; 3 << 20],
            (413, "payload_too_large", "start the server with a larger --max-body-bytes", None),
        ),
        post_json("queries not an array", &batch, &json!({"queries": {"a": 1}}), (INVALID, "", "", Some("/queries"))),
        post_json(
            "a bad query inside a batch",
            &batch,
            &json!({"queries": [good_q.clone(), good_q.clone(), q(&|v| v["state"] = json!([1]))]}),
            (INVALID, "wrong_dimension", "", Some("/queries/2/state")),
        ),
        post_json("batch without queries", &batch, &json!({}), (INVALID, "", "queries", Some("/"))),
        // --- Simulations.
        post_json(
            "dt of zero",
            &simulate,
            &sim(&|v| v["dt"] = json!(0)),
            (INVALID, "invalid_request", "", Some("/dt")),
        ),
        post_json(
            "negative dt",
            &simulate,
            &sim(&|v| v["dt"] = json!(-0.1)),
            (INVALID, "invalid_request", "", Some("/dt")),
        ),
        post_json(
            "too many steps",
            &simulate,
            &sim(&|v| {
                v["dt"] = json!(1e-9);
                v["t_end"] = json!(1e9);
            }),
            (INVALID, "invalid_request", "", Some("/t_end")),
        ),
        post_json(
            "bad nominal expression",
            &simulate,
            &sim(&|v| v["nominal"] = json!(["u +"])),
            (INVALID, "", "", Some("/nominal/0")),
        ),
        post_json(
            "nominal of the wrong length",
            &simulate,
            &sim(&|v| v["nominal"] = json!(["0", "1"])),
            (INVALID, "wrong_dimension", "", Some("/nominal")),
        ),
        post_json(
            "unknown controller",
            &simulate,
            &sim(&|v| v["controller"] = json!("reckless")),
            (INVALID, "", "reckless", Some("/controller")),
        ),
        post_json(
            "simulate outside the grid",
            &simulate,
            &sim(&|v| v["state"] = json!([-1e5, 30, 80])),
            (INVALID, "outside_grid", "", Some("/state/0")),
        ),
        // --- Paths and query strings.
        raw("unknown job", Method::GET, "/v1/jobs/jnothing", None, "", (404, "not_found", "jnothing", None)),
        raw(
            "cancel an unknown job",
            Method::DELETE,
            "/v1/jobs/jnothing",
            None,
            "",
            (404, "not_found", "jnothing", None),
        ),
        raw(
            "delete an unknown automaton",
            Method::DELETE,
            "/v1/automata/nothing",
            None,
            "",
            (404, "not_found", "nothing", None),
        ),
        raw(
            "id of 4000 characters",
            Method::GET,
            &format!("/v1/automata/{}", "a".repeat(4000)),
            None,
            "",
            (404, "not_found", "aaaa", None),
        ),
        raw(
            "percent-encoded bytes in an id",
            Method::GET,
            "/v1/automata/%FF%FE",
            None,
            "",
            (400, "invalid_path", "utf-8", None),
        ),
        raw(
            "a dashboard file name that is not UTF-8",
            Method::GET,
            "/ui/%FF%FE",
            None,
            "",
            (400, "invalid_path", "utf-8", None),
        ),
        raw(
            "traversal in an id",
            Method::GET,
            "/v1/automata/..%2F..%2Fetc%2Fpasswd",
            None,
            "",
            (404, "not_found", "", None),
        ),
        raw(
            "unknown mode grid",
            Method::GET,
            &format!("/v1/automata/{id}/modes/snow/grids/safe"),
            None,
            "",
            (404, "not_found", "snow", None),
        ),
        raw(
            "unknown grid kind",
            Method::GET,
            &format!("/v1/automata/{id}/modes/dry/grids/banana"),
            None,
            "",
            (404, "not_found", "banana", None),
        ),
        raw(
            "unknown transition",
            Method::GET,
            &format!("/v1/automata/{id}/transitions/ice/dry/grids/refined"),
            None,
            "",
            (404, "not_found", "", None),
        ),
        raw(
            "limit not a number",
            Method::GET,
            "/v1/automata?limit=abc",
            None,
            "",
            (400, "invalid_query", "limit", Some("?limit")),
        ),
        raw(
            "negative limit",
            Method::GET,
            "/v1/automata?limit=-1",
            None,
            "",
            (400, "invalid_query", "limit", Some("?limit")),
        ),
        raw(
            "limit too large",
            Method::GET,
            "/v1/automata?limit=100000",
            None,
            "",
            (400, "invalid_query", "1000", Some("?limit")),
        ),
        raw(
            "offset as a float",
            Method::GET,
            "/v1/automata?offset=1e3",
            None,
            "",
            (400, "invalid_query", "offset", Some("?offset")),
        ),
        raw(
            "bad percent encoding in a query",
            Method::GET,
            "/v1/automata?limit=%ZZ",
            None,
            "",
            (400, "invalid_query", "limit", Some("?limit")),
        ),
        raw(
            "a parameter twice",
            Method::GET,
            "/v1/automata?limit=1&limit=2",
            None,
            "",
            (400, "invalid_query", "duplicate field `limit`", None),
        ),
        raw("unknown route", Method::GET, "/v2/automata", None, "", (404, "no_route", "/v2/automata", None)),
        raw("wrong method", Method::PUT, "/v1/automata", JSON, "{}", (405, "method_not_allowed", "put", None)),
        raw(
            "GET with a body on POST-only route",
            Method::GET,
            &filter,
            JSON,
            "{}",
            (405, "method_not_allowed", "get", None),
        ),
        // --- More filter, simulate and query mistakes.
        post_json(
            "unknown next mode",
            &filter,
            &q(&|v| v["next"] = json!(["snow"])),
            (INVALID, "unknown_mode", "no transition from `dry` to `snow`", Some("/next")),
        ),
        post_json(
            "next as a string",
            &filter,
            &q(&|v| v["next"] = json!("ice")),
            (INVALID, "invalid_request", "expected a list (a JSON array), got the string \"ice\"", Some("/next")),
        ),
        post_json(
            "next without a transition",
            &filter,
            &q(&|v| v["next"] = json!(["dry"])),
            (INVALID, "unknown_mode", "no transition from `dry` to `dry`", Some("/next")),
        ),
        raw(
            "problem+json garbage",
            Method::POST,
            &filter,
            Some("application/problem+json"),
            "{mode",
            (400, "malformed_json", "key must be a string", Some("/")),
        ),
        post_json(
            "bad stop expression",
            &simulate,
            &sim(&|v| v["stop"] = json!("p >")),
            (INVALID, "", "", Some("/stop")),
        ),
        post_json(
            "nominal of 100k characters",
            &simulate,
            &sim(&|v| v["nominal"] = json!(["p+".repeat(50_000) + "p"])),
            (INVALID, "", "longer than", Some("/nominal/0")),
        ),
        post_json(
            "nominal nested 3000 deep",
            &simulate,
            &sim(&|v| v["nominal"] = json!([format!("{}p{}", "(".repeat(1500), ")".repeat(1500))])),
            (INVALID, "", "deeper than", Some("/nominal/0")),
        ),
        post_json(
            "simulate from a null state",
            &simulate,
            &sim(&|v| v["state"] = json!([0, null, 80])),
            (INVALID, "", "", Some("/state/1")),
        ),
        raw(
            "empty limit",
            Method::GET,
            "/v1/automata?limit=",
            None,
            "",
            (400, "invalid_query", "limit", Some("?limit")),
        ),
        raw(
            "offset beyond i64",
            Method::GET,
            "/v1/automata?offset=99999999999999999999",
            None,
            "",
            (400, "invalid_query", "offset", Some("?offset")),
        ),
        raw(
            "grid kind .npy.npy",
            Method::GET,
            &format!("/v1/automata/{id}/modes/dry/grids/safe.npy.npy"),
            None,
            "",
            (404, "not_found", "safe.npy", None),
        ),
        raw(
            "unknown transition grid kind",
            Method::GET,
            &format!("/v1/automata/{id}/transitions/dry/ice/grids/safe"),
            None,
            "",
            (404, "not_found", "refined", None),
        ),
    ];
    all.extend(suggest::cases(id, job));
    all
}

async fn bad_requests_get_4xx_with_a_code_a_message_and_a_path(db: TestDb) {
    let s = ServerProcess::start_on(BIN, Path::new(&db.arg()), &[], &[]).await;
    let id = s.synthesised(&small_acc("bad-input-base"), None).await;
    let (_, _, doc) = s.call(Method::GET, &format!("/v1/automata/{id}"), None, None).await;
    let job = doc["job_id"].as_str().expect("the automaton has a job").to_string();
    let openapi = Document::product();
    let good_q = json!({"mode": "dry", "state": [20, 22.5, 60], "u_nom": [3000]});
    // Warm up: every route once, so that lazily built state (the filter cache) is in the baseline.
    for _ in 0..20 {
        let (st, _, _) = s.call(Method::POST, &format!("/v1/automata/{id}/filter"), None, Some(&good_q)).await;
        assert_eq!(st, 200);
        let batch = json!({"queries": vec![good_q.clone(); 1000]});
        let (st, _, _) = s.call(Method::POST, &format!("/v1/automata/{id}/filter/batch"), None, Some(&batch)).await;
        assert_eq!(st, 200);
        let (st, _, _) = s.call(Method::GET, "/v1/automata", None, None).await;
        assert_eq!(st, 200);
    }
    let rss_before = s.rss_kib();

    let client = reqwest::Client::builder().timeout(Duration::from_secs(30)).build().unwrap();
    let cases = cases(&id, &job);
    let mut failures = Vec::new();
    let mut sent_bytes = 0usize;
    for case in &cases {
        let mut req = client.request(case.method.clone(), s.url(&case.path)).body(case.body.clone());
        sent_bytes += case.body.len();
        if let Some(ct) = case.content_type {
            req = req.header("content-type", ct);
        }
        let started = Instant::now();
        let resp = match req.send().await {
            Ok(r) => r,
            Err(e) => {
                failures.push(format!("{}: no answer ({e}) after {:?}", case.what, started.elapsed()));
                continue;
            }
        };
        let status = resp.status().as_u16();
        let ct = resp.headers().get("content-type").and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
        let body = resp.bytes().await.unwrap_or_default();
        let v: Value = serde_json::from_slice(&body).unwrap_or(Value::Null);
        let code = v["error"]["code"].as_str().unwrap_or("");
        let message = v["error"]["message"].as_str().unwrap_or("");
        let path = v["error"]["path"].as_str();
        let mut wrong = Vec::new();
        if status != case.status {
            wrong.push(format!("status {status}, expected {}", case.status));
        }
        if !(400..500).contains(&status) {
            wrong.push(format!("status {status} is not a 4xx"));
        }
        if !ct.starts_with("application/json") || code.is_empty() || message.is_empty() {
            wrong.push(format!("not the JSON error shape (content-type `{ct}`)"));
        }
        if !case.code.is_empty() && code != case.code {
            wrong.push(format!("code `{code}`, expected `{}`", case.code));
        }
        if !message.to_lowercase().contains(&case.mention.to_lowercase()) {
            wrong.push(format!("message does not mention `{}`", case.mention));
        }
        if message.len() > 2000 {
            wrong.push(format!("a message of {} bytes: it should quote the input clipped", message.len()));
        }
        if case.at.is_some() && path != case.at {
            wrong.push(format!("path {path:?}, expected {:?}", case.at));
        }
        if let Err(e) = openapi.check_status(case.method.as_str(), &case.path, status) {
            wrong.push(e);
        }
        if !wrong.is_empty() {
            let shown: String = String::from_utf8_lossy(&body).chars().take(300).collect();
            failures.push(format!("{}: {} -- {shown}", case.what, wrong.join("; ")));
        }
    }
    println!("bad_input: {} bad requests sent ({} bytes of bodies)", cases.len(), sent_bytes);
    assert!(cases.len() >= 50, "only {} cases", cases.len());
    assert!(failures.is_empty(), "{} of {} cases went wrong:\n{}", failures.len(), cases.len(), failures.join("\n"));

    // Unicode is fine where a name is free text: the automaton's own name.
    let mut unicode = small_acc("Glatteis-Überholassistent 🚗 冰");
    unicode["grid"]["points"] = json!([10, 10, 10]);
    let (st, _, v) = s.call(Method::POST, "/v1/automata", None, Some(&unicode)).await;
    assert_eq!(st, 202, "{v}");
    let (_, _, doc) = s.call(Method::GET, &format!("/v1/automata/{}", v["id"].as_str().unwrap()), None, None).await;
    assert_eq!(doc["name"], "Glatteis-Überholassistent 🚗 冰", "{doc}");

    // Still healthy, still answering.
    let (st, _, h) = s.call(Method::GET, "/healthz", None, None).await;
    assert_eq!((st, h["status"].as_str()), (200, Some("ok")), "{h}");
    let (st, _, v) = s.call(Method::POST, &format!("/v1/automata/{id}/filter"), None, Some(&good_q)).await;
    assert_eq!(st, 200, "{v}");
    assert!(v["u"][0].as_f64().is_some_and(f64::is_finite), "{v}");
    let rss_after = s.rss_kib();
    println!("bad_input: resident memory {} KiB after warm-up, {} KiB after the suite", rss_before, rss_after);
    assert!(
        rss_after < rss_before + 64 * 1024,
        "resident memory grew from {rss_before} KiB to {rss_after} KiB over the suite"
    );
    let log = s.stderr();
    assert!(!log.contains("panicked"), "the server panicked:\n{log}");
}

hycbf_testkit::store_tests!(bad_requests_get_4xx_with_a_code_a_message_and_a_path);
