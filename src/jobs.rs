//! The persistent job queue's workers: claim a queued synthesis, run it off the async runtime,
//! report progress, store the result (docs/contract.md, "Storage and jobs").
//!
//! Owns: the worker pool (claiming from the store, waking on new work, a reaper that re-queues jobs
//! whose process died), `execute` (one job from claim to its final status, shared with
//! `hycbf synth`), cancellation tokens, and the isolation of a synthesis: it runs on its own thread
//! under `catch_unwind`, on a rayon pool whose threads run at a lower priority than the HTTP
//! runtime, so a panicking or heavy job never takes the service down or starves `/filter`.
//! Every solve of a job's synthesis goes through the store's solve cache and checkpoints
//! (`solves`). It must not speak HTTP, and it never holds a database transaction while computing.

mod solves;

use std::collections::HashMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::{watch, Notify};
use tokio::task::JoinHandle;

use crate::error_code::JobErrorCode;
use crate::spec::{Automaton, SpecLimits};
use crate::store::{encode_synthesis, ClaimedJob, EncodedSynthesis, Store, StoreError};
use crate::synthesis::reuse::{Reusing, SolveRunner};
use crate::synthesis::{synthesize_with, Synthesis, SynthesisError, SynthesisProgress};
pub use solves::StoreSolves;

/// The synthesis a worker runs, with the runner its solves go through (backed by the store's
/// solve cache and checkpoints); the real one is `synthesize_with`, tests substitute their own.
pub type Synthesizer = Arc<
    dyn Fn(
            &Automaton,
            &dyn SolveRunner,
            &(dyn Fn(&SynthesisProgress) + Sync),
            &AtomicBool,
        ) -> Result<Synthesis, SynthesisError>
        + Send
        + Sync,
>;

/// The real synthesis (Algorithm 1).
pub fn default_synthesizer() -> Synthesizer {
    Arc::new(|aut, runner, progress, cancel| synthesize_with(aut, runner, progress, cancel))
}

/// The default of `JobConfig::checkpoint_every` (`--checkpoint-secs`).
pub const DEFAULT_CHECKPOINT_EVERY: Duration = Duration::from_secs(10);

/// Why a job was asked to stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum CancelReason {
    /// `DELETE /v1/jobs/{id}`: the job ends `cancelled`.
    User = 1,
    /// The process is shutting down: the job goes back to `queued` and resumes later.
    Shutdown = 2,
    /// The automaton was deleted, or another worker owns the job now: nothing is written.
    Gone = 3,
    /// The job ran longer than the server's `--max-job-secs`: the job ends `failed` (`time_limit`).
    TimeLimit = 4,
}

/// A cancellation flag the solver polls, with the reason of the first request.
#[derive(Debug, Default)]
pub struct CancelToken {
    flag: AtomicBool,
    reason: AtomicU8,
    /// How long the job may run; `execute` cancels it with `TimeLimit` once it has.
    time_limit: Option<Duration>,
}

impl CancelToken {
    pub fn new() -> Arc<CancelToken> {
        Arc::new(CancelToken::default())
    }

    /// A token that `execute` cancels (`TimeLimit`) once the job has run for `limit`.
    pub fn with_time_limit(limit: Option<Duration>) -> Arc<CancelToken> {
        Arc::new(CancelToken { time_limit: limit, ..CancelToken::default() })
    }

    /// Asks the job to stop; the first reason given sticks.
    pub fn cancel(&self, reason: CancelReason) {
        let _ = self.reason.compare_exchange(0, reason as u8, Ordering::SeqCst, Ordering::SeqCst);
        self.flag.store(true, Ordering::SeqCst);
    }

    pub fn flag(&self) -> &AtomicBool {
        &self.flag
    }

    pub fn reason(&self) -> Option<CancelReason> {
        match self.reason.load(Ordering::SeqCst) {
            1 => Some(CancelReason::User),
            2 => Some(CancelReason::Shutdown),
            3 => Some(CancelReason::Gone),
            4 => Some(CancelReason::TimeLimit),
            _ => None,
        }
    }
}

/// How a job ended.
#[derive(Debug, Clone, PartialEq)]
pub enum JobOutcome {
    Succeeded,
    Failed(String),
    Cancelled,
    /// Interrupted by a shutdown and queued again.
    Requeued,
    /// The job's row went away or changed hands; nothing was written.
    Gone,
}

