//! The SQLite store: specs, synthesis jobs, computed grids and reports (CONTRACT section 4).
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

use std::future::Future;
use std::io::{Read, Write};
use std::path::Path;
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use sqlx::sqlite::SqliteConnection;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Connection, Row};
use thiserror::Error;

use crate::grid::ValueGrid;
use crate::spec::{Automaton, SpecDoc};
use crate::synthesis::{GridKey, ModeGrids, Synthesis, SynthesisProgress, SynthesisReport, TransitionGrids};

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
    /// The short code of a storage failure (`storage_full`, `storage_io`, `storage_busy`), if it is one.
    pub fn storage_code(&self) -> Option<&'static str> {
        match self {
            StoreError::Full { .. } => Some("storage_full"),
            StoreError::Io { .. } => Some("storage_io"),
            StoreError::Busy { .. } => Some("storage_busy"),
            _ => None,
        }
    }
}

/// How a failed write is handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum WriteFailure {
    /// Another connection holds the lock, or no connection was free: try again later.
    Busy,
    Full,
    Io,
    Other,
}

fn write_failure(e: &StoreError) -> WriteFailure {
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

fn corrupt(what: impl Into<String>, reason: impl ToString) -> StoreError {
    StoreError::CorruptRecord { what: what.into(), reason: reason.to_string() }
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

/// The life cycle of a synthesis job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobStatus {
    pub const ALL: [JobStatus; 5] =
        [JobStatus::Queued, JobStatus::Running, JobStatus::Succeeded, JobStatus::Failed, JobStatus::Cancelled];

    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    /// Whether the job will not change any more by itself.
    pub fn is_terminal(self) -> bool {
        matches!(self, JobStatus::Succeeded | JobStatus::Failed | JobStatus::Cancelled)
    }
}

impl FromStr for JobStatus {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        JobStatus::ALL.into_iter().find(|j| j.as_str() == s).ok_or_else(|| format!("unknown job status `{s}`"))
    }
}

impl std::fmt::Display for JobStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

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

/// A job row.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRecord {
    pub id: String,
    pub automaton_id: String,
    pub status: JobStatus,
    pub fraction: f64,
    pub stage: Option<String>,
    pub step: Option<i64>,
    pub residual: Option<f64>,
    pub error: Option<String>,
    pub attempts: i64,
    pub cancel_requested: bool,
    pub created_at: i64,
    pub queued_at: i64,
    pub started_at: Option<i64>,
    pub finished_at: Option<i64>,
    pub heartbeat_at: Option<i64>,
}

/// A job a worker has just claimed (it is `running` and belongs to that worker).
#[derive(Debug, Clone, PartialEq)]
pub struct ClaimedJob {
    pub id: String,
    pub automaton_id: String,
    pub attempts: i64,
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

/// What a cancel request did.
#[derive(Debug, Clone, PartialEq)]
pub enum CancelOutcome {
    /// The job was queued and is now cancelled.
    Cancelled,
    /// The job is running: its worker has been asked to stop.
    Requested,
    /// The job had finished already with this status.
    Finished(JobStatus),
    NotFound,
}

/// A job that `reclaim_stale` found running without a live worker.
#[derive(Debug, Clone, PartialEq)]
pub struct Reclaimed {
    pub job_id: String,
    /// True: queued again; false: failed after too many attempts.
    pub requeued: bool,
}

/// The lattice a grid lives on, as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GridBounds {
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    pub periodic: Vec<bool>,
}

/// Everything about a stored grid except its values.
#[derive(Debug, Clone, PartialEq)]
pub struct GridMeta {
    pub key: GridKey,
    pub shape: Vec<usize>,
    pub bounds: GridBounds,
    /// SHA-256 (hex) of the raw little-endian `f32` values.
    pub checksum: String,
    pub raw_bytes: usize,
    pub stored_bytes: usize,
}

/// A grid ready to be written or just read: metadata and the compressed values.
#[derive(Debug, Clone)]
pub struct EncodedGrid {
    pub meta: GridMeta,
    pub data: Vec<u8>,
}

