//! The HTTP service against a real server (the in-process server of hycbf-testkit): bound to a random loopback
//! port, on a temporary SQLite file and again on a fresh PostgreSQL database (`sqlite::NAME`,
//! `postgres::NAME`), driven with reqwest. Small specs keep the syntheses fast in the
//! test profile; jobs whose timing matters (gated, slow, panicking) use the injected synthesizer,
//! chosen by spec name.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use hycbf::service;
use hycbf::ValueGrid;
use serde_json::{json, Value};
use sha2::{Digest, Sha256};

use hycbf_testkit::db::{execute, scalar, TestDb};
use hycbf_testkit::fixtures::small_acc;
use hycbf_testkit::server::{err_code, Server, TestSynth};

/// An edit that breaks a spec.
type Edit = Box<dyn Fn(&mut Value)>;

async fn post_poll_download_filter_and_simulate(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let spec = small_acc("acc-small");
    let (s, sub) = srv.post("/v1/automata", &spec).await;
    assert_eq!(s, 202, "{sub}");
    assert_eq!(sub["status"], "queued");
    assert_eq!(sub["existing"], false);
    let id = sub["id"].as_str().unwrap().to_string();
    let job_id = sub["job_id"].as_str().unwrap().to_string();
    let job = srv.wait_job(&job_id, &["succeeded", "failed"]).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["progress"]["fraction"], 1.0);
    assert_eq!(job["attempts"], 1);
    assert_eq!(job["automaton_id"], id);
    assert!(job["finished_at"].as_str().unwrap().ends_with('Z'));

    let (s, aut) = srv.get(&format!("/v1/automata/{id}")).await;
    assert_eq!(s, 200);
    assert_eq!(aut["status"], "succeeded");
    assert_eq!(aut["spec"]["name"], "acc-small");
    assert_eq!(aut["report"]["shape"], json!([16, 21, 21]));
    assert_eq!(aut["report"]["transitions"][0]["from"], "dry");
    assert!(aut["report"]["theorem2"]["holds"].is_boolean());

    // The grid listing and one download.
    let (s, list) = srv.get(&format!("/v1/automata/{id}/grids")).await;
    assert_eq!(s, 200);
    let grids = list["grids"].as_array().unwrap();
    assert_eq!(grids.len(), 2 * 3 + 4, "{list}");
    let refined = grids.iter().find(|g| g["kind"] == "refined").unwrap();
    assert_eq!(refined["mode"], "dry");
    assert_eq!(refined["to"], "ice");
    assert_eq!(refined["shape"], json!([16, 21, 21]));
    assert_eq!(refined["lo"], json!([-20.0, 10.0, 0.0]));
    assert_eq!(refined["url"], format!("/v1/automata/{id}/transitions/dry/ice/grids/refined"));
    let r = srv.client.get(srv.url(refined["url"].as_str().unwrap())).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/octet-stream");
    assert_eq!(r.headers()["content-disposition"], "attachment; filename=\"dry-ice.refined.npy\"");
    let bytes = r.bytes().await.unwrap();
    let grid = ValueGrid::from_npy_bytes(&bytes, "download").unwrap();
    assert_eq!(grid.shape, vec![16, 21, 21]);
    let raw: Vec<u8> = grid.values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let digest: String = Sha256::digest(&raw).iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(refined["checksum"], digest);
    let (s, _) = srv.get(&format!("/v1/automata/{id}/modes/ice/grids/safe.npy")).await;
    assert_eq!(s, 200, "the .npy suffix is accepted");
    let (s, mode_list) = srv.get(&format!("/v1/automata/{id}/modes/ice/grids")).await;
    assert_eq!(s, 200);
    let kinds: Vec<&str> = mode_list["grids"].as_array().unwrap().iter().map(|g| g["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["initial", "local", "safe"]);
    let (s, t_list) = srv.get(&format!("/v1/automata/{id}/transitions/dry/ice/grids")).await;
    assert_eq!(s, 200);
    assert_eq!(t_list["grids"].as_array().unwrap().len(), 4);
    assert_eq!(t_list["grids"][0], *refined);
    assert_eq!(srv.get(&format!("/v1/automata/{id}/transitions/ice/dry/grids")).await.0, 404);

    // The values of a mode's grids at a state: at a node, the node's value; halfway between nodes,
    // the mean of the cell's eight corners.
    let r = srv.client.get(srv.url(&format!("/v1/automata/{id}/modes/dry/grids/safe"))).send().await.unwrap();
    let safe = ValueGrid::from_npy_bytes(&r.bytes().await.unwrap(), "safe").unwrap();
    let coord = |axis: usize, i: f64| {
        let (lo, hi) = ([-20.0, 10.0, 0.0][axis], [120.0, 40.0, 100.0][axis]);
        lo + i * (hi - lo) / (spec["grid"]["points"][axis].as_f64().unwrap() - 1.0)
    };
    let at = |i: usize, j: usize, k: usize| safe.values[(i * 21 + j) * 21 + k] as f64;
    let state = format!("{},{},{}", coord(0, 7.0), coord(1, 12.0), coord(2, 15.0));
    let (s, v) = srv.get(&format!("/v1/automata/{id}/modes/dry/values?state={state}")).await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["mode"], "dry");
    assert!((v["safe"].as_f64().unwrap() - at(7, 12, 15)).abs() < 1e-9, "{v} vs {}", at(7, 12, 15));
    assert_eq!(v["in_safe_set"], v["safe"].as_f64().unwrap() >= 0.0);
    let state = format!("{},{},{}", coord(0, 7.5), coord(1, 12.5), coord(2, 15.5));
    let (_, v) = srv.get(&format!("/v1/automata/{id}/modes/dry/values?state={state}")).await;
    let mean = [(7, 12, 15), (8, 12, 15), (7, 13, 15), (8, 13, 15), (7, 12, 16), (8, 12, 16), (7, 13, 16), (8, 13, 16)]
        .iter()
        .map(|&(i, j, k)| at(i, j, k))
        .sum::<f64>()
        / 8.0;
    assert!((v["safe"].as_f64().unwrap() - mean).abs() < 1e-4, "{v} vs {mean}");
    assert!(v["initial"].is_number() && v["local"].is_number(), "{v}");

    // Filter.
    let q = json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0]});
    let (s, f) = srv.post(&format!("/v1/automata/{id}/filter"), &q).await;
    assert_eq!(s, 200, "{f}");
    assert_eq!(f["u"].as_array().unwrap().len(), 1);
    assert!(["unchanged", "modified", "infeasible"].contains(&f["status"].as_str().unwrap()));
    assert_eq!(f["constraints"][0]["cbf"], "refined:dry-ice");
    // A nominal control far beyond the brake keeps u within the mode's box.
    let q = json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [1e6]});
    let (_, f) = srv.post(&format!("/v1/automata/{id}/filter"), &q).await;
    let u_max = 0.3 * 1650.0 * 9.81;
    assert!(f["u"][0].as_f64().unwrap() <= u_max + 1e-6, "{f}");

    // Simulate.
    let sim = json!({"mode": "dry", "state": [0.0, 30.0, 80.0], "controller": "switch_aware",
                     "nominal": ["0"], "dt": 0.05, "t_end": 2.0});
    let (s, out) = srv.post(&format!("/v1/automata/{id}/simulate"), &sim).await;
    assert_eq!(s, 200, "{out}");
    assert_eq!(out["trajectory"]["t"].as_array().unwrap().len(), out["trajectory"]["x"].as_array().unwrap().len());
    assert!(out["metrics"]["violated"].is_boolean());

    // The same spec again, and the same spec written differently: 200, same ids, nothing run.
    let (s, again) = srv.post("/v1/automata", &spec).await;
    assert_eq!(s, 200, "{again}");
    assert_eq!(again["id"], id);
    assert_eq!(again["job_id"], job_id);
    assert_eq!(again["status"], "succeeded");
    assert_eq!(again["existing"], true);
    let reformatted = {
        let mut text = serde_json::to_string_pretty(&spec).unwrap();
        text = text.replace("\"m\": 1650", "\"m\": 1650.0").replace("\"alpha\": 5", "\"alpha\": 5.0e0");
        text
    };
    let (s, again) = srv.post_raw("/v1/automata", Some("application/json"), reformatted.into_bytes()).await;
    assert_eq!(s, 200, "{again}");
    assert_eq!(again["id"], id);
    assert_eq!(synth.calls.load(Ordering::SeqCst), 1, "a stored spec is never synthesised again");
    let (_, job_after) = srv.get(&format!("/v1/jobs/{job_id}")).await;
    assert_eq!(job_after["finished_at"], job["finished_at"]);
}