impl JobOutcome {
    pub fn label(&self) -> &'static str {
        match self {
            JobOutcome::Succeeded => "succeeded",
            JobOutcome::Failed(_) => "failed",
            JobOutcome::Cancelled => "cancelled",
            JobOutcome::Requeued => "requeued",
            JobOutcome::Gone => "gone",
        }
    }
}

/// Settings of the worker pool.
#[derive(Clone)]
pub struct JobConfig {
    /// Jobs run at the same time.
    pub workers: usize,
    /// Threads of the solver pool shared by the workers.
    pub solver_threads: usize,
    /// The scheduling priority of the solver threads.
    pub solver_priority: SolverPriority,
    pub synthesizer: Synthesizer,
    /// How often a running job writes its progress and heartbeat (and looks for a cancel request).
    pub heartbeat: Duration,
    /// A running job whose heartbeat is older than this belongs to a dead process.
    pub stale_after: Duration,
    /// The longest a running solve goes without writing a checkpoint.
    pub checkpoint_every: Duration,
    /// How often idle workers look for work queued by other processes, and the reaper runs.
    pub poll: Duration,
    /// A job interrupted this many times is failed instead of re-queued.
    pub max_attempts: i64,
    /// A job running longer than this (from its claim, per attempt) fails with `time_limit`;
    /// `None`: no limit.
    pub max_job_time: Option<Duration>,
}

impl std::fmt::Debug for JobConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JobConfig")
            .field("workers", &self.workers)
            .field("solver_threads", &self.solver_threads)
            .field("solver_priority", &self.solver_priority)
            .field("heartbeat", &self.heartbeat)
            .field("stale_after", &self.stale_after)
            .field("checkpoint_every", &self.checkpoint_every)
            .field("poll", &self.poll)
            .field("max_attempts", &self.max_attempts)
            .field("max_job_time", &self.max_job_time)
            .finish()
    }
}

/// The default of `JobConfig::max_job_time` (`--max-job-secs`).
pub const DEFAULT_MAX_JOB_TIME: Duration = Duration::from_secs(3600);

/// The number of cores, as the operating system reports it.
pub fn available_cores() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

impl Default for JobConfig {
    fn default() -> Self {
        let cores = available_cores();
        JobConfig {
            workers: cores.saturating_sub(1).max(1),
            solver_threads: cores,
            solver_priority: SolverPriority::Idle,
            synthesizer: default_synthesizer(),
            heartbeat: Duration::from_secs(1),
            stale_after: Duration::from_secs(5),
            checkpoint_every: DEFAULT_CHECKPOINT_EVERY,
            poll: Duration::from_secs(1),
            max_attempts: 5,
            max_job_time: Some(DEFAULT_MAX_JOB_TIME),
        }
    }
}

/// Counters the metrics endpoint exports.
#[derive(Debug, Default)]
pub struct JobCounters {
    pub succeeded: AtomicU64,
    pub failed: AtomicU64,
    pub cancelled: AtomicU64,
    pub requeued: AtomicU64,
    pub reclaimed: AtomicU64,
}

impl JobCounters {
    fn count(&self, outcome: &JobOutcome) {
        let c = match outcome {
            JobOutcome::Succeeded => &self.succeeded,
            JobOutcome::Failed(_) => &self.failed,
            JobOutcome::Cancelled => &self.cancelled,
            JobOutcome::Requeued => &self.requeued,
            JobOutcome::Gone => return,
        };
        c.fetch_add(1, Ordering::Relaxed);
    }
}

struct PoolShared {
    store: Store,
    config: JobConfig,
    solver_pool: Option<Arc<rayon::ThreadPool>>,
    wake: Notify,
    stopping: watch::Sender<bool>,
    running: Mutex<HashMap<String, Arc<CancelToken>>>,
    counters: JobCounters,
}

/// The worker pool of one server process.
pub struct JobPool {
    shared: Arc<PoolShared>,
    tasks: Mutex<Vec<JoinHandle<()>>>,
}

