//! Times hycbf's level-set solver on the refinement of one transition of a spec, exactly as
//! `hycbf::synthesis::synthesize` sets it up, for the side-by-side benchmark against
//! hj_reachability (`bench/hj_compare.py`, bench/README.md).
//!
//! Owns: building `l = min(h_q, max(-g, h_q'))` and the warm start `min(h_q, l)` for one transition
//! (local CBFs refined first, untimed, where a mode has `refine_cbf`), timing `--runs` solves of it
//! with convergence stopping forced off (so the step count equals hj_reachability's), and printing
//! one JSON line per run and a summary line. It must not change how the solver or the synthesis
//! work: it only calls them.
//!
//! Usage: `cargo run --release --example solve_bench -- SPEC.json [--transition 0] [--runs 3] [--out DIR]`.
//! With `--out`, DIR receives `refined.npy` (the last run's result), `l.npy`, `initial.npy` and
//! `summary.json`.
//!
//! With `--global`, the computed global CBF's solve instead (`l = min_q c_q`, the Hamiltonian
//! minimised over every mode, `levelset::solve_min_over`), alternated run by run with the same
//! target solved under each mode alone (`levelset::solve`), so the cost per point per stage of the
//! solve over modes reads against the single-mode solve's on the same grid (`--out` then writes
//! the global grid as `refined.npy`, and `l.npy`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::Parser;
use serde_json::json;

use hycbf::levelset::{self, ControlAffine, SolveReport, SolverConfig, StopReason};
use hycbf::sets::min_grids;
use hycbf::spec::Automaton;
use hycbf::ValueGrid;