async fn invalid_specs_are_422_with_path_and_kind(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let base = small_acc("broken");
    let cases: Vec<(Edit, &str, &str)> = vec![
        (Box::new(|v| v["modes"][0]["f"][1] = json!("-(0.1 + 5*w)/m")), "/modes/0/f/1", "unknown_name"),
        (Box::new(|v| v["modes"][1]["g"] = json!([["0"], ["1/m"]])), "/modes/1/g", "dimension"),
        (Box::new(|v| v["transitions"][0]["to"] = json!("snow")), "/transitions/0/to", "unknown_mode"),
        (Box::new(|v| v["grid"]["points"][1] = json!(2)), "/grid/points/1", "bad_grid"),
        (Box::new(|v| v["colour"] = json!("red")), "/", "unknown_field"),
        (Box::new(|v| v["modes"][0]["cbf"] = json!("d - Th*v +")), "/modes/0/cbf", "expression"),
    ];
    for (edit, path, kind) in cases {
        let mut spec = base.clone();
        edit(&mut spec);
        let (s, e) = srv.post("/v1/automata", &spec).await;
        assert_eq!(s, 422, "{path}: {e}");
        assert_eq!(err_code(&e), "invalid_spec", "{e}");
        assert_eq!(e["error"]["kind"], kind, "{e}");
        let got = e["error"]["path"].as_str().unwrap();
        assert!(got.starts_with(path), "expected a path under {path}, got {got}: {e}");
        assert!(!e["error"]["message"].as_str().unwrap().is_empty());
    }
    // Not JSON at all.
    let (s, e) = srv.post_raw("/v1/automata", Some("application/json"), b"{\"name\": ".to_vec()).await;
    assert_eq!(s, 400, "{e}");
    assert_eq!(err_code(&e), "malformed_json");
    // Nothing was stored.
    let (_, list) = srv.get("/v1/automata").await;
    assert_eq!(list["total"], 0);
}

async fn bodies_must_be_json_and_within_the_limits(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |c| {
        c.max_body_bytes = 64 << 10;
        c.max_batch = 5;
    })
    .await;
    let spec = serde_json::to_vec(&small_acc("limits")).unwrap();
    let (s, e) = srv.post_raw("/v1/automata", None, spec.clone()).await;
    assert_eq!((s, err_code(&e)), (415, "unsupported_media_type"), "{e}");
    let (s, e) = srv.post_raw("/v1/automata", Some("text/plain"), spec.clone()).await;
    assert_eq!((s, err_code(&e)), (415, "unsupported_media_type"), "{e}");
    assert!(e["error"]["message"].as_str().unwrap().contains("text/plain"));
    let (s, _) = srv.post_raw("/v1/automata", Some("application/json; charset=utf-8"), spec.clone()).await;
    assert_eq!(s, 202, "a charset parameter is fine");

    let mut big = small_acc("too-big");
    big["params"]["padding"] = json!(0);
    big["name"] = json!("x".repeat(70 << 10));
    let (s, e) = srv.post("/v1/automata", &big).await;
    assert_eq!((s, err_code(&e)), (413, "payload_too_large"), "{e}");
    assert!(e["error"]["message"].as_str().unwrap().contains("65536"));

    let (id, _) = srv.synthesised(&small_acc("limits")).await;
    let q = json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0]});
    let (s, e) = srv.post(&format!("/v1/automata/{id}/filter/batch"), &json!({"queries": vec![q.clone(); 6]})).await;
    assert_eq!((s, err_code(&e)), (413, "batch_too_large"), "{e}");
    assert_eq!(e["error"]["path"], "/queries");
    let (s, _) = srv.post(&format!("/v1/automata/{id}/filter/batch"), &json!({"queries": vec![q; 5]})).await;
    assert_eq!(s, 200);
}

