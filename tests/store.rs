//! The store itself, on a SQLite file (`sqlite::NAME`) and on a PostgreSQL database
//! (`postgres::NAME`): the job state machine when several store handles (as several processes
//! would hold) race for the same rows, the queue cap under concurrent submissions, the fenced
//! result write, the change log, and results that are byte for byte the same on both databases.

use std::collections::HashMap;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use hycbf::jobs::{self, CancelToken, JobOutcome};
use hycbf::spec::{Automaton, SpecDoc};
use hycbf::store::{encode_synthesis, Admission, ChangeKind, JobStatus, Store};
use hycbf::synthesis::reuse::Direct;
use hycbf_testkit::db::{execute, TestDb};
use hycbf_testkit::fixtures::acc;

fn doc(name: &str, horizon: f64) -> SpecDoc {
    let spec = serde_json::to_vec(&acc(name, [8, 11, 11], horizon)).unwrap();
    Automaton::from_json(&spec).unwrap().doc
}

/// `n` handles on the same database, each with its own pool, as `n` processes would have.
async fn handles(db: &TestDb, n: usize) -> Vec<Store> {
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        out.push(db.open().await);
    }
    out
}

/// Six claimers on three handles drain a queue of 24 jobs: every job is claimed exactly once.
async fn concurrent_claims_take_each_job_once(db: TestDb) {
    let stores = handles(&db, 3).await;
    let mut ids = Vec::new();
    for k in 0..24 {
        ids.push(
            stores[k % 3].submit(&doc(&format!("claim-{k}"), 2.0 + k as f64 * 0.1)).await.unwrap().job().id.clone(),
        );
    }
    let mut tasks = Vec::new();
    for w in 0..6 {
        let store = stores[w % 3].clone();
        tasks.push(tokio::spawn(async move {
            let mut mine = Vec::new();
            while let Some(job) = store.claim_next().await.unwrap() {
                assert_eq!(job.attempts, 1, "a first claim");
                mine.push(job.id);
            }
            mine
        }));
    }
    let mut claimed: HashMap<String, usize> = HashMap::new();
    for t in tasks {
        for id in t.await.unwrap() {
            *claimed.entry(id).or_default() += 1;
        }
    }
    assert_eq!(claimed.len(), ids.len(), "every job was claimed");
    assert!(claimed.values().all(|&n| n == 1), "a job was claimed twice: {claimed:?}");
    let counts = stores[0].job_counts().await.unwrap();
    assert_eq!(counts.iter().find(|c| c.0 == JobStatus::Running).unwrap().1, 24);
    assert_eq!(counts.iter().find(|c| c.0 == JobStatus::Queued).unwrap().1, 0);
}

/// Forty submissions at once on four handles against a cap of 7: exactly 7 are accepted, the rest
/// refused with nothing stored; a spec already queued is accepted again at the cap.
async fn the_queue_cap_holds_under_concurrent_submissions(db: TestDb) {
    let stores = handles(&db, 4).await;
    let mut tasks = Vec::new();
    for k in 0..40 {
        let store = stores[k % 4].clone();
        tasks.push(tokio::spawn(async move {
            store.submit_within(&doc(&format!("cap-{k}"), 2.0 + k as f64 * 0.05), Some(7)).await.unwrap()
        }));
    }
    let (mut accepted, mut refused) = (Vec::new(), 0);
    for t in tasks {
        match t.await.unwrap() {
            Admission::Accepted(s) => accepted.push(s.job().automaton_id.clone()),
            Admission::QueueFull { queued, limit } => {
                assert_eq!(limit, 7);
                assert!(queued >= 7, "refused below the cap: {queued}");
                refused += 1;
            }
        }
    }
    assert_eq!(accepted.len(), 7, "the cap of 7 was overshot or undershot");
    assert_eq!(refused, 33);
    let (_, total) = stores[0].list_automata(100, 0).await.unwrap();
    assert_eq!(total, 7, "a refused spec is not stored");
    // A spec whose job is queued already adds nothing: accepted at the cap.
    let again = stores[1].submit_within(&doc(&format!("cap-{}", 0), 2.0), Some(7)).await.unwrap();
    let queued_again = matches!(&again, Admission::Accepted(s) if accepted.contains(&s.job().automaton_id));
    let was_refused_first = !accepted.iter().any(|id| *id == doc("cap-0", 2.0).content_id());
    assert!(queued_again || was_refused_first, "{again:?}");
}

