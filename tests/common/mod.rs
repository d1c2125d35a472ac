//! What the integration tests share that needs this package's build.
//!
//! Owns: the path of the built `hycbf` binary (`BIN`, which the test kit's server harness is given)
//! and that binary as a one-shot command for the command-line tests. It must not grow a harness of
//! its own: the servers, the fixtures and the request helpers are in `hycbf-testkit`.

#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

pub const BIN: &str = env!("CARGO_BIN_EXE_hycbf");

/// Runs `hycbf ARGS` with `HYCBF_DB=db` (and no `HYCBF_LOG`) to completion.
pub fn hycbf(db: &Path, args: &[&str]) -> Output {
    Command::new(BIN).args(args).env("HYCBF_DB", db).env_remove("HYCBF_LOG").output().expect("the binary runs")
}

/// Output bytes as text (invalid UTF-8 replaced).
pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}
