//! Every configurable limit of the service, each set small so that it is hit fast: body size,
//! expression length and depth, grid points per grid and per automaton, batch size, queued jobs,
//! running jobs and job time. Most run against the in-process server of hycbf-testkit
//! on a random port, with its injected synthesizer for jobs whose timing matters; the last test
//! checks that the flags and environment variables of `hycbf serve` reach the same limits.

mod common;

use std::sync::atomic::Ordering;
use std::time::Duration;

use hycbf::jobs::JobConfig;
use hycbf::service::ServiceConfig;
use serde_json::{json, Value};

use hycbf_testkit::fixtures::small_acc;
use hycbf_testkit::server::{err_code, Server, TestSynth};

/// The shared in-process server with this file's settings: heartbeats every 100 ms, the default
/// job time limit, a client that gives each request 60 s; then `configure`.
async fn start(synth: &TestSynth, configure: impl FnOnce(&mut ServiceConfig)) -> Server {
    let mut s = Server::start(synth, |c| {
        c.jobs.heartbeat = Duration::from_millis(100);
        c.jobs.max_job_time = JobConfig::default().max_job_time;
        configure(c);
    })
    .await;
    s.client = reqwest::Client::builder().timeout(Duration::from_secs(60)).build().unwrap();
    s
}

/// POSTs `n` specs named `PREFIX{i}` at once; their statuses, in the order they were sent.
async fn concurrent_posts(s: &Server, prefix: &str, n: usize) -> Vec<u16> {
    let posts = (0..n).map(|i| {
        let spec = small_acc(&format!("{prefix}{i}"));
        let client = s.client.clone();
        let url = s.url("/v1/automata");
        tokio::spawn(async move { client.post(url).json(&spec).send().await.unwrap().status().as_u16() })
    });
    let mut statuses = Vec::new();
    for p in posts {
        statuses.push(p.await.unwrap());
    }
    statuses
}

/// A 422 `invalid_spec` of kind `grid_too_large` at `/grid/points`.
#[track_caller]
fn assert_grid_too_large(st: u16, v: &Value) {
    assert_eq!((st, err_code(v)), (422, "invalid_spec"), "{v}");
    assert_eq!(
        (v["error"]["path"].as_str(), v["error"]["kind"].as_str()),
        (Some("/grid/points"), Some("grid_too_large"))
    );
}

