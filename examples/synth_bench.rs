//! Times whole syntheses (every solve) of a spec as a job runs them, through the store's solve
//! cache and checkpoints on a temporary SQLite file: cold, after a one-guard edit, and resumed
//! after an interruption, for `bench/synth_compare.py` (bench/README.md).
//!
//! Owns: the three scenarios and their measurement. Cold: a fresh store, the spec's job run to
//! success. Edit: on that store, the spec with one transition's guard moved (`--edit`), run to
//! success (what is reused comes from the cold run). Resumed: a fresh store, the job stopped once
//! it has run for `--stop-at` of the cold run's time (cancelled without a last checkpoint, so that
//! what is lost is what a SIGKILL loses: the steps after the last checkpoint), then claimed again
//! and run to success; its grids are compared with the cold run's, bit for bit. With `--solves DIR` every
//! solve's starting values and target are written (`solve-K.initial.npy`, `solve-K.target.npy`,
//! `solves.json`) so that another solver can run the same solves. It must not change how the
//! synthesis, the jobs or the store work: it only calls them.
//!
//! Usage: `cargo run --release --example synth_bench -- SPEC.json [--runs 3]
//! [--edit 0:'p - 101'] [--stop-at 0.6] [--checkpoint-secs 10] [--solves DIR]`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use clap::Parser;
use serde_json::{json, Value};

use hycbf::jobs::{self, CancelReason, CancelToken, JobOutcome};
use hycbf::levelset::{Progress, SolveError, SolveReport};
use hycbf::spec::Automaton;
use hycbf::store::Store;
use hycbf::synthesis::reuse::{Direct, SolveInputs, SolveRunner};
use hycbf::synthesis::SynthesisReport;
use hycbf::ValueGrid;

#[derive(Parser, Debug)]
#[command(about = "Times whole syntheses: cold, after a one-guard edit, resumed after an interruption")]
struct Args {
    /// The spec (JSON).
    spec: PathBuf,
    /// Repetitions of each scenario.
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// The edit: `K:GUARD`, transition K's guard replaced by the expression GUARD.
    #[arg(long)]
    edit: Option<String>,
    /// When the resumed scenario stops its first attempt, as a fraction of the cold run's time.
    #[arg(long, default_value_t = 0.6)]
    stop_at: f64,
    /// The checkpoint interval of every scenario, seconds.
    #[arg(long, default_value_t = 10.0)]
    checkpoint_secs: f64,
    /// Writes every solve's inputs to this folder (one synthesis, untimed) and exits.
    #[arg(long)]
    solves: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().expect("a runtime");
    match rt.block_on(run(&args)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("synth_bench: {message}");
            ExitCode::FAILURE
        }
    }
}

async fn run(args: &Args) -> Result<(), String> {
    let text = std::fs::read(&args.spec).map_err(|e| format!("cannot read {}: {e}", args.spec.display()))?;
    let spec: Value = serde_json::from_slice(&text).map_err(|e| e.to_string())?;
    let aut = Automaton::from_json(&text).map_err(|e| format!("{}: {e}", args.spec.display()))?;
    if let Some(dir) = &args.solves {
        return write_solves(&aut, dir);
    }
    let edited = match &args.edit {
        Some(e) => Some(edit(&spec, e)?),
        None => None,
    };
    let every = Duration::from_secs_f64(args.checkpoint_secs);
    let base = std::env::temp_dir().join(format!("hycbf-synth-bench-{}", std::process::id()));
    for run in 0..args.runs {
        let dir = base.join(format!("run-{run}"));
        std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
        // Cold, then the edit on the same store.
        let store = Store::open(dir.join("cold.db")).await.map_err(|e| e.to_string())?;
        let cold = job(&store, &spec, every, None).await?;
        line(run, "cold", &cold);
        if let Some(edited) = &edited {
            let edit = job(&store, edited, every, None).await?;
            line(run, "edit", &edit);
        }
        let cold_grids = store.grids(&cold.automaton_id).await.map_err(|e| e.to_string())?;
        store.close().await;
        // Resumed: a fresh store, stopped past `stop_at`, then run again.
        let store = Store::open(dir.join("resume.db")).await.map_err(|e| e.to_string())?;
        let stop_after = Duration::from_secs_f64(args.stop_at * cold.seconds);
        let first = job(&store, &spec, every, Some(stop_after)).await?;
        line(run, "stopped", &first);
        let resumed = job(&store, &spec, every, None).await?;
        let grids = store.grids(&resumed.automaton_id).await.map_err(|e| e.to_string())?;
        let identical = grids.len() == cold_grids.len()
            && grids.iter().zip(&cold_grids).all(|(a, b)| a.meta.checksum == b.meta.checksum);
        let mut r = line_json(run, "resumed", &resumed);
        r["identical_grids_to_cold"] = json!(identical);
        println!("{r}");
        store.close().await;
        let _ = std::fs::remove_dir_all(&dir);
    }
    let _ = std::fs::remove_dir_all(&base);
    Ok(())
}

/// What one job did.
struct Measured {
    automaton_id: String,
    seconds: f64,
    outcome: JobOutcome,
    report: Option<SynthesisReport>,
}

