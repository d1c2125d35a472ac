//! The HTTP service (docs/http.md) on axum and tokio.
//!
//! Owns: the application state handed to every handler (store, job pool, filter cache, metrics,
//! limits), the router and its middleware (body limit, request metrics, tracing spans), the
//! server's life cycle (`run`: open the store, reclaim abandoned jobs, start workers, follow the
//! store's change log, serve, and on shutdown stop claiming, put running jobs back in the queue,
//! drain connections). A process with no workers is a replica: it answers, and runs no jobs.
//! It must not compute: numerical work belongs to the core, run through `jobs` and `wire`.

pub mod auth;
pub mod changes;
pub mod dashboard;
pub mod errors;
pub mod extract;
pub mod filter_cache;
pub mod metrics;
pub mod openapi;
pub mod plots;
pub mod process;
pub mod routes;

use std::future::Future;
use std::net::SocketAddr;
use std::ops::Deref;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;
use axum::routing::{get, post};
use axum::Router;
use thiserror::Error;
use tokio::net::TcpListener;

use crate::jobs::{JobConfig, JobPool};
use crate::spec::SpecLimits;
use crate::store::{Store, StoreError, StoreLocation, StoreOptions};

use filter_cache::FilterCache;
use metrics::Metrics;

/// Every route the router serves, as (method, path template). The OpenAPI document must
/// describe each; a test holds the two together.
pub const ROUTES: &[(&str, &str)] = &[
    ("POST", "/v1/automata"),
    ("GET", "/v1/automata"),
    ("GET", "/v1/automata/{id}"),
    ("DELETE", "/v1/automata/{id}"),
    ("GET", "/v1/automata/{id}/grids"),
    ("GET", "/v1/automata/{id}/grids/{kind}"),
    ("GET", "/v1/automata/{id}/modes/{mode}/grids"),
    ("GET", "/v1/automata/{id}/modes/{mode}/grids/{kind}"),
    ("GET", "/v1/automata/{id}/modes/{mode}/values"),
    ("GET", "/v1/automata/{id}/transitions/{from}/{to}/grids"),
    ("GET", "/v1/automata/{id}/transitions/{from}/{to}/grids/{kind}"),
    ("POST", "/v1/automata/{id}/filter"),
    ("POST", "/v1/automata/{id}/filter/batch"),
    ("POST", "/v1/automata/{id}/simulate"),
    ("GET", "/v1/automata/{id}/plot.svg"),
    ("GET", "/v1/jobs/{id}"),
    ("DELETE", "/v1/jobs/{id}"),
    ("GET", "/healthz"),
    ("GET", "/metrics"),
    ("GET", "/openapi.json"),
    ("GET", "/"),
    ("GET", "/ui/{file}"),
];

/// Everything the server is configured with.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// The store: a SQLite file or a PostgreSQL URL.
    pub db: StoreLocation,
    pub jobs: JobConfig,
    /// Memory budget of the in-memory filters.
    pub filter_cache_bytes: usize,
    /// Largest request body accepted.
    pub max_body_bytes: usize,
    /// Most queries in one `/filter/batch`.
    pub max_batch: usize,
    /// Batch bodies up to this size are answered on the runtime thread, larger ones off it.
    pub inline_batch_bytes: usize,
    pub spec_limits: SpecLimits,
    /// How long a shutdown waits for connections to drain and workers to put their jobs back.
    pub shutdown_grace: Duration,
    /// API keys; empty means every route is open (`service::auth`).
    pub api_keys: auth::ApiKeys,
    /// Most jobs waiting in the queue: `POST /v1/automata` answers 429 `too_many_jobs` beyond.
    pub max_queued_jobs: usize,
    /// Busy timeout, write retries and size cap of the store.
    pub store: StoreOptions,
}

impl ServiceConfig {
    pub fn new(db: impl Into<StoreLocation>) -> ServiceConfig {
        ServiceConfig {
            db: db.into(),
            jobs: JobConfig::default(),
            filter_cache_bytes: 512 << 20,
            max_body_bytes: 2 << 20,
            max_batch: 10_000,
            inline_batch_bytes: 16 << 10,
            spec_limits: SpecLimits::default(),
            shutdown_grace: Duration::from_secs(10),
            api_keys: auth::ApiKeys::default(),
            max_queued_jobs: 100,
            store: StoreOptions::default(),
        }
    }
}

