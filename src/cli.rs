//! The command line (CONTRACT section 5): the same store and the same JSON as the HTTP API.
//!
//! Owns: argument parsing (clap, every option with an environment variable), logging set-up,
//! exit codes (0 success, 2 invalid input: a spec or request error, printed as
//! `error: MESSAGE` and `  at PATH`; 1 anything else), and each command's plumbing. Commands reuse
//! the store, the job runner and the wire layer, so `hycbf synth` stores exactly what a POST and
//! its job would, and `hycbf filter` prints exactly what the endpoint answers.

use std::io::Write as _;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};

use crate::figures::{self, FigureError, FigureQuery, Format};
use crate::jobs::{self, CancelReason, CancelToken, JobConfig, JobOutcome};
use crate::service::{self, filter_cache, views, ServiceConfig};
use crate::spec::{Automaton, SpecError, SpecLimits};
use crate::store::{JobStatus, Store, StoreError, Submission};
use crate::synthesis::{GridKey, MODE_GRIDS, TRANSITION_GRIDS};
use crate::wire::{self, WireError};

/// Switch-aware control barrier functions for hybrid systems.
#[derive(Debug, Parser)]
#[command(name = "hycbf", version, about, long_about = None)]
pub struct Cli {
    /// The SQLite database file (created if missing).
    #[arg(long, global = true, env = "HYCBF_DB", default_value = "hycbf.db")]
    pub db: PathBuf,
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
    /// The paper's two case studies end to end: synthesis, three controllers, a table, plots.
    Demo {
        /// Where the plots go.
        #[arg(long, default_value = "demo-out")]
        out: PathBuf,
    },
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
    /// Values of the other states, STATE=VALUE,.. (snapped to grid nodes; default mid-range).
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

/// `hycbf simulate`: what `format`, `x`, `y`, `width`, `height` do on the endpoint.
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
    /// Jobs run at the same time (default: cores minus one, at least one).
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
        Command::Serve(args) => serve(&db, args).await,
        Command::Validate { spec } => validate(&spec),
        Command::Synth { spec } => synth(&db, &spec).await,
        Command::Export { id, dir } => export(&db, &id, &dir).await,
        Command::Filter { id, request } => filter(&db, &id, &request).await,
        Command::Simulate { id, request, figure } => simulate(&db, &id, &request, figure).await,
        Command::Plot(args) => plot(&db, args).await,
        Command::Demo { out } => demo(&db, &out).await,
    }
}

/// `hycbf demo`: both case studies synthesised into (or found in) the store, then simulated.
async fn demo(db: &Path, out: &Path) -> Result<(), CliError> {
    let mut stored = Vec::new();
    for spec in [crate::demo::ACC_SPEC, crate::demo::DUBINS_SPEC] {
        let aut = Automaton::from_json(spec.as_bytes()).map_err(|e| CliError::Failed(e.to_string()))?;
        eprintln!("synthesising {} ({} grid points) into {}", aut.name, aut.grid.len(), db.display());
        let id = synth_automaton(db, &aut, false).await?;
        let store = open_succeeded(db, &id).await?;
        let (_, grids, report) = store
            .stored_synthesis(&id)
            .await?
            .ok_or_else(|| CliError::Failed(format!("automaton {id} has no synthesis")))?;
        store.close().await;
        let synthesis = crate::store::decode_synthesis(&aut, &id, &grids, &report)?;
        stored.push((aut.id(), synthesis));
    }
    let mut obtain = |aut: &Automaton| {
        let id = aut.id();
        stored
            .iter()
            .position(|(i, _)| *i == id)
            .map(|k| stored[k].1.clone())
            .ok_or_else(|| format!("{id} was not synthesised"))
    };
    let text = tokio::task::block_in_place(|| crate::demo::run_with(&mut obtain, out)).map_err(CliError::Failed)?;
    write_stdout(&text)?;
    Ok(())
}

