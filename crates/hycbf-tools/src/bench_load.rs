//! `hycbf-tools bench-load`: the load benchmark of a running server.
//!
//! Owns: the benchmark scenario: synthesise the spec (POST, poll), time re-POSTs of the finished
//! spec, drive `/filter` from many keep-alive connections for a fixed time and `/filter/batch`
//! sequentially, then the same while a larger synthesis job runs on the server's worker pool; and
//! its report of requests per second and latency percentiles. It must not start or configure the
//! server (it loads one that runs), and it must not be used by the server itself.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use hycbf_testkit::stats::percentile;
use serde_json::{json, Value};

use crate::client::{call, request, Conn};
use crate::scenario::{load_scenario, loadavg, queries};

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
    fn of(mut us: Vec<u32>, errors: usize, seconds: f64) -> Latencies {
        us.sort_unstable();
        let q = |f: f64| percentile(&us, f).map_or(f64::NAN, f64::from);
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

/// Runs the whole scenario and prints a report on stdout.
pub async fn run(args: LoadArgs) -> Result<(), String> {
    let addr = args.addr;
    let (text, aut, mode) = load_scenario(&args.spec, args.mode.as_deref())?;
    println!("hycbf-tools bench-load: server {addr}, spec {} ({}), mode {mode}", args.spec.display(), aut.doc.name);
    println!("machine: {} cores, load average {}", hycbf::jobs::available_cores(), loadavg());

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
        let stamp = hycbf::store::now_ms();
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
