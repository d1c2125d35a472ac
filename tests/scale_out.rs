//! Several `hycbf serve` processes on one store, behaving as one service: answer-only replicas
//! (`--workers 0`) that see a finished or deleted automaton within 2 s and answer `/filter`
//! exactly as the worker does, and SIGKILLs at random moments across the processes after which
//! every acknowledged job has succeeded exactly once. Each runs on PostgreSQL (`postgres::NAME`,
//! the scale-out store) and on one SQLite file shared by the processes of one machine
//! (`sqlite::NAME`).
//!
//! The random schedule is seeded: the seed is printed, `HYCBF_CRASH_SEED=N` repeats it.

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::BIN;
use hycbf::montecarlo::SplitMix64;
use hycbf::store::JobStatus;
use hycbf_testkit::db::TestDb;
use hycbf_testkit::fixtures::{acc, small_acc};
use hycbf_testkit::server::{ChildServer, Serve, ServerProcess, Stderr};
use reqwest::Method;
use serde_json::{json, Value};

/// A metric's value in a `/metrics` text (the first sample whose name and labels start so).
fn metric(text: &str, prefix: &str) -> f64 {
    text.lines()
        .find(|l| l.starts_with(prefix) && !l.starts_with('#'))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no sample {prefix} in:\n{text}"))
}

async fn metrics(s: &ServerProcess) -> String {
    s.client.get(s.url("/metrics")).send().await.unwrap().text().await.unwrap()
}

