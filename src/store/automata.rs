//! Stored specs: submitting one (the spec and its queued job in one transaction, within the
//! queue's cap), reading, listing and deleting them.
//!
//! Owns: the `automata` table's statements and what a submission did. The queue's cap is checked
//! inside the submission's transaction, which every process's submissions take in turn (SQLite's
//! write lock, PostgreSQL's admission lock), so concurrent POSTs on any number of processes never
//! overshoot it. It must not validate specs: it stores what `spec` has validated.

use sqlx::Row;

use super::changes::ChangeKind;
use super::error::{corrupt, StoreError};
use super::job_state::{new_job_id, JobRecord, JobRow, JobStatus, JOB_COLUMNS};
use super::solves::FREE_UNUSED_SOLVES;
use super::Store;
use crate::spec::SpecDoc;

/// A stored spec.
#[derive(Debug, Clone, PartialEq)]
pub struct AutomatonRecord {
    pub id: String,
    pub name: String,
    /// The spec JSON with defaults filled in (it reads back into the same `SpecDoc`).
    pub spec: String,
    pub created_at: i64,
}

/// One line of the automaton listing.
#[derive(Debug, Clone, PartialEq)]
pub struct AutomatonSummary {
    pub id: String,
    pub name: String,
    pub created_at: i64,
    pub job_id: Option<String>,
    pub status: Option<JobStatus>,
}

/// What `submit` did.
#[derive(Debug, Clone, PartialEq)]
pub enum Submission {
    /// A new automaton and a queued job.
    Created(JobRecord),
    /// The spec was stored already; its job is untouched.
    Existing(JobRecord),
    /// The spec was stored and its job had failed or been cancelled: the job is queued again.
    Requeued(JobRecord),
}

impl Submission {
    pub fn job(&self) -> &JobRecord {
        match self {
            Submission::Created(j) | Submission::Existing(j) | Submission::Requeued(j) => j,
        }
    }
}

/// What `submit_within` did.
#[derive(Debug, Clone, PartialEq)]
pub enum Admission {
    Accepted(Box<Submission>),
    /// The spec would have added a job to a queue that holds `queued` jobs, `limit` or more:
    /// nothing was stored.
    QueueFull {
        queued: i64,
        limit: usize,
    },
}

#[derive(sqlx::FromRow)]
struct AutomatonRow {
    id: String,
    name: String,
    spec: String,
    created_at: i64,
}

impl Store {
    /// Stores a validated spec and queues its synthesis, in one transaction. The same spec again
    /// leaves everything as it is, unless its job failed or was cancelled: then the job is queued
    /// again (same id, error cleared), since re-submitting is how a user asks for another try.
    pub async fn submit(&self, doc: &SpecDoc) -> Result<Submission, StoreError> {
        match self.submit_within(doc, None).await? {
            Admission::Accepted(s) => Ok(*s),
            Admission::QueueFull { .. } => unreachable!("a submission without a limit is never refused"),
        }
    }

    /// `submit`, refused (`QueueFull`, nothing stored) when the spec would add a job to a queue
    /// that holds `max_queued` jobs already. A spec whose job is queued, running or succeeded adds
    /// nothing and is always accepted.
    pub async fn submit_within(&self, doc: &SpecDoc, max_queued: Option<usize>) -> Result<Admission, StoreError> {
        self.write(|| format!("the spec `{}` and its job", doc.name), || self.submit_once(doc, max_queued)).await
    }

