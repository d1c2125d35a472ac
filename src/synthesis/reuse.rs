//! Reuse and resumption of solves: what a solve depends on, hashed into its `SolveKey`, and the
//! runners through which `run_solve` computes it (`Direct`) or takes it from a store of finished
//! solves and checkpoints (`Reusing`).
//!
//! A solve is a pure function of the dynamics as compiled (the canonical form of every `f_i` and
//! `g_ij`, parameters folded in), the control box after the reserve, the grid, the solver
//! settings and the bytes of its starting values and target. The key hashes exactly these, so two
//! automata whose solves meet the same inputs (however they were written or named) share them,
//! and a change anywhere upstream (a moved guard changes a transition's target) changes the key of
//! exactly the solves that see it.
//!
//! Owns: `SolveKey`, `SolveRunner`, the `SolveStore` interface and the logic of `Reusing` (look
//! up, resume from the last checkpoint, checkpoint every interval, keep the result). It must not
//! touch storage itself: a `SolveStore` is handed in by the caller (the jobs layer backs it with
//! the store).

use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};

use crate::grid::Grid;
use crate::levelset::{
    self, Checkpoint, CheckpointView, Checkpointer, ControlAffine, Progress, SolveError, SolveReport, SolverConfig,
};
use crate::spec::Mode;

/// Bumped whenever the solver's numerics change what a solve returns for the same inputs, so
/// that solves stored by an older solver are not reused.
const SOLVER_REVISION: &str = "hycbf-solve-1";

/// The SHA-256 of everything a solve depends on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SolveKey(pub [u8; 32]);

impl SolveKey {
    /// Lower-case hex, as the store keeps it.
    pub fn hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// One solve as `run_solve` describes it.
pub struct SolveInputs<'a> {
    pub grid: &'a Grid,
    /// The mode whose compiled dynamics the solve uses.
    pub mode: &'a Mode,
    /// The dynamics handed to the solver: the mode's with the control box after the reserve.
    pub dynamics: &'a dyn ControlAffine,
    pub cfg: &'a SolverConfig,
    pub initial: &'a [f32],
    pub target: &'a [f32],
}

impl SolveInputs<'_> {
    /// The key: the solver's revision, the grid, the compiled dynamics and box, the settings and
    /// the bytes of the starting values and the target, each part length-prefixed.
    pub fn key(&self) -> SolveKey {
        let mut h = Sha256::new();
        let part = |h: &mut Sha256, bytes: &[u8]| {
            h.update((bytes.len() as u64).to_le_bytes());
            h.update(bytes);
        };
        part(&mut h, SOLVER_REVISION.as_bytes());
        for a in self.grid.axes() {
            part(&mut h, &a.lo.to_le_bytes());
            part(&mut h, &a.hi.to_le_bytes());
            part(&mut h, &(a.points as u64).to_le_bytes());
            part(&mut h, &[u8::from(a.periodic)]);
        }
        let m = &self.mode;
        part(&mut h, &(m.f.len() as u64).to_le_bytes());
        part(&mut h, &(self.dynamics.n_controls() as u64).to_le_bytes());
        for (fi, row) in m.f.iter().zip(&m.g) {
            part(&mut h, fi.canonical().as_bytes());
            for gij in row {
                part(&mut h, gij.canonical().as_bytes());
            }
        }
        for (&lo, &hi) in self.dynamics.u_min().iter().zip(self.dynamics.u_max()) {
            part(&mut h, &lo.to_le_bytes());
            part(&mut h, &hi.to_le_bytes());
        }
        let c = self.cfg;
        part(&mut h, format!("{:?}", c.accuracy).as_bytes());
        for x in [c.cfl, c.horizon, c.tolerance] {
            part(&mut h, &x.to_le_bytes());
        }
        part(&mut h, &[u8::from(c.stop_on_convergence)]);
        for values in [self.initial, self.target] {
            h.update((values.len() as u64).to_le_bytes());
            let mut buf = Vec::with_capacity(4 * 4096);
            for chunk in values.chunks(4096) {
                buf.clear();
                for v in chunk {
                    buf.extend_from_slice(&v.to_le_bytes());
                }
                h.update(&buf);
            }
        }
        SolveKey(h.finalize().into())
    }
}