/// Polls `f` every 10 ms until it holds; how long that took (panics after `limit`).
async fn within<F, Fut>(limit: Duration, what: &str, mut f: F) -> Duration
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = bool>,
{
    let started = Instant::now();
    while !f().await {
        assert!(started.elapsed() < limit, "{what}: not within {limit:?}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    started.elapsed()
}

async fn replicas_see_results_and_deletions_within_two_seconds(db: TestDb) {
    let path = db.arg();
    let worker = ServerProcess::start_on(BIN, Path::new(&path), &[], &[]).await;
    let r1 = ServerProcess::start_on(BIN, Path::new(&path), &["--workers", "0"], &[]).await;
    let r2 = ServerProcess::start_on(BIN, Path::new(&path), &["--workers", "0"], &[]).await;
    for (s, role) in [(&worker, "worker"), (&r1, "replica"), (&r2, "replica")] {
        let m = metrics(s).await;
        let kind = db.kind().as_str();
        assert!(m.contains(&format!("hycbf_process_info{{role=\"{role}\",store=\"{kind}\"")), "{m}");
    }
    let (_, _, h) = r1.call(Method::GET, "/healthz", None, None).await;
    assert_eq!(h["workers"], 0, "{h}");

    // A spec POSTed to a replica is run by the worker.
    let (st, _, sub) = r1.call(Method::POST, "/v1/automata", None, Some(&small_acc("scale-out"))).await;
    assert_eq!(st, 202, "{sub}");
    let id = sub["id"].as_str().unwrap().to_string();
    let job = sub["job_id"].as_str().unwrap().to_string();
    let q = json!({"mode": "dry", "state": [50.0, 25.0, 60.0], "u_nom": [0.0]});
    let filter = format!("/v1/automata/{id}/filter");
    // Before success every process answers 409.
    let (st, _, e) = r2.call(Method::POST, &filter, None, Some(&q)).await;
    assert_eq!(st, 409, "{e}");
    within(Duration::from_secs(120), "the worker finishes the job", || async {
        worker.call(Method::GET, &format!("/v1/jobs/{job}"), None, None).await.2["status"] == "succeeded"
    })
    .await;
    let seen = within(Duration::from_secs(2), "a replica answers /filter for the finished automaton", || async {
        r2.call(Method::POST, &filter, None, Some(&q)).await.0 == 200
    })
    .await;
    println!(
        "scale-out ({}): a replica answered /filter {} ms after the worker reported success",
        db.kind().as_str(),
        seen.as_millis()
    );
    let (_, _, j) = r2.call(Method::GET, &format!("/v1/jobs/{job}"), None, None).await;
    assert_eq!(j["status"], "succeeded");
    assert_eq!(j["attempts"], 1, "one process ran it once: {j}");

    // Every process answers the same queries with the same bytes.
    let queries: Vec<Value> = (0..30)
        .map(|i| json!({"mode": if i % 3 == 0 { "ice" } else { "dry" }, "state": [i as f64 * 3.0, 12.0 + i as f64 * 0.6, 5.0 + i as f64 * 2.0], "u_nom": [(i as f64 - 15.0) * 300.0]}))
        .collect();
    for q in &queries {
        let mut answers = Vec::new();
        for s in [&worker, &r1, &r2] {
            let r = s.client.post(s.url(&filter)).json(q).send().await.unwrap();
            assert_eq!(r.status(), 200);
            answers.push(r.bytes().await.unwrap());
        }
        assert!(answers.windows(2).all(|w| w[0] == w[1]), "the processes answer {q} differently");
    }
    let batch = json!({"queries": queries});
    let (_, _, bw) = worker.call(Method::POST, &format!("{filter}/batch"), None, Some(&batch)).await;
    let (_, _, br) = r1.call(Method::POST, &format!("{filter}/batch"), None, Some(&batch)).await;
    assert_eq!(bw, br, "batches agree");
    // Grids served by a replica are the worker's, byte for byte.
    let grid = format!("/v1/automata/{id}/transitions/dry/ice/grids/refined");
    let a = worker.client.get(worker.url(&grid)).send().await.unwrap().bytes().await.unwrap();
    let b = r2.client.get(r2.url(&grid)).send().await.unwrap().bytes().await.unwrap();
    assert!(!a.is_empty() && a == b, "the grid differs");
    let plot = format!("/v1/automata/{id}/plot.svg");
    assert_eq!(r2.client.get(r2.url(&plot)).send().await.unwrap().status(), 200);
    let sim = json!({"mode": "dry", "state": [0.0, 30.0, 80.0], "controller": "switch_aware", "nominal": ["0"], "dt": 0.05, "t_end": 1.0});
    let (sw, _, simw) = worker.call(Method::POST, &format!("/v1/automata/{id}/simulate"), None, Some(&sim)).await;
    let (sr, _, simr) = r2.call(Method::POST, &format!("/v1/automata/{id}/simulate"), None, Some(&sim)).await;
    assert_eq!((sw, sr), (200, 200));
    assert_eq!(simw, simr, "simulations agree");

    // Once loaded, a replica's /filter does not go to the store: loads stay at one.
    let before = metrics(&r2).await;
    for _ in 0..50 {
        assert_eq!(r2.call(Method::POST, &filter, None, Some(&q)).await.0, 200);
    }
    let after = metrics(&r2).await;
    assert_eq!(metric(&after, "hycbf_filter_cache_loads_total"), 1.0, "{after}");
    assert_eq!(metric(&after, "hycbf_filter_cache_misses_total"), metric(&before, "hycbf_filter_cache_misses_total"));
    assert_eq!(
        metric(&after, "hycbf_filter_cache_hits_total") - metric(&before, "hycbf_filter_cache_hits_total"),
        50.0
    );

    // A deletion on the worker reaches both replicas' caches within 2 s.
    let r = worker.client.delete(worker.url(&format!("/v1/automata/{id}"))).send().await.unwrap();
    assert_eq!(r.status(), 204);
    for r in [&r1, &r2] {
        let gone = within(Duration::from_secs(2), "a replica drops the deleted automaton's filter", || async {
            r.call(Method::POST, &filter, None, Some(&q)).await.0 == 404
        })
        .await;
        println!(
            "scale-out ({}): a replica answered 404 {} ms after the deletion",
            db.kind().as_str(),
            gone.as_millis()
        );
        let m = metrics(r).await;
        assert_eq!(metric(&m, "hycbf_filter_cache_entries"), 0.0, "{m}");
        assert!(metric(&m, "hycbf_store_changes_total{kind=\"deleted\"}") >= 1.0, "{m}");
    }
    // A cancel request made on a replica stops the job where it runs, on the worker.
    let (st, _, sub) =
        r1.call(Method::POST, "/v1/automata", None, Some(&acc("scale-out-long", [61, 81, 81], 20.0))).await;
    assert_eq!(st, 202, "{sub}");
    let long = sub["job_id"].as_str().unwrap().to_string();
    within(Duration::from_secs(60), "the worker starts the long job", || async {
        worker.call(Method::GET, &format!("/v1/jobs/{long}"), None, None).await.2["status"] == "running"
    })
    .await;
    let asked = Instant::now();
    let (st, _, j) = r1.call(Method::DELETE, &format!("/v1/jobs/{long}"), None, None).await;
    assert_eq!((st, j["status"].as_str()), (200, Some("cancelled")), "{j}");
    println!(
        "scale-out ({}): a job cancelled on a replica stopped on the worker in {} ms",
        db.kind().as_str(),
        asked.elapsed().as_millis()
    );
    within(Duration::from_secs(2), "the worker's solver stops", || async {
        worker.call(Method::GET, "/healthz", None, None).await.2["jobs_running_here"] == 0
    })
    .await;
    if db.kind() == hycbf::store::StoreKind::Postgres {
        let m = metrics(&r1).await;
        assert_eq!(metric(&m, "hycbf_store_listening"), 1.0, "replicas LISTEN on PostgreSQL: {m}");
    }
    for s in [&worker, &r1, &r2] {
        assert!(!s.stderr().contains("panicked"), "{}", s.stderr());
    }
}

/// One process of the crash test.
struct Node {
    srv: Option<ChildServer>,
    args: Vec<String>,
}

async fn spawn(db: &TestDb, log: &Path, args: &[String]) -> ChildServer {
    let srv = Serve::new(BIN)
        .db(db.arg())
        .clear_hycbf_env()
        .args(["--solver-priority", "normal", "--solver-threads", "1"])
        .args(["--job-stale-secs", "1", "--job-max-attempts", "1000"])
        .args(args)
        .env("HYCBF_LOG", "info,sqlx=warn,tower_http=warn")
        .stderr(Stderr::Append(log.to_path_buf()))
        .startup_timeout(Duration::from_secs(30))
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    srv.wait_healthy(Duration::from_secs(30)).await.unwrap_or_else(|e| panic!("{e}"));
    srv
}

fn seed() -> u64 {
    match std::env::var("HYCBF_CRASH_SEED") {
        Ok(s) => s.parse().expect("HYCBF_CRASH_SEED must be an unsigned integer"),
        Err(_) => std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64,
    }
}

async fn sigkill_across_processes_completes_every_job_once(db: TestDb) {
    let seed = seed();
    println!("scale-out crash test seed {seed} (HYCBF_CRASH_SEED={seed} replays the schedule)");
    let mut rng = SplitMix64::new(seed);
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("servers.log");
    let c = reqwest::Client::builder().timeout(Duration::from_secs(10)).build().unwrap();
    let roles = [vec!["--workers", "1"], vec!["--workers", "1"], vec!["--workers", "0"]];
    let mut nodes = Vec::new();
    for r in &roles {
        let args: Vec<String> = r.iter().map(|s| s.to_string()).collect();
        nodes.push(Node { srv: Some(spawn(&db, &log, &args).await), args });
    }
    let mut acked: Vec<(String, String)> = Vec::new();
    let mut next = 0usize;
    let (mut kills, mut storing_kills, mut takeovers_possible) = (0usize, 0usize, 0usize);
    let phase = Instant::now();
    while kills < 16 && phase.elapsed() < Duration::from_secs(45) {
        // Keep a few jobs queued, POSTed to whichever process is up.
        for _ in 0..2 {
            let live: Vec<&ChildServer> = nodes.iter().filter_map(|n| n.srv.as_ref()).collect();
            let srv = live[(rng.next_u64() % live.len() as u64) as usize];
            let spec = acc(&format!("shared-{next}"), [21, 31, 31], 4.0 + 0.25 * next as f64);
            next += 1;
            let r = c.post(srv.url("/v1/automata")).json(&spec).send().await.unwrap();
            assert!(r.status().is_success(), "{}", r.status());
            let b: Value = r.json().await.unwrap();
            acked.push((b["id"].as_str().unwrap().into(), b["job_id"].as_str().unwrap().into()));
        }
        tokio::time::sleep(Duration::from_millis(20 + rng.next_u64() % 1500)).await;
        // Kill a random process: a worker mostly, the replica now and then.
        let k = match rng.next_u64() % 5 {
            0 => 2,
            n => (n % 2) as usize,
        };
        let Some(mut srv) = nodes[k].srv.take() else { continue };
        if let Ok(r) = c.get(srv.url("/metrics")).send().await {
            let text = r.text().await.unwrap_or_default();
            if text.contains("hycbf_jobs_running_here 1") {
                takeovers_possible += 1;
            }
        }
        let storing = {
            let mut any = false;
            for (_, job) in acked.iter().rev().take(8) {
                if let Ok(r) = c.get(srv.url(&format!("/v1/jobs/{job}"))).send().await {
                    let j: Value = r.json().await.unwrap_or(Value::Null);
                    any |= j["status"] == "running" && j["progress"]["stage"] == "storing";
                }
            }
            any
        };
        srv.kill().unwrap();
        kills += 1;
        storing_kills += usize::from(storing);
        // Sometimes the process stays down past the stale time, so another one takes its job over.
        if rng.next_u64() % 2 == 0 {
            tokio::time::sleep(Duration::from_millis(1200 + rng.next_u64() % 1000)).await;
        }
        nodes[k].srv = Some(spawn(&db, &log, &nodes[k].args).await);
    }
    assert!(kills >= 12, "only {kills} kills");
    // Every acknowledged job succeeds.
    let any = nodes[2].srv.as_ref().unwrap();
    let started = Instant::now();
    loop {
        let mut pending = 0;
        for (_, job) in &acked {
            let (s, j) = {
                let r = c.get(any.url(&format!("/v1/jobs/{job}"))).send().await.unwrap();
                (r.status().as_u16(), r.json::<Value>().await.unwrap())
            };
            assert_eq!(s, 200, "acknowledged job {job} is lost: {j}");
            match j["status"].as_str().unwrap() {
                "succeeded" => {}
                "queued" | "running" => pending += 1,
                other => panic!("job {job} ended {other}: {j}"),
            }
        }
        if pending == 0 {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(240), "{pending} jobs pending");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    for n in &mut nodes {
        let mut srv = n.srv.take().unwrap();
        srv.stop(Duration::from_secs(60)).unwrap_or_else(|e| panic!("graceful stop: {e}"));
    }
    // The audit: one completion per job, every grid verifies, nothing else completed.
    let store = db.open().await;
    assert_eq!(store.integrity_check().await.unwrap(), ["ok"]);
    let grids = store.verify_all_grids().await.unwrap();
    assert!(grids.corrupt.is_empty(), "{:?}", grids.corrupt);
    let mut writers = std::collections::HashSet::new();
    let mut attempts = 0;
    for (id, job) in &acked {
        let j = store.job(job).await.unwrap().unwrap();
        assert_eq!(j.status, JobStatus::Succeeded);
        let done = store.completions(job).await.unwrap();
        assert_eq!(done.len(), 1, "job {job} must complete exactly once: {done:?}");
        assert_eq!(done[0].attempt, j.attempts);
        assert_eq!(store.grid_list(id).await.unwrap().len(), 10);
        writers.insert(done[0].pid);
        attempts += j.attempts;
    }
    let (all, distinct) = store.completion_counts().await.unwrap();
    assert_eq!((all, distinct), (acked.len() as i64, acked.len() as i64), "a job completed twice, or a stray one");
    assert_eq!(grids.verified, 10 * acked.len());
    println!(
        "scale-out crash test ({}): 3 processes (2 workers, 1 replica), {kills} SIGKILLs ({storing_kills} while a result \
         was being stored, {takeovers_possible} of a process running a job) in {:.1} s; {} jobs acknowledged, all \
         succeeded with exactly one completion each, written by {} distinct processes; {attempts} attempts in all; \
         {} grids verified; nothing lost",
        db.kind().as_str(),
        phase.elapsed().as_secs_f64(),
        acked.len(),
        writers.len(),
        grids.verified
    );
}

hycbf_testkit::store_tests!(
    replicas_see_results_and_deletions_within_two_seconds,
    sigkill_across_processes_completes_every_job_once,
);
