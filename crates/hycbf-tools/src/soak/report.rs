//! The soak's report table on standard output.
//!
//! Owns: the columns of the latency table (requests per second, p50, p99, p99.9, max, requests,
//! errors) and how a missing figure prints (`-`). It must not compute a figure: it prints those of
//! the load phase and the memory sampler.

use super::load::Stats;
use super::MIB;

fn fmt_ms(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.3}")
    } else {
        "-".into()
    }
}

pub fn mib(b: Option<u64>) -> String {
    b.map(|b| format!("{:.1}", b as f64 / MIB)).unwrap_or_else(|| "-".into())
}

pub fn print_stats(label: &str, s: &Stats) {
    println!(
        "{label:<10} {:>9.0} {:>9} {:>9} {:>9} {:>9} {:>10} {:>7}",
        s.rps,
        fmt_ms(s.p50_ms),
        fmt_ms(s.p99_ms),
        fmt_ms(s.p999_ms),
        fmt_ms(s.max_ms),
        s.requests,
        s.errors
    );
}

pub fn print_header() {
    println!(
        "{:<10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10} {:>7}",
        "window", "req/s", "p50 ms", "p99 ms", "p99.9 ms", "max ms", "requests", "errors"
    );
}
