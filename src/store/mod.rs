//! The store: specs, synthesis jobs, computed grids and reports (docs/contract.md, "Storage and
//! jobs"; docs/operations.md, "Crash safety" and "Many processes on PostgreSQL").
//!
//! Owns: one interface, `Store`, over two backends: a SQLite file (`sqlite/`: WAL, busy timeout,
//! foreign keys, synchronous FULL) and a PostgreSQL database (`postgres/`: lock timeout, advisory
//! locks, LISTEN/NOTIFY), each with its embedded migrations (`migrations/`, `migrations/postgres/`);
//! every SQL statement of the crate; the encoding of grids (raw little-endian `f32`,
//! zlib-compressed, SHA-256 checksum) and their verification on read. The statements are written
//! once, in the concern's file, in the SQL both databases speak; a backend's `Dialect` supplies
//! the few pieces that differ (the clock, the insertion order, how a write transaction begins, the
//! row and advisory locks of PostgreSQL). The job state machine's transitions are single
//! statements or transactions guarded by the job's status and attempt, so two processes never
//! both claim a job and a crash never leaves half a result. The result write is fenced: it commits
//! only while the job is `running` under the writer's attempt, and it records a row in
//! `completions` in the same transaction, so a job completes once. Write transactions are retried
//! with bounded exponential back-off while the database is busy, locked or unreachable; a full
//! disk (or `max_db_bytes`) is `StoreError::Full` after a rollback. It must not run syntheses,
//! know about HTTP, or hold anything in memory beyond the pools.
//!
//! The files follow the concerns: `location` (what `--db` names), `error` (errors and the
//! classification of failed writes), `codec` (the grid encoding), `automata` (submit, list,
//! delete), `job_state` (claim, heartbeat, finish, requeue, reclaim), `results` (grids and reports
//! read back), `solves` (the solve cache and checkpoints), `changes` (the change log every process
//! follows) and `audit`; `sqlite` and
//! `postgres` open their database and hold what only that database has.

/// Runs `$body` with `$pool` bound to the store's pool, whichever the backend: the body is the
/// same text for both and is compiled once for each.
macro_rules! on_pool {
    ($store:expr, $pool:ident => $body:expr) => {
        match &$store.backend {
            $crate::store::Backend::Sqlite($pool) => $body,
            $crate::store::Backend::Postgres($pool) => $body,
        }
    };
}

/// Appends a change to the change log inside the open transaction `$tx` (and, on PostgreSQL,
/// notifies the other processes once it commits). `$kind` is a `ChangeKind`.
macro_rules! record_change {
    ($tx:expr, $dialect:expr, $automaton_id:expr, $kind:expr) => {{
        let d: &$crate::store::Dialect = $dialect;
        let kind: $crate::store::ChangeKind = $kind;
        if let Some(lock) = d.change_lock {
            sqlx::query(lock).execute(&mut *$tx).await?;
        }
        sqlx::query(&format!("INSERT INTO changes (automaton_id, kind, at) VALUES ($1, $2, {})", d.now))
            .bind($automaton_id)
            .bind(kind.as_str())
            .execute(&mut *$tx)
            .await?;
        if let Some(notify) = d.notify {
            sqlx::query(notify).bind(format!("{} {}", kind.as_str(), $automaton_id)).execute(&mut *$tx).await?;
        }
    }};
}

/// Runs `$body` inside a write transaction of the store, `$tx` bound to it, on a connection of
/// its own that is closed instead of pooled again if anything fails. `$body` commits (or rolls
/// back) and evaluates to the `Result`.
macro_rules! write_tx {
    ($store:expr, $tx:ident => $body:expr) => {
        on_pool!($store, pool => {
            let mut conn = pool.acquire().await?;
            let begin = $store.dialect().begin_write;
            let result: Result<_, $crate::store::StoreError> = async {
                let mut $tx = sqlx::Connection::begin_with(&mut *conn, begin).await?;
                $body
            }
            .await;
            if result.is_err() {
                $crate::store::discard_after_failed_transaction(&mut conn);
            }
            result
        })
    };
}

/// Inside a write transaction `$tx`: the store's size (`$size_query`) plus `$adding` bytes must
/// stay within `$cap`, else the transaction is rolled back and the write fails `Full`. Used by
/// every write that grows a store which checks its cap itself (PostgreSQL).
macro_rules! refuse_over_cap {
    ($tx:ident, $size_query:expr, $cap:expr, $adding:expr) => {{
        let size: i64 = sqlx::query_scalar($size_query).fetch_one(&mut *$tx).await?;
        let (size, adding, cap) = (size.max(0) as u64, $adding, $cap);
        if size + adding > cap {
            $tx.rollback().await?;
            return Err($crate::store::error::over_cap(size, adding, cap));
        }
    }};
}