async fn not_ready_before_success_and_unknown_ids_are_404(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let (s, sub) = srv.post("/v1/automata", &small_acc("gate-acc")).await;
    assert_eq!(s, 202);
    let id = sub["id"].as_str().unwrap().to_string();
    let job_id = sub["job_id"].as_str().unwrap().to_string();
    let q = json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0]});
    let sim = json!({"mode": "dry", "state": [0.0, 30.0, 80.0], "controller": "switch_aware", "nominal": ["0"], "dt": 0.05, "t_end": 1.0});
    let checks = [
        srv.post(&format!("/v1/automata/{id}/filter"), &q).await,
        srv.post(&format!("/v1/automata/{id}/filter/batch"), &json!({"queries": [q]})).await,
        srv.post(&format!("/v1/automata/{id}/simulate"), &sim).await,
        srv.get(&format!("/v1/automata/{id}/grids")).await,
        srv.get(&format!("/v1/automata/{id}/modes/dry/grids/local")).await,
        srv.get(&format!("/v1/automata/{id}/transitions/dry/ice/grids/refined")).await,
    ];
    for (s, e) in &checks {
        assert_eq!((*s, err_code(e)), (409, "not_ready"), "{e}");
    }
    let (s, aut) = srv.get(&format!("/v1/automata/{id}")).await;
    assert_eq!(s, 200);
    assert!(aut["report"].is_null());

    for path in [
        "/v1/automata/0000".to_string(),
        "/v1/jobs/j0000".into(),
        "/v1/automata/0000/grids".into(),
        "/v1/automata/0000/modes/dry/grids/safe".into(),
    ] {
        let (s, e) = srv.get(&path).await;
        assert_eq!((s, err_code(&e)), (404, "not_found"), "{path}: {e}");
    }
    let (s, e) = srv.post("/v1/automata/0000/filter", &q).await;
    assert_eq!((s, err_code(&e)), (404, "not_found"), "{e}");
    let (s, e) = srv.delete("/v1/automata/0000").await;
    assert_eq!((s, err_code(&e)), (404, "not_found"), "{e}");
    let (s, e) = srv.get("/v2/nothing").await;
    assert_eq!((s, err_code(&e)), (404, "no_route"), "{e}");
    let r = srv.client.put(srv.url("/v1/automata")).send().await.unwrap();
    assert_eq!(r.status(), 405);
    let e: Value = r.json().await.unwrap();
    assert_eq!(err_code(&e), "method_not_allowed", "{e}");

    srv.get(&format!("/v1/jobs/{job_id}")).await;
    synth.gate.store(true, Ordering::SeqCst);
    srv.wait_job(&job_id, &["succeeded"]).await;
    // Unknown modes and kinds on a ready automaton are 404 too.
    let (s, e) = srv.get(&format!("/v1/automata/{id}/modes/snow/grids/safe")).await;
    assert_eq!((s, err_code(&e)), (404, "not_found"), "{e}");
    let (s, e) = srv.get(&format!("/v1/automata/{id}/modes/dry/grids/refined")).await;
    assert_eq!((s, err_code(&e)), (404, "not_found"), "{e}");
    let (s, e) = srv.get(&format!("/v1/automata/{id}/transitions/ice/dry/grids/refined")).await;
    assert_eq!((s, err_code(&e)), (404, "not_found"), "{e}");
    let (s, _) = srv.post(&format!("/v1/automata/{id}/filter"), &q).await;
    assert_eq!(s, 200);
}

async fn filter_errors_are_422_with_paths_and_batches_keep_order(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let mut spec = small_acc("no-global");
    spec.as_object_mut().unwrap().remove("global_cbf");
    let (id, _) = srv.synthesised(&spec).await;
    let url = format!("/v1/automata/{id}/filter");
    let cases = [
        (json!({"mode": "dry", "state": [50.0, 25.0], "u_nom": [0.0]}), "wrong_dimension", "/state"),
        (json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0, 1.0]}), "wrong_dimension", "/u_nom"),
        (json!({"mode": "snow", "state": [50.0, 25.0, 60.0], "u_nom": [0.0]}), "unknown_mode", "/mode"),
        (json!({"mode": "dry", "state": [500.0, 25.0, 60.0], "u_nom": [0.0]}), "outside_grid", "/state/0"),
        // dry's local CBF is analytic: the grid's box bounds the domain all the same.
        (
            json!({"mode": "dry", "state": [50.0, 25.0, 600.0], "u_nom": [0.0], "cbf": "local"}),
            "outside_grid",
            "/state/2",
        ),
        (json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0], "cbf": "global"}), "no_global_cbf", "/cbf"),
        (json!({"mode": "dry", "state": [50.0, 25.0, 60.0]}), "invalid_request", "/"),
        (json!({"mode": "dry", "state": [50.0, "x", 60.0], "u_nom": [0.0]}), "invalid_request", "/state/1"),
    ];
    for (q, code, path) in &cases {
        let (s, e) = srv.post(&url, q).await;
        assert_eq!(s, 422, "{q}: {e}");
        assert_eq!(err_code(&e), *code, "{q}: {e}");
        assert_eq!(e["error"]["path"], *path, "{q}: {e}");
    }
    let (s, e) = srv.post_raw(&url, Some("application/json"), b"{\"mode\": [".to_vec()).await;
    assert_eq!((s, err_code(&e)), (400, "malformed_json"), "{e}");

    // A batch answers in order, exactly like single queries; a bad query names its index.
    let queries: Vec<Value> = (0..40)
        .map(|i| json!({"mode": if i % 3 == 0 { "ice" } else { "dry" }, "state": [i as f64 * 3.0, 12.0 + i as f64 * 0.6, 5.0 + i as f64 * 2.0], "u_nom": [(i as f64 - 20.0) * 200.0]}))
        .collect();
    let (s, batch) = srv.post(&format!("{url}/batch"), &json!({"queries": queries})).await;
    assert_eq!(s, 200, "{batch}");
    let results = batch["results"].as_array().unwrap();
    assert_eq!(results.len(), queries.len());
    for (i, q) in queries.iter().enumerate().step_by(7) {
        let (_, one) = srv.post(&url, q).await;
        assert_eq!(results[i], one, "query {i}");
    }
    let mut bad = queries.clone();
    bad[17]["state"] = json!([1.0]);
    let (s, e) = srv.post(&format!("{url}/batch"), &json!({"queries": bad})).await;
    assert_eq!((s, err_code(&e)), (422, "wrong_dimension"), "{e}");
    assert_eq!(e["error"]["path"], "/queries/17/state");
    // A large batch (answered off the runtime) gives the same answers.
    let many: Vec<Value> = queries.iter().cycle().take(2000).cloned().collect();
    let (s, big) = srv.post(&format!("{url}/batch"), &json!({"queries": many})).await;
    assert_eq!(s, 200);
    assert_eq!(big["results"][40 * 10 + 3], results[3]);
}

