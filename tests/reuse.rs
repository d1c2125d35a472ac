//! Reuse and resumption (docs/contract.md, "Reuse and resumption"): a solve resumed from any
//! checkpoint returns the bits of an uninterrupted one; a synthesis takes the solves it shares
//! with an earlier one (of another automaton too) from the store and computes only what changed
//! (one moved guard: that transition alone); a job interrupted mid-solve resumes from its
//! checkpoint with the same grids; deleting an automaton keeps the solves others use and frees
//! the rest, on SQLite and on PostgreSQL.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Duration;

use hycbf::jobs::{self, CancelReason, CancelToken, JobOutcome};
use hycbf::levelset::{self, Checkpoint, CheckpointView, Checkpointer, SolveReport};
use hycbf::spec::Automaton;
use hycbf::store::PackedBytes;
use hycbf::synthesis::reuse::{Reusing, SolveKey, SolveStore};
use hycbf::synthesis::{synthesize, synthesize_with, Synthesis, SynthesisReport};
use hycbf_testkit::db::TestDb;
use hycbf_testkit::fixtures::acc;
use serde_json::{json, Value};

/// The ACC example on a small grid with both local CBFs refined and a second transition back
/// from ice to dry, under the paper's semantics, so that a synthesis has two local refinements and
/// two transition solves (chained semantics would add rounds over the cycle, each a solve of its
/// own inputs).
fn two_way(name: &str, back_guard: &str) -> Value {
    let mut v = acc(name, [16, 21, 21], 5);
    v["semantics"] = json!("paper");
    for m in v["modes"].as_array_mut().unwrap() {
        m["refine_cbf"] = json!(true);
    }
    v["transitions"] = json!([
        {"from": "dry", "to": "ice", "guard": "p - 100"},
        {"from": "ice", "to": "dry", "guard": back_guard},
    ]);
    v
}

