//! The encoding of grids for storage: raw little-endian `f32` values, zlib-compressed, with the
//! SHA-256 of the raw bytes; and a whole synthesis (its grids and report) to and from that form.
//!
//! Owns: `EncodedGrid` (encode, and decode with verification of length and checksum) and
//! `encode_synthesis` / `decode_synthesis`. It must not touch the database: the SQL that writes and
//! reads these lives with the job state machine and the result reads.

use std::io::{Read, Write};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::error::{corrupt, StoreError};
use crate::grid::ValueGrid;
use crate::spec::Automaton;
use crate::synthesis::{GridKey, GridKind, ModeGrids, Synthesis, SynthesisReport, TransitionGrids};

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

/// Compresses `raw` (zlib, fast) and returns it with the SHA-256 (hex) of `raw`: how the solve
/// cache and checkpoints store their bytes.
pub(super) fn pack(raw: &[u8]) -> (Vec<u8>, String) {
    let checksum = hex(&Sha256::digest(raw));
    let mut enc = flate2::write::ZlibEncoder::new(Vec::with_capacity(raw.len() / 2), flate2::Compression::fast());
    enc.write_all(raw).expect("writing to memory cannot fail");
    (enc.finish().expect("writing to memory cannot fail"), checksum)
}

/// Expands `pack`'s bytes and verifies their length and checksum; `what` names the record.
pub(super) fn unpack(data: &[u8], checksum: &str, raw_bytes: usize, what: &str) -> Result<Vec<u8>, StoreError> {
    let mut raw = Vec::with_capacity(raw_bytes);
    flate2::read::ZlibDecoder::new(data)
        .take(raw_bytes as u64 + 1)
        .read_to_end(&mut raw)
        .map_err(|e| corrupt(what, format!("its data cannot be decompressed ({e})")))?;
    if raw.len() != raw_bytes {
        return Err(corrupt(what, format!("it holds {} bytes, {raw_bytes} were expected", raw.len())));
    }
    if hex(&Sha256::digest(&raw)) != checksum {
        return Err(corrupt(what, "checksum mismatch"));
    }
    Ok(raw)
}

pub(super) fn hex(bytes: &[u8]) -> String {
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
            initial: find(GridKey::mode(&m.name, GridKind::Initial))?,
            local: find(GridKey::mode(&m.name, GridKind::Local))?,
            safe: find(GridKey::mode(&m.name, GridKind::Safe))?,
        });
    }
    let mut transitions = Vec::with_capacity(aut.transitions.len());
    for t in &aut.transitions {
        let (from, to) = (&aut.modes[t.from].name, &aut.modes[t.to].name);
        transitions.push(TransitionGrids {
            refined: find(GridKey::transition(from, to, GridKind::Refined))?,
            safe_switching: find(GridKey::transition(from, to, GridKind::SafeSwitching))?,
            unsafe_switching: find(GridKey::transition(from, to, GridKind::UnsafeSwitching))?,
            back_unsafe: find(GridKey::transition(from, to, GridKind::BackUnsafe))?,
        });
    }
    let global = if aut.computes_global_cbf() { Some(find(GridKey::automaton(GridKind::Global))?) } else { None };
    Ok(Synthesis { shape, modes, transitions, global, report })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> EncodedGrid {
        let bounds = GridBounds { lo: vec![0.0, 0.0], hi: vec![1.0, 2.0], periodic: vec![false, false] };
        let values: Vec<f32> = (0..12).map(|i| i as f32 * 0.5 - 2.0).collect();
        EncodedGrid::encode(GridKey::transition("dry", "ice", GridKind::Refined), vec![3, 4], bounds, &values)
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