impl JobPool {
    /// Starts the workers and the reaper on the current tokio runtime.
    pub fn start(store: Store, config: JobConfig) -> JobPool {
        let solver_pool = build_solver_pool(config.solver_threads, config.solver_priority);
        let (stopping, _) = watch::channel(false);
        let shared = Arc::new(PoolShared {
            store,
            config,
            solver_pool,
            wake: Notify::new(),
            stopping,
            running: Mutex::new(HashMap::new()),
            counters: JobCounters::default(),
        });
        let mut tasks = Vec::new();
        for w in 0..shared.config.workers {
            tasks.push(tokio::spawn(worker_loop(shared.clone(), w)));
        }
        // A pool without workers (a replica) runs no jobs and leaves reclaiming to those that do.
        if shared.config.workers > 0 {
            tasks.push(tokio::spawn(reaper_loop(shared.clone())));
        }
        JobPool { shared, tasks: Mutex::new(tasks) }
    }

    /// Wakes an idle worker: a job was queued.
    pub fn notify(&self) {
        self.shared.wake.notify_one();
    }

    /// Signals the job's token if it runs in this process; false otherwise.
    pub fn cancel(&self, job_id: &str, reason: CancelReason) -> bool {
        let running = self.shared.running.lock().unwrap_or_else(|e| e.into_inner());
        match running.get(job_id) {
            Some(t) => {
                t.cancel(reason);
                true
            }
            None => false,
        }
    }

    /// Jobs running in this process.
    pub fn running_here(&self) -> usize {
        self.shared.running.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    pub fn counters(&self) -> &JobCounters {
        &self.shared.counters
    }

    pub fn workers(&self) -> usize {
        self.shared.config.workers
    }

    /// Stops claiming and asks running solves to stop at their next step; they go back to the queue.
    pub fn begin_shutdown(&self) {
        self.shared.stopping.send_replace(true);
        self.shared.wake.notify_waiters();
        let running = self.shared.running.lock().unwrap_or_else(|e| e.into_inner());
        for t in running.values() {
            t.cancel(CancelReason::Shutdown);
        }
    }

    /// `begin_shutdown`, then waits (at most `timeout`) for the workers to put their jobs back.
    pub async fn shutdown(&self, timeout: Duration) {
        self.begin_shutdown();
        let tasks: Vec<JoinHandle<()>> = std::mem::take(&mut *self.tasks.lock().unwrap_or_else(|e| e.into_inner()));
        let all = async {
            for t in tasks {
                let _ = t.await;
            }
        };
        if tokio::time::timeout(timeout, all).await.is_err() {
            tracing::warn!(?timeout, "workers did not stop in time; their jobs will be reclaimed after a restart");
        }
    }
}

/// How the solver threads are scheduled against the HTTP threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolverPriority {
    /// As every other thread of the process.
    Normal,
    /// A nice value added to the solver threads (1 to 19).
    Nice(i32),
    /// Linux `SCHED_IDLE`: the solver runs only on cores nothing else wants, and a request's thread
    /// preempts it at once. Sustained full load on every core stalls jobs until the load drops.
    Idle,
}

impl std::str::FromStr for SolverPriority {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "idle" => Ok(SolverPriority::Idle),
            "normal" => Ok(SolverPriority::Normal),
            n => match n.parse::<i32>() {
                Ok(0) => Ok(SolverPriority::Normal),
                Ok(k) if (1..=19).contains(&k) => Ok(SolverPriority::Nice(k)),
                _ => Err(format!("expected `idle`, `normal` or a nice value from 1 to 19, got `{s}`")),
            },
        }
    }
}

fn build_solver_pool(threads: usize, priority: SolverPriority) -> Option<Arc<rayon::ThreadPool>> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .thread_name(|i| format!("hycbf-solver-{i}"))
        .start_handler(move |_| set_thread_priority(priority))
        .build();
    match pool {
        Ok(p) => Some(Arc::new(p)),
        Err(e) => {
            tracing::warn!(error = %e, "cannot build the solver thread pool; jobs use the global pool");
            None
        }
    }
}