/// Submits `spec` (or finds it) and runs its job to its end; with `stop_after`, cancels it (as a
/// shutdown does: the job is queued again) once it has run that long.
async fn job(store: &Store, spec: &Value, every: Duration, stop_after: Option<Duration>) -> Result<Measured, String> {
    let aut = Automaton::from_json(&serde_json::to_vec(spec).unwrap()).map_err(|e| e.to_string())?;
    let submitted = store.submit(&aut.doc).await.map_err(|e| e.to_string())?;
    let job = submitted.job().clone();
    let Some(claimed) = store.claim_job(&job.id).await.map_err(|e| e.to_string())? else {
        // The stopped attempt finished before its stop came: nothing is left to run.
        return Ok(Measured {
            automaton_id: job.automaton_id,
            seconds: 0.0,
            outcome: JobOutcome::Succeeded,
            report: None,
        });
    };
    let token = CancelToken::new();
    let started = Instant::now();
    let observer: Option<jobs::ProgressObserver> = stop_after.map(|after| {
        let token = token.clone();
        let f: jobs::ProgressObserver = Arc::new(move |_| {
            if started.elapsed() >= after {
                token.cancel(CancelReason::Shutdown);
            }
        });
        f
    });
    let synth = jobs::default_synthesizer();
    let outcome =
        jobs::execute_checkpointed(store, &claimed, token, &synth, None, Duration::from_secs(1), observer, every)
            .await
            .map_err(|e| e.to_string())?;
    let seconds = started.elapsed().as_secs_f64();
    let report = match store.report(&job.automaton_id).await.map_err(|e| e.to_string())? {
        Some(text) => Some(serde_json::from_str(&text).map_err(|e| e.to_string())?),
        None => None,
    };
    // Let the last checkpoint's write land before the next attempt reads it.
    tokio::time::sleep(Duration::from_millis(200)).await;
    Ok(Measured { automaton_id: job.automaton_id, seconds, outcome, report })
}

fn line_json(run: usize, scenario: &str, m: &Measured) -> Value {
    let solves: Vec<Value> = m
        .report
        .iter()
        .flat_map(|r| {
            let modes = r.modes.iter().filter_map(|q| q.refinement.as_ref().map(|s| (q.name.clone(), s.clone())));
            let transitions = r.transitions.iter().map(|t| (format!("{}-{}", t.from, t.to), t.solve.clone()));
            modes.chain(transitions).collect::<Vec<_>>()
        })
        .map(|(name, s)| {
            json!({"solve": name, "seconds": s.seconds, "steps": s.steps, "cell_updates": s.cell_updates,
                   "reused": s.reused, "resumed": s.resumed, "stop": s.stop})
        })
        .collect();
    json!({
        "run": run,
        "scenario": scenario,
        "seconds": m.seconds,
        "outcome": m.outcome.label(),
        "synthesis_seconds": m.report.as_ref().map(|r| r.seconds),
        "theorem2_holds": m.report.as_ref().map(|r| r.theorem2.holds),
        "solves": solves,
    })
}

fn line(run: usize, scenario: &str, m: &Measured) {
    println!("{}", line_json(run, scenario, m));
}

/// `K:GUARD`: transition K's guard replaced.
fn edit(spec: &Value, e: &str) -> Result<Value, String> {
    let (k, guard) = e.split_once(':').ok_or("--edit takes K:GUARD")?;
    let k: usize = k.parse().map_err(|_| format!("--edit: `{k}` is not a transition index"))?;
    let mut v = spec.clone();
    let t = v["transitions"].get_mut(k).ok_or(format!("--edit: the spec has no transition {k}"))?;
    t["guard"] = json!(guard);
    Ok(v)
}

/// One solve as recorded: its mode, starting values, target and report.
type Recorded = (String, Vec<f32>, Vec<f32>, SolveReport);

/// Records every solve's inputs while running the synthesis with them.
struct Recorder {
    solves: Mutex<Vec<Recorded>>,
}

impl SolveRunner for Recorder {
    fn run(
        &self,
        s: &SolveInputs,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> Result<(Vec<f32>, SolveReport), SolveError> {
        let out = Direct.run(s, on_progress)?;
        let mode = s.mode.name.clone();
        self.solves.lock().unwrap().push((mode, s.initial.to_vec(), s.target.to_vec(), out.1.clone()));
        Ok(out)
    }
}

fn write_solves(aut: &Automaton, dir: &Path) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let rec = Recorder { solves: Mutex::new(Vec::new()) };
    let started = Instant::now();
    hycbf::synthesis::synthesize_with(aut, &rec, &|_| {}, &AtomicBool::new(false)).map_err(|e| e.to_string())?;
    let seconds = started.elapsed().as_secs_f64();
    let shape = aut.grid.shape().to_vec();
    let mut list = Vec::new();
    for (k, (mode, initial, target, report)) in rec.solves.into_inner().unwrap().into_iter().enumerate() {
        for (what, values) in [("initial", &initial), ("target", &target)] {
            let path = dir.join(format!("solve-{k}.{what}.npy"));
            ValueGrid::new(shape.clone(), values.clone()).write_npy(&path).map_err(|e| e.to_string())?;
        }
        list.push(json!({"solve": k, "mode": mode, "steps": report.steps, "seconds": report.seconds,
                         "stop": format!("{:?}", report.stop), "time_reached": report.time_reached}));
    }
    let summary = json!({"synthesis_seconds": seconds, "solves": list, "reserve": hycbf::synthesis::reserve::RESERVE});
    std::fs::write(dir.join("solves.json"), serde_json::to_string_pretty(&summary).unwrap())
        .map_err(|e| e.to_string())?;
    println!("{summary}");
    Ok(())
}
