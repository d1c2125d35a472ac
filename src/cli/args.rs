//! The command line's arguments: every command and option, each option with its environment
//! variable where it has one (clap derive).
//!
//! Owns: the names, defaults and help texts of the flags. It must not act on them: `serve` and the
//! commands read the parsed values.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use crate::jobs;
use crate::store::StoreLocation;

/// Switch-aware control barrier functions for hybrid systems.
#[derive(Debug, Parser)]
#[command(name = "hycbf", version, about, long_about = None)]
pub struct Cli {
    /// The store: a SQLite file (created if missing; also `sqlite://PATH`) or a PostgreSQL URL
    /// (`postgres://USER:PASSWORD@HOST:PORT/DATABASE`), which any number of processes can share.
    #[arg(long, global = true, env = "HYCBF_DB", default_value = "hycbf.db", hide_env_values = true)]
    pub db: StoreLocation,
    /// Log filter in tracing's EnvFilter syntax (default: `info` for serve, `warn` otherwise).
    #[arg(long, global = true, env = "HYCBF_LOG")]
    pub log: Option<String>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the HTTP service.
    Serve(ServeArgs),
    /// Check a spec and print a one-screen summary (exit 2 with the error and its JSON path).
    Validate {
        /// The spec file (JSON).
        spec: PathBuf,
    },
    /// Run a synthesis in this process, store it as a POST would, print the automaton's JSON.
    Synth {
        /// The spec file (JSON).
        spec: PathBuf,
    },
    /// Write every grid of an automaton as .npy files and its report as report.json.
    Export {
        /// The automaton id.
        id: String,
        /// The folder to write into (created if missing).
        dir: PathBuf,
    },
    /// Answer a filter request file (one request, or {"queries": [..]}) as the endpoint would.
    Filter {
        id: String,
        /// The request file (JSON).
        request: PathBuf,
    },
    /// Run a simulate request file as the endpoint would (`--format svg`: the figure).
    Simulate {
        id: String,
        /// The request file (JSON).
        request: PathBuf,
        #[command(flatten)]
        figure: SimulateFigureArgs,
    },
    /// Draw a slice of an automaton's grids as SVG, as GET /v1/automata/{id}/plot.svg does.
    Plot(PlotArgs),
    /// Monte-Carlo check of a synthesised automaton: random states of the certified set of a mode,
    /// random nominal controllers, the chosen controller; prints the counts as JSON.
    Montecarlo(MonteCarloArgs),
    /// The paper's case studies end to end: synthesis, three controllers, a table that says what it
    /// shows, figures and reports.
    Demo {
        /// Where the figures (SVG) and the synthesis reports (JSON) go.
        #[arg(long, default_value = "demo-out")]
        out: PathBuf,
    },
}

/// `hycbf montecarlo`: the size and seed of the check.
#[derive(Debug, Args)]
pub struct MonteCarloArgs {
    /// The automaton id.
    pub id: String,
    /// The mode the runs start in (default: the first).
    #[arg(long)]
    pub mode: Option<String>,
    /// Number of runs.
    #[arg(long, default_value_t = 1000)]
    pub runs: usize,
    /// Seed of the random states and controllers (the same seed draws the same runs).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Control period: the filter answers once per step and its control is held.
    #[arg(long, default_value_t = 0.05)]
    pub dt: f64,
    /// Length of every run, seconds.
    #[arg(long, default_value_t = 20.0)]
    pub t_end: f64,
    /// The controller: switch_aware, switch_unaware or global.
    #[arg(long, default_value = "switch_aware")]
    pub controller: String,
}

/// `hycbf plot`: the query parameters of `plot.svg` as flags.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// The automaton id.
    pub id: String,
    /// Grids to overlay, comma-separated: MODE.KIND or FROM-TO.KIND (default: every mode's safe).
    #[arg(long)]
    pub grids: Option<String>,
    /// The state along the horizontal axis (name or index; default the first).
    #[arg(long)]
    pub x: Option<String>,
    /// The state along the vertical axis (name or index; default the second).
    #[arg(long)]
    pub y: Option<String>,
    /// Values of the other states, STATE=VALUE,.. (snapped to grid nodes; default: at the guard,
    /// else where a listed unsafe switching set is largest, else mid-range).
    #[arg(long)]
    pub at: Option<String>,
    /// Width in pixels (200 to 4000, default 800).
    #[arg(long)]
    pub width: Option<String>,
    /// Height in pixels (200 to 4000, default 600).
    #[arg(long)]
    pub height: Option<String>,
    /// Write the SVG here instead of standard output.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