/// Why the server could not run.
#[derive(Debug, Error)]
pub enum ServiceError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("the server failed: {0}")]
    Io(#[from] std::io::Error),
}

/// What every handler sees.
pub struct AppInner {
    pub store: Store,
    pub jobs: JobPool,
    pub filters: FilterCache,
    /// Decoded grids for the picture routes.
    pub plot_grids: plots::GridCache,
    pub metrics: Metrics,
    pub config: ServiceConfig,
    stopping: AtomicBool,
    pub started: Instant,
    /// What this process has taken from the store's change log.
    pub changes: changes::ChangeStats,
}

#[derive(Clone)]
pub struct AppState(Arc<AppInner>);

impl Deref for AppState {
    type Target = AppInner;
    fn deref(&self) -> &AppInner {
        &self.0
    }
}

impl AppState {
    pub fn is_stopping(&self) -> bool {
        self.stopping.load(Ordering::Relaxed)
    }

    /// `worker` for a process that runs jobs, `replica` for one that only answers.
    pub fn role(&self) -> &'static str {
        if self.config.jobs.workers == 0 {
            "replica"
        } else {
            "worker"
        }
    }
}

/// The router with every route and its middleware.
pub fn router(app: AppState) -> Router {
    use routes as r;
    let limit = app.config.max_body_bytes;
    Router::new()
        .route("/v1/automata", post(r::post_automaton).get(r::list_automata))
        .route("/v1/automata/{id}", get(r::get_automaton).delete(r::delete_automaton))
        .route("/v1/automata/{id}/grids", get(r::list_grids))
        .route("/v1/automata/{id}/grids/{kind}", get(r::automaton_grid))
        .route("/v1/automata/{id}/modes/{mode}/grids", get(r::list_mode_grids))
        .route("/v1/automata/{id}/modes/{mode}/grids/{kind}", get(r::mode_grid))
        .route("/v1/automata/{id}/modes/{mode}/values", get(r::mode_values))
        .route("/v1/automata/{id}/transitions/{from}/{to}/grids", get(r::list_transition_grids))
        .route("/v1/automata/{id}/transitions/{from}/{to}/grids/{kind}", get(r::transition_grid))
        .route("/v1/automata/{id}/filter", post(r::filter))
        .route("/v1/automata/{id}/filter/batch", post(r::filter_batch))
        .route("/v1/automata/{id}/simulate", post(plots::simulate))
        .route("/v1/automata/{id}/plot.svg", get(plots::plot_svg))
        .route("/v1/jobs/{id}", get(r::get_job).delete(r::delete_job))
        .route("/healthz", get(r::healthz))
        .route("/metrics", get(r::metrics))
        .route("/openapi.json", get(r::openapi))
        .route("/", get(dashboard::index))
        .route("/ui/{file}", get(dashboard::asset))
        .fallback(r::no_route)
        .method_not_allowed_fallback(r::method_not_allowed)
        .layer(DefaultBodyLimit::max(limit))
        .layer(axum::middleware::from_fn_with_state(app.clone(), auth::require_key))
        .layer(axum::middleware::from_fn_with_state(app.clone(), track))
        .layer(tower_http::trace::TraceLayer::new_for_http().make_span_with(|req: &Request| {
            // Field values are evaluated only when the span is enabled (debug level).
            tracing::debug_span!(
                "request",
                method = %req.method(),
                route = req.extensions().get::<MatchedPath>().map(MatchedPath::as_str).unwrap_or(""),
                path = %req.uri().path()
            )
        }))
        .with_state(app)
}

/// Records every request's route, status and latency, and hands handlers the body limit.
async fn track(State(app): State<AppState>, mut req: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = req.method().clone();
    let route = req.extensions().get::<MatchedPath>().cloned();
    req.extensions_mut().insert(routes::BodyLimit(app.config.max_body_bytes));
    let resp = next.run(req).await;
    let route = route.as_ref().map(|m| m.as_str()).unwrap_or("unmatched");
    app.metrics.observe(&method, route, resp.status().as_u16(), started.elapsed());
    resp
}