/// Lowers the calling thread's scheduling priority (Linux: per thread; elsewhere a no-op).
fn set_thread_priority(priority: SolverPriority) {
    #[cfg(target_os = "linux")]
    // SAFETY: gettid, setpriority and sched_setscheduler have no memory-safety preconditions;
    // the parameter struct lives across the call.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::pid_t;
        match priority {
            SolverPriority::Normal => {}
            SolverPriority::Nice(n) => {
                libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, n);
            }
            SolverPriority::Idle => {
                let param = libc::sched_param { sched_priority: 0 };
                if libc::sched_setscheduler(tid, libc::SCHED_IDLE, &param) != 0 {
                    libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, 19);
                }
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = priority;
}

async fn worker_loop(shared: Arc<PoolShared>, worker: usize) {
    let mut stopping = shared.stopping.subscribe();
    loop {
        if *stopping.borrow() {
            break;
        }
        match shared.store.claim_next().await {
            Ok(Some(job)) => {
                let token = CancelToken::with_time_limit(shared.config.max_job_time);
                shared.running.lock().unwrap_or_else(|e| e.into_inner()).insert(job.id.clone(), token.clone());
                if *stopping.borrow() {
                    token.cancel(CancelReason::Shutdown);
                }
                tracing::info!(worker, job_id = %job.id, automaton_id = %job.automaton_id, attempt = job.attempts, "job started");
                let result = execute_checkpointed(
                    &shared.store,
                    &job,
                    token,
                    &shared.config.synthesizer,
                    shared.solver_pool.clone(),
                    shared.config.heartbeat,
                    None,
                    shared.config.checkpoint_every,
                )
                .await;
                shared.running.lock().unwrap_or_else(|e| e.into_inner()).remove(&job.id);
                match result {
                    Ok(outcome) => {
                        shared.counters.count(&outcome);
                        match &outcome {
                            JobOutcome::Failed(msg) => {
                                tracing::warn!(worker, job_id = %job.id, error = %msg, "job failed")
                            }
                            o => tracing::info!(worker, job_id = %job.id, outcome = o.label(), "job ended"),
                        }
                    }
                    Err(e) => {
                        tracing::error!(worker, job_id = %job.id, error = %e, "cannot record the job's result");
                        tokio::time::sleep(shared.config.poll).await;
                    }
                }
            }
            Ok(None) => {
                tokio::select! {
                    _ = shared.wake.notified() => {}
                    _ = tokio::time::sleep(shared.config.poll) => {}
                    _ = stopping.changed() => {}
                }
            }
            Err(e) => {
                tracing::error!(worker, error = %e, "cannot claim a job");
                tokio::select! {
                    _ = tokio::time::sleep(shared.config.poll) => {}
                    _ = stopping.changed() => {}
                }
            }
        }
    }
}

async fn reaper_loop(shared: Arc<PoolShared>) {
    let mut stopping = shared.stopping.subscribe();
    loop {
        let live: Vec<String> = shared.running.lock().unwrap_or_else(|e| e.into_inner()).keys().cloned().collect();
        let stale_ms = shared.config.stale_after.as_millis() as i64;
        match shared.store.reclaim_stale(stale_ms, shared.config.max_attempts, &live).await {
            Ok(found) => {
                for r in &found {
                    shared.counters.reclaimed.fetch_add(1, Ordering::Relaxed);
                    if r.requeued {
                        tracing::info!(job_id = %r.job_id, "job left running by a stopped process: queued again");
                    } else {
                        tracing::warn!(job_id = %r.job_id, "job interrupted too often: failed");
                    }
                }
                if found.iter().any(|r| r.requeued) {
                    shared.wake.notify_one();
                }
            }
            Err(e) => tracing::error!(error = %e, "cannot look for abandoned jobs"),
        }
        tokio::select! {
            _ = tokio::time::sleep(shared.config.poll) => {}
            _ = stopping.changed() => {}
        }
        if *stopping.borrow() {
            break;
        }
    }
}

/// Observes progress in the process that runs the job (the command line's progress bar).
pub type ProgressObserver = Arc<dyn Fn(&SynthesisProgress) + Send + Sync>;

type ThreadResult = std::thread::Result<Result<EncodedSynthesis, SynthesisError>>;

