//! The state of a running solve, complete enough that a solve resumed from it takes exactly the
//! steps an uninterrupted one would have taken and returns the same bits.
//!
//! Owns: `Checkpoint` (the values, backward time, step count and the convergence monitor's state:
//! its snapshot, the next check time, the stable-second count and the last check), its byte
//! encoding (little-endian, versioned, the snapshot left out when it equals the values), and the
//! `Checkpointer` hook through which a solve asks whether one is due and hands it over. It must
//! not decide where checkpoints go or how often: the caller's `Checkpointer` does.

use thiserror::Error;

/// The first bytes of an encoded checkpoint; the digit is the format's version.
const MAGIC: &[u8; 8] = b"HYCBFCK1";

/// Where a resumed solve started from.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Resumed {
    /// Time steps already done at the checkpoint.
    pub step: usize,
    /// Backward time reached at the checkpoint, seconds.
    pub time: f64,
}

/// A solve's state after a whole time step.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    /// Time steps done.
    pub step: usize,
    /// Backward time reached, seconds (the exact `f64` the loop holds).
    pub time: f64,
    /// The solve's full time step; a checkpoint whose `dt` differs belongs to another solve.
    pub dt: f64,
    /// When the next convergence check is due, seconds of backward time.
    pub next_check: f64,
    /// Consecutive checked seconds without a sign change.
    pub stable: usize,
    /// The latest check: sign changes, points on the zero level, residual.
    pub last: Option<(usize, usize, f64)>,
    /// Cell updates done so far (points times Euler stages).
    pub cell_updates: u64,
    /// The values, `B(x, -time)`, in C order.
    pub values: Vec<f32>,
    /// The convergence monitor's snapshot (the values at the previous check).
    pub snapshot: Vec<f32>,
}

/// A checkpoint's state borrowed from the running solve.
#[derive(Clone, Copy, Debug)]
pub struct CheckpointView<'a> {
    pub step: usize,
    pub time: f64,
    pub dt: f64,
    pub next_check: f64,
    pub stable: usize,
    pub last: Option<(usize, usize, f64)>,
    pub cell_updates: u64,
    pub values: &'a [f32],
    pub snapshot: &'a [f32],
}

impl CheckpointView<'_> {
    pub fn to_owned(&self) -> Checkpoint {
        Checkpoint {
            step: self.step,
            time: self.time,
            dt: self.dt,
            next_check: self.next_check,
            stable: self.stable,
            last: self.last,
            cell_updates: self.cell_updates,
            values: self.values.to_vec(),
            snapshot: self.snapshot.to_vec(),
        }
    }
}

/// Asked by a running solve after every time step.
pub trait Checkpointer {
    /// Whether a checkpoint should be taken now.
    fn due(&mut self) -> bool;
    /// Takes the checkpoint; called only after `due` said yes.
    fn save(&mut self, state: CheckpointView<'_>);
}

/// Takes no checkpoints.
pub struct NoCheckpoints;

impl Checkpointer for NoCheckpoints {
    fn due(&mut self) -> bool {
        false
    }
    fn save(&mut self, _: CheckpointView<'_>) {}
}

/// Why bytes are not a checkpoint of a grid of the expected size.
#[derive(Debug, Error, PartialEq)]
pub enum CheckpointError {
    #[error("not a checkpoint (wrong magic or version)")]
    Magic,
    #[error("the checkpoint is truncated or has {found} bytes where {expected} were expected")]
    Length { expected: usize, found: usize },
    #[error("the checkpoint holds {found} values but the grid has {expected}")]
    Points { expected: usize, found: usize },
}

impl CheckpointView<'_> {
    /// The encoding: magic, then u64 step, f64 time, dt, next_check, u64 stable, u8 has_last,
    /// u64 sign changes, u64 zero-level points, f64 residual, u64 cell updates, u64 points, u8 snapshot_follows, the
    /// values, and the snapshot when it differs from the values; all little-endian.
    pub fn encode(&self) -> Vec<u8> {
        let same = self.values.len() == self.snapshot.len()
            && self.values.iter().zip(self.snapshot).all(|(a, b)| a.to_bits() == b.to_bits());
        let n = self.values.len();
        let mut out = Vec::with_capacity(HEADER + 4 * n * if same { 1 } else { 2 });
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(self.step as u64).to_le_bytes());
        for x in [self.time, self.dt, self.next_check] {
            out.extend_from_slice(&x.to_le_bytes());
        }
        out.extend_from_slice(&(self.stable as u64).to_le_bytes());
        out.push(u8::from(self.last.is_some()));
        let (changes, zero_level, residual) = self.last.unwrap_or((0, 0, 0.0));
        out.extend_from_slice(&(changes as u64).to_le_bytes());
        out.extend_from_slice(&(zero_level as u64).to_le_bytes());
        out.extend_from_slice(&residual.to_le_bytes());
        out.extend_from_slice(&self.cell_updates.to_le_bytes());
        out.extend_from_slice(&(n as u64).to_le_bytes());
        out.push(u8::from(!same));
        for v in self.values {
            out.extend_from_slice(&v.to_le_bytes());
        }
        if !same {
            for v in self.snapshot {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out
    }
}

/// Bytes before the values.
const HEADER: usize = 8 + 8 + 3 * 8 + 8 + 1 + 8 + 8 + 8 + 8 + 8 + 1;

impl Checkpoint {
    pub fn view(&self) -> CheckpointView<'_> {
        CheckpointView {
            step: self.step,
            time: self.time,
            dt: self.dt,
            next_check: self.next_check,
            stable: self.stable,
            last: self.last,
            cell_updates: self.cell_updates,
            values: &self.values,
            snapshot: &self.snapshot,
        }
    }

