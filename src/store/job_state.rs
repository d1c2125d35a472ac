//! The job state machine: `queued` -> `running` (claim) -> `succeeded` / `failed` / `cancelled`,
//! with heartbeats, cancel requests, re-queueing on shutdown and the reclaiming of jobs whose
//! process died.
//!
//! Owns: the job records and every statement that moves a job. Each transition is one statement
//! or one `BEGIN IMMEDIATE` transaction guarded by the job's status and attempt, so two processes
//! never both claim a job and a worker that lost its claim can never complete the job: the result
//! write is fenced and records its completion in the same transaction. It must not run
//! syntheses: `jobs` does.

use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use sqlx::sqlite::SqliteConnection;
use sqlx::{Connection, Row};

use super::codec::{hex, EncodedSynthesis};
use super::error::{corrupt, StoreError};
use super::{discard_after_failed_transaction, now_ms, Store};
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

pub(super) fn job_from_row(row: &sqlx::sqlite::SqliteRow) -> Result<JobRecord, StoreError> {
    let id: String = row.try_get("id")?;
    let status: String = row.try_get("status")?;
    Ok(JobRecord {
        status: status.parse().map_err(|e| corrupt(format!("job {id}"), e))?,
        automaton_id: row.try_get("automaton_id")?,
        fraction: row.try_get("progress_fraction")?,
        stage: row.try_get("progress_stage")?,
        step: row.try_get("progress_step")?,
        residual: row.try_get("progress_residual")?,
        error: row.try_get("error")?,
        attempts: row.try_get("attempts")?,
        cancel_requested: row.try_get::<i64, _>("cancel_requested")? != 0,
        created_at: row.try_get("created_at")?,
        queued_at: row.try_get("queued_at")?,
        started_at: row.try_get("started_at")?,
        finished_at: row.try_get("finished_at")?,
        heartbeat_at: row.try_get("heartbeat_at")?,
        id,
    })
}