async fn cancelling_a_running_job_stops_it_within_a_second(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let (_, sub) = srv.post("/v1/automata", &small_acc("slow-acc")).await;
    let job_id = sub["job_id"].as_str().unwrap().to_string();
    srv.wait_job(&job_id, &["running"]).await;
    // Progress is written while it runs.
    let started = Instant::now();
    loop {
        let (_, job) = srv.get(&format!("/v1/jobs/{job_id}")).await;
        if job["progress"]["fraction"].as_f64().unwrap() > 0.0 && job["progress"]["stage"] == "waiting" {
            assert!(job["heartbeat_at"].is_string());
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(10), "no progress written: {job}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let t = Instant::now();
    let (s, job) = srv.delete(&format!("/v1/jobs/{job_id}")).await;
    let took = t.elapsed();
    assert_eq!(s, 200, "{job}");
    assert_eq!(job["status"], "cancelled");
    assert!(took < Duration::from_secs(1), "cancelling took {took:?}");
    // Cancelling again is harmless; the automaton stays, and a re-POST queues the job again.
    let (s, _) = srv.delete(&format!("/v1/jobs/{job_id}")).await;
    assert_eq!(s, 200);
    let (s, again) = srv.post("/v1/automata", &small_acc("slow-acc")).await;
    assert_eq!(s, 202, "{again}");
    assert_eq!(again["job_id"], job_id);
    assert_eq!(again["existing"], true);
    let job = srv.wait_job(&job_id, &["running"]).await;
    assert_eq!(job["attempts"], 2);
    assert!(job["error"].is_null());
    let (s, _) = srv.delete(&format!("/v1/jobs/{job_id}")).await;
    assert_eq!(s, 200);
}

async fn a_queued_job_is_cancelled_at_once_and_never_runs(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let (_, first) = srv.post("/v1/automata", &small_acc("gate-first")).await;
    srv.wait_job(first["job_id"].as_str().unwrap(), &["running"]).await;
    let (_, second) = srv.post("/v1/automata", &small_acc("second")).await;
    let second_job = second["job_id"].as_str().unwrap();
    let (s, job) = srv.delete(&format!("/v1/jobs/{second_job}")).await;
    assert_eq!(s, 200, "{job}");
    assert_eq!(job["status"], "cancelled");
    assert_eq!(job["attempts"], 0);
    synth.gate.store(true, Ordering::SeqCst);
    srv.wait_job(first["job_id"].as_str().unwrap(), &["succeeded"]).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (_, job) = srv.get(&format!("/v1/jobs/{second_job}")).await;
    assert_eq!(job["status"], "cancelled");
    assert_eq!(synth.calls.load(Ordering::SeqCst), 1, "the cancelled job never ran");
    // A finished job cannot be cancelled.
    let (s, e) = srv.delete(&format!("/v1/jobs/{}", first["job_id"].as_str().unwrap())).await;
    assert_eq!((s, err_code(&e)), (409, "already_finished"), "{e}");
}

async fn a_panic_or_an_error_fails_the_job_not_the_server(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let (_, sub) = srv.post("/v1/automata", &small_acc("panic-acc")).await;
    let job = srv.wait_job(sub["job_id"].as_str().unwrap(), &["failed", "succeeded"]).await;
    assert_eq!(job["status"], "failed");
    let msg = job["error"].as_str().unwrap();
    assert!(msg.contains("panicked") && msg.contains("deliberate test panic"), "{msg}");
    let (s, e) = srv
        .post(
            &format!("/v1/automata/{}/filter", sub["id"].as_str().unwrap()),
            &json!({"mode": "dry", "state": [1, 20, 50], "u_nom": [0]}),
        )
        .await;
    assert_eq!((s, err_code(&e)), (409, "not_ready"));
    assert!(e["error"]["message"].as_str().unwrap().contains("failed"), "{e}");

    // A synthesis error (dynamics not finite on the grid) is recorded with its message.
    let mut spec = small_acc("nan-dynamics");
    spec["modes"][0]["f"][1] = json!("sqrt(v - 20)");
    let (s, sub) = srv.post("/v1/automata", &spec).await;
    assert_eq!(s, 202, "{sub}");
    let job = srv.wait_job(sub["job_id"].as_str().unwrap(), &["failed", "succeeded"]).await;
    assert_eq!(job["status"], "failed", "{job}");
    assert!(job["error"].as_str().unwrap().contains("not finite"), "{job}");

    // The server still works.
    let (s, h) = srv.get("/healthz").await;
    assert_eq!((s, h["status"].as_str().unwrap()), (200, "ok"));
    srv.synthesised(&small_acc("after-the-panic")).await;
}

async fn a_job_left_running_by_a_dead_process_runs_again_after_restart(db: TestDb) {
    let spec = small_acc("orphan");
    let doc = hycbf::spec::SpecDoc::from_json(spec.to_string().as_bytes()).unwrap();
    // A process claims the job and dies without a word: its heartbeat goes stale.
    let (job_id, id) = {
        let store = db.open().await;
        let job = store.submit(&doc).await.unwrap().job().clone();
        let claimed = store.claim_next().await.unwrap().unwrap();
        assert_eq!(claimed.id, job.id);
        execute(&store, "UPDATE jobs SET heartbeat_at = heartbeat_at - 60000 WHERE id = $1", &[(&job.id).into()]).await;
        store.close().await;
        (job.id, job.automaton_id)
    };
    let synth = TestSynth::default();
    let mut srv = Server::start_in(&db, &synth, |_| {}).await;
    let job = srv.wait_job(&job_id, &["succeeded", "failed"]).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 2);
    let (s, _) = srv.get(&format!("/v1/automata/{id}/grids")).await;
    assert_eq!(s, 200);
    srv.shutdown().await;
}

async fn shutdown_puts_the_running_job_back_and_a_restart_finishes_it(db: TestDb) {
    let synth = TestSynth::default();
    let mut srv = Server::start_in(&db, &synth, |_| {}).await;
    let (_, sub) = srv.post("/v1/automata", &small_acc("gate-resume")).await;
    let job_id = sub["job_id"].as_str().unwrap().to_string();
    srv.wait_job(&job_id, &["running"]).await;
    let t = Instant::now();
    srv.shutdown().await;
    assert!(t.elapsed() < Duration::from_secs(5), "shutdown took {:?}", t.elapsed());
    {
        let store = db.open().await;
        let job = store.job(&job_id).await.unwrap().unwrap();
        assert_eq!(job.status, hycbf::store::JobStatus::Queued, "{job:?}");
        store.close().await;
    }
    synth.gate.store(true, Ordering::SeqCst);
    let mut srv = Server::start_in(&db, &synth, |_| {}).await;
    let job = srv.wait_job(&job_id, &["succeeded", "failed"]).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 2);
    srv.shutdown().await;
}