mod audit;
mod automata;
mod changes;
mod codec;
mod error;
mod job_state;
mod location;
mod postgres;
mod results;
mod solves;
mod sqlite;

use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use sqlx::postgres::PgPool;
use sqlx::sqlite::SqlitePool;

pub use audit::{Completion, GridAudit};
pub use automata::{Admission, AutomatonRecord, AutomatonSummary, Submission};
pub use changes::{Change, ChangeKind, ChangeSignal, Wake};
pub use codec::{decode_synthesis, encode_synthesis, grid_bounds, EncodedGrid, EncodedSynthesis, GridBounds, GridMeta};
pub use error::StoreError;
pub use job_state::{CancelOutcome, ClaimedJob, JobRecord, JobStatus, Reclaimed};
pub use location::{StoreKind, StoreLocation};
pub use solves::{PackedBytes, StoredCheckpoint, StoredSolve};

use error::{write_failure, WriteFailure};

/// How the store connects, and how hard it tries before a write gives up.
#[derive(Debug, Clone, PartialEq)]
pub struct StoreOptions {
    /// How long one statement waits for another connection's lock (SQLite's busy timeout,
    /// PostgreSQL's `lock_timeout`).
    pub busy_timeout: Duration,
    /// How many times a write transaction is tried again after a busy or locked database, a
    /// pool time-out or (PostgreSQL) a lost connection.
    pub write_retries: u32,
    /// The first pause before a retry; it doubles with each retry up to `retry_max_pause`.
    pub retry_base: Duration,
    pub retry_max_pause: Duration,
    /// A cap on the size of the database in bytes. SQLite: `PRAGMA max_page_count` on every
    /// connection, so writes beyond it fail with SQLITE_FULL as on a full disk. PostgreSQL: the
    /// database's size plus what a write adds is checked inside the write's transaction, under an
    /// advisory lock that every capped write of every process takes.
    pub max_db_bytes: Option<u64>,
    /// How long a caller waits for a free connection.
    pub acquire_timeout: Duration,
    /// Connections in the pool of one process.
    pub max_connections: u32,
}

impl Default for StoreOptions {
    fn default() -> Self {
        StoreOptions {
            busy_timeout: Duration::from_secs(10),
            write_retries: 6,
            retry_base: Duration::from_millis(25),
            retry_max_pause: Duration::from_secs(2),
            max_db_bytes: None,
            acquire_timeout: Duration::from_secs(30),
            max_connections: 8,
        }
    }
}

/// Milliseconds since the Unix epoch, by this process's clock.
pub fn now_ms() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}

/// Formats milliseconds since the epoch as RFC 3339 UTC with milliseconds.
pub fn rfc3339(ms: i64) -> String {
    let secs = ms.div_euclid(1000);
    let millis = ms.rem_euclid(1000);
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + if month <= 2 { 1 } else { 0 };
    format!("{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}.{millis:03}Z", rem / 3600, (rem / 60) % 60, rem % 60)
}

/// The pool of one backend.
#[derive(Debug, Clone)]
pub enum Backend {
    Sqlite(SqlitePool),
    Postgres(PgPool),
}

/// The pieces of SQL in which the two databases differ; everything else is written once.
#[derive(Debug)]
pub(crate) struct Dialect {
    /// An expression for the database's clock in milliseconds since the Unix epoch. Every
    /// timestamp the queue compares (heartbeats, staleness) is taken from it, so processes on
    /// machines whose clocks differ agree on what is stale.
    pub now: &'static str,
    /// The column that orders rows by insertion.
    pub seq: &'static str,
    /// The statement that begins a write transaction.
    pub begin_write: &'static str,
    /// Appended to the sub-select of a claim: a row lock that skips rows other claims hold.
    pub claim_lock: &'static str,
    /// Serialises, across processes, the writes that check a limit before they write (the queue
    /// cap, the size cap); run first in their transaction. None where `begin_write` already does.
    pub admission_lock: Option<&'static str>,
    /// Takes the automaton's row lock before a result write touches its job, so a concurrent
    /// delete waits instead of deadlocking.
    pub lock_automaton: Option<&'static str>,
    /// Serialises change-log inserts to the commit, so they become visible in `seq` order.
    pub change_lock: Option<&'static str>,
    /// Wakes the other processes after the commit: `$1` is the change's text.
    pub notify: Option<&'static str>,
    /// The database's size in bytes, where the size cap is checked by the store rather than by
    /// the database itself.
    pub size_query: Option<&'static str>,
}