/// `hycbf simulate`: what `format`, `x`, `y`, `at`, `width`, `height` do on the endpoint.
#[derive(Debug, Args)]
pub struct SimulateFigureArgs {
    /// `json` (the endpoint's answer) or `svg` (the simulation figure).
    #[arg(long)]
    pub format: Option<String>,
    /// The figure's horizontal state (default the first).
    #[arg(long)]
    pub x: Option<String>,
    /// The figure's vertical state (default the second).
    #[arg(long)]
    pub y: Option<String>,
    /// Where the figure cuts the other states, STATE=VALUE,.. (snapped to grid nodes; default
    /// the state where the run first switches, or its start).
    #[arg(long)]
    pub at: Option<String>,
    /// The figure's width in pixels (200 to 4000, default 1000).
    #[arg(long)]
    pub width: Option<String>,
    /// The figure's height in pixels (200 to 4000, default 1200).
    #[arg(long)]
    pub height: Option<String>,
    /// Write the answer here instead of standard output.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Address to listen on (port 0 picks a free port; the chosen address is printed).
    #[arg(long, env = "HYCBF_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Jobs run at the same time (default: cores minus one, at least one). 0 makes an answer-only
    /// replica: it serves every route from the store but runs no jobs (POSTed specs wait for a
    /// process with workers).
    #[arg(long, env = "HYCBF_WORKERS")]
    pub workers: Option<usize>,
    /// Threads the solver uses, shared by running jobs (default: all cores).
    #[arg(long, env = "HYCBF_SOLVER_THREADS")]
    pub solver_threads: Option<usize>,
    /// Scheduling of the solver threads: `idle` (Linux SCHED_IDLE: requests always come first),
    /// a nice value 1-19, or `normal`.
    #[arg(long, env = "HYCBF_SOLVER_PRIORITY", default_value = "idle")]
    pub solver_priority: jobs::SolverPriority,
    /// Threads answering HTTP requests (default: all cores).
    #[arg(long, env = "HYCBF_HTTP_THREADS")]
    pub http_threads: Option<usize>,
    /// Memory budget for the in-memory safety filters, in MiB (least recently used out).
    #[arg(long, env = "HYCBF_FILTER_CACHE_MB", default_value_t = 512)]
    pub filter_cache_mb: usize,
    /// Largest request body accepted, in bytes (413 beyond).
    #[arg(long, env = "HYCBF_MAX_BODY_BYTES", default_value_t = 2 << 20)]
    pub max_body_bytes: usize,
    /// Most queries in one /filter/batch request (413 beyond).
    #[arg(long, env = "HYCBF_MAX_BATCH", default_value_t = 10_000)]
    pub max_batch: usize,
    /// A running job whose heartbeat is older than this many seconds belongs to a dead process
    /// and is queued again.
    #[arg(long, env = "HYCBF_JOB_STALE_SECS", default_value_t = 5)]
    pub job_stale_secs: u64,
    /// A running solve writes a checkpoint at least this often, in seconds, so that a job resumed
    /// after a crash or a restart continues from it.
    #[arg(long, env = "HYCBF_CHECKPOINT_SECS", default_value_t = 10.0, value_parser = positive_secs)]
    pub checkpoint_secs: f64,
    /// An API key, `ro:KEY` (read-only) or `rw:KEY` (read-write); repeatable, or comma-separated in
    /// the environment variable. With any key configured every route but /healthz and the
    /// dashboard's shell needs `Authorization: Bearer KEY`.
    #[arg(
        long = "api-key",
        value_name = "ro:KEY|rw:KEY",
        env = "HYCBF_API_KEYS",
        value_delimiter = ',',
        hide_env_values = true
    )]
    pub api_keys: Vec<String>,
    /// A file of API keys, one `ro:KEY` or `rw:KEY` per line (`#` starts a comment).
    #[arg(long, env = "HYCBF_API_KEYS_FILE")]
    pub api_keys_file: Option<PathBuf>,
    /// Longest expression in a spec, in characters (422 beyond).
    #[arg(long, env = "HYCBF_MAX_EXPR_LEN", default_value_t = 4096)]
    pub max_expr_len: usize,
    /// Deepest nesting of parentheses, calls and pending operators in an expression (422 beyond).
    #[arg(long, env = "HYCBF_MAX_EXPR_DEPTH", default_value_t = 100)]
    pub max_expr_depth: usize,
    /// Most points in a spec's grid (422 beyond).
    #[arg(long, env = "HYCBF_MAX_GRID_POINTS", default_value_t = 20_000_000)]
    pub max_grid_points: u64,
    /// Most points over all the grids one synthesis stores (422 beyond).
    #[arg(long, env = "HYCBF_MAX_TOTAL_POINTS", default_value_t = 400_000_000)]
    pub max_total_points: u64,
    /// Most jobs waiting for a worker; POST /v1/automata answers 429 beyond and stores nothing.
    #[arg(long, env = "HYCBF_MAX_QUEUED_JOBS", default_value_t = 100,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub max_queued_jobs: usize,
    /// Longest a synthesis job may run, in seconds, before it fails with `time_limit` (0: no limit).
    #[arg(long, env = "HYCBF_MAX_JOB_SECS", default_value_t = 3600)]
    pub max_job_secs: u64,
    /// A job interrupted (its process stopped while running it) this many times is failed
    /// instead of queued again.
    #[arg(long, env = "HYCBF_JOB_MAX_ATTEMPTS", default_value_t = 5)]
    pub job_max_attempts: u32,
    /// Cap on the database file's size in MiB (fractions allowed); a write beyond it fails the
    /// job with `storage_full`, as a full disk does. Default: no cap.
    #[arg(long, env = "HYCBF_MAX_DB_MB")]
    pub max_db_mb: Option<f64>,
    /// How long a database statement waits for another connection's lock, in milliseconds;
    /// write transactions are then tried again with back-off.
    #[arg(long, env = "HYCBF_DB_BUSY_TIMEOUT_MS", default_value_t = 10_000)]
    pub db_busy_timeout_ms: u64,
}

/// A number of seconds above zero (fractions allowed).
fn positive_secs(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x > 0.0 && x.is_finite() && x <= 1e9 => Ok(x),
        _ => Err(format!("expected a number of seconds above 0, got `{s}`")),
    }
}