/// Runs one claimed job to its end: loads and validates its spec, synthesises on a dedicated
/// thread (inside `solver_pool` when given), writes progress and heartbeat every `heartbeat`,
/// honours cancel requests, and records the outcome. Errors are the store's only. Solves are
/// checkpointed every `DEFAULT_CHECKPOINT_EVERY`.
pub async fn execute(
    store: &Store,
    job: &ClaimedJob,
    cancel: Arc<CancelToken>,
    synthesizer: &Synthesizer,
    solver_pool: Option<Arc<rayon::ThreadPool>>,
    heartbeat: Duration,
    observer: Option<ProgressObserver>,
) -> Result<JobOutcome, StoreError> {
    execute_checkpointed(store, job, cancel, synthesizer, solver_pool, heartbeat, observer, DEFAULT_CHECKPOINT_EVERY)
        .await
}

/// `execute`, the job's solves taken from the store's solve cache when they are there, resumed
/// from their last checkpoint when one is, and checkpointed every `checkpoint_every`.
#[allow(clippy::too_many_arguments)]
pub async fn execute_checkpointed(
    store: &Store,
    job: &ClaimedJob,
    cancel: Arc<CancelToken>,
    synthesizer: &Synthesizer,
    solver_pool: Option<Arc<rayon::ThreadPool>>,
    heartbeat: Duration,
    observer: Option<ProgressObserver>,
    checkpoint_every: Duration,
) -> Result<JobOutcome, StoreError> {
    let Some(record) = store.automaton(&job.automaton_id).await? else {
        return Ok(JobOutcome::Gone);
    };
    // The stored spec was admitted under the limits of the server that took it; a job runs it
    // whatever this process's limits are.
    let aut = match Automaton::from_json_with(record.spec.as_bytes(), &SpecLimits::unbounded()) {
        Ok(a) => a,
        Err(e) => {
            let msg = format!("the stored spec does not validate any more: {e}");
            store.finish_failed(job, &msg).await?;
            return Ok(JobOutcome::Failed(msg));
        }
    };

    let latest: Arc<Mutex<Option<SynthesisProgress>>> = Arc::new(Mutex::new(None));
    let (tx, mut rx) = tokio::sync::oneshot::channel::<ThreadResult>();
    {
        let latest = latest.clone();
        let cancel = cancel.clone();
        let synthesizer = synthesizer.clone();
        let solves =
            StoreSolves::new(store.clone(), tokio::runtime::Handle::current(), &job.automaton_id, checkpoint_every);
        let spawned = std::thread::Builder::new().name(format!("hycbf-job-{}", job.id)).spawn(move || {
            let on_progress = |p: &SynthesisProgress| {
                if let Some(obs) = &observer {
                    obs(p);
                }
                *latest.lock().unwrap_or_else(|e| e.into_inner()) = Some(p.clone());
            };
            let run = || -> Result<EncodedSynthesis, SynthesisError> {
                let runner = Reusing(solves);
                let synthesis = synthesizer(&aut, &runner, &on_progress, cancel.flag())?;
                on_progress(&SynthesisProgress {
                    fraction: 1.0,
                    stage: STAGE_ENCODING.into(),
                    step: 0,
                    residual: None,
                });
                Ok(encode_synthesis(&aut, &synthesis))
            };
            let result = catch_unwind(AssertUnwindSafe(|| match &solver_pool {
                Some(pool) => pool.install(run),
                None => run(),
            }));
            let _ = tx.send(result);
        });
        if let Err(e) = spawned {
            let msg = format!("cannot start the job's thread: {e}");
            store.finish_failed(job, &msg).await?;
            return Ok(JobOutcome::Failed(msg));
        }
    }

    let mut tick = tokio::time::interval(heartbeat);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    tick.tick().await;
    let deadline = tokio::time::sleep(cancel.time_limit.unwrap_or(Duration::MAX));
    tokio::pin!(deadline);
    let mut timed_out = false;
    let result = loop {
        tokio::select! {
            r = &mut rx => break r,
            _ = &mut deadline, if cancel.time_limit.is_some() && !timed_out => {
                timed_out = true;
                cancel.cancel(CancelReason::TimeLimit);
            }
            _ = tick.tick() => {
                let p = latest.lock().unwrap_or_else(|e| e.into_inner()).take();
                match store.record_progress(job, p.as_ref()).await {
                    Ok(Some(true)) => cancel.cancel(CancelReason::User),
                    Ok(Some(false)) => {}
                    Ok(None) => cancel.cancel(CancelReason::Gone),
                    Err(e) => tracing::warn!(job_id = %job.id, error = %e, "cannot record progress"),
                }
            }
        }
    };

    let outcome = match result {
        Ok(Ok(Ok(encoded))) => store_result(store, job, &encoded).await?,
        Ok(Ok(Err(SynthesisError::Cancelled))) => match cancel.reason() {
            Some(CancelReason::Shutdown) => {
                if store.requeue(job).await? {
                    JobOutcome::Requeued
                } else {
                    JobOutcome::Gone
                }
            }
            Some(CancelReason::Gone) => JobOutcome::Gone,
            Some(CancelReason::TimeLimit) => {
                let msg = time_limit_message(cancel.time_limit.unwrap_or_default());
                if store.finish_failed(job, &msg).await? {
                    JobOutcome::Failed(msg)
                } else {
                    JobOutcome::Gone
                }
            }
            Some(CancelReason::User) | None => {
                if store.finish_cancelled(job).await? {
                    JobOutcome::Cancelled
                } else {
                    JobOutcome::Gone
                }
            }
        },
        Ok(Ok(Err(e))) => {
            let msg = format!("the synthesis failed: {e}");
            if store.finish_failed(job, &msg).await? {
                JobOutcome::Failed(msg)
            } else {
                JobOutcome::Gone
            }
        }
        Ok(Err(panic)) => {
            let msg = format!("the synthesis panicked: {}", panic_message(&panic));
            if store.finish_failed(job, &msg).await? {
                JobOutcome::Failed(msg)
            } else {
                JobOutcome::Gone
            }
        }
        Err(_) => {
            let msg = "the job's thread ended without a result".to_string();
            if store.finish_failed(job, &msg).await? {
                JobOutcome::Failed(msg)
            } else {
                JobOutcome::Gone
            }
        }
    };
    Ok(outcome)
}