impl EncodedGrid {
    /// Compresses `values` and computes their checksum.
    pub fn encode(key: GridKey, shape: Vec<usize>, bounds: GridBounds, values: &[f32]) -> EncodedGrid {
        let mut raw = Vec::with_capacity(values.len() * 4);
        for v in values {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        let checksum = hex(&Sha256::digest(&raw));
        let mut enc = flate2::write::ZlibEncoder::new(Vec::with_capacity(raw.len() / 2), flate2::Compression::fast());
        enc.write_all(&raw).expect("writing to memory cannot fail");
        let data = enc.finish().expect("writing to memory cannot fail");
        let meta = GridMeta { key, shape, bounds, checksum, raw_bytes: raw.len(), stored_bytes: data.len() };
        EncodedGrid { meta, data }
    }

    /// Decompresses and verifies the values: a wrong length or checksum is `CorruptGrid`.
    pub fn decode(&self, automaton_id: &str) -> Result<ValueGrid, StoreError> {
        let bad = |reason: String| StoreError::CorruptGrid {
            automaton: automaton_id.to_string(),
            grid: self.meta.key.file_stem(),
            reason,
        };
        let points: usize = self.meta.shape.iter().product();
        if points * 4 != self.meta.raw_bytes {
            return Err(bad(format!(
                "its shape {:?} needs {} bytes but {} are recorded",
                self.meta.shape,
                points * 4,
                self.meta.raw_bytes
            )));
        }
        let mut raw = Vec::with_capacity(self.meta.raw_bytes);
        flate2::read::ZlibDecoder::new(&self.data[..])
            .take(self.meta.raw_bytes as u64 + 1)
            .read_to_end(&mut raw)
            .map_err(|e| bad(format!("its data cannot be decompressed ({e})")))?;
        if raw.len() != self.meta.raw_bytes {
            return Err(bad(format!("it holds {} bytes, {} were expected", raw.len(), self.meta.raw_bytes)));
        }
        if hex(&Sha256::digest(&raw)) != self.meta.checksum {
            return Err(bad("checksum mismatch".into()));
        }
        let values = raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        Ok(ValueGrid::new(self.meta.shape.clone(), values))
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A synthesis encoded for storage (compression is CPU work: do it off the async runtime).
#[derive(Debug, Clone)]
pub struct EncodedSynthesis {
    pub grids: Vec<EncodedGrid>,
    pub report_json: String,
}

/// Encodes every grid of a synthesis and its report.
pub fn encode_synthesis(aut: &Automaton, synthesis: &Synthesis) -> EncodedSynthesis {
    let bounds = grid_bounds(aut);
    let named = synthesis.named_grids(aut);
    let grids = {
        use rayon::prelude::*;
        named
            .into_par_iter()
            .map(|(key, values)| EncodedGrid::encode(key, synthesis.shape.clone(), bounds.clone(), values))
            .collect()
    };
    let report_json = serde_json::to_string(&synthesis.report).expect("a report always serialises");
    EncodedSynthesis { grids, report_json }
}

/// The lattice bounds of an automaton's grids.
pub fn grid_bounds(aut: &Automaton) -> GridBounds {
    let axes = aut.grid.axes();
    GridBounds {
        lo: axes.iter().map(|a| a.lo).collect(),
        hi: axes.iter().map(|a| a.hi).collect(),
        periodic: axes.iter().map(|a| a.periodic).collect(),
    }
}

/// Rebuilds a `Synthesis` from its stored grids and report (the grids are verified).
pub fn decode_synthesis(
    aut: &Automaton,
    automaton_id: &str,
    grids: &[EncodedGrid],
    report_json: &str,
) -> Result<Synthesis, StoreError> {
    let report: SynthesisReport =
        serde_json::from_str(report_json).map_err(|e| corrupt(format!("the report of {automaton_id}"), e))?;
    let shape = aut.grid.shape().to_vec();
    let find = |key: GridKey| -> Result<Vec<f32>, StoreError> {
        let g = grids.iter().find(|g| g.meta.key == key).ok_or_else(|| StoreError::CorruptGrid {
            automaton: automaton_id.to_string(),
            grid: key.file_stem(),
            reason: "it is missing".into(),
        })?;
        let v = g.decode(automaton_id)?;
        if v.shape != shape {
            return Err(StoreError::CorruptGrid {
                automaton: automaton_id.to_string(),
                grid: key.file_stem(),
                reason: format!("its shape {:?} differs from the spec's grid {:?}", v.shape, shape),
            });
        }
        Ok(v.values)
    };
    let mut modes = Vec::with_capacity(aut.modes.len());
    for m in &aut.modes {
        modes.push(ModeGrids {
            initial: find(GridKey::mode(&m.name, "initial"))?,
            local: find(GridKey::mode(&m.name, "local"))?,
            safe: find(GridKey::mode(&m.name, "safe"))?,
        });
    }
    let mut transitions = Vec::with_capacity(aut.transitions.len());
    for t in &aut.transitions {
        let (from, to) = (&aut.modes[t.from].name, &aut.modes[t.to].name);
        transitions.push(TransitionGrids {
            refined: find(GridKey::transition(from, to, "refined"))?,
            safe_switching: find(GridKey::transition(from, to, "safe_switching"))?,
            unsafe_switching: find(GridKey::transition(from, to, "unsafe_switching"))?,
            back_unsafe: find(GridKey::transition(from, to, "back_unsafe"))?,
        });
    }
    Ok(Synthesis { shape, modes, transitions, report })
}

static JOB_COUNTER: AtomicU64 = AtomicU64::new(0);

/// A fresh job id: `j` and 20 hex digits, unique across processes in practice.
fn new_job_id(automaton_id: &str) -> String {
    let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    let count = JOB_COUNTER.fetch_add(1, Ordering::Relaxed);
    let mut h = Sha256::new();
    h.update(automaton_id.as_bytes());
    h.update(nanos.to_le_bytes());
    h.update(count.to_le_bytes());
    h.update(std::process::id().to_le_bytes());
    let digest = h.finalize();
    format!("j{}", &hex(&digest)[..20])
}

const JOB_COLUMNS: &str = "id, automaton_id, status, progress_fraction, progress_stage, progress_step, \
     progress_residual, error, attempts, cancel_requested, created_at, queued_at, started_at, finished_at, heartbeat_at";

fn job_from_row(row: &sqlx::sqlite::SqliteRow) -> Result<JobRecord, StoreError> {
    let id: String = row.try_get("id")?;
    let status: String = row.try_get("status")?;
    Ok(JobRecord {
        status: status.parse().map_err(|e| corrupt(format!("job {id}"), e))?,
        automaton_id: row.try_get("automaton_id")?,
        fraction: row.try_get("progress_fraction")?,
        stage: row.try_get("progress_stage")?,
        step: row.try_get("progress_step")?,
        residual: row.try_get("progress_residual")?,
        error: row.try_get("error")?,
        attempts: row.try_get("attempts")?,
        cancel_requested: row.try_get::<i64, _>("cancel_requested")? != 0,
        created_at: row.try_get("created_at")?,
        queued_at: row.try_get("queued_at")?,
        started_at: row.try_get("started_at")?,
        finished_at: row.try_get("finished_at")?,
        heartbeat_at: row.try_get("heartbeat_at")?,
        id,
    })
}

fn grid_from_row(row: &sqlx::sqlite::SqliteRow, with_data: bool) -> Result<EncodedGrid, StoreError> {
    let mode: String = row.try_get("mode")?;
    let to: Option<String> = row.try_get("to_mode")?;
    let kind: String = row.try_get("kind")?;
    let key = GridKey { mode, to, kind };
    let what = || format!("grid {}", key.file_stem());
    let shape: String = row.try_get("shape")?;
    let bounds: String = row.try_get("bounds")?;
    let shape: Vec<usize> = serde_json::from_str(&shape).map_err(|e| corrupt(what(), e))?;
    let bounds: GridBounds = serde_json::from_str(&bounds).map_err(|e| corrupt(what(), e))?;
    let raw_bytes: i64 = row.try_get("raw_bytes")?;
    let stored_bytes: i64 = row.try_get("stored_bytes")?;
    let data: Vec<u8> = if with_data { row.try_get("data")? } else { Vec::new() };
    Ok(EncodedGrid {
        meta: GridMeta {
            key,
            shape,
            bounds,
            checksum: row.try_get("checksum")?,
            raw_bytes: usize::try_from(raw_bytes).unwrap_or(usize::MAX),
            stored_bytes: usize::try_from(stored_bytes).unwrap_or(0),
        },
        data,
    })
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

    pub async fn job(&self, job_id: &str) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query(&format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?"))
            .bind(job_id)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| job_from_row(&r)).transpose()
    }

    pub async fn job_for_automaton(&self, automaton_id: &str) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query(&format!("SELECT {JOB_COLUMNS} FROM jobs WHERE automaton_id = ?"))
            .bind(automaton_id)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| job_from_row(&r)).transpose()
    }

