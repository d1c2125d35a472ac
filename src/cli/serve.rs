//! `hycbf serve`: the flags become a `ServiceConfig`, the listener is bound and its address
//! printed, and the HTTP service runs until ctrl-c or SIGTERM.
//!
//! Owns: the mapping of serve's flags to the service's configuration. It must not serve requests:
//! `service` does.

use std::io::Write as _;
use std::time::Duration;

use super::{CliError, ServeArgs};
use crate::jobs::JobConfig;
use crate::service::{self, ServiceConfig};
use crate::store::StoreLocation;

pub(super) async fn serve(db: &StoreLocation, args: ServeArgs) -> Result<(), CliError> {
    let mut config = ServiceConfig::new(db);
    let mut jobs = JobConfig::default();
    if let Some(w) = args.workers {
        jobs.workers = w;
    }
    if let Some(t) = args.solver_threads {
        jobs.solver_threads = t.max(1);
    }
    jobs.solver_priority = args.solver_priority;
    jobs.stale_after = Duration::from_secs(args.job_stale_secs.max(1));
    jobs.checkpoint_every = Duration::from_secs_f64(args.checkpoint_secs);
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