    /// Reads `CheckpointView::encode`'s bytes for a grid of `points` points.
    pub fn decode(bytes: &[u8], points: usize) -> Result<Checkpoint, CheckpointError> {
        if bytes.len() < HEADER {
            return Err(CheckpointError::Length { expected: HEADER, found: bytes.len() });
        }
        if &bytes[..8] != MAGIC {
            return Err(CheckpointError::Magic);
        }
        let mut at = 8;
        let mut word = || {
            let w: [u8; 8] = bytes[at..at + 8].try_into().expect("eight bytes");
            at += 8;
            w
        };
        let step = u64::from_le_bytes(word()) as usize;
        let time = f64::from_le_bytes(word());
        let dt = f64::from_le_bytes(word());
        let next_check = f64::from_le_bytes(word());
        let stable = u64::from_le_bytes(word()) as usize;
        let has_last = bytes[at] != 0;
        at += 1;
        let mut word = || {
            let w: [u8; 8] = bytes[at..at + 8].try_into().expect("eight bytes");
            at += 8;
            w
        };
        let changes = u64::from_le_bytes(word()) as usize;
        let zero_level = u64::from_le_bytes(word()) as usize;
        let residual = f64::from_le_bytes(word());
        let cell_updates = u64::from_le_bytes(word());
        let n = u64::from_le_bytes(word()) as usize;
        let separate = bytes[at] != 0;
        at += 1;
        if n != points {
            return Err(CheckpointError::Points { expected: points, found: n });
        }
        let expected = HEADER + 4 * n * if separate { 2 } else { 1 };
        if bytes.len() != expected {
            return Err(CheckpointError::Length { expected, found: bytes.len() });
        }
        let floats = |b: &[u8]| -> Vec<f32> {
            b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("four bytes"))).collect()
        };
        let values = floats(&bytes[at..at + 4 * n]);
        let snapshot = if separate { floats(&bytes[at + 4 * n..]) } else { values.clone() };
        Ok(Checkpoint {
            step,
            time,
            dt,
            next_check,
            stable,
            last: has_last.then_some((changes, zero_level, residual)),
            cell_updates,
            values,
            snapshot,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(separate: bool) -> Checkpoint {
        let values: Vec<f32> = (0..37).map(|i| (i as f32 * 0.37).sin() - 0.1).collect();
        let mut snapshot = values.clone();
        if separate {
            snapshot[5] = -0.0;
            snapshot[6] = f32::from_bits(values[6].to_bits() + 1);
        }
        Checkpoint {
            step: 41,
            time: 3.000000000000001,
            dt: 0.0731,
            next_check: 4.0,
            stable: 1,
            last: Some((3, 17, 1.25e-3)),
            cell_updates: 41 * 37 * 3,
            values,
            snapshot,
        }
    }

    #[test]
    fn a_checkpoint_round_trips_bit_for_bit() {
        for separate in [false, true] {
            let cp = sample(separate);
            let bytes = cp.view().encode();
            assert_eq!(bytes.len(), HEADER + 4 * 37 * if separate { 2 } else { 1 });
            let back = Checkpoint::decode(&bytes, 37).unwrap();
            assert_eq!(back.time.to_bits(), cp.time.to_bits());
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&back.values), bits(&cp.values));
            assert_eq!(bits(&back.snapshot), bits(&cp.snapshot));
            assert_eq!(back, cp);
        }
        let mut none = sample(false);
        none.last = None;
        assert_eq!(Checkpoint::decode(&none.view().encode(), 37).unwrap().last, None);
    }

    #[test]
    fn wrong_bytes_are_refused() {
        let bytes = sample(true).view().encode();
        assert_eq!(Checkpoint::decode(&bytes, 36), Err(CheckpointError::Points { expected: 36, found: 37 }));
        assert!(matches!(Checkpoint::decode(&bytes[..bytes.len() - 1], 37), Err(CheckpointError::Length { .. })));
        assert!(matches!(Checkpoint::decode(&bytes[..10], 37), Err(CheckpointError::Length { .. })));
        let mut bad = bytes.clone();
        bad[7] = b'9';
        assert_eq!(Checkpoint::decode(&bad, 37), Err(CheckpointError::Magic));
    }
}
