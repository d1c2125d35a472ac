//! The SQLite backend: one file on one machine, the zero-set-up default.
//!
//! Owns: the connection pool (WAL, busy timeout, foreign keys, synchronous FULL, the size cap as
//! `PRAGMA max_page_count`), the migrations of `migrations/`, SQLite's `Dialect` (a write
//! transaction is `BEGIN IMMEDIATE`, which takes the file's write lock and so serialises every
//! writer of every process), its result codes, and its own checks (`PRAGMA integrity_check`, the
//! file's size). It must not hold statements that PostgreSQL could run: those are written once in
//! the store's concern files.

use std::path::Path;

use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous};

use super::error::{StoreError, WriteFailure};
use super::{Dialect, StoreOptions};

pub(crate) static DIALECT: Dialect = Dialect {
    // SQLite's clock ('now' is fixed within a statement), in whole milliseconds.
    now: "CAST(ROUND((julianday('now') - 2440587.5) * 86400000.0) AS INTEGER)",
    seq: "rowid",
    begin_write: "BEGIN IMMEDIATE",
    claim_lock: "",
    admission_lock: None,
    lock_automaton: None,
    change_lock: None,
    notify: None,
    // The cap is the database's own: `PRAGMA max_page_count`.
    size_query: None,
};

pub(super) async fn open(path: &Path, options: &StoreOptions) -> Result<SqlitePool, StoreError> {
    let connect = SqliteConnectOptions::new()
        .filename(path)
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Full)
        .busy_timeout(options.busy_timeout)
        .foreign_keys(true);
    let max_db_bytes = options.max_db_bytes;
    let pool = SqlitePoolOptions::new()
        .max_connections(options.max_connections.max(1))
        .min_connections(1)
        .acquire_timeout(options.acquire_timeout)
        .after_connect(move |conn, _| {
            Box::pin(async move {
                if let Some(bytes) = max_db_bytes {
                    let page: i64 = sqlx::query_scalar("PRAGMA page_size").fetch_one(&mut *conn).await?;
                    let pages = (bytes / page.max(512) as u64).max(1);
                    // SQLite keeps the current size when the cap is below it.
                    sqlx::query(&format!("PRAGMA max_page_count = {pages}")).execute(&mut *conn).await?;
                }
                Ok(())
            })
        })
        .connect_with(connect)
        .await
        .map_err(|source| StoreError::Open { path: path.display().to_string(), source })?;
    sqlx::migrate!().run(&pool).await?;
    Ok(pool)
}

/// SQLite's (extended) result code of a failed statement, classified.
pub(super) fn classify(code: &str) -> WriteFailure {
    let code = code.parse::<i32>().unwrap_or(0);
    // The primary result code is the low byte of the extended one.
    match code & 0xff {
        5 | 6 => WriteFailure::Busy,
        13 => WriteFailure::Full,
        10 => WriteFailure::Io,
        _ => WriteFailure::Other,
    }
}

/// `PRAGMA integrity_check`: `["ok"]` for a sound file, else the problems found.
pub(super) async fn integrity_check(pool: &SqlitePool) -> Result<Vec<String>, StoreError> {
    Ok(sqlx::query_scalar("PRAGMA integrity_check").fetch_all(pool).await?)
}

/// The size of the database in bytes (pages in use and free, without the WAL).
pub(super) async fn size_bytes(pool: &SqlitePool) -> Result<u64, StoreError> {
    let pages: i64 = sqlx::query_scalar("PRAGMA page_count").fetch_one(pool).await?;
    let page: i64 = sqlx::query_scalar("PRAGMA page_size").fetch_one(pool).await?;
    Ok((pages.max(0) * page.max(0)) as u64)
}
