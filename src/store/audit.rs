//! The audit of a store: the committed completions of a job, every stored grid checked against
//! its checksum, the database's own integrity check and its size.
//!
//! Owns: these read-only checks (crash tests and the soak run them). It must not repair anything.

use super::error::StoreError;
use super::results::{GridRow, GRID_COLUMNS};
use super::{Backend, Store};

/// One committed result of a job (a row of `completions`).
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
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
        let sql = format!(
            "SELECT job_id, automaton_id, attempt, pid, grids, completed_at FROM completions WHERE job_id = $1 \
             ORDER BY {}",
            self.dialect().seq
        );
        Ok(on_pool!(self, pool => sqlx::query_as(&sql).bind(job_id).fetch_all(pool).await?))
    }

    /// Every completion in the store, and how many distinct jobs they belong to (equal in a
    /// correct store).
    pub async fn completion_counts(&self) -> Result<(i64, i64), StoreError> {
        let sql = "SELECT COUNT(*), COUNT(DISTINCT job_id) FROM completions";
        Ok(on_pool!(self, pool => sqlx::query_as(sql).fetch_one(pool).await?))
    }

    /// Decompresses every stored grid and checks its length and SHA-256 (one grid in memory at a time).
    pub async fn verify_all_grids(&self) -> Result<GridAudit, StoreError> {
        let seq = self.dialect().seq;
        let keys_sql = format!("SELECT {seq} FROM grids ORDER BY {seq}");
        let one_sql = format!("SELECT {GRID_COLUMNS}, data FROM grids WHERE {seq} = $1");
        let keys: Vec<i64> = on_pool!(self, pool => sqlx::query_scalar(&keys_sql).fetch_all(pool).await?);
        let mut audit = GridAudit::default();
        for k in keys {
            let row: Option<GridRow> =
                on_pool!(self, pool => sqlx::query_as(&one_sql).bind(k).fetch_optional(pool).await?);
            let Some(row) = row else { continue };
            let automaton = row.automaton_id.clone();
            let checked =
                super::EncodedGrid::try_from(row).and_then(|g| g.decode(&automaton).map(|_| g.meta.raw_bytes));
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

    /// The database's integrity check: `["ok"]` for a sound store, else the problems found.
    /// SQLite: `PRAGMA integrity_check`. PostgreSQL: no invalid index and no succeeded job
    /// without its report.
    pub async fn integrity_check(&self) -> Result<Vec<String>, StoreError> {
        match &self.backend {
            Backend::Sqlite(pool) => super::sqlite::integrity_check(pool).await,
            Backend::Postgres(pool) => super::postgres::integrity_check(pool).await,
        }
    }

    /// The size of the database in bytes (SQLite: pages in use and free, without the WAL;
    /// PostgreSQL: `pg_database_size`).
    pub async fn size_bytes(&self) -> Result<u64, StoreError> {
        match &self.backend {
            Backend::Sqlite(pool) => super::sqlite::size_bytes(pool).await,
            Backend::Postgres(pool) => super::postgres::size_bytes(pool).await,
        }
    }
}
