//! # hycbf-testkit: what the tests, the tools and the fuzz targets of hycbf share
//!
//! Owns: the one harness that starts `hycbf serve` as a child process on a temporary store, and the
//! in-process server ([`server`], behind the default `server` feature); the store a test runs on,
//! SQLite or PostgreSQL, with raw SQL against either ([`db`]) and the throw-away PostgreSQL
//! cluster behind it ([`pg`]), both behind the same feature; the example specs cut down for tests
//! ([`fixtures`]); the one percentile function ([`stats`]); the fuzz properties that `fuzz/` and
//! the corpus replay run ([`fuzz`]); and the OpenAPI document as the tests hold the server's
//! answers to it ([`openapi`]). It must not be a dependency of the product: the
//! `hycbf` library and binary never link it, and nothing here changes what they do.

#[cfg(feature = "server")]
pub mod db;
pub mod fixtures;
pub mod fuzz;
pub mod openapi;
#[cfg(feature = "server")]
pub mod pg;
#[cfg(feature = "server")]
pub mod server;
pub mod stats;
