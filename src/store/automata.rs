//! Stored specs: submitting one (the spec and its queued job in one transaction), reading,
//! listing and deleting them.
//!
//! Owns: the `automata` table's statements and what a submission did. It must not validate specs:
//! it stores what `spec` has validated.

use sqlx::sqlite::SqliteConnection;
use sqlx::{Connection, Row};

use super::error::{corrupt, StoreError};
use super::job_state::{job_from_row, new_job_id, JobRecord, JobStatus, JOB_COLUMNS};
use super::{discard_after_failed_transaction, now_ms, Store};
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

impl Store {
    /// Stores a validated spec and queues its synthesis, in one transaction. The same spec again
    /// leaves everything as it is, unless its job failed or was cancelled: then the job is queued
    /// again (same id, error cleared), since re-submitting is how a user asks for another try.
    pub async fn submit(&self, doc: &SpecDoc) -> Result<Submission, StoreError> {
        self.write(|| format!("the spec `{}` and its job", doc.name), || self.submit_once(doc)).await
    }

    async fn submit_once(&self, doc: &SpecDoc) -> Result<Submission, StoreError> {
        let mut conn = self.pool.acquire().await?;
        let r = Self::submit_tx(&mut conn, doc).await;
        if r.is_err() {
            discard_after_failed_transaction(&mut conn);
        }
        r
    }

    async fn submit_tx(conn: &mut SqliteConnection, doc: &SpecDoc) -> Result<Submission, StoreError> {
        let id = doc.content_id();
        // The hash input (`canonical_json`) writes every number as a float, which `points` cannot
        // be read back from; the stored text is the spec with defaults filled, which can.
        let canonical = serde_json::to_string(doc).expect("a spec always serialises");
        let now = now_ms();
        let mut tx = conn.begin_with("BEGIN IMMEDIATE").await?;
        let inserted = sqlx::query(
            "INSERT INTO automata (id, name, spec, created_at) VALUES (?, ?, ?, ?) ON CONFLICT (id) DO NOTHING",
        )
        .bind(&id)
        .bind(&doc.name)
        .bind(&canonical)
        .bind(now)
        .execute(&mut *tx)
        .await?
        .rows_affected()
            == 1;
        let existing = sqlx::query(&format!("SELECT {JOB_COLUMNS} FROM jobs WHERE automaton_id = ?"))
            .bind(&id)
            .fetch_optional(&mut *tx)
            .await?
            .map(|r| job_from_row(&r))
            .transpose()?;
        let outcome = match existing {
            None => {
                let job_id = new_job_id(&id);
                sqlx::query(
                    "INSERT INTO jobs (id, automaton_id, status, created_at, queued_at) VALUES (?, ?, 'queued', ?, ?)",
                )
                .bind(&job_id)
                .bind(&id)
                .bind(now)
                .bind(now)
                .execute(&mut *tx)
                .await?;
                let job = Self::job_in(&mut tx, &job_id).await?;
                if inserted {
                    Submission::Created(job)
                } else {
                    Submission::Requeued(job)
                }
            }
            Some(job) if matches!(job.status, JobStatus::Failed | JobStatus::Cancelled) => {
                sqlx::query(
                    "UPDATE jobs SET status = 'queued', error = NULL, cancel_requested = 0, progress_fraction = 0, \
                     progress_stage = NULL, progress_step = NULL, progress_residual = NULL, started_at = NULL, \
                     finished_at = NULL, heartbeat_at = NULL, queued_at = ? WHERE id = ?",
                )
                .bind(now)
                .bind(&job.id)
                .execute(&mut *tx)
                .await?;
                Submission::Requeued(Self::job_in(&mut tx, &job.id).await?)
            }
            Some(job) => Submission::Existing(job),
        };
        tx.commit().await?;
        Ok(outcome)
    }

    async fn job_in(tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>, job_id: &str) -> Result<JobRecord, StoreError> {
        let row = sqlx::query(&format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?"))
            .bind(job_id)
            .fetch_one(&mut **tx)
            .await?;
        job_from_row(&row)
    }

    pub async fn automaton(&self, id: &str) -> Result<Option<AutomatonRecord>, StoreError> {
        let row = sqlx::query("SELECT id, name, spec, created_at FROM automata WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| {
            Ok(AutomatonRecord {
                id: r.try_get("id")?,
                name: r.try_get("name")?,
                spec: r.try_get("spec")?,
                created_at: r.try_get("created_at")?,
            })
        })
        .transpose()
    }

    /// Automata, newest first, and how many there are in all.
    pub async fn list_automata(&self, limit: i64, offset: i64) -> Result<(Vec<AutomatonSummary>, i64), StoreError> {
        let rows = sqlx::query(
            "SELECT a.id, a.name, a.created_at, j.id AS job_id, j.status FROM automata a \
             LEFT JOIN jobs j ON j.automaton_id = a.id ORDER BY a.created_at DESC, a.rowid DESC LIMIT ? OFFSET ?",
        )
        .bind(limit)
        .bind(offset)
        .fetch_all(&self.pool)
        .await?;
        let mut items = Vec::with_capacity(rows.len());
        for r in rows {
            let id: String = r.try_get("id")?;
            let status: Option<String> = r.try_get("status")?;
            items.push(AutomatonSummary {
                status: status
                    .map(|s| s.parse())
                    .transpose()
                    .map_err(|e: String| corrupt(format!("the job of {id}"), e))?,
                name: r.try_get("name")?,
                created_at: r.try_get("created_at")?,
                job_id: r.try_get("job_id")?,
                id,
            });
        }
        let total: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM automata").fetch_one(&self.pool).await?;
        Ok((items, total))
    }

    /// Deletes an automaton with its job, grids and report. False when there was none.
    pub async fn delete_automaton(&self, id: &str) -> Result<bool, StoreError> {
        let n = self
            .write(
                || format!("the deletion of automaton {id}"),
                || async move {
                    Ok(sqlx::query("DELETE FROM automata WHERE id = ?")
                        .bind(id)
                        .execute(&self.pool)
                        .await?
                        .rows_affected())
                },
            )
            .await?;
        Ok(n > 0)
    }
}
