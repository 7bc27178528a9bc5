//! The store survives a kill -9 between any two state changes, and a crash snapshot (the db
//! and WAL files copied mid-way) opens with everything committed before it.

use crate::support::{crash, new_job, new_job_with_site, open, record, temp_store};
use capmesh_dispatch::{HistoryEntry, JobState, RetryPolicy, Store};
use capmesh_protocol::messages::robot_to_observer::JobStatus;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One step of a job's life, as the dispatcher takes it.
#[derive(Debug, Clone, Copy)]
enum Step {
    Submit,
    Offer(&'static str),
    Committed(&'static str),
    Busy(&'static str),
    Done(&'static str),
}

/// Submitted, offered to M1, declined (M1 busy), re-queued, offered to L1, running, done.
const LIFE: [Step; 6] = [
    Step::Submit,
    Step::Offer("M1"),
    Step::Busy("M1"),
    Step::Offer("L1"),
    Step::Committed("L1"),
    Step::Done("L1"),
];

/// The states after each step of [`LIFE`].
const STATES: [JobState; 6] = [
    JobState::Queued,
    JobState::Offered,
    JobState::Queued,
    JobState::Offered,
    JobState::Running,
    JobState::Done,
];

/// Takes `step` on the job (the store's first job, once submitted) at time `t`.
fn take(store: &mut Store, step: Step, t: i64) {
    let policy = RetryPolicy::default();
    let job = store.jobs().expect("jobs").first().map(|j| j.id);
    let current = |store: &Store| {
        store
            .job(job.expect("submitted"))
            .expect("job")
            .offer
            .expect("an offer")
            .offer_id
    };
    match step {
        Step::Submit => {
            store.submit(&new_job_with_site("j"), t).expect("submit");
        }
        Step::Offer(robot) => {
            let id = job.expect("submitted");
            // The backoff of a re-queued job is honoured.
            let due = store.job(id).expect("job").next_try_at_ms;
            store.offer(id, robot, t.max(due)).expect("offer");
        }
        Step::Busy(robot) => {
            let offer = current(store);
            let r = record(
                offer,
                "j",
                robot,
                JobStatus::Failed,
                Some(&format!("{robot} is not idle (Busy)")),
            );
            store
                .record(job.expect("submitted"), &r, &policy, t)
                .expect("busy");
        }
        Step::Committed(robot) => {
            let offer = current(store);
            let r = record(offer, "j", robot, JobStatus::Committed, None);
            store
                .record(job.expect("submitted"), &r, &policy, t)
                .expect("committed");
        }
        Step::Done(robot) => {
            let offer = current(store);
            let r = record(offer, "j", robot, JobStatus::Done, None);
            store
                .record(job.expect("submitted"), &r, &policy, t)
                .expect("done");
        }
    }
}

/// Everything a reopened store must still say about the job after `steps` steps.
fn check(store: &Store, steps: usize) {
    let jobs = store.jobs().expect("jobs");
    assert_eq!(jobs.len(), 1, "after {steps} step(s)");
    let job = &jobs[0];
    assert_eq!(job.state, STATES[steps - 1], "after {steps} step(s)");
    assert_eq!(job.spec, crate::support::spec("j"));
    assert_eq!(job.site, new_job_with_site("j").site);
    let history = store.history(job.id).expect("history");
    let states: Vec<JobState> = history.iter().map(|h| h.to).collect();
    assert_eq!(
        states,
        STATES[..steps].to_vec(),
        "history after {steps} step(s)"
    );
    check_history_in_order(&history);
    // Never two open offers, and the open one is the job's current offer.
    let offers = store.offers(job.id).expect("offers");
    let open: Vec<_> = offers.iter().filter(|o| o.ended_ms.is_none()).collect();
    assert!(open.len() <= 1, "two open offers: {offers:?}");
    if job.state.is_in_flight() {
        assert_eq!(
            Some(open[0].offer_id),
            job.offer.as_ref().map(|o| o.offer_id)
        );
    } else {
        assert!(
            open.is_empty(),
            "{} with an open offer: {offers:?}",
            job.state
        );
    }
    let offers_made = LIFE[..steps]
        .iter()
        .filter(|s| matches!(s, Step::Offer(_)))
        .count();
    assert_eq!(offers.len(), offers_made);
    assert_eq!(job.attempts as usize, offers_made);
    assert!(offers.windows(2).all(|w| w[0].offer_id < w[1].offer_id));
    // A job in flight is one to follow after a restart, never to offer again.
    let resume = store.resume().expect("resume");
    if job.state.is_in_flight() {
        let o = job.offer.as_ref().expect("an offer");
        assert_eq!(resume.len(), 1);
        assert_eq!(
            (resume[0].offer_id, resume[0].robot.as_str()),
            (o.offer_id, o.responsible.as_str())
        );
        assert_ne!(
            capmesh_dispatch::next(&jobs, i64::MAX),
            capmesh_dispatch::Next::Offer(job.id)
        );
    } else {
        assert!(resume.is_empty());
    }
}

fn check_history_in_order(history: &[HistoryEntry]) {
    for (i, h) in history.iter().enumerate() {
        assert_eq!(h.seq as usize, i + 1, "{history:?}");
        if i == 0 {
            assert_eq!(h.from, None);
        } else {
            assert_eq!(h.from, Some(history[i - 1].to), "{history:?}");
            assert!(h.at_ms >= history[i - 1].at_ms, "{history:?}");
        }
    }
}

#[test]
fn a_whole_life_survives_a_kill_between_every_two_state_changes() {
    let (_dir, path) = temp_store();
    for (i, step) in LIFE.iter().enumerate() {
        let mut store = open(&path);
        if i > 0 {
            check(&store, i);
        }
        take(&mut store, *step, 10_000 * i as i64);
        check(&store, i + 1);
        crash(store);
    }
    check(&open(&path), LIFE.len());
}

#[test]
fn a_whole_life_survives_dropping_the_store_between_every_two_state_changes() {
    let (_dir, path) = temp_store();
    for (i, step) in LIFE.iter().enumerate() {
        let mut store = open(&path);
        take(&mut store, *step, 10_000 * i as i64);
        drop(store);
        check(&open(&path), i + 1);
    }
}

/// Copies the store's files as a crash snapshot would find them (the db and its WAL, not the
/// shared-memory index, which SQLite rebuilds) to `to`.
fn snapshot(from: &Path, to: &Path) {
    std::fs::copy(from, to).expect("copy the db");
    let wal = |p: &Path| PathBuf::from(format!("{}-wal", p.display()));
    if wal(from).exists() {
        std::fs::copy(wal(from), wal(to)).expect("copy the WAL");
    }
}

#[test]
fn a_crash_snapshot_taken_mid_way_opens_with_every_committed_change() {
    let (dir, path) = temp_store();
    let mut store = open(&path);
    for (i, step) in LIFE.iter().enumerate() {
        take(&mut store, *step, 10_000 * i as i64);
        // The live store keeps its connection (and its WAL) open while the files are copied.
        let copy = dir.path().join(format!("snapshot-{i}.db"));
        snapshot(&path, &copy);
        assert!(
            PathBuf::from(format!("{}-wal", path.display())).exists(),
            "WAL mode keeps a -wal file while open"
        );
        let copied = open(&copy);
        check(&copied, i + 1);
    }
}

#[test]
fn the_store_writes_through_a_wal_with_full_sync() {
    let (_dir, path) = temp_store();
    let store = open(&path);
    let d = store.durability().expect("durability");
    assert_eq!(d.journal_mode, "wal");
    // SQLite's own default is FULL too: this fails when the store asks for less (NORMAL).
    assert_eq!(d.synchronous, 2, "synchronous = FULL");
    crash(store);
    // Every connection sets them, not only the one that created the file.
    let d = open(&path).durability().expect("durability");
    assert_eq!((d.journal_mode.as_str(), d.synchronous), ("wal", 2));
}

#[test]
fn offer_ids_are_never_reused_across_restarts_and_crashes() {
    let (_dir, path) = temp_store();
    let policy = RetryPolicy::default();
    let mut seen = BTreeMap::new();
    for round in 0..4 {
        let mut store = open(&path);
        let id = store.submit(&new_job("j"), round).expect("submit");
        let first = store.offer(id, "M1", round).expect("offer");
        // The offer is declined and the job offered again: a fresh id, not the first one.
        let r = record(
            first,
            "j",
            "M1",
            JobStatus::Failed,
            Some("M1 is not idle (Busy)"),
        );
        store.record(id, &r, &policy, round).expect("busy");
        let second = store.offer(id, "L1", i64::MAX / 2).expect("offer again");
        for offer in [first, second] {
            assert!(
                seen.insert(offer, round).is_none(),
                "offer id {offer} reused: {seen:?}"
            );
        }
        // Half the rounds end in a crash, the other half in a cancel and a clean close.
        if round % 2 == 0 {
            crash(store);
        } else {
            store.cancel(id, "test", round).expect("cancel");
        }
    }
    assert_eq!(seen.len(), 8);
}

#[test]
fn many_jobs_in_flight_are_each_resumed_once_with_their_robot() {
    let (_dir, path) = temp_store();
    let policy = RetryPolicy::default();
    let mut store = open(&path);
    let mut expected = Vec::new();
    for i in 0..6_i64 {
        let id = store.submit(&new_job(&format!("j{i}")), i).expect("submit");
        let robot = format!("R{i}");
        let offer = store.offer(id, &robot, i).expect("offer");
        match i % 3 {
            0 => expected.push((id, offer, robot, JobState::Offered)),
            1 => {
                let r = record(offer, &format!("j{i}"), &robot, JobStatus::Committed, None);
                store.record(id, &r, &policy, i).expect("committed");
                expected.push((id, offer, robot, JobState::Running));
            }
            _ => {
                let r = record(offer, &format!("j{i}"), &robot, JobStatus::Done, None);
                store.record(id, &r, &policy, i).expect("done");
            }
        }
    }
    crash(store);
    let store = open(&path);
    let resumed: Vec<_> = store
        .resume()
        .expect("resume")
        .into_iter()
        .map(|r| (r.job, r.offer_id, r.robot, r.state))
        .collect();
    assert_eq!(resumed, expected);
}

/// A new store's offer ids start at a random point of `[2^32, 2^47)` (never where a fleet's
/// own offers, counting from 1, are), then count up by one, across a reopen too.
#[test]
fn offer_ids_start_at_a_random_point_far_from_1_and_count_up() {
    let (_dir, path) = temp_store();
    let first = {
        let mut store: Store = open(&path);
        let a = store.submit(&new_job("a"), 0).expect("submit");
        let b = store.submit(&new_job("b"), 0).expect("submit");
        let first = store.offer(a, "M1", 1).expect("offer");
        assert_eq!(store.offer(b, "M1", 2).expect("offer"), first + 1);
        first
    };
    assert!(((1 << 32)..(1 << 47)).contains(&first), "{first}");
    let mut store: Store = open(&path);
    let c = store.submit(&new_job("c"), 3).expect("submit");
    assert_eq!(store.offer(c, "M1", 4).expect("offer"), first + 2);
    let (_other_dir, other) = temp_store();
    let mut another: Store = open(&other);
    let d = another.submit(&new_job("d"), 0).expect("submit");
    assert_ne!(
        another.offer(d, "M1", 1).expect("offer"),
        first,
        "another store, another range"
    );
}
