//! Why the store could not do what was asked, and how a failed write is classified.
//!
//! Owns: `StoreError` and the classification of a failed write into busy (try again), full and
//! I/O failures, which `Store::write` acts on; each backend reads its database's own codes
//! (SQLite's result codes, PostgreSQL's SQLSTATEs). It must not retry or log: that is the write
//! loop's work.

use sqlx::postgres::PgDatabaseError;
use thiserror::Error;

use super::location::StoreKind;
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
    /// SQLITE_FULL, PostgreSQL's disk_full, or the `max_db_bytes` cap: no room; the transaction
    /// rolled back.
    #[error(
        "the database is full (the disk or the configured size cap, --max-db-mb, has no room) while writing {what}; \
         nothing of it was kept and the database is intact; free disk space or raise the cap, then retry ({cause})"
    )]
    Full { what: String, cause: String },
    /// SQLITE_IOERR or PostgreSQL's io_error: the database could not be written; the transaction
    /// rolled back.
    #[error(
        "the database file could not be written while writing {what} ({cause}); nothing of it was kept; \
         check the disk holding the database"
    )]
    Io { what: String, cause: String },
    /// Busy, locked or unreachable (or no free connection) on every try.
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
pub(crate) enum WriteFailure {
    /// Another connection holds the lock, no connection was free, or (PostgreSQL) the server
    /// could not be reached: try again later.
    Busy,
    Full,
    Io,
    Other,
}

pub(super) fn write_failure(e: &StoreError, kind: StoreKind) -> WriteFailure {
    let e = match e {
        StoreError::Full { .. } => return WriteFailure::Full,
        StoreError::Database(e) => e,
        _ => return WriteFailure::Other,
    };
    match e {
        sqlx::Error::PoolTimedOut => WriteFailure::Busy,
        // A connection lost under PostgreSQL (a restart, a fail-over): the transaction did not
        // commit, and a new connection may well succeed.
        sqlx::Error::Io(_) | sqlx::Error::Tls(_) | sqlx::Error::Protocol(_) if kind == StoreKind::Postgres => {
            WriteFailure::Busy
        }
        sqlx::Error::Database(db) => match db.try_downcast_ref::<PgDatabaseError>() {
            Some(pg) => super::postgres::classify(pg.code()),
            None => super::sqlite::classify(db.code().as_deref().unwrap_or("")),
        },
        _ => WriteFailure::Other,
    }
}

pub(super) fn corrupt(what: impl Into<String>, reason: impl ToString) -> StoreError {
    StoreError::CorruptRecord { what: what.into(), reason: reason.to_string() }
}

/// The size cap of a store that checks it itself (PostgreSQL): `Full`, its write named by the
/// write loop.
pub(super) fn over_cap(size: u64, adding: u64, cap: u64) -> StoreError {
    StoreError::Full {
        what: String::new(),
        cause: format!("the database holds {size} bytes, the write adds about {adding} and the cap is {cap}"),
    }
}
