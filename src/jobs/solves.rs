//! The solve store a job's synthesis runs against: the synthesis's `SolveStore` backed by the
//! `Store`, for the automaton the job synthesises.
//!
//! Owns: the bridge from the solver's threads (plain threads, outside the async runtime) to the
//! async store: lookups and the final write of a solve wait for the database; a checkpoint is
//! encoded on the solve's thread (a copy of its state), then compressed and written by a task of
//! the runtime while the solve goes on, one write per solve at a time, the last one done before
//! the solve is kept. Every failure is logged and skipped: without the cache a synthesis still
//! computes everything. It must not decide what is cached: the synthesis's `Reusing` runner does.

use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::runtime::Handle;

use crate::levelset::{Checkpoint, CheckpointView, SolveReport};
use crate::store::{PackedBytes, Store};
use crate::synthesis::reuse::{SolveKey, SolveStore};

/// The longest a finished solve waits for its checkpoint's write before it is kept.
const KEEP_WAIT: Duration = Duration::from_secs(60);

/// The store's solves and checkpoints as one automaton's synthesis sees them.
pub struct StoreSolves {
    store: Store,
    runtime: Handle,
    automaton_id: String,
    every: Duration,
    /// Solves whose checkpoint is being written.
    writing: Arc<Mutex<HashSet<SolveKey>>>,
}

impl StoreSolves {
    /// For the synthesis of `automaton_id`, checkpointing every `every`; `runtime` runs the
    /// store's futures (the caller must not be one of its worker threads).
    pub fn new(store: Store, runtime: Handle, automaton_id: &str, every: Duration) -> StoreSolves {
        StoreSolves {
            store,
            runtime,
            automaton_id: automaton_id.to_string(),
            every,
            writing: Arc::new(Mutex::new(HashSet::new())),
        }
    }
}

impl SolveStore for StoreSolves {
    fn finished(&self, key: &SolveKey, points: usize) -> Option<(Vec<f32>, SolveReport)> {
        let hex = key.hex();
        match self.runtime.block_on(self.store.take_solve(&self.automaton_id, &hex, points)) {
            Ok(Some(s)) => match serde_json::from_str::<SolveReport>(&s.report_json) {
                Ok(report) => Some((s.values, report)),
                Err(e) => {
                    tracing::warn!(solve = %hex, error = %e, "a stored solve's report does not read; solving again");
                    None
                }
            },
            Ok(None) => None,
            Err(e) => {
                tracing::warn!(solve = %hex, error = %e, "cannot read the solve cache; solving");
                None
            }
        }
    }

    fn keep(&self, key: &SolveKey, values: &[f32], report: &SolveReport) {
        // A checkpoint still being written could land after the solve and outlive it; its write is
        // bounded by the store's retries, and a stray one is refused once the solve is kept.
        let waited = std::time::Instant::now();
        while self.writing.lock().unwrap_or_else(|e| e.into_inner()).contains(key) && waited.elapsed() < KEEP_WAIT {
            std::thread::sleep(Duration::from_millis(2));
        }
        let hex = key.hex();
        let packed = PackedBytes::values(values);
        let json = serde_json::to_string(report).expect("a solve report serialises");
        let keep = self.store.keep_solve(&self.automaton_id, &hex, values.len(), &packed, &json);
        if let Err(e) = self.runtime.block_on(keep) {
            tracing::warn!(solve = %hex, error = %e, "cannot keep a finished solve for reuse");
        }
    }

    fn checkpoint(&self, key: &SolveKey, points: usize) -> Option<Checkpoint> {
        let hex = key.hex();
        match self.runtime.block_on(self.store.checkpoint(&hex)) {
            Ok(Some(c)) => match Checkpoint::decode(&c.bytes, points) {
                Ok(cp) => {
                    tracing::info!(solve = %hex, step = cp.step, time = cp.time, "resuming a solve from its checkpoint");
                    Some(cp)
                }
                Err(e) => {
                    tracing::warn!(solve = %hex, error = %e, "a stored checkpoint does not read; solving from the start");
                    None
                }
            },
            Ok(None) => None,
            Err(e) => {
                tracing::warn!(solve = %hex, error = %e, "cannot read a checkpoint; solving from the start");
                None
            }
        }
    }

    fn save_checkpoint(&self, key: &SolveKey, state: CheckpointView<'_>) {
        if !self.writing.lock().unwrap_or_else(|e| e.into_inner()).insert(*key) {
            return;
        }
        let raw = state.encode();
        let (step, time) = (state.step as i64, state.time);
        let (store, automaton_id, writing, key) =
            (self.store.clone(), self.automaton_id.clone(), self.writing.clone(), *key);
        self.runtime.spawn(async move {
            let hex = key.hex();
            match tokio::task::spawn_blocking(move || PackedBytes::pack(&raw)).await {
                Ok(packed) => {
                    if let Err(e) = store.save_checkpoint(&automaton_id, &hex, step, time, &packed).await {
                        tracing::warn!(solve = %hex, error = %e, "cannot write a checkpoint");
                    }
                }
                Err(e) => tracing::warn!(solve = %hex, error = %e, "cannot pack a checkpoint"),
            }
            writing.lock().unwrap_or_else(|e| e.into_inner()).remove(&key);
        });
    }

    fn checkpoint_interval(&self) -> Duration {
        self.every
    }
}