    /// Claims the oldest queued job atomically (one statement), marking it running.
    pub async fn claim_next(&self) -> Result<Option<ClaimedJob>, StoreError> {
        self.claim("SELECT id FROM jobs WHERE status = 'queued' ORDER BY queued_at, rowid LIMIT 1", None).await
    }

    /// Claims one particular job if it is queued.
    pub async fn claim_job(&self, job_id: &str) -> Result<Option<ClaimedJob>, StoreError> {
        self.claim("SELECT id FROM jobs WHERE status = 'queued' AND id = ?2", Some(job_id)).await
    }

    async fn claim(&self, select: &str, job_id: Option<&str>) -> Result<Option<ClaimedJob>, StoreError> {
        self.write(|| "the claim of a queued job".to_string(), || self.claim_once(select, job_id)).await
    }

    async fn claim_once(&self, select: &str, job_id: Option<&str>) -> Result<Option<ClaimedJob>, StoreError> {
        let now = now_ms();
        let sql = format!(
            "UPDATE jobs SET status = 'running', attempts = attempts + 1, started_at = ?1, heartbeat_at = ?1, \
             finished_at = NULL, error = NULL, cancel_requested = 0, progress_fraction = 0, \
             progress_stage = 'starting', progress_step = 0, progress_residual = NULL \
             WHERE id = ({select}) AND status = 'queued' RETURNING id, automaton_id, attempts"
        );
        let mut q = sqlx::query(&sql).bind(now);
        if let Some(id) = job_id {
            q = q.bind(id);
        }
        let row = q.fetch_optional(&self.pool).await?;
        row.map(|r| {
            Ok(ClaimedJob {
                id: r.try_get("id")?,
                automaton_id: r.try_get("automaton_id")?,
                attempts: r.try_get("attempts")?,
            })
        })
        .transpose()
    }

