//! The verdict of a soak: three checks, each a pure function of the figures the report prints.
//!
//! Owns: no errors (filter, control requests, jobs beside), the soak's p99 within a factor of the
//! idle p99, and resident memory at the end of the check within a tolerance of its start; a
//! missing figure fails its check. It must not measure anything, and it must not assert on
//! anything the report does not print.

use serde::Serialize;

use super::MIB;

/// The figures the checks look at.
#[derive(Debug, Clone, Serialize)]
pub struct VerdictInput {
    /// /filter requests that failed or answered other than 200, idle and soak together.
    pub filter_errors: u64,
    /// Failed control requests and failed jobs beside the load.
    pub control_errors: u64,
    pub failed_jobs: u64,
    pub idle_p99_ms: f64,
    pub soak_p99_ms: f64,
    pub p99_factor: f64,
    pub rss_start_bytes: Option<u64>,
    pub rss_end_bytes: Option<u64>,
    pub rss_tolerance_pct: f64,
    pub rss_tolerance_mib: f64,
}

/// One check and why it passed or failed.
#[derive(Debug, Clone, Serialize)]
pub struct Check {
    pub name: &'static str,
    pub passed: bool,
    pub detail: String,
}

/// The three checks: no errors, soak p99 within `p99_factor` of the idle p99, and resident
/// memory at the end within the larger of `rss_tolerance_pct` percent and `rss_tolerance_mib`
/// MiB of its value at the start of the check. A figure that is missing (no requests, no memory
/// gauge) fails its check.
pub fn verdict(v: &VerdictInput) -> Vec<Check> {
    let errors = Check {
        name: "errors",
        passed: v.filter_errors == 0 && v.control_errors == 0 && v.failed_jobs == 0,
        detail: format!(
            "{} /filter errors, {} control-request errors, {} failed jobs beside the load",
            v.filter_errors, v.control_errors, v.failed_jobs
        ),
    };
    let limit = v.p99_factor * v.idle_p99_ms;
    let p99 = Check {
        name: "p99",
        passed: v.idle_p99_ms.is_finite() && v.soak_p99_ms.is_finite() && v.soak_p99_ms <= limit,
        detail: format!(
            "soak p99 {:.3} ms against {} x idle p99 {:.3} ms = {:.3} ms",
            v.soak_p99_ms, v.p99_factor, v.idle_p99_ms, limit
        ),
    };
    let rss = match (v.rss_start_bytes, v.rss_end_bytes) {
        (Some(start), Some(end)) => {
            let allowed = (start as f64 * v.rss_tolerance_pct / 100.0).max(v.rss_tolerance_mib * MIB);
            let growth = end as f64 - start as f64;
            Check {
                name: "rss",
                passed: growth <= allowed,
                detail: format!(
                    "resident memory {:.1} MiB at the start of the check, {:.1} MiB at the end: {:+.1} MiB, \
                     allowed +{:.1} MiB (the larger of {}% and {} MiB)",
                    start as f64 / MIB,
                    end as f64 / MIB,
                    growth / MIB,
                    allowed / MIB,
                    v.rss_tolerance_pct,
                    v.rss_tolerance_mib
                ),
            }
        }
        _ => Check {
            name: "rss",
            passed: false,
            detail: "the server reported no process_resident_memory_bytes on /metrics".into(),
        },
    };
    vec![errors, p99, rss]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> VerdictInput {
        VerdictInput {
            filter_errors: 0,
            control_errors: 0,
            failed_jobs: 0,
            idle_p99_ms: 1.0,
            soak_p99_ms: 1.5,
            p99_factor: 2.0,
            rss_start_bytes: Some(100 << 20),
            rss_end_bytes: Some(120 << 20),
            rss_tolerance_pct: 10.0,
            rss_tolerance_mib: 32.0,
        }
    }

    /// An edit that injects one failure.
    type Edit = Box<dyn Fn(&mut VerdictInput)>;

    fn failed(v: &VerdictInput) -> Vec<&'static str> {
        verdict(v).into_iter().filter(|c| !c.passed).map(|c| c.name).collect()
    }

    #[test]
    fn verdict_flags_each_injected_failure_and_only_it() {
        assert!(failed(&good()).is_empty(), "{:?}", verdict(&good()));
        let cases: Vec<(Edit, &str)> = vec![
            (Box::new(|v| v.filter_errors = 1), "errors"),
            (Box::new(|v| v.control_errors = 3), "errors"),
            (Box::new(|v| v.failed_jobs = 1), "errors"),
            (Box::new(|v| v.soak_p99_ms = 2.01), "p99"),
            (Box::new(|v| v.idle_p99_ms = f64::NAN), "p99"),
            (Box::new(|v| v.rss_end_bytes = Some((100 << 20) + (33 << 20))), "rss"),
            (Box::new(|v| v.rss_end_bytes = None), "rss"),
        ];
        for (edit, name) in cases {
            let mut v = good();
            edit(&mut v);
            assert_eq!(failed(&v), vec![name], "{v:?}");
        }
    }

    #[test]
    fn rss_tolerance_is_the_larger_of_percent_and_mebibytes() {
        // 1 GiB start: 10% (102.4 MiB) is the larger allowance.
        let mut v = good();
        v.rss_start_bytes = Some(1 << 30);
        v.rss_end_bytes = Some((1 << 30) + (100 << 20));
        assert!(failed(&v).is_empty());
        v.rss_end_bytes = Some((1 << 30) + (103 << 20));
        assert_eq!(failed(&v), vec!["rss"]);
        // Shrinking memory always passes.
        v.rss_end_bytes = Some(1 << 20);
        assert!(failed(&v).is_empty());
    }
}
