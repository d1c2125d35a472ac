//! `hycbf bench-load`: a small HTTP/1.1 load client for a running server (BENCH.md section 2-3).
//!
//! Owns: a keep-alive client over raw TCP (pre-built requests, one in flight per connection, no
//! allocation beyond the read buffer), and the benchmark scenario: synthesise the spec (POST,
//! poll), time re-POSTs of the finished spec, drive `/filter` from many connections for a fixed
//! time and `/filter/batch` sequentially, then the same while a larger synthesis job runs on the
//! server's worker pool. It reports requests per second and latency percentiles. It must not be
//! used by the server itself.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;
use serde_json::{json, Value};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::spec::Automaton;

#[derive(Debug, Clone, Args)]
pub struct LoadArgs {
    /// The server to load (start it with `hycbf serve`).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// The spec whose filter is queried (POSTed, and synthesised if needed).
    #[arg(long, default_value = "api/examples/acc.json")]
    pub spec: PathBuf,
    /// The mode the queries are in (default: the spec's first mode with a transition).
    #[arg(long)]
    pub mode: Option<String>,
    /// Concurrent keep-alive connections for /filter (each with one request in flight).
    #[arg(long, default_value_t = 8)]
    pub connections: usize,
    /// Seconds of /filter load per phase.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Queries per /filter/batch request.
    #[arg(long, default_value_t = 1000)]
    pub batch: usize,
    /// /filter/batch requests per phase (sent one after another).
    #[arg(long, default_value_t = 100)]
    pub batch_requests: usize,
    /// Re-POSTs of the finished spec to time.
    #[arg(long, default_value_t = 50)]
    pub reposts: usize,
    /// Repeat the measurements while a synthesis job runs (a finer-grid copy of the spec).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub during_job: bool,
    /// Points per axis of the background job's grid, as a multiple of the spec's.
    #[arg(long, default_value_t = 2.0)]
    pub job_scale: f64,
}

/// A keep-alive HTTP/1.1 connection.
pub(crate) struct Conn {
    stream: TcpStream,
    buf: Vec<u8>,
}

impl Conn {
    pub(crate) async fn open(addr: SocketAddr) -> Result<Conn, String> {
        let stream = TcpStream::connect(addr).await.map_err(|e| format!("cannot connect to {addr}: {e}"))?;
        let _ = stream.set_nodelay(true);
        Ok(Conn { stream, buf: Vec::with_capacity(64 << 10) })
    }

    /// Sends a pre-built request and reads the response: (status, body).
    pub(crate) async fn send(&mut self, request: &[u8]) -> Result<(u16, Vec<u8>), String> {
        self.stream.write_all(request).await.map_err(|e| format!("write: {e}"))?;
        self.buf.clear();
        let header_end = loop {
            if let Some(i) = find(&self.buf, b"\r\n\r\n") {
                break i + 4;
            }
            self.read_more().await?;
        };
        let head = std::str::from_utf8(&self.buf[..header_end]).map_err(|_| "response head is not text".to_string())?;
        let status: u16 = head.get(9..12).and_then(|s| s.parse().ok()).ok_or("no status code in the response")?;
        let mut length = None;
        for line in head.split("\r\n") {
            if let Some((k, v)) = line.split_once(':') {
                if k.eq_ignore_ascii_case("content-length") {
                    length = v.trim().parse::<usize>().ok();
                } else if k.eq_ignore_ascii_case("transfer-encoding") {
                    return Err("chunked responses are not supported by this client".into());
                }
            }
        }
        let length = length.unwrap_or(0);
        while self.buf.len() < header_end + length {
            self.read_more().await?;
        }
        let body = self.buf[header_end..header_end + length].to_vec();
        self.buf.drain(..header_end + length);
        Ok((status, body))
    }

