//! # hycbf: switch-aware control barrier functions for hybrid systems
//!
//! A hybrid automaton has modes `q` with control-affine dynamics `x' = f_q(x) + g_q(x) u`,
//! admissible controls `u_min <= u <= u_max`, and a local CBF `h_q` whose superlevel set
//! `C_q = {h_q >= 0}` can be kept invariant in mode `q` alone. Guards switch the mode; the state is
//! continuous across a switch. A state may lie in `C_q` when it reaches the guard and still lie
//! outside `C_q'`: the unsafe switching set `U = (Guard ∩ C_q) \ C_q'`.
//!
//! hycbf refines each `h_q` by Hamilton-Jacobi reachability into `h_{q,q'}`, the control barrier
//! value function of
//!
//! ```text
//!     l(x) = min( h_q(x), max( -g_G(x), h_q'(x) ) ),
//!     dB/dt = -max_u grad B · (f_q + g_q u),   B <- min(B, l),   B(x, 0) = min(h_q, l),
//! ```
//!
//! integrated backwards to the horizon, whose zero-superlevel set is the largest controlled-invariant
//! subset of `C_q` that avoids `U` (Algorithm 1 of Yang et al., arXiv 2311.17201). A CBF-QP
//!
//! ```text
//!     min |u - u_nom|^2  s.t.  grad h (f_q + g_q u) + alpha h >= 0,  u_min <= u <= u_max
//! ```
//!
//! over the refined CBFs then keeps the closed loop safe across switches (Theorem 2).
//!
//! The core is pure: `spec` (validated automaton) -> `sets`, `grid` -> `levelset` (the solver) ->
//! `synthesis` (Algorithm 1, Theorem 2 checks) -> `filter`, `simulate`. The `store`, `jobs`,
//! `service` and `cli` layers wrap it.

pub mod app;
pub mod barrier;
pub mod cli;
pub mod comparison;
pub mod demo;
pub mod error_code;
pub mod examples;
pub mod expr;
pub mod figures;
pub mod filter;
pub mod grid;
pub mod human;
pub mod jobs;
pub mod json_errors;
pub mod levelset;
pub mod montecarlo;
pub mod plot;
pub mod service;
pub mod sets;
pub mod simulate;
pub mod spec;
pub mod store;
pub mod suggest;
pub mod synthesis;
pub mod wire;

pub use filter::{CbfChoice, SafetyFilter};
pub use grid::{Axis, Grid, ValueGrid};
pub use spec::{Automaton, SpecError, SpecErrorKind};
pub use synthesis::{synthesize, Synthesis, SynthesisReport};
