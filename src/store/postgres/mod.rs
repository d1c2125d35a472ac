//! The PostgreSQL backend: one database shared by any number of `hycbf serve` processes on any
//! number of machines.
//!
//! Owns: the connection pool (`lock_timeout` from the busy timeout, the application name), the
//! migrations of `migrations/postgres/`, PostgreSQL's `Dialect` (the database server's clock, row
//! locks that skip rows another claim holds, the transaction-level advisory locks that serialise
//! capped writes and the change log, NOTIFY), the classification of SQLSTATEs, its own checks
//! (invalid indexes, results without a report, the database's size) and the LISTEN connection of
//! the change feed. It must not hold statements that SQLite could run: those are written once in
//! the store's concern files.

use std::str::FromStr;

use sqlx::postgres::{PgConnectOptions, PgListener, PgPool, PgPoolOptions};

use super::error::{StoreError, WriteFailure};
use super::{Dialect, StoreLocation, StoreOptions};

/// The channel of the change feed's notifications.
pub(crate) const CHANNEL: &str = "hycbf_changes";

pub(crate) static DIALECT: Dialect = Dialect {
    now: "CAST(FLOOR(EXTRACT(EPOCH FROM clock_timestamp()) * 1000) AS BIGINT)",
    seq: "seq",
    begin_write: "BEGIN",
    claim_lock: " FOR UPDATE SKIP LOCKED",
    // Advisory lock keys: "hycbf" in ASCII, then 1 (admissions and capped writes) or 2 (changes).
    admission_lock: Some("SELECT pg_advisory_xact_lock(448311796326401)"),
    lock_automaton: Some("SELECT id FROM automata WHERE id = $1 FOR KEY SHARE"),
    change_lock: Some("SELECT pg_advisory_xact_lock(448311796326402)"),
    notify: Some("SELECT pg_notify('hycbf_changes', $1)"),
    size_query: Some(SIZE_QUERY),
};

pub(super) async fn open(url: &str, location: &StoreLocation, options: &StoreOptions) -> Result<PgPool, StoreError> {
    let open_error = |source| StoreError::Open { path: location.redacted(), source };
    let lock_timeout = format!("{}ms", options.busy_timeout.as_millis().max(1));
    let connect = PgConnectOptions::from_str(url)
        .map_err(open_error)?
        .application_name("hycbf")
        .options([("lock_timeout", lock_timeout.as_str())]);
    let pool = PgPoolOptions::new()
        .max_connections(options.max_connections.max(1))
        .min_connections(1)
        .acquire_timeout(options.acquire_timeout)
        .connect_with(connect)
        .await
        .map_err(open_error)?;
    // sqlx holds an advisory lock while it migrates, so processes starting together migrate once.
    sqlx::migrate!("./migrations/postgres").run(&pool).await?;
    Ok(pool)
}

/// A SQLSTATE of a failed statement, classified.
pub(super) fn classify(sqlstate: &str) -> WriteFailure {
    match sqlstate {
        // serialization_failure, deadlock_detected, lock_not_available (lock_timeout),
        // too_many_connections, admin/crash shutdown and cannot_connect_now (a restarting server).
        "40001" | "40P01" | "55P03" | "53300" | "57P01" | "57P02" | "57P03" => WriteFailure::Busy,
        // disk_full.
        "53100" => WriteFailure::Full,
        // io_error, data_corrupted, undefined_file.
        "58030" | "XX001" | "58P01" => WriteFailure::Io,
        // connection_exception and its subclasses.
        s if s.starts_with("08") => WriteFailure::Busy,
        _ => WriteFailure::Other,
    }
}

/// What can be checked of the database from inside: no invalid index, and no succeeded job
/// without its report. `["ok"]` when both hold, else the problems found.
pub(super) async fn integrity_check(pool: &PgPool) -> Result<Vec<String>, StoreError> {
    let problems: Vec<String> = sqlx::query_scalar(
        "SELECT 'invalid index ' || indexrelid::regclass::text FROM pg_index WHERE NOT indisvalid \
         UNION ALL \
         SELECT 'job ' || j.id || ' succeeded without a report' FROM jobs j \
         LEFT JOIN reports r ON r.automaton_id = j.automaton_id WHERE j.status = 'succeeded' AND r.automaton_id IS NULL",
    )
    .fetch_all(pool)
    .await?;
    Ok(if problems.is_empty() { vec!["ok".to_string()] } else { problems })
}

/// The size of the database in bytes (`pg_database_size`).
pub(super) async fn size_bytes(pool: &PgPool) -> Result<u64, StoreError> {
    let size: i64 = sqlx::query_scalar(SIZE_QUERY).fetch_one(pool).await?;
    Ok(size.max(0) as u64)
}

pub(super) const SIZE_QUERY: &str = "SELECT pg_database_size(current_database())";

/// A connection that listens for the change feed's notifications.
pub(super) async fn listener(pool: &PgPool) -> Result<PgListener, StoreError> {
    let mut listener = PgListener::connect_with(pool).await?;
    listener.listen(CHANNEL).await?;
    Ok(listener)
}
