//! Why the store could not do what was asked, and how a failed write is classified.
//!
//! Owns: `StoreError` and the classification of SQLite's result codes into busy (try again), full
//! and I/O failures, which `Store::write` acts on. It must not retry or log: that is the write
//! loop's work.

use thiserror::Error;

use crate::error_code::JobErrorCode;

/// Why the store could not do what was asked.
#[derive(Debug, Error)]
pub enum StoreError {
    #[error("cannot open the database {path}: {source}")]
    Open { path: String, source: sqlx::Error },
    #[error("cannot bring the database schema up to date: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("database error: {0}")]
    Database(#[from] sqlx::Error),
    #[error("grid {grid} of automaton {automaton} is corrupt: {reason}")]
    CorruptGrid { automaton: String, grid: String, reason: String },
    #[error("the stored record of {what} is unreadable: {reason}")]
    CorruptRecord { what: String, reason: String },
    /// SQLITE_FULL: the disk, or the `max_db_bytes` cap, has no room; the transaction rolled back.
    #[error(
        "the database is full (the disk or the configured size cap, --max-db-mb, has no room) while writing {what}; \
         nothing of it was kept and the database is intact; free disk space or raise the cap, then retry ({cause})"
    )]
    Full { what: String, cause: String },
    /// SQLITE_IOERR: the file could not be written; the transaction rolled back.
    #[error(
        "the database file could not be written while writing {what} ({cause}); nothing of it was kept; \
         check the disk holding the database"
    )]
    Io { what: String, cause: String },
    /// SQLITE_BUSY / SQLITE_LOCKED (or no free connection) on every try.
    #[error(
        "the database stayed locked by another connection while writing {what}, through {tries} tries over \
         {waited_ms} ms ({cause})"
    )]
    Busy { what: String, tries: u32, waited_ms: u128, cause: String },
}

impl StoreError {
    /// The code of a storage failure (`storage_full`, `storage_io`, `storage_busy`), if it is one.
    pub fn storage_code(&self) -> Option<JobErrorCode> {
        match self {
            StoreError::Full { .. } => Some(JobErrorCode::StorageFull),
            StoreError::Io { .. } => Some(JobErrorCode::StorageIo),
            StoreError::Busy { .. } => Some(JobErrorCode::StorageBusy),
            _ => None,
        }
    }
}

/// How a failed write is handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum WriteFailure {
    /// Another connection holds the lock, or no connection was free: try again later.
    Busy,
    Full,
    Io,
    Other,
}

pub(super) fn write_failure(e: &StoreError) -> WriteFailure {
    let StoreError::Database(e) = e else { return WriteFailure::Other };
    match e {
        sqlx::Error::PoolTimedOut => WriteFailure::Busy,
        sqlx::Error::Database(db) => {
            let code = db.code().and_then(|c| c.parse::<i32>().ok()).unwrap_or(0);
            // The primary result code is the low byte of the extended one.
            match code & 0xff {
                5 | 6 => WriteFailure::Busy,
                13 => WriteFailure::Full,
                10 => WriteFailure::Io,
                _ => WriteFailure::Other,
            }
        }
        _ => WriteFailure::Other,
    }
}

pub(super) fn corrupt(what: impl Into<String>, reason: impl ToString) -> StoreError {
    StoreError::CorruptRecord { what: what.into(), reason: reason.to_string() }
}