/// The result write is fenced across handles: a worker whose job was reaped and claimed by
/// another cannot complete it, and of two writers racing with the live claim only one commits.
async fn the_fenced_result_write_completes_a_job_once_across_handles(db: TestDb) {
    let stores = handles(&db, 2).await;
    let (a, b) = (&stores[0], &stores[1]);
    let spec = serde_json::to_vec(&acc("fence-shared", [8, 11, 11], 3.0)).unwrap();
    let aut = Automaton::from_json(&spec).unwrap();
    let job = a.submit(&aut.doc).await.unwrap().job().clone();
    let stale = a.claim_job(&job.id).await.unwrap().unwrap();
    let synthesis = jobs::default_synthesizer()(&aut, &Direct, &|_| {}, &AtomicBool::new(false)).unwrap();
    let encoded = encode_synthesis(&aut, &synthesis);
    // The first claim's heartbeat goes stale; the other handle reaps and claims the job.
    execute(a, "UPDATE jobs SET heartbeat_at = heartbeat_at - 60000 WHERE id = $1", &[(&job.id).into()]).await;
    let reclaimed = b.reclaim_stale(1000, 5, &[]).await.unwrap();
    assert_eq!(reclaimed.len(), 1, "{reclaimed:?}");
    let fresh = b.claim_job(&job.id).await.unwrap().unwrap();
    assert_eq!(fresh.attempts, stale.attempts + 1);
    assert_eq!(a.record_progress(&stale, None).await.unwrap(), None, "the stale worker learns it lost the job");
    // Both race to write: only the live claim commits.
    let (ra, rb) = tokio::join!(a.finish_success(&stale, &encoded), b.finish_success(&fresh, &encoded));
    assert!(!ra.unwrap() && rb.unwrap(), "exactly the live claim completes");
    let (rb2, rb3) = tokio::join!(a.finish_success(&fresh, &encoded), b.finish_success(&fresh, &encoded));
    assert!(!rb2.unwrap() && !rb3.unwrap(), "a finished job cannot complete again");
    let done = a.completions(&job.id).await.unwrap();
    assert_eq!(done.len(), 1, "{done:?}");
    assert_eq!(done[0].attempt, fresh.attempts);
    assert_eq!(a.completion_counts().await.unwrap(), (1, 1));
    assert_eq!(b.verify_all_grids().await.unwrap().verified, 10);
    assert_eq!(a.integrity_check().await.unwrap(), ["ok"]);
}

/// A cancel request made through one handle is seen by the worker's heartbeat on another, and a
/// deletion makes the worker's next heartbeat answer that the job is gone.
async fn cancellation_and_deletion_reach_the_worker_through_the_store(db: TestDb) {
    let stores = handles(&db, 2).await;
    let (worker, other) = (&stores[0], &stores[1]);
    let one = worker.submit(&doc("cancel-shared", 2.0)).await.unwrap().job().clone();
    let two = worker.submit(&doc("delete-shared", 2.5)).await.unwrap().job().clone();
    let c1 = worker.claim_job(&one.id).await.unwrap().unwrap();
    let c2 = worker.claim_job(&two.id).await.unwrap().unwrap();
    assert_eq!(worker.record_progress(&c1, None).await.unwrap(), Some(false));
    other.request_cancel(&one.id).await.unwrap();
    assert_eq!(worker.record_progress(&c1, None).await.unwrap(), Some(true), "the cancel request is seen");
    assert!(other.delete_automaton(&two.automaton_id).await.unwrap());
    assert_eq!(worker.record_progress(&c2, None).await.unwrap(), None, "the deletion is seen");
    assert!(worker.finish_cancelled(&c1).await.unwrap());
    assert_eq!(other.job(&one.id).await.unwrap().unwrap().status, JobStatus::Cancelled);
}

/// Every submission, success and deletion is in the change log, in commit order, seen alike by
/// every handle; pruning keeps what is recent.
async fn the_change_log_lists_changes_in_order_for_every_handle(db: TestDb) {
    let stores = handles(&db, 2).await;
    let (a, b) = (&stores[0], &stores[1]);
    let start = b.last_change().await.unwrap();
    let spec = serde_json::to_vec(&acc("log", [8, 11, 11], 2.0)).unwrap();
    let aut = Automaton::from_json(&spec).unwrap();
    let job = a.submit(&aut.doc).await.unwrap().job().clone();
    let claimed = a.claim_job(&job.id).await.unwrap().unwrap();
    let synth = jobs::default_synthesizer();
    let outcome = jobs::execute(a, &claimed, CancelToken::new(), &synth, None, Duration::from_millis(50), None).await;
    assert_eq!(outcome.unwrap(), JobOutcome::Succeeded);
    assert!(a.delete_automaton(&job.automaton_id).await.unwrap());
    let changes = b.changes_after(start, 100).await.unwrap();
    let kinds: Vec<ChangeKind> = changes.iter().map(|c| c.kind).collect();
    assert_eq!(kinds, [ChangeKind::Submitted, ChangeKind::Finished, ChangeKind::Deleted], "{changes:?}");
    assert!(changes.windows(2).all(|w| w[0].seq < w[1].seq));
    assert!(changes.iter().all(|c| c.automaton_id == job.automaton_id));
    assert_eq!(b.last_change().await.unwrap(), changes[2].seq);
    assert_eq!(b.changes_after(changes[1].seq, 100).await.unwrap().len(), 1);
    assert_eq!(a.prune_changes(Duration::from_secs(3600)).await.unwrap(), 0, "recent changes are kept");
    execute(a, "UPDATE changes SET at = at - 7200000", &[]).await;
    assert_eq!(a.prune_changes(Duration::from_secs(3600)).await.unwrap(), 3);
    assert!(b.changes_after(start, 100).await.unwrap().is_empty());
}

