//! The commands that run syntheses in this process: `hycbf synth` (one spec, stored as a POST and
//! its job would store it, its progress on standard error) and `hycbf demo` (the case studies end
//! to end, narrated).
//!
//! Owns: running a job here, or following it when another process runs it, and the demo's
//! plumbing and narration (what it does, where things went). It must not compute: `jobs` runs the
//! synthesis, `demo` simulates, draws and tabulates, `progress` shows how far a job is.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use super::progress::Progress;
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

pub(super) async fn synth(db: &StoreLocation, spec: &Path) -> Result<(), CliError> {
    let aut = load_spec(spec)?;
    let label = aut.name.clone();
    synth_automaton(db, &aut, &label, true).await.map(|_| ())
}

/// Runs (or finds) the synthesis of `aut` in the store, as a POST and its job would, its progress
/// shown as `label`; prints the automaton's JSON when `print` is set. Returns the automaton id.
async fn synth_automaton(db: &StoreLocation, aut: &Automaton, label: &str, print: bool) -> Result<String, CliError> {
    let store = Store::open(db).await?;
    let submission = store.submit(&aut.doc).await?;
    let id = submission.job().automaton_id.clone();
    let job_id = submission.job().id.clone();
    if let Submission::Existing(j) = &submission {
        if j.status == JobStatus::Succeeded {
            eprintln!("{label}: automaton {id} is stored and synthesised already; nothing to compute");
            if print {
                print_automaton(&store, &id).await?;
            }
            store.close().await;
            return Ok(id);
        }
    }
    let progress = Arc::new(Progress::start(label));
    let outcome = match store.claim_job(&job_id).await? {
        Some(claimed) => {
            let token = CancelToken::new();
            let observer_progress = progress.clone();
            let observer: jobs::ProgressObserver = Arc::new(move |p| observer_progress.update(p.fraction, &p.stage));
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
                    progress.update(0.0, "interrupted: putting the job back in the queue");
                    run.await?
                }
            }
        }
        None => {
            // Another process runs it (a server's worker, another `hycbf synth`): follow it.
            progress.update(0.0, "running in another process");
            loop {
                let j =
                    store.job(&job_id).await?.ok_or_else(|| CliError::Failed(format!("job {job_id} disappeared")))?;
                let stage = j.stage.as_deref().map(|s| format!("{s} (in another process)"));
                progress.update(j.fraction, stage.as_deref().unwrap_or("running in another process"));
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
    let said = match &outcome {
        JobOutcome::Succeeded => "succeeded".to_string(),
        JobOutcome::Failed(_) => "failed".into(),
        JobOutcome::Cancelled => "cancelled".into(),
        JobOutcome::Requeued => "interrupted, queued again".into(),
        JobOutcome::Gone => "deleted while it ran".into(),
    };
    if let Ok(p) = Arc::try_unwrap(progress) {
        p.finish(&said);
    }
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

/// `hycbf demo`: every case study synthesised into (or found in) the store, then simulated, its
/// table, reports and figures written; each step says what it does on standard error.
pub(super) async fn demo(db: &StoreLocation, out: &Path) -> Result<(), CliError> {
    let cases = crate::demo::CASES;
    eprintln!(
        "hycbf demo: {} case studies of switch-aware CBFs, each synthesised into {} (kept: a second run \
         computes nothing), then driven by three controllers; the table goes to standard output, the \
         figures and reports to {}/",
        cases.len(),
        db,
        out.display()
    );
    let mut stored = Vec::new();
    for (k, case) in cases.iter().enumerate() {
        let aut = case.automaton().map_err(|e| CliError::Failed(e.to_string()))?;
        eprintln!(
            "[{}/{}] {}: {} ({} grid points)",
            k + 1,
            cases.len(),
            aut.name,
            case.title,
            crate::human::thousands(aut.grid.len() as u128)
        );
        let id = synth_automaton(db, &aut, &format!("[{}/{}] {}", k + 1, cases.len(), aut.name), false).await?;
        let store = open_succeeded(db, &id).await?;
        let (_, grids, report) = store
            .stored_synthesis(&id)
            .await?
            .ok_or_else(|| CliError::Failed(format!("automaton {id} has no synthesis")))?;
        store.close().await;
        let synthesis = crate::store::decode_synthesis(&aut, &id, &grids, &report)?;
        stored.push((aut.id(), aut.name.clone(), synthesis));
    }
    eprintln!(
        "simulating the switch-aware, switch-unaware and global controllers on each scenario, drawing the figures"
    );
    let mut obtain = |aut: &Automaton| {
        let id = aut.id();
        stored
            .iter()
            .position(|(i, _, _)| *i == id)
            .map(|k| stored[k].2.clone())
            .ok_or_else(|| format!("{id} was not synthesised"))
    };
    let mut text = tokio::task::block_in_place(|| crate::demo::run_with(&mut obtain, out)).map_err(CliError::Failed)?;
    text.push_str(&format!("The automata are stored in {}:\n", db));
    for (id, name, _) in &stored {
        text.push_str(&format!("  {name}: {id}\n"));
    }
    text.push_str(&format!(
        "`hycbf --db {db} serve` shows them in the dashboard (http://127.0.0.1:8080/) and answers /filter; \
         `hycbf --db {db} export ID DIR` writes their grids.\n",
        db = db
    ));
    write_stdout(&text)?;
    Ok(())
}
