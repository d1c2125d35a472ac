//! `hycbf soak`: a long `/filter` load with synthesis jobs running beside it, and a verdict.
//!
//! Owns: the soak scenario against a server it starts itself (a child `hycbf serve` of this very
//! binary on a temporary database) or one given by `--url`: (1) synthesise the spec and wait for
//! it; (2) an idle baseline of `/filter` load alone; (3) the soak, the same load while a driver
//! keeps a few distinct synthesis jobs queued or running and deletes the finished ones, reporting
//! per-window percentiles and the server's resident memory sampled from `/metrics`; (4) the checks
//! (no errors, soak p99 within a factor of the idle p99, resident memory flat after a warm-up) and
//! a non-zero exit when one fails. It reuses the load client of `loadgen`; it must not be used by
//! the server itself, and it must not assert on anything the report does not print.

use std::io::BufRead as _;
use std::net::{SocketAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Args;
use serde::Serialize;
use serde_json::{json, Value};

use crate::loadgen::{loadavg, queries, Conn};

const MIB: f64 = (1u64 << 20) as f64;

#[derive(Debug, Clone, Args)]
pub struct SoakArgs {
    /// The server to soak, `http://HOST:PORT`. Without it the soak starts this binary as a child
    /// `hycbf serve` on a temporary database and stops it at the end.
    #[arg(long, env = "HYCBF_SOAK_URL")]
    pub url: Option<String>,
    /// A read-write API key sent as `Authorization: Bearer KEY` (the soak posts and deletes specs).
    #[arg(long, env = "HYCBF_SOAK_API_KEY")]
    pub api_key: Option<String>,
    /// The spec whose filter is queried; the jobs beside it are finer-grid copies of it.
    #[arg(long, default_value = "api/examples/acc.json")]
    pub spec: PathBuf,
    /// The mode the queries are in (default: the spec's first mode with a transition).
    #[arg(long)]
    pub mode: Option<String>,
    /// Concurrent keep-alive connections for /filter (each with one request in flight).
    #[arg(long, default_value_t = 8)]
    pub connections: usize,
    /// Seconds of /filter load alone, the baseline.
    #[arg(long, default_value_t = 60.0)]
    pub idle_seconds: f64,
    /// Seconds of /filter load with synthesis jobs beside it.
    #[arg(long, default_value_t = 600.0)]
    pub seconds: f64,
    /// Length of one report window of the soak, in seconds.
    #[arg(long, default_value_t = 60.0)]
    pub window_seconds: f64,
    /// Seconds between two samples of the server's resident memory.
    #[arg(long, default_value_t = 10.0)]
    pub sample_seconds: f64,
    /// Seconds into the soak after which memory must stay flat (the first sample at or after it
    /// is the start of the memory check).
    #[arg(long, default_value_t = 60.0)]
    pub warmup_seconds: f64,
    /// Synthesis jobs kept queued or running beside the load (each a distinct spec).
    #[arg(long, default_value_t = 2)]
    pub jobs_beside: usize,
    /// Points per axis of the jobs beside the load, as a multiple of the spec's (1: the spec's
    /// own grid, many short jobs; 2: eight times the points, a few long ones).
    #[arg(long, default_value_t = 1.0)]
    pub job_scale: f64,
    /// Keep finished jobs' automata in the store instead of deleting them.
    #[arg(long)]
    pub keep_jobs: bool,
    /// The soak's p99 may be at most this multiple of the idle p99.
    #[arg(long, default_value_t = 2.0)]
    pub p99_factor: f64,
    /// Resident memory may grow from the start to the end of the check by this percentage ...
    #[arg(long, default_value_t = 10.0)]
    pub rss_tolerance_pct: f64,
    /// ... or by this many MiB, whichever is larger.
    #[arg(long, default_value_t = 32.0)]
    pub rss_tolerance_mib: f64,
    /// Worker count of the child server (default: its own, cores minus one).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Also write the summary as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

// ---------------------------------------------------------------------------------------------
// The server under test
// ---------------------------------------------------------------------------------------------

/// Where requests go, and the key they carry.
struct Target {
    addr: SocketAddr,
    auth: Option<String>,
}

impl Target {
    fn request(&self, method: &str, path: &str, body: Option<&[u8]>) -> Vec<u8> {
        crate::loadgen::request_with_key(method, self.addr, path, body, self.auth.as_deref())
    }

    /// One request on a fresh connection: (status, body).
    async fn call_raw(&self, method: &str, path: &str, body: Option<&[u8]>) -> Result<(u16, Vec<u8>), String> {
        let mut c = Conn::open(self.addr).await?;
        c.send(&self.request(method, path, body)).await.map_err(|e| format!("{method} {path}: {e}"))
    }

    async fn call(&self, method: &str, path: &str, body: Option<&[u8]>) -> Result<(u16, Value), String> {
        let (status, body) = self.call_raw(method, path, body).await?;
        let v = if body.is_empty() { Value::Null } else { serde_json::from_slice(&body).unwrap_or(Value::Null) };
        Ok((status, v))
    }
}

/// Resolves `http://HOST:PORT[/]` to an address.
fn parse_url(url: &str) -> Result<SocketAddr, String> {
    if url.starts_with("https://") {
        return Err(format!("--url {url}: this client speaks plain HTTP only; give an http:// address"));
    }
    let rest = url.strip_prefix("http://").unwrap_or(url);
    let hostport = rest.split('/').next().unwrap_or("");
    hostport
        .to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| format!("--url {url}: expected http://HOST:PORT, and `{hostport}` does not resolve"))
}

/// A child `hycbf serve` on a temporary database, stopped (SIGTERM, then SIGKILL) when dropped.
struct ChildServer {
    child: std::process::Child,
    dir: PathBuf,
    db: PathBuf,
    addr: SocketAddr,
}

impl ChildServer {
    fn start(workers: Option<usize>) -> Result<ChildServer, String> {
        let exe = std::env::current_exe().map_err(|e| format!("cannot find this binary to start a server: {e}"))?;
        let dir = std::env::temp_dir().join(format!("hycbf-soak-{}-{}", std::process::id(), crate::store::now_ms()));
        std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        let db = dir.join("soak.db");
        let mut cmd = std::process::Command::new(&exe);
        cmd.arg("--db").arg(&db).arg("--log").arg("warn").arg("serve").arg("--addr").arg("127.0.0.1:0");
        if let Some(w) = workers {
            cmd.arg("--workers").arg(w.to_string());
        }
        // The child serves this soak only: no keys, whatever the environment says.
        cmd.env_remove("HYCBF_API_KEYS").env_remove("HYCBF_API_KEYS_FILE").env_remove("HYCBF_ADDR");
        cmd.stdin(std::process::Stdio::null()).stdout(std::process::Stdio::piped());
        let mut child = cmd.spawn().map_err(|e| format!("cannot start {} serve: {e}", exe.display()))?;
        let stdout = child.stdout.take().ok_or("the child server has no stdout")?;
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        std::thread::spawn(move || {
            let mut lines = std::io::BufReader::new(stdout).lines();
            if let Some(Ok(first)) = lines.next() {
                let _ = tx.send(first);
            }
            // Keep the pipe drained so the server never writes into a closed one.
            for _ in lines {}
        });
        let mut server = ChildServer { child, dir, db, addr: SocketAddr::from(([127, 0, 0, 1], 0)) };
        let line = rx
            .recv_timeout(Duration::from_secs(60))
            .map_err(|_| "the child server did not print its address within 60 s".to_string())?;
        let addr = line
            .strip_prefix("hycbf listening on http://")
            .and_then(|a| a.trim().parse::<SocketAddr>().ok())
            .ok_or_else(|| format!("unexpected first line from the child server: {line}"))?;
        server.addr = addr;
        Ok(server)
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Asks the server to stop and waits for it (at most 20 s, then kills it).
    fn stop(&mut self) -> Result<(), String> {
        if let Ok(Some(status)) = self.child.try_wait() {
            return Err(format!("the child server had already exited ({status})"));
        }
        // SAFETY: kill(2) on the pid of a child this process started and has not reaped.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let started = Instant::now();
        while started.elapsed() < Duration::from_secs(20) {
            if let Ok(Some(status)) = self.child.try_wait() {
                return if status.success() { Ok(()) } else { Err(format!("the child server exited with {status}")) };
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        Err("the child server did not stop within 20 s of SIGTERM and was killed".into())
    }
}

impl Drop for ChildServer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn file_size(path: &Path) -> u64 {
    // The database with its write-ahead log.
    let wal = PathBuf::from(format!("{}-wal", path.display()));
    [path, wal.as_path()].iter().filter_map(|p| std::fs::metadata(p).ok()).map(|m| m.len()).sum()
}

// ---------------------------------------------------------------------------------------------
// Latencies
// ---------------------------------------------------------------------------------------------

/// Counts and percentiles of some requests (latencies in milliseconds).
#[derive(Debug, Clone, Serialize)]
pub struct Stats {
    pub requests: usize,
    pub errors: usize,
    pub seconds: f64,
    pub rps: f64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub p999_ms: f64,
    pub max_ms: f64,
}

impl Stats {
    /// From latencies in microseconds, sorted in place.
    fn of(us: &mut [u32], errors: usize, seconds: f64) -> Stats {
        us.sort_unstable();
        let q = |f: f64| -> f64 {
            if us.is_empty() {
                return f64::NAN;
            }
            us[((us.len() as f64 - 1.0) * f).round() as usize] as f64 / 1000.0
        };
        Stats {
            requests: us.len(),
            errors,
            seconds,
            rps: us.len() as f64 / seconds.max(1e-9),
            p50_ms: q(0.5),
            p99_ms: q(0.99),
            p999_ms: q(0.999),
            max_ms: us.last().map(|&m| m as f64 / 1000.0).unwrap_or(f64::NAN),
        }
    }
}

/// One report window of a load phase.
#[derive(Debug, Clone, Serialize)]
pub struct Window {
    pub start_s: f64,
    #[serde(flatten)]
    pub stats: Stats,
}

/// What a load phase measured.
struct Phase {
    windows: Vec<Window>,
    total: Stats,
    /// The first few error messages, for the report.
    error_samples: Vec<String>,
}

/// Drives `requests` round-robin from `connections` keep-alive connections for `seconds`,
/// bucketing latencies into windows of `window` seconds. A connection that fails counts one
/// error and is opened again, so a soak reports errors instead of stopping at the first.
async fn load_phase(
    addr: SocketAddr,
    requests: Arc<Vec<Vec<u8>>>,
    connections: usize,
    seconds: f64,
    window: f64,
) -> Result<Phase, String> {
    let window = window.min(seconds).max(1e-3);
    let n_windows = ((seconds / window).ceil() as usize).max(1);
    let started = Instant::now();
    let deadline = started + Duration::from_secs_f64(seconds);
    let mut tasks = Vec::new();
    for c in 0..connections.max(1) {
        let requests = requests.clone();
        tasks.push(tokio::spawn(async move {
            let mut lat: Vec<Vec<u32>> = vec![Vec::new(); n_windows];
            let mut errors = vec![0usize; n_windows];
            let mut samples: Vec<String> = Vec::new();
            let note = |samples: &mut Vec<String>, e: String| {
                if samples.len() < 5 {
                    samples.push(e);
                }
            };
            let mut conn: Option<Conn> = None;
            let mut i = c * 7919;
            loop {
                let t = Instant::now();
                if t >= deadline {
                    break;
                }
                let w = (((t - started).as_secs_f64() / window) as usize).min(n_windows - 1);
                let Some(open) = conn.as_mut() else {
                    match Conn::open(addr).await {
                        Ok(fresh) => conn = Some(fresh),
                        Err(e) => {
                            errors[w] += 1;
                            note(&mut samples, e);
                            tokio::time::sleep(Duration::from_millis(50)).await;
                        }
                    }
                    continue;
                };
                let r = &requests[i % requests.len()];
                i += 1;
                match open.send(r).await {
                    Ok((status, body)) => {
                        lat[w].push(t.elapsed().as_micros().min(u32::MAX as u128) as u32);
                        if status != 200 {
                            errors[w] += 1;
                            note(
                                &mut samples,
                                format!("/filter answered {status}: {}", String::from_utf8_lossy(&body)),
                            );
                        }
                    }
                    Err(e) => {
                        errors[w] += 1;
                        note(&mut samples, format!("/filter: {e}"));
                        conn = None;
                    }
                }
            }
            (lat, errors, samples)
        }));
    }
    let mut lat: Vec<Vec<u32>> = vec![Vec::new(); n_windows];
    let mut errors = vec![0usize; n_windows];
    let mut error_samples = Vec::new();
    for t in tasks {
        let (l, e, s) = t.await.map_err(|e| format!("a load connection failed: {e}"))?;
        for (k, v) in l.into_iter().enumerate() {
            lat[k].extend(v);
            errors[k] += e[k];
        }
        error_samples.extend(s);
    }
    let elapsed = started.elapsed().as_secs_f64();
    let mut windows = Vec::with_capacity(n_windows);
    let mut all: Vec<u32> = Vec::with_capacity(lat.iter().map(Vec::len).sum());
    for (k, mut v) in lat.into_iter().enumerate() {
        let start = k as f64 * window;
        let end = if k + 1 == n_windows { elapsed } else { start + window };
        windows.push(Window { start_s: start, stats: Stats::of(&mut v, errors[k], (end - start).max(1e-9)) });
        all.extend(v);
    }
    let total = Stats::of(&mut all, errors.iter().sum(), elapsed);
    error_samples.truncate(5);
    Ok(Phase { windows, total, error_samples })
}

// ---------------------------------------------------------------------------------------------
// Memory samples
// ---------------------------------------------------------------------------------------------

/// One scrape of the server's `/metrics`.
#[derive(Debug, Clone, Serialize)]
pub struct Sample {
    /// Seconds since the soak phase began (negative during the idle baseline).
    pub t_s: f64,
    pub rss_bytes: Option<u64>,
    pub open_fds: Option<u64>,
    pub filter_cache_bytes: Option<u64>,
}

/// A gauge's value in a Prometheus text (the first sample without labels).
fn gauge(text: &str, name: &str) -> Option<f64> {
    text.lines().find_map(|l| {
        let rest = l.strip_prefix(name)?;
        let value = rest.strip_prefix(' ')?;
        value.trim().parse::<f64>().ok()
    })
}

/// Scrapes `/metrics`; `t_s` is seconds since `t0` until the caller shifts it.
async fn sample(target: &Target, t0: Instant) -> Result<Sample, String> {
    let t_s = t0.elapsed().as_secs_f64();
    let (status, body) = target.call_raw("GET", "/metrics", None).await?;
    if status != 200 {
        return Err(format!("GET /metrics answered {status}"));
    }
    let text = String::from_utf8_lossy(&body);
    Ok(Sample {
        t_s,
        rss_bytes: gauge(&text, "process_resident_memory_bytes").map(|v| v as u64),
        open_fds: gauge(&text, "process_open_fds").map(|v| v as u64),
        filter_cache_bytes: gauge(&text, "hycbf_filter_cache_bytes").map(|v| v as u64),
    })
}

/// Least-squares slope of (seconds, bytes), in MiB per minute.
fn slope_mib_per_min(points: &[(f64, f64)]) -> Option<f64> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx / MIB * 60.0)
}

/// The memory figures of the soak phase.
#[derive(Debug, Clone, Serialize)]
pub struct Memory {
    /// The first sample of the soak.
    pub first_bytes: Option<u64>,
    /// The start of the check: the first sample at or after the warm-up.
    pub start_bytes: Option<u64>,
    pub start_t_s: Option<f64>,
    pub end_bytes: Option<u64>,
    pub end_t_s: Option<f64>,
    pub max_bytes: Option<u64>,
    /// Over the samples from the start of the check on.
    pub slope_mib_per_min: Option<f64>,
    pub fds_start: Option<u64>,
    pub fds_end: Option<u64>,
    pub fds_max: Option<u64>,
}

fn memory(samples: &[Sample], warmup: f64) -> Memory {
    let soak: Vec<&Sample> = samples.iter().filter(|s| s.t_s >= 0.0 && s.rss_bytes.is_some()).collect();
    let start = soak.iter().find(|s| s.t_s >= warmup).or(soak.first()).copied();
    let end = soak.last().copied();
    let after: Vec<(f64, f64)> = soak
        .iter()
        .filter(|s| start.is_some_and(|st| s.t_s >= st.t_s))
        .filter_map(|s| s.rss_bytes.map(|b| (s.t_s, b as f64)))
        .collect();
    let fds: Vec<u64> = samples.iter().filter(|s| s.t_s >= 0.0).filter_map(|s| s.open_fds).collect();
    Memory {
        first_bytes: soak.first().and_then(|s| s.rss_bytes),
        start_bytes: start.and_then(|s| s.rss_bytes),
        start_t_s: start.map(|s| s.t_s),
        end_bytes: end.and_then(|s| s.rss_bytes),
        end_t_s: end.map(|s| s.t_s),
        max_bytes: soak.iter().filter_map(|s| s.rss_bytes).max(),
        slope_mib_per_min: slope_mib_per_min(&after),
        fds_start: fds.first().copied(),
        fds_end: fds.last().copied(),
        fds_max: fds.iter().copied().max(),
    }
}

// ---------------------------------------------------------------------------------------------
// Jobs beside the load
// ---------------------------------------------------------------------------------------------

/// What the job driver did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct JobsBeside {
    pub submitted: u64,
    pub succeeded: u64,
    pub failed: u64,
    /// Still queued or running when the soak ended (deleted, which cancels them).
    pub unfinished_at_end: u64,
    pub deleted: u64,
    /// Control requests (POST, GET job, DELETE) that failed or answered an unexpected status.
    pub control_errors: u64,
    /// Seconds from submission to success, mean and max.
    pub mean_seconds: f64,
    pub max_seconds: f64,
    pub grid: Vec<u64>,
    pub error_samples: Vec<String>,
}

struct ActiveJob {
    automaton_id: String,
    job_id: String,
    submitted: Instant,
}

/// The `k`-th spec beside the load: a fresh name and a first axis that cycles through four
/// sizes, so every content id is new, every job computes from scratch, and the allocator sees
/// arrays of varying size.
fn job_spec(base: &Value, grid: &[u64], stamp: i64, k: u64) -> Value {
    let mut doc = base.clone();
    let name = base["name"].as_str().unwrap_or("spec");
    doc["name"] = json!(format!("{name}-soak-{stamp}-{k}"));
    let mut points = grid.to_vec();
    if let Some(first) = points.first_mut() {
        *first += k % 4;
    }
    doc["grid"]["points"] = json!(points);
    doc
}

async fn drive_jobs(
    target: Arc<Target>,
    base: Value,
    grid: Vec<u64>,
    beside: usize,
    keep: bool,
    stop: Arc<AtomicBool>,
) -> JobsBeside {
    let mut r = JobsBeside { grid: grid.clone(), ..JobsBeside::default() };
    let mut active: Vec<ActiveJob> = Vec::new();
    let mut durations: Vec<f64> = Vec::new();
    let stamp = crate::store::now_ms();
    let mut k = 0u64;
    let note = |r: &mut JobsBeside, e: String| {
        if r.error_samples.len() < 5 {
            r.error_samples.push(e);
        }
    };
    while !stop.load(Ordering::Relaxed) {
        while active.len() < beside && !stop.load(Ordering::Relaxed) {
            let doc = job_spec(&base, &grid, stamp, k);
            k += 1;
            let body = serde_json::to_vec(&doc).unwrap_or_default();
            match target.call("POST", "/v1/automata", Some(&body)).await {
                Ok((202, v)) => {
                    r.submitted += 1;
                    active.push(ActiveJob {
                        automaton_id: v["id"].as_str().unwrap_or("").to_string(),
                        job_id: v["job_id"].as_str().unwrap_or("").to_string(),
                        submitted: Instant::now(),
                    });
                }
                Ok((s, v)) => {
                    r.control_errors += 1;
                    note(&mut r, format!("POST /v1/automata answered {s} (expected 202 for a new spec): {v}"));
                    break;
                }
                Err(e) => {
                    r.control_errors += 1;
                    note(&mut r, e);
                    break;
                }
            }
        }
        let mut still = Vec::with_capacity(active.len());
        for j in active.drain(..) {
            let status = match target.call("GET", &format!("/v1/jobs/{}", j.job_id), None).await {
                Ok((200, v)) => v["status"].as_str().unwrap_or("").to_string(),
                Ok((s, v)) => {
                    r.control_errors += 1;
                    note(&mut r, format!("GET /v1/jobs/{} answered {s}: {v}", j.job_id));
                    String::new()
                }
                Err(e) => {
                    r.control_errors += 1;
                    note(&mut r, e);
                    String::new()
                }
            };
            match status.as_str() {
                "succeeded" | "failed" | "cancelled" => {
                    if status == "succeeded" {
                        r.succeeded += 1;
                        durations.push(j.submitted.elapsed().as_secs_f64());
                    } else {
                        r.failed += 1;
                        note(&mut r, format!("job {} ended {status}", j.job_id));
                    }
                    if !keep {
                        delete(&target, &j.automaton_id, &mut r).await;
                    }
                }
                _ => still.push(j),
            }
        }
        active = still;
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    r.unfinished_at_end = active.len() as u64;
    for j in &active {
        // Deleting an automaton cancels its running job; a kept store keeps them queued.
        if !keep {
            delete(&target, &j.automaton_id, &mut r).await;
        }
    }
    if !durations.is_empty() {
        r.mean_seconds = durations.iter().sum::<f64>() / durations.len() as f64;
        r.max_seconds = durations.iter().copied().fold(0.0, f64::max);
    }
    r
}

async fn delete(target: &Target, id: &str, r: &mut JobsBeside) {
    match target.call("DELETE", &format!("/v1/automata/{id}"), None).await {
        Ok((204, _)) => r.deleted += 1,
        Ok((s, v)) => {
            r.control_errors += 1;
            if r.error_samples.len() < 5 {
                r.error_samples.push(format!("DELETE /v1/automata/{id} answered {s}: {v}"));
            }
        }
        Err(e) => {
            r.control_errors += 1;
            if r.error_samples.len() < 5 {
                r.error_samples.push(e);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The verdict
// ---------------------------------------------------------------------------------------------

/// The figures the checks look at.
#[derive(Debug, Clone, Serialize)]
pub struct VerdictInput {
    /// /filter requests that failed or answered other than 200, idle and soak together.
    pub filter_errors: u64,
    /// Failed control requests and failed jobs beside the load.
    pub control_errors: u64,
    pub failed_jobs: u64,
    pub idle_p99_ms: f64,
    pub soak_p99_ms: f64,
    pub p99_factor: f64,
    pub rss_start_bytes: Option<u64>,
    pub rss_end_bytes: Option<u64>,
    pub rss_tolerance_pct: f64,
    pub rss_tolerance_mib: f64,
}

/// One check and why it passed or failed.
#[derive(Debug, Clone, Serialize)]
pub struct Check {
    pub name: &'static str,
    pub passed: bool,
    pub detail: String,
}

/// The three checks: no errors, soak p99 within `p99_factor` of the idle p99, and resident
/// memory at the end within the larger of `rss_tolerance_pct` percent and `rss_tolerance_mib`
/// MiB of its value at the start of the check. A figure that is missing (no requests, no memory
/// gauge) fails its check.
pub fn verdict(v: &VerdictInput) -> Vec<Check> {
    let errors = Check {
        name: "errors",
        passed: v.filter_errors == 0 && v.control_errors == 0 && v.failed_jobs == 0,
        detail: format!(
            "{} /filter errors, {} control-request errors, {} failed jobs beside the load",
            v.filter_errors, v.control_errors, v.failed_jobs
        ),
    };
    let limit = v.p99_factor * v.idle_p99_ms;
    let p99 = Check {
        name: "p99",
        passed: v.idle_p99_ms.is_finite() && v.soak_p99_ms.is_finite() && v.soak_p99_ms <= limit,
        detail: format!(
            "soak p99 {:.3} ms against {} x idle p99 {:.3} ms = {:.3} ms",
            v.soak_p99_ms, v.p99_factor, v.idle_p99_ms, limit
        ),
    };
    let rss = match (v.rss_start_bytes, v.rss_end_bytes) {
        (Some(start), Some(end)) => {
            let allowed = (start as f64 * v.rss_tolerance_pct / 100.0).max(v.rss_tolerance_mib * MIB);
            let growth = end as f64 - start as f64;
            Check {
                name: "rss",
                passed: growth <= allowed,
                detail: format!(
                    "resident memory {:.1} MiB at the start of the check, {:.1} MiB at the end: {:+.1} MiB, \
                     allowed +{:.1} MiB (the larger of {}% and {} MiB)",
                    start as f64 / MIB,
                    end as f64 / MIB,
                    growth / MIB,
                    allowed / MIB,
                    v.rss_tolerance_pct,
                    v.rss_tolerance_mib
                ),
            }
        }
        _ => Check {
            name: "rss",
            passed: false,
            detail: "the server reported no process_resident_memory_bytes on /metrics".into(),
        },
    };
    vec![errors, p99, rss]
}

// ---------------------------------------------------------------------------------------------
// The scenario
// ---------------------------------------------------------------------------------------------

fn fmt_ms(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.3}")
    } else {
        "-".into()
    }
}

fn mib(b: Option<u64>) -> String {
    b.map(|b| format!("{:.1}", b as f64 / MIB)).unwrap_or_else(|| "-".into())
}

fn print_stats(label: &str, s: &Stats) {
    println!(
        "{label:<10} {:>9.0} {:>9} {:>9} {:>9} {:>9} {:>10} {:>7}",
        s.rps,
        fmt_ms(s.p50_ms),
        fmt_ms(s.p99_ms),
        fmt_ms(s.p999_ms),
        fmt_ms(s.max_ms),
        s.requests,
        s.errors
    );
}

fn print_header() {
    println!(
        "{:<10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10} {:>7}",
        "window", "req/s", "p50 ms", "p99 ms", "p99.9 ms", "max ms", "requests", "errors"
    );
}

/// Waits for a job to succeed; any other end is an error.
async fn wait_job(target: &Target, job_id: &str, timeout: Duration) -> Result<(), String> {
    let started = Instant::now();
    loop {
        let (_, job) = target.call("GET", &format!("/v1/jobs/{job_id}"), None).await?;
        match job["status"].as_str().unwrap_or("") {
            "succeeded" => return Ok(()),
            s @ ("failed" | "cancelled") => return Err(format!("job {job_id} ended {s}: {}", job["error"])),
            s if started.elapsed() > timeout => return Err(format!("job {job_id} is still {s} after {timeout:?}")),
            _ => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
}

/// Runs the soak, prints the report, writes the JSON summary if asked, and fails when a check
/// does (or when the soak could not run).
pub async fn run(args: SoakArgs) -> Result<(), String> {
    if args.seconds <= 0.0 || args.idle_seconds <= 0.0 || args.window_seconds <= 0.0 || args.sample_seconds <= 0.0 {
        return Err("--seconds, --idle-seconds, --window-seconds and --sample-seconds must be positive".into());
    }
    let (text, aut, mode) = crate::loadgen::load_scenario(&args.spec, args.mode.as_deref())?;
    let base: Value = serde_json::from_slice(&text).map_err(|e| e.to_string())?;
    let grid: Vec<u64> =
        aut.grid.shape().iter().map(|&n| ((n as f64 * args.job_scale).round() as u64).max(3)).collect();

    let mut child = match &args.url {
        Some(_) => None,
        None => Some(ChildServer::start(args.workers)?),
    };
    let addr = match (&args.url, &child) {
        (Some(url), _) => parse_url(url)?,
        (None, Some(c)) => c.addr,
        (None, None) => unreachable!("a child server is started when no --url is given"),
    };
    let target = Arc::new(Target { addr, auth: args.api_key.clone() });
    let cores = crate::jobs::available_cores();
    match &child {
        Some(c) => println!(
            "hycbf soak: child server http://{addr} (pid {}, `hycbf serve`, default solver priority: idle), db {}",
            c.pid(),
            c.db.display()
        ),
        None => println!("hycbf soak: server http://{addr}"),
    }
    println!("spec {} ({}), mode {mode}, {} /filter connections", args.spec.display(), aut.doc.name, args.connections);
    println!(
        "machine: {cores} cores, load average {}; this load client runs on the same cores as the server{}",
        loadavg(),
        if cores <= 2 { " (and so competes with it for CPU)" } else { "" }
    );

    // 1. The spec under load, synthesised.
    let t = Instant::now();
    let (status, sub) = target.call("POST", "/v1/automata", Some(&text)).await?;
    if status != 200 && status != 202 {
        return Err(format!("POST /v1/automata answered {status}: {sub}"));
    }
    let id = sub["id"].as_str().ok_or("no id in the POST answer")?.to_string();
    let job_id = sub["job_id"].as_str().ok_or("no job_id in the POST answer")?.to_string();
    wait_job(&target, &job_id, Duration::from_secs(3600)).await?;
    println!("synthesis of {}: {:.2} s (id {id})", aut.doc.name, t.elapsed().as_secs_f64());

    let path = format!("/v1/automata/{id}/filter");
    let requests: Arc<Vec<Vec<u8>>> = Arc::new(
        queries(&aut, &mode, 512, 0x9e37_79b9_7f4a_7c15)
            .iter()
            .map(|q| target.request("POST", &path, Some(&serde_json::to_vec(q).unwrap_or_default())))
            .collect(),
    );
    let (s, v) = target
        .call_raw("POST", &path, Some(&serde_json::to_vec(&queries(&aut, &mode, 1, 7)[0]).unwrap_or_default()))
        .await?;
    if s != 200 {
        return Err(format!("a sample /filter query answered {s}: {}", String::from_utf8_lossy(&v)));
    }

    // Memory samples from here to the end; t = 0 is the start of the soak phase.
    let t0 = Instant::now();
    let samples = Arc::new(std::sync::Mutex::new(Vec::<Sample>::new()));
    let sample_errors = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let stop_sampling = Arc::new(AtomicBool::new(false));
    let sampler = {
        let (target, samples, stop, errs) =
            (target.clone(), samples.clone(), stop_sampling.clone(), sample_errors.clone());
        let every = Duration::from_secs_f64(args.sample_seconds);
        tokio::spawn(async move {
            let mut next = Instant::now();
            while !stop.load(Ordering::Relaxed) {
                match sample(&target, t0).await {
                    Ok(s) => {
                        samples.lock().unwrap_or_else(|e| e.into_inner()).push(s);
                    }
                    Err(_) => {
                        errs.fetch_add(1, Ordering::Relaxed);
                    }
                }
                next += every;
                while Instant::now() < next && !stop.load(Ordering::Relaxed) {
                    tokio::time::sleep(Duration::from_millis(50).min(every)).await;
                }
            }
        })
    };

    // 2. Idle baseline (after a short warm-up that loads the filter into the server's cache).
    load_phase(addr, requests.clone(), args.connections, 2.0_f64.min(args.idle_seconds), 2.0).await?;
    println!("-- idle baseline: {} s of /filter alone (load average before: {})", args.idle_seconds, loadavg());
    let idle = load_phase(addr, requests.clone(), args.connections, args.idle_seconds, args.idle_seconds).await?;
    print_header();
    print_stats("idle", &idle.total);
    for e in &idle.error_samples {
        println!("  error: {e}");
    }

    // 3. The soak: the same load with jobs beside it.
    let db_start = child.as_ref().map(|c| file_size(&c.db));
    let soak_start = t0.elapsed().as_secs_f64();
    if let Ok(mut s) = sample(&target, t0).await {
        // The first sample of the soak is its t = 0, whatever the scrape took.
        s.t_s = soak_start;
        samples.lock().unwrap_or_else(|e| e.into_inner()).push(s);
    }
    let stop_jobs = Arc::new(AtomicBool::new(false));
    let driver = tokio::spawn(drive_jobs(
        target.clone(),
        base,
        grid.clone(),
        args.jobs_beside,
        args.keep_jobs,
        stop_jobs.clone(),
    ));
    println!(
        "-- soak: {} s of the same load, {} synthesis jobs kept queued or running beside it ({} grid, {}), \
         memory sampled every {} s",
        args.seconds,
        args.jobs_beside,
        grid.iter().map(|n| n.to_string()).collect::<Vec<_>>().join("x"),
        if args.keep_jobs { "finished ones kept" } else { "finished ones deleted" },
        args.sample_seconds
    );
    println!("   (the table prints when the soak ends, in about {:.0} s)", args.seconds);
    let soak = load_phase(addr, requests.clone(), args.connections, args.seconds, args.window_seconds).await?;
    let end_sample = sample(&target, t0).await;
    stop_sampling.store(true, Ordering::Relaxed);
    let _ = sampler.await;
    if let Ok(s) = end_sample {
        samples.lock().unwrap_or_else(|e| e.into_inner()).push(s);
    }
    stop_jobs.store(true, Ordering::Relaxed);
    let jobs = driver.await.map_err(|e| format!("the job driver failed: {e}"))?;
    let load_end = loadavg();
    let db_end = child.as_ref().map(|c| file_size(&c.db));

    print_header();
    for w in &soak.windows {
        print_stats(&format!("{:.0}-{:.0}s", w.start_s, w.start_s + w.stats.seconds), &w.stats);
    }
    print_stats("soak", &soak.total);
    for e in &soak.error_samples {
        println!("  error: {e}");
    }
    println!(
        "jobs beside: {} submitted, {} succeeded (mean {:.1} s, max {:.1} s from submission), {} failed, \
         {} unfinished at the end, {} deleted, {} control-request errors",
        jobs.submitted,
        jobs.succeeded,
        jobs.mean_seconds,
        jobs.max_seconds,
        jobs.failed,
        jobs.unfinished_at_end,
        jobs.deleted,
        jobs.control_errors
    );
    for e in &jobs.error_samples {
        println!("  job error: {e}");
    }
    let mut samples = std::mem::take(&mut *samples.lock().unwrap_or_else(|e| e.into_inner()));
    for s in samples.iter_mut() {
        s.t_s -= soak_start;
    }
    samples.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    let mem = memory(&samples, args.warmup_seconds);
    let soak_samples = samples.iter().filter(|s| s.t_s >= 0.0).count();
    println!(
        "server memory ({soak_samples} samples in the soak, {} failed scrapes): first {} MiB, after {:.0} s warm-up {} MiB, \
         end {} MiB (t = {:.0} s), max {} MiB, slope {} MiB/min after the warm-up; open fds {} -> {} (max {})",
        sample_errors.load(Ordering::Relaxed),
        mib(mem.first_bytes),
        mem.start_t_s.unwrap_or(f64::NAN),
        mib(mem.start_bytes),
        mib(mem.end_bytes),
        mem.end_t_s.unwrap_or(f64::NAN),
        mib(mem.max_bytes),
        mem.slope_mib_per_min.map(|s| format!("{s:+.2}")).unwrap_or_else(|| "-".into()),
        mem.fds_start.map(|n| n.to_string()).unwrap_or_else(|| "-".into()),
        mem.fds_end.map(|n| n.to_string()).unwrap_or_else(|| "-".into()),
        mem.fds_max.map(|n| n.to_string()).unwrap_or_else(|| "-".into()),
    );
    if let (Some(a), Some(b)) = (db_start, db_end) {
        println!(
            "database file (with WAL): {:.1} MiB at the soak's start, {:.1} MiB at its end",
            a as f64 / MIB,
            b as f64 / MIB
        );
    }
    println!("load average at the end: {load_end}");

    // 4. The verdict.
    let input = VerdictInput {
        filter_errors: (idle.total.errors + soak.total.errors) as u64,
        control_errors: jobs.control_errors,
        failed_jobs: jobs.failed,
        idle_p99_ms: idle.total.p99_ms,
        soak_p99_ms: soak.total.p99_ms,
        p99_factor: args.p99_factor,
        rss_start_bytes: mem.start_bytes,
        rss_end_bytes: mem.end_bytes,
        rss_tolerance_pct: args.rss_tolerance_pct,
        rss_tolerance_mib: args.rss_tolerance_mib,
    };
    let checks = verdict(&input);
    let passed = checks.iter().all(|c| c.passed);
    for c in &checks {
        println!("{} {:<6} {}", if c.passed { "PASS" } else { "FAIL" }, c.name, c.detail);
    }
    println!("verdict: {}", if passed { "PASS" } else { "FAIL" });

    let stopped = match child.as_mut() {
        Some(c) => c.stop(),
        None => Ok(()),
    };
    if let Some(path) = &args.json {
        let summary = json!({
            "server": format!("http://{addr}"),
            "child_server": child.is_some(),
            "spec": args.spec.display().to_string(),
            "automaton_id": id,
            "mode": mode,
            "connections": args.connections,
            "cores": cores,
            "client_on_same_machine": true,
            "idle": idle.total,
            "soak": soak.total,
            "windows": soak.windows,
            "jobs_beside": jobs,
            "memory": mem,
            "samples": samples,
            "database_bytes": {"start": db_start, "end": db_end},
            "load_average_end": load_end,
            "verdict_input": input,
            "checks": checks,
            "verdict": if passed { "pass" } else { "fail" },
        });
        let text = serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?;
        std::fs::write(path, text + "\n").map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    }
    stopped?;
    if passed {
        Ok(())
    } else {
        let failed: Vec<&str> = checks.iter().filter(|c| !c.passed).map(|c| c.name).collect();
        Err(format!("the soak failed its {} check(s)", failed.join(", ")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> VerdictInput {
        VerdictInput {
            filter_errors: 0,
            control_errors: 0,
            failed_jobs: 0,
            idle_p99_ms: 1.0,
            soak_p99_ms: 1.5,
            p99_factor: 2.0,
            rss_start_bytes: Some(100 << 20),
            rss_end_bytes: Some(120 << 20),
            rss_tolerance_pct: 10.0,
            rss_tolerance_mib: 32.0,
        }
    }

    /// An edit that injects one failure.
    type Edit = Box<dyn Fn(&mut VerdictInput)>;

    fn failed(v: &VerdictInput) -> Vec<&'static str> {
        verdict(v).into_iter().filter(|c| !c.passed).map(|c| c.name).collect()
    }

    #[test]
    fn verdict_flags_each_injected_failure_and_only_it() {
        assert!(failed(&good()).is_empty(), "{:?}", verdict(&good()));
        let cases: Vec<(Edit, &str)> = vec![
            (Box::new(|v| v.filter_errors = 1), "errors"),
            (Box::new(|v| v.control_errors = 3), "errors"),
            (Box::new(|v| v.failed_jobs = 1), "errors"),
            (Box::new(|v| v.soak_p99_ms = 2.01), "p99"),
            (Box::new(|v| v.idle_p99_ms = f64::NAN), "p99"),
            (Box::new(|v| v.rss_end_bytes = Some((100 << 20) + (33 << 20))), "rss"),
            (Box::new(|v| v.rss_end_bytes = None), "rss"),
        ];
        for (edit, name) in cases {
            let mut v = good();
            edit(&mut v);
            assert_eq!(failed(&v), vec![name], "{v:?}");
        }
    }

    #[test]
    fn rss_tolerance_is_the_larger_of_percent_and_mebibytes() {
        // 1 GiB start: 10% (102.4 MiB) is the larger allowance.
        let mut v = good();
        v.rss_start_bytes = Some(1 << 30);
        v.rss_end_bytes = Some((1 << 30) + (100 << 20));
        assert!(failed(&v).is_empty());
        v.rss_end_bytes = Some((1 << 30) + (103 << 20));
        assert_eq!(failed(&v), vec!["rss"]);
        // Shrinking memory always passes.
        v.rss_end_bytes = Some(1 << 20);
        assert!(failed(&v).is_empty());
    }

    #[test]
    fn memory_check_starts_after_the_warm_up() {
        let s = |t: f64, mib: u64| Sample {
            t_s: t,
            rss_bytes: Some(mib << 20),
            open_fds: Some(10),
            filter_cache_bytes: None,
        };
        let samples = vec![s(-5.0, 50), s(0.0, 60), s(10.0, 90), s(20.0, 100), s(30.0, 100), s(40.0, 102)];
        let m = memory(&samples, 15.0);
        assert_eq!(m.first_bytes, Some(60 << 20));
        assert_eq!(m.start_bytes, Some(100 << 20));
        assert_eq!(m.start_t_s, Some(20.0));
        assert_eq!(m.end_bytes, Some(102 << 20));
        assert_eq!(m.max_bytes, Some(102 << 20));
        let slope = m.slope_mib_per_min.unwrap();
        assert!((slope - 6.0).abs() < 1e-9, "2 MiB over 20 s fitted through 3 points: {slope}");
        // A soak shorter than the warm-up checks from its first sample.
        assert_eq!(memory(&samples, 1e6).start_bytes, Some(60 << 20));
    }

    #[test]
    fn gauges_and_urls_are_read() {
        let text = "# TYPE process_resident_memory_bytes gauge\nprocess_resident_memory_bytes 123456789\n\
                    process_open_fds 17\nhycbf_filter_cache_bytes{x=\"y\"} 5\n";
        assert_eq!(gauge(text, "process_resident_memory_bytes"), Some(123456789.0));
        assert_eq!(gauge(text, "process_open_fds"), Some(17.0));
        assert_eq!(gauge(text, "hycbf_filter_cache_bytes"), None);
        assert_eq!(parse_url("http://127.0.0.1:8080/").unwrap(), "127.0.0.1:8080".parse().unwrap());
        assert!(parse_url("https://127.0.0.1:8080").unwrap_err().contains("plain HTTP"));
        assert!(parse_url("http://nowhere").is_err());
    }

    #[test]
    fn job_specs_differ_in_name_and_grid() {
        let base = json!({"name": "acc", "grid": {"points": [36, 51, 51]}});
        let a = job_spec(&base, &[72, 102, 102], 1, 0);
        let b = job_spec(&base, &[72, 102, 102], 1, 5);
        assert_eq!(a["grid"]["points"], json!([72, 102, 102]));
        assert_eq!(b["grid"]["points"], json!([73, 102, 102]));
        assert_ne!(a["name"], b["name"]);
    }
}