    async fn submit_once(&self, doc: &SpecDoc, max_queued: Option<usize>) -> Result<Admission, StoreError> {
        let id = doc.content_id();
        // The hash input (`canonical_json`) writes every number as a float, which `points` cannot
        // be read back from; the stored text is the spec with defaults filled, which can.
        let canonical = serde_json::to_string(doc).expect("a spec always serialises");
        let d = self.dialect();
        let cap = self.options.max_db_bytes;
        let job_sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE automaton_id = $1");
        let insert_automaton = format!(
            "INSERT INTO automata (id, name, spec, created_at) VALUES ($1, $2, $3, {}) ON CONFLICT (id) DO NOTHING",
            d.now
        );
        let insert_job = format!(
            "INSERT INTO jobs (id, automaton_id, status, created_at, queued_at) VALUES ($1, $2, 'queued', {0}, {0})",
            d.now
        );
        let requeue_job = format!(
            "UPDATE jobs SET status = 'queued', error = NULL, cancel_requested = FALSE, progress_fraction = 0, \
             progress_stage = NULL, progress_step = NULL, progress_residual = NULL, started_at = NULL, \
             finished_at = NULL, heartbeat_at = NULL, queued_at = {} WHERE id = $1",
            d.now
        );
        let job_by_id = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1");
        write_tx!(self, tx => {
            if let Some(lock) = d.admission_lock {
                sqlx::query(lock).execute(&mut *tx).await?;
            }
            let existing: Option<JobRecord> = sqlx::query_as::<_, JobRow>(&job_sql)
                .bind(&id)
                .fetch_optional(&mut *tx)
                .await?
                .map(JobRecord::try_from)
                .transpose()?;
            let adds_a_job = existing.as_ref().is_none_or(|j| matches!(j.status, JobStatus::Failed | JobStatus::Cancelled));
            if let (Some(limit), true) = (max_queued, adds_a_job) {
                let queued: i64 =
                    sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE status = 'queued'").fetch_one(&mut *tx).await?;
                if queued.max(0) as u64 >= limit as u64 {
                    tx.rollback().await?;
                    return Ok(Admission::QueueFull { queued, limit });
                }
            }
            if let (Some(size_query), Some(cap), true) = (d.size_query, cap, adds_a_job) {
                refuse_over_cap!(tx, size_query, cap, (canonical.len() + 1024) as u64);
            }
            let inserted = sqlx::query(&insert_automaton)
                .bind(&id)
                .bind(&doc.name)
                .bind(&canonical)
                .execute(&mut *tx)
                .await?
                .rows_affected()
                == 1;
            let outcome = match existing {
                None => {
                    let job_id = new_job_id(&id);
                    sqlx::query(&insert_job).bind(&job_id).bind(&id).execute(&mut *tx).await?;
                    let row = sqlx::query_as::<_, JobRow>(&job_by_id).bind(&job_id).fetch_one(&mut *tx).await?;
                    let job = JobRecord::try_from(row)?;
                    if inserted {
                        Submission::Created(job)
                    } else {
                        Submission::Requeued(job)
                    }
                }
                Some(job) if matches!(job.status, JobStatus::Failed | JobStatus::Cancelled) => {
                    sqlx::query(&requeue_job).bind(&job.id).execute(&mut *tx).await?;
                    let row = sqlx::query_as::<_, JobRow>(&job_by_id).bind(&job.id).fetch_one(&mut *tx).await?;
                    Submission::Requeued(JobRecord::try_from(row)?)
                }
                Some(job) => Submission::Existing(job),
            };
            if !matches!(outcome, Submission::Existing(_)) {
                record_change!(tx, d, &id, ChangeKind::Submitted);
            }
            tx.commit().await?;
            Ok(Admission::Accepted(Box::new(outcome)))
        })
    }

    pub async fn automaton(&self, id: &str) -> Result<Option<AutomatonRecord>, StoreError> {
        let sql = "SELECT id, name, spec, created_at FROM automata WHERE id = $1";
        let row: Option<AutomatonRow> =
            on_pool!(self, pool => sqlx::query_as(sql).bind(id).fetch_optional(pool).await?);
        Ok(row.map(|r| AutomatonRecord { id: r.id, name: r.name, spec: r.spec, created_at: r.created_at }))
    }

    /// Automata, newest first, and how many there are in all.
    pub async fn list_automata(&self, limit: i64, offset: i64) -> Result<(Vec<AutomatonSummary>, i64), StoreError> {
        let sql = format!(
            "SELECT a.id, a.name, a.created_at, j.id AS job_id, j.status FROM automata a \
             LEFT JOIN jobs j ON j.automaton_id = a.id ORDER BY a.created_at DESC, a.{} DESC LIMIT $1 OFFSET $2",
            self.dialect().seq
        );
        type Line = (String, String, i64, Option<String>, Option<String>);
        let (lines, total): (Vec<Line>, i64) = on_pool!(self, pool => {
            let rows = sqlx::query(&sql).bind(limit).bind(offset).fetch_all(pool).await?;
            let mut lines = Vec::with_capacity(rows.len());
            for r in rows {
                lines.push((
                    r.try_get("id")?,
                    r.try_get("name")?,
                    r.try_get("created_at")?,
                    r.try_get("job_id")?,
                    r.try_get("status")?,
                ));
            }
            let total: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM automata").fetch_one(pool).await?;
            (lines, total)
        });
        let mut items = Vec::with_capacity(lines.len());
        for (id, name, created_at, job_id, status) in lines {
            items.push(AutomatonSummary {
                status: status
                    .map(|s| s.parse())
                    .transpose()
                    .map_err(|e: String| corrupt(format!("the job of {id}"), e))?,
                name,
                created_at,
                job_id,
                id,
            });
        }
        Ok((items, total))
    }

    /// Deletes an automaton with its job, grids, report and checkpoints, frees the stored solves
    /// no other automaton uses, and logs the deletion for the other processes. False when there
    /// was none.
    pub async fn delete_automaton(&self, id: &str) -> Result<bool, StoreError> {
        self.write(|| format!("the deletion of automaton {id}"), || self.delete_once(id)).await
    }

    async fn delete_once(&self, id: &str) -> Result<bool, StoreError> {
        let d = self.dialect();
        write_tx!(self, tx => {
            let n = sqlx::query("DELETE FROM automata WHERE id = $1").bind(id).execute(&mut *tx).await?.rows_affected();
            if n > 0 {
                sqlx::query(FREE_UNUSED_SOLVES).execute(&mut *tx).await?;
                record_change!(tx, d, id, ChangeKind::Deleted);
            }
            tx.commit().await?;
            Ok(n > 0)
        })
    }
}
