//! A real `hycbf serve` process for tests: the built binary on a random port and a temporary
//! SQLite file, its stderr captured, killed when dropped. Tests that need the process itself
//! (its exit code, its log, its memory) use this; the rest use the in-process server of
//! tests/api.rs.

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

pub const BIN: &str = env!("CARGO_BIN_EXE_hycbf");
pub const ACC: &str = include_str!("../../api/examples/acc.json");

/// The ACC example on a 16 x 21 x 21 grid with a 5 s horizon.
pub fn small_acc(name: &str) -> Value {
    let mut v: Value = serde_json::from_str(ACC).unwrap();
    v["name"] = json!(name);
    v["grid"]["points"] = json!([16, 21, 21]);
    v["solver"]["horizon"] = json!(5);
    v
}

/// A `hycbf serve` child process.
pub struct ServerProcess {
    pub base: String,
    pub client: reqwest::Client,
    pub db: PathBuf,
    child: Child,
    stderr: Arc<Mutex<String>>,
    _dir: Option<tempfile::TempDir>,
}

/// The command for `hycbf --db DB serve ARGS`, with every HYCBF_ variable of the test's own
/// environment removed and `envs` set.
pub fn serve_command(db: &Path, args: &[&str], envs: &[(&str, &str)]) -> Command {
    let mut cmd = Command::new(BIN);
    for (k, _) in std::env::vars() {
        if k.starts_with("HYCBF_") {
            cmd.env_remove(k);
        }
    }
    cmd.arg("--db").arg(db).arg("serve");
    if !args.contains(&"--addr") {
        cmd.args(["--addr", "127.0.0.1:0"]);
    }
    // Normal priority: the test machine is busy, and SCHED_IDLE solver threads could stall there.
    cmd.args(["--workers", "1", "--solver-threads", "2", "--solver-priority", "normal"]);
    cmd.args(args);
    for (k, v) in envs {
        cmd.env(k, v);
    }
    cmd
}

/// Runs `hycbf serve` expecting it to refuse to start: its exit status and stderr (killed and
/// reported as a failure if it is still running after 30 s).
pub fn serve_refused(args: &[&str], envs: &[(&str, &str)]) -> (ExitStatus, String) {
    let dir = tempfile::tempdir().unwrap();
    let mut child = serve_command(&dir.path().join("hycbf.db"), args, envs)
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
    /// Starts the server on a fresh database and waits until `/healthz` answers 200.
    pub async fn start(args: &[&str], envs: &[(&str, &str)]) -> ServerProcess {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("hycbf.db");
        let mut s = ServerProcess::start_on(&db, args, envs).await;
        s._dir = Some(dir);
        s
    }

    pub async fn start_on(db: &Path, args: &[&str], envs: &[(&str, &str)]) -> ServerProcess {
        let mut child = serve_command(db, args, envs)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the binary starts");
        let stderr = Arc::new(Mutex::new(String::new()));
        {
            let sink = stderr.clone();
            let mut pipe = child.stderr.take().unwrap();
            std::thread::spawn(move || {
                let mut buf = [0u8; 8192];
                while let Ok(n) = pipe.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    sink.lock().unwrap().push_str(&String::from_utf8_lossy(&buf[..n]));
                }
            });
        }
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        {
            let pipe = child.stdout.take().unwrap();
            std::thread::spawn(move || {
                for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                    if let Some(addr) = line.strip_prefix("hycbf listening on http://") {
                        let _ = tx.send(addr.replace("0.0.0.0", "127.0.0.1"));
                    }
                }
            });
        }
        let addr = match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(a) => a,
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("the server did not start: {}", stderr.lock().unwrap());
            }
        };
        let base = format!("http://{addr}");
        let client = reqwest::Client::builder().timeout(Duration::from_secs(30)).build().unwrap();
        let started = Instant::now();
        while client.get(format!("{base}/healthz")).send().await.map(|r| r.status() != 200).unwrap_or(true) {
            assert!(started.elapsed() < Duration::from_secs(30), "the server did not come up");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let s = ServerProcess { base, client, db: db.to_path_buf(), child, stderr, _dir: None };
        // The start-up log ends with `hycbf serving` (absent only when the log level hides it).
        s.wait_log("hycbf serving", Duration::from_secs(5)).await;
        s
    }

    /// Waits (at most `timeout`) until the server's stderr contains `needle`; true if it did.
    pub async fn wait_log(&self, needle: &str, timeout: Duration) -> bool {
        let started = Instant::now();
        while !self.stderr.lock().unwrap().contains(needle) {
            if started.elapsed() > timeout {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        true
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// Everything the server wrote to stderr so far.
    pub fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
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

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn err_code(v: &Value) -> &str {
    v["error"]["code"].as_str().unwrap_or("")
}