impl Store {
    pub async fn job(&self, job_id: &str) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query(&format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?"))
            .bind(job_id)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| job_from_row(&r)).transpose()
    }

    pub async fn job_for_automaton(&self, automaton_id: &str) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query(&format!("SELECT {JOB_COLUMNS} FROM jobs WHERE automaton_id = ?"))
            .bind(automaton_id)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| job_from_row(&r)).transpose()
    }

    /// Claims the oldest queued job atomically (one statement), marking it running.
    pub async fn claim_next(&self) -> Result<Option<ClaimedJob>, StoreError> {
        self.claim("SELECT id FROM jobs WHERE status = 'queued' ORDER BY queued_at, rowid LIMIT 1", None).await
    }

    /// Claims one particular job if it is queued.
    pub async fn claim_job(&self, job_id: &str) -> Result<Option<ClaimedJob>, StoreError> {
        self.claim("SELECT id FROM jobs WHERE status = 'queued' AND id = ?2", Some(job_id)).await
    }

    async fn claim(&self, select: &str, job_id: Option<&str>) -> Result<Option<ClaimedJob>, StoreError> {
        self.write(|| "the claim of a queued job".to_string(), || self.claim_once(select, job_id)).await
    }

    async fn claim_once(&self, select: &str, job_id: Option<&str>) -> Result<Option<ClaimedJob>, StoreError> {
        let now = now_ms();
        let sql = format!(
            "UPDATE jobs SET status = 'running', attempts = attempts + 1, started_at = ?1, heartbeat_at = ?1, \
             finished_at = NULL, error = NULL, cancel_requested = 0, progress_fraction = 0, \
             progress_stage = 'starting', progress_step = 0, progress_residual = NULL \
             WHERE id = ({select}) AND status = 'queued' RETURNING id, automaton_id, attempts"
        );
        let mut q = sqlx::query(&sql).bind(now);
        if let Some(id) = job_id {
            q = q.bind(id);
        }
        let row = q.fetch_optional(&self.pool).await?;
        row.map(|r| {
            Ok(ClaimedJob {
                id: r.try_get("id")?,
                automaton_id: r.try_get("automaton_id")?,
                attempts: r.try_get("attempts")?,
            })
        })
        .transpose()
    }

    /// Records a running job's progress and heartbeat. Returns `Some(cancel_requested)` while the
    /// job is still running, `None` when it no longer is (deleted or cancelled from elsewhere).
    pub async fn record_progress(
        &self,
        job: &ClaimedJob,
        p: Option<&SynthesisProgress>,
    ) -> Result<Option<bool>, StoreError> {
        let now = now_ms();
        let row = match p {
            Some(p) => sqlx::query(
                "UPDATE jobs SET progress_fraction = ?, progress_stage = ?, progress_step = ?, progress_residual = ?, \
                     heartbeat_at = ? WHERE id = ? AND status = 'running' AND attempts = ? RETURNING cancel_requested",
            )
            .bind(if p.fraction.is_finite() { p.fraction.clamp(0.0, 1.0) } else { 0.0 })
            .bind(&p.stage)
            .bind(i64::try_from(p.step).unwrap_or(i64::MAX))
            .bind(p.residual.filter(|r| r.is_finite()))
            .bind(now)
            .bind(&job.id)
            .bind(job.attempts)
            .fetch_optional(&self.pool)
            .await?,
            None => {
                sqlx::query(
                    "UPDATE jobs SET heartbeat_at = ? WHERE id = ? AND status = 'running' AND attempts = ? \
                     RETURNING cancel_requested",
                )
                .bind(now)
                .bind(&job.id)
                .bind(job.attempts)
                .fetch_optional(&self.pool)
                .await?
            }
        };
        row.map(|r| Ok(r.try_get::<i64, _>("cancel_requested")? != 0)).transpose()
    }

    /// Stores a synthesis's grids and report, marks its job succeeded and records the completion,
    /// in one transaction. The write is fenced: it commits only if the job is still `running`
    /// under this claim's attempt. False (and nothing written) when it is not: deleted meanwhile,
    /// or reaped as stale and claimed again (by this process or another), so a worker that lost
    /// its claim can never complete the job a second time.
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
        let mut conn = self.pool.acquire().await?;
        let r = Self::finish_success_tx(&mut conn, job, result).await;
        if r.is_err() {
            discard_after_failed_transaction(&mut conn);
        }
        r
    }

    async fn finish_success_tx(
        conn: &mut SqliteConnection,
        job: &ClaimedJob,
        result: &EncodedSynthesis,
    ) -> Result<bool, StoreError> {
        let now = now_ms();
        let mut tx = conn.begin_with("BEGIN IMMEDIATE").await?;
        let updated = sqlx::query(
            "UPDATE jobs SET status = 'succeeded', finished_at = ?1, heartbeat_at = ?1, progress_fraction = 1, \
             progress_stage = 'done', error = NULL WHERE id = ?2 AND status = 'running' AND attempts = ?3",
        )
        .bind(now)
        .bind(&job.id)
        .bind(job.attempts)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if updated != 1 {
            tx.rollback().await?;
            return Ok(false);
        }
        sqlx::query("DELETE FROM grids WHERE automaton_id = ?").bind(&job.automaton_id).execute(&mut *tx).await?;
        for g in &result.grids {
            let m = &g.meta;
            sqlx::query(
                "INSERT INTO grids (automaton_id, mode, to_mode, kind, shape, bounds, checksum, raw_bytes, data) \
                 VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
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
        sqlx::query("INSERT OR REPLACE INTO reports (automaton_id, report, created_at) VALUES (?, ?, ?)")
            .bind(&job.automaton_id)
            .bind(&result.report_json)
            .bind(now)
            .execute(&mut *tx)
            .await?;
        sqlx::query(
            "INSERT INTO completions (job_id, automaton_id, attempt, pid, grids, completed_at) VALUES (?, ?, ?, ?, ?, ?)",
        )
        .bind(&job.id)
        .bind(&job.automaton_id)
        .bind(job.attempts)
        .bind(i64::from(std::process::id()))
        .bind(result.grids.len() as i64)
        .bind(now)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(true)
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
        let now = now_ms();
        let n = sqlx::query(
            "UPDATE jobs SET status = ?, error = ?, finished_at = ?, heartbeat_at = ? \
             WHERE id = ? AND status = 'running' AND attempts = ?",
        )
        .bind(status)
        .bind(error)
        .bind(now)
        .bind(now)
        .bind(&job.id)
        .bind(job.attempts)
        .execute(&self.pool)
        .await?
        .rows_affected();
        Ok(n == 1)
    }

    /// Puts a running job back in the queue (at its old place) so it resumes later.
    pub async fn requeue(&self, job: &ClaimedJob) -> Result<bool, StoreError> {
        let n = self
            .write(
                || format!("the re-queueing of job {}", job.id),
                || async move {
                    Ok(sqlx::query(
                        "UPDATE jobs SET status = 'queued', cancel_requested = 0, progress_stage = 'interrupted', \
                         heartbeat_at = NULL WHERE id = ? AND status = 'running' AND attempts = ?",
                    )
                    .bind(&job.id)
                    .bind(job.attempts)
                    .execute(&self.pool)
                    .await?
                    .rows_affected())
                },
            )
            .await?;
        Ok(n == 1)
    }

    /// Cancels a queued job at once, or flags a running one for its worker.
    pub async fn request_cancel(&self, job_id: &str) -> Result<CancelOutcome, StoreError> {
        self.write(|| format!("the cancellation of job {job_id}"), || self.request_cancel_once(job_id)).await
    }

    async fn request_cancel_once(&self, job_id: &str) -> Result<CancelOutcome, StoreError> {
        let now = now_ms();
        let n = sqlx::query("UPDATE jobs SET status = 'cancelled', finished_at = ? WHERE id = ? AND status = 'queued'")
            .bind(now)
            .bind(job_id)
            .execute(&self.pool)
            .await?
            .rows_affected();
        if n == 1 {
            return Ok(CancelOutcome::Cancelled);
        }
        let n = sqlx::query("UPDATE jobs SET cancel_requested = 1 WHERE id = ? AND status = 'running'")
            .bind(job_id)
            .execute(&self.pool)
            .await?
            .rows_affected();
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

    /// Finds running jobs whose heartbeat is older than `stale_ms` (their process died) and
    /// queues them again, or fails them once they have been started `max_attempts` times.
    /// Jobs named in `live` run in this process and are left alone.
    pub async fn reclaim_stale(
        &self,
        stale_ms: i64,
        max_attempts: i64,
        live: &[String],
    ) -> Result<Vec<Reclaimed>, StoreError> {
        let cutoff = now_ms() - stale_ms;
        let rows = sqlx::query(
            "SELECT id, attempts FROM jobs WHERE status = 'running' AND (heartbeat_at IS NULL OR heartbeat_at < ?)",
        )
        .bind(cutoff)
        .fetch_all(&self.pool)
        .await?;
        let mut out = Vec::new();
        for r in rows {
            let id: String = r.try_get("id")?;
            let attempts: i64 = r.try_get("attempts")?;
            if live.contains(&id) {
                continue;
            }
            let guard = "WHERE id = ? AND status = 'running' AND (heartbeat_at IS NULL OR heartbeat_at < ?)";
            let requeued = attempts < max_attempts;
            let idr = id.as_str();
            let n = self.write(|| format!("the reclaiming of stale job {idr}"), || async move {
            Ok(if requeued {
                sqlx::query(&format!(
                    "UPDATE jobs SET status = 'queued', cancel_requested = 0, progress_stage = 'interrupted' {guard}"
                ))
                .bind(idr)
                .bind(cutoff)
                .execute(&self.pool)
                .await?
                .rows_affected()
            } else {
                let msg = format!(
                    "the job was interrupted {attempts} times (its process stopped while running it) and is not retried \
                     again; POST the spec again to retry"
                );
                sqlx::query(&format!("UPDATE jobs SET status = 'failed', error = ?, finished_at = ? {guard}"))
                    .bind(msg)
                    .bind(now_ms())
                    .bind(idr)
                    .bind(cutoff)
                    .execute(&self.pool)
                    .await?
                    .rows_affected()
            })
            }).await?;
            if n == 1 {
                out.push(Reclaimed { job_id: id, requeued });
            }
        }
        Ok(out)
    }

    /// Number of jobs in each status (every status listed, zero included).
    pub async fn job_counts(&self) -> Result<Vec<(JobStatus, i64)>, StoreError> {
        let rows = sqlx::query("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status").fetch_all(&self.pool).await?;
        let mut counts: Vec<(JobStatus, i64)> = JobStatus::ALL.iter().map(|s| (*s, 0)).collect();
        for r in rows {
            let s: String = r.try_get("status")?;
            let n: i64 = r.try_get("n")?;
            if let Ok(st) = s.parse::<JobStatus>() {
                if let Some(c) = counts.iter_mut().find(|c| c.0 == st) {
                    c.1 = n;
                }
            }
        }
        Ok(counts)
    }
}
