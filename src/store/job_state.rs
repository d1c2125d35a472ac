//! The job state machine: `queued` -> `running` (claim) -> `succeeded` / `failed` / `cancelled`,
//! with heartbeats, cancel requests, re-queueing on shutdown and the reclaiming of jobs whose
//! process died.
//!
//! Owns: the job records and every statement that moves a job, the same on both databases. Each
//! transition is one statement or one write transaction guarded by the job's status and attempt,
//! so two processes never both claim a job and a worker that lost its claim can never complete
//! the job: the result write is fenced and records its completion in the same transaction. On
//! PostgreSQL a claim locks the row it takes and skips rows other claims hold (`FOR UPDATE SKIP
//! LOCKED`), and every timestamp is the database server's, so processes on machines whose clocks
//! differ agree on which heartbeat is stale. It must not run syntheses: `jobs` does.

use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use sqlx::Row;

use super::changes::ChangeKind;
use super::codec::{hex, EncodedSynthesis};
use super::error::{corrupt, StoreError};
use super::Store;
use crate::synthesis::SynthesisProgress;

/// The life cycle of a synthesis job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobStatus {
    pub const ALL: [JobStatus; 5] =
        [JobStatus::Queued, JobStatus::Running, JobStatus::Succeeded, JobStatus::Failed, JobStatus::Cancelled];

    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    /// Whether the job will not change any more by itself.
    pub fn is_terminal(self) -> bool {
        matches!(self, JobStatus::Succeeded | JobStatus::Failed | JobStatus::Cancelled)
    }
}

impl FromStr for JobStatus {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        JobStatus::ALL.into_iter().find(|j| j.as_str() == s).ok_or_else(|| format!("unknown job status `{s}`"))
    }
}

impl std::fmt::Display for JobStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A job row.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRecord {
    pub id: String,
    pub automaton_id: String,
    pub status: JobStatus,
    pub fraction: f64,
    pub stage: Option<String>,
    pub step: Option<i64>,
    pub residual: Option<f64>,
    pub error: Option<String>,
    pub attempts: i64,
    pub cancel_requested: bool,
    pub created_at: i64,
    pub queued_at: i64,
    pub started_at: Option<i64>,
    pub finished_at: Option<i64>,
    pub heartbeat_at: Option<i64>,
}

/// A job a worker has just claimed (it is `running` and belongs to that worker).
#[derive(Debug, Clone, PartialEq)]
pub struct ClaimedJob {
    pub id: String,
    pub automaton_id: String,
    pub attempts: i64,
}

/// What a cancel request did.
#[derive(Debug, Clone, PartialEq)]
pub enum CancelOutcome {
    /// The job was queued and is now cancelled.
    Cancelled,
    /// The job is running: its worker has been asked to stop.
    Requested,
    /// The job had finished already with this status.
    Finished(JobStatus),
    NotFound,
}

/// A job that `reclaim_stale` found running without a live worker.
#[derive(Debug, Clone, PartialEq)]
pub struct Reclaimed {
    pub job_id: String,
    /// True: queued again; false: failed after too many attempts.
    pub requeued: bool,
}

static JOB_COUNTER: AtomicU64 = AtomicU64::new(0);

/// A fresh job id: `j` and 20 hex digits, unique across processes in practice.
pub(super) fn new_job_id(automaton_id: &str) -> String {
    let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    let count = JOB_COUNTER.fetch_add(1, Ordering::Relaxed);
    let mut h = Sha256::new();
    h.update(automaton_id.as_bytes());
    h.update(nanos.to_le_bytes());
    h.update(count.to_le_bytes());
    h.update(std::process::id().to_le_bytes());
    let digest = h.finalize();
    format!("j{}", &hex(&digest)[..20])
}

pub(super) const JOB_COLUMNS: &str = "id, automaton_id, status, progress_fraction, progress_stage, progress_step, \
     progress_residual, error, attempts, cancel_requested, created_at, queued_at, started_at, finished_at, heartbeat_at";

