//! Reading a synthesis's results: its grids (listed without their values, one by key, or all,
//! still compressed) and its report.
//!
//! Owns: the read statements of the `grids` and `reports` tables. It must not decode values: the
//! caller verifies and expands them with `EncodedGrid::decode`, off the async runtime.

use sqlx::Row;

use super::automata::AutomatonRecord;
use super::codec::{EncodedGrid, GridBounds, GridMeta};
use super::error::{corrupt, StoreError};
use super::Store;
use crate::synthesis::{GridKey, GridKind};

pub(super) fn grid_from_row(row: &sqlx::sqlite::SqliteRow, with_data: bool) -> Result<EncodedGrid, StoreError> {
    let mode: String = row.try_get("mode")?;
    let to: Option<String> = row.try_get("to_mode")?;
    let kind: String = row.try_get("kind")?;
    let kind: GridKind = kind.parse().map_err(|e| corrupt(format!("a grid of mode {mode}"), e))?;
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

impl Store {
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
        .bind(key.kind.as_str())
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