fn automaton(v: &Value) -> Automaton {
    Automaton::from_json(&serde_json::to_vec(v).unwrap()).unwrap()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Every grid of two syntheses, bit for bit.
fn assert_same_grids(aut: &Automaton, a: &Synthesis, b: &Synthesis) {
    let (ga, gb) = (a.named_grids(aut), b.named_grids(aut));
    assert_eq!(ga.len(), gb.len());
    for ((ka, va), (kb, vb)) in ga.iter().zip(&gb) {
        assert_eq!(ka, kb);
        assert!(bits(va) == bits(vb), "grid {} differs", ka.file_stem());
    }
}

/// The solves of a report: each mode's refinement, then each transition's.
fn solves(r: &SynthesisReport) -> Vec<(String, bool, Option<levelset::Resumed>, usize)> {
    let mut out = Vec::new();
    for m in &r.modes {
        if let Some(s) = &m.refinement {
            out.push((m.name.clone(), s.reused, s.resumed, s.steps));
        }
    }
    for t in &r.transitions {
        out.push((format!("{}-{}", t.from, t.to), t.solve.reused, t.solve.resumed, t.solve.steps));
    }
    out
}

/// A `SolveStore` in memory that counts what it is asked.
#[derive(Default)]
struct Memory {
    finished: Mutex<HashMap<SolveKey, (Vec<f32>, SolveReport)>>,
    checkpoints: Mutex<HashMap<SolveKey, Checkpoint>>,
    kept: AtomicUsize,
    saved: AtomicUsize,
}

impl SolveStore for &Memory {
    fn finished(&self, key: &SolveKey, points: usize) -> Option<(Vec<f32>, SolveReport)> {
        self.finished.lock().unwrap().get(key).filter(|(v, _)| v.len() == points).cloned()
    }
    fn keep(&self, key: &SolveKey, values: &[f32], report: &SolveReport) {
        self.kept.fetch_add(1, Ordering::SeqCst);
        self.finished.lock().unwrap().insert(*key, (values.to_vec(), report.clone()));
        self.checkpoints.lock().unwrap().remove(key);
    }
    fn checkpoint(&self, key: &SolveKey, points: usize) -> Option<Checkpoint> {
        // Through the byte encoding, as a store keeps it.
        let bytes = self.checkpoints.lock().unwrap().get(key)?.view().encode();
        Some(Checkpoint::decode(&bytes, points).unwrap())
    }
    fn save_checkpoint(&self, key: &SolveKey, state: CheckpointView<'_>) {
        self.saved.fetch_add(1, Ordering::SeqCst);
        self.checkpoints.lock().unwrap().insert(*key, state.to_owned());
    }
    fn checkpoint_interval(&self) -> Duration {
        Duration::ZERO
    }
}

/// Keeps every checkpoint offered.
struct Every(Vec<Checkpoint>);

impl Checkpointer for Every {
    fn due(&mut self) -> bool {
        true
    }
    fn save(&mut self, state: CheckpointView<'_>) {
        self.0.push(state.to_owned());
    }
}

/// The report with what may differ between an uninterrupted and a resumed solve cleared.
fn comparable(r: &SolveReport) -> SolveReport {
    SolveReport { seconds: 0.0, resumed: None, ..r.clone() }
}

#[test]
fn a_solve_resumed_from_any_checkpoint_returns_the_bits_of_an_uninterrupted_one() {
    for stop_on_convergence in [true, false] {
        let mut v = acc("resume", [16, 21, 21], 12);
        v["solver"]["stop_on_convergence"] = json!(stop_on_convergence);
        let aut = automaton(&v);
        let mode = &aut.modes[0];
        let initial = aut.grid.sample(|x| mode.cbf.eval(x));
        let target = aut.grid.sample(|x| mode.constraint.as_ref().unwrap().eval(x));
        let mut every = Every(Vec::new());
        let (full, report) =
            levelset::solve_resumable(&aut.grid, mode, &initial, &target, &aut.solver, None, &mut every, &mut |_| true)
                .unwrap();
        assert!(report.resumed.is_none());
        assert_eq!(report.cell_updates, (report.steps * report.rk_stages * aut.grid.len()) as u64);
        assert_eq!(every.0.len(), report.steps - 1, "one checkpoint after every step but the last");
        if stop_on_convergence {
            assert_eq!(report.stop, levelset::StopReason::Converged, "{report:?}");
        }
        // Between checks the monitor's snapshot is not the values: the checkpoint must carry it.
        assert!(every.0.iter().any(|c| bits(&c.snapshot) != bits(&c.values)));
        let n = every.0.len();
        for at in [0, 1, n / 3, n / 2, n - 2, n - 1] {
            let cp = Checkpoint::decode(&every.0[at].view().encode(), aut.grid.len()).unwrap();
            let (resumed, r) = levelset::solve_resumable(
                &aut.grid,
                mode,
                &initial,
                &target,
                &aut.solver,
                Some(&cp),
                &mut levelset::NoCheckpoints,
                &mut |_| true,
            )
            .unwrap();
            assert!(bits(&resumed) == bits(&full), "resumed at step {}: values differ", cp.step);
            assert_eq!(comparable(&r), comparable(&report), "resumed at step {}", cp.step);
            assert_eq!(r.resumed, Some(levelset::Resumed { step: cp.step, time: cp.time }));
        }
        // A checkpoint of another solve (another time step) is not used.
        let mut foreign = every.0[n / 2].clone();
        foreign.dt *= 1.5;
        let (fresh, r) = levelset::solve_resumable(
            &aut.grid,
            mode,
            &initial,
            &target,
            &aut.solver,
            Some(&foreign),
            &mut levelset::NoCheckpoints,
            &mut |_| true,
        )
        .unwrap();
        assert!(r.resumed.is_none() && bits(&fresh) == bits(&full));
    }
}

#[test]
fn a_second_synthesis_reuses_every_shared_solve_and_a_moved_guard_recomputes_only_its_transition() {
    let cancel = AtomicBool::new(false);
    let memory = Memory::default();
    let runner = Reusing(&memory);
    let a = automaton(&two_way("reuse-a", "20 - p"));
    let cold = synthesize(&a, &|_| {}, &cancel).unwrap();
    let first = synthesize_with(&a, &runner, &|_| {}, &cancel).unwrap();
    assert_same_grids(&a, &cold, &first);
    assert!(solves(&first.report).iter().all(|s| !s.1), "{:?}", solves(&first.report));
    assert_eq!(memory.kept.load(Ordering::SeqCst), 4, "two local refinements and two transitions");

    // Another automaton (another name) with the same solves: nothing is computed.
    let renamed = automaton(&two_way("reuse-renamed", "20 - p"));
    let again = synthesize_with(&renamed, &runner, &|_| {}, &cancel).unwrap();
    assert_eq!(memory.kept.load(Ordering::SeqCst), 4, "no solve computed");
    assert!(solves(&again.report).iter().all(|s| s.1), "{:?}", solves(&again.report));
    assert_same_grids(&a, &cold, &again);
    assert_eq!(again.report.theorem2, cold.report.theorem2);
    for (x, y) in solves(&again.report).iter().zip(solves(&cold.report)) {
        assert_eq!((x.0.as_str(), x.3), (y.0.as_str(), y.3), "a reused solve reports its steps");
    }

    // Moving the guard of ice -> dry: only that transition is solved again.
    let moved = automaton(&two_way("reuse-moved", "40 - p"));
    let edit = synthesize_with(&moved, &runner, &|_| {}, &cancel).unwrap();
    assert_eq!(memory.kept.load(Ordering::SeqCst), 5, "one solve computed");
    let reused: Vec<(String, bool)> = solves(&edit.report).into_iter().map(|s| (s.0, s.1)).collect();
    assert_eq!(
        reused,
        [("dry", true), ("ice", true), ("dry-ice", true), ("ice-dry", false)].map(|(n, r)| (n.to_string(), r))
    );
    let fresh = synthesize(&moved, &|_| {}, &cancel).unwrap();
    assert_same_grids(&moved, &fresh, &edit);
}

#[test]
fn a_synthesis_interrupted_mid_solve_resumes_from_its_checkpoint_with_the_same_grids() {
    let memory = Memory::default();
    let runner = Reusing(&memory);
    let a = automaton(&two_way("resume-synthesis", "20 - p"));
    let cold = synthesize(&a, &|_| {}, &AtomicBool::new(false)).unwrap();
    assert_eq!(solves(&cold.report).len(), 4);
    let steps = solves(&cold.report)[2].3;
    assert!(steps > 10, "the transition solve needs some steps: {steps}");

    // Stop inside the dry -> ice solve, past its half way.
    let cancel = AtomicBool::new(false);
    let stop_at = steps * 6 / 10;
    let progress = |p: &hycbf::synthesis::SynthesisProgress| {
        if p.stage == "refine dry-ice" && p.step >= stop_at {
            cancel.store(true, Ordering::SeqCst);
        }
    };
    assert!(synthesize_with(&a, &runner, &progress, &cancel).is_err(), "the synthesis was cancelled");
    assert!(memory.saved.load(Ordering::SeqCst) > 0);

    let resumed = synthesize_with(&a, &runner, &|_| {}, &AtomicBool::new(false)).unwrap();
    assert_same_grids(&a, &cold, &resumed);
    let s = solves(&resumed.report);
    let dry_ice = s.iter().find(|x| x.0 == "dry-ice").unwrap();
    let at = dry_ice.2.expect("the interrupted solve resumed");
    assert!(at.step + 1 >= stop_at && at.step <= stop_at, "resumed at step {} for a stop at {stop_at}", at.step);
    assert_eq!(dry_ice.3, steps, "the resumed solve counts every step");
    assert!(!dry_ice.1);
    // The local refinements had finished before the stop: they are taken whole from the store (the
    // other transition, solved beside dry -> ice, may have been stopped and resumed too).
    assert!(s.iter().filter(|x| x.0 == "dry" || x.0 == "ice").all(|x| x.1 && x.2.is_none()), "{s:?}");
}

/// A job run to its end on `store`, its solves going through the store.
async fn run_job(store: &hycbf::store::Store, spec: &Value) -> (String, SynthesisReport) {
    let doc = automaton(spec).doc;
    let job = store.submit(&doc).await.unwrap().job().clone();
    let claimed = store.claim_job(&job.id).await.unwrap().unwrap();
    let synth = jobs::default_synthesizer();
    let outcome = jobs::execute_checkpointed(
        store,
        &claimed,
        CancelToken::new(),
        &synth,
        None,
        Duration::from_millis(50),
        None,
        Duration::from_millis(10),
    )
    .await
    .unwrap();
    assert_eq!(outcome, JobOutcome::Succeeded);
    let report: SynthesisReport =
        serde_json::from_str(&store.report(&job.automaton_id).await.unwrap().unwrap()).unwrap();
    (job.automaton_id, report)
}

/// Jobs on a real store: a one-guard edit takes every other solve from the cache, and deleting
/// an automaton keeps the solves the other uses and frees its own.
async fn jobs_share_solves_and_deletion_frees_only_the_unshared(db: TestDb) {
    let store = db.open().await;
    let (a, ra) = run_job(&store, &two_way("share-a", "20 - p")).await;
    assert!(solves(&ra).iter().all(|s| !s.1));
    assert_eq!(store.solve_counts().await.unwrap(), (4, 0), "four solves kept, no checkpoint left");
    let (b, rb) = run_job(&store, &two_way("share-b", "40 - p")).await;
    let reused: Vec<bool> = solves(&rb).iter().map(|s| s.1).collect();
    assert_eq!(reused, [true, true, true, false]);
    assert_eq!(store.solve_counts().await.unwrap().0, 5);
    let (ka, kb) = (store.solve_keys(&a).await.unwrap(), store.solve_keys(&b).await.unwrap());
    assert_eq!((ka.len(), kb.len()), (4, 4));
    assert_eq!(ka.iter().filter(|k| kb.contains(k)).count(), 3, "three solves shared");

    // The grids of b are those of a synthesis that computes everything.
    let aut_b = automaton(&two_way("share-b", "40 - p"));
    let fresh = synthesize(&aut_b, &|_| {}, &AtomicBool::new(false)).unwrap();
    for (key, values) in fresh.named_grids(&aut_b) {
        let stored = store.grid(&b, &key).await.unwrap().unwrap().decode(&b).unwrap();
        assert!(bits(&stored.values) == bits(values), "grid {}", key.file_stem());
    }

    assert!(store.delete_automaton(&a).await.unwrap());
    assert_eq!(store.solve_counts().await.unwrap().0, 4, "a's own solve is freed, the shared ones stay");
    assert_eq!(store.solve_keys(&b).await.unwrap(), kb);
    let (_, rc) = run_job(&store, &two_way("share-c", "40 - p")).await;
    assert!(solves(&rc).iter().all(|s| s.1), "b's solves serve c: {:?}", solves(&rc));
    assert!(store.delete_automaton(&b).await.unwrap());
    assert_eq!(store.solve_counts().await.unwrap().0, 4, "c still uses them");
    store.close().await;
}

/// The checkpoint table keeps the latest step of a running solve, refuses an older one, and is
/// dropped when the solve is kept; a stored solve's bytes are verified on every read.
async fn checkpoints_keep_the_latest_step_until_the_solve_is_kept(db: TestDb) {
    let store = db.open().await;
    let doc = automaton(&acc("checkpoints", [8, 11, 11], 2)).doc;
    let id = store.submit(&doc).await.unwrap().job().automaton_id.clone();
    let key = "ab".repeat(32);
    let cp = |step: usize, v: f32| Checkpoint {
        step,
        time: step as f64 * 0.1,
        dt: 0.1,
        next_check: 1.0,
        stable: 0,
        last: None,
        cell_updates: 0,
        values: vec![v; 10],
        snapshot: vec![v; 10],
    };
    let pack = |c: &Checkpoint| PackedBytes::pack(&c.view().encode());
    store.save_checkpoint(&id, &key, 5, 0.5, &pack(&cp(5, 1.0))).await.unwrap();
    store.save_checkpoint(&id, &key, 3, 0.3, &pack(&cp(3, 2.0))).await.unwrap();
    let got = store.checkpoint(&key).await.unwrap().unwrap();
    assert_eq!((got.step, got.time), (5, 0.5));
    assert_eq!(Checkpoint::decode(&got.bytes, 10).unwrap(), cp(5, 1.0));
    store.save_checkpoint(&id, &key, 7, 0.7, &pack(&cp(7, 3.0))).await.unwrap();
    assert_eq!(store.checkpoint(&key).await.unwrap().unwrap().step, 7);

    let values: Vec<f32> = (0..10).map(|i| i as f32 - 4.5).collect();
    store.keep_solve(&id, &key, 10, &PackedBytes::values(&values), "{}").await.unwrap();
    assert!(store.checkpoint(&key).await.unwrap().is_none(), "kept: the checkpoint is gone");
    store.save_checkpoint(&id, &key, 9, 0.9, &pack(&cp(9, 4.0))).await.unwrap();
    assert!(store.checkpoint(&key).await.unwrap().is_none(), "a finished solve takes no checkpoint");
    let taken = store.take_solve(&id, &key, 10).await.unwrap().unwrap();
    assert!(bits(&taken.values) == bits(&values));
    assert!(store.take_solve(&id, &key, 11).await.unwrap().is_none(), "another grid size is a miss");
    assert!(store.take_solve(&id, &"cd".repeat(32), 10).await.unwrap().is_none());

    // A job interrupted by a shutdown leaves a checkpoint its next run resumes from.
    let mut spec = acc("interrupted", [41, 51, 51], 8);
    spec["solver"]["stop_on_convergence"] = json!(false);
    let doc = automaton(&spec).doc;
    let job = store.submit(&doc).await.unwrap().job().clone();
    let claimed = store.claim_job(&job.id).await.unwrap().unwrap();
    let token = CancelToken::new();
    let stopper = {
        let (store, token, job_id) = (store.clone(), token.clone(), job.id.clone());
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(Duration::from_millis(20)).await;
                let j = store.job(&job_id).await.unwrap().unwrap();
                if j.status != hycbf::store::JobStatus::Running {
                    break;
                }
                if j.stage.as_deref() == Some("refine dry-ice") && j.step.unwrap_or(0) >= 10 {
                    token.cancel(CancelReason::Shutdown);
                    break;
                }
            }
        })
    };
    let synth = jobs::default_synthesizer();
    let outcome = jobs::execute_checkpointed(
        &store,
        &claimed,
        token,
        &synth,
        None,
        Duration::from_millis(20),
        None,
        Duration::from_millis(1),
    )
    .await
    .unwrap();
    stopper.await.unwrap();
    assert_eq!(outcome, JobOutcome::Requeued);
    // The checkpoint is written by a task of the runtime: give it a moment.
    let mut checkpoints = 0;
    for _ in 0..100 {
        checkpoints = store.solve_counts().await.unwrap().1;
        if checkpoints > 0 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(checkpoints, 1, "the interrupted solve's checkpoint");
    let claimed = store.claim_job(&job.id).await.unwrap().unwrap();
    let outcome = jobs::execute_checkpointed(
        &store,
        &claimed,
        CancelToken::new(),
        &synth,
        None,
        Duration::from_millis(50),
        None,
        Duration::from_secs(10),
    )
    .await
    .unwrap();
    assert_eq!(outcome, JobOutcome::Succeeded);
    let report: SynthesisReport =
        serde_json::from_str(&store.report(&job.automaton_id).await.unwrap().unwrap()).unwrap();
    let s = solves(&report);
    assert!(s.iter().any(|x| x.0 == "dry-ice" && x.2.is_some()), "the transition resumed: {s:?}");
    let aut = automaton(&spec);
    let fresh = synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
    for (key, values) in fresh.named_grids(&aut) {
        let stored = store.grid(&job.automaton_id, &key).await.unwrap().unwrap().decode(&job.automaton_id).unwrap();
        assert!(bits(&stored.values) == bits(values), "grid {}", key.file_stem());
    }
    assert_eq!(store.solve_counts().await.unwrap().1, 0, "no checkpoint outlives its solve");
    store.close().await;
}

