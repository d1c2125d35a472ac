//! The solve cache and the checkpoints of running solves (docs/contract.md, "Reuse and
//! resumption").
//!
//! Owns: the statements of the `solves`, `solve_uses` and `checkpoints` tables: taking a finished
//! solve (and recording that the automaton uses it) in one transaction, keeping a finished solve
//! (with the use, dropping its checkpoint) in one transaction, writing and reading a checkpoint,
//! and the statement with which an automaton's deletion frees the solves nobody uses any more.
//! The values are stored as `codec::pack` makes them (zlib, SHA-256 verified on every read). It
//! must not decide what a solve's key is: the synthesis hashes it.

use super::codec::{pack, unpack};
use super::error::StoreError;
use super::Store;

/// Run by an automaton's deletion, in its transaction, after its `solve_uses` rows are gone: frees
/// every solve no automaton uses.
pub(super) const FREE_UNUSED_SOLVES: &str =
    "DELETE FROM solves WHERE NOT EXISTS (SELECT 1 FROM solve_uses u WHERE u.key = solves.key)";

/// A finished solve as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredSolve {
    pub values: Vec<f32>,
    /// `levelset::SolveReport` as JSON.
    pub report_json: String,
}

/// A checkpoint as stored: `levelset::Checkpoint`'s bytes, verified.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredCheckpoint {
    pub step: i64,
    pub time: f64,
    pub bytes: Vec<u8>,
}

/// A solve or checkpoint packed for writing (compression is CPU work: do it off the runtime).
#[derive(Debug, Clone)]
pub struct PackedBytes {
    data: Vec<u8>,
    checksum: String,
    raw_bytes: usize,
}

impl PackedBytes {
    /// Packs raw bytes.
    pub fn pack(raw: &[u8]) -> PackedBytes {
        let (data, checksum) = pack(raw);
        PackedBytes { data, checksum, raw_bytes: raw.len() }
    }

    /// Packs `f32` values (little-endian).
    pub fn values(values: &[f32]) -> PackedBytes {
        let mut raw = Vec::with_capacity(values.len() * 4);
        for v in values {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        PackedBytes::pack(&raw)
    }
}

impl Store {
    /// The finished solve under `key`, if there is one with `points` values, recorded as used by
    /// `automaton_id` in the same transaction (so that a concurrent deletion of another
    /// automaton that used it does not free it).
    pub async fn take_solve(
        &self,
        automaton_id: &str,
        key: &str,
        points: usize,
    ) -> Result<Option<StoredSolve>, StoreError> {
        let found: Option<(i64, String, String, Vec<u8>)> = self
            .write(
                || format!("the use of solve {key}"),
                || async move {
                    write_tx!(self, tx => {
                        sqlx::query(
                            "INSERT INTO solve_uses (automaton_id, key) SELECT $1, key FROM solves WHERE key = $2 \
                             ON CONFLICT DO NOTHING",
                        )
                        .bind(automaton_id)
                        .bind(key)
                        .execute(&mut *tx)
                        .await?;
                        let row: Option<(i64, String, String, Vec<u8>)> =
                            sqlx::query_as("SELECT points, checksum, report, data FROM solves WHERE key = $1")
                                .bind(key)
                                .fetch_optional(&mut *tx)
                                .await?;
                        tx.commit().await?;
                        Ok(row)
                    })
                },
            )
            .await?;
        let Some((stored_points, checksum, report_json, data)) = found else { return Ok(None) };
        if stored_points != points as i64 {
            return Ok(None);
        }
        let raw = unpack(&data, &checksum, points * 4, &format!("solve {key}"))?;
        let values = raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        Ok(Some(StoredSolve { values, report_json }))
    }

