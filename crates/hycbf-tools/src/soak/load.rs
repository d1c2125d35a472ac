//! The load of a soak: `/filter` from many keep-alive connections, measured per window.
//!
//! Owns: driving pre-built requests round-robin for a fixed time, bucketing latencies into report
//! windows, counting errors (a connection that fails counts one and is opened again, so a soak
//! reports errors instead of stopping at the first), and the counts and percentiles of a phase and
//! of each window. It must not decide whether the figures pass: the verdict does.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use hycbf_testkit::stats::percentile;
use serde::Serialize;

use crate::client::Conn;

/// Counts and percentiles of some requests (latencies in milliseconds).
#[derive(Debug, Clone, Serialize)]
pub struct Stats {
    pub requests: usize,
    pub errors: usize,
    pub seconds: f64,
    pub rps: f64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub p999_ms: f64,
    pub max_ms: f64,
}

impl Stats {
    /// From latencies in microseconds, sorted in place.
    fn of(us: &mut [u32], errors: usize, seconds: f64) -> Stats {
        us.sort_unstable();
        let q = |f: f64| percentile(us, f).map_or(f64::NAN, |v| f64::from(v) / 1000.0);
        Stats {
            requests: us.len(),
            errors,
            seconds,
            rps: us.len() as f64 / seconds.max(1e-9),
            p50_ms: q(0.5),
            p99_ms: q(0.99),
            p999_ms: q(0.999),
            max_ms: us.last().map(|&m| m as f64 / 1000.0).unwrap_or(f64::NAN),
        }
    }
}

/// One report window of a load phase.
#[derive(Debug, Clone, Serialize)]
pub struct Window {
    pub start_s: f64,
    #[serde(flatten)]
    pub stats: Stats,
}

/// What a load phase measured.
pub struct Phase {
    pub windows: Vec<Window>,
    pub total: Stats,
    /// The first few error messages, for the report.
    pub error_samples: Vec<String>,
}

/// Drives `requests` round-robin from `connections` keep-alive connections for `seconds`,
/// bucketing latencies into windows of `window` seconds. A connection that fails counts one
/// error and is opened again, so a soak reports errors instead of stopping at the first.
pub async fn load_phase(
    addr: SocketAddr,
    requests: Arc<Vec<Vec<u8>>>,
    connections: usize,
    seconds: f64,
    window: f64,
) -> Result<Phase, String> {
    let window = window.min(seconds).max(1e-3);
    let n_windows = ((seconds / window).ceil() as usize).max(1);
    let started = Instant::now();
    let deadline = started + Duration::from_secs_f64(seconds);
    let mut tasks = Vec::new();
    for c in 0..connections.max(1) {
        let requests = requests.clone();
        tasks.push(tokio::spawn(async move {
            let mut lat: Vec<Vec<u32>> = vec![Vec::new(); n_windows];
            let mut errors = vec![0usize; n_windows];
            let mut samples: Vec<String> = Vec::new();
            let note = |samples: &mut Vec<String>, e: String| {
                if samples.len() < 5 {
                    samples.push(e);
                }
            };
            let mut conn: Option<Conn> = None;
            let mut i = c * 7919;
            loop {
                let t = Instant::now();
                if t >= deadline {
                    break;
                }
                let w = (((t - started).as_secs_f64() / window) as usize).min(n_windows - 1);
                let Some(open) = conn.as_mut() else {
                    match Conn::open(addr).await {
                        Ok(fresh) => conn = Some(fresh),
                        Err(e) => {
                            errors[w] += 1;
                            note(&mut samples, e);
                            tokio::time::sleep(Duration::from_millis(50)).await;
                        }
                    }
                    continue;
                };
                let r = &requests[i % requests.len()];
                i += 1;
                match open.send(r).await {
                    Ok((status, body)) => {
                        lat[w].push(t.elapsed().as_micros().min(u32::MAX as u128) as u32);
                        if status != 200 {
                            errors[w] += 1;
                            note(
                                &mut samples,
                                format!("/filter answered {status}: {}", String::from_utf8_lossy(&body)),
                            );
                        }
                    }
                    Err(e) => {
                        errors[w] += 1;
                        note(&mut samples, format!("/filter: {e}"));
                        conn = None;
                    }
                }
            }
            (lat, errors, samples)
        }));
    }
    let mut lat: Vec<Vec<u32>> = vec![Vec::new(); n_windows];
    let mut errors = vec![0usize; n_windows];
    let mut error_samples = Vec::new();
    for t in tasks {
        let (l, e, s) = t.await.map_err(|e| format!("a load connection failed: {e}"))?;
        for (k, v) in l.into_iter().enumerate() {
            lat[k].extend(v);
            errors[k] += e[k];
        }
        error_samples.extend(s);
    }
    let elapsed = started.elapsed().as_secs_f64();
    let mut windows = Vec::with_capacity(n_windows);
    let mut all: Vec<u32> = Vec::with_capacity(lat.iter().map(Vec::len).sum());
    for (k, mut v) in lat.into_iter().enumerate() {
        let start = k as f64 * window;
        let end = if k + 1 == n_windows { elapsed } else { start + window };
        windows.push(Window { start_s: start, stats: Stats::of(&mut v, errors[k], (end - start).max(1e-9)) });
        all.extend(v);
    }
    let total = Stats::of(&mut all, errors.iter().sum(), elapsed);
    error_samples.truncate(5);
    Ok(Phase { windows, total, error_samples })
}
