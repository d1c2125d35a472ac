//! The `hycbf` binary: parses the command line and hands it to `hycbf::cli`.

fn main() -> std::process::ExitCode {
    hycbf::cli::run(<hycbf::cli::Cli as clap::Parser>::parse())
}
