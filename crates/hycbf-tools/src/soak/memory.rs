//! The server's memory through a soak, from its `/metrics`.
//!
//! Owns: scraping the resident memory, open file descriptors and filter-cache bytes gauges, and
//! the figures of the memory check: the first sample of the soak, the start of the check (the
//! first sample at or after the warm-up), the end, the maximum, and the least-squares slope after
//! the warm-up. It must not decide whether the memory passes: the verdict does.

use std::time::Instant;

use serde::Serialize;

use super::target::Target;
use super::MIB;

/// One scrape of the server's `/metrics`.
#[derive(Debug, Clone, Serialize)]
pub struct Sample {
    /// Seconds since the soak phase began (negative during the idle baseline).
    pub t_s: f64,
    pub rss_bytes: Option<u64>,
    pub open_fds: Option<u64>,
    pub filter_cache_bytes: Option<u64>,
}

/// A gauge's value in a Prometheus text (the first sample without labels).
pub fn gauge(text: &str, name: &str) -> Option<f64> {
    text.lines().find_map(|l| {
        let rest = l.strip_prefix(name)?;
        let value = rest.strip_prefix(' ')?;
        value.trim().parse::<f64>().ok()
    })
}

/// Scrapes `/metrics`; `t_s` is seconds since `t0` until the caller shifts it.
pub async fn sample(target: &Target, t0: Instant) -> Result<Sample, String> {
    let t_s = t0.elapsed().as_secs_f64();
    let (status, body) = target.call_raw("GET", "/metrics", None).await?;
    if status != 200 {
        return Err(format!("GET /metrics answered {status}"));
    }
    let text = String::from_utf8_lossy(&body);
    Ok(Sample {
        t_s,
        rss_bytes: gauge(&text, "process_resident_memory_bytes").map(|v| v as u64),
        open_fds: gauge(&text, "process_open_fds").map(|v| v as u64),
        filter_cache_bytes: gauge(&text, "hycbf_filter_cache_bytes").map(|v| v as u64),
    })
}

/// Least-squares slope of (seconds, bytes), in MiB per minute.
fn slope_mib_per_min(points: &[(f64, f64)]) -> Option<f64> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx / MIB * 60.0)
}

/// The memory figures of the soak phase.
#[derive(Debug, Clone, Serialize)]
pub struct Memory {
    /// The first sample of the soak.
    pub first_bytes: Option<u64>,
    /// The start of the check: the first sample at or after the warm-up.
    pub start_bytes: Option<u64>,
    pub start_t_s: Option<f64>,
    pub end_bytes: Option<u64>,
    pub end_t_s: Option<f64>,
    pub max_bytes: Option<u64>,
    /// Over the samples from the start of the check on.
    pub slope_mib_per_min: Option<f64>,
    pub fds_start: Option<u64>,
    pub fds_end: Option<u64>,
    pub fds_max: Option<u64>,
}

pub fn memory(samples: &[Sample], warmup: f64) -> Memory {
    let soak: Vec<&Sample> = samples.iter().filter(|s| s.t_s >= 0.0 && s.rss_bytes.is_some()).collect();
    let start = soak.iter().find(|s| s.t_s >= warmup).or(soak.first()).copied();
    let end = soak.last().copied();
    let after: Vec<(f64, f64)> = soak
        .iter()
        .filter(|s| start.is_some_and(|st| s.t_s >= st.t_s))
        .filter_map(|s| s.rss_bytes.map(|b| (s.t_s, b as f64)))
        .collect();
    let fds: Vec<u64> = samples.iter().filter(|s| s.t_s >= 0.0).filter_map(|s| s.open_fds).collect();
    Memory {
        first_bytes: soak.first().and_then(|s| s.rss_bytes),
        start_bytes: start.and_then(|s| s.rss_bytes),
        start_t_s: start.map(|s| s.t_s),
        end_bytes: end.and_then(|s| s.rss_bytes),
        end_t_s: end.map(|s| s.t_s),
        max_bytes: soak.iter().filter_map(|s| s.rss_bytes).max(),
        slope_mib_per_min: slope_mib_per_min(&after),
        fds_start: fds.first().copied(),
        fds_end: fds.last().copied(),
        fds_max: fds.iter().copied().max(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_check_starts_after_the_warm_up() {
        let s = |t: f64, mib: u64| Sample {
            t_s: t,
            rss_bytes: Some(mib << 20),
            open_fds: Some(10),
            filter_cache_bytes: None,
        };
        let samples = vec![s(-5.0, 50), s(0.0, 60), s(10.0, 90), s(20.0, 100), s(30.0, 100), s(40.0, 102)];
        let m = memory(&samples, 15.0);
        assert_eq!(m.first_bytes, Some(60 << 20));
        assert_eq!(m.start_bytes, Some(100 << 20));
        assert_eq!(m.start_t_s, Some(20.0));
        assert_eq!(m.end_bytes, Some(102 << 20));
        assert_eq!(m.max_bytes, Some(102 << 20));
        let slope = m.slope_mib_per_min.unwrap();
        assert!((slope - 6.0).abs() < 1e-9, "2 MiB over 20 s fitted through 3 points: {slope}");
        // A soak shorter than the warm-up checks from its first sample.
        assert_eq!(memory(&samples, 1e6).start_bytes, Some(60 << 20));
    }
}