/// A job row as either database returns it.
#[derive(sqlx::FromRow)]
pub(super) struct JobRow {
    id: String,
    automaton_id: String,
    status: String,
    progress_fraction: f64,
    progress_stage: Option<String>,
    progress_step: Option<i64>,
    progress_residual: Option<f64>,
    error: Option<String>,
    attempts: i64,
    cancel_requested: bool,
    created_at: i64,
    queued_at: i64,
    started_at: Option<i64>,
    finished_at: Option<i64>,
    heartbeat_at: Option<i64>,
}

impl TryFrom<JobRow> for JobRecord {
    type Error = StoreError;
    fn try_from(r: JobRow) -> Result<JobRecord, StoreError> {
        Ok(JobRecord {
            status: r.status.parse().map_err(|e| corrupt(format!("job {}", r.id), e))?,
            automaton_id: r.automaton_id,
            fraction: r.progress_fraction,
            stage: r.progress_stage,
            step: r.progress_step,
            residual: r.progress_residual,
            error: r.error,
            attempts: r.attempts,
            cancel_requested: r.cancel_requested,
            created_at: r.created_at,
            queued_at: r.queued_at,
            started_at: r.started_at,
            finished_at: r.finished_at,
            heartbeat_at: r.heartbeat_at,
            id: r.id,
        })
    }
}

#[derive(sqlx::FromRow)]
struct ClaimRow {
    id: String,
    automaton_id: String,
    attempts: i64,
}

impl Store {
    pub async fn job(&self, job_id: &str) -> Result<Option<JobRecord>, StoreError> {
        self.job_where("id", job_id).await
    }

    pub async fn job_for_automaton(&self, automaton_id: &str) -> Result<Option<JobRecord>, StoreError> {
        self.job_where("automaton_id", automaton_id).await
    }

    async fn job_where(&self, column: &str, value: &str) -> Result<Option<JobRecord>, StoreError> {
        let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE {column} = $1");
        let row: Option<JobRow> = on_pool!(self, pool => sqlx::query_as(&sql).bind(value).fetch_optional(pool).await?);
        row.map(JobRecord::try_from).transpose()
    }

    /// Claims the oldest queued job atomically (one statement), marking it running.
    pub async fn claim_next(&self) -> Result<Option<ClaimedJob>, StoreError> {
        let d = self.dialect();
        let select = format!(
            "SELECT id FROM jobs WHERE status = 'queued' ORDER BY queued_at, {} LIMIT 1{}",
            d.seq, d.claim_lock
        );
        self.claim(&select, None).await
    }

    /// Claims one particular job if it is queued.
    pub async fn claim_job(&self, job_id: &str) -> Result<Option<ClaimedJob>, StoreError> {
        let select = format!("SELECT id FROM jobs WHERE status = 'queued' AND id = $1{}", self.dialect().claim_lock);
        self.claim(&select, Some(job_id)).await
    }

    async fn claim(&self, select: &str, job_id: Option<&str>) -> Result<Option<ClaimedJob>, StoreError> {
        self.write(|| "the claim of a queued job".to_string(), || self.claim_once(select, job_id)).await
    }

    async fn claim_once(&self, select: &str, job_id: Option<&str>) -> Result<Option<ClaimedJob>, StoreError> {
        let now = self.dialect().now;
        let sql = format!(
            "UPDATE jobs SET status = 'running', attempts = attempts + 1, started_at = {now}, heartbeat_at = {now}, \
             finished_at = NULL, error = NULL, cancel_requested = FALSE, progress_fraction = 0, \
             progress_stage = 'starting', progress_step = 0, progress_residual = NULL \
             WHERE id = ({select}) AND status = 'queued' RETURNING id, automaton_id, attempts"
        );
        let row: Option<ClaimRow> = on_pool!(self, pool => {
            let mut q = sqlx::query_as(&sql);
            if let Some(id) = job_id {
                q = q.bind(id);
            }
            q.fetch_optional(pool).await?
        });
        Ok(row.map(|r| ClaimedJob { id: r.id, automaton_id: r.automaton_id, attempts: r.attempts }))
    }