    /// Records a running job's progress and heartbeat. Returns `Some(cancel_requested)` while the
    /// job is still running, `None` when it no longer is (deleted or cancelled from elsewhere).
    pub async fn record_progress(
        &self,
        job: &ClaimedJob,
        p: Option<&SynthesisProgress>,
    ) -> Result<Option<bool>, StoreError> {
        let now = now_ms();
        let row = match p {
            Some(p) => sqlx::query(
                "UPDATE jobs SET progress_fraction = ?, progress_stage = ?, progress_step = ?, progress_residual = ?, \
                     heartbeat_at = ? WHERE id = ? AND status = 'running' AND attempts = ? RETURNING cancel_requested",
            )
            .bind(if p.fraction.is_finite() { p.fraction.clamp(0.0, 1.0) } else { 0.0 })
            .bind(&p.stage)
            .bind(i64::try_from(p.step).unwrap_or(i64::MAX))
            .bind(p.residual.filter(|r| r.is_finite()))
            .bind(now)
            .bind(&job.id)
            .bind(job.attempts)
            .fetch_optional(&self.pool)
            .await?,
            None => {
                sqlx::query(
                    "UPDATE jobs SET heartbeat_at = ? WHERE id = ? AND status = 'running' AND attempts = ? \
                     RETURNING cancel_requested",
                )
                .bind(now)
                .bind(&job.id)
                .bind(job.attempts)
                .fetch_optional(&self.pool)
                .await?
            }
        };
        row.map(|r| Ok(r.try_get::<i64, _>("cancel_requested")? != 0)).transpose()
    }

    /// Stores a synthesis's grids and report, marks its job succeeded and records the completion,
    /// in one transaction. The write is fenced: it commits only if the job is still `running`
    /// under this claim's attempt. False (and nothing written) when it is not: deleted meanwhile,
    /// or reaped as stale and claimed again (by this process or another), so a worker that lost
    /// its claim can never complete the job a second time.
    pub async fn finish_success(&self, job: &ClaimedJob, result: &EncodedSynthesis) -> Result<bool, StoreError> {
        let what = || {
            let bytes: usize = result.grids.iter().map(|g| g.data.len()).sum();
            format!(
                "the result of job {} ({} grids, {bytes} compressed bytes, and the report of automaton {})",
                job.id,
                result.grids.len(),
                job.automaton_id
            )
        };
        self.write(what, || self.finish_success_once(job, result)).await
    }

