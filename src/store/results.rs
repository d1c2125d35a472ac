//! Reading a synthesis's results: its grids (listed without their values, one by key, or all,
//! still compressed) and its report.
//!
//! Owns: the read statements of the `grids` and `reports` tables. It must not decode values: the
//! caller verifies and expands them with `EncodedGrid::decode`, off the async runtime.

use super::automata::AutomatonRecord;
use super::codec::{EncodedGrid, GridBounds, GridMeta};
use super::error::{corrupt, StoreError};
use super::Store;
use crate::synthesis::{GridKey, GridKind};

/// The columns of a grid row without its values (`GridRow`).
pub(super) const GRID_COLUMNS: &str =
    "automaton_id, mode, to_mode, kind, shape, bounds, checksum, raw_bytes, CAST(length(data) AS BIGINT) AS stored_bytes";

/// A grid row as either database returns it; `data` is empty when the query leaves it out.
#[derive(sqlx::FromRow)]
pub(super) struct GridRow {
    pub automaton_id: String,
    mode: String,
    to_mode: Option<String>,
    kind: String,
    shape: String,
    bounds: String,
    checksum: String,
    raw_bytes: i64,
    stored_bytes: i64,
    #[sqlx(default)]
    data: Vec<u8>,
}

impl TryFrom<GridRow> for EncodedGrid {
    type Error = StoreError;
    fn try_from(r: GridRow) -> Result<EncodedGrid, StoreError> {
        let kind: GridKind = r.kind.parse().map_err(|e| corrupt(format!("a grid of mode {}", r.mode), e))?;
        let key = GridKey { mode: r.mode, to: r.to_mode, kind };
        let what = || format!("grid {}", key.file_stem());
        let shape: Vec<usize> = serde_json::from_str(&r.shape).map_err(|e| corrupt(what(), e))?;
        let bounds: GridBounds = serde_json::from_str(&r.bounds).map_err(|e| corrupt(what(), e))?;
        Ok(EncodedGrid {
            meta: GridMeta {
                key,
                shape,
                bounds,
                checksum: r.checksum,
                raw_bytes: usize::try_from(r.raw_bytes).unwrap_or(usize::MAX),
                stored_bytes: usize::try_from(r.stored_bytes).unwrap_or(0),
            },
            data: r.data,
        })
    }
}

impl Store {
    /// The grids of an automaton without their values, in synthesis order.
    pub async fn grid_list(&self, automaton_id: &str) -> Result<Vec<GridMeta>, StoreError> {
        let sql = format!("SELECT {GRID_COLUMNS} FROM grids WHERE automaton_id = $1 ORDER BY {}", self.dialect().seq);
        let rows: Vec<GridRow> = on_pool!(self, pool => sqlx::query_as(&sql).bind(automaton_id).fetch_all(pool).await?);
        rows.into_iter().map(|r| EncodedGrid::try_from(r).map(|g| g.meta)).collect()
    }

    /// One stored grid, still compressed (`EncodedGrid::decode` verifies and expands it).
    pub async fn grid(&self, automaton_id: &str, key: &GridKey) -> Result<Option<EncodedGrid>, StoreError> {
        let sql = format!(
            "SELECT {GRID_COLUMNS}, data FROM grids \
             WHERE automaton_id = $1 AND mode = $2 AND COALESCE(to_mode, '') = $3 AND kind = $4"
        );
        let row: Option<GridRow> = on_pool!(self, pool => sqlx::query_as(&sql)
            .bind(automaton_id)
            .bind(&key.mode)
            .bind(key.to.as_deref().unwrap_or(""))
            .bind(key.kind.as_str())
            .fetch_optional(pool)
            .await?);
        row.map(EncodedGrid::try_from).transpose()
    }

    /// Every stored grid of an automaton, still compressed.
    pub async fn grids(&self, automaton_id: &str) -> Result<Vec<EncodedGrid>, StoreError> {
        let sql =
            format!("SELECT {GRID_COLUMNS}, data FROM grids WHERE automaton_id = $1 ORDER BY {}", self.dialect().seq);
        let rows: Vec<GridRow> = on_pool!(self, pool => sqlx::query_as(&sql).bind(automaton_id).fetch_all(pool).await?);
        rows.into_iter().map(EncodedGrid::try_from).collect()
    }

    /// The synthesis report (JSON text), once the job has succeeded.
    pub async fn report(&self, automaton_id: &str) -> Result<Option<String>, StoreError> {
        let sql = "SELECT report FROM reports WHERE automaton_id = $1";
        Ok(on_pool!(self, pool => sqlx::query_scalar(sql).bind(automaton_id).fetch_optional(pool).await?))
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
