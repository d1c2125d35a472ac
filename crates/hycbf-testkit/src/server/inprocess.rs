//! An in-process server for tests: `service::run` on a random loopback port and a temporary SQLite
//! file or a given store ([`crate::db::TestDb`]), with an injected synthesizer ([`TestSynth`]) for jobs whose timing matters and request
//! helpers that answer status and JSON (or text).
//!
//! Owns: only the test scaffolding around the library's own service (its configuration for a busy
//! test machine, start-up, graceful shutdown, requests). It must not replace any part of the
//! service: tests that need the `hycbf serve` process itself use [`super::process::ServerProcess`].

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hycbf::jobs::{JobConfig, Synthesizer};
use hycbf::service::{self, ServiceConfig, ServiceError};
use hycbf::store::StoreLocation;
use hycbf::synthesis::{synthesize_with, SynthesisError, SynthesisProgress};
use serde_json::Value;

/// What the injected synthesizer does, by spec name prefix:
/// `gate-` waits for `gate` then synthesises; `slow-` reports progress until cancelled;
/// `panic-` panics; anything else synthesises at once. `calls` counts every run.
#[derive(Clone, Default)]
pub struct TestSynth {
    pub gate: Arc<AtomicBool>,
    pub calls: Arc<AtomicUsize>,
}

impl TestSynth {
    pub fn synthesizer(&self) -> Synthesizer {
        let me = self.clone();
        Arc::new(move |aut, runner, progress: &(dyn Fn(&SynthesisProgress) + Sync), cancel: &AtomicBool| {
            me.calls.fetch_add(1, Ordering::SeqCst);
            let wait_until = |done: &dyn Fn() -> bool| -> Result<(), SynthesisError> {
                let mut step = 0;
                while !done() {
                    if cancel.load(Ordering::SeqCst) {
                        return Err(SynthesisError::Cancelled);
                    }
                    step += 1;
                    progress(&SynthesisProgress {
                        fraction: (step as f64 / 1000.0).min(0.99),
                        stage: "waiting".into(),
                        step,
                        residual: None,
                    });
                    std::thread::sleep(Duration::from_millis(10));
                }
                Ok(())
            };
            if aut.name.starts_with("panic-") {
                panic!("deliberate test panic in {}", aut.name);
            } else if aut.name.starts_with("gate-") {
                wait_until(&|| me.gate.load(Ordering::SeqCst))?;
            } else if aut.name.starts_with("slow-") {
                wait_until(&|| false)?;
            }
            synthesize_with(aut, runner, progress, cancel)
        })
    }
}

/// The tests' configuration on `db`: one worker with two solver threads at normal priority (the
/// test machine is busy), fast heartbeats, no job time limit, a 5 s shutdown grace.
pub fn test_config(db: impl Into<StoreLocation>, synth: &TestSynth) -> ServiceConfig {
    let mut c = ServiceConfig::new(db);
    c.jobs = JobConfig {
        workers: 1,
        solver_threads: 2,
        solver_priority: hycbf::jobs::SolverPriority::Normal,
        synthesizer: synth.synthesizer(),
        heartbeat: Duration::from_millis(200),
        stale_after: Duration::from_secs(2),
        checkpoint_every: hycbf::jobs::DEFAULT_CHECKPOINT_EVERY,
        poll: Duration::from_millis(100),
        max_attempts: 5,
        max_job_time: None,
    };
    c.shutdown_grace = Duration::from_secs(5);
    c
}

/// A running in-process server; `shutdown` stops it gracefully (dropping it leaves the task to
/// the runtime).
pub struct Server {
    pub base: String,
    pub client: reqwest::Client,
    pub db: StoreLocation,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    handle: Option<tokio::task::JoinHandle<Result<(), ServiceError>>>,
    _dir: Option<tempfile::TempDir>,
}

impl Server {
    /// Starts on a fresh database with [`test_config`] changed by `configure`.
    pub async fn start(synth: &TestSynth, configure: impl FnOnce(&mut ServiceConfig)) -> Server {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("hycbf.db");
        let mut s = Server::start_on(&db, synth, configure).await;
        s._dir = Some(dir);
        s
    }

    /// Starts on the test's store (kept by the caller) with [`test_config`] changed by `configure`.
    pub async fn start_in(
        db: &crate::db::TestDb,
        synth: &TestSynth,
        configure: impl FnOnce(&mut ServiceConfig),
    ) -> Server {
        Server::start_on(db.location(), synth, configure).await
    }

