//! `hycbf-tools`: load and soak clients for a hycbf server, kept out of the product.
//!
//! Owns: the command line of the tools (`bench-load`, `soak`), their async runtime, and the exit
//! code: 0 success, 1 when the tool fails or a soak check does (the reason on standard error as
//! `error: MESSAGE`). The scenarios live in [`bench_load`] and [`soak`], the HTTP client in
//! [`client`], the queries in [`scenario`]. It must not be needed to run or use the service: the
//! `hycbf` binary is the product, and nothing in it calls this crate.

mod bench_load;
mod client;
mod scenario;
mod soak;

use std::io::Write as _;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Load and soak clients for a hycbf server.
#[derive(Debug, Parser)]
#[command(name = "hycbf-tools", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Load-test a running server's /filter and /filter/batch (idle, then during a synthesis job).
    BenchLoad(bench_load::LoadArgs),
    /// Soak a server (a child `hycbf serve`, or --url): /filter load with synthesis jobs beside it,
    /// per-minute latencies, resident memory, and a verdict (exit 1 when a check fails).
    Soak(soak::SoakArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(hycbf::jobs::available_cores().max(1))
        .thread_name("hycbf-tools")
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "error: cannot start the async runtime: {e}");
            return ExitCode::from(1);
        }
    };
    let result = runtime.block_on(async {
        match cli.command {
            Command::BenchLoad(args) => bench_load::run(args).await,
            Command::Soak(args) => soak::run(args).await,
        }
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            let _ = writeln!(std::io::stderr(), "error: {message}");
            ExitCode::from(1)
        }
    }
}