/// The Prometheus text of `/metrics`.
pub async fn render_metrics(app: &AppState) -> Result<String, StoreError> {
    use metrics::family;
    let mut out = String::with_capacity(16 << 10);
    family(
        &mut out,
        "hycbf_process_info",
        "gauge",
        "This process: its role (worker runs jobs, replica only answers), its store and version.",
        &[(
            format!(
                "role=\"{}\",store=\"{}\",version=\"{}\",pid=\"{}\"",
                app.role(),
                app.store.kind().as_str(),
                env!("CARGO_PKG_VERSION"),
                std::process::id()
            ),
            1.0,
        )],
    );
    app.metrics.render_requests(&mut out);
    let counts = app.store.job_counts().await?;
    let by_status: Vec<(String, f64)> =
        counts.iter().map(|(s, n)| (format!("status=\"{}\"", s.as_str()), *n as f64)).collect();
    family(&mut out, "hycbf_jobs", "gauge", "Jobs in the store, by status.", &by_status);
    let queued = counts.iter().find(|(s, _)| *s == crate::store::JobStatus::Queued).map(|c| c.1).unwrap_or(0);
    family(&mut out, "hycbf_job_queue_depth", "gauge", "Jobs waiting for a worker.", &[(String::new(), queued as f64)]);
    family(
        &mut out,
        "hycbf_jobs_running_here",
        "gauge",
        "Jobs running in this process.",
        &[(String::new(), app.jobs.running_here() as f64)],
    );
    family(
        &mut out,
        "hycbf_workers",
        "gauge",
        "Size of the worker pool.",
        &[(String::new(), app.jobs.workers() as f64)],
    );
    let c = app.jobs.counters();
    let ld = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed) as f64;
    family(
        &mut out,
        "hycbf_jobs_finished_total",
        "counter",
        "Jobs this process ran to an end, by outcome.",
        &[
            ("outcome=\"succeeded\"".into(), ld(&c.succeeded)),
            ("outcome=\"failed\"".into(), ld(&c.failed)),
            ("outcome=\"cancelled\"".into(), ld(&c.cancelled)),
            ("outcome=\"requeued\"".into(), ld(&c.requeued)),
        ],
    );
    family(
        &mut out,
        "hycbf_jobs_reclaimed_total",
        "counter",
        "Jobs found running without a live process and queued again or failed.",
        &[(String::new(), ld(&c.reclaimed))],
    );
    let (entries, bytes) = app.filters.usage();
    let fc = &app.filters.counters;
    family(
        &mut out,
        "hycbf_filter_cache_entries",
        "gauge",
        "Safety filters held in memory.",
        &[(String::new(), entries as f64)],
    );
    family(
        &mut out,
        "hycbf_filter_cache_bytes",
        "gauge",
        "Bytes held by the in-memory filters.",
        &[(String::new(), bytes as f64)],
    );
    family(
        &mut out,
        "hycbf_filter_cache_budget_bytes",
        "gauge",
        "Memory budget of the in-memory filters.",
        &[(String::new(), app.filters.budget() as f64)],
    );
    family(
        &mut out,
        "hycbf_filter_cache_hits_total",
        "counter",
        "Filter lookups served from memory.",
        &[(String::new(), ld(&fc.hits))],
    );
    family(
        &mut out,
        "hycbf_filter_cache_misses_total",
        "counter",
        "Filter lookups that went to the store.",
        &[(String::new(), ld(&fc.misses))],
    );
    family(
        &mut out,
        "hycbf_filter_cache_loads_total",
        "counter",
        "Filters built from the store.",
        &[(String::new(), ld(&fc.loads))],
    );
    family(
        &mut out,
        "hycbf_filter_cache_evictions_total",
        "counter",
        "Filters dropped to stay within the budget.",
        &[(String::new(), ld(&fc.evictions))],
    );
    app.changes.render(&mut out);
    family(
        &mut out,
        "hycbf_uptime_seconds",
        "gauge",
        "Seconds since the server started.",
        &[(String::new(), app.started.elapsed().as_secs_f64())],
    );
    // The standard process gauges (Linux); left out where /proc cannot be read.
    if let Some(rss) = process::resident_memory_bytes() {
        family(
            &mut out,
            "process_resident_memory_bytes",
            "gauge",
            "Resident memory size in bytes.",
            &[(String::new(), rss as f64)],
        );
    }
    if let Some(fds) = process::open_fds() {
        family(
            &mut out,
            "process_open_fds",
            "gauge",
            "Number of open file descriptors.",
            &[(String::new(), fds as f64)],
        );
    }
    Ok(out)
}