hycbf_testkit::store_tests!(
    jobs_share_solves_and_deletion_frees_only_the_unshared,
    checkpoints_keep_the_latest_step_until_the_solve_is_kept,
);

#[test]
fn the_key_changes_with_each_input_and_not_with_names() {
    let base = automaton(&two_way("key-a", "20 - p"));
    let key = |aut: &Automaton, target_shift: f32| {
        let mode = &aut.modes[0];
        let dynamics = hycbf::synthesis::reserve::Reserved::new(mode, hycbf::synthesis::reserve::RESERVE);
        let initial = aut.grid.sample(|x| mode.cbf.eval(x));
        let target: Vec<f32> = initial.iter().map(|v| v + target_shift).collect();
        hycbf::synthesis::reuse::SolveInputs {
            grid: &aut.grid,
            mode,
            dynamics: &dynamics,
            cfg: &aut.solver,
            initial: &initial,
            target: &target,
        }
        .key()
    };
    let k = key(&base, 0.0);
    assert_eq!(k, key(&automaton(&two_way("key-b", "30 - p")), 0.0), "names and other guards do not matter");
    assert_ne!(k, key(&base, 1e-3), "the target's bytes do");
    let mut v = two_way("key-c", "20 - p");
    v["solver"]["cfl"] = json!(0.5);
    assert_ne!(k, key(&automaton(&v), 0.0), "the solver settings do");
    let mut v = two_way("key-d", "20 - p");
    v["params"]["cd"] = json!(0.31);
    assert_ne!(k, key(&automaton(&v), 0.0), "a parameter of the dynamics does");
    let mut v = two_way("key-e", "20 - p");
    v["grid"]["hi"][0] = json!(121);
    assert_ne!(k, key(&automaton(&v), 0.0), "the grid does");
    assert_eq!(k.hex().len(), 64);
}

#[test]
fn chained_rounds_over_a_cycle_are_reused_like_any_solve() {
    let cancel = AtomicBool::new(false);
    let memory = Memory::default();
    let runner = Reusing(&memory);
    let mut v = two_way("chained", "20 - p");
    v["semantics"] = json!("chained");
    let a = automaton(&v);
    let cold = synthesize(&a, &|_| {}, &cancel).unwrap();
    let first = synthesize_with(&a, &runner, &|_| {}, &cancel).unwrap();
    assert_same_grids(&a, &cold, &first);
    let kept = memory.kept.load(Ordering::SeqCst);
    assert!(kept > 4, "the rounds over the cycle are solves of their own: {kept}");
    let again = synthesize_with(&automaton(&v), &runner, &|_| {}, &cancel).unwrap();
    assert_eq!(memory.kept.load(Ordering::SeqCst), kept, "every round taken from the store");
    assert!(solves(&again.report).iter().all(|s| s.1), "{:?}", solves(&again.report));
    assert_same_grids(&a, &cold, &again);
}
