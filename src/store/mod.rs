//! The SQLite store: specs, synthesis jobs, computed grids and reports (docs/contract.md, "Storage and jobs").
//!
//! Owns: the connection pool (WAL, busy timeout, foreign keys, synchronous FULL), the embedded
//! migrations in `migrations/`, every SQL statement of the crate, the encoding of grids (raw
//! little-endian `f32`, zlib-compressed, SHA-256 checksum) and their verification on read. The
//! job state machine's transitions are single statements or `BEGIN IMMEDIATE` transactions, so two
//! processes sharing a file never both claim a job and a crash never leaves half a result. The
//! result write is fenced: it commits only while the job is `running` under the writer's attempt,
//! and it records a row in `completions` in the same transaction, so a job completes once. Write
//! transactions are retried with bounded exponential back-off on SQLITE_BUSY / SQLITE_LOCKED and
//! pool time-outs; a full disk (or `max_db_bytes`) is `StoreError::Full` after a rollback. It must
//! not run syntheses, know about HTTP, or hold anything in memory beyond the pool.
//!
//! The files follow the concerns: `error` (errors and the classification of failed writes),
//! `codec` (the grid encoding), `automata` (submit, list, delete), `job_state` (claim, heartbeat,
//! finish, requeue, reclaim), `results` (grids and reports read back) and `audit`.

mod audit;
mod automata;
mod codec;
mod error;
mod job_state;
mod results;

use std::future::Future;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous};

pub use audit::{Completion, GridAudit};
pub use automata::{AutomatonRecord, AutomatonSummary, Submission};
pub use codec::{decode_synthesis, encode_synthesis, grid_bounds, EncodedGrid, EncodedSynthesis, GridBounds, GridMeta};
pub use error::StoreError;
pub use job_state::{CancelOutcome, ClaimedJob, JobRecord, JobStatus, Reclaimed};

use error::{write_failure, WriteFailure};

/// How the store connects, and how hard it tries before a write gives up.
#[derive(Debug, Clone, PartialEq)]
pub struct StoreOptions {
    /// How long one statement waits for another connection's lock (SQLite's busy timeout).
    pub busy_timeout: Duration,
    /// How many times a write transaction is tried again after SQLITE_BUSY / SQLITE_LOCKED or a
    /// pool time-out.
    pub write_retries: u32,
    /// The first pause before a retry; it doubles with each retry up to `retry_max_pause`.
    pub retry_base: Duration,
    pub retry_max_pause: Duration,
    /// A cap on the size of the database file in bytes (`PRAGMA max_page_count` on every
    /// connection); writes beyond it fail with SQLITE_FULL as on a full disk.
    pub max_db_bytes: Option<u64>,
    /// How long a caller waits for a free connection.
    pub acquire_timeout: Duration,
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
        }
    }
}

/// Milliseconds since the Unix epoch.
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

/// Closes a connection instead of returning it to the pool once a transaction on it failed. After
/// SQLITE_FULL or an I/O error SQLite may roll the transaction back by itself; sqlx's ROLLBACK
/// then fails and it keeps counting the transaction as open, so every later `BEGIN` on that
/// connection would fail ("begin_with at non-zero transaction depth"). A fresh connection is cheap.
fn discard_after_failed_transaction(conn: &mut sqlx::pool::PoolConnection<sqlx::Sqlite>) {
    conn.close_on_drop();
}

/// Handle on one database file; cheap to clone.
#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
    options: Arc<StoreOptions>,
    /// Write transactions tried again after a busy or locked database, since opening.
    busy_retries: Arc<AtomicU64>,
}

impl Store {
    /// Opens (creating if needed) the database file and brings its schema up to date.
    pub async fn open(path: &Path) -> Result<Store, StoreError> {
        Store::open_with(path, StoreOptions::default()).await
    }

    /// `open` with explicit connection and retry settings.
    pub async fn open_with(path: &Path, options: StoreOptions) -> Result<Store, StoreError> {
        let connect = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .busy_timeout(options.busy_timeout)
            .foreign_keys(true);
        let max_db_bytes = options.max_db_bytes;
        let pool = SqlitePoolOptions::new()
            .max_connections(8)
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
        Ok(Store { pool, options: Arc::new(options), busy_retries: Arc::new(AtomicU64::new(0)) })
    }

    /// The settings the store was opened with.
    pub fn options(&self) -> &StoreOptions {
        &self.options
    }

    /// Write transactions tried again after a busy or locked database since the store was opened.
    pub fn busy_retries(&self) -> u64 {
        self.busy_retries.load(Ordering::Relaxed)
    }

    /// Runs a write transaction (`attempt` must begin, and commit or roll back, its own), trying
    /// it again with exponential back-off while the database is busy or locked. A full disk or an
    /// I/O error is reported as `Full` / `Io` naming `what` was written.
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
            match write_failure(&e) {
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
                WriteFailure::Full => return Err(StoreError::Full { what: what(), cause: e.to_string() }),
                WriteFailure::Io => return Err(StoreError::Io { what: what(), cause: e.to_string() }),
                WriteFailure::Other => return Err(e),
            }
        }
    }

    /// Closes every connection (waits for statements in flight).
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// The raw pool, for tests and tools that inspect the file.
    pub fn pool(&self) -> &SqlitePool {
        &self.pool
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