fn message(v: &Value) -> &str {
    v["error"]["message"].as_str().unwrap_or("")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn body_size() {
    let synth = TestSynth::default();
    let mut s = start(&synth, |c| c.max_body_bytes = 600).await;
    let spec = small_acc("body");
    let len = serde_json::to_vec(&spec).unwrap().len();
    assert!(len > 600, "the example is {len} bytes");
    let (st, v) = s.post("/v1/automata", &spec).await;
    assert_eq!((st, err_code(&v)), (413, "payload_too_large"), "{v}");
    assert!(message(&v).contains("600 bytes"), "{v}");
    let q = json!({"mode": "dry", "state": [0, 20, 50], "u_nom": [0]});
    let (st, v) = s.post("/v1/automata/nothing/filter", &json!({"queries": vec![q; 100]})).await;
    assert_eq!((st, err_code(&v)), (413, "payload_too_large"), "{v}");
    assert_eq!(s.total_automata().await, 0);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn expression_length_and_depth() {
    let synth = TestSynth::default();
    let mut s = start(&synth, |c| {
        c.spec_limits.expr.max_len = 60;
        c.spec_limits.expr.max_depth = 6;
    })
    .await;
    let mut long = small_acc("long");
    let cbf = format!("d - 1.8*v{}", " + 0*p".repeat(10));
    assert!(cbf.len() > 60);
    long["modes"][1]["cbf"] = json!(cbf);
    let (st, v) = s.post("/v1/automata", &long).await;
    assert_eq!((st, err_code(&v)), (422, "invalid_spec"), "{v}");
    assert_eq!(v["error"]["path"], "/modes/1/cbf", "{v}");
    assert!(message(&v).contains("longer than 60 characters"), "{v}");

    let mut deep = small_acc("deep");
    deep["modes"][0]["cbf"] = json!("((((((((d))))))))");
    let (st, v) = s.post("/v1/automata", &deep).await;
    assert_eq!((st, err_code(&v)), (422, "invalid_spec"), "{v}");
    assert_eq!(v["error"]["path"], "/modes/0/cbf", "{v}");
    assert!(message(&v).contains("deeper than 6 levels"), "{v}");

    // Within the limits, the same expressions are fine.
    let mut ok = small_acc("shallow");
    ok["modes"][0]["cbf"] = json!("((d - 1.8*v))");
    let (st, v) = s.post("/v1/automata", &ok).await;
    assert_eq!(st, 202, "{v}");
    assert_eq!(s.total_automata().await, 1, "refused specs are not stored");
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grid_points_per_grid_and_per_automaton() {
    let synth = TestSynth::default();
    let mut s = start(&synth, |c| c.spec_limits.max_grid_points = 7000).await;
    // 16 x 21 x 21 = 7056 points.
    let (st, v) = s.post("/v1/automata", &small_acc("grid")).await;
    assert_grid_too_large(st, &v);
    assert!(message(&v).contains("7056 points") && message(&v).contains("limit of 7000"), "{v}");
    let mut smaller = small_acc("grid");
    smaller["grid"]["points"] = json!([16, 21, 20]);
    let (st, v) = s.post("/v1/automata", &smaller).await;
    assert_eq!(st, 202, "6720 points fit: {v}");
    s.shutdown().await;

    // ACC stores 10 grids (2 modes x 3 + 1 transition x 4): 70,560 points at 16 x 21 x 21.
    let mut s = start(&synth, |c| c.spec_limits.max_total_points = 70_000).await;
    let (st, v) = s.post("/v1/automata", &small_acc("total")).await;
    assert_grid_too_large(st, &v);
    assert!(message(&v).contains("store 10 grids of 7056 points") && message(&v).contains("70000"), "{v}");
    assert_eq!(s.total_automata().await, 0);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batch_size() {
    let synth = TestSynth::default();
    let mut s = start(&synth, |c| c.max_batch = 3).await;
    let (id, job) = s.submit(&small_acc("batch")).await;
    assert_eq!(s.wait_job(&job, &["succeeded", "failed"]).await["status"], "succeeded");
    let q = json!({"mode": "dry", "state": [20, 22.5, 60], "u_nom": [3000]});
    let (st, v) = s.post(&format!("/v1/automata/{id}/filter/batch"), &json!({"queries": vec![q.clone(); 3]})).await;
    assert_eq!(st, 200, "{v}");
    assert_eq!(v["results"].as_array().map(Vec::len), Some(3), "{v}");
    let (st, v) = s.post(&format!("/v1/automata/{id}/filter/batch"), &json!({"queries": vec![q; 4]})).await;
    assert_eq!((st, err_code(&v)), (413, "batch_too_large"), "{v}");
    assert_eq!(v["error"]["path"], "/queries");
    assert!(message(&v).contains("at most 3 queries, this one has 4"), "{v}");
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queued_jobs_are_refused_before_they_are_stored_and_running_jobs_are_the_workers() {
    let synth = TestSynth::default();
    let mut s = start(&synth, |c| c.max_queued_jobs = 2).await;
    // One worker: the first job runs, the next two wait, and the queue is full.
    let (_, running) = s.submit(&small_acc("gate-0")).await;
    s.wait_job(&running, &["running"]).await;
    let (_, q1) = s.submit(&small_acc("gate-1")).await;
    let (_, q2) = s.submit(&small_acc("gate-2")).await;
    let (_, health) = s.get("/healthz").await;
    assert_eq!((health["workers"].as_u64(), health["jobs_running_here"].as_u64()), (Some(1), Some(1)), "{health}");
    for j in [&q1, &q2] {
        assert_eq!(s.get(&format!("/v1/jobs/{j}")).await.1["status"], "queued", "one worker runs one job");
    }

    let (st, h, v) = s.post_full("/v1/automata", &small_acc("gate-3")).await;
    assert_eq!((st, err_code(&v)), (429, "too_many_jobs"), "{v}");
    assert_eq!(h.get("retry-after").and_then(|v| v.to_str().ok()), Some("5"));
    assert!(message(&v).contains("2 jobs") && message(&v).contains("not stored"), "{v}");
    assert_eq!(s.total_automata().await, 3, "the refused spec was not stored");

    // A spec already queued adds nothing and is still answered.
    let (st, v) = s.post("/v1/automata", &small_acc("gate-1")).await;
    assert_eq!((st, v["job_id"].as_str()), (200, Some(q1.as_str())), "{v}");

    // Concurrent POSTs cannot overshoot: none of eight fits into the full queue.
    let statuses = concurrent_posts(&s, "gate-c", 8).await;
    assert!(statuses.iter().all(|&st| st == 429), "{statuses:?}");
    assert_eq!(s.total_automata().await, 3);

    // Once the queue drains, new specs are taken again.
    synth.gate.store(true, Ordering::SeqCst);
    for j in [&running, &q1, &q2] {
        assert_eq!(s.wait_job(j, &["succeeded", "failed"]).await["status"], "succeeded");
    }
    let (_, later) = s.submit(&small_acc("gate-3")).await;
    assert_eq!(s.wait_job(&later, &["succeeded", "failed"]).await["status"], "succeeded");

    // With room for one, of concurrent POSTs exactly one is taken.
    synth.gate.store(false, Ordering::SeqCst);
    let (_, blocker) = s.submit(&small_acc("gate-b")).await;
    s.wait_job(&blocker, &["running"]).await;
    let (_, _) = s.submit(&small_acc("gate-q")).await;
    let mut statuses = concurrent_posts(&s, "gate-r", 6).await;
    statuses.sort();
    assert_eq!(statuses, vec![202, 429, 429, 429, 429, 429]);
    synth.gate.store(true, Ordering::SeqCst);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_over_its_time_fails_with_time_limit() {
    let synth = TestSynth::default();
    let mut s = start(&synth, |c| c.jobs.max_job_time = Some(Duration::from_millis(1500))).await;
    let (id, job) = s.submit(&small_acc("slow-forever")).await;
    let done = s.wait_job(&job, &["succeeded", "failed", "cancelled"]).await;
    assert_eq!(done["status"], "failed", "{done}");
    let error = done["error"].as_str().unwrap();
    assert!(error.starts_with("time_limit: "), "{error}");
    assert!(error.contains("limit of 1.5 s") && error.contains("--max-job-secs"), "{error}");
    assert!(done["elapsed_seconds"].as_f64().unwrap() >= 1.5, "{done}");
    let (st, v) = s.get(&format!("/v1/automata/{id}/grids")).await;
    assert_eq!((st, err_code(&v)), (409, "not_ready"), "{v}");
    assert!(message(&v).contains("time_limit"), "{v}");

    // A job within the limit is untouched, and the worker is free again.
    let (_, quick) = s.submit(&small_acc("quick")).await;
    assert_eq!(s.wait_job(&quick, &["succeeded", "failed"]).await["status"], "succeeded");
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_flags_and_environment_of_serve_set_the_limits() {
    use hycbf_testkit::server::ServerProcess;
    use reqwest::Method;
    let s = ServerProcess::start(
        common::BIN,
        &["--max-expr-len", "30", "--max-grid-points", "7000", "--max-queued-jobs", "1"],
        &[("HYCBF_MAX_BODY_BYTES", "3000"), ("HYCBF_MAX_EXPR_DEPTH", "6")],
    )
    .await;
    let post = |spec: Value| {
        let s = &s;
        async move { s.call(Method::POST, "/v1/automata", None, Some(&spec)).await }
    };
    let (st, _, v) = post(small_acc("flags")).await;
    assert_eq!((st, v["error"]["kind"].as_str()), (422, Some("grid_too_large")), "{v}");
    let mut spec = small_acc("flags");
    spec["grid"]["points"] = json!([10, 10, 10]);
    spec["modes"][0]["cbf"] = json!("d - 1.8*v + 0*p + 0*p + 0*p + 0*p");
    let (st, _, v) = post(spec.clone()).await;
    assert_eq!((st, v["error"]["path"].as_str()), (422, Some("/modes/0/cbf")), "{v}");
    assert!(message(&v).contains("longer than 30"), "{v}");
    spec["modes"][0]["cbf"] = json!("(((((((d)))))))");
    let (st, _, v) = post(spec.clone()).await;
    assert!(st == 422 && message(&v).contains("deeper than 6"), "{v}");
    spec["description"] = json!("x".repeat(3000));
    let (st, _, v) = post(spec.clone()).await;
    assert_eq!((st, err_code(&v)), (413, "payload_too_large"), "{v}");
    assert!(message(&v).contains("3000 bytes"), "{v}");
    drop(s);

    let (status, err) = hycbf_testkit::server::serve_refused(common::BIN, &["--max-queued-jobs", "0"], &[]);
    assert!(!status.success());
    assert!(err.contains("--max-queued-jobs"), "{err}");
}
