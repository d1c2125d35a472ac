//! Request metrics and their Prometheus text exposition (`GET /metrics`).
//!
//! Owns: per route (the matched path template) and method, a counter per status code and a
//! latency histogram, updated lock-free on the hot path (a read lock on the route table, then
//! atomics), and the rendering of those plus the gauges other parts report (jobs by status, queue
//! depth, filter cache). It must not do I/O.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};
use std::time::Duration;

use axum::http::Method;

/// Upper bounds (seconds) of the latency histogram's buckets.
pub const LATENCY_BUCKETS: [f64; 17] =
    [0.00005, 0.0001, 0.00025, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0];

const STATUS_SLOTS: usize = 600;

/// The counters of one route and method.
pub struct RouteMetrics {
    by_status: Vec<AtomicU64>,
    buckets: Vec<AtomicU64>,
    count: AtomicU64,
    sum_nanos: AtomicU64,
}

impl RouteMetrics {
    fn new() -> RouteMetrics {
        RouteMetrics {
            by_status: (0..STATUS_SLOTS).map(|_| AtomicU64::new(0)).collect(),
            buckets: (0..LATENCY_BUCKETS.len()).map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            sum_nanos: AtomicU64::new(0),
        }
    }

    fn observe(&self, status: u16, elapsed: Duration) {
        let slot = (status as usize).min(STATUS_SLOTS - 1);
        self.by_status[slot].fetch_add(1, Ordering::Relaxed);
        let secs = elapsed.as_secs_f64();
        if let Some(i) = LATENCY_BUCKETS.iter().position(|&b| secs <= b) {
            self.buckets[i].fetch_add(1, Ordering::Relaxed);
        }
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_nanos.fetch_add(elapsed.as_nanos().min(u64::MAX as u128) as u64, Ordering::Relaxed);
    }
}

/// The metrics of one route template, per method.
type ByMethod = Vec<(Method, Arc<RouteMetrics>)>;

/// All request metrics of a server.
#[derive(Default)]
pub struct Metrics {
    routes: RwLock<HashMap<String, ByMethod>>,
}

impl Metrics {
    /// Records one answered request.
    pub fn observe(&self, method: &Method, route: &str, status: u16, elapsed: Duration) {
        {
            let routes = self.routes.read().unwrap_or_else(|e| e.into_inner());
            if let Some(list) = routes.get(route) {
                if let Some((_, m)) = list.iter().find(|(me, _)| me == method) {
                    m.observe(status, elapsed);
                    return;
                }
            }
        }
        let m = {
            let mut routes = self.routes.write().unwrap_or_else(|e| e.into_inner());
            let list = routes.entry(route.to_string()).or_default();
            match list.iter().find(|(me, _)| me == method) {
                Some((_, m)) => m.clone(),
                None => {
                    let m = Arc::new(RouteMetrics::new());
                    list.push((method.clone(), m.clone()));
                    m
                }
            }
        };
        m.observe(status, elapsed);
    }

    /// Requests answered so far on a route, method and status (for tests and the load tool).
    pub fn requests(&self, method: &Method, route: &str, status: u16) -> u64 {
        let routes = self.routes.read().unwrap_or_else(|e| e.into_inner());
        routes
            .get(route)
            .and_then(|l| l.iter().find(|(m, _)| m == method))
            .map(|(_, m)| m.by_status[(status as usize).min(STATUS_SLOTS - 1)].load(Ordering::Relaxed))
            .unwrap_or(0)
    }

    /// Appends the request counters and histograms in the Prometheus text format.
    pub fn render_requests(&self, out: &mut String) {
        let routes = self.routes.read().unwrap_or_else(|e| e.into_inner());
        let mut keys: Vec<(&String, &Method, &Arc<RouteMetrics>)> =
            routes.iter().flat_map(|(r, l)| l.iter().map(move |(m, rm)| (r, m, rm))).collect();
        keys.sort_by(|a, b| (a.0, a.1.as_str()).cmp(&(b.0, b.1.as_str())));

        out.push_str("# HELP hycbf_http_requests_total HTTP requests answered, by route, method and status.\n");
        out.push_str("# TYPE hycbf_http_requests_total counter\n");
        for (route, method, m) in &keys {
            for (status, c) in m.by_status.iter().enumerate() {
                let n = c.load(Ordering::Relaxed);
                if n > 0 {
                    let _ = writeln!(
                        out,
                        "hycbf_http_requests_total{{method=\"{}\",route=\"{}\",status=\"{status}\"}} {n}",
                        method,
                        escape(route)
                    );
                }
            }
        }
        out.push_str("# HELP hycbf_http_request_duration_seconds Time to answer a request, by route and method.\n");
        out.push_str("# TYPE hycbf_http_request_duration_seconds histogram\n");
        for (route, method, m) in &keys {
            let labels = format!("method=\"{}\",route=\"{}\"", method, escape(route));
            let mut cumulative = 0u64;
            for (i, b) in LATENCY_BUCKETS.iter().enumerate() {
                cumulative += m.buckets[i].load(Ordering::Relaxed);
                let _ = writeln!(out, "hycbf_http_request_duration_seconds_bucket{{{labels},le=\"{b}\"}} {cumulative}");
            }
            let count = m.count.load(Ordering::Relaxed);
            let _ = writeln!(out, "hycbf_http_request_duration_seconds_bucket{{{labels},le=\"+Inf\"}} {count}");
            let sum = m.sum_nanos.load(Ordering::Relaxed) as f64 / 1e9;
            let _ = writeln!(out, "hycbf_http_request_duration_seconds_sum{{{labels}}} {sum}");
            let _ = writeln!(out, "hycbf_http_request_duration_seconds_count{{{labels}}} {count}");
        }
    }
}

/// Escapes a Prometheus label value.
pub fn escape(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

/// Appends one metric family with its help and type lines.
pub fn family(out: &mut String, name: &str, kind: &str, help: &str, samples: &[(String, f64)]) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
    for (labels, v) in samples {
        if labels.is_empty() {
            let _ = writeln!(out, "{name} {v}");
        } else {
            let _ = writeln!(out, "{name}{{{labels}}} {v}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_is_cumulative_and_counts_statuses() {
        let m = Metrics::default();
        m.observe(&Method::POST, "/v1/automata/{id}/filter", 200, Duration::from_micros(80));
        m.observe(&Method::POST, "/v1/automata/{id}/filter", 200, Duration::from_millis(3));
        m.observe(&Method::POST, "/v1/automata/{id}/filter", 422, Duration::from_micros(40));
        let mut s = String::new();
        m.render_requests(&mut s);
        assert!(s.contains(
            "hycbf_http_requests_total{method=\"POST\",route=\"/v1/automata/{id}/filter\",status=\"200\"} 2"
        ));
        assert!(s.contains("status=\"422\"} 1"));
        assert!(s.contains("le=\"0.00005\"} 1\n"), "{s}");
        assert!(s.contains("le=\"0.0001\"} 2\n"), "{s}");
        assert!(s.contains("le=\"0.005\"} 3\n"), "{s}");
        assert!(s.contains("le=\"+Inf\"} 3\n"), "{s}");
        assert_eq!(m.requests(&Method::POST, "/v1/automata/{id}/filter", 200), 2);
    }
}
