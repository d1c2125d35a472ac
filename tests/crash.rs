//! Crash safety against the real binary: SIGKILL at random moments (while jobs run, while their
//! results are written, while specs are POSTed), restarts on the same database, and then proof
//! that nothing acknowledged was lost, no job completed twice and every grid verifies. Also a
//! write lock held by another connection (busy retries) and a full database (a size cap that
//! yields a real SQLITE_FULL; an ignored variant on a small tmpfs). Solves write checkpoints, so
//! a killed job resumes where its last checkpoint left it: the work lost per kill (solver steps
//! done after the last checkpoint) is counted, and a job killed past half way finishes with the
//! grids of an uninterrupted run. Each runs on a SQLite file
//! (`sqlite::NAME`) and on a PostgreSQL database (`postgres::NAME`), where the lock is a table
//! lock held past `lock_timeout` and the cap is the store's own.
//!
//! The random schedule is seeded: the seed is printed, `HYCBF_CRASH_SEED=N` repeats it.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hycbf::jobs::{self, CancelToken, JobOutcome};
use hycbf::montecarlo::SplitMix64;
use hycbf::spec::Automaton;
use hycbf::store::{JobStatus, Store, StoreError, StoreLocation, StoreOptions};
use hycbf::ValueGrid;
use hycbf_testkit::db::{scalar, TestDb};
use hycbf_testkit::fixtures::acc;
use hycbf_testkit::server::{ChildServer, Serve, Stderr};
use serde_json::Value;
use sha2::{Digest, Sha256};

const BIN: &str = env!("CARGO_BIN_EXE_hycbf");

/// A job of about half a second to a few seconds in the dev profile (0.7 s on an idle core).
fn medium(k: usize) -> Value {
    acc(&format!("crash-{k}"), [31, 41, 41], 6.0 + 0.25 * k as f64)
}

/// Uniform in `lo..hi` from the seeded generator, so a failing schedule can be replayed.
fn range(rng: &mut SplitMix64, lo: u64, hi: u64) -> u64 {
    lo + rng.next_u64() % (hi - lo).max(1)
}

fn seed() -> u64 {
    match std::env::var("HYCBF_CRASH_SEED") {
        Ok(s) => s.parse().expect("HYCBF_CRASH_SEED must be an unsigned integer"),
        Err(_) => std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64,
    }
}

/// A server process on a database file, its log appended to `log`: the test kit's harness with
/// the crash tests' flags (a killed server's jobs are reclaimed after a second, and never failed
/// for their number of attempts).
async fn start(db: &TestDb, log: &Path, extra: &[&str]) -> ChildServer {
    let srv = Serve::new(BIN)
        .db(db.arg())
        .clear_hycbf_env()
        .args(["--solver-priority", "normal", "--solver-threads", "2"])
        .args(["--job-stale-secs", "1", "--job-max-attempts", "1000"])
        .args(extra)
        .env("HYCBF_LOG", "info,sqlx=warn,tower_http=warn")
        .stderr(Stderr::Append(log.to_path_buf()))
        .startup_timeout(Duration::from_secs(30))
        .spawn()
        .unwrap_or_else(|e| panic!("{e}; log:\n{}", tail(log)));
    if let Err(e) = srv.wait_healthy(Duration::from_secs(30)).await {
        panic!("{e}; log:\n{}", tail(log));
    }
    srv
}

/// SIGKILL: no shutdown code runs.
fn kill(mut srv: ChildServer) {
    srv.kill().unwrap();
}

/// SIGTERM and wait for the graceful shutdown.
fn stop(mut srv: ChildServer) {
    if let Err(e) = srv.stop(Duration::from_secs(120)) {
        panic!("graceful shutdown exits 0, got {e}");
    }
}

fn tail(log: &Path) -> String {
    let s = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(40)..].join("\n")
}

fn client() -> reqwest::Client {
    reqwest::Client::builder().timeout(Duration::from_secs(10)).build().unwrap()
}

async fn get_json(c: &reqwest::Client, url: &str) -> (u16, Value) {
    let r = c.get(url).send().await.unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap_or(Value::Null))
}

/// An acknowledged submission: the POST answered 2xx with these ids.
#[derive(Debug, Clone)]
struct Acked {
    id: String,
    job_id: String,
}

async fn submit(c: &reqwest::Client, srv: &ChildServer, spec: &Value) -> Acked {
    let r = c.post(srv.url("/v1/automata")).json(spec).send().await.unwrap();
    let status = r.status().as_u16();
    let body: Value = r.json().await.unwrap();
    assert!(status == 202 || status == 200, "{status} {body}");
    Acked { id: body["id"].as_str().unwrap().into(), job_id: body["job_id"].as_str().unwrap().into() }
}