    /// Records a running job's progress and heartbeat. Returns `Some(cancel_requested)` while the
    /// job is still running, `None` when it no longer is (deleted or cancelled from elsewhere).
    pub async fn record_progress(
        &self,
        job: &ClaimedJob,
        p: Option<&SynthesisProgress>,
    ) -> Result<Option<bool>, StoreError> {
        let now = self.dialect().now;
        let cancel: Option<bool> = match p {
            Some(p) => {
                let sql = format!(
                    "UPDATE jobs SET progress_fraction = $1, progress_stage = $2, progress_step = $3, \
                     progress_residual = $4, heartbeat_at = {now} WHERE id = $5 AND status = 'running' AND attempts = $6 \
                     RETURNING cancel_requested"
                );
                let fraction = if p.fraction.is_finite() { p.fraction.clamp(0.0, 1.0) } else { 0.0 };
                let step = i64::try_from(p.step).unwrap_or(i64::MAX);
                let residual = p.residual.filter(|r| r.is_finite());
                on_pool!(self, pool => sqlx::query_scalar(&sql)
                    .bind(fraction)
                    .bind(&p.stage)
                    .bind(step)
                    .bind(residual)
                    .bind(&job.id)
                    .bind(job.attempts)
                    .fetch_optional(pool)
                    .await?)
            }
            None => {
                let sql = format!(
                    "UPDATE jobs SET heartbeat_at = {now} WHERE id = $1 AND status = 'running' AND attempts = $2 \
                     RETURNING cancel_requested"
                );
                on_pool!(self, pool => sqlx::query_scalar(&sql).bind(&job.id).bind(job.attempts).fetch_optional(pool).await?)
            }
        };
        Ok(cancel)
    }

    /// Stores a synthesis's grids and report, marks its job succeeded, records the completion
    /// and logs the change, in one transaction. The write is fenced: it commits only if the job
    /// is still `running` under this claim's attempt. False (and nothing written) when it is
    /// not: deleted meanwhile, or reaped as stale and claimed again (by this process or another),
    /// so a worker that lost its claim can never complete the job a second time.
    pub async fn finish_success(&self, job: &ClaimedJob, result: &EncodedSynthesis) -> Result<bool, StoreError> {
        let what = || {
            let bytes: usize = result.grids.iter().map(|g| g.data.len()).sum();
            format!(
                "the result of job {} ({} grids, {bytes} compressed bytes, and the report of automaton {})",
                job.id,
                result.grids.len(),
                job.automaton_id
            )
        };
        self.write(what, || self.finish_success_once(job, result)).await
    }

    async fn finish_success_once(&self, job: &ClaimedJob, result: &EncodedSynthesis) -> Result<bool, StoreError> {
        let d = self.dialect();
        let now = d.now;
        let cap = self.options.max_db_bytes;
        let fenced = format!(
            "UPDATE jobs SET status = 'succeeded', finished_at = {now}, heartbeat_at = {now}, progress_fraction = 1, \
             progress_stage = 'done', error = NULL WHERE id = $1 AND status = 'running' AND attempts = $2"
        );
        let report = format!(
            "INSERT INTO reports (automaton_id, report, created_at) VALUES ($1, $2, {now}) \
             ON CONFLICT (automaton_id) DO UPDATE SET report = excluded.report, created_at = excluded.created_at"
        );
        let completion = format!(
            "INSERT INTO completions (job_id, automaton_id, attempt, pid, grids, completed_at) \
             VALUES ($1, $2, $3, $4, $5, {now})"
        );
        let adding: u64 =
            result.grids.iter().map(|g| g.data.len() as u64 + 512).sum::<u64>() + result.report_json.len() as u64;
        write_tx!(self, tx => {
            if let (Some(lock), Some(_), Some(_)) = (d.admission_lock, cap, d.size_query) {
                sqlx::query(lock).execute(&mut *tx).await?;
            }
            if let Some(lock) = d.lock_automaton {
                sqlx::query(lock).bind(&job.automaton_id).execute(&mut *tx).await?;
            }
            let updated =
                sqlx::query(&fenced).bind(&job.id).bind(job.attempts).execute(&mut *tx).await?.rows_affected();
            if updated != 1 {
                tx.rollback().await?;
                return Ok(false);
            }
            if let (Some(size_query), Some(cap)) = (d.size_query, cap) {
                refuse_over_cap!(tx, size_query, cap, adding);
            }
            sqlx::query("DELETE FROM grids WHERE automaton_id = $1").bind(&job.automaton_id).execute(&mut *tx).await?;
            for g in &result.grids {
                let m = &g.meta;
                sqlx::query(
                    "INSERT INTO grids (automaton_id, mode, to_mode, kind, shape, bounds, checksum, raw_bytes, data) \
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)",
                )
                .bind(&job.automaton_id)
                .bind(&m.key.mode)
                .bind(&m.key.to)
                .bind(m.key.kind.as_str())
                .bind(serde_json::to_string(&m.shape).expect("a shape serialises"))
                .bind(serde_json::to_string(&m.bounds).expect("bounds serialise"))
                .bind(&m.checksum)
                .bind(m.raw_bytes as i64)
                .bind(&g.data)
                .execute(&mut *tx)
                .await?;
            }
            sqlx::query(&report).bind(&job.automaton_id).bind(&result.report_json).execute(&mut *tx).await?;
            sqlx::query(&completion)
                .bind(&job.id)
                .bind(&job.automaton_id)
                .bind(job.attempts)
                .bind(i64::from(std::process::id()))
                .bind(result.grids.len() as i64)
                .execute(&mut *tx)
                .await?;
            record_change!(tx, d, &job.automaton_id, ChangeKind::Finished);
            tx.commit().await?;
            Ok(true)
        })
    }

