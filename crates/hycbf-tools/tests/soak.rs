//! `hycbf-tools soak` end to end, short: the tool starts its own child server (the `hycbf` binary
//! beside it, dev profile, a small ACC grid), or soaks one given by `--url`; the JSON summary must
//! hold the windows, the memory samples and no errors, and an impossible check must fail the run.
//! Nothing here times latency: the p99 check's outcome on this machine is only required to agree
//! with the exit code.
//!
//! The workspace's `cargo test` builds `hycbf` beside `hycbf-tools`; testing this package alone
//! needs `cargo build --bin hycbf` first.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use hycbf_testkit::fixtures::{small_acc, write_json};
use hycbf_testkit::server::{Serve, Stderr};
use serde_json::Value;

const TOOLS: &str = env!("CARGO_BIN_EXE_hycbf-tools");

/// The `hycbf` binary in the same target directory as `hycbf-tools`.
fn hycbf_bin() -> PathBuf {
    let bin = Path::new(TOOLS).with_file_name(format!("hycbf{}", std::env::consts::EXE_SUFFIX));
    assert!(bin.is_file(), "no {} beside hycbf-tools: build it with `cargo build --bin hycbf`", bin.display());
    bin
}

/// The ACC example on a 16 x 21 x 21 grid with a 5 s horizon, written to `dir`.
fn small_acc_file(dir: &Path, name: &str) -> PathBuf {
    write_json(dir, &format!("{name}.json"), &small_acc(name))
}

