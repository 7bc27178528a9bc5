//! The scheduler's decisions: backoff and the attempt limit, transient and permanent
//! infeasible, which job goes next, deadlines, cancelling.

use crate::support::{new_job, open, record, temp_store};
use capmesh_dispatch::{
    after_record, classify, next, Disposition, Final, Job, JobState, Next, Permanent, RetryPolicy,
    Sight, Store, Transient, Verdict,
};
use capmesh_protocol::messages::robot_to_observer::JobStatus;

const NONE_BUSY: Sight = Sight {
    others_in_flight: false,
};
const OTHERS_BUSY: Sight = Sight {
    others_in_flight: true,
};

#[test]
fn backoff_doubles_from_the_base_up_to_the_cap() {
    let p = RetryPolicy {
        base_ms: 1_000,
        cap_ms: 30_000,
        max_attempts: 100,
    };
    let waits: Vec<i64> = (1..=7).map(|a| p.backoff_ms(a)).collect();
    assert_eq!(waits, [1_000, 2_000, 4_000, 8_000, 16_000, 30_000, 30_000]);
    assert_eq!(p.backoff_ms(0), 1_000);
    assert_eq!(p.backoff_ms(u32::MAX), 30_000, "no overflow");
}

fn busy(offer: u64) -> capmesh_protocol::messages::robot_to_observer::JobRecord {
    record(
        offer,
        "j",
        "M1",
        JobStatus::Failed,
        Some("M1 is not idle (Busy)"),
    )
}