#[derive(Parser, Debug)]
#[command(about = "Times the level-set refinement of one transition (like-for-like with hj_reachability)")]
struct Args {
    /// The spec (JSON) whose transition is solved.
    spec: PathBuf,
    /// The transition: its index in the spec's `transitions`, or `FROM->TO` by mode names.
    #[arg(long, default_value = "0")]
    transition: String,
    /// How many timed solves to run.
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Folder for refined.npy, l.npy, initial.npy and summary.json.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Time the global CBF's solve over every mode against each mode's solve of the same target.
    #[arg(long)]
    global: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("solve_bench: {message}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> Result<(), String> {
    if args.runs == 0 {
        return Err("--runs must be at least 1".into());
    }
    let text = std::fs::read(&args.spec).map_err(|e| format!("cannot read {}: {e}", args.spec.display()))?;
    let aut = Automaton::from_json(&text).map_err(|e| format!("{}: {e}", args.spec.display()))?;
    if args.global {
        return run_global(args, &aut);
    }
    let k = pick_transition(&aut, &args.transition)?;
    let t = &aut.transitions[k];
    let grid = &aut.grid;
    let (from, to) = (&aut.modes[t.from], &aut.modes[t.to]);
    let stage = format!("{}-{}", from.name, to.name);

    // Local CBFs as synthesis step 1 makes them: the candidate, or its refinement against the
    // mode's constraint (untimed: only the transition's solve is the benchmark).
    let mut prep_seconds = 0.0;
    let mut local = |q: usize| -> Result<Vec<f32>, String> {
        let mode = &aut.modes[q];
        let candidate = grid.sample(|x| mode.cbf.eval(x));
        if !mode.refine_cbf {
            return Ok(candidate);
        }
        let constraint =
            mode.constraint.as_ref().ok_or_else(|| format!("mode `{}` has refine_cbf but no constraint", mode.name))?;
        let c = grid.sample(|x| constraint.eval(x));
        let started = Instant::now();
        let (refined, report) = levelset::solve(grid, mode, &candidate, &c, &aut.solver, &mut |_| true)
            .map_err(|e| format!("refining the local CBF of `{}`: {e}", mode.name))?;
        prep_seconds += started.elapsed().as_secs_f64();
        eprintln!(
            "solve_bench: local CBF of `{}` refined first (untimed): {} steps, {:.2} s",
            mode.name, report.steps, report.seconds
        );
        Ok(refined)
    };
    let h_q = local(t.from)?;
    let h_next = if t.to == t.from { h_q.clone() } else { local(t.to)? };

    // The refinement problem of synthesis step 2.
    let guard = t.guard.sample(grid);
    let l: Vec<f32> = (0..grid.len()).map(|i| h_q[i].min((-guard[i]).max(h_next[i]))).collect();
    let initial = min_grids(&h_q, &l);
    let mut cfg: SolverConfig = aut.solver.clone();
    cfg.stop_on_convergence = false;

    let points = grid.len();
    let rss_before_runs = vm_kib("VmHWM:");
    let mut seconds = Vec::with_capacity(args.runs);
    let mut last: Option<(Vec<f32>, SolveReport)> = None;
    for run in 0..args.runs {
        let load = loadavg();
        let started = Instant::now();
        let (values, report) = levelset::solve(grid, from, &initial, &l, &cfg, &mut |_| true)
            .map_err(|e| format!("solving {stage}: {e}"))?;
        let s = started.elapsed().as_secs_f64();
        seconds.push(s);
        let line = json!({
            "run": run,
            "seconds": s,
            "steps": report.steps,
            "rk_stages": report.rk_stages,
            "dt": report.dt,
            "stop": stop_name(report.stop),
            "residual": report.residual,
            "ns_per_point_per_stage": ns_per_point_stage(s, points, &report),
            "loadavg_before": load,
        });
        println!("{line}");
        last = Some((values, report));
    }
    let (values, report) = last.ok_or("no run was made")?;
    let med = median(&seconds);
    let peak = vm_kib("VmHWM:");
    let grid_bytes = grid.bytes_per_grid();
    let summary = json!({
        "summary": true,
        "spec": args.spec.display().to_string(),
        "name": aut.name,
        "transition": stage,
        "shape": grid.shape(),
        "points": points,
        "accuracy": cfg.accuracy.scheme(),
        "horizon": cfg.horizon,
        "cfl": cfg.cfl,
        "dt": report.dt,
        "steps": report.steps,
        "rk_stages": report.rk_stages,
        "time_reached": report.time_reached,
        "residual_last_second": report.residual,
        "sign_changes_last_second": report.sign_changes_last_second,
        "seconds": seconds,
        "median_seconds": med,
        "ns_per_point_per_stage": ns_per_point_stage(med, points, &report),
        "threads": rayon::current_num_threads(),
        "local_cbf_prep_seconds": prep_seconds,
        "peak_rss_kib": peak,
        "peak_rss_before_runs_kib": rss_before_runs,
        "grid_bytes": grid_bytes,
        "peak_rss_over_grid_bytes": peak.map(|k| k as f64 * 1024.0 / grid_bytes as f64),
        "refined_safe_fraction": values.iter().filter(|v| **v >= 0.0).count() as f64 / points as f64,
        "loadavg_after": loadavg(),
    });
    println!("{summary}");
    if let Some(dir) = &args.out {
        write_outputs(dir, grid.shape(), &values, &l, &initial, &summary)?;
    }
    Ok(())
}

/// `--global`: per run, the solve over every mode, then each mode's solve of the same target.
fn run_global(args: &Args, aut: &Automaton) -> Result<(), String> {
    let grid = &aut.grid;
    let mut l: Option<Vec<f32>> = None;
    for mode in &aut.modes {
        let c = mode.constraint.as_ref().ok_or_else(|| format!("mode `{}` has no constraint", mode.name))?;
        let c = grid.sample(|x| c.eval(x));
        l = Some(match l {
            None => c,
            Some(t) => min_grids(&t, &c),
        });
    }
    let l = l.ok_or("the spec has no modes")?;
    let mut cfg: SolverConfig = aut.solver.clone();
    cfg.stop_on_convergence = false;
    let points = grid.len();
    let all: Vec<&dyn ControlAffine> = aut.modes.iter().map(|m| m as &dyn ControlAffine).collect();
    // The solves: every mode at once, then each alone.
    let mut solves: Vec<(String, Vec<&dyn ControlAffine>)> = vec![("min_over".into(), all.clone())];
    for (q, m) in aut.modes.iter().enumerate() {
        solves.push((format!("mode {}", m.name), vec![all[q]]));
    }
    let mut seconds: Vec<Vec<f64>> = vec![Vec::new(); solves.len()];
    let mut reports: Vec<Option<SolveReport>> = vec![None; solves.len()];
    let mut last_global: Option<Vec<f32>> = None;
    for run in 0..args.runs {
        for (k, (name, dynamics)) in solves.iter().enumerate() {
            let load = loadavg();
            let started = Instant::now();
            let (values, report) = levelset::solve_min_over(grid, dynamics, &l, &l, &cfg, &mut |_| true)
                .map_err(|e| format!("solving {name}: {e}"))?;
            let s = started.elapsed().as_secs_f64();
            seconds[k].push(s);
            println!(
                "{}",
                json!({
                    "run": run, "solve": name, "seconds": s, "steps": report.steps, "rk_stages": report.rk_stages,
                    "dt": report.dt, "ns_per_point_per_stage": ns_per_point_stage(s, points, &report),
                    "safe_fraction": values.iter().filter(|v| **v >= 0.0).count() as f64 / points as f64,
                    "loadavg_before": load,
                })
            );
            if k == 0 {
                last_global = Some(values);
            }
            reports[k] = Some(report);
        }
    }
    let per_solve: Vec<serde_json::Value> = solves
        .iter()
        .zip(&seconds)
        .zip(&reports)
        .map(|(((name, _), secs), report)| {
            let report = report.as_ref().expect("every solve ran");
            let med = median(secs);
            json!({
                "solve": name, "seconds": secs, "median_seconds": med, "steps": report.steps, "dt": report.dt,
                "ns_per_point_per_stage": ns_per_point_stage(med, points, report),
            })
        })
        .collect();
    let single_median =
        median(&per_solve[1..].iter().map(|v| v["ns_per_point_per_stage"].as_f64().unwrap_or(0.0)).collect::<Vec<_>>());
    let global_cost = per_solve[0]["ns_per_point_per_stage"].as_f64().unwrap_or(0.0);
    let summary = json!({
        "summary": true,
        "spec": args.spec.display().to_string(),
        "name": aut.name,
        "global": true,
        "shape": grid.shape(),
        "points": points,
        "modes": aut.modes.len(),
        "accuracy": cfg.accuracy.scheme(),
        "horizon": cfg.horizon,
        "solves": per_solve,
        "min_over_cost_over_single_mode": global_cost / single_median,
        "threads": rayon::current_num_threads(),
        "peak_rss_kib": vm_kib("VmHWM:"),
        "grid_bytes": grid.bytes_per_grid(),
        "loadavg_after": loadavg(),
    });
    println!("{summary}");
    if let (Some(dir), Some(values)) = (&args.out, &last_global) {
        write_outputs(dir, grid.shape(), values, &l, &l, &summary)?;
    }
    Ok(())
}

/// Resolves `--transition`: an index, or `FROM->TO`.
fn pick_transition(aut: &Automaton, which: &str) -> Result<usize, String> {
    let count = aut.transitions.len();
    if count == 0 {
        return Err("the spec has no transitions to refine".into());
    }
    if let Ok(k) = which.parse::<usize>() {
        return if k < count {
            Ok(k)
        } else {
            Err(format!("--transition {k} is out of range: the spec has {count} transitions (0 to {})", count - 1))
        };
    }
    let names: Vec<String> =
        aut.transitions.iter().map(|t| format!("{}->{}", aut.modes[t.from].name, aut.modes[t.to].name)).collect();
    names.iter().position(|n| n == which).ok_or_else(|| {
        format!("--transition `{which}` is neither an index nor one of the spec's transitions: {}", names.join(", "))
    })
}

fn write_outputs(
    dir: &Path,
    shape: &[usize],
    refined: &[f32],
    l: &[f32],
    initial: &[f32],
    summary: &serde_json::Value,
) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    for (name, values) in [("refined.npy", refined), ("l.npy", l), ("initial.npy", initial)] {
        ValueGrid::new(shape.to_vec(), values.to_vec()).write_npy(&dir.join(name)).map_err(|e| e.to_string())?;
    }
    let path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(summary).map_err(|e| e.to_string())?;
    std::fs::write(&path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

fn stop_name(stop: StopReason) -> &'static str {
    match stop {
        StopReason::Converged => "converged",
        StopReason::HorizonReached => "horizon_reached",
    }
}

/// Seconds per grid point per Runge-Kutta stage, in nanoseconds.
fn ns_per_point_stage(seconds: f64, points: usize, report: &SolveReport) -> f64 {
    seconds * 1e9 / (points as f64 * report.steps.max(1) as f64 * report.rk_stages.max(1) as f64)
}

fn median(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// A `Vm...:` field of /proc/self/status in KiB (None where /proc is not there).
fn vm_kib(field: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    line[field.len()..].split_whitespace().next()?.parse().ok()
}

/// The 1, 5 and 15 minute load averages (empty where /proc is not there).
fn loadavg() -> Vec<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).filter_map(|x| x.parse().ok()).collect())
        .unwrap_or_default()
}
