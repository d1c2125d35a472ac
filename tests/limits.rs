//! Every configurable limit of the service, each set small so that it is hit fast: body size,
//! expression length and depth, grid points per grid and per automaton, batch size, queued jobs,
//! running jobs and job time. Most run against an in-process server on a random port (the pattern
//! of tests/api.rs) with an injected synthesizer for jobs whose timing matters; the last test
//! checks that the flags and environment variables of `hycbf serve` reach the same limits.

mod common;

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hycbf::jobs::{JobConfig, Synthesizer};
use hycbf::service::{self, ServiceConfig, ServiceError};
use hycbf::synthesis::{synthesize, SynthesisError, SynthesisProgress};
use serde_json::{json, Value};

use common::{err_code, small_acc};

/// By spec name prefix: `gate-` waits for the gate, `slow-` runs until cancelled, anything else
/// synthesises at once.
#[derive(Clone, Default)]
struct TestSynth {
    gate: Arc<AtomicBool>,
}

impl TestSynth {
    fn synthesizer(&self) -> Synthesizer {
        let gate = self.gate.clone();
        Arc::new(move |aut, progress: &(dyn Fn(&SynthesisProgress) + Sync), cancel: &AtomicBool| {
            let forever = aut.name.starts_with("slow-");
            if forever || aut.name.starts_with("gate-") {
                let mut step = 0;
                while forever || !gate.load(Ordering::SeqCst) {
                    if cancel.load(Ordering::SeqCst) {
                        return Err(SynthesisError::Cancelled);
                    }
                    step += 1;
                    let p = SynthesisProgress { fraction: 0.5, stage: "waiting".into(), step, residual: None };
                    progress(&p);
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
            synthesize(aut, progress, cancel)
        })
    }
}

struct Server {
    base: String,
    client: reqwest::Client,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    handle: Option<tokio::task::JoinHandle<Result<(), ServiceError>>>,
    _dir: tempfile::TempDir,
}

fn test_config(db: &Path, synth: &TestSynth) -> ServiceConfig {
    let mut c = ServiceConfig::new(db.to_path_buf());
    c.jobs = JobConfig {
        workers: 1,
        solver_threads: 2,
        solver_priority: hycbf::jobs::SolverPriority::Normal,
        synthesizer: synth.synthesizer(),
        heartbeat: Duration::from_millis(100),
        stale_after: Duration::from_secs(2),
        poll: Duration::from_millis(100),
        ..JobConfig::default()
    };
    c.shutdown_grace = Duration::from_secs(5);
    c
}

impl Server {
    async fn start(synth: &TestSynth, configure: impl FnOnce(&mut ServiceConfig)) -> Server {
        let dir = tempfile::tempdir().unwrap();
        let mut config = test_config(&dir.path().join("hycbf.db"), synth);
        configure(&mut config);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let handle = tokio::spawn(service::run(config, listener, async move {
            let _ = rx.await;
        }));
        let client = reqwest::Client::builder().timeout(Duration::from_secs(60)).build().unwrap();
        let started = Instant::now();
        while client.get(format!("{base}/healthz")).send().await.map(|r| r.status() != 200).unwrap_or(true) {
            assert!(started.elapsed() < Duration::from_secs(20), "the server did not come up");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        Server { base, client, stop: Some(tx), handle: Some(handle), _dir: dir }
    }

    async fn shutdown(&mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(h) = self.handle.take() {
            h.await.unwrap().unwrap();
        }
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn get(&self, path: &str) -> (u16, Value) {
        let r = self.client.get(self.url(path)).send().await.unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    async fn post_full(&self, path: &str, body: &Value) -> (u16, reqwest::header::HeaderMap, Value) {
        let r = self.client.post(self.url(path)).json(body).send().await.unwrap();
        let status = r.status().as_u16();
        let headers = r.headers().clone();
        (status, headers, r.json().await.unwrap_or(Value::Null))
    }

    async fn post(&self, path: &str, body: &Value) -> (u16, Value) {
        let (s, _, v) = self.post_full(path, body).await;
        (s, v)
    }

    async fn wait_job(&self, job_id: &str, until: &[&str]) -> Value {
        let started = Instant::now();
        loop {
            let (s, job) = self.get(&format!("/v1/jobs/{job_id}")).await;
            assert_eq!(s, 200, "{job}");
            if until.contains(&job["status"].as_str().unwrap()) {
                return job;
            }
            assert!(started.elapsed() < Duration::from_secs(120), "job {job_id} stuck: {job}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// POSTs a spec expecting 202; returns (automaton id, job id).
    async fn submit(&self, spec: &Value) -> (String, String) {
        let (s, sub) = self.post("/v1/automata", spec).await;
        assert_eq!(s, 202, "{sub}");
        (sub["id"].as_str().unwrap().to_string(), sub["job_id"].as_str().unwrap().to_string())
    }

    async fn total_automata(&self) -> i64 {
        self.get("/v1/automata").await.1["total"].as_i64().unwrap()
    }
}

fn message(v: &Value) -> &str {
    v["error"]["message"].as_str().unwrap_or("")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn body_size() {
    let synth = TestSynth::default();
    let mut s = Server::start(&synth, |c| c.max_body_bytes = 600).await;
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
    let mut s = Server::start(&synth, |c| {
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
    let mut s = Server::start(&synth, |c| c.spec_limits.max_grid_points = 7000).await;
    // 16 x 21 x 21 = 7056 points.
    let (st, v) = s.post("/v1/automata", &small_acc("grid")).await;
    assert_eq!((st, err_code(&v)), (422, "invalid_spec"), "{v}");
    assert_eq!(
        (v["error"]["path"].as_str(), v["error"]["kind"].as_str()),
        (Some("/grid/points"), Some("grid_too_large"))
    );
    assert!(message(&v).contains("7056 points") && message(&v).contains("limit of 7000"), "{v}");
    let mut smaller = small_acc("grid");
    smaller["grid"]["points"] = json!([16, 21, 20]);
    let (st, v) = s.post("/v1/automata", &smaller).await;
    assert_eq!(st, 202, "6720 points fit: {v}");
    s.shutdown().await;

    // ACC stores 10 grids (2 modes x 3 + 1 transition x 4): 70,560 points at 16 x 21 x 21.
    let mut s = Server::start(&synth, |c| c.spec_limits.max_total_points = 70_000).await;
    let (st, v) = s.post("/v1/automata", &small_acc("total")).await;
    assert_eq!((st, err_code(&v)), (422, "invalid_spec"), "{v}");
    assert_eq!(
        (v["error"]["path"].as_str(), v["error"]["kind"].as_str()),
        (Some("/grid/points"), Some("grid_too_large"))
    );
    assert!(message(&v).contains("store 10 grids of 7056 points") && message(&v).contains("70000"), "{v}");
    assert_eq!(s.total_automata().await, 0);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batch_size() {
    let synth = TestSynth::default();
    let mut s = Server::start(&synth, |c| c.max_batch = 3).await;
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
    let mut s = Server::start(&synth, |c| c.max_queued_jobs = 2).await;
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
    let posts = (0..8).map(|i| {
        let spec = small_acc(&format!("gate-c{i}"));
        let client = s.client.clone();
        let url = s.url("/v1/automata");
        tokio::spawn(async move { client.post(url).json(&spec).send().await.unwrap().status().as_u16() })
    });
    let mut statuses = Vec::new();
    for p in posts {
        statuses.push(p.await.unwrap());
    }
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
    let posts = (0..6).map(|i| {
        let spec = small_acc(&format!("gate-r{i}"));
        let client = s.client.clone();
        let url = s.url("/v1/automata");
        tokio::spawn(async move { client.post(url).json(&spec).send().await.unwrap().status().as_u16() })
    });
    let mut statuses = Vec::new();
    for p in posts {
        statuses.push(p.await.unwrap());
    }
    statuses.sort();
    assert_eq!(statuses, vec![202, 429, 429, 429, 429, 429]);
    synth.gate.store(true, Ordering::SeqCst);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_over_its_time_fails_with_time_limit() {
    let synth = TestSynth::default();
    let mut s = Server::start(&synth, |c| c.jobs.max_job_time = Some(Duration::from_millis(1500))).await;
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
    use common::ServerProcess;
    use reqwest::Method;
    let s = ServerProcess::start(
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

    let (status, err) = common::serve_refused(&["--max-queued-jobs", "0"], &[]);
    assert!(!status.success());
    assert!(err.contains("--max-queued-jobs"), "{err}");
}