async fn delete_removes_the_automaton_its_job_and_grids(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let (id, job_id) = srv.synthesised(&small_acc("doomed")).await;
    let q = json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0]});
    assert_eq!(srv.post(&format!("/v1/automata/{id}/filter"), &q).await.0, 200);
    let r = srv.client.delete(srv.url(&format!("/v1/automata/{id}"))).send().await.unwrap();
    assert_eq!(r.status(), 204);
    assert_eq!(srv.get(&format!("/v1/automata/{id}")).await.0, 404);
    assert_eq!(srv.get(&format!("/v1/jobs/{job_id}")).await.0, 404);
    assert_eq!(srv.get(&format!("/v1/automata/{id}/grids")).await.0, 404);
    assert_eq!(srv.post(&format!("/v1/automata/{id}/filter"), &q).await.0, 404, "the cached filter is dropped");
    let store = db.open().await;
    let n = scalar(&store, "SELECT COUNT(*) FROM grids", &[]).await;
    assert_eq!(n, 0);

    // Deleting an automaton whose job runs cancels the job.
    let (_, sub) = srv.post("/v1/automata", &small_acc("slow-doomed")).await;
    srv.wait_job(sub["job_id"].as_str().unwrap(), &["running"]).await;
    let r = srv.client.delete(srv.url(&format!("/v1/automata/{}", sub["id"].as_str().unwrap()))).send().await.unwrap();
    assert_eq!(r.status(), 204);
    let (_, h) = srv.get("/healthz").await;
    let started = Instant::now();
    while srv.get("/healthz").await.1["jobs_running_here"] != 0 {
        assert!(started.elapsed() < Duration::from_secs(2), "the job of a deleted automaton kept running: {h}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn the_listing_is_newest_first_and_paginated(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let mut ids = Vec::new();
    for name in ["gate-a", "gate-b", "gate-c"] {
        let (_, sub) = srv.post("/v1/automata", &small_acc(name)).await;
        ids.push(sub["id"].as_str().unwrap().to_string());
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let (s, page) = srv.get("/v1/automata?limit=2").await;
    assert_eq!(s, 200);
    assert_eq!(page["total"], 3);
    let names: Vec<&str> = page["items"].as_array().unwrap().iter().map(|i| i["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["gate-c", "gate-b"]);
    assert_eq!(page["next_offset"], 2);
    let (_, page) = srv.get("/v1/automata?limit=2&offset=2").await;
    let items = page["items"].as_array().unwrap();
    assert_eq!(items.len(), 1);
    assert_eq!(items[0]["id"], ids[0]);
    assert!(page["next_offset"].is_null());
    let (s, e) = srv.get("/v1/automata?limit=-1").await;
    assert_eq!((s, err_code(&e)), (400, "invalid_query"), "{e}");
    synth.gate.store(true, Ordering::SeqCst);
}

async fn a_corrupt_grid_is_a_500_that_says_so(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let (id, _) = srv.synthesised(&small_acc("corrupt")).await;
    let store = db.open().await;
    // Valid zlib data of the right length, but other values than the checksum describes.
    let wrong = vec![1.0f32; 16 * 21 * 21];
    let bounds = hycbf::store::GridBounds { lo: vec![0.0; 3], hi: vec![1.0; 3], periodic: vec![false; 3] };
    let other = hycbf::store::EncodedGrid::encode(
        hycbf::synthesis::GridKey::transition("dry", "ice", hycbf::synthesis::GridKind::Refined),
        vec![16, 21, 21],
        bounds,
        &wrong,
    );
    let sql = "UPDATE grids SET data = $1 WHERE automaton_id = $2 AND kind = 'refined'";
    execute(&store, sql, &[(&other.data).into(), (&id).into()]).await;
    let (s, e) = srv.get(&format!("/v1/automata/{id}/transitions/dry/ice/grids/refined")).await;
    assert_eq!((s, err_code(&e)), (500, "corrupt_grid"), "{e}");
    let msg = e["error"]["message"].as_str().unwrap();
    assert!(msg.contains(&format!("grid dry-ice.refined of automaton {id} is corrupt: checksum mismatch")), "{msg}");
    let q = json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0]});
    let (s, e) = srv.post(&format!("/v1/automata/{id}/filter"), &q).await;
    assert_eq!((s, err_code(&e)), (500, "corrupt_grid"), "{e}");
    // The other grids are fine.
    assert_eq!(srv.get(&format!("/v1/automata/{id}/modes/dry/grids/local")).await.0, 200);
}

async fn the_filter_cache_evicts_the_least_recently_used(db: TestDb) {
    let synth = TestSynth::default();
    // A budget smaller than one filter: every load evicts whatever else is held.
    let srv = Server::start_in(&db, &synth, |c| c.filter_cache_bytes = 1).await;
    let (a, _) = srv.synthesised(&small_acc("cache-a")).await;
    let (b, _) = srv.synthesised(&small_acc("cache-b")).await;
    let q = json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0]});
    let (_, fa) = srv.post(&format!("/v1/automata/{a}/filter"), &q).await;
    let (_, fa2) = srv.post(&format!("/v1/automata/{a}/filter"), &q).await;
    let (_, fb) = srv.post(&format!("/v1/automata/{b}/filter"), &q).await;
    let (_, fa3) = srv.post(&format!("/v1/automata/{a}/filter"), &q).await;
    assert_eq!(fa, fa2);
    assert_eq!(fa, fa3, "a reloaded filter answers the same");
    assert_eq!(fa, fb, "the two specs differ only in name");
    let text = srv.client.get(srv.url("/metrics")).send().await.unwrap().text().await.unwrap();
    let value = |name: &str| -> f64 {
        text.lines().find(|l| l.starts_with(name) && l[name.len()..].starts_with(' ')).unwrap()[name.len()..]
            .trim()
            .parse()
            .unwrap()
    };
    assert_eq!(value("hycbf_filter_cache_loads_total"), 3.0, "{text}");
    assert_eq!(value("hycbf_filter_cache_evictions_total"), 2.0);
    assert_eq!(value("hycbf_filter_cache_hits_total"), 1.0);
    assert_eq!(value("hycbf_filter_cache_entries"), 1.0);
}

