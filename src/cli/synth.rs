//! The commands that run syntheses in this process: `hycbf synth` (one spec, stored as a POST and
//! its job would store it, with a progress bar) and `hycbf demo` (the two case studies end to end).
//!
//! Owns: running a job here, or following it when another process runs it, and the demo's
//! plumbing. It must not compute: `jobs` runs the synthesis, `demo` draws and tabulates.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use super::validate::load_spec;
use super::{open_succeeded, print_json, write_stdout, CliError};
use crate::app::automaton_view;
use crate::jobs::{self, CancelReason, CancelToken, JobOutcome};
use crate::spec::Automaton;
use crate::store::StoreLocation;
use crate::store::{JobStatus, Store, Submission};

async fn print_automaton(store: &Store, id: &str) -> Result<(), CliError> {
    let doc =
        automaton_view(store, id).await?.ok_or_else(|| CliError::Failed(format!("automaton {id} disappeared")))?;
    print_json(&doc)
}

fn progress_bar() -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::with_draw_target(Some(1000), indicatif::ProgressDrawTarget::stderr());
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:40} {percent:>3}% {msg}")
    {
        bar.set_style(style);
    }
    bar.enable_steady_tick(Duration::from_millis(200));
    bar
}

pub(super) async fn synth(db: &StoreLocation, spec: &Path) -> Result<(), CliError> {
    let aut = load_spec(spec)?;
    synth_automaton(db, &aut, true).await.map(|_| ())
}

/// Runs (or finds) the synthesis of `aut` in the store, as a POST and its job would; prints the
/// automaton's JSON when `print` is set. Returns the automaton id.
async fn synth_automaton(db: &StoreLocation, aut: &Automaton, print: bool) -> Result<String, CliError> {
    let store = Store::open(db).await?;
    let submission = store.submit(&aut.doc).await?;
    let id = submission.job().automaton_id.clone();
    let job_id = submission.job().id.clone();
    if let Submission::Existing(j) = &submission {
        if j.status == JobStatus::Succeeded {
            eprintln!("automaton {id} is stored and synthesised already; nothing to compute");
            if print {
                print_automaton(&store, &id).await?;
            }
            store.close().await;
            return Ok(id);
        }
    }
    let bar = progress_bar();
    let outcome = match store.claim_job(&job_id).await? {
        Some(claimed) => {
            let token = CancelToken::new();
            let observer_bar = bar.clone();
            let observer: jobs::ProgressObserver = Arc::new(move |p| {
                observer_bar.set_position((p.fraction.clamp(0.0, 1.0) * 1000.0) as u64);
                observer_bar.set_message(p.stage.clone());
            });
            let synthesizer = jobs::default_synthesizer();
            let run = jobs::execute(
                &store,
                &claimed,
                token.clone(),
                &synthesizer,
                None,
                Duration::from_secs(1),
                Some(observer),
            );
            tokio::pin!(run);
            tokio::select! {
                r = &mut run => r?,
                _ = tokio::signal::ctrl_c() => {
                    token.cancel(CancelReason::Shutdown);
                    bar.set_message("interrupted: putting the job back in the queue");
                    run.await?
                }
            }
        }
        None => {
            // Another process runs it (a server's worker, another `hycbf synth`): follow it.
            bar.set_message("running in another process");
            loop {
                let j =
                    store.job(&job_id).await?.ok_or_else(|| CliError::Failed(format!("job {job_id} disappeared")))?;
                bar.set_position((j.fraction.clamp(0.0, 1.0) * 1000.0) as u64);
                if let Some(stage) = &j.stage {
                    bar.set_message(format!("{stage} (in another process)"));
                }
                match j.status {
                    JobStatus::Succeeded => break JobOutcome::Succeeded,
                    JobStatus::Failed => break JobOutcome::Failed(j.error.unwrap_or_default()),
                    JobStatus::Cancelled => break JobOutcome::Cancelled,
                    JobStatus::Queued | JobStatus::Running => {}
                }
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
        }
    };
    bar.finish_and_clear();
    let result = match outcome {
        JobOutcome::Succeeded if print => print_automaton(&store, &id).await,
        JobOutcome::Succeeded => Ok(()),
        JobOutcome::Failed(msg) => Err(CliError::Failed(msg)),
        JobOutcome::Cancelled => Err(CliError::Failed(format!("job {job_id} was cancelled"))),
        JobOutcome::Requeued => Err(CliError::Failed(format!(
            "interrupted; job {job_id} is queued again (a server on this database, or `hycbf synth`, resumes it)"
        ))),
        JobOutcome::Gone => Err(CliError::Failed(format!("automaton {id} was deleted while it was computed"))),
    };
    store.close().await;
    result.map(|_| id)
}

/// `hycbf demo`: both case studies synthesised into (or found in) the store, then simulated.
pub(super) async fn demo(db: &StoreLocation, out: &Path) -> Result<(), CliError> {
    let mut stored = Vec::new();
    for spec in [crate::demo::ACC_SPEC, crate::demo::DUBINS_SPEC] {
        let aut = Automaton::from_json(spec.as_bytes()).map_err(|e| CliError::Failed(e.to_string()))?;
        eprintln!("synthesising {} ({} grid points) into {}", aut.name, aut.grid.len(), db);
        let id = synth_automaton(db, &aut, false).await?;
        let store = open_succeeded(db, &id).await?;
        let (_, grids, report) = store
            .stored_synthesis(&id)
            .await?
            .ok_or_else(|| CliError::Failed(format!("automaton {id} has no synthesis")))?;
        store.close().await;
        let synthesis = crate::store::decode_synthesis(&aut, &id, &grids, &report)?;
        stored.push((aut.id(), synthesis));
    }
    let mut obtain = |aut: &Automaton| {
        let id = aut.id();
        stored
            .iter()
            .position(|(i, _)| *i == id)
            .map(|k| stored[k].1.clone())
            .ok_or_else(|| format!("{id} was not synthesised"))
    };
    let text = tokio::task::block_in_place(|| crate::demo::run_with(&mut obtain, out)).map_err(CliError::Failed)?;
    write_stdout(&text)?;
    Ok(())
}