/// The error of a job stopped by the time limit; starts with its code, `time_limit`.
pub fn time_limit_message(limit: Duration) -> String {
    format!(
        "{}: the synthesis ran longer than this server's limit of {} s per job and was stopped; \
         coarsen the grid or shorten the horizon, or raise the limit (hycbf serve --max-job-secs, HYCBF_MAX_JOB_SECS)",
        JobErrorCode::TimeLimit,
        limit.as_secs_f64()
    )
}

/// Writes a finished synthesis: the `storing` stage first (a crash test kills the process there),
/// then the fenced result transaction. A full disk or an unwritable file fails the job with the
/// store's message behind a `storage_full:` / `storage_io:` code; the transaction rolled back.
async fn store_result(store: &Store, job: &ClaimedJob, encoded: &EncodedSynthesis) -> Result<JobOutcome, StoreError> {
    let storing = SynthesisProgress { fraction: 1.0, stage: STAGE_STORING.into(), step: 0, residual: None };
    match store.record_progress(job, Some(&storing)).await {
        Ok(None) => return Ok(JobOutcome::Gone),
        Ok(Some(_)) => {}
        Err(e) => tracing::warn!(job_id = %job.id, error = %e, "cannot record progress"),
    }
    match store.finish_success(job, encoded).await {
        Ok(true) => Ok(JobOutcome::Succeeded),
        Ok(false) => {
            tracing::warn!(job_id = %job.id, attempt = job.attempts,
                "the job is no longer ours (reaped and claimed again, or deleted): its result was not written");
            Ok(JobOutcome::Gone)
        }
        Err(e @ (StoreError::Full { .. } | StoreError::Io { .. })) => {
            let code = e.storage_code().map_or("storage_error", JobErrorCode::as_str);
            let msg = format!("{code}: {e}; POST the spec again to retry");
            if store.finish_failed(job, &msg).await? {
                Ok(JobOutcome::Failed(msg))
            } else {
                Ok(JobOutcome::Gone)
            }
        }
        Err(e) => Err(e),
    }
}

/// The progress stage while a finished synthesis is compressed and checksummed.
pub const STAGE_ENCODING: &str = "encoding";
/// The progress stage while a finished synthesis is written to the store.
pub const STAGE_STORING: &str = "storing";

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = panic.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = panic.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic without a message".to_string()
    }
}