async fn metrics_count_routes_statuses_latencies_and_jobs(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let (id, _) = srv.synthesised(&small_acc("metrics")).await;
    let (_, first) = srv.post("/v1/automata", &small_acc("gate-metrics")).await;
    let (_, _) = srv.post("/v1/automata", &small_acc("gate-metrics-2")).await;
    // The one worker holds the first gated job; the second waits in the queue.
    srv.wait_job(first["job_id"].as_str().unwrap(), &["running"]).await;
    let q = json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0]});
    for _ in 0..3 {
        srv.post(&format!("/v1/automata/{id}/filter"), &q).await;
    }
    srv.post(&format!("/v1/automata/{id}/filter"), &json!({"mode": "x"})).await;
    let r = srv.client.get(srv.url("/metrics")).send().await.unwrap();
    assert!(r.headers()["content-type"].to_str().unwrap().starts_with("text/plain"));
    let text = r.text().await.unwrap();
    let route = "route=\"/v1/automata/{id}/filter\"";
    assert!(text.contains(&format!("hycbf_http_requests_total{{method=\"POST\",{route},status=\"200\"}} 3")), "{text}");
    assert!(text.contains(&format!("hycbf_http_requests_total{{method=\"POST\",{route},status=\"422\"}} 1")), "{text}");
    assert!(
        text.contains(&format!("hycbf_http_request_duration_seconds_count{{method=\"POST\",{route}}} 4")),
        "{text}"
    );
    assert!(
        text.contains(&format!("hycbf_http_request_duration_seconds_bucket{{method=\"POST\",{route},le=\"+Inf\"}} 4"))
    );
    assert!(text.contains("# TYPE hycbf_http_request_duration_seconds histogram"));
    assert!(text.contains("hycbf_jobs{status=\"succeeded\"} 1"), "{text}");
    assert!(text.contains("hycbf_jobs{status=\"running\"} 1"), "{text}");
    assert!(text.contains("hycbf_job_queue_depth 1"), "{text}");
    synth.gate.store(true, Ordering::SeqCst);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_openapi_document_is_the_file_and_describes_every_route() {
    let synth = TestSynth::default();
    let srv = Server::start(&synth, |_| {}).await;
    let r = srv.client.get(srv.url("/openapi.json")).send().await.unwrap();
    assert_eq!(r.headers()["content-type"], "application/json");
    let served = r.text().await.unwrap();
    let file = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/api/openapi.json")).unwrap();
    assert_eq!(served, file, "the served document is api/openapi.json");
    let doc: Value = serde_json::from_str(&file).unwrap();
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    let paths = doc["paths"].as_object().unwrap();
    for (method, path) in service::ROUTES {
        let op =
            &paths.get(*path).unwrap_or_else(|| panic!("{path} is not in the OpenAPI document"))[method.to_lowercase()];
        assert!(op.is_object(), "{method} {path} is not in the OpenAPI document");
        assert!(op["responses"].is_object(), "{method} {path} has no responses");
        // The router serves it: any answer but "no such route" or "method not allowed".
        let concrete = path
            .replace("{id}", "nothing")
            .replace("{mode}", "dry")
            .replace("{from}", "dry")
            .replace("{to}", "ice")
            .replace("{kind}", "safe");
        let req = srv.client.request(method.parse().unwrap(), srv.url(&concrete));
        let resp = req.send().await.unwrap();
        let status = resp.status().as_u16();
        let body: Value = resp.json().await.unwrap_or(Value::Null);
        assert!(status != 405 && err_code(&body) != "no_route", "{method} {path} is not routed: {status} {body}");
    }
    for (path, item) in paths {
        for method in item.as_object().unwrap().keys().filter(|k| *k != "parameters") {
            assert!(
                service::ROUTES.iter().any(|(m, p)| p == path && m.to_lowercase() == *method),
                "the document describes {method} {path}, which the router does not serve"
            );
        }
    }
    // Every $ref resolves.
    let schemas = doc["components"]["schemas"].as_object().unwrap();
    let text = file.as_str();
    for part in text.split("\"$ref\": \"#/components/schemas/").skip(1) {
        let name = &part[..part.find('"').unwrap()];
        assert!(schemas.contains_key(name), "dangling $ref {name}");
    }
    let responses = doc["components"]["responses"].as_object().unwrap();
    for part in text.split("\"$ref\": \"#/components/responses/").skip(1) {
        let name = &part[..part.find('"').unwrap()];
        assert!(responses.contains_key(name), "dangling $ref {name}");
    }
}