    async fn read_more(&mut self) -> Result<(), String> {
        let mut chunk = [0u8; 16 << 10];
        let n = self.stream.read(&mut chunk).await.map_err(|e| format!("read: {e}"))?;
        if n == 0 {
            return Err("the server closed the connection".into());
        }
        self.buf.extend_from_slice(&chunk[..n]);
        Ok(())
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

fn request(method: &str, addr: SocketAddr, path: &str, body: Option<&[u8]>) -> Vec<u8> {
    request_with_key(method, addr, path, body, None)
}

/// The bytes of one HTTP/1.1 request, with a Bearer key when one is given.
pub(crate) fn request_with_key(
    method: &str,
    addr: SocketAddr,
    path: &str,
    body: Option<&[u8]>,
    key: Option<&str>,
) -> Vec<u8> {
    let mut r = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\n");
    if let Some(key) = key {
        r.push_str(&format!("Authorization: Bearer {key}\r\n"));
    }
    if let Some(b) = body {
        r.push_str(&format!("Content-Type: application/json\r\nContent-Length: {}\r\n", b.len()));
    }
    r.push_str("\r\n");
    let mut bytes = r.into_bytes();
    if let Some(b) = body {
        bytes.extend_from_slice(b);
    }
    bytes
}

async fn call(addr: SocketAddr, method: &str, path: &str, body: Option<&[u8]>) -> Result<(u16, Value), String> {
    let mut c = Conn::open(addr).await?;
    let (status, body) = c.send(&request(method, addr, path, body)).await?;
    let v = if body.is_empty() { Value::Null } else { serde_json::from_slice(&body).unwrap_or(Value::Null) };
    Ok((status, v))
}

/// Latency percentiles of one phase, in microseconds.
#[derive(Debug, Clone)]
pub struct Latencies {
    pub count: usize,
    pub errors: usize,
    pub seconds: f64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl Latencies {
    pub(crate) fn of(mut us: Vec<u32>, errors: usize, seconds: f64) -> Latencies {
        us.sort_unstable();
        let q = |f: f64| -> f64 {
            if us.is_empty() {
                return f64::NAN;
            }
            let i = ((us.len() as f64 - 1.0) * f).round() as usize;
            us[i] as f64
        };
        Latencies {
            count: us.len(),
            errors,
            seconds,
            p50: q(0.5),
            p90: q(0.9),
            p99: q(0.99),
            p999: q(0.999),
            max: us.last().copied().unwrap_or(0) as f64,
        }
    }

    pub fn rps(&self) -> f64 {
        self.count as f64 / self.seconds.max(1e-9)
    }
}

/// A deterministic generator for query states (xorshift).
struct Rng(u64);

impl Rng {
    fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

pub(crate) fn queries(aut: &Automaton, mode: &str, count: usize, seed: u64) -> Vec<Value> {
    let q = aut.mode_index(mode).unwrap_or(0);
    let m = &aut.modes[q];
    let mut rng = Rng(seed.max(1));
    (0..count)
        .map(|_| {
            let state: Vec<f64> = aut
                .grid
                .axes()
                .iter()
                .map(|a| {
                    let (lo, hi) = (a.lo, a.hi);
                    let margin = 0.02 * (hi - lo);
                    lo + margin + rng.next_f64() * (hi - lo - 2.0 * margin)
                })
                .collect();
            let u_nom: Vec<f64> =
                m.u_min.iter().zip(&m.u_max).map(|(lo, hi)| lo + rng.next_f64() * (hi - lo)).collect();
            json!({"mode": m.name, "state": state, "u_nom": u_nom})
        })
        .collect()
}

async fn filter_phase(
    addr: SocketAddr,
    id: &str,
    bodies: &[Vec<u8>],
    connections: usize,
    seconds: f64,
) -> Result<Latencies, String> {
    let path = format!("/v1/automata/{id}/filter");
    let requests: std::sync::Arc<Vec<Vec<u8>>> =
        std::sync::Arc::new(bodies.iter().map(|b| request("POST", addr, &path, Some(b))).collect());
    let deadline = Instant::now() + Duration::from_secs_f64(seconds);
    let started = Instant::now();
    let mut tasks = Vec::new();
    for c in 0..connections {
        let requests = requests.clone();
        tasks.push(tokio::spawn(async move {
            let mut conn = Conn::open(addr).await?;
            let mut lat = Vec::with_capacity(1 << 16);
            let mut errors = 0usize;
            let mut i = c * 7919;
            while Instant::now() < deadline {
                let r = &requests[i % requests.len()];
                i += 1;
                let t = Instant::now();
                let (status, _) = conn.send(r).await?;
                lat.push(t.elapsed().as_micros().min(u32::MAX as u128) as u32);
                if status != 200 {
                    errors += 1;
                }
            }
            Ok::<_, String>((lat, errors))
        }));
    }
    let mut all = Vec::new();
    let mut errors = 0;
    for t in tasks {
        let (lat, e) = t.await.map_err(|e| e.to_string())??;
        all.extend(lat);
        errors += e;
    }
    Ok(Latencies::of(all, errors, started.elapsed().as_secs_f64()))
}

async fn batch_phase(addr: SocketAddr, id: &str, body: &[u8], count: usize) -> Result<Latencies, String> {
    let req = request("POST", addr, &format!("/v1/automata/{id}/filter/batch"), Some(body));
    let mut conn = Conn::open(addr).await?;
    let started = Instant::now();
    let mut lat = Vec::with_capacity(count);
    let mut errors = 0;
    for _ in 0..count {
        let t = Instant::now();
        let (status, _) = conn.send(&req).await?;
        lat.push(t.elapsed().as_micros().min(u32::MAX as u128) as u32);
        if status != 200 {
            errors += 1;
        }
    }
    Ok(Latencies::of(lat, errors, started.elapsed().as_secs_f64()))
}

async fn wait_job(addr: SocketAddr, job_id: &str, until: &[&str], timeout: Duration) -> Result<Value, String> {
    let started = Instant::now();
    loop {
        let (_, job) = call(addr, "GET", &format!("/v1/jobs/{job_id}"), None).await?;
        let status = job["status"].as_str().unwrap_or("");
        if until.contains(&status) {
            return Ok(job);
        }
        if matches!(status, "failed" | "cancelled") {
            return Err(format!("job {job_id} ended {status}: {}", job["error"]));
        }
        if started.elapsed() > timeout {
            return Err(format!("job {job_id} is still {status} after {timeout:?}"));
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

pub(crate) fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

fn ms(us: f64) -> String {
    format!("{:.2}", us / 1000.0)
}

fn print_filter(label: &str, l: &Latencies, connections: usize) {
    println!(
        "{label:<28} {:>9.0} req/s  p50 {} ms  p90 {} ms  p99 {} ms  p99.9 {} ms  max {} ms  ({} requests, {} errors, {connections} connections)",
        l.rps(),
        ms(l.p50),
        ms(l.p90),
        ms(l.p99),
        ms(l.p999),
        ms(l.max),
        l.count,
        l.errors
    );
}

fn print_batch(label: &str, l: &Latencies, batch: usize) {
    println!(
        "{label:<28} {batch} queries: p50 {} ms  p90 {} ms  p99 {} ms  max {} ms  ({} requests, {} errors)",
        ms(l.p50),
        ms(l.p90),
        ms(l.p99),
        ms(l.max),
        l.count,
        l.errors
    );
}

/// The spec file's bytes, its automaton, and the mode the load queries: `mode`, or by default the
/// source of the first transition (the first mode where there is none).
pub(crate) fn load_scenario(spec: &Path, mode: Option<&str>) -> Result<(Vec<u8>, Automaton, String), String> {
    let text = std::fs::read(spec).map_err(|e| format!("cannot read {}: {e}", spec.display()))?;
    let aut = Automaton::from_json(&text).map_err(|e| format!("{}: {e}", spec.display()))?;
    let mode = match mode {
        Some(m) => m.to_string(),
        None => {
            aut.transitions.first().map(|t| aut.modes[t.from].name.clone()).unwrap_or_else(|| aut.modes[0].name.clone())
        }
    };
    if aut.mode_index(&mode).is_none() {
        return Err(format!("--mode {mode}: the spec has no such mode"));
    }
    Ok((text, aut, mode))
}

/// Runs the whole scenario and prints a report on stdout.
pub async fn run(args: LoadArgs) -> Result<(), String> {
    let addr = args.addr;
    let (text, aut, mode) = load_scenario(&args.spec, args.mode.as_deref())?;
    println!("hycbf bench-load: server {addr}, spec {} ({}), mode {mode}", args.spec.display(), aut.doc.name);
    println!("machine: {} cores, load average {}", crate::jobs::available_cores(), loadavg());

    // 1. Synthesis (or the stored result).
    let t = Instant::now();
    let (status, sub) = call(addr, "POST", "/v1/automata", Some(&text)).await?;
    if status != 200 && status != 202 {
        return Err(format!("POST /v1/automata answered {status}: {sub}"));
    }
    let id = sub["id"].as_str().ok_or("no id in the POST answer")?.to_string();
    let job_id = sub["job_id"].as_str().ok_or("no job_id in the POST answer")?.to_string();
    wait_job(addr, &job_id, &["succeeded"], Duration::from_secs(3600)).await?;
    if status == 202 {
        println!("POST to succeeded job: {:.2} s (id {id})", t.elapsed().as_secs_f64());
    } else {
        println!("spec already synthesised (id {id})");
    }

    // 2. Re-POST of the finished spec.
    let mut conn = Conn::open(addr).await?;
    let repost = request("POST", addr, "/v1/automata", Some(&text));
    let mut lat = Vec::new();
    for _ in 0..args.reposts.max(1) {
        let t = Instant::now();
        let (s, _) = conn.send(&repost).await?;
        lat.push(t.elapsed().as_micros() as u32);
        if s != 200 {
            return Err(format!("a re-POST answered {s}, expected 200"));
        }
    }
    let re = Latencies::of(lat, 0, 1.0);
    println!(
        "re-POST (finished spec)      p50 {} ms  p99 {} ms  max {} ms ({} requests, all 200)",
        ms(re.p50),
        ms(re.p99),
        ms(re.max),
        re.count
    );

    // 3. Bodies.
    let singles: Vec<Vec<u8>> =
        queries(&aut, &mode, 512, 0x9e37_79b9_7f4a_7c15).iter().map(|q| serde_json::to_vec(q).expect("json")).collect();
    let batch_body = serde_json::to_vec(&json!({"queries": queries(&aut, &mode, args.batch, 42)})).expect("json");
    // Check that the queries are answerable (not 422) before timing.
    let (s, v) = call(addr, "POST", &format!("/v1/automata/{id}/filter"), Some(&singles[0])).await?;
    if s != 200 {
        return Err(format!("a sample /filter query answered {s}: {v}"));
    }
    // Warm-up: loads the filter into the server's cache.
    filter_phase(addr, &id, &singles, args.connections, 1.0).await?;

    let idle_filter = filter_phase(addr, &id, &singles, args.connections, args.seconds).await?;
    let idle_load = loadavg();
    let idle_batch = batch_phase(addr, &id, &batch_body, args.batch_requests).await?;
    println!("-- idle server (load average after: {idle_load})");
    print_filter("/filter", &idle_filter, args.connections);
    print_batch("/filter/batch", &idle_batch, args.batch);

    if args.during_job {
        // 4. The same during a synthesis: a finer-grid copy of the spec with a fresh name.
        let mut doc: Value = serde_json::from_slice(&text).map_err(|e| e.to_string())?;
        let stamp = crate::store::now_ms();
        doc["name"] = json!(format!("{}-bench-load-{stamp}", aut.doc.name));
        if let Some(points) = doc["grid"]["points"].as_array_mut() {
            for p in points.iter_mut() {
                let n = p.as_f64().unwrap_or(10.0);
                *p = json!(((n * args.job_scale).round() as u64).max(3));
            }
        }
        let job_body = serde_json::to_vec(&doc).map_err(|e| e.to_string())?;
        let (s, sub) = call(addr, "POST", "/v1/automata", Some(&job_body)).await?;
        if s != 202 {
            return Err(format!("the background job's POST answered {s}: {sub}"));
        }
        let bg_id = sub["id"].as_str().unwrap_or("").to_string();
        let bg_job = sub["job_id"].as_str().unwrap_or("").to_string();
        wait_job(addr, &bg_job, &["running", "succeeded"], Duration::from_secs(60)).await?;
        tokio::time::sleep(Duration::from_millis(500)).await;
        let busy_filter = filter_phase(addr, &id, &singles, args.connections, args.seconds).await?;
        let busy_batch = batch_phase(addr, &id, &batch_body, args.batch_requests).await?;
        let busy_load = loadavg();
        let (_, job) = call(addr, "GET", &format!("/v1/jobs/{bg_job}"), None).await?;
        println!(
            "-- during a synthesis job ({}: status {} at the end, progress {:.0}%, load average {busy_load})",
            doc["name"].as_str().unwrap_or(""),
            job["status"].as_str().unwrap_or("?"),
            job["progress"]["fraction"].as_f64().unwrap_or(0.0) * 100.0
        );
        print_filter("/filter", &busy_filter, args.connections);
        print_batch("/filter/batch", &busy_batch, args.batch);
        if job["status"] != "running" {
            println!("note: the job ended before the measurements did; raise --job-scale");
        }
        // The background job was only there to load the machine.
        let _ = call(addr, "DELETE", &format!("/v1/automata/{bg_id}"), None).await;
    }
    Ok(())
}
