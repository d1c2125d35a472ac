//! The audit of a database file: the committed completions of a job, every stored grid checked
//! against its checksum, SQLite's integrity check and the file's size.
//!
//! Owns: these read-only checks (crash tests and the soak run them). It must not repair anything.

use sqlx::Row;

use super::error::StoreError;
use super::results::grid_from_row;
use super::Store;

/// One committed result of a job (a row of `completions`).
#[derive(Debug, Clone, PartialEq)]
pub struct Completion {
    pub job_id: String,
    pub automaton_id: String,
    /// The attempt whose result was committed.
    pub attempt: i64,
    /// The process that wrote it.
    pub pid: i64,
    pub grids: i64,
    pub completed_at: i64,
}

/// What `verify_all_grids` found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GridAudit {
    /// Grids whose values decompressed to the recorded length and SHA-256.
    pub verified: usize,
    /// Raw bytes checked.
    pub raw_bytes: u64,
    /// Every grid that did not verify, as `automaton/grid: reason`.
    pub corrupt: Vec<String>,
}

impl Store {
    /// The committed results of a job (one row per completion; a correct store has at most one).
    pub async fn completions(&self, job_id: &str) -> Result<Vec<Completion>, StoreError> {
        let rows = sqlx::query(
            "SELECT job_id, automaton_id, attempt, pid, grids, completed_at FROM completions WHERE job_id = ? \
             ORDER BY rowid",
        )
        .bind(job_id)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(Completion {
                    job_id: r.try_get("job_id")?,
                    automaton_id: r.try_get("automaton_id")?,
                    attempt: r.try_get("attempt")?,
                    pid: r.try_get("pid")?,
                    grids: r.try_get("grids")?,
                    completed_at: r.try_get("completed_at")?,
                })
            })
            .collect()
    }

    /// Decompresses every stored grid and checks its length and SHA-256 (one grid in memory at a time).
    pub async fn verify_all_grids(&self) -> Result<GridAudit, StoreError> {
        let keys = sqlx::query("SELECT rowid AS r FROM grids ORDER BY rowid").fetch_all(&self.pool).await?;
        let mut audit = GridAudit::default();
        for k in keys {
            let rowid: i64 = k.try_get("r")?;
            let Some(row) = sqlx::query(
                "SELECT automaton_id, mode, to_mode, kind, shape, bounds, checksum, raw_bytes, \
                 length(data) AS stored_bytes, data FROM grids WHERE rowid = ?",
            )
            .bind(rowid)
            .fetch_optional(&self.pool)
            .await?
            else {
                continue;
            };
            let automaton: String = row.try_get("automaton_id")?;
            let checked = grid_from_row(&row, true).and_then(|g| g.decode(&automaton).map(|_| g.meta.raw_bytes));
            match checked {
                Ok(raw) => {
                    audit.verified += 1;
                    audit.raw_bytes += raw as u64;
                }
                Err(e) => audit.corrupt.push(e.to_string()),
            }
        }
        Ok(audit)
    }

    /// SQLite's `PRAGMA integrity_check`: `["ok"]` for a sound file, else the problems found.
    pub async fn integrity_check(&self) -> Result<Vec<String>, StoreError> {
        Ok(sqlx::query_scalar("PRAGMA integrity_check").fetch_all(&self.pool).await?)
    }

    /// The size of the database in bytes (pages in use and free, without the WAL).
    pub async fn size_bytes(&self) -> Result<u64, StoreError> {
        let pages: i64 = sqlx::query_scalar("PRAGMA page_count").fetch_one(&self.pool).await?;
        let page: i64 = sqlx::query_scalar("PRAGMA page_size").fetch_one(&self.pool).await?;
        Ok((pages.max(0) * page.max(0)) as u64)
    }
}