/// Closes a connection instead of returning it to the pool once a transaction on it failed. After
/// SQLITE_FULL or an I/O error SQLite may roll the transaction back by itself; sqlx's ROLLBACK
/// then fails and it keeps counting the transaction as open, so every later `BEGIN` on that
/// connection would fail ("begin_with at non-zero transaction depth"). On PostgreSQL a connection
/// whose transaction failed may have lost its socket. A fresh connection is cheap.
fn discard_after_failed_transaction<DB: sqlx::Database>(conn: &mut sqlx::pool::PoolConnection<DB>) {
    conn.close_on_drop();
}

/// Handle on one database; cheap to clone.
#[derive(Debug, Clone)]
pub struct Store {
    backend: Backend,
    location: Arc<StoreLocation>,
    options: Arc<StoreOptions>,
    /// Write transactions tried again after a busy or locked database, since opening.
    busy_retries: Arc<AtomicU64>,
}

impl Store {
    /// Opens (creating if needed) the database and brings its schema up to date.
    pub async fn open(location: impl Into<StoreLocation>) -> Result<Store, StoreError> {
        Store::open_with(location, StoreOptions::default()).await
    }

    /// `open` with explicit connection and retry settings.
    pub async fn open_with(location: impl Into<StoreLocation>, options: StoreOptions) -> Result<Store, StoreError> {
        let location = location.into();
        let backend = match &location {
            StoreLocation::Sqlite(path) => Backend::Sqlite(sqlite::open(path, &options).await?),
            StoreLocation::Postgres(url) => Backend::Postgres(postgres::open(url, &location, &options).await?),
        };
        Ok(Store {
            backend,
            location: Arc::new(location),
            options: Arc::new(options),
            busy_retries: Arc::new(AtomicU64::new(0)),
        })
    }

    /// The settings the store was opened with.
    pub fn options(&self) -> &StoreOptions {
        &self.options
    }

    /// Where the store lives.
    pub fn location(&self) -> &StoreLocation {
        &self.location
    }

    pub fn kind(&self) -> StoreKind {
        self.location.kind()
    }

    pub(crate) fn dialect(&self) -> &'static Dialect {
        match self.backend {
            Backend::Sqlite(_) => &sqlite::DIALECT,
            Backend::Postgres(_) => &postgres::DIALECT,
        }
    }

    /// Write transactions tried again after a busy or locked database since the store was opened.
    pub fn busy_retries(&self) -> u64 {
        self.busy_retries.load(Ordering::Relaxed)
    }

    /// Runs a write transaction (`attempt` must begin, and commit or roll back, its own), trying
    /// it again with exponential back-off while the database is busy, locked or (PostgreSQL)
    /// unreachable. A full disk or an I/O error is reported as `Full` / `Io` naming `what` was
    /// written.
    async fn write<T, F, Fut>(&self, what: impl Fn() -> String, mut attempt: F) -> Result<T, StoreError>
    where
        F: FnMut() -> Fut,
        Fut: Future<Output = Result<T, StoreError>>,
    {
        let started = std::time::Instant::now();
        let mut pause = self.options.retry_base;
        let mut tries = 0u32;
        loop {
            tries += 1;
            let e = match attempt().await {
                Ok(v) => return Ok(v),
                Err(e) => e,
            };
            match write_failure(&e, self.kind()) {
                WriteFailure::Busy if tries <= self.options.write_retries => {
                    self.busy_retries.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(what = %what(), try_number = tries, pause_ms = pause.as_millis() as u64, error = %e,
                        "database busy; retrying the write");
                    tokio::time::sleep(pause).await;
                    pause = (pause * 2).min(self.options.retry_max_pause);
                }
                WriteFailure::Busy => {
                    return Err(StoreError::Busy {
                        what: what(),
                        tries,
                        waited_ms: started.elapsed().as_millis(),
                        cause: e.to_string(),
                    })
                }
                WriteFailure::Full => {
                    // A size cap checked by the store names no write yet: the loop knows which.
                    let cause = match e {
                        StoreError::Full { cause, .. } => cause,
                        e => e.to_string(),
                    };
                    return Err(StoreError::Full { what: what(), cause });
                }
                WriteFailure::Io => return Err(StoreError::Io { what: what(), cause: e.to_string() }),
                WriteFailure::Other => return Err(e),
            }
        }
    }

    /// Closes every connection (waits for statements in flight).
    pub async fn close(&self) {
        on_pool!(self, pool => pool.close().await)
    }

    /// The raw pool, for tests and tools that inspect the database.
    pub fn backend(&self) -> &Backend {
        &self.backend
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_formats_known_instants() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(rfc3339(951_782_400_123), "2000-02-29T00:00:00.123Z");
        assert_eq!(rfc3339(1_700_000_000_000), "2023-11-14T22:13:20.000Z");
    }
}