async fn serve(db: &Path, args: ServeArgs) -> Result<(), CliError> {
    let mut config = ServiceConfig::new(db.to_path_buf());
    let mut jobs = JobConfig::default();
    if let Some(w) = args.workers {
        jobs.workers = w.max(1);
    }
    if let Some(t) = args.solver_threads {
        jobs.solver_threads = t.max(1);
    }
    jobs.solver_priority = args.solver_priority;
    jobs.stale_after = Duration::from_secs(args.job_stale_secs.max(1));
    jobs.max_job_time = (args.max_job_secs > 0).then(|| Duration::from_secs(args.max_job_secs));
    jobs.max_attempts = i64::from(args.job_max_attempts.max(1));
    config.jobs = jobs;
    if let Some(mb) = args.max_db_mb {
        if !(mb.is_finite() && mb > 0.0) {
            return Err(CliError::Input {
                message: format!("--max-db-mb must be a positive number of MiB, got {mb}"),
                path: None,
            });
        }
        config.store.max_db_bytes = Some((mb * (1u64 << 20) as f64) as u64);
    }
    config.store.busy_timeout = Duration::from_millis(args.db_busy_timeout_ms);
    config.filter_cache_bytes = args.filter_cache_mb.saturating_mul(1 << 20);
    config.max_body_bytes = args.max_body_bytes;
    config.max_batch = args.max_batch;
    config.max_queued_jobs = args.max_queued_jobs;
    config.spec_limits.expr.max_len = args.max_expr_len;
    config.spec_limits.expr.max_depth = args.max_expr_depth;
    config.spec_limits.max_grid_points = args.max_grid_points;
    config.spec_limits.max_total_points = args.max_total_points;
    config.api_keys =
        service::auth::ApiKeys::load(&args.api_keys, "--api-key / HYCBF_API_KEYS", args.api_keys_file.as_deref())
            .map_err(|e| CliError::Failed(format!("invalid API keys: {e}")))?;
    let listener = tokio::net::TcpListener::bind(args.addr)
        .await
        .map_err(|e| CliError::Failed(format!("cannot listen on {}: {e}", args.addr)))?;
    let local = listener.local_addr().map_err(|e| CliError::Failed(e.to_string()))?;
    println!("hycbf listening on http://{local}");
    let _ = std::io::stdout().flush();
    service::run(config, listener, service::shutdown_signal()).await.map_err(|e| CliError::Failed(e.to_string()))
}

fn read_file(path: &Path) -> Result<Vec<u8>, CliError> {
    std::fs::read(path).map_err(|e| CliError::Failed(format!("cannot read {}: {e}", path.display())))
}

fn load_spec(path: &Path) -> Result<Automaton, CliError> {
    let text = read_file(path)?;
    Automaton::from_json_with(&text, &SpecLimits::default()).map_err(|e| match service::routes::syntax_error(&text) {
        Some(w) => CliError::from(w),
        None => CliError::from(e),
    })
}

fn human_bytes(bytes: u128) -> String {
    let b = bytes as f64;
    if b >= 1e9 {
        format!("{:.1} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.1} MB", b / 1e6)
    } else {
        format!("{:.1} kB", b / 1e3)
    }
}