    /// Ends a running job as failed with a message. False when it was not running.
    pub async fn finish_failed(&self, job: &ClaimedJob, message: &str) -> Result<bool, StoreError> {
        self.finish(job, "failed", Some(message)).await
    }

    /// Ends a running job as cancelled. False when it was not running.
    pub async fn finish_cancelled(&self, job: &ClaimedJob) -> Result<bool, StoreError> {
        self.finish(job, "cancelled", None).await
    }

    async fn finish(&self, job: &ClaimedJob, status: &str, error: Option<&str>) -> Result<bool, StoreError> {
        self.write(|| format!("the end ({status}) of job {}", job.id), || self.finish_once(job, status, error)).await
    }

    async fn finish_once(&self, job: &ClaimedJob, status: &str, error: Option<&str>) -> Result<bool, StoreError> {
        let now = self.dialect().now;
        let sql = format!(
            "UPDATE jobs SET status = $1, error = $2, finished_at = {now}, heartbeat_at = {now} \
             WHERE id = $3 AND status = 'running' AND attempts = $4"
        );
        let n = on_pool!(self, pool => sqlx::query(&sql)
            .bind(status)
            .bind(error)
            .bind(&job.id)
            .bind(job.attempts)
            .execute(pool)
            .await?
            .rows_affected());
        Ok(n == 1)
    }

    /// Puts a running job back in the queue (at its old place) so it resumes later.
    pub async fn requeue(&self, job: &ClaimedJob) -> Result<bool, StoreError> {
        let sql = "UPDATE jobs SET status = 'queued', cancel_requested = FALSE, progress_stage = 'interrupted', \
                   heartbeat_at = NULL WHERE id = $1 AND status = 'running' AND attempts = $2";
        let n = self
            .write(
                || format!("the re-queueing of job {}", job.id),
                || async move {
                    Ok(on_pool!(self, pool => sqlx::query(sql)
                        .bind(&job.id)
                        .bind(job.attempts)
                        .execute(pool)
                        .await?
                        .rows_affected()))
                },
            )
            .await?;
        Ok(n == 1)
    }

    /// Cancels a queued job at once, or flags a running one for its worker (which sees the flag
    /// with its next heartbeat, in whichever process it runs).
    pub async fn request_cancel(&self, job_id: &str) -> Result<CancelOutcome, StoreError> {
        self.write(|| format!("the cancellation of job {job_id}"), || self.request_cancel_once(job_id)).await
    }

