//! The change log that every process sharing a store follows: which automata were submitted (or
//! queued again), finished or deleted, in commit order.
//!
//! Owns: reading the log (`changes_after`, `last_change`), pruning it, and `ChangeSignal`, which
//! waits for the next change: a PostgreSQL notification (LISTEN on `hycbf_changes`, sent by the
//! writing transaction when it commits) or, at the latest, the poll interval. A reader polls
//! the log after every wake, so a lost notification or a dropped connection delays a change by
//! at most one interval and never loses it. The rows are written by the transactions that make
//! the changes (`record_change!`). It must not act on a change: the service drops its caches and
//! wakes its workers.

use std::time::{Duration, Instant};

use sqlx::postgres::PgListener;
use sqlx::Row;

use super::error::{corrupt, StoreError};
use super::{Backend, Store};

/// What happened to an automaton.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChangeKind {
    /// Stored with a queued job, or its job queued again.
    Submitted,
    /// Its synthesis succeeded.
    Finished,
    /// Deleted with its job, grids and report.
    Deleted,
}

impl ChangeKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ChangeKind::Submitted => "submitted",
            ChangeKind::Finished => "finished",
            ChangeKind::Deleted => "deleted",
        }
    }

    fn parse(s: &str) -> Option<ChangeKind> {
        [ChangeKind::Submitted, ChangeKind::Finished, ChangeKind::Deleted].into_iter().find(|k| k.as_str() == s)
    }
}

/// One row of the change log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Change {
    /// Increases with every change, in commit order.
    pub seq: i64,
    pub automaton_id: String,
    pub kind: ChangeKind,
}

/// Why `ChangeSignal::wait` returned.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Wake {
    /// Another transaction committed a change (PostgreSQL's NOTIFY).
    Notified,
    /// The poll interval passed.
    Interval,
    /// The LISTEN connection was lost and is being re-established; notifications may have been
    /// missed (the log has them all).
    Reconnecting,
}

/// Waits for changes of the store.
pub struct ChangeSignal {
    listener: Option<PgListener>,
}

impl ChangeSignal {
    /// Waits until a change is notified, or `interval` passes.
    pub async fn wait(&mut self, interval: Duration) -> Wake {
        let Some(listener) = self.listener.as_mut() else {
            tokio::time::sleep(interval).await;
            return Wake::Interval;
        };
        let started = Instant::now();
        match tokio::time::timeout(interval, listener.try_recv()).await {
            Err(_) => Wake::Interval,
            Ok(Ok(Some(_))) => {
                // Take whatever else has arrived: one poll answers them all.
                while listener.next_buffered().is_some() {}
                Wake::Notified
            }
            Ok(Ok(None)) => Wake::Reconnecting,
            Ok(Err(e)) => {
                tracing::warn!(error = %e, "the change notifications' connection failed; polling the change log");
                tokio::time::sleep(interval.saturating_sub(started.elapsed())).await;
                Wake::Reconnecting
            }
        }
    }

    /// Whether changes are notified (PostgreSQL) or only polled.
    pub fn is_notified(&self) -> bool {
        self.listener.is_some()
    }
}

impl Store {
    /// The newest change's `seq` (0 for an empty log).
    pub async fn last_change(&self) -> Result<i64, StoreError> {
        let seq: Option<i64> =
            on_pool!(self, pool => sqlx::query_scalar("SELECT MAX(seq) FROM changes").fetch_one(pool).await?);
        Ok(seq.unwrap_or(0))
    }

    /// At most `limit` changes after `seq`, oldest first.
    pub async fn changes_after(&self, seq: i64, limit: i64) -> Result<Vec<Change>, StoreError> {
        let sql = "SELECT seq, automaton_id, kind FROM changes WHERE seq > $1 ORDER BY seq LIMIT $2";
        let rows: Vec<(i64, String, String)> = on_pool!(self, pool => {
            let rows = sqlx::query(sql).bind(seq).bind(limit).fetch_all(pool).await?;
            let mut out = Vec::with_capacity(rows.len());
            for r in rows {
                out.push((r.try_get("seq")?, r.try_get("automaton_id")?, r.try_get("kind")?));
            }
            out
        });
        rows.into_iter()
            .map(|(seq, automaton_id, kind)| {
                let kind = ChangeKind::parse(&kind).ok_or_else(|| corrupt(format!("change {seq}"), kind))?;
                Ok(Change { seq, automaton_id, kind })
            })
            .collect()
    }

    /// Deletes changes older than `age`; returns how many.
    pub async fn prune_changes(&self, age: Duration) -> Result<u64, StoreError> {
        let sql = format!("DELETE FROM changes WHERE at < {} - $1", self.dialect().now);
        let age_ms = i64::try_from(age.as_millis()).unwrap_or(i64::MAX);
        let n = self
            .write(
                || "the pruning of the change log".to_string(),
                || async {
                    Ok(on_pool!(self, pool => sqlx::query(&sql).bind(age_ms).execute(pool).await?.rows_affected()))
                },
            )
            .await?;
        Ok(n)
    }

    /// Something to wait on for the next change: notifications on PostgreSQL (falling back to the
    /// poll interval alone if LISTEN fails), the poll interval on SQLite.
    pub async fn change_signal(&self) -> ChangeSignal {
        let listener = match &self.backend {
            Backend::Sqlite(_) => None,
            Backend::Postgres(pool) => match super::postgres::listener(pool).await {
                Ok(l) => Some(l),
                Err(e) => {
                    tracing::warn!(error = %e, "cannot LISTEN for changes; polling the change log instead");
                    None
                }
            },
        };
        ChangeSignal { listener }
    }
}
