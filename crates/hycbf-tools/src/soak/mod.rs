//! `hycbf-tools soak`: a long `/filter` load with synthesis jobs running beside it, and a verdict.
//!
//! Owns: the soak scenario against a server it starts itself (a child `hycbf serve` on a temporary
//! database, through the test kit's harness) or one given by `--url`: (1) synthesise the spec and
//! wait for it; (2) an idle baseline of `/filter` load alone; (3) the soak, the same load while a
//! driver keeps a few distinct synthesis jobs queued or running and deletes the finished ones,
//! reporting per-window percentiles and the server's resident memory sampled from `/metrics`; (4)
//! the checks (no errors, soak p99 within a factor of the idle p99, resident memory flat after a
//! warm-up) and a non-zero exit when one fails. The parts live in [`target`], [`load`],
//! [`memory`], [`beside`], [`verdict`] and [`report`]; this module runs them in order and writes
//! the JSON summary. It must not be used by the server itself, and it must not assert on anything
//! the report does not print.

mod beside;
mod load;
mod memory;
mod report;
mod target;
mod verdict;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Args;
use serde_json::{json, Value};

use crate::scenario::{load_scenario, loadavg, queries};
use beside::drive_jobs;
use load::load_phase;
use memory::{memory, sample, Sample};
use report::{mib, print_header, print_stats};
use target::{file_size, hycbf_binary, parse_url, start_child, Target};
use verdict::{verdict, VerdictInput};

const MIB: f64 = (1u64 << 20) as f64;

#[derive(Debug, Clone, Args)]
pub struct SoakArgs {
    /// The server to soak, `http://HOST:PORT`. Without it the soak starts the `hycbf` binary as a
    /// child `hycbf serve` on a temporary database and stops it at the end.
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
    /// The `hycbf` binary the child server runs (default: the `hycbf` beside this executable).
    #[arg(long, env = "HYCBF_BIN")]
    pub hycbf: Option<PathBuf>,
    /// Worker count of the child server (default: its own, cores minus one).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Also write the summary as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Runs the soak, prints the report, writes the JSON summary if asked, and fails when a check
/// does (or when the soak could not run).
pub async fn run(args: SoakArgs) -> Result<(), String> {
    if args.seconds <= 0.0 || args.idle_seconds <= 0.0 || args.window_seconds <= 0.0 || args.sample_seconds <= 0.0 {
        return Err("--seconds, --idle-seconds, --window-seconds and --sample-seconds must be positive".into());
    }
    let (text, aut, mode) = load_scenario(&args.spec, args.mode.as_deref())?;
    let base: Value = serde_json::from_slice(&text).map_err(|e| e.to_string())?;
    let grid: Vec<u64> =
        aut.grid.shape().iter().map(|&n| ((n as f64 * args.job_scale).round() as u64).max(3)).collect();

    let mut child = match &args.url {
        Some(_) => None,
        None => Some(start_child(&hycbf_binary(args.hycbf.as_deref())?, args.workers).await?),
    };
    let addr = match (&args.url, &child) {
        (Some(url), _) => parse_url(url)?,
        (None, Some(c)) => c.addr(),
        (None, None) => unreachable!("a child server is started when no --url is given"),
    };
    let target = Arc::new(Target { addr, auth: args.api_key.clone() });
    let cores = hycbf::jobs::available_cores();
    match &child {
        Some(c) => println!(
            "hycbf-tools soak: child server http://{addr} (pid {}, `hycbf serve`, default solver priority: idle), db {}",
            c.pid(),
            c.db().display()
        ),
        None => println!("hycbf-tools soak: server http://{addr}"),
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
    target.wait_job(&job_id, Duration::from_secs(3600)).await?;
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
    let db_start = child.as_ref().map(|c| file_size(c.db()));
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
    let db_end = child.as_ref().map(|c| file_size(c.db()));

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
        Some(c) => c.stop(Duration::from_secs(20)).map_err(|e| e.to_string()),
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
    use super::memory::gauge;
    use super::target::parse_url;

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
}
