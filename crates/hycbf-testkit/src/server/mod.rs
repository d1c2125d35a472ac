//! Servers for tests and tools: `hycbf serve` as a child process, and the service in-process.
//!
//! Owns: [`child`], the one harness that starts the `hycbf` binary (whose path the caller gives:
//! tests pass `env!("CARGO_BIN_EXE_hycbf")`) as `hycbf serve` on a temporary store and stops it;
//! [`process`], that harness with the integration tests' settings and HTTP helpers; and
//! [`inprocess`], `service::run` inside the test's own runtime with an injectable synthesizer. It
//! must not assert on what a server answers: the tests do.

pub mod child;
pub mod inprocess;
pub mod process;

pub use child::{ChildServer, Serve, ServerError, Stderr};
pub use inprocess::{Server, TestSynth};
pub use process::{err_code, serve_refused, ServerProcess};