/// Runs the server on `listener` until `shutdown` resolves; then stops claiming jobs, puts the
/// running ones back in the queue at their next solver step, drains connections and returns.
pub async fn run(
    config: ServiceConfig,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServiceError> {
    let store = Store::open_with(&config.db, config.store.clone()).await?;
    // Jobs left running by a process that died: queued again at once if their heartbeat is stale
    // (the reaper catches the rest once it is). A replica runs no jobs and leaves that to workers.
    let stale_ms = config.jobs.stale_after.as_millis() as i64;
    if config.jobs.workers > 0 {
        for r in store.reclaim_stale(stale_ms, config.jobs.max_attempts, &[]).await? {
            tracing::info!(job_id = %r.job_id, requeued = r.requeued, "reclaimed a job left running by a stopped process");
        }
    }
    let jobs = JobPool::start(store.clone(), config.jobs.clone());
    let app = AppState(Arc::new(AppInner {
        store: store.clone(),
        jobs,
        filters: FilterCache::new(config.filter_cache_bytes),
        plot_grids: plots::GridCache::new(config.filter_cache_bytes / 4),
        metrics: Metrics::default(),
        config: config.clone(),
        stopping: AtomicBool::new(false),
        started: Instant::now(),
        changes: changes::ChangeStats::default(),
    }));
    let addr: Option<SocketAddr> = listener.local_addr().ok();
    // Logged before `hycbf serving`, so a reader of the log has seen it once that line is out.
    let (ro_keys, rw_keys) = config.api_keys.counts();
    if config.api_keys.enabled() {
        tracing::info!(read_only = ro_keys, read_write = rw_keys, "access control on: routes need an API key");
    } else if addr.is_some_and(|a| !a.ip().is_loopback()) {
        tracing::warn!(
            addr = ?addr,
            "listening beyond loopback without API keys: anyone who can reach this address can submit, cancel \
             and delete automata; configure --api-key or --api-keys-file"
        );
    }
    tracing::info!(
        addr = ?addr,
        db = %config.db,
        role = app.role(),
        workers = config.jobs.workers,
        filter_cache_bytes = config.filter_cache_bytes,
        "hycbf serving"
    );

    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let follower = changes::spawn(app.clone(), stop_rx.clone());
    {
        let app = app.clone();
        tokio::spawn(async move {
            shutdown.await;
            tracing::info!("shutting down: no new jobs; running jobs go back to the queue");
            app.stopping.store(true, Ordering::SeqCst);
            app.jobs.begin_shutdown();
            let _ = stop_tx.send(true);
        });
    }
    let mut drained = stop_rx.clone();
    let serve = axum::serve(listener, router(app.clone())).with_graceful_shutdown(async move {
        let _ = drained.wait_for(|s| *s).await;
    });
    let mut stopped = stop_rx;
    let grace = config.shutdown_grace;
    tokio::select! {
        r = std::future::IntoFuture::into_future(serve) => r?,
        _ = async { let _ = stopped.wait_for(|s| *s).await; tokio::time::sleep(grace).await } => {
            tracing::warn!("connections did not drain in time; closing them");
        }
    }
    app.jobs.shutdown(grace).await;
    let _ = follower.await;
    store.close().await;
    tracing::info!("hycbf stopped");
    Ok(())
}

/// Resolves on ctrl-c or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}