fn thousands(n: u128) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i) % 3 == 0 {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// The one-screen summary `hycbf validate` prints.
pub fn summary(aut: &Automaton) -> String {
    let d = &aut.doc;
    let shape = aut.grid.shape();
    let points = aut.grid.len() as u128;
    let per_grid = points * 4;
    let stored = (MODE_GRIDS.len() * aut.modes.len() + TRANSITION_GRIDS.len() * aut.transitions.len()) as u128;
    let mut s = String::new();
    let line = |s: &mut String, k: &str, v: String| s.push_str(&format!("  {k:<12}{v}\n"));
    s.push_str(&format!("{}: valid\n", d.name));
    line(&mut s, "id", aut.id());
    line(&mut s, "states", d.states.join(", "));
    line(&mut s, "controls", d.controls.join(", "));
    let params: Vec<String> = d.params.iter().map(|(k, v)| format!("{k} = {v}")).collect();
    line(&mut s, "params", if params.is_empty() { "none".into() } else { params.join(", ") });
    let modes: Vec<String> =
        aut.modes.iter().map(|m| format!("{}{}", m.name, if m.refine_cbf { " (cbf refined)" } else { "" })).collect();
    line(&mut s, "modes", format!("{}: {}", modes.len(), modes.join(", ")));
    let trans: Vec<String> =
        aut.transitions.iter().map(|t| format!("{} -> {}", aut.modes[t.from].name, aut.modes[t.to].name)).collect();
    line(
        &mut s,
        "transitions",
        if trans.is_empty() { "none".into() } else { format!("{}: {}", trans.len(), trans.join(", ")) },
    );
    line(&mut s, "global cbf", if d.global_cbf.is_some() { "yes".into() } else { "no".into() });
    let axes: Vec<String> = aut
        .grid
        .axes()
        .iter()
        .zip(&d.states)
        .map(|(a, n)| format!("{n} in [{}, {}]{}", a.lo, a.hi, if a.periodic { " periodic" } else { "" }))
        .collect();
    line(
        &mut s,
        "grid",
        format!(
            "{} = {} points, {} per grid (float32)",
            shape.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(" x "),
            thousands(points),
            human_bytes(per_grid)
        ),
    );
    line(&mut s, "axes", axes.join(", "));
    line(
        &mut s,
        "grids",
        format!(
            "{stored} stored ({} per mode, {} per transition): {} in all",
            MODE_GRIDS.len(),
            TRANSITION_GRIDS.len(),
            human_bytes(per_grid * stored)
        ),
    );
    let sv = &d.solver;
    let accuracy =
        serde_json::to_value(sv.accuracy).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default();
    line(
        &mut s,
        "solver",
        format!(
            "{accuracy} accuracy, horizon {} s, tolerance {}, CFL {}{}",
            sv.horizon,
            sv.tolerance,
            sv.cfl,
            if sv.stop_on_convergence { ", stops on convergence" } else { "" }
        ),
    );
    s
}

fn validate(path: &Path) -> Result<(), CliError> {
    let aut = load_spec(path)?;
    write_stdout(&summary(&aut))?;
    Ok(())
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

async fn print_automaton(store: &Store, id: &str) -> Result<(), CliError> {
    let record = store.automaton(id).await?.ok_or_else(|| CliError::Failed(format!("automaton {id} disappeared")))?;
    let job = store.job_for_automaton(id).await?;
    let report = store.report(id).await?;
    print_json(&views::automaton_doc(&record, job.as_ref(), report.as_deref())?)
}

fn progress_bar() -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::with_draw_target(Some(1000), indicatif::ProgressDrawTarget::stderr());
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:40} {percent:>3}% {msg}")
    {
        bar.set_style(style);
    }
    bar.enable_steady_tick(Duration::from_millis(200));
    bar
}

async fn synth(db: &Path, spec: &Path) -> Result<(), CliError> {
    let aut = load_spec(spec)?;
    synth_automaton(db, &aut, true).await.map(|_| ())
}

