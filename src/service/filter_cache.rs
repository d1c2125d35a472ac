//! The in-memory safety filters behind `/filter`, `/filter/batch` and `/simulate`.
//!
//! Owns: one `Arc<SafetyFilter>` per automaton, loaded lazily on first use (`app::load_filter`:
//! grids decoded and verified, gradients built, off the async runtime), kept under a memory budget with
//! least-recently-used eviction (sizes from `SafetyFilter::bytes`). A hit is a read lock, a hash
//! lookup and an atomic store: the hot path never awaits and never touches the database. A filter
//! larger than the whole budget is still served, and kept until another entry needs the room.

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
    pub counters: CacheCounters,
}

impl FilterCache {
    pub fn new(budget_bytes: usize) -> FilterCache {
        FilterCache {
            budget: budget_bytes,
            entries: RwLock::new(HashMap::new()),
            clock: AtomicU64::new(0),
            loading: Mutex::new(HashMap::new()),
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

    /// Forgets an automaton's filter (after a delete).
    pub fn remove(&self, id: &str) {
        self.entries.write().unwrap_or_else(|e| e.into_inner()).remove(id);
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
        let result = load_filter(store, id).await.map_err(ApiError::from);
        self.loading.lock().unwrap_or_else(|e| e.into_inner()).remove(id);
        let filter = Arc::new(result?);
        self.counters.loads.fetch_add(1, Ordering::Relaxed);
        self.insert(id, filter.clone());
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