hycbf_testkit::store_tests!(
    concurrent_claims_take_each_job_once,
    the_queue_cap_holds_under_concurrent_submissions,
    the_fenced_result_write_completes_a_job_once_across_handles,
    cancellation_and_deletion_reach_the_worker_through_the_store,
    the_change_log_lists_changes_in_order_for_every_handle,
);

/// A synthesis run as a job on each database: the grids read back (compressed bytes, checksums,
/// values) are byte for byte the same, and so is the report apart from its wall-clock seconds;
/// one encoded result written to both reads back identical, report included.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn results_are_byte_identical_on_both_stores() {
    let Some(pg) = TestDb::postgres("store::results_are_byte_identical_on_both_stores").await else { return };
    let lite = TestDb::sqlite();
    let spec = serde_json::to_vec(&acc("identical", [12, 15, 15], 3.0)).unwrap();
    let aut = Automaton::from_json(&spec).unwrap();
    let written =
        encode_synthesis(&aut, &jobs::default_synthesizer()(&aut, &Direct, &|_| {}, &AtomicBool::new(false)).unwrap());
    let mut read_back = Vec::new();
    for db in [&lite, &pg] {
        let store = db.open().await;
        let job = store.submit(&aut.doc).await.unwrap().job().clone();
        let claimed = store.claim_job(&job.id).await.unwrap().unwrap();
        let synth = jobs::default_synthesizer();
        let outcome =
            jobs::execute(&store, &claimed, CancelToken::new(), &synth, None, Duration::from_millis(50), None).await;
        assert_eq!(outcome.unwrap(), JobOutcome::Succeeded);
        // The same encoded result, written through this store under a second automaton.
        let mut other = aut.doc.clone();
        other.name = "identical-written".into();
        let second = store.submit(&other).await.unwrap().job().clone();
        let claimed = store.claim_job(&second.id).await.unwrap().unwrap();
        assert!(store.finish_success(&claimed, &written).await.unwrap());
        let (_, grids, report) = store.stored_synthesis(&second.automaton_id).await.unwrap().unwrap();
        assert_eq!(report, written.report_json, "the report reads back as written");
        for (g, w) in grids.iter().zip(&written.grids) {
            assert_eq!((&g.meta.key, &g.meta.checksum, &g.data), (&w.meta.key, &w.meta.checksum, &w.data));
        }
        let (record, grids, report) = store.stored_synthesis(&job.automaton_id).await.unwrap().unwrap();
        let listed = store.grid_list(&job.automaton_id).await.unwrap();
        read_back.push((record, grids, report, listed));
        store.close().await;
    }
    let (l, p) = (&read_back[0], &read_back[1]);
    assert_eq!(l.0.id, p.0.id);
    assert_eq!(l.0.spec, p.0.spec, "the stored spec text");
    let without_seconds = |text: &str| {
        fn strip(v: &mut serde_json::Value) {
            match v {
                serde_json::Value::Object(m) => {
                    m.remove("seconds");
                    m.values_mut().for_each(strip);
                }
                serde_json::Value::Array(a) => a.iter_mut().for_each(strip),
                _ => {}
            }
        }
        let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
        strip(&mut v);
        v
    };
    assert_eq!(without_seconds(&l.2), without_seconds(&p.2), "the report, wall-clock seconds aside");
    assert_eq!(l.1.len(), 10);
    assert_eq!(l.1.len(), p.1.len());
    for (a, b) in l.1.iter().zip(&p.1) {
        assert_eq!(a.meta, b.meta, "grid metadata, in the same order");
        assert_eq!(a.data, b.data, "the compressed bytes of {}", a.meta.key.file_stem());
        let (va, vb) = (a.decode(&l.0.id).unwrap(), b.decode(&p.0.id).unwrap());
        assert_eq!(va.values.len(), vb.values.len());
        assert!(va.values.iter().zip(&vb.values).all(|(x, y)| x.to_bits() == y.to_bits()));
    }
    assert_eq!(l.3, p.3, "the grid listing");
}
