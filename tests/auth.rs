//! Access control against the real binary: keys from flags, the environment and a file; 401 and
//! 403 as the contract fixes them; open routes; start-up refusals naming the file and line; the
//! warning for an open server beyond loopback; and no key in the log, even at debug level.

mod common;

use common::BIN;
use hycbf_testkit::fixtures::small_acc;
use hycbf_testkit::server::{err_code, serve_refused, ServerProcess};
use reqwest::Method;
use serde_json::json;

const RO: &str = "ro-key-0123456789abcdef";
const RW: &str = "rw-key-fedcba9876543210";

fn assert_401(status: u16, headers: &reqwest::header::HeaderMap, body: &serde_json::Value, what: &str) {
    assert_eq!(status, 401, "{what}: {body}");
    assert_eq!(err_code(body), "unauthorized", "{what}: {body}");
    assert_eq!(headers.get("www-authenticate").and_then(|v| v.to_str().ok()), Some("Bearer"), "{what}");
    assert!(body["error"]["message"].as_str().unwrap().contains("key"), "{what}: {body}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keys_from_flags_guard_every_route_and_never_reach_the_log() {
    let ro_flag = format!("ro:{RO}");
    let rw_flag = format!("rw:{RW}");
    let s = ServerProcess::start(BIN, &["--api-key", &ro_flag, "--api-key", &rw_flag, "--log", "debug"], &[]).await;

    // Open routes.
    let (st, _, h) = s.call(Method::GET, "/healthz", None, None).await;
    assert_eq!(st, 200, "{h}");
    assert_eq!(h["status"], "ok");
    for open in ["/", "/ui/app.js"] {
        let (st, _, b) = s.call(Method::GET, open, None, None).await;
        assert_ne!(st, 401, "{open} is the dashboard's shell and needs no key: {b}");
        assert_ne!(st, 403, "{open}: {b}");
    }

    // No key, a wrong key, malformed headers: 401 on every guarded route, even on unknown paths.
    for path in ["/v1/automata", "/metrics", "/openapi.json", "/v1/jobs/j0", "/no/such/route"] {
        let (st, h, b) = s.call(Method::GET, path, None, None).await;
        assert_401(st, &h, &b, &format!("GET {path} without a key"));
        let (st, h, b) = s.call(Method::GET, path, Some("not-a-key-of-this-server"), None).await;
        assert_401(st, &h, &b, &format!("GET {path} with a wrong key"));
    }
    let (st, h, b) = s.call(Method::POST, "/v1/automata", None, Some(&small_acc("nokey"))).await;
    assert_401(st, &h, &b, "POST without a key");
    let malformed = [
        format!("Basic {RO}"),
        "Bearer".into(),
        "Bearer ".into(),
        RO.to_string(),
        format!("Bearer {RO}x"),
        format!("Bearer{RO}"),
    ];
    for header in &malformed {
        let r = s.client.get(s.url("/v1/automata")).header("authorization", header).send().await.unwrap();
        let st = r.status().as_u16();
        let h = r.headers().clone();
        let b: serde_json::Value = r.json().await.unwrap();
        assert_401(st, &h, &b, &format!("Authorization: {header:?}"));
    }
    // The scheme is case-insensitive (RFC 7235).
    let r = s.client.get(s.url("/v1/automata")).header("authorization", format!("bearer {RO}")).send().await.unwrap();
    assert_eq!(r.status(), 200);

    // Read-only: GETs, filter, batch, simulate; 403 on writes.
    let (st, _, b) = s.call(Method::GET, "/v1/automata", Some(RO), None).await;
    assert_eq!(st, 200, "{b}");
    let (st, _, _) = s.call(Method::GET, "/metrics", Some(RO), None).await;
    assert_eq!(st, 200);
    let (st, _, b) = s.call(Method::POST, "/v1/automata", Some(RO), Some(&small_acc("ro-post"))).await;
    assert_eq!((st, err_code(&b)), (403, "forbidden"), "{b}");
    assert!(b["error"]["message"].as_str().unwrap().contains("read-write"), "{b}");
    let (st, _, list) = s.call(Method::GET, "/v1/automata", Some(RO), None).await;
    assert_eq!((st, list["total"].clone()), (200, json!(0)), "a refused POST stores nothing: {list}");

    // Read-write: everything.
    let id = s.synthesised(&small_acc("auth-acc"), Some(RW)).await;
    for (key, who) in [(RO, "ro"), (RW, "rw")] {
        let (st, _, b) = s.call(Method::GET, &format!("/v1/automata/{id}"), Some(key), None).await;
        assert_eq!(st, 200, "{who}: {b}");
        let q = json!({"mode": "dry", "state": [20, 22.5, 60], "u_nom": [3000]});
        let (st, _, b) = s.call(Method::POST, &format!("/v1/automata/{id}/filter"), Some(key), Some(&q)).await;
        assert_eq!(st, 200, "{who} filter: {b}");
        assert!(b["u"].is_array(), "{b}");
        let batch = json!({"queries": [q, q]});
        let (st, _, b) =
            s.call(Method::POST, &format!("/v1/automata/{id}/filter/batch"), Some(key), Some(&batch)).await;
        assert_eq!(st, 200, "{who} batch: {b}");
        let sim = json!({"mode": "dry", "state": [0, 30, 80], "controller": "switch_aware", "nominal": ["0"],
                         "dt": 0.05, "t_end": 1});
        let (st, _, b) = s.call(Method::POST, &format!("/v1/automata/{id}/simulate"), Some(key), Some(&sim)).await;
        assert_eq!(st, 200, "{who} simulate: {b}");
    }
    let (st, _, b) = s.call(Method::DELETE, &format!("/v1/automata/{id}"), Some(RO), None).await;
    assert_eq!((st, err_code(&b)), (403, "forbidden"), "{b}");
    let (st, _, b) = s.call(Method::DELETE, "/v1/jobs/jnothing", Some(RO), None).await;
    assert_eq!((st, err_code(&b)), (403, "forbidden"), "{b}");
    let (st, _, b) = s.call(Method::DELETE, "/v1/jobs/jnothing", Some(RW), None).await;
    assert_eq!((st, err_code(&b)), (404, "not_found"), "rw passes the gate: {b}");
    let (st, _, _) = s.call(Method::DELETE, &format!("/v1/automata/{id}"), Some(RW), None).await;
    assert_eq!(st, 204);

    // The log saw every request at debug level, and never a key.
    assert!(s.wait_log("automaton deleted", std::time::Duration::from_secs(10)).await);
    let log = s.stderr();
    assert!(log.contains("DEBUG"), "the server logged at debug level: {log}");
    assert!(log.contains("access control on"), "{log}");
    assert!(!log.contains(RO) && !log.contains(RW), "a key reached the log:\n{log}");
    assert!(!log.contains("0123456789abcdef") && !log.contains("fedcba9876543210"), "part of a key reached the log");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keys_from_the_environment() {
    let keys = format!("ro:{RO},rw:{RW}");
    let s = ServerProcess::start(BIN, &[], &[("HYCBF_API_KEYS", &keys)]).await;
    let (st, h, b) = s.call(Method::GET, "/v1/automata", None, None).await;
    assert_401(st, &h, &b, "no key");
    let (st, _, _) = s.call(Method::GET, "/v1/automata", Some(RO), None).await;
    assert_eq!(st, 200);
    let bad_spec = json!({"name": "x"});
    let (st, _, b) = s.call(Method::POST, "/v1/automata", Some(RO), Some(&bad_spec)).await;
    assert_eq!(st, 403, "{b}");
    let (st, _, b) = s.call(Method::POST, "/v1/automata", Some(RW), Some(&bad_spec)).await;
    assert_eq!((st, err_code(&b)), (422, "invalid_spec"), "rw passes the gate to validation: {b}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keys_from_a_file_by_flag_and_by_environment() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("keys");
    std::fs::write(&file, format!("# hycbf keys\n\nro:{RO}\n   rw:{RW}   \n")).unwrap();
    let path = file.to_str().unwrap();
    for (args, envs) in [(vec!["--api-keys-file", path], vec![]), (vec![], vec![("HYCBF_API_KEYS_FILE", path)])] {
        let s = ServerProcess::start(BIN, &args, &envs).await;
        let (st, h, b) = s.call(Method::GET, "/v1/automata", Some("rw-key-fedcba987654321"), None).await;
        assert_401(st, &h, &b, "a key one character short");
        let (st, _, _) = s.call(Method::GET, "/v1/automata", Some(RO), None).await;
        assert_eq!(st, 200, "{args:?} {envs:?}");
        let (st, _, _) = s.call(Method::DELETE, "/v1/automata/nothing", Some(RO), None).await;
        assert_eq!(st, 403);
        let (st, _, b) = s.call(Method::DELETE, "/v1/automata/nothing", Some(RW), None).await;
        assert_eq!((st, err_code(&b)), (404, "not_found"), "{b}");
    }
}

#[test]
fn bad_keys_stop_the_server_at_start_up_naming_the_place() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("keys.txt");
    let secret = "admin-secret-that-is-long";
    std::fs::write(&file, format!("# keys\nro:{RO}\n{secret}\n")).unwrap();
    let path = file.to_str().unwrap();
    let (status, err) = serve_refused(BIN, &["--api-keys-file", path], &[]);
    assert!(!status.success());
    assert!(err.contains(&format!("{path} line 3")), "{err}");
    assert!(err.contains("expected `ro:KEY` or `rw:KEY`"), "{err}");
    assert!(!err.contains(secret), "the line's text is not echoed: {err}");

    std::fs::write(&file, "rw:short\n").unwrap();
    let (status, err) = serve_refused(BIN, &[], &[("HYCBF_API_KEYS_FILE", path)]);
    assert!(!status.success());
    assert!(err.contains("line 1") && err.contains("at least 16"), "{err}");

    std::fs::write(&file, "# nothing but a comment\n\n").unwrap();
    let (status, err) = serve_refused(BIN, &["--api-keys-file", path], &[]);
    assert!(!status.success());
    assert!(err.contains("holds no keys"), "{err}");

    let missing = dir.path().join("missing");
    let (status, err) = serve_refused(BIN, &["--api-keys-file", missing.to_str().unwrap()], &[]);
    assert!(!status.success());
    assert!(err.contains("cannot read the API key file"), "{err}");

    for (entry, mention) in [("rw:", "empty"), ("ro:too-short", "at least 16"), ("admin:0123456789abcdef0", "expected")]
    {
        let (status, err) = serve_refused(BIN, &["--api-key", entry], &[]);
        assert!(!status.success(), "{entry}");
        assert!(err.contains(mention) && err.contains("entry 1"), "{entry}: {err}");
        let (status, err) = serve_refused(BIN, &[], &[("HYCBF_API_KEYS", &format!("ro:{RO},{entry}"))]);
        assert!(!status.success(), "{entry}");
        assert!(err.contains(mention) && err.contains("entry 2"), "{entry} from the environment: {err}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_open_server_beyond_loopback_is_warned_about() {
    let warning = "without API keys";
    let open = ServerProcess::start(BIN, &["--addr", "0.0.0.0:0"], &[]).await;
    let log = open.stderr();
    assert!(log.contains(warning) && log.contains("WARN"), "{log}");
    drop(open);

    let guarded = ServerProcess::start(BIN, &["--addr", "0.0.0.0:0", "--api-key", &format!("rw:{RW}")], &[]).await;
    assert!(!guarded.stderr().contains(warning), "{}", guarded.stderr());
    drop(guarded);

    let local = ServerProcess::start(BIN, &[], &[]).await;
    let log = local.stderr();
    assert!(log.contains("hycbf serving") && !log.contains(warning), "{log}");
}
