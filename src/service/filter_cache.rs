//! The in-memory safety filters behind `/filter`, `/filter/batch` and `/simulate`.
//!
//! Owns: one `Arc<SafetyFilter>` per automaton, loaded lazily on first use (`app::load_filter`:
//! grids decoded and verified, gradients built, off the async runtime), kept under a memory budget with
//! least-recently-used eviction (sizes from `SafetyFilter::bytes`). A hit is a read lock, a hash
//! lookup and an atomic store: the hot path never awaits and never touches the database. A filter
//! larger than the whole budget is still served, and kept until another entry needs the room. A
//! filter whose automaton was removed (deleted here or, through the change log, in another
//! process) while it was being loaded is served to the requests that waited for it but not kept.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use crate::app::load_filter;
use crate::filter::SafetyFilter;
use crate::store::Store;

use super::errors::ApiError;

struct Entry {
    filter: Arc<SafetyFilter>,
    bytes: usize,
    last_used: AtomicU64,
}

/// Counters of the cache, for `/metrics`.
#[derive(Debug, Default)]
pub struct CacheCounters {
    pub hits: AtomicU64,
    pub misses: AtomicU64,
    pub loads: AtomicU64,
    pub evictions: AtomicU64,
}

pub struct FilterCache {
    budget: usize,
    entries: RwLock<HashMap<String, Entry>>,
    clock: AtomicU64,
    loading: Mutex<HashMap<String, Arc<tokio::sync::Mutex<()>>>>,
    /// Removals so far, and the count at which each automaton was last removed (or, for all of
    /// them, the count when that record was last cleared).
    removals: AtomicU64,
    removed: Mutex<Removed>,
    pub counters: CacheCounters,
}

#[derive(Default)]
struct Removed {
    by_id: HashMap<String, u64>,
    cleared_at: u64,
}

/// How many removals are remembered before the record is cleared.
const REMEMBERED_REMOVALS: usize = 4096;

impl FilterCache {
    pub fn new(budget_bytes: usize) -> FilterCache {
        FilterCache {
            budget: budget_bytes,
            entries: RwLock::new(HashMap::new()),
            clock: AtomicU64::new(0),
            loading: Mutex::new(HashMap::new()),
            removals: AtomicU64::new(0),
            removed: Mutex::new(Removed::default()),
            counters: CacheCounters::default(),
        }
    }

    pub fn budget(&self) -> usize {
        self.budget
    }

    /// Entries held and the bytes they use.
    pub fn usage(&self) -> (usize, usize) {
        let entries = self.entries.read().unwrap_or_else(|e| e.into_inner());
        (entries.len(), entries.values().map(|e| e.bytes).sum())
    }

    /// The cached filter, without touching the store.
    pub fn lookup(&self, id: &str) -> Option<Arc<SafetyFilter>> {
        let entries = self.entries.read().unwrap_or_else(|e| e.into_inner());
        entries.get(id).map(|e| {
            e.last_used.store(self.clock.fetch_add(1, Ordering::Relaxed), Ordering::Relaxed);
            e.filter.clone()
        })
    }

    /// Forgets an automaton's filter (after a delete), and keeps a load of it in progress from
    /// being kept.
    pub fn remove(&self, id: &str) {
        let n = self.removals.fetch_add(1, Ordering::SeqCst) + 1;
        {
            let mut removed = self.removed.lock().unwrap_or_else(|e| e.into_inner());
            if removed.by_id.len() >= REMEMBERED_REMOVALS {
                removed.by_id.clear();
                removed.cleared_at = n;
            }
            removed.by_id.insert(id.to_string(), n);
        }
        self.entries.write().unwrap_or_else(|e| e.into_inner()).remove(id);
    }

    /// Whether `id` may have been removed since the removal count was `since`.
    fn removed_since(&self, id: &str, since: u64) -> bool {
        let removed = self.removed.lock().unwrap_or_else(|e| e.into_inner());
        removed.cleared_at > since || removed.by_id.get(id).is_some_and(|&n| n > since)
    }

    /// The filter of automaton `id`: from memory, or loaded from the store. 404 for an unknown
    /// id, 409 `not_ready` before its synthesis succeeded.
    pub async fn get(&self, store: &Store, id: &str) -> Result<Arc<SafetyFilter>, ApiError> {
        if let Some(f) = self.lookup(id) {
            self.counters.hits.fetch_add(1, Ordering::Relaxed);
            return Ok(f);
        }
        self.counters.misses.fetch_add(1, Ordering::Relaxed);
        let gate = {
            let mut loading = self.loading.lock().unwrap_or_else(|e| e.into_inner());
            loading.entry(id.to_string()).or_default().clone()
        };
        let _held = gate.lock().await;
        if let Some(f) = self.lookup(id) {
            return Ok(f);
        }
        let since = self.removals.load(Ordering::SeqCst);
        let result = load_filter(store, id).await.map_err(ApiError::from);
        self.loading.lock().unwrap_or_else(|e| e.into_inner()).remove(id);
        let filter = Arc::new(result?);
        self.counters.loads.fetch_add(1, Ordering::Relaxed);
        if !self.removed_since(id, since) {
            self.insert(id, filter.clone());
        }
        Ok(filter)
    }

    fn insert(&self, id: &str, filter: Arc<SafetyFilter>) {
        let bytes = filter.bytes();
        let mut entries = self.entries.write().unwrap_or_else(|e| e.into_inner());
        let mut used: usize = entries.values().map(|e| e.bytes).sum();
        while used + bytes > self.budget && !entries.is_empty() {
            let oldest =
                entries.iter().min_by_key(|(_, e)| e.last_used.load(Ordering::Relaxed)).map(|(k, _)| k.clone());
            let Some(k) = oldest else { break };
            if let Some(e) = entries.remove(&k) {
                used -= e.bytes;
                self.counters.evictions.fetch_add(1, Ordering::Relaxed);
                tracing::debug!(automaton_id = %k, bytes = e.bytes, "filter evicted from the cache");
            }
        }
        let stamp = self.clock.fetch_add(1, Ordering::Relaxed);
        entries.insert(id.to_string(), Entry { filter, bytes, last_used: AtomicU64::new(stamp) });
    }
}