    async fn finish_success_once(&self, job: &ClaimedJob, result: &EncodedSynthesis) -> Result<bool, StoreError> {
        let mut conn = self.pool.acquire().await?;
        let r = Self::finish_success_tx(&mut conn, job, result).await;
        if r.is_err() {
            discard_after_failed_transaction(&mut conn);
        }
        r
    }

    async fn finish_success_tx(
        conn: &mut SqliteConnection,
        job: &ClaimedJob,
        result: &EncodedSynthesis,
    ) -> Result<bool, StoreError> {
        let now = now_ms();
        let mut tx = conn.begin_with("BEGIN IMMEDIATE").await?;
        let updated = sqlx::query(
            "UPDATE jobs SET status = 'succeeded', finished_at = ?1, heartbeat_at = ?1, progress_fraction = 1, \
             progress_stage = 'done', error = NULL WHERE id = ?2 AND status = 'running' AND attempts = ?3",
        )
        .bind(now)
        .bind(&job.id)
        .bind(job.attempts)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if updated != 1 {
            tx.rollback().await?;
            return Ok(false);
        }
        sqlx::query("DELETE FROM grids WHERE automaton_id = ?").bind(&job.automaton_id).execute(&mut *tx).await?;
        for g in &result.grids {
            let m = &g.meta;
            sqlx::query(
                "INSERT INTO grids (automaton_id, mode, to_mode, kind, shape, bounds, checksum, raw_bytes, data) \
                 VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(&job.automaton_id)
            .bind(&m.key.mode)
            .bind(&m.key.to)
            .bind(&m.key.kind)
            .bind(serde_json::to_string(&m.shape).expect("a shape serialises"))
            .bind(serde_json::to_string(&m.bounds).expect("bounds serialise"))
            .bind(&m.checksum)
            .bind(m.raw_bytes as i64)
            .bind(&g.data)
            .execute(&mut *tx)
            .await?;
        }
        sqlx::query("INSERT OR REPLACE INTO reports (automaton_id, report, created_at) VALUES (?, ?, ?)")
            .bind(&job.automaton_id)
            .bind(&result.report_json)
            .bind(now)
            .execute(&mut *tx)
            .await?;
        sqlx::query(
            "INSERT INTO completions (job_id, automaton_id, attempt, pid, grids, completed_at) VALUES (?, ?, ?, ?, ?, ?)",
        )
        .bind(&job.id)
        .bind(&job.automaton_id)
        .bind(job.attempts)
        .bind(i64::from(std::process::id()))
        .bind(result.grids.len() as i64)
        .bind(now)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(true)
    }

    /// Ends a running job as failed with a message. False when it was not running.
    pub async fn finish_failed(&self, job: &ClaimedJob, message: &str) -> Result<bool, StoreError> {
        self.finish(job, "failed", Some(message)).await
    }

    /// Ends a running job as cancelled. False when it was not running.
    pub async fn finish_cancelled(&self, job: &ClaimedJob) -> Result<bool, StoreError> {
        self.finish(job, "cancelled", None).await
    }

    async fn finish(&self, job: &ClaimedJob, status: &str, error: Option<&str>) -> Result<bool, StoreError> {
        self.write(|| format!("the end ({status}) of job {}", job.id), || self.finish_once(job, status, error)).await
    }

    async fn finish_once(&self, job: &ClaimedJob, status: &str, error: Option<&str>) -> Result<bool, StoreError> {
        let now = now_ms();
        let n = sqlx::query(
            "UPDATE jobs SET status = ?, error = ?, finished_at = ?, heartbeat_at = ? \
             WHERE id = ? AND status = 'running' AND attempts = ?",
        )
        .bind(status)
        .bind(error)
        .bind(now)
        .bind(now)
        .bind(&job.id)
        .bind(job.attempts)
        .execute(&self.pool)
        .await?
        .rows_affected();
        Ok(n == 1)
    }

    /// Puts a running job back in the queue (at its old place) so it resumes later.
    pub async fn requeue(&self, job: &ClaimedJob) -> Result<bool, StoreError> {
        let n = self
            .write(
                || format!("the re-queueing of job {}", job.id),
                || async move {
                    Ok(sqlx::query(
                        "UPDATE jobs SET status = 'queued', cancel_requested = 0, progress_stage = 'interrupted', \
                         heartbeat_at = NULL WHERE id = ? AND status = 'running' AND attempts = ?",
                    )
                    .bind(&job.id)
                    .bind(job.attempts)
                    .execute(&self.pool)
                    .await?
                    .rows_affected())
                },
            )
            .await?;
        Ok(n == 1)
    }

    /// Cancels a queued job at once, or flags a running one for its worker.
    pub async fn request_cancel(&self, job_id: &str) -> Result<CancelOutcome, StoreError> {
        self.write(|| format!("the cancellation of job {job_id}"), || self.request_cancel_once(job_id)).await
    }

    async fn request_cancel_once(&self, job_id: &str) -> Result<CancelOutcome, StoreError> {
        let now = now_ms();
        let n = sqlx::query("UPDATE jobs SET status = 'cancelled', finished_at = ? WHERE id = ? AND status = 'queued'")
            .bind(now)
            .bind(job_id)
            .execute(&self.pool)
            .await?
            .rows_affected();
        if n == 1 {
            return Ok(CancelOutcome::Cancelled);
        }
        let n = sqlx::query("UPDATE jobs SET cancel_requested = 1 WHERE id = ? AND status = 'running'")
            .bind(job_id)
            .execute(&self.pool)
            .await?
            .rows_affected();
        if n == 1 {
            return Ok(CancelOutcome::Requested);
        }
        Ok(match self.job(job_id).await? {
            None => CancelOutcome::NotFound,
            Some(j) if j.status == JobStatus::Running => CancelOutcome::Requested,
            Some(j) if j.status == JobStatus::Queued => {
                // Lost a race with a claim and a requeue; try once more.
                return Box::pin(self.request_cancel_once(job_id)).await;
            }
            Some(j) => CancelOutcome::Finished(j.status),
        })
    }

    /// Finds running jobs whose heartbeat is older than `stale_ms` (their process died) and
    /// queues them again, or fails them once they have been started `max_attempts` times.
    /// Jobs named in `live` run in this process and are left alone.
    pub async fn reclaim_stale(
        &self,
        stale_ms: i64,
        max_attempts: i64,
        live: &[String],
    ) -> Result<Vec<Reclaimed>, StoreError> {
        let cutoff = now_ms() - stale_ms;
        let rows = sqlx::query(
            "SELECT id, attempts FROM jobs WHERE status = 'running' AND (heartbeat_at IS NULL OR heartbeat_at < ?)",
        )
        .bind(cutoff)
        .fetch_all(&self.pool)
        .await?;
        let mut out = Vec::new();
        for r in rows {
            let id: String = r.try_get("id")?;
            let attempts: i64 = r.try_get("attempts")?;
            if live.contains(&id) {
                continue;
            }
            let guard = "WHERE id = ? AND status = 'running' AND (heartbeat_at IS NULL OR heartbeat_at < ?)";
            let requeued = attempts < max_attempts;
            let idr = id.as_str();
            let n = self.write(|| format!("the reclaiming of stale job {idr}"), || async move {
            Ok(if requeued {
                sqlx::query(&format!(
                    "UPDATE jobs SET status = 'queued', cancel_requested = 0, progress_stage = 'interrupted' {guard}"
                ))
                .bind(idr)
                .bind(cutoff)
                .execute(&self.pool)
                .await?
                .rows_affected()
            } else {
                let msg = format!(
                    "the job was interrupted {attempts} times (its process stopped while running it) and is not retried \
                     again; POST the spec again to retry"
                );
                sqlx::query(&format!("UPDATE jobs SET status = 'failed', error = ?, finished_at = ? {guard}"))
                    .bind(msg)
                    .bind(now_ms())
                    .bind(idr)
                    .bind(cutoff)
                    .execute(&self.pool)
                    .await?
                    .rows_affected()
            })
            }).await?;
            if n == 1 {
                out.push(Reclaimed { job_id: id, requeued });
            }
        }
        Ok(out)
    }

    /// Number of jobs in each status (every status listed, zero included).
    pub async fn job_counts(&self) -> Result<Vec<(JobStatus, i64)>, StoreError> {
        let rows = sqlx::query("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status").fetch_all(&self.pool).await?;
        let mut counts: Vec<(JobStatus, i64)> = JobStatus::ALL.iter().map(|s| (*s, 0)).collect();
        for r in rows {
            let s: String = r.try_get("status")?;
            let n: i64 = r.try_get("n")?;
            if let Ok(st) = s.parse::<JobStatus>() {
                if let Some(c) = counts.iter_mut().find(|c| c.0 == st) {
                    c.1 = n;
                }
            }
        }
        Ok(counts)
    }

    /// The grids of an automaton without their values, in synthesis order.
    pub async fn grid_list(&self, automaton_id: &str) -> Result<Vec<GridMeta>, StoreError> {
        let rows = sqlx::query(
            "SELECT mode, to_mode, kind, shape, bounds, checksum, raw_bytes, length(data) AS stored_bytes \
             FROM grids WHERE automaton_id = ? ORDER BY rowid",
        )
        .bind(automaton_id)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(|r| grid_from_row(r, false).map(|g| g.meta)).collect()
    }

    /// One stored grid, still compressed (`EncodedGrid::decode` verifies and expands it).
    pub async fn grid(&self, automaton_id: &str, key: &GridKey) -> Result<Option<EncodedGrid>, StoreError> {
        let row = sqlx::query(
            "SELECT mode, to_mode, kind, shape, bounds, checksum, raw_bytes, length(data) AS stored_bytes, data \
             FROM grids WHERE automaton_id = ? AND mode = ? AND COALESCE(to_mode, '') = ? AND kind = ?",
        )
        .bind(automaton_id)
        .bind(&key.mode)
        .bind(key.to.as_deref().unwrap_or(""))
        .bind(&key.kind)
        .fetch_optional(&self.pool)
        .await?;
        row.map(|r| grid_from_row(&r, true)).transpose()
    }

    /// Every stored grid of an automaton, still compressed.
    pub async fn grids(&self, automaton_id: &str) -> Result<Vec<EncodedGrid>, StoreError> {
        let rows = sqlx::query(
            "SELECT mode, to_mode, kind, shape, bounds, checksum, raw_bytes, length(data) AS stored_bytes, data \
             FROM grids WHERE automaton_id = ? ORDER BY rowid",
        )
        .bind(automaton_id)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(|r| grid_from_row(r, true)).collect()
    }

    /// The synthesis report (JSON text), once the job has succeeded.
    pub async fn report(&self, automaton_id: &str) -> Result<Option<String>, StoreError> {
        Ok(sqlx::query_scalar("SELECT report FROM reports WHERE automaton_id = ?")
            .bind(automaton_id)
            .fetch_optional(&self.pool)
            .await?)
    }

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

    /// Everything needed to rebuild a succeeded synthesis: the spec, the grids and the report.
    /// `None` when the automaton does not exist or has no report yet.
    pub async fn stored_synthesis(
        &self,
        automaton_id: &str,
    ) -> Result<Option<(AutomatonRecord, Vec<EncodedGrid>, String)>, StoreError> {
        let Some(record) = self.automaton(automaton_id).await? else { return Ok(None) };
        let Some(report) = self.report(automaton_id).await? else { return Ok(None) };
        let grids = self.grids(automaton_id).await?;
        Ok(Some((record, grids, report)))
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

    fn grid() -> EncodedGrid {
        let bounds = GridBounds { lo: vec![0.0, 0.0], hi: vec![1.0, 2.0], periodic: vec![false, false] };
        let values: Vec<f32> = (0..12).map(|i| i as f32 * 0.5 - 2.0).collect();
        EncodedGrid::encode(GridKey::transition("dry", "ice", "refined"), vec![3, 4], bounds, &values)
    }

    #[test]
    fn encoded_grid_round_trips_and_checksums_raw_values() {
        let g = grid();
        let back = g.decode("a1").unwrap();
        assert_eq!(back.shape, vec![3, 4]);
        assert_eq!(back.values[5], 0.5);
        let raw: Vec<u8> = back.values.iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(g.meta.checksum, hex(&Sha256::digest(&raw)));
        assert_eq!(g.meta.raw_bytes, 48);
    }

    #[test]
    fn tampered_grid_is_reported_corrupt() {
        let mut g = grid();
        let other = EncodedGrid::encode(g.meta.key.clone(), vec![3, 4], g.meta.bounds.clone(), &[1.0; 12]);
        g.data = other.data;
        let err = g.decode("a1").unwrap_err().to_string();
        assert_eq!(err, "grid dry-ice.refined of automaton a1 is corrupt: checksum mismatch");
        let mut g = grid();
        g.data[3] ^= 0xff;
        let err = g.decode("a1").unwrap_err().to_string();
        assert!(err.starts_with("grid dry-ice.refined of automaton a1 is corrupt"), "{err}");
    }
}