/// Runs (or finds) the synthesis of `aut` in the store, as a POST and its job would; prints the
/// automaton's JSON when `print` is set. Returns the automaton id.
async fn synth_automaton(db: &Path, aut: &Automaton, print: bool) -> Result<String, CliError> {
    let store = Store::open(db).await?;
    let submission = store.submit(&aut.doc).await?;
    let id = submission.job().automaton_id.clone();
    let job_id = submission.job().id.clone();
    if let Submission::Existing(j) = &submission {
        if j.status == JobStatus::Succeeded {
            eprintln!("automaton {id} is stored and synthesised already; nothing to compute");
            if print {
                print_automaton(&store, &id).await?;
            }
            store.close().await;
            return Ok(id);
        }
    }
    let bar = progress_bar();
    let outcome = match store.claim_job(&job_id).await? {
        Some(claimed) => {
            let token = CancelToken::new();
            let observer_bar = bar.clone();
            let observer: jobs::ProgressObserver = Arc::new(move |p| {
                observer_bar.set_position((p.fraction.clamp(0.0, 1.0) * 1000.0) as u64);
                observer_bar.set_message(p.stage.clone());
            });
            let synthesizer = jobs::default_synthesizer();
            let run = jobs::execute(
                &store,
                &claimed,
                token.clone(),
                &synthesizer,
                None,
                Duration::from_secs(1),
                Some(observer),
            );
            tokio::pin!(run);
            tokio::select! {
                r = &mut run => r?,
                _ = tokio::signal::ctrl_c() => {
                    token.cancel(CancelReason::Shutdown);
                    bar.set_message("interrupted: putting the job back in the queue");
                    run.await?
                }
            }
        }
        None => {
            // Another process runs it (a server's worker, another `hycbf synth`): follow it.
            bar.set_message("running in another process");
            loop {
                let j =
                    store.job(&job_id).await?.ok_or_else(|| CliError::Failed(format!("job {job_id} disappeared")))?;
                bar.set_position((j.fraction.clamp(0.0, 1.0) * 1000.0) as u64);
                if let Some(stage) = &j.stage {
                    bar.set_message(format!("{stage} (in another process)"));
                }
                match j.status {
                    JobStatus::Succeeded => break JobOutcome::Succeeded,
                    JobStatus::Failed => break JobOutcome::Failed(j.error.unwrap_or_default()),
                    JobStatus::Cancelled => break JobOutcome::Cancelled,
                    JobStatus::Queued | JobStatus::Running => {}
                }
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
        }
    };
    bar.finish_and_clear();
    let result = match outcome {
        JobOutcome::Succeeded if print => print_automaton(&store, &id).await,
        JobOutcome::Succeeded => Ok(()),
        JobOutcome::Failed(msg) => Err(CliError::Failed(msg)),
        JobOutcome::Cancelled => Err(CliError::Failed(format!("job {job_id} was cancelled"))),
        JobOutcome::Requeued => Err(CliError::Failed(format!(
            "interrupted; job {job_id} is queued again (a server on this database, or `hycbf synth`, resumes it)"
        ))),
        JobOutcome::Gone => Err(CliError::Failed(format!("automaton {id} was deleted while it was computed"))),
    };
    store.close().await;
    result.map(|_| id)
}

/// Opens the store and checks that `id` has a succeeded synthesis.
async fn open_succeeded(db: &Path, id: &str) -> Result<Store, CliError> {
    let store = Store::open(db).await?;
    match store.job_for_automaton(id).await? {
        Some(j) if j.status == JobStatus::Succeeded => Ok(store),
        Some(j) => Err(CliError::Failed(match j.error {
            Some(e) => format!("automaton {id} is not ready (its job {}: {e})", j.status),
            None => format!("automaton {id} is not ready (its job is {})", j.status),
        })),
        None => Err(CliError::Failed(format!("there is no automaton {id} in {}", db.display()))),
    }
}

async fn export(db: &Path, id: &str, dir: &Path) -> Result<(), CliError> {
    let store = open_succeeded(db, id).await?;
    let grids = store.grids(id).await?;
    let report = store.report(id).await?.ok_or_else(|| CliError::Failed(format!("automaton {id} has no report")))?;
    store.close().await;
    std::fs::create_dir_all(dir).map_err(|e| CliError::Failed(format!("cannot create {}: {e}", dir.display())))?;
    for g in &grids {
        let values = g.decode(id)?;
        let path = dir.join(format!("{}.npy", g.meta.key.file_stem()));
        values.write_npy(&path).map_err(|e| CliError::Failed(e.to_string()))?;
    }
    let report: serde_json::Value =
        serde_json::from_str(&report).map_err(|e| CliError::Failed(format!("the stored report is unreadable: {e}")))?;
    let text = serde_json::to_string_pretty(&report).map_err(|e| CliError::Failed(e.to_string()))?;
    let path = dir.join("report.json");
    std::fs::write(&path, text + "\n")
        .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", path.display())))?;
    println!("wrote {} grids and report.json to {}", grids.len(), dir.display());
    Ok(())
}

async fn load_filter(db: &Path, id: &str) -> Result<crate::filter::SafetyFilter, CliError> {
    let store = open_succeeded(db, id).await?;
    let (record, grids, report) = store
        .stored_synthesis(id)
        .await?
        .ok_or_else(|| CliError::Failed(format!("automaton {id} has no synthesis")))?;
    store.close().await;
    Ok(filter_cache::build_filter(id, &record.spec, &grids, &report)?)
}

async fn filter(db: &Path, id: &str, request: &Path) -> Result<(), CliError> {
    let text = read_file(request)?;
    let value: serde_json::Value = wire::parse_json(&text)?;
    let filter = load_filter(db, id).await?;
    if value.get("queries").is_some() {
        let batch: wire::BatchRequest = wire::parse_json(&text)?;
        print_json(&wire::filter_batch(&filter, &batch, usize::MAX)?)
    } else {
        let req: wire::FilterRequest = wire::parse_json(&text)?;
        let mut out = crate::filter::FilterOutput::with_controls(filter.automaton().controls.len());
        print_json(&wire::filter_one(&filter, &req, &mut out, "")?)
    }
}

async fn simulate(db: &Path, id: &str, request: &Path, args: SimulateFigureArgs) -> Result<(), CliError> {
    let q = FigureQuery {
        format: args.format,
        x: args.x,
        y: args.y,
        width: args.width,
        height: args.height,
        ..FigureQuery::default()
    };
    let format = q.format().map_err(figure_error)?;
    if format == Format::Json {
        q.check_json().map_err(figure_error)?;
    }
    let text = read_file(request)?;
    let _: serde_json::Value = wire::parse_json(&text)?;
    let req: wire::SimulateRequest = wire::parse_json(&text)?;
    let filter = load_filter(db, id).await?;
    if format == Format::Json && args.output.is_none() {
        return print_json(&wire::simulate(&filter, &req)?);
    }
    let plan = figures::resolve_simulation(filter.automaton(), &q).map_err(figure_error)?;
    let resp = wire::simulate(&filter, &req)?;
    let out = match format {
        Format::Json => serde_json::to_string_pretty(&resp).map_err(|e| CliError::Failed(e.to_string()))? + "\n",
        Format::Svg => {
            let aut = filter.automaton();
            let visited = figures::visited_modes(aut, &resp);
            let keys: Vec<GridKey> = visited.iter().map(|&q| GridKey::mode(&aut.modes[q].name, "safe")).collect();
            let store = open_succeeded(db, id).await?;
            let values = service::plots::stored_grids(&store, id, &keys).await;
            store.close().await;
            let values = values?;
            let safe: Vec<(usize, &[f32])> = visited.iter().copied().zip(values.iter().map(Vec::as_slice)).collect();
            figures::simulation_figure(aut, &plan, &resp, &safe).map_err(figure_error)?
        }
    };
    write_output(args.output.as_deref(), &out)
}

/// A figure error as the command line reports it: the message, at the flag.
fn figure_error(e: FigureError) -> CliError {
    match e {
        FigureError::Query { param, message } => CliError::Input { message, path: Some(format!("--{param}")) },
        FigureError::Draw(m) => CliError::Failed(m),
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

/// `hycbf plot`: the figure `GET /v1/automata/{id}/plot.svg` answers.
async fn plot(db: &Path, args: PlotArgs) -> Result<(), CliError> {
    let id = args.id.as_str();
    let store = open_succeeded(db, id).await?;
    let result = async {
        let record =
            store.automaton(id).await?.ok_or_else(|| CliError::Failed(format!("automaton {id} disappeared")))?;
        let aut = Automaton::from_json(record.spec.as_bytes())
            .map_err(|e| CliError::Failed(format!("the stored spec of {id} is unreadable: {e}")))?;
        let q = FigureQuery {
            grids: args.grids,
            x: args.x,
            y: args.y,
            at: args.at,
            width: args.width,
            height: args.height,
            format: None,
        };
        let plan = figures::resolve_plot(&aut, &q).map_err(figure_error)?;
        let values = service::plots::stored_grids(&store, id, &plan.grids).await?;
        let refs: Vec<&[f32]> = values.iter().map(Vec::as_slice).collect();
        figures::slice_figure(&aut, &plan, &refs).map_err(figure_error)
    }
    .await;
    store.close().await;
    write_output(args.output.as_deref(), &result?)
}