/// How `run_solve` gets a solve done. Called from several threads at once.
pub trait SolveRunner: Sync {
    /// The values and report of `solve`; `on_progress` as `levelset::solve` takes it (false
    /// cancels).
    fn run(
        &self,
        solve: &SolveInputs,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> Result<(Vec<f32>, SolveReport), SolveError>;
}

/// Computes every solve, keeps nothing.
pub struct Direct;

impl SolveRunner for Direct {
    fn run(
        &self,
        s: &SolveInputs,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> Result<(Vec<f32>, SolveReport), SolveError> {
        levelset::solve(s.grid, s.dynamics, s.initial, s.target, s.cfg, on_progress)
    }
}

/// Where finished solves and the checkpoints of running ones are kept. Failures are the store's
/// to log: a lookup that fails is a miss, a write that fails is skipped, and the solve goes on.
pub trait SolveStore: Sync {
    /// A finished solve of `points` values under `key`, now also in use by the caller.
    fn finished(&self, key: &SolveKey, points: usize) -> Option<(Vec<f32>, SolveReport)>;
    /// Keeps a finished solve (and drops its checkpoint).
    fn keep(&self, key: &SolveKey, values: &[f32], report: &SolveReport);
    /// The latest checkpoint under `key` of a grid of `points` points.
    fn checkpoint(&self, key: &SolveKey, points: usize) -> Option<Checkpoint>;
    /// Writes a checkpoint; must return quickly (the solve waits for it).
    fn save_checkpoint(&self, key: &SolveKey, state: CheckpointView<'_>);
    /// The longest a running solve goes without a checkpoint.
    fn checkpoint_interval(&self) -> Duration;
}

/// A runner that takes a solve from `store` when it is there, resumes it from its last
/// checkpoint when one is, checkpoints it at the store's interval while it runs, and keeps it.
pub struct Reusing<S>(pub S);

impl<S: SolveStore> SolveRunner for Reusing<S> {
    fn run(
        &self,
        s: &SolveInputs,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> Result<(Vec<f32>, SolveReport), SolveError> {
        let started = Instant::now();
        let store = &self.0;
        let key = s.key();
        let points = s.grid.len();
        if let Some((values, mut report)) = store.finished(&key, points) {
            report.reused = true;
            report.resumed = None;
            report.seconds = started.elapsed().as_secs_f64();
            let done =
                Progress { fraction: 1.0, step: report.steps, time: report.time_reached, residual: report.residual };
            if !on_progress(&done) {
                return Err(SolveError::Cancelled);
            }
            return Ok((values, report));
        }
        let resume = store.checkpoint(&key, points);
        let mut every = Interval { store, key: &key, every: store.checkpoint_interval(), last: Instant::now() };
        let (values, report) = levelset::solve_resumable(
            s.grid,
            s.dynamics,
            s.initial,
            s.target,
            s.cfg,
            resume.as_ref(),
            &mut every,
            on_progress,
        )?;
        store.keep(&key, &values, &report);
        Ok((values, report))
    }
}

/// Takes a checkpoint whenever `every` has passed since the last one (or the start).
struct Interval<'a, S> {
    store: &'a S,
    key: &'a SolveKey,
    every: Duration,
    last: Instant,
}

impl<S: SolveStore> Checkpointer for Interval<'_, S> {
    fn due(&mut self) -> bool {
        self.last.elapsed() >= self.every
    }
    fn save(&mut self, state: CheckpointView<'_>) {
        self.store.save_checkpoint(self.key, state);
        self.last = Instant::now();
    }
}