    /// Keeps a finished solve under `key` as used by `automaton_id`, and drops its checkpoint, in
    /// one transaction. A solve stored already under the key is left as it is.
    pub async fn keep_solve(
        &self,
        automaton_id: &str,
        key: &str,
        points: usize,
        packed: &PackedBytes,
        report_json: &str,
    ) -> Result<(), StoreError> {
        let d = self.dialect();
        let cap = self.options.max_db_bytes;
        let adding = (packed.data.len() + report_json.len() + 512) as u64;
        let insert = &format!(
            "INSERT INTO solves (key, points, checksum, report, data, created_at) VALUES ($1, $2, $3, $4, $5, {}) \
             ON CONFLICT (key) DO NOTHING",
            d.now
        );
        self.write(
            || format!("solve {key}"),
            || async move {
                write_tx!(self, tx => {
                    if let (Some(lock), Some(size_query), Some(cap)) = (d.admission_lock, d.size_query, cap) {
                        sqlx::query(lock).execute(&mut *tx).await?;
                        refuse_over_cap!(tx, size_query, cap, adding);
                    }
                    sqlx::query(insert)
                        .bind(key)
                        .bind(points as i64)
                        .bind(&packed.checksum)
                        .bind(report_json)
                        .bind(&packed.data)
                        .execute(&mut *tx)
                        .await?;
                    sqlx::query("INSERT INTO solve_uses (automaton_id, key) VALUES ($1, $2) ON CONFLICT DO NOTHING")
                        .bind(automaton_id)
                        .bind(key)
                        .execute(&mut *tx)
                        .await?;
                    sqlx::query("DELETE FROM checkpoints WHERE key = $1").bind(key).execute(&mut *tx).await?;
                    tx.commit().await?;
                    Ok(())
                })
            },
        )
        .await
    }

    /// Writes the checkpoint of the running solve `key` of `automaton_id`, replacing an earlier
    /// one; an older step than the one stored, or a solve that has finished meanwhile, writes
    /// nothing.
    pub async fn save_checkpoint(
        &self,
        automaton_id: &str,
        key: &str,
        step: i64,
        time: f64,
        packed: &PackedBytes,
    ) -> Result<(), StoreError> {
        let d = self.dialect();
        let cap = self.options.max_db_bytes;
        let adding = (packed.data.len() + 512) as u64;
        let upsert = &format!(
            "INSERT INTO checkpoints (key, automaton_id, step, time, checksum, raw_bytes, data, written_at) \
             SELECT $1, $2, $3, $4, $5, $6, $7, {} WHERE NOT EXISTS (SELECT 1 FROM solves WHERE key = $1) \
             ON CONFLICT (key) DO UPDATE SET automaton_id = excluded.automaton_id, step = excluded.step, \
             time = excluded.time, checksum = excluded.checksum, raw_bytes = excluded.raw_bytes, \
             data = excluded.data, written_at = excluded.written_at WHERE checkpoints.step < excluded.step",
            d.now
        );
        self.write(
            || format!("a checkpoint of solve {key}"),
            || async move {
                write_tx!(self, tx => {
                    if let (Some(lock), Some(size_query), Some(cap)) = (d.admission_lock, d.size_query, cap) {
                        sqlx::query(lock).execute(&mut *tx).await?;
                        refuse_over_cap!(tx, size_query, cap, adding);
                    }
                    sqlx::query(upsert)
                        .bind(key)
                        .bind(automaton_id)
                        .bind(step)
                        .bind(time)
                        .bind(&packed.checksum)
                        .bind(packed.raw_bytes as i64)
                        .bind(&packed.data)
                        .execute(&mut *tx)
                        .await?;
                    tx.commit().await?;
                    Ok(())
                })
            },
        )
        .await
    }

    /// The latest checkpoint of solve `key`, verified.
    pub async fn checkpoint(&self, key: &str) -> Result<Option<StoredCheckpoint>, StoreError> {
        let sql = "SELECT step, time, checksum, raw_bytes, data FROM checkpoints WHERE key = $1";
        let row: Option<(i64, f64, String, i64, Vec<u8>)> =
            on_pool!(self, pool => sqlx::query_as(sql).bind(key).fetch_optional(pool).await?);
        let Some((step, time, checksum, raw_bytes, data)) = row else { return Ok(None) };
        let bytes = unpack(&data, &checksum, raw_bytes.max(0) as usize, &format!("the checkpoint of solve {key}"))?;
        Ok(Some(StoredCheckpoint { step, time, bytes }))
    }

    /// The keys of the solves `automaton_id` uses, sorted.
    pub async fn solve_keys(&self, automaton_id: &str) -> Result<Vec<String>, StoreError> {
        let sql = "SELECT key FROM solve_uses WHERE automaton_id = $1 ORDER BY key";
        Ok(on_pool!(self, pool => sqlx::query_scalar(sql).bind(automaton_id).fetch_all(pool).await?))
    }

    /// Finished solves stored, and checkpoints stored.
    pub async fn solve_counts(&self) -> Result<(i64, i64), StoreError> {
        on_pool!(self, pool => {
            let solves: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM solves").fetch_one(pool).await?;
            let checkpoints: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM checkpoints").fetch_one(pool).await?;
            Ok((solves, checkpoints))
        })
    }
}