/// Polls every job until all have succeeded; panics on a failed or cancelled one.
async fn wait_all_succeeded(c: &reqwest::Client, srv: &ChildServer, acked: &[Acked], limit: Duration, log: &Path) {
    let started = Instant::now();
    loop {
        let mut pending = 0;
        for a in acked {
            let (s, j) = get_json(c, &srv.url(&format!("/v1/jobs/{}", a.job_id))).await;
            assert_eq!(s, 200, "job {} must exist: {j}", a.job_id);
            match j["status"].as_str().unwrap() {
                "succeeded" => {}
                "queued" | "running" => pending += 1,
                other => panic!("job {} ended {other}: {j}\nlog:\n{}", a.job_id, tail(log)),
            }
        }
        if pending == 0 {
            return;
        }
        assert!(started.elapsed() < limit, "{pending} jobs still pending after {limit:?}; log:\n{}", tail(log));
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Downloads every grid of the automaton, checks its checksum; returns how many.
async fn download_and_verify(c: &reqwest::Client, srv: &ChildServer, id: &str) -> usize {
    let (s, list) = get_json(c, &srv.url(&format!("/v1/automata/{id}/grids"))).await;
    assert_eq!(s, 200, "{list}");
    let grids = list["grids"].as_array().unwrap();
    assert_eq!(grids.len(), 2 * 3 + 4, "every grid of {id} is stored: {list}");
    for g in grids {
        let r = c.get(srv.url(g["url"].as_str().unwrap())).send().await.unwrap();
        assert_eq!(r.status(), 200, "{g}");
        let bytes = r.bytes().await.unwrap();
        let grid = ValueGrid::from_npy_bytes(&bytes, "download").unwrap();
        let raw: Vec<u8> = grid.values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let digest: String = Sha256::digest(&raw).iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(g["checksum"].as_str().unwrap(), digest, "grid {g} of {id}");
    }
    grids.len()
}

/// Opens the file with the library's store and checks it: integrity, every grid's SHA-256, and
/// exactly one completion per job that succeeded (none for the others). Returns (grids verified,
/// completions).
async fn audit(db: &TestDb, acked: &[Acked]) -> (usize, usize) {
    let store = db.open().await;
    assert_eq!(store.integrity_check().await.unwrap(), ["ok"], "PRAGMA integrity_check");
    let audit = store.verify_all_grids().await.unwrap();
    assert!(audit.corrupt.is_empty(), "corrupt grids: {:?}", audit.corrupt);
    let mut completions = 0;
    for a in acked {
        let job = store.job(&a.job_id).await.unwrap().unwrap_or_else(|| panic!("job {} is lost", a.job_id));
        assert_eq!(job.automaton_id, a.id);
        assert!(store.automaton(&a.id).await.unwrap().is_some(), "automaton {} is lost", a.id);
        let done = store.completions(&a.job_id).await.unwrap();
        if job.status == JobStatus::Succeeded {
            assert_eq!(done.len(), 1, "job {} must complete exactly once: {done:?}", a.job_id);
            assert_eq!(done[0].attempt, job.attempts, "the completion is the job's last attempt");
            assert_eq!(done[0].grids, 10);
            assert_eq!(store.grid_list(&a.id).await.unwrap().len(), 10);
        } else {
            assert!(done.is_empty(), "an unfinished job has no completion: {done:?}");
        }
        completions += done.len();
    }
    // Nothing else completed either (no row for a job outside the list, no second row anywhere).
    let (all, distinct) = store.completion_counts().await.unwrap();
    assert_eq!(all, distinct, "a job completed twice");
    store.close().await;
    (audit.verified, completions)
}

/// What the jobs were doing when a kill landed.
#[derive(Debug, Default)]
struct KillStats {
    kills: usize,
    /// A job was in the `encoding` or `storing` stage (its result about to be or being written).
    storing: usize,
    /// A job was running its solver.
    solving: usize,
    /// No job was running (between jobs, or during start-up and reclaiming).
    idle: usize,
    /// Kills in the storing stage whose write had committed just before (the job kept that attempt).
    storing_committed: usize,
    /// Per kill of a running solve: the steps it had done (as last reported) and those done since
    /// its last checkpoint, which the restart recomputes (none when the solve was kept already).
    lost: Vec<(i64, i64)>,
}

/// Whether `automaton_id`'s solve (the small ACC specs have one) is finished and kept in the
/// store's solve cache, read while no server runs.
async fn solve_kept(db: &TestDb, automaton_id: &str) -> bool {
    let store = db.open().await;
    let kept = scalar(&store, "SELECT COUNT(*) FROM solve_uses WHERE automaton_id = $1", &[automaton_id.into()]).await;
    store.close().await;
    kept > 0
}

/// The step of the latest checkpoint of `automaton_id`'s running solve (0 without one), read
/// from the store while no server runs.
async fn checkpoint_step(db: &TestDb, automaton_id: &str) -> i64 {
    let store = db.open().await;
    let step = scalar(
        &store,
        "SELECT COALESCE(MAX(step), 0) FROM checkpoints WHERE automaton_id = $1",
        &[automaton_id.into()],
    )
    .await;
    store.close().await;
    step
}

/// The stage of every unfinished job: (job id, status, stage, attempts, step).
async fn snapshot(c: &reqwest::Client, srv: &ChildServer, acked: &[Acked]) -> Vec<(String, String, String, i64, i64)> {
    let mut out = Vec::new();
    for a in acked {
        let Ok(r) = c.get(srv.url(&format!("/v1/jobs/{}", a.job_id))).send().await else { continue };
        let Ok(j) = r.json::<Value>().await else { continue };
        let status = j["status"].as_str().unwrap_or("").to_string();
        if status == "succeeded" {
            continue;
        }
        let stage = j["progress"]["stage"].as_str().unwrap_or("").to_string();
        let step = j["progress"]["step"].as_i64().unwrap_or(0);
        out.push((a.job_id.clone(), status, stage, j["attempts"].as_i64().unwrap_or(0), step));
    }
    out
}

fn is_storing(stage: &str) -> bool {
    stage == jobs::STAGE_STORING || stage == jobs::STAGE_ENCODING
}

async fn sigkill_at_random_moments_loses_nothing_and_completes_each_job_once(db: TestDb) {
    let seed = seed();
    println!("crash test seed {seed} (HYCBF_CRASH_SEED={seed} replays the schedule)");
    let mut rng = SplitMix64::new(seed);
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("server.log");
    let c = client();
    let workers = ["--workers", "2", "--checkpoint-secs", "0.1"];
    let mut srv = start(&db, &log, &workers).await;
    let mut acked = Vec::new();
    let mut next = 0;
    for _ in 0..4 {
        acked.push(submit(&c, &srv, &medium(next)).await);
        next += 1;
    }

    let mut stats = KillStats::default();
    // Kills in the storing stage, to see after the restart whether that attempt committed.
    let mut storing_kills: Vec<(String, i64)> = Vec::new();
    let target = 24;
    let phase = Instant::now();
    while stats.kills < target && phase.elapsed() < Duration::from_secs(50) {
        // Keep work queued so that kills keep landing on running jobs.
        let unfinished = snapshot(&c, &srv, &acked).await;
        if unfinished.len() < 3 {
            for _ in 0..2 {
                acked.push(submit(&c, &srv, &medium(next)).await);
                next += 1;
            }
        }
        let at_kill = match range(&mut rng, 0, 3) {
            // A random moment after the start.
            0 => {
                tokio::time::sleep(Duration::from_millis(range(&mut rng, 20, 1500))).await;
                snapshot(&c, &srv, &acked).await
            }
            // The moment a result is being encoded or written.
            1 => {
                let until = Instant::now() + Duration::from_secs(4);
                loop {
                    let s = snapshot(&c, &srv, &acked).await;
                    if Instant::now() > until || s.iter().any(|j| j.1 == "running" && is_storing(&j.2)) {
                        break s;
                    }
                    tokio::time::sleep(Duration::from_millis(2)).await;
                }
            }
            // A random moment while a solver runs.
            _ => {
                let until = Instant::now() + Duration::from_secs(3);
                loop {
                    let s = snapshot(&c, &srv, &acked).await;
                    if Instant::now() > until || s.iter().any(|j| j.1 == "running" && j.2.starts_with("refine")) {
                        break;
                    }
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                tokio::time::sleep(Duration::from_millis(range(&mut rng, 0, 400))).await;
                snapshot(&c, &srv, &acked).await
            }
        };
        kill(srv);
        stats.kills += 1;
        let running: Vec<_> = at_kill.iter().filter(|j| j.1 == "running").collect();
        if let Some(j) = running.iter().find(|j| is_storing(&j.2)) {
            stats.storing += 1;
            storing_kills.push((j.0.clone(), j.3));
        } else if running.is_empty() {
            stats.idle += 1;
        } else {
            stats.solving += 1;
        }
        for j in running.iter().filter(|j| j.2.starts_with("refine")) {
            let a = acked.iter().find(|a| a.job_id == j.0).expect("a listed job");
            // A solve kept in the store before the kill (its job still busy after it) loses nothing.
            let lost = if solve_kept(&db, &a.id).await { 0 } else { (j.4 - checkpoint_step(&db, &a.id).await).max(0) };
            stats.lost.push((j.4, lost));
        }
        srv = start(&db, &log, &workers).await;
    }
    assert!(stats.kills >= 20, "only {} kills in the time allowed: {stats:?}", stats.kills);

    wait_all_succeeded(&c, &srv, &acked, Duration::from_secs(180), &log).await;
    let mut downloaded = 0;
    let mut attempts = 0;
    let mut most = 0;
    for a in &acked {
        downloaded += download_and_verify(&c, &srv, &a.id).await;
        let (_, j) = get_json(&c, &srv.url(&format!("/v1/jobs/{}", a.job_id))).await;
        attempts += j["attempts"].as_i64().unwrap();
        most = most.max(j["attempts"].as_i64().unwrap());
        for (job, attempt) in &storing_kills {
            if *job == a.job_id && j["attempts"].as_i64() == Some(*attempt) {
                stats.storing_committed += 1;
            }
        }
    }
    let (_, health) = get_json(&c, &srv.url("/healthz")).await;
    assert_eq!(health["status"], "ok", "{health}");
    stop(srv);
    let (verified, completions) = audit(&db, &acked).await;
    assert_eq!(completions, acked.len(), "one completion per job");
    assert_eq!(verified, downloaded, "the store holds exactly the grids served");
    let (done, lost): (i64, i64) = stats.lost.iter().fold((0, 0), |(d, l), x| (d + x.0, l + x.1));
    println!(
        "work lost: {} kills of a running solve had done {done} steps; {lost} of them came after the last \
         checkpoint and were recomputed ({:.1} per kill, {:.0}% of the work done)",
        stats.lost.len(),
        lost as f64 / stats.lost.len().max(1) as f64,
        100.0 * lost as f64 / done.max(1) as f64
    );
    println!(
        "crash test: survived {} SIGKILLs ({} while a result was encoded or stored, {} of them after its commit; \
         {} while solving; {} with no job running) in {:.1} s; {} jobs acknowledged, {} succeeded, {} completions \
         (exactly one each), {} attempts in all (at most {most} for one job); {} grids downloaded and checksum-verified over HTTP, {} verified \
         in the store; integrity_check ok; nothing lost",
        stats.kills,
        stats.storing,
        stats.storing_committed,
        stats.solving,
        stats.idle,
        phase.elapsed().as_secs_f64(),
        acked.len(),
        acked.len(),
        completions,
        attempts,
        downloaded,
        verified,
    );
}

async fn sigkill_during_posts_loses_no_acknowledged_job(db: TestDb) {
    let base = seed();
    println!("POST crash test seed {base} (HYCBF_CRASH_SEED={base} replays it)");
    let mut rng = SplitMix64::new(base ^ 0x5eed);
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("server.log");
    let c = client();
    let mut srv = start(&db, &log, &["--workers", "1"]).await;
    let acked: Arc<Mutex<Vec<Acked>>> = Arc::new(Mutex::new(Vec::new()));
    let mut unanswered = 0usize;
    let rounds = 10;
    for round in 0..rounds {
        let posters: Vec<_> = (0..2)
            .map(|p| {
                let url = srv.url("/v1/automata");
                let acked = acked.clone();
                let c = reqwest::Client::builder().timeout(Duration::from_secs(5)).build().unwrap();
                tokio::spawn(async move {
                    let mut lost = 0;
                    for i in 0..8 {
                        let spec = acc(&format!("post-{round}-{p}-{i}"), [8, 11, 11], 3.0);
                        match c.post(&url).json(&spec).send().await {
                            Ok(r) if r.status().is_success() => {
                                let b: Value = r.json().await.unwrap_or(Value::Null);
                                // A 2xx whose body was cut by the kill is not acknowledged.
                                if let (Some(id), Some(job)) = (b["id"].as_str(), b["job_id"].as_str()) {
                                    acked.lock().unwrap().push(Acked { id: id.into(), job_id: job.into() });
                                } else {
                                    lost += 1;
                                }
                            }
                            Ok(r) => panic!("POST answered {}", r.status()),
                            Err(_) => {
                                lost += 1;
                                break;
                            }
                        }
                        tokio::time::sleep(Duration::from_millis(3)).await;
                    }
                    lost
                })
            })
            .collect();
        tokio::time::sleep(Duration::from_millis(range(&mut rng, 5, 120))).await;
        kill(srv);
        for p in posters {
            unanswered += p.await.unwrap();
        }
        srv = start(&db, &log, &["--workers", "1"]).await;
    }
    let acked = acked.lock().unwrap().clone();
    assert!(!acked.is_empty(), "some POSTs were answered");
    // Every acknowledged job is there at once after the restart, and then runs to success.
    for a in &acked {
        let (s, j) = get_json(&c, &srv.url(&format!("/v1/jobs/{}", a.job_id))).await;
        assert_eq!(s, 200, "acknowledged job {} must survive: {j}", a.job_id);
    }
    wait_all_succeeded(&c, &srv, &acked, Duration::from_secs(120), &log).await;
    stop(srv);
    // Unacknowledged POSTs may or may not have been stored; whatever was stored is whole.
    let store = db.open().await;
    let (_, stored) = store.list_automata(10_000, 0).await.unwrap();
    let orphans = scalar(
        &store,
        "SELECT COUNT(*) FROM automata a LEFT JOIN jobs j ON j.automaton_id = a.id WHERE j.id IS NULL",
        &[],
    )
    .await;
    assert_eq!(orphans, 0, "every stored spec has its job");
    store.close().await;
    let (verified, completions) = audit(&db, &acked).await;
    assert_eq!(completions, acked.len());
    println!(
        "POST crash test: {rounds} SIGKILLs during POSTs; {} POSTs acknowledged, all stored and succeeded with one \
         completion each; {unanswered} POSTs cut off by a kill; {stored} automata stored; {verified} grids verified",
        acked.len()
    );
}

/// A second connection that holds the write lock of the store until the caller ends it: SQLite's
/// (`BEGIN IMMEDIATE`), or on PostgreSQL an EXCLUSIVE lock of the jobs table (readers pass,
/// writers wait, as on SQLite).
enum Locker {
    Sqlite(sqlx::sqlite::SqliteConnection),
    Postgres(sqlx::postgres::PgConnection),
}

async fn write_locked(db: &TestDb) -> Locker {
    use sqlx::Connection;
    match db.location() {
        StoreLocation::Sqlite(path) => {
            let mut locker =
                sqlx::sqlite::SqliteConnection::connect_with(&sqlx::sqlite::SqliteConnectOptions::new().filename(path))
                    .await
                    .unwrap();
            sqlx::query("BEGIN IMMEDIATE").execute(&mut locker).await.unwrap();
            Locker::Sqlite(locker)
        }
        StoreLocation::Postgres(url) => {
            let mut locker = sqlx::postgres::PgConnection::connect(url).await.unwrap();
            sqlx::query("BEGIN").execute(&mut locker).await.unwrap();
            sqlx::query("LOCK TABLE jobs IN EXCLUSIVE MODE").execute(&mut locker).await.unwrap();
            Locker::Postgres(locker)
        }
    }
}

impl Locker {
    /// Ends the locking transaction with `sql` (`COMMIT` or `ROLLBACK`) and closes the connection.
    async fn end(self, sql: &str) {
        use sqlx::Connection;
        match self {
            Locker::Sqlite(mut c) => {
                sqlx::query(sql).execute(&mut c).await.unwrap();
                c.close().await.unwrap();
            }
            Locker::Postgres(mut c) => {
                sqlx::query(sql).execute(&mut c).await.unwrap();
                c.close().await.unwrap();
            }
        }
    }
}

/// A second connection holds the write lock (BEGIN IMMEDIATE) far longer than the busy timeout
/// while a job finishes: the result write waits with back-off and succeeds once it is released.
async fn a_write_lock_held_past_the_busy_timeout_delays_a_job_but_does_not_fail_it(db: TestDb) {
    let spec = serde_json::to_vec(&acc("busy", [12, 15, 15], 3.0)).unwrap();
    let aut = Automaton::from_json(&spec).unwrap();
    let hold = Duration::from_millis(1500);
    let opts = |retries| StoreOptions {
        busy_timeout: Duration::from_millis(100),
        write_retries: retries,
        retry_base: Duration::from_millis(25),
        retry_max_pause: Duration::from_millis(400),
        ..StoreOptions::default()
    };

    // Without retries the lock makes the result write fail: the lock is real.
    {
        let store = Store::open_with(db.location(), opts(0)).await.unwrap();
        let job = store.submit(&aut.doc).await.unwrap().job().clone();
        let claimed = store.claim_job(&job.id).await.unwrap().unwrap();
        let locker = write_locked(&db).await;
        let synth = jobs::default_synthesizer();
        let r =
            jobs::execute(&store, &claimed, CancelToken::new(), &synth, None, Duration::from_millis(50), None).await;
        assert!(matches!(r, Err(StoreError::Busy { .. })), "{r:?}");
        let msg = r.unwrap_err().to_string();
        assert!(msg.contains("stayed locked by another connection while writing the result of job"), "{msg}");
        locker.end("ROLLBACK").await;
        assert_eq!(store.job(&job.id).await.unwrap().unwrap().status, JobStatus::Running, "nothing was written");
        assert!(store.grid_list(&job.automaton_id).await.unwrap().is_empty());
        store.delete_automaton(&job.automaton_id).await.unwrap();
        store.close().await;
    }

    let store = Store::open_with(db.location(), opts(8)).await.unwrap();
    let job = store.submit(&aut.doc).await.unwrap().job().clone();
    let claimed = store.claim_job(&job.id).await.unwrap().unwrap();
    let locker = write_locked(&db).await;
    let locked = Instant::now();
    let run = {
        let store = store.clone();
        tokio::spawn(async move {
            let synth = jobs::default_synthesizer();
            jobs::execute(&store, &claimed, CancelToken::new(), &synth, None, Duration::from_millis(50), None).await
        })
    };
    tokio::time::sleep(hold).await;
    assert!(!run.is_finished(), "the job cannot finish while the lock is held");
    assert!(store.busy_retries() > 0, "the result write met the lock and retried");
    assert_eq!(store.job(&job.id).await.unwrap().unwrap().status, JobStatus::Running);
    locker.end("COMMIT").await;
    let held = locked.elapsed();
    let outcome = run.await.unwrap().unwrap();
    assert_eq!(outcome, JobOutcome::Succeeded);
    let j = store.job(&job.id).await.unwrap().unwrap();
    assert_eq!(j.status, JobStatus::Succeeded);
    assert_eq!(store.completions(&job.id).await.unwrap().len(), 1);
    assert_eq!(store.verify_all_grids().await.unwrap().verified, 10);
    println!(
        "busy test: lock held {} ms against a 100 ms busy timeout; {} write retries; the job succeeded",
        held.as_millis(),
        store.busy_retries()
    );
    store.close().await;
}

/// A stale worker (its job reaped and claimed again) cannot write its result: the write is fenced
/// on the claim's attempt, and only the live claim completes the job.
async fn a_reaped_workers_result_is_refused(db: TestDb) {
    let spec = serde_json::to_vec(&acc("fence", [8, 11, 11], 3.0)).unwrap();
    let aut = Automaton::from_json(&spec).unwrap();
    let store = db.open().await;
    let job = store.submit(&aut.doc).await.unwrap().job().clone();
    let stale = store.claim_job(&job.id).await.unwrap().unwrap();
    let synth = jobs::default_synthesizer();
    let result =
        synth(&aut, &hycbf::synthesis::reuse::Direct, &|_| {}, &std::sync::atomic::AtomicBool::new(false)).unwrap();
    let encoded = hycbf::store::encode_synthesis(&aut, &result);
    tokio::time::sleep(Duration::from_millis(20)).await;
    let reclaimed = store.reclaim_stale(10, 5, &[]).await.unwrap();
    assert_eq!(reclaimed.len(), 1);
    assert!(!store.finish_success(&stale, &encoded).await.unwrap(), "queued again: the stale write is refused");
    let fresh = store.claim_job(&job.id).await.unwrap().unwrap();
    assert_eq!(fresh.attempts, stale.attempts + 1);
    assert!(!store.finish_success(&stale, &encoded).await.unwrap(), "claimed again: still refused");
    assert!(store.grid_list(&job.automaton_id).await.unwrap().is_empty(), "nothing of the refused write is kept");
    assert!(store.completions(&job.id).await.unwrap().is_empty());
    assert!(store.finish_success(&fresh, &encoded).await.unwrap());
    assert!(!store.finish_success(&fresh, &encoded).await.unwrap(), "a finished job cannot complete again");
    let done = store.completions(&job.id).await.unwrap();
    assert_eq!(done.len(), 1);
    assert_eq!(done[0].attempt, fresh.attempts);
    assert_eq!(done[0].pid, i64::from(std::process::id()));
    store.close().await;
}

/// Runs a full-database scenario against a server on `db`: `capped` are the extra serve flags
/// under which the big job's result does not fit, `uncapped` those with room again.
/// `small_fits`: a small result still fits in what is left after the failed write (true under the
/// page cap; on a full file system the failed write's WAL frames took the space).
async fn full_database_scenario(
    db: &TestDb,
    log: &Path,
    capped: Vec<String>,
    small_fits: bool,
    room_while_running: bool,
    make_room: impl FnOnce(),
) {
    let c = client();
    let big = acc("full-big", [31, 41, 41], 6.0);
    let small = acc("full-small", [8, 11, 11], 2.5);
    let cap: Vec<&str> = capped.iter().map(|s| s.as_str()).collect();
    let srv = start(db, log, &cap).await;
    let b = submit(&c, &srv, &big).await;
    let started = Instant::now();
    let job = loop {
        let (_, j) = get_json(&c, &srv.url(&format!("/v1/jobs/{}", b.job_id))).await;
        if j["status"] == "failed" || j["status"] == "succeeded" {
            break j;
        }
        assert!(started.elapsed() < Duration::from_secs(120), "{j}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert_eq!(job["status"], "failed", "the big result cannot fit: {job}");
    let err = job["error"].as_str().unwrap();
    assert!(err.starts_with("storage_full: the database is full"), "{err}");
    assert!(err.contains(&format!("while writing the result of job {} (10 grids", b.job_id)), "{err}");
    assert!(err.contains("nothing of it was kept"), "{err}");
    println!("full database: the job failed with: {err}");
    // The server is healthy, the earlier automaton is still served, nothing of the failed write stayed.
    let (_, health) = get_json(&c, &srv.url("/healthz")).await;
    assert_eq!(health["status"], "ok");
    let (s, e) = get_json(&c, &srv.url(&format!("/v1/automata/{}/grids", b.id))).await;
    assert_eq!(s, 409, "{e}");
    let (s, list) = get_json(&c, &srv.url("/v1/automata")).await;
    assert_eq!(s, 200, "{list}");
    let first = list["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["name"] == "full-first")
        .unwrap_or_else(|| panic!("{list}"))["id"]
        .as_str()
        .unwrap()
        .to_string();
    assert_eq!(download_and_verify(&c, &srv, &first).await, 10);
    {
        let store = db.open().await;
        assert_eq!(store.integrity_check().await.unwrap(), ["ok"]);
        assert!(store.grid_list(&b.id).await.unwrap().is_empty(), "the failed write rolled back");
        assert!(store.completions(&b.job_id).await.unwrap().is_empty());
        assert!(store.verify_all_grids().await.unwrap().corrupt.is_empty());
        store.close().await;
    }
    let mut later = Vec::new();
    let mut small_posted = false;
    if !small_fits {
        // The file system is full: a POST is refused with 507 storage_full (not a bare 500), or
        // stored if its few pages still fit.
        let r = c.post(srv.url("/v1/automata")).json(&small).send().await.unwrap();
        let status = r.status().as_u16();
        let body: Value = r.json().await.unwrap();
        if status == 507 {
            assert_eq!(body["error"]["code"], "storage_full", "{body}");
            let msg = body["error"]["message"].as_str().unwrap();
            assert!(msg.contains("the database is full") && msg.contains("the spec `full-small`"), "{msg}");
            println!("full file system: POST answered 507: {msg}");
        } else {
            assert!(status == 202, "{status} {body}");
            println!("full file system: a small POST still fitted");
            // Its job may fail with storage_full before there is room; it is POSTed again below.
            small_posted = true;
        }
    }
    if small_fits {
        later.push(submit(&c, &srv, &small).await);
        wait_all_succeeded(&c, &srv, &later, Duration::from_secs(60), log).await;
    }
    // With room again (on a file system: while the server runs, so its pooled connections that
    // saw the failure are used again), POSTing the spec again retries it and it succeeds, as do
    // new jobs.
    let srv = if room_while_running {
        make_room();
        srv
    } else {
        stop(srv);
        make_room();
        start(db, log, &[]).await
    };
    if small_posted {
        later.push(submit(&c, &srv, &small).await);
    }
    for k in 0..6 {
        later.push(submit(&c, &srv, &acc(&format!("full-after-{k}"), [8, 11, 11], 3.0 + 0.25 * k as f64)).await);
    }
    let again = submit(&c, &srv, &big).await;
    assert_eq!(again.job_id, b.job_id, "the same job is queued again");
    later.push(again.clone());
    wait_all_succeeded(&c, &srv, &later, Duration::from_secs(120), log).await;
    assert_eq!(download_and_verify(&c, &srv, &again.id).await, 10);
    stop(srv);
    let (verified, completions) = audit(db, &later).await;
    assert_eq!(completions, later.len());
    assert_eq!(verified, 10 * (later.len() + 1), "the first automaton's grids and every later one's");
}

/// Stores a first automaton with no cap, and returns the database size and that result's bytes.
async fn first_automaton(db: &TestDb, log: &Path) -> (u64, u64) {
    let c = client();
    let srv = start(db, log, &[]).await;
    let a = submit(&c, &srv, &acc("full-first", [31, 41, 41], 5.0)).await;
    wait_all_succeeded(&c, &srv, std::slice::from_ref(&a), Duration::from_secs(120), log).await;
    stop(srv);
    let store = db.open().await;
    let size = store.size_bytes().await.unwrap();
    let grids: u64 = store.grid_list(&a.id).await.unwrap().iter().map(|g| g.stored_bytes as u64).sum();
    store.close().await;
    (size, grids)
}

/// `--max-db-mb` caps the file (PRAGMA max_page_count): a result that does not fit is a real
/// SQLITE_FULL, which fails the job with `storage_full` and rolls back. On PostgreSQL the store
/// checks the database's size inside the write's transaction, with the same outcome.
async fn a_full_database_fails_the_job_cleanly_and_keeps_the_store_intact(db: TestDb) {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("server.log");
    let (size, grids) = first_automaton(&db, &log).await;
    // Room for the spec and the job, and for half of a result like the first one.
    let cap_mb = (size + grids / 2) as f64 / (1u64 << 20) as f64;
    println!("full database: {size} bytes after the first automaton ({grids} of grids); cap {cap_mb:.3} MiB");
    full_database_scenario(&db, &log, vec!["--max-db-mb".into(), format!("{cap_mb}")], true, false, || {}).await;
}

/// The same on a real full file system. Needs root (it mounts a tmpfs):
/// `cargo test --test crash -- --ignored --nocapture a_full_tmpfs`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "mounts a tmpfs: needs root"]
async fn a_full_tmpfs_fails_the_job_cleanly_and_keeps_the_store_intact() {
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("mnt");
    std::fs::create_dir(&mnt).unwrap();
    let log = dir.path().join("server.log");
    let mount = |opts: &str| {
        let st = Command::new("mount").args(["-t", "tmpfs", "-o", opts, "tmpfs"]).arg(&mnt).status().unwrap();
        assert!(st.success(), "mount -o {opts} failed (root needed)");
    };
    struct Unmount(PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(&self.0).status();
        }
    }
    mount("size=64m");
    let _guard = Unmount(mnt.clone());
    let db = TestDb::sqlite_at(mnt.join("full.db"));
    let (size, grids) = first_automaton(&db, &log).await;
    // Shrink the file system to what is used plus half of a result: the next result cannot fit.
    let used: u64 = std::fs::read_dir(&mnt).unwrap().map(|e| e.unwrap().metadata().unwrap().len()).sum();
    let kib = (used + grids / 2 + (64 << 10)) >> 10;
    let resize = |kib: u64| {
        let st = Command::new("mount").args(["-o", &format!("remount,size={kib}k")]).arg(&mnt).status().unwrap();
        assert!(st.success(), "remount to {kib} KiB failed");
    };
    resize(kib);
    println!("tmpfs: {size} bytes of database ({grids} of grids, {used} bytes of files); tmpfs now {kib} KiB");
    let remount = move || resize(64 << 10);
    full_database_scenario(&db, &log, vec![], false, true, remount).await;
}

/// A POST that cannot be stored for lack of room answers 507 `storage_full`, and the server keeps
/// serving what it has.
async fn a_post_to_a_full_database_answers_507(db: TestDb) {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("server.log");
    let size = {
        let store = db.open().await;
        let s = store.size_bytes().await.unwrap();
        store.close().await;
        s
    };
    let cap_mb = format!("{}", (size + (48 << 10)) as f64 / (1u64 << 20) as f64);
    let srv = start(&db, &log, &["--workers", "1", "--max-db-mb", &cap_mb]).await;
    let c = client();
    let mut stored = Vec::new();
    let refused = loop {
        assert!(stored.len() < 500, "48 KiB cannot hold 500 specs");
        let spec = acc(&format!("fill-{}", stored.len()), [8, 11, 11], 3.0);
        let r = c.post(srv.url("/v1/automata")).json(&spec).send().await.unwrap();
        let status = r.status().as_u16();
        let body: Value = r.json().await.unwrap();
        match status {
            202 => stored.push(body["job_id"].as_str().unwrap().to_string()),
            507 => break body,
            _ => panic!("{status} {body}"),
        }
    };
    assert_eq!(refused["error"]["code"], "storage_full", "{refused}");
    let msg = refused["error"]["message"].as_str().unwrap();
    assert!(msg.contains(&format!("while writing the spec `fill-{}` and its job", stored.len())), "{msg}");
    println!("POST to a full database after {} stored specs: 507 {msg}", stored.len());
    // Everything acknowledged is still there and the server is healthy.
    for j in &stored {
        assert_eq!(get_json(&c, &srv.url(&format!("/v1/jobs/{j}"))).await.0, 200);
    }
    assert_eq!(get_json(&c, &srv.url("/healthz")).await.1["status"], "ok");
    stop(srv);
    let store = db.open().await;
    assert_eq!(store.integrity_check().await.unwrap(), ["ok"]);
    assert!(store.verify_all_grids().await.unwrap().corrupt.is_empty());
    store.close().await;
}

/// A job SIGKILLed past half way: after the restart its solve continues from the last checkpoint
/// (the report says where), the steps recomputed are those after it, and the grids are those of
/// an uninterrupted run, bit for bit.
async fn a_job_killed_past_half_way_resumes_from_its_checkpoint_with_identical_grids(db: TestDb) {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("server.log");
    let c = client();
    let args = ["--workers", "1", "--checkpoint-secs", "0.2"];
    // Long enough (about 2,000 steps) that the job's progress, written once a second, is seen
    // between 60% and the end, and checkpoints (every 0.2 s) are written before it.
    let mut spec = acc("resume-after-kill", [51, 61, 61], 40.0);
    spec["solver"]["stop_on_convergence"] = serde_json::json!(false);
    let srv = start(&db, &log, &args).await;
    let a = submit(&c, &srv, &spec).await;
    let started = Instant::now();
    let at_kill = loop {
        let (_, j) = get_json(&c, &srv.url(&format!("/v1/jobs/{}", a.job_id))).await;
        assert!(j["status"] == "queued" || j["status"] == "running", "the job must still run when the kill comes: {j}");
        if j["status"] == "running" && j["progress"]["fraction"].as_f64().unwrap_or(0.0) >= 0.6 {
            break j["progress"]["step"].as_i64().unwrap();
        }
        assert!(started.elapsed() < Duration::from_secs(120), "no progress: {j}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    kill(srv);
    let saved = checkpoint_step(&db, &a.id).await;
    assert!(saved > 0, "a checkpoint was written before the kill at step {at_kill}");
    let srv = start(&db, &log, &args).await;
    wait_all_succeeded(&c, &srv, std::slice::from_ref(&a), Duration::from_secs(180), &log).await;
    let (_, doc) = get_json(&c, &srv.url(&format!("/v1/automata/{}", a.id))).await;
    let solve = &doc["report"]["transitions"][0]["solve"];
    assert_eq!(solve["resumed"]["step"].as_i64(), Some(saved), "the report says where it resumed: {solve}");
    let total = solve["steps"].as_i64().unwrap();
    assert!(saved * 2 > total, "resumed past half way: step {saved} of {total}");
    stop(srv);

    let aut = Automaton::from_json(&serde_json::to_vec(&spec).unwrap()).unwrap();
    let fresh = hycbf::synthesize(&aut, &|_| {}, &std::sync::atomic::AtomicBool::new(false)).unwrap();
    let store = db.open().await;
    for (key, values) in fresh.named_grids(&aut) {
        let stored = store.grid(&a.id, &key).await.unwrap().unwrap().decode(&a.id).unwrap();
        assert!(
            stored.values.iter().zip(values).all(|(x, y)| x.to_bits() == y.to_bits()),
            "grid {} is that of an uninterrupted run",
            key.file_stem()
        );
    }
    store.close().await;
    println!(
        "killed at step {at_kill} of {total} (the last progress report): resumed from the checkpoint at step {saved}, \
         {} steps recomputed ({:.1}% of the solve); identical grids",
        (at_kill - saved).max(0),
        100.0 * (at_kill - saved).max(0) as f64 / total as f64
    );
}

hycbf_testkit::store_tests!(
    a_job_killed_past_half_way_resumes_from_its_checkpoint_with_identical_grids,
    sigkill_at_random_moments_loses_nothing_and_completes_each_job_once,
    sigkill_during_posts_loses_no_acknowledged_job,
    a_write_lock_held_past_the_busy_timeout_delays_a_job_but_does_not_fail_it,
    a_reaped_workers_result_is_refused,
    a_full_database_fails_the_job_cleanly_and_keeps_the_store_intact,
    a_post_to_a_full_database_answers_507,
);
