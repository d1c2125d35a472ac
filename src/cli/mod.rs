//! The command line (docs/contract.md, "The command line"): the same store and the same JSON as the HTTP API.
//!
//! Owns: argument parsing (clap, every option with an environment variable), logging set-up,
//! exit codes (0 success, 2 invalid input: a spec or request error, printed as
//! `error: MESSAGE` and `  at PATH`; 1 anything else), and each command's plumbing. Commands reuse
//! the store, the job runner and the wire layer, so `hycbf synth` stores exactly what a POST and
//! its job would, and `hycbf filter` prints exactly what the endpoint answers.
//!
//! It must not reach into the HTTP layer or answer differently from it: both shells go through
//! `app` and `wire`.
//!
//! The files: `args` (the clap definitions), `serve`, `validate`, `synth` (synth and demo),
//! `progress` (a job's progress on standard error) and `stored` (export, filter, simulate, plot).

mod args;
mod progress;
mod serve;
mod stored;
mod synth;
mod validate;

use std::io::Write as _;
use std::path::Path;
use std::process::ExitCode;

pub use args::{Cli, Command, MonteCarloArgs, PlotArgs, ServeArgs, SimulateFigureArgs};
pub use validate::summary;

use crate::app::{require_succeeded, AppError};
use crate::jobs;
use crate::spec::SpecError;
use crate::store::StoreLocation;
use crate::store::{Store, StoreError};
use crate::wire::WireError;

/// A command's failure and its exit code.
#[derive(Debug)]
pub enum CliError {
    /// Invalid input (exit 2): a message and where.
    Input { message: String, path: Option<String> },
    /// Anything else (exit 1).
    Failed(String),
}

impl From<SpecError> for CliError {
    fn from(e: SpecError) -> Self {
        CliError::Input { message: e.message, path: Some(e.path) }
    }
}

impl From<WireError> for CliError {
    fn from(e: WireError) -> Self {
        CliError::Input { message: e.message, path: e.path }
    }
}

impl From<StoreError> for CliError {
    fn from(e: StoreError) -> Self {
        CliError::Failed(e.to_string())
    }
}

impl From<AppError> for CliError {
    fn from(e: AppError) -> Self {
        CliError::Failed(match e {
            AppError::UnknownAutomaton { id, hint } => format!("there is no automaton {id}{hint}"),
            AppError::NotReady { id, status: Some(status), error: Some(e) } => {
                format!("automaton {id} is not ready (its job {status}: {e})")
            }
            AppError::NotReady { id, status: Some(status), error: None } => {
                format!("automaton {id} is not ready (its job is {status})")
            }
            AppError::NotReady { id, status: None, .. } => format!("automaton {id} has no synthesis job"),
            AppError::NoSynthesis { id } => format!("automaton {id} has no synthesis"),
            AppError::Store(e) => e.to_string(),
            AppError::Internal(m) => m,
        })
    }
}

impl CliError {
    fn exit_code(&self) -> ExitCode {
        match self {
            CliError::Input { .. } => ExitCode::from(2),
            CliError::Failed(_) => ExitCode::from(1),
        }
    }

    fn print(&self) {
        let mut err = std::io::stderr().lock();
        match self {
            CliError::Input { message, path } => {
                let _ = writeln!(err, "error: {message}");
                if let Some(p) = path {
                    let _ = writeln!(err, "  at {p}");
                }
            }
            CliError::Failed(message) => {
                let _ = writeln!(err, "error: {message}");
            }
        }
    }
}

fn init_logging(filter: &str) {
    let filter =
        tracing_subscriber::EnvFilter::try_new(filter).unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .try_init();
}

/// Runs a parsed command line; the exit code follows the module comment.
pub fn run(cli: Cli) -> ExitCode {
    let default_log = match cli.command {
        Command::Serve(_) => "info,sqlx=warn,tower_http=warn",
        _ => "warn",
    };
    init_logging(cli.log.as_deref().unwrap_or(default_log));
    let threads = match &cli.command {
        Command::Serve(a) => a.http_threads.unwrap_or_else(jobs::available_cores),
        _ => jobs::available_cores(),
    };
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(threads.max(1))
        .thread_name("hycbf-http")
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "error: cannot start the async runtime: {e}");
            return ExitCode::from(1);
        }
    };
    let result = runtime.block_on(dispatch(cli));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            e.print();
            e.exit_code()
        }
    }
}

async fn dispatch(cli: Cli) -> Result<(), CliError> {
    let db = cli.db;
    match cli.command {
        Command::Serve(args) => serve::serve(&db, args).await,
        Command::Validate { spec } => validate::validate(&spec),
        Command::Synth { spec } => synth::synth(&db, &spec).await,
        Command::Export { id, dir } => stored::export(&db, &id, &dir).await,
        Command::Filter { id, request } => stored::filter(&db, &id, &request).await,
        Command::Simulate { id, request, figure } => stored::simulate(&db, &id, &request, figure).await,
        Command::Plot(args) => stored::plot(&db, args).await,
        Command::Montecarlo(args) => stored::montecarlo(&db, args).await,
        Command::Demo { out } => synth::demo(&db, &out).await,
    }
}

fn read_file(path: &Path) -> Result<Vec<u8>, CliError> {
    std::fs::read(path).map_err(|e| CliError::Failed(format!("cannot read {}: {e}", path.display())))
}

fn print_json<T: serde::Serialize>(value: &T) -> Result<(), CliError> {
    let mut text = serde_json::to_string_pretty(value).map_err(|e| CliError::Failed(e.to_string()))?;
    text.push('\n');
    write_stdout(&text)
}

/// Writes to stdout; a reader that went away (`hycbf synth ... | head`) is not an error.
fn write_stdout(text: &str) -> Result<(), CliError> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|_| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        Err(e) => Err(CliError::Failed(format!("cannot write to stdout: {e}"))),
    }
}

/// Writes `text` to `path`, or to standard output.
fn write_output(path: Option<&Path>, text: &str) -> Result<(), CliError> {
    match path {
        Some(p) => std::fs::write(p, text).map_err(|e| CliError::Failed(format!("cannot write {}: {e}", p.display()))),
        None => {
            let mut out = std::io::stdout().lock();
            out.write_all(text.as_bytes()).and_then(|_| out.flush()).map_err(|e| CliError::Failed(e.to_string()))
        }
    }
}

/// Opens the store and checks that `id` has a succeeded synthesis.
async fn open_succeeded(db: &StoreLocation, id: &str) -> Result<Store, CliError> {
    let store = Store::open(db).await?;
    match require_succeeded(&store, id).await {
        Ok(()) => Ok(store),
        Err(AppError::UnknownAutomaton { hint, .. }) => {
            Err(CliError::Failed(format!("there is no automaton {id} in {db}{hint}")))
        }
        Err(e) => Err(e.into()),
    }
}