    /// Starts on `db` (kept by the caller) and waits until `/healthz` answers 200.
    pub async fn start_on(
        db: impl Into<StoreLocation>,
        synth: &TestSynth,
        configure: impl FnOnce(&mut ServiceConfig),
    ) -> Server {
        let db: StoreLocation = db.into();
        let mut config = test_config(&db, synth);
        configure(&mut config);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let handle = tokio::spawn(service::run(config, listener, async move {
            let _ = rx.await;
        }));
        let client = reqwest::Client::new();
        // Wait until the store is open and the router answers.
        let started = Instant::now();
        while client.get(format!("{base}/healthz")).send().await.map(|r| r.status() != 200).unwrap_or(true) {
            assert!(started.elapsed() < Duration::from_secs(20), "the server did not come up");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        Server { base, client, db, stop: Some(tx), handle: Some(handle), _dir: None }
    }

    /// Shuts down gracefully and waits for `run` to return.
    pub async fn shutdown(&mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(h) = self.handle.take() {
            h.await.unwrap().unwrap();
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// GET: status and JSON body (Null if it is not JSON).
    pub async fn get(&self, path: &str) -> (u16, Value) {
        let r = self.client.get(self.url(path)).send().await.unwrap();
        let status = r.status().as_u16();
        let body = r.bytes().await.unwrap();
        (status, serde_json::from_slice(&body).unwrap_or(Value::Null))
    }

    /// POST of a JSON body: status, headers and JSON body (Null if it is not JSON).
    pub async fn post_full(&self, path: &str, body: &Value) -> (u16, reqwest::header::HeaderMap, Value) {
        let r = self.client.post(self.url(path)).json(body).send().await.unwrap();
        let status = r.status().as_u16();
        let headers = r.headers().clone();
        (status, headers, r.json().await.unwrap_or(Value::Null))
    }

    /// POST of a JSON body: status and JSON body (Null if it is not JSON).
    pub async fn post(&self, path: &str, body: &Value) -> (u16, Value) {
        let (s, _, v) = self.post_full(path, body).await;
        (s, v)
    }

    /// POST of raw bytes with an optional content type: status and JSON body.
    pub async fn post_raw(&self, path: &str, content_type: Option<&str>, body: Vec<u8>) -> (u16, Value) {
        let mut req = self.client.post(self.url(path)).body(body);
        if let Some(ct) = content_type {
            req = req.header("content-type", ct);
        }
        let r = req.send().await.unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    pub async fn delete(&self, path: &str) -> (u16, Value) {
        let r = self.client.delete(self.url(path)).send().await.unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    /// GET: status, content type and body text.
    pub async fn get_text(&self, path: &str) -> (u16, String, String) {
        text_of(self.client.get(self.url(path)).send().await.unwrap()).await
    }

    /// POST of a JSON body: status, content type and body text.
    pub async fn post_text(&self, path: &str, body: &Value) -> (u16, String, String) {
        text_of(self.client.post(self.url(path)).json(body).send().await.unwrap()).await
    }

    /// Polls a job until its status is one of `until`.
    pub async fn wait_job(&self, job_id: &str, until: &[&str]) -> Value {
        let started = Instant::now();
        loop {
            let (s, job) = self.get(&format!("/v1/jobs/{job_id}")).await;
            assert_eq!(s, 200, "{job}");
            if until.contains(&job["status"].as_str().unwrap()) {
                return job;
            }
            assert!(started.elapsed() < Duration::from_secs(120), "job {job_id} stuck: {job}");
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
    }

    /// POSTs a spec expecting 202 (a new job); returns (automaton id, job id).
    pub async fn submit(&self, spec: &Value) -> (String, String) {
        let (s, sub) = self.post("/v1/automata", spec).await;
        assert_eq!(s, 202, "{sub}");
        (sub["id"].as_str().unwrap().to_string(), sub["job_id"].as_str().unwrap().to_string())
    }

    /// POSTs a spec and waits for its job to succeed; returns (automaton id, job id).
    pub async fn synthesised(&self, spec: &Value) -> (String, String) {
        let (s, sub) = self.post("/v1/automata", spec).await;
        assert!(s == 202 || s == 200, "{s} {sub}");
        let id = sub["id"].as_str().unwrap().to_string();
        let job = sub["job_id"].as_str().unwrap().to_string();
        let done = self.wait_job(&job, &["succeeded", "failed", "cancelled"]).await;
        assert_eq!(done["status"], "succeeded", "{done}");
        (id, job)
    }

    /// How many automata the store holds (`total` of the listing).
    pub async fn total_automata(&self) -> i64 {
        self.get("/v1/automata").await.1["total"].as_i64().unwrap()
    }
}

async fn text_of(r: reqwest::Response) -> (u16, String, String) {
    let status = r.status().as_u16();
    let ct = r.headers().get("content-type").map(|v| v.to_str().unwrap().to_string()).unwrap_or_default();
    (status, ct, r.text().await.unwrap())
}