/// A short soak: 2 s idle, 4 s of soak in 1 s windows, memory every 0.5 s, jobs on a half grid.
fn soak(spec: &Path, json_out: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<String> = vec![
        "soak".into(),
        "--spec".into(),
        spec.display().to_string(),
        "--connections".into(),
        "2".into(),
        "--idle-seconds".into(),
        "2".into(),
        "--seconds".into(),
        "4".into(),
        "--window-seconds".into(),
        "1".into(),
        "--sample-seconds".into(),
        "0.5".into(),
        "--warmup-seconds".into(),
        "1".into(),
        "--jobs-beside".into(),
        "1".into(),
        "--job-scale".into(),
        "0.5".into(),
        "--json".into(),
        json_out.display().to_string(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    hycbf_bin();
    Command::new(TOOLS)
        .args(&args)
        .env_remove("HYCBF_SOAK_URL")
        .env_remove("HYCBF_SOAK_API_KEY")
        .env_remove("HYCBF_BIN")
        .env("HYCBF_LOG", "warn")
        .output()
        .expect("the hycbf-tools binary runs")
}

fn summary(path: &Path, out: &Output) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| {
        panic!(
            "no JSON summary at {} ({e}); stdout:\n{}\nstderr:\n{}",
            path.display(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    serde_json::from_str(&text).unwrap()
}

fn check<'a>(s: &'a Value, name: &str) -> &'a Value {
    s["checks"].as_array().unwrap().iter().find(|c| c["name"] == name).unwrap_or_else(|| panic!("no {name} check"))
}

#[test]
fn a_short_soak_against_its_own_server_reports_windows_memory_and_no_errors() {
    let dir = tempfile::tempdir().unwrap();
    let spec = small_acc_file(dir.path(), "soak-own");
    let json_path = dir.path().join("summary.json");
    let out = soak(&spec, &json_path, &[]);
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let s = summary(&json_path, &out);

    assert_eq!(s["child_server"], true);
    assert!(stdout.contains("runs on the same cores as the server"), "{stdout}");
    // Four 1 s windows, each with answered requests and no errors.
    let windows = s["windows"].as_array().unwrap();
    assert_eq!(windows.len(), 4, "{windows:?}");
    for w in windows {
        assert!(w["requests"].as_u64().unwrap() > 0, "{w}");
        assert_eq!(w["errors"], 0, "{w}");
        assert!(w["p99_ms"].as_f64().unwrap() >= w["p50_ms"].as_f64().unwrap(), "{w}");
    }
    let window_requests: u64 = windows.iter().map(|w| w["requests"].as_u64().unwrap()).sum();
    assert_eq!(window_requests, s["soak"]["requests"].as_u64().unwrap(), "the windows partition the soak");
    assert!(s["idle"]["requests"].as_u64().unwrap() > 0);
    assert_eq!(s["idle"]["errors"], 0);
    assert_eq!(s["soak"]["errors"], 0);

    // Memory sampled from /metrics through the soak, from its start to its end.
    let soak_samples: Vec<&Value> =
        s["samples"].as_array().unwrap().iter().filter(|x| x["t_s"].as_f64().unwrap() >= 0.0).collect();
    assert!(soak_samples.len() >= 5, "{soak_samples:?}");
    for x in &soak_samples {
        assert!(x["rss_bytes"].as_u64().unwrap() > 1 << 20, "{x}");
        assert!(x["open_fds"].as_u64().unwrap() > 0, "{x}");
    }
    let m = &s["memory"];
    assert!(m["end_t_s"].as_f64().unwrap() >= 3.5, "the last sample is at the soak's end: {m}");
    assert!(m["max_bytes"].as_u64().unwrap() >= m["end_bytes"].as_u64().unwrap());
    assert!(m["start_t_s"].as_f64().unwrap() >= 1.0, "the memory check starts after the warm-up: {m}");

    // Jobs beside the load: submitted, none failed, every one deleted at the end.
    let jobs = &s["jobs_beside"];
    assert!(jobs["submitted"].as_u64().unwrap() >= 1, "{jobs}");
    assert_eq!(jobs["failed"], 0, "{jobs}");
    assert_eq!(jobs["control_errors"], 0, "{jobs}");
    assert_eq!(jobs["deleted"], jobs["submitted"], "{jobs}");
    assert_eq!(check(&s, "errors")["passed"], true);

    // The exit code agrees with the verdict, whatever this machine's latencies were.
    let passed = s["checks"].as_array().unwrap().iter().all(|c| c["passed"] == true);
    assert_eq!(s["verdict"], if passed { "pass" } else { "fail" });
    assert_eq!(out.status.success(), passed, "{stdout}");
    assert!(stdout.contains(if passed { "verdict: PASS" } else { "verdict: FAIL" }), "{stdout}");

    // The child server was stopped: nothing answers on its address any more.
    let addr = s["server"].as_str().unwrap().trim_start_matches("http://").to_string();
    assert!(std::net::TcpStream::connect_timeout(&addr.parse().unwrap(), Duration::from_secs(1)).is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_report_process_memory_and_an_impossible_check_fails_a_soak_by_url() {
    let dir = tempfile::tempdir().unwrap();
    // A `hycbf serve` child on a temporary database and a random port, killed when dropped.
    let server = Serve::new(hycbf_bin())
        .args(["--log", "warn"])
        .env_remove("HYCBF_API_KEYS")
        .env_remove("HYCBF_API_KEYS_FILE")
        .stderr(Stderr::Inherit)
        .spawn()
        .unwrap();
    let text = reqwest::get(format!("http://{}/metrics", server.addr())).await.unwrap().text().await.unwrap();
    let gauge = |name: &str| -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{name} ")).map(|v| v.parse::<f64>().unwrap()))
            .unwrap_or_else(|| panic!("no {name} in /metrics:\n{text}"))
    };
    assert!(text.contains("# TYPE process_resident_memory_bytes gauge"), "{text}");
    let rss = gauge("process_resident_memory_bytes");
    assert!(rss > (1u64 << 20) as f64 && rss < (64u64 << 30) as f64, "a plausible resident size: {rss}");
    assert_eq!(rss.fract(), 0.0, "whole bytes: {rss}");
    assert!(gauge("process_open_fds") >= 3.0, "stdin, stdout, stderr and more");

    // The same soak by --url, with a p99 factor of zero: no latency can pass it.
    let spec = small_acc_file(dir.path(), "soak-url");
    let json_path = dir.path().join("summary.json");
    let url = format!("http://{}", server.addr());
    let out = tokio::task::spawn_blocking({
        let (spec, json_path) = (spec.clone(), json_path.clone());
        move || soak(&spec, &json_path, &["--url", &url, "--p99-factor", "0", "--keep-jobs"])
    })
    .await
    .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let s = summary(&json_path, &out);
    assert_eq!(s["child_server"], false);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("FAIL p99"), "{stdout}");
    assert!(stdout.contains("verdict: FAIL"), "{stdout}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("failed its p99"), "{:?}", out.stderr);
    assert_eq!(s["verdict"], "fail");
    assert_eq!(check(&s, "p99")["passed"], false);
    assert_eq!(check(&s, "errors")["passed"], true, "{}", check(&s, "errors"));
    // --keep-jobs: nothing was deleted, and the server still answers after the soak.
    assert_eq!(s["jobs_beside"]["deleted"], 0);
    let health = reqwest::get(format!("http://{}/healthz", server.addr())).await.unwrap();
    assert_eq!(health.status(), 200);
}
