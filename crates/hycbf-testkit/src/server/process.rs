//! A `hycbf serve` process for integration tests: the harness of [`super::child`] with the tests'
//! settings, and the HTTP helpers the tests call it with.
//!
//! Owns: the tests' command line (every `HYCBF_` variable of the test's own environment removed,
//! one worker, two solver threads at normal priority: the test machine is busy, and `SCHED_IDLE`
//! solver threads could stall there), the start-up wait (the address, `/healthz`, then the
//! `hycbf serving` log line), a `reqwest` client, and a server that must refuse to start. Tests
//! that need the process itself (its exit code, its log, its memory) use this; the rest use the
//! in-process server of [`super::inprocess`]. It must not hide a failure: a server that does not
//! come up panics with its standard error.

use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::process::{ExitStatus, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use super::child::{ChildServer, Serve};

/// A `hycbf serve` child process on its own database.
pub struct ServerProcess {
    pub base: String,
    pub client: reqwest::Client,
    pub db: PathBuf,
    server: ChildServer,
}

/// The tests' `hycbf serve`: `bin --db DB serve ARGS` with every HYCBF_ variable of the test's own
/// environment removed and `envs` set.
fn test_serve(bin: &Path, args: &[&str], envs: &[(&str, &str)]) -> Serve {
    let mut serve = Serve::new(bin).clear_hycbf_env();
    // The tests' defaults, unless the caller gives the flag itself (clap refuses a flag twice).
    for (flag, value) in [("--workers", "1"), ("--solver-threads", "2"), ("--solver-priority", "normal")] {
        if !args.contains(&flag) {
            serve = serve.args([flag, value]);
        }
    }
    serve = serve.args(args);
    for (k, v) in envs {
        serve = serve.env(k, v);
    }
    serve
}

/// Runs `bin serve ARGS` expecting it to refuse to start: its exit status and stderr (killed and
/// reported as a failure if it is still running after 30 s).
pub fn serve_refused(bin: impl AsRef<Path>, args: &[&str], envs: &[(&str, &str)]) -> (ExitStatus, String) {
    let dir = tempfile::tempdir().unwrap();
    let mut child = test_serve(bin.as_ref(), args, envs)
        .command(&dir.path().join("hycbf.db"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut err = String::new();
            child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
            return (status, err);
        }
        if started.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("hycbf serve {args:?} did not exit: it should have refused to start");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

impl ServerProcess {
    /// Starts `bin serve` on a fresh temporary database and waits until `/healthz` answers 200.
    pub async fn start(bin: impl AsRef<Path>, args: &[&str], envs: &[(&str, &str)]) -> ServerProcess {
        ServerProcess::up(test_serve(bin.as_ref(), args, envs)).await
    }

    /// The same on `db`, which the caller keeps.
    pub async fn start_on(bin: impl AsRef<Path>, db: &Path, args: &[&str], envs: &[(&str, &str)]) -> ServerProcess {
        ServerProcess::up(test_serve(bin.as_ref(), args, envs).db(db)).await
    }

    async fn up(serve: Serve) -> ServerProcess {
        let server = serve.startup_timeout(Duration::from_secs(30)).spawn().unwrap_or_else(|e| panic!("{e}"));
        if let Err(e) = server.wait_healthy(Duration::from_secs(30)).await {
            panic!("{e}");
        }
        let client = reqwest::Client::builder().timeout(Duration::from_secs(30)).build().unwrap();
        let s = ServerProcess { base: server.base(), client, db: server.db().to_path_buf(), server };
        // The start-up log ends with `hycbf serving` (absent only when the log level hides it).
        s.wait_log("hycbf serving", Duration::from_secs(5)).await;
        s
    }

    /// Waits (at most `timeout`) until the server's stderr contains `needle`; true if it did.
    pub async fn wait_log(&self, needle: &str, timeout: Duration) -> bool {
        self.server.wait_log(needle, timeout).await
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// Everything the server wrote to stderr so far.
    pub fn stderr(&self) -> String {
        self.server.stderr()
    }

    pub fn pid(&self) -> u32 {
        self.server.pid()
    }

    /// The server's resident memory in KiB (`VmRSS` of /proc/PID/status).
    pub fn rss_kib(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.pid())).unwrap();
        let line = status.lines().find(|l| l.starts_with("VmRSS:")).expect("VmRSS in /proc/PID/status");
        line.split_whitespace().nth(1).unwrap().parse().unwrap()
    }

    /// A request with an optional bearer key; (status, headers, JSON body or Null).
    pub async fn call(
        &self,
        method: reqwest::Method,
        path: &str,
        key: Option<&str>,
        body: Option<&Value>,
    ) -> (u16, reqwest::header::HeaderMap, Value) {
        let mut req = self.client.request(method, self.url(path));
        if let Some(k) = key {
            req = req.bearer_auth(k);
        }
        if let Some(b) = body {
            req = req.json(b);
        }
        let r = req.send().await.unwrap();
        let status = r.status().as_u16();
        let headers = r.headers().clone();
        let bytes = r.bytes().await.unwrap();
        (status, headers, serde_json::from_slice(&bytes).unwrap_or(Value::Null))
    }

    /// POSTs a spec with `key` and waits for its job to succeed; returns the automaton id.
    pub async fn synthesised(&self, spec: &Value, key: Option<&str>) -> String {
        let (s, _, sub) = self.call(reqwest::Method::POST, "/v1/automata", key, Some(spec)).await;
        assert!(s == 202 || s == 200, "{s} {sub}");
        let id = sub["id"].as_str().unwrap().to_string();
        let job = sub["job_id"].as_str().unwrap().to_string();
        let started = Instant::now();
        loop {
            let (s, _, j) = self.call(reqwest::Method::GET, &format!("/v1/jobs/{job}"), key, None).await;
            assert_eq!(s, 200, "{j}");
            match j["status"].as_str().unwrap() {
                "succeeded" => return id,
                "failed" | "cancelled" => panic!("job {job} ended: {j}"),
                _ => {}
            }
            assert!(started.elapsed() < Duration::from_secs(180), "job {job} stuck: {j}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

/// The wire error code of an error answer (`""` when there is none).
pub fn err_code(v: &Value) -> &str {
    v["error"]["code"].as_str().unwrap_or("")
}
