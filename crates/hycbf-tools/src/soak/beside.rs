//! The synthesis jobs a soak keeps beside its load.
//!
//! Owns: keeping a number of distinct synthesis jobs queued or running (finer-grid copies of the
//! spec with fresh names, so each computes from scratch), polling them, deleting the finished ones
//! (unless they are kept), and counting what happened, with the first few errors. It must not
//! time anything the verdict compares: the latencies are the load phase's.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;
use serde_json::{json, Value};

use super::target::Target;

/// What the job driver did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct JobsBeside {
    pub submitted: u64,
    pub succeeded: u64,
    pub failed: u64,
    /// Still queued or running when the soak ended (deleted, which cancels them).
    pub unfinished_at_end: u64,
    pub deleted: u64,
    /// Control requests (POST, GET job, DELETE) that failed or answered an unexpected status.
    pub control_errors: u64,
    /// Seconds from submission to success, mean and max.
    pub mean_seconds: f64,
    pub max_seconds: f64,
    pub grid: Vec<u64>,
    pub error_samples: Vec<String>,
}

struct ActiveJob {
    automaton_id: String,
    job_id: String,
    submitted: Instant,
}

/// The `k`-th spec beside the load: a fresh name and a first axis that cycles through four
/// sizes, so every content id is new, every job computes from scratch, and the allocator sees
/// arrays of varying size.
pub fn job_spec(base: &Value, grid: &[u64], stamp: i64, k: u64) -> Value {
    let mut doc = base.clone();
    let name = base["name"].as_str().unwrap_or("spec");
    doc["name"] = json!(format!("{name}-soak-{stamp}-{k}"));
    let mut points = grid.to_vec();
    if let Some(first) = points.first_mut() {
        *first += k % 4;
    }
    doc["grid"]["points"] = json!(points);
    doc
}

pub async fn drive_jobs(
    target: Arc<Target>,
    base: Value,
    grid: Vec<u64>,
    beside: usize,
    keep: bool,
    stop: Arc<AtomicBool>,
) -> JobsBeside {
    let mut r = JobsBeside { grid: grid.clone(), ..JobsBeside::default() };
    let mut active: Vec<ActiveJob> = Vec::new();
    let mut durations: Vec<f64> = Vec::new();
    let stamp = hycbf::store::now_ms();
    let mut k = 0u64;
    let note = |r: &mut JobsBeside, e: String| {
        if r.error_samples.len() < 5 {
            r.error_samples.push(e);
        }
    };
    while !stop.load(Ordering::Relaxed) {
        while active.len() < beside && !stop.load(Ordering::Relaxed) {
            let doc = job_spec(&base, &grid, stamp, k);
            k += 1;
            let body = serde_json::to_vec(&doc).unwrap_or_default();
            match target.call("POST", "/v1/automata", Some(&body)).await {
                Ok((202, v)) => {
                    r.submitted += 1;
                    active.push(ActiveJob {
                        automaton_id: v["id"].as_str().unwrap_or("").to_string(),
                        job_id: v["job_id"].as_str().unwrap_or("").to_string(),
                        submitted: Instant::now(),
                    });
                }
                Ok((s, v)) => {
                    r.control_errors += 1;
                    note(&mut r, format!("POST /v1/automata answered {s} (expected 202 for a new spec): {v}"));
                    break;
                }
                Err(e) => {
                    r.control_errors += 1;
                    note(&mut r, e);
                    break;
                }
            }
        }
        let mut still = Vec::with_capacity(active.len());
        for j in active.drain(..) {
            let status = match target.call("GET", &format!("/v1/jobs/{}", j.job_id), None).await {
                Ok((200, v)) => v["status"].as_str().unwrap_or("").to_string(),
                Ok((s, v)) => {
                    r.control_errors += 1;
                    note(&mut r, format!("GET /v1/jobs/{} answered {s}: {v}", j.job_id));
                    String::new()
                }
                Err(e) => {
                    r.control_errors += 1;
                    note(&mut r, e);
                    String::new()
                }
            };
            match status.as_str() {
                "succeeded" | "failed" | "cancelled" => {
                    if status == "succeeded" {
                        r.succeeded += 1;
                        durations.push(j.submitted.elapsed().as_secs_f64());
                    } else {
                        r.failed += 1;
                        note(&mut r, format!("job {} ended {status}", j.job_id));
                    }
                    if !keep {
                        delete(&target, &j.automaton_id, &mut r).await;
                    }
                }
                _ => still.push(j),
            }
        }
        active = still;
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    r.unfinished_at_end = active.len() as u64;
    for j in &active {
        // Deleting an automaton cancels its running job; a kept store keeps them queued.
        if !keep {
            delete(&target, &j.automaton_id, &mut r).await;
        }
    }
    if !durations.is_empty() {
        r.mean_seconds = durations.iter().sum::<f64>() / durations.len() as f64;
        r.max_seconds = durations.iter().copied().fold(0.0, f64::max);
    }
    r
}

async fn delete(target: &Target, id: &str, r: &mut JobsBeside) {
    match target.call("DELETE", &format!("/v1/automata/{id}"), None).await {
        Ok((204, _)) => r.deleted += 1,
        Ok((s, v)) => {
            r.control_errors += 1;
            if r.error_samples.len() < 5 {
                r.error_samples.push(format!("DELETE /v1/automata/{id} answered {s}: {v}"));
            }
        }
        Err(e) => {
            r.control_errors += 1;
            if r.error_samples.len() < 5 {
                r.error_samples.push(e);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn job_specs_differ_in_name_and_grid() {
        let base = json!({"name": "acc", "grid": {"points": [36, 51, 51]}});
        let a = job_spec(&base, &[72, 102, 102], 1, 0);
        let b = job_spec(&base, &[72, 102, 102], 1, 5);
        assert_eq!(a["grid"]["points"], json!([72, 102, 102]));
        assert_eq!(b["grid"]["points"], json!([73, 102, 102]));
        assert_ne!(a["name"], b["name"]);
    }
}