    async fn request_cancel_once(&self, job_id: &str) -> Result<CancelOutcome, StoreError> {
        let cancel_queued = format!(
            "UPDATE jobs SET status = 'cancelled', finished_at = {} WHERE id = $1 AND status = 'queued'",
            self.dialect().now
        );
        let flag_running = "UPDATE jobs SET cancel_requested = TRUE WHERE id = $1 AND status = 'running'";
        let n = on_pool!(self, pool => sqlx::query(&cancel_queued).bind(job_id).execute(pool).await?.rows_affected());
        if n == 1 {
            return Ok(CancelOutcome::Cancelled);
        }
        let n = on_pool!(self, pool => sqlx::query(flag_running).bind(job_id).execute(pool).await?.rows_affected());
        if n == 1 {
            return Ok(CancelOutcome::Requested);
        }
        Ok(match self.job(job_id).await? {
            None => CancelOutcome::NotFound,
            Some(j) if j.status == JobStatus::Running => CancelOutcome::Requested,
            Some(j) if j.status == JobStatus::Queued => {
                // Lost a race with a claim and a requeue; try once more.
                return Box::pin(self.request_cancel_once(job_id)).await;
            }
            Some(j) => CancelOutcome::Finished(j.status),
        })
    }

    /// Finds running jobs whose heartbeat is older than `stale_ms` by the database's clock
    /// (their process died, on this machine or another) and queues them again, or fails them
    /// once they have been started `max_attempts` times. Jobs named in `live` run in this
    /// process and are left alone.
    pub async fn reclaim_stale(
        &self,
        stale_ms: i64,
        max_attempts: i64,
        live: &[String],
    ) -> Result<Vec<Reclaimed>, StoreError> {
        let now = self.dialect().now;
        let stale = format!("status = 'running' AND (heartbeat_at IS NULL OR heartbeat_at < {now} - $1)");
        let select = format!("SELECT id, attempts FROM jobs WHERE {stale}");
        let found: Vec<(String, i64)> = on_pool!(self, pool => {
            let rows = sqlx::query(&select).bind(stale_ms).fetch_all(pool).await?;
            let mut found = Vec::with_capacity(rows.len());
            for r in rows {
                found.push((r.try_get("id")?, r.try_get("attempts")?));
            }
            found
        });
        // The guard is repeated in each update: a heartbeat that arrived since the select wins.
        let guard = "WHERE id = $2 AND status = 'running' AND (heartbeat_at IS NULL OR heartbeat_at < ".to_string()
            + now
            + " - $1)";
        let requeue = format!(
            "UPDATE jobs SET status = 'queued', cancel_requested = FALSE, progress_stage = 'interrupted' {guard}"
        );
        let fail = format!("UPDATE jobs SET status = 'failed', error = $3, finished_at = {now} {guard}");
        let mut out = Vec::new();
        for (id, attempts) in found {
            if live.contains(&id) {
                continue;
            }
            let requeued = attempts < max_attempts;
            let idr = id.as_str();
            let msg = format!(
                "the job was interrupted {attempts} times (its process stopped while running it) and is not retried \
                 again; POST the spec again to retry"
            );
            let (requeue, fail, msg) = (&requeue, &fail, &msg);
            let n = self
                .write(
                    || format!("the reclaiming of stale job {idr}"),
                    || async move {
                        Ok(on_pool!(self, pool => if requeued {
                            sqlx::query(requeue).bind(stale_ms).bind(idr).execute(pool).await?.rows_affected()
                        } else {
                            sqlx::query(fail).bind(stale_ms).bind(idr).bind(msg).execute(pool).await?.rows_affected()
                        }))
                    },
                )
                .await?;
            if n == 1 {
                out.push(Reclaimed { job_id: id, requeued });
            }
        }
        Ok(out)
    }

    /// Number of jobs in each status (every status listed, zero included).
    pub async fn job_counts(&self) -> Result<Vec<(JobStatus, i64)>, StoreError> {
        let sql = "SELECT status, COUNT(*) AS n FROM jobs GROUP BY status";
        let rows: Vec<(String, i64)> = on_pool!(self, pool => sqlx::query_as(sql).fetch_all(pool).await?);
        let mut counts: Vec<(JobStatus, i64)> = JobStatus::ALL.iter().map(|s| (*s, 0)).collect();
        for (s, n) in rows {
            if let Ok(st) = s.parse::<JobStatus>() {
                if let Some(c) = counts.iter_mut().find(|c| c.0 == st) {
                    c.1 = n;
                }
            }
        }
        Ok(counts)
    }
}
