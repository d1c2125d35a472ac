//! Following the store's change log in this process, so that every process sharing a store
//! behaves as one service.
//!
//! Owns: the task that waits for changes (a PostgreSQL notification, or the poll interval), reads
//! the log from where it left off and acts on each change: a deleted automaton's cached filter and
//! decoded grids are dropped, and a submitted one wakes an idle worker. With notifications a
//! change reaches every process in milliseconds; without (SQLite, or a lost connection) within
//! `POLL`. It also prunes the log. It must not touch a request: handlers never wait for it.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::watch;
use tokio::task::JoinHandle;

use super::AppState;
use crate::store::{Change, ChangeKind, Wake};

/// The longest a change waits to be seen when no notification arrives.
pub const POLL: Duration = Duration::from_millis(500);
/// Changes older than this are pruned from the log.
pub const KEEP: Duration = Duration::from_secs(3600);
const PRUNE_EVERY: Duration = Duration::from_secs(60);
const BATCH: i64 = 1000;

/// Counters for `/metrics`.
#[derive(Debug, Default)]
pub struct ChangeStats {
    /// Changes acted on, by kind.
    pub submitted: AtomicU64,
    pub finished: AtomicU64,
    pub deleted: AtomicU64,
    /// Wake-ups by a notification.
    pub notified: AtomicU64,
    /// The `seq` of the last change seen.
    pub last_seq: AtomicI64,
    /// 1 while notifications arrive (PostgreSQL's LISTEN), 0 while only polling.
    pub listening: AtomicU64,
}

impl ChangeStats {
    /// Appends the counters in the Prometheus text format.
    pub fn render(&self, out: &mut String) {
        let ld = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let _ = writeln!(
            out,
            "# HELP hycbf_store_changes_total Changes of the shared store this process acted on, by kind."
        );
        let _ = writeln!(out, "# TYPE hycbf_store_changes_total counter");
        for (kind, n) in [("submitted", &self.submitted), ("finished", &self.finished), ("deleted", &self.deleted)] {
            let _ = writeln!(out, "hycbf_store_changes_total{{kind=\"{kind}\"}} {}", ld(n));
        }
        let _ = writeln!(out, "# HELP hycbf_store_change_notifications_total Wake-ups by a notification of the store.");
        let _ = writeln!(out, "# TYPE hycbf_store_change_notifications_total counter");
        let _ = writeln!(out, "hycbf_store_change_notifications_total {}", ld(&self.notified));
        let _ =
            writeln!(out, "# HELP hycbf_store_change_seq The last change of the store's log this process has seen.");
        let _ = writeln!(out, "# TYPE hycbf_store_change_seq gauge");
        let _ = writeln!(out, "hycbf_store_change_seq {}", self.last_seq.load(Ordering::Relaxed));
        let _ =
            writeln!(out, "# HELP hycbf_store_listening 1 while the store notifies changes, 0 while they are polled.");
        let _ = writeln!(out, "# TYPE hycbf_store_listening gauge");
        let _ = writeln!(out, "hycbf_store_listening {}", ld(&self.listening));
    }
}

/// Starts following the log; the task ends when `stop` turns true.
pub fn spawn(app: AppState, stop: watch::Receiver<bool>) -> JoinHandle<()> {
    tokio::spawn(follow(app, stop))
}

async fn follow(app: AppState, mut stop: watch::Receiver<bool>) {
    let store = app.store.clone();
    // Only what changes from now on matters: the caches start empty.
    let mut last = loop {
        match store.last_change().await {
            Ok(seq) => break seq,
            Err(e) => {
                tracing::warn!(error = %e, "cannot read the store's change log; trying again");
                tokio::select! {
                    _ = tokio::time::sleep(POLL) => {}
                    _ = stop.changed() => return,
                }
            }
        }
    };
    app.changes.last_seq.store(last, Ordering::Relaxed);
    let mut signal = store.change_signal().await;
    app.changes.listening.store(u64::from(signal.is_notified()), Ordering::Relaxed);
    let mut pruned = Instant::now();
    let mut failing = false;
    loop {
        let wake = tokio::select! {
            w = signal.wait(POLL) => w,
            _ = stop.changed() => return,
        };
        match wake {
            Wake::Notified => {
                app.changes.notified.fetch_add(1, Ordering::Relaxed);
            }
            Wake::Reconnecting => app.changes.listening.store(0, Ordering::Relaxed),
            Wake::Interval => {}
        }
        if wake == Wake::Notified {
            app.changes.listening.store(1, Ordering::Relaxed);
        }
        loop {
            match store.changes_after(last, BATCH).await {
                Ok(changes) => {
                    if failing {
                        tracing::info!("the store's change log is readable again");
                        failing = false;
                    }
                    for c in &changes {
                        apply(&app, c);
                        last = c.seq;
                    }
                    app.changes.last_seq.store(last, Ordering::Relaxed);
                    if (changes.len() as i64) < BATCH {
                        break;
                    }
                }
                Err(e) => {
                    if !failing {
                        tracing::warn!(error = %e, "cannot read the store's change log; trying again");
                        failing = true;
                    }
                    break;
                }
            }
        }
        if pruned.elapsed() > PRUNE_EVERY {
            pruned = Instant::now();
            if let Err(e) = store.prune_changes(KEEP).await {
                tracing::warn!(error = %e, "cannot prune the store's change log");
            }
        }
    }
}

fn apply(app: &AppState, c: &Change) {
    match c.kind {
        ChangeKind::Deleted => {
            app.changes.deleted.fetch_add(1, Ordering::Relaxed);
            app.filters.remove(&c.automaton_id);
            app.plot_grids.forget(&c.automaton_id);
            tracing::debug!(automaton_id = %c.automaton_id, seq = c.seq, "a deleted automaton left the caches");
        }
        ChangeKind::Submitted => {
            app.changes.submitted.fetch_add(1, Ordering::Relaxed);
            app.jobs.notify();
        }
        ChangeKind::Finished => {
            app.changes.finished.fetch_add(1, Ordering::Relaxed);
        }
    }
}