#[test]
fn the_openapi_document_lists_every_error_code_and_the_statuses_every_route_shares() {
    let doc: Value = serde_json::from_str(service::openapi::DOCUMENT).unwrap();
    // The error codes are ErrorCode's, no more and no fewer.
    let listed: Vec<&str> = doc["components"]["schemas"]["Error"]["properties"]["error"]["properties"]["code"]["enum"]
        .as_array()
        .expect("Error.code has an enum")
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let mut codes: Vec<&str> = Vec::new();
    for code in hycbf::error_code::ErrorCode::ALL {
        if !codes.contains(&code.as_str()) {
            codes.push(code.as_str());
        }
    }
    assert_eq!(listed, codes, "Error.code's enum in api/openapi.json is ErrorCode's list, in its order");
    // What every route can answer whatever it does: 401 without a key (unless open), 403 for a
    // read-only key on a write route, 400 for a path segment that cannot be read.
    let paths = &doc["paths"];
    for (method, path) in service::ROUTES {
        let op = &paths[*path][method.to_lowercase()];
        let statuses: Vec<&String> = op["responses"].as_object().unwrap().keys().collect();
        let has = |s: &str| statuses.iter().any(|k| *k == s);
        let concrete = path.replace('{', "x").replace('}', "");
        let needed = service::auth::required(&method.parse().unwrap(), &concrete);
        if needed.is_some() {
            assert!(has("401"), "{method} {path} needs a key but does not list 401: {statuses:?}");
        }
        if needed == Some(service::auth::Access::ReadWrite) {
            assert!(has("403"), "{method} {path} needs a read-write key but does not list 403: {statuses:?}");
        }
        if path.contains('{') {
            assert!(has("400"), "{method} {path} has a path parameter but does not list 400: {statuses:?}");
        }
        // A media type holds a schema, examples or an encoding; anything else fails the validator.
        for (status, response) in op["responses"].as_object().unwrap() {
            for (media, object) in response["content"].as_object().into_iter().flatten() {
                for key in object.as_object().unwrap().keys() {
                    assert!(
                        ["schema", "example", "examples", "encoding"].contains(&key.as_str()),
                        "{method} {path} {status} {media} has `{key}`, which a media type object may not have"
                    );
                }
            }
        }
    }
}

async fn a_computed_global_cbf_is_a_grid_served_listed_filtered_and_simulated(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let mut spec = small_acc("acc-global");
    spec["global_cbf"] = json!({"refine": true});
    let (id, _) = srv.synthesised(&spec).await;

    let (s, aut) = srv.get(&format!("/v1/automata/{id}")).await;
    assert_eq!(s, 200);
    assert_eq!(aut["spec"]["global_cbf"], json!({"refine": true}));
    let global = &aut["report"]["global"];
    assert!(global["safe"]["count"].as_u64().unwrap() > 0, "{global}");
    assert!(global["safe"]["fraction"].as_f64().unwrap() < 1.0, "{global}");
    assert!(["converged", "horizon_reached"].contains(&global["solve"]["stop"].as_str().unwrap()), "{global}");

    // Listed after the mode and transition grids, as the automaton's own grid.
    let (_, list) = srv.get(&format!("/v1/automata/{id}/grids")).await;
    let grids = list["grids"].as_array().unwrap();
    assert_eq!(grids.len(), 2 * 3 + 4 + 1, "{list}");
    let g = grids.last().unwrap();
    assert_eq!((&g["kind"], &g["mode"], &g["to"]), (&json!("global"), &Value::Null, &Value::Null), "{g}");
    assert_eq!(g["file"], "global.npy");
    assert_eq!(g["url"], format!("/v1/automata/{id}/grids/global"));
    assert_eq!(g["shape"], json!([16, 21, 21]));
    let r = srv.client.get(srv.url(g["url"].as_str().unwrap())).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-disposition"], "attachment; filename=\"global.npy\"");
    let grid = ValueGrid::from_npy_bytes(&r.bytes().await.unwrap(), "download").unwrap();
    let raw: Vec<u8> = grid.values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let digest: String = Sha256::digest(&raw).iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(g["checksum"], digest);
    assert_eq!(grid.values.iter().filter(|v| **v >= 0.0).count() as u64, global["safe"]["count"].as_u64().unwrap());
    assert_eq!(srv.get(&format!("/v1/automata/{id}/grids/global.npy")).await.0, 200);
    // No mode's listing holds it.
    let (_, dry) = srv.get(&format!("/v1/automata/{id}/modes/dry/grids")).await;
    assert!(dry["grids"].as_array().unwrap().iter().all(|g| g["kind"] != "global"), "{dry}");

    // cbf: "global" enforces the grid with the current mode's dynamics; simulate likewise.
    let q = json!({"mode": "ice", "state": [50.0, 20.0, 60.0], "u_nom": [0.0], "cbf": "global"});
    let (s, f) = srv.post(&format!("/v1/automata/{id}/filter"), &q).await;
    assert_eq!(s, 200, "{f}");
    assert_eq!(f["constraints"][0]["cbf"], "global");
    assert!(f["constraints"][0]["h"].as_f64().unwrap().is_finite(), "{f}");
    let sim = json!({"mode": "dry", "state": [0.0, 22.0, 85.0], "controller": "global",
                     "nominal": ["m*(30 - v)"], "dt": 0.05, "t_end": 2.0});
    let (s, out) = srv.post(&format!("/v1/automata/{id}/simulate"), &sim).await;
    assert_eq!(s, 200, "{out}");
    assert_eq!(out["controller"], "global");

    // An automaton whose spec gives its global CBF (or none) has no such grid; no other name is one.
    let (given, _) = srv.synthesised(&small_acc("acc-given")).await;
    let (s, e) = srv.get(&format!("/v1/automata/{given}/grids/global")).await;
    assert_eq!((s, err_code(&e)), (404, "not_found"), "{e}");
    assert!(e["error"]["message"].as_str().unwrap().contains("refine"), "{e}");
    let (s, e) = srv.get(&format!("/v1/automata/{id}/grids/safe")).await;
    assert_eq!((s, err_code(&e)), (404, "not_found"), "{e}");
    assert!(e["error"]["message"].as_str().unwrap().contains("global"), "{e}");
    let (_, list) = srv.get(&format!("/v1/automata/{given}/grids")).await;
    assert!(list["grids"].as_array().unwrap().iter().all(|g| g["kind"] != "global"));
}