#[test]
fn a_busy_job_is_requeued_with_growing_backoff_until_its_attempts_run_out() {
    let (_dir, path) = temp_store();
    let mut store = open(&path);
    let policy = RetryPolicy {
        base_ms: 100,
        cap_ms: 1_000,
        max_attempts: 4,
    };
    let id = store.submit(&new_job("j"), 0).expect("submit");
    let mut now = 0;
    let mut waits = Vec::new();
    loop {
        let job = store.job(id).expect("job");
        if job.next_try_at_ms > now {
            assert_eq!(next([&job], now), Next::WaitUntil(job.next_try_at_ms));
        }
        now = now.max(job.next_try_at_ms);
        assert_eq!(next([&job], now), Next::Offer(id));
        let offer = store.offer(id, "M1", now).expect("offer");
        match store
            .record(id, &busy(offer), &policy, now)
            .expect("record")
        {
            Disposition::Requeue { next_try_at_ms, .. } => waits.push(next_try_at_ms - now),
            Disposition::Fail { reason } => {
                assert!(reason.contains("out of attempts (4 of 4)"), "{reason}");
                assert!(reason.contains("M1 is not idle"), "{reason}");
                break;
            }
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(waits, [100, 200, 400]);
    let job = store.job(id).expect("job");
    assert_eq!((job.state, job.attempts), (JobState::Failed, 4));
    assert_eq!(next([&job], i64::MAX), Next::Idle);
}

/// Reasons as the robot writes them (agent.rs, robot.rs, agent/supervise.rs, core's
/// passive, active, decision and planner, client's follow), and what they must mean.
#[test]
fn the_robots_reasons_classify_as_the_table_says() {
    use JobStatus::{Failed, Infeasible};
    let retry_busy = |t: &str| Verdict::Retry(Transient::Busy(t.into()));
    let cases: Vec<(JobStatus, &str, Sight, Verdict)> = vec![
        (Failed, "M1 is not idle (Busy)", NONE_BUSY, retry_busy("M1 is not idle (Busy)")),
        (Failed, "M1 is low on battery", NONE_BUSY, retry_busy("M1 is low on battery")),
        (Failed, "M1 is overloaded: 64 requests in flight", NONE_BUSY, retry_busy("M1 is overloaded: 64 requests in flight")),
        (
            Failed,
            "no team after 3 round(s): acceptances kept failing",
            NONE_BUSY,
            Verdict::Retry(Transient::Contention("no team after 3 round(s): acceptances kept failing".into())),
        ),
        (
            Failed,
            "lost helper S1 and found no replacement: acceptances kept failing",
            NONE_BUSY,
            Verdict::Retry(Transient::TeamLost("lost helper S1 and found no replacement: acceptances kept failing".into())),
        ),
        (
            Failed,
            "M2 was lost and nobody took the job over; re-offered to 2 robot(s): L1: L1 is not idle (Busy)",
            NONE_BUSY,
            Verdict::Retry(Transient::TeamLost("M2 was lost and nobody took the job over; re-offered to 2 robot(s): L1: L1 is not idle (Busy)".into())),
        ),
        (
            Failed,
            "S1 vanished after the job was handed over",
            NONE_BUSY,
            Verdict::Retry(Transient::TeamLost("S1 vanished after the job was handed over".into())),
        ),
        (
            Failed,
            "M1 could not grasp (box 2 onto the place): out of reach",
            NONE_BUSY,
            Verdict::Retry(Transient::WorkFailed("M1 could not grasp (box 2 onto the place): out of reach".into())),
        ),
        (
            Failed,
            "job j: requirements[0].level: must be at least 1",
            NONE_BUSY,
            Verdict::Final(Final::Infeasible(Permanent::InvalidJob("job j: requirements[0].level: must be at least 1".into()))),
        ),
        (
            Failed,
            "M1 takes job offers on capmesh/f/robot/M1/offer/*; on rpc only a subcontract from its own agent",
            NONE_BUSY,
            Verdict::Final(Final::Misaddressed("M1 takes job offers on capmesh/f/robot/M1/offer/*; on rpc only a subcontract from its own agent".into())),
        ),
        (Failed, "there is no lane 3", NONE_BUSY, Verdict::Final(Final::Bug("there is no lane 3".into()))),
        (
            Failed,
            "M1 already holds offer 7 of j (its Phase 1 is not over); not started again",
            NONE_BUSY,
            Verdict::Committed { agent: "M1".into() },
        ),
        (
            Failed,
            "M2 was lost and nobody took the job over; re-offered to 1 robot(s): L1: L1 already holds offer 7 of j (its Phase 1 is not over); not started again",
            NONE_BUSY,
            Verdict::Retry(Transient::TeamLost("M2 was lost and nobody took the job over; re-offered to 1 robot(s): L1: L1 already holds offer 7 of j (its Phase 1 is not over); not started again".into())),
        ),
        (Failed, "something new", NONE_BUSY, Verdict::Retry(Transient::Unknown("something new".into()))),
        (
            Infeasible,
            "M1 cannot do j alone (lacks perception); no idle neighbour can do it alone, and even the agent \
             with all 3 assemblable idle neighbour(s) lacks perception type 3 (needs 1, all have 0)",
            NONE_BUSY,
            Verdict::Final(Final::Infeasible(Permanent::FleetLacks(
                "M1 cannot do j alone (lacks perception); no idle neighbour can do it alone, and even the agent \
                 with all 3 assemblable idle neighbour(s) lacks perception type 3 (needs 1, all have 0)"
                    .into(),
            ))),
        ),
        (
            Infeasible,
            "M1 cannot do j alone (lacks perception); no idle neighbour can do it alone, and even the agent \
             with all 3 assemblable idle neighbour(s) lacks perception type 3 (needs 1, all have 0)",
            OTHERS_BUSY,
            Verdict::Retry(Transient::NeighboursBusy(
                "M1 cannot do j alone (lacks perception); no idle neighbour can do it alone, and even the agent \
                 with all 3 assemblable idle neighbour(s) lacks perception type 3 (needs 1, all have 0)"
                    .into(),
            )),
        ),
        (
            Infeasible,
            "M1 cannot do j alone (lacks manipulation); no idle neighbour granted a favor covering C_job, or C_req in a tower with M1",
            NONE_BUSY,
            Verdict::Retry(Transient::NeighboursBusy(
                "M1 cannot do j alone (lacks manipulation); no idle neighbour granted a favor covering C_job, or C_req in a tower with M1".into(),
            )),
        ),
    ];
    for (status, reason, sight, want) in cases {
        let r = record(7, "j", "M1", status, Some(reason));
        assert_eq!(classify(&r, sight), want, "{status}: {reason}");
    }
    let done = record(7, "j", "M1", JobStatus::Done, None);
    assert_eq!(classify(&done, NONE_BUSY), Verdict::Done);
    let committed = record(7, "j", "S1", JobStatus::Committed, None);
    assert_eq!(
        classify(&committed, NONE_BUSY),
        Verdict::Committed { agent: "S1".into() }
    );
    let silent = record(7, "j", "M1", JobStatus::Failed, None);
    assert_eq!(
        classify(&silent, NONE_BUSY),
        Verdict::Retry(Transient::Unknown(String::new()))
    );
}

#[test]
fn permanently_infeasible_fails_at_once_and_transiently_infeasible_is_requeued() {
    let (_dir, path) = temp_store();
    let mut store = open(&path);
    let policy = RetryPolicy::default();
    let lacks = "M1 cannot do j alone (x); no idle neighbour can do it alone, and even the agent \
                 with all 2 assemblable idle neighbour(s) lacks perception type 3 (needs 1, all have 0)";
    // Alone in flight: the fleet lacks it, for good, and the record's words say why.
    let a = store.submit(&new_job("j"), 0).expect("submit");
    let offer = store.offer(a, "M1", 0).expect("offer");
    let d = store
        .record(
            a,
            &record(offer, "j", "M1", JobStatus::Infeasible, Some(lacks)),
            &policy,
            1,
        )
        .expect("record");
    assert!(
        matches!(&d, Disposition::Fail { reason } if reason.contains("all have 0")),
        "{d:?}"
    );
    assert_eq!(store.job(a).expect("job").state, JobState::Failed);
    assert_eq!(store.job(a).expect("job").attempts, 1);
    // With another job running, the same words only say who was idle: try again later.
    let busy = store.submit(&new_job("other"), 2).expect("submit");
    store.offer(busy, "L1", 2).expect("offer");
    let b = store.submit(&new_job("j"), 3).expect("submit");
    let offer = store.offer(b, "M1", 3).expect("offer");
    let d = store
        .record(
            b,
            &record(offer, "j", "M1", JobStatus::Infeasible, Some(lacks)),
            &policy,
            4,
        )
        .expect("record");
    assert!(
        matches!(
            d,
            Disposition::Requeue {
                next_try_at_ms: 1_004,
                ..
            }
        ),
        "{d:?}"
    );
    assert_eq!(store.job(b).expect("job").state, JobState::Queued);
}

fn queued(
    id: i64,
    priority: i32,
    created_ms: i64,
    next_try_at_ms: i64,
    deadline_ms: Option<i64>,
) -> Job {
    Job {
        id,
        spec: crate::support::spec("j"),
        method: capmesh_protocol::Method::Passive,
        site: None,
        priority,
        deadline_ms,
        state: JobState::Queued,
        attempts: 0,
        next_try_at_ms,
        offer: None,
        reason: None,
        created_ms,
        updated_ms: created_ms,
    }
}

#[test]
fn the_next_job_is_the_highest_priority_then_the_oldest() {
    let jobs = vec![
        queued(1, 0, 10, 0, None),
        queued(2, 5, 30, 0, None),
        queued(3, 5, 20, 0, None),
        queued(4, 9, 5, 1_000, None), // highest, but backing off
    ];
    assert_eq!(next(&jobs, 100), Next::Offer(3));
    assert_eq!(next(&jobs, 1_000), Next::Offer(4));
    assert_eq!(next(&jobs[3..], 100), Next::WaitUntil(1_000));
    // Same priority, same age: the lower id.
    let twins = vec![queued(8, 1, 10, 0, None), queued(7, 1, 10, 0, None)];
    assert_eq!(next(&twins, 100), Next::Offer(7));
    // Jobs in flight or final are never chosen.
    let mut others = jobs.clone();
    for (j, s) in others.iter_mut().zip(JobState::ALL.into_iter().skip(1)) {
        j.state = s;
    }
    assert_eq!(next(&others, i64::MAX), Next::Idle);
    assert_eq!(next(&[], 0), Next::Idle);
}

#[test]
fn a_queued_job_past_its_deadline_fails_and_never_goes_out() {
    let jobs = vec![queued(1, 9, 0, 0, Some(500)), queued(2, 0, 0, 0, None)];
    assert_eq!(next(&jobs, 499), Next::Offer(1));
    assert_eq!(next(&jobs, 500), Next::Expire(1), "before any offer");
    // A backing-off job wakes the scheduler at its deadline, not only at its backoff's end.
    let waiting = vec![queued(3, 0, 0, 9_000, Some(2_000))];
    assert_eq!(next(&waiting, 0), Next::WaitUntil(2_000));

    let (_dir, path) = temp_store();
    let mut store = open(&path);
    let mut job = new_job("j");
    job.deadline_ms = Some(500);
    let id = store.submit(&job, 0).expect("submit");
    let jobs = store.jobs().expect("jobs");
    let Next::Expire(expired) = next(&jobs, 600) else {
        panic!("{:?}", next(&jobs, 600))
    };
    store.expire(expired, 600).expect("expire");
    let job = store.job(id).expect("job");
    assert_eq!(job.state, JobState::Failed);
    assert_eq!(job.reason.as_deref(), Some("deadline passed"));
    assert_eq!(
        store
            .history(id)
            .expect("history")
            .last()
            .map(|h| h.reason.as_str()),
        Some("deadline passed")
    );
}

#[test]
fn a_retry_that_would_wait_past_the_deadline_fails_instead() {
    let mut job = queued(1, 0, 0, 0, Some(1_500));
    job.state = JobState::Offered;
    job.attempts = 1;
    let policy = RetryPolicy::default();
    let busy = Verdict::Retry(Transient::Busy("M1 is not idle (Busy)".into()));
    assert!(matches!(
        after_record(&job, &busy, &policy, 400),
        Disposition::Requeue {
            next_try_at_ms: 1_400,
            ..
        }
    ));
    let late = after_record(&job, &busy, &policy, 600);
    assert!(
        matches!(&late, Disposition::Fail { reason } if reason.starts_with("deadline passed") && reason.contains("M1 is not idle")),
        "{late:?}"
    );
}

#[test]
fn cancel_works_from_queued_offered_and_running_and_closes_the_offer() {
    let (_dir, path) = temp_store();
    let mut store = open(&path);
    let policy = RetryPolicy::default();
    for from in [JobState::Queued, JobState::Offered, JobState::Running] {
        let id = store.submit(&new_job("j"), 0).expect("submit");
        if from != JobState::Queued {
            let offer = store.offer(id, "M1", 1).expect("offer");
            if from == JobState::Running {
                store
                    .record(
                        id,
                        &record(offer, "j", "M1", JobStatus::Committed, None),
                        &policy,
                        2,
                    )
                    .expect("committed");
            }
        }
        assert_eq!(store.job(id).expect("job").state, from);
        store.cancel(id, "operator asked", 3).expect("cancel");
        let job = store.job(id).expect("job");
        assert_eq!(job.state, JobState::Cancelled, "from {from}");
        assert_eq!(job.reason.as_deref(), Some("cancelled: operator asked"));
        assert!(store
            .offers(id)
            .expect("offers")
            .iter()
            .all(|o| o.ended_ms.is_some()));
        assert!(store.resume().expect("resume").iter().all(|r| r.job != id));
        // The robot's final record, arriving after the cancel, changes nothing.
        if let Some(offer) = job.offer.map(|o| o.offer_id) {
            let late = store.record(
                id,
                &record(offer, "j", "M1", JobStatus::Done, None),
                &policy,
                4,
            );
            assert!(late.is_err(), "{late:?}");
            assert_eq!(store.job(id).expect("job").state, JobState::Cancelled);
        }
    }
}

#[test]
fn a_lost_robot_requeues_its_job_for_another_robot() {
    let (_dir, path) = temp_store();
    let mut store: Store = open(&path);
    let policy = RetryPolicy::default();
    let id = store.submit(&new_job("j"), 0).expect("submit");
    let offer = store.offer(id, "M1", 0).expect("offer");
    store
        .record(
            id,
            &record(offer, "j", "M1", JobStatus::Committed, None),
            &policy,
            1,
        )
        .expect("committed");
    let d = store
        .lost(
            id,
            offer,
            "M1 was lost and no member took the job over",
            &policy,
            2,
        )
        .expect("lost");
    assert!(matches!(d, Disposition::Requeue { .. }), "{d:?}");
    let job = store.job(id).expect("job");
    assert_eq!((job.state, job.offer), (JobState::Queued, None));
    let again = store.offer(id, "L1", 5_000).expect("offer again");
    assert!(again > offer);
}