async fn a_global_cbf_that_is_neither_an_expression_nor_refine_true_is_a_422_with_its_path(db: TestDb) {
    let synth = TestSynth::default();
    let srv = Server::start_in(&db, &synth, |_| {}).await;
    let cases: Vec<(Edit, &str, &str)> = vec![
        (Box::new(|v| v["global_cbf"] = json!({"refine": "yes"})), "/global_cbf/refine", "wrong_type"),
        (Box::new(|v| v["global_cbf"] = json!({"refine": false})), "/global_cbf/refine", "wrong_type"),
        (Box::new(|v| v["global_cbf"] = json!({"refne": true})), "/global_cbf/refne", "unknown_field"),
        (Box::new(|v| v["global_cbf"] = json!(7)), "/global_cbf", "wrong_type"),
        (
            Box::new(|v| {
                v["global_cbf"] = json!({"refine": true});
                v["modes"][0].as_object_mut().unwrap().remove("constraint");
            }),
            "/modes/0",
            "missing_constraint",
        ),
    ];
    for (edit, path, kind) in cases {
        let mut spec = small_acc("global-broken");
        edit(&mut spec);
        let (s, e) = srv.post("/v1/automata", &spec).await;
        assert_eq!(s, 422, "{path}: {e}");
        assert_eq!(err_code(&e), "invalid_spec", "{e}");
        assert_eq!((e["error"]["path"].as_str().unwrap(), e["error"]["kind"].as_str().unwrap()), (path, kind), "{e}");
    }
    assert_eq!(srv.total_automata().await, 0);
}

hycbf_testkit::store_tests!(
    post_poll_download_filter_and_simulate,
    invalid_specs_are_422_with_path_and_kind,
    bodies_must_be_json_and_within_the_limits,
    not_ready_before_success_and_unknown_ids_are_404,
    filter_errors_are_422_with_paths_and_batches_keep_order,
    cancelling_a_running_job_stops_it_within_a_second,
    a_queued_job_is_cancelled_at_once_and_never_runs,
    a_panic_or_an_error_fails_the_job_not_the_server,
    a_job_left_running_by_a_dead_process_runs_again_after_restart,
    shutdown_puts_the_running_job_back_and_a_restart_finishes_it,
    delete_removes_the_automaton_its_job_and_grids,
    the_listing_is_newest_first_and_paginated,
    a_corrupt_grid_is_a_500_that_says_so,
    the_filter_cache_evicts_the_least_recently_used,
    metrics_count_routes_statuses_latencies_and_jobs,
    a_computed_global_cbf_is_a_grid_served_listed_filtered_and_simulated,
    a_global_cbf_that_is_neither_an_expression_nor_refine_true_is_a_422_with_its_path,
);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cycle_with_a_reset_reports_its_rounds_and_the_simulation_its_jumps() {
    let synth = TestSynth::default();
    let srv = Server::start(&synth, |_| {}).await;
    let ring: Value = serde_json::from_str(hycbf::examples::RING).unwrap();
    let (s, sub) = srv.post("/v1/automata", &ring).await;
    assert_eq!(s, 202, "{sub}");
    let job = srv.wait_job(sub["job_id"].as_str().unwrap(), &["succeeded", "failed"]).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    let id = sub["id"].as_str().unwrap();
    let (_, doc) = srv.get(&format!("/v1/automata/{id}")).await;
    let report = &doc["report"];
    assert_eq!(report["semantics"], "chained");
    let chain = &report["chain"];
    assert_eq!((chain["cyclic"].clone(), chain["fixed_point"].clone()), (json!(true), json!(true)), "{chain}");
    let rounds = chain["rounds"].as_array().unwrap();
    assert!(rounds.len() >= 2 && rounds.last().unwrap()["total_sign_changes"] == 0, "{chain}");
    assert_eq!(doc["spec"]["transitions"][0]["reset"], json!(["s", "0.9*v"]));

    // A bad reset or semantics is a 422 naming the entry.
    let bad: [(Value, &str, &str); 6] = [
        (json!(["s"]), "/transitions/0/reset", "a reset needs 2 expressions"),
        (json!(["s", "v - z"]), "/transitions/0/reset/1", "`z`"),
        (json!(["s + u", "v"]), "/transitions/0/reset/0", "`u`"),
        (json!(["s", "sqrt(v)"]), "/transitions/0/reset/1", "not finite at the grid node"),
        (json!("s"), "/transitions/0/reset", ""),
        (json!(null), "/semantics", "eager"),
    ];
    for (reset, path, says) in bad {
        let mut spec = ring.clone();
        if path == "/semantics" {
            spec["semantics"] = json!("eager");
        } else {
            spec["transitions"][0]["reset"] = reset;
        }
        let (s, e) = srv.post("/v1/automata", &spec).await;
        assert_eq!((s, err_code(&e), e["error"]["path"].as_str()), (422, "invalid_spec", Some(path)), "{e}");
        assert!(e["error"]["message"].as_str().unwrap().contains(says), "{e}");
    }

    let request = json!({"mode": "asphalt", "state": [20, 28], "controller": "switch_aware",
                         "nominal": ["2*(28 - v)"], "dt": 0.05, "t_end": 25});
    let (s, out) = srv.post(&format!("/v1/automata/{id}/simulate"), &request).await;
    assert_eq!(s, 200, "{out}");
    let switches = out["switches"].as_array().unwrap();
    assert!(switches.len() >= 3, "{switches:?}");
    let first = &switches[0];
    let (v, v_after) = (first["state"][1].as_f64().unwrap(), first["state_after"][1].as_f64().unwrap());
    assert!((v_after - 0.9 * v).abs() < 1e-9, "{first}");
    assert!(switches.iter().all(|s| s["in_safe_switching_set"] == true), "{switches:?}");
    // The ring goes round: s stays in [0, 300) and comes back past 0.
    let xs = out["trajectory"]["x"].as_array().unwrap();
    assert!(xs.iter().all(|x| (0.0..300.0).contains(&x[0].as_f64().unwrap())));
    assert!(switches.iter().any(|s| s["from"] == "ice" && s["to"] == "asphalt"));

    // The same spec under the paper's semantics is another automaton, with no chain.
    let mut paper = ring.clone();
    paper["semantics"] = json!("paper");
    let (s, sub) = srv.post("/v1/automata", &paper).await;
    assert_eq!(s, 202, "{sub}");
    assert_ne!(sub["id"].as_str().unwrap(), id);
    let job = srv.wait_job(sub["job_id"].as_str().unwrap(), &["succeeded", "failed"]).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    let (_, doc) = srv.get(&format!("/v1/automata/{}", sub["id"].as_str().unwrap())).await;
    assert_eq!((doc["report"]["semantics"].clone(), doc["report"]["chain"].clone()), (json!("paper"), Value::Null));
}
