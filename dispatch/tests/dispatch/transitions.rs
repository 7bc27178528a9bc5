//! Every legal transition through the store, and illegal ones refused without a change.

use crate::support::{new_job, open, record, temp_store};
use capmesh_dispatch::{DispatchError, Disposition, JobState, RetryPolicy, Store};
use capmesh_protocol::messages::robot_to_observer::JobStatus;

/// A job brought to `state` the legal way; returns its id and current offer id (if any).
fn job_in(store: &mut Store, state: JobState, t: &mut i64) -> (i64, Option<u64>) {
    *t += 1;
    let id = store.submit(&new_job("j"), *t).expect("submit");
    if state == JobState::Queued {
        return (id, None);
    }
    *t += 1;
    let offer = store.offer(id, "M1", *t).expect("offer");
    *t += 1;
    match state {
        JobState::Offered => {}
        JobState::Running => {
            store.apply(id, offer, &run("M1"), *t).expect("running");
        }
        JobState::Done => {
            store
                .apply(id, offer, &Disposition::Done, *t)
                .expect("done");
        }
        JobState::Failed => {
            store.apply(id, offer, &fail("no"), *t).expect("failed");
        }
        JobState::Cancelled => store.cancel(id, "test", *t).expect("cancel"),
        JobState::Queued => unreachable!(),
    }
    (id, Some(offer))
}

fn run(robot: &str) -> Disposition {
    Disposition::Run {
        responsible: robot.to_string(),
    }
}

fn fail(why: &str) -> Disposition {
    Disposition::Fail {
        reason: why.to_string(),
    }
}

fn requeue() -> Disposition {
    Disposition::Requeue {
        next_try_at_ms: 500,
        reason: "busy".into(),
    }
}

/// Tries `from -> to` with the store call that asks for it; Ok(()) when the store took it.
fn attempt(
    store: &mut Store,
    from: JobState,
    to: JobState,
    t: &mut i64,
) -> Result<(), DispatchError> {
    let (id, offer) = job_in(store, from, t);
    *t += 1;
    let offer = offer.unwrap_or(0);
    let result = match to {
        JobState::Queued => store.apply(id, offer, &requeue(), *t).map(drop),
        JobState::Offered => store.offer(id, "L1", *t).map(drop),
        JobState::Running => store.apply(id, offer, &run("M1"), *t).map(drop),
        JobState::Done => store.apply(id, offer, &Disposition::Done, *t).map(drop),
        JobState::Failed if from == JobState::Queued => store.expire(id, *t),
        JobState::Failed => store.apply(id, offer, &fail("x"), *t).map(drop),
        JobState::Cancelled => store.cancel(id, "operator", *t),
    };
    let after = store.job(id).expect("job");
    match &result {
        Ok(()) => {
            // A take-over keeps a running job running; every other success lands on `to`.
            assert_eq!(after.state, to, "{from} -> {to}");
            let h = store.history(id).expect("history");
            let last = h.last().expect("a line");
            assert_eq!((last.from, last.to), (Some(from), to), "{from} -> {to}");
        }
        Err(_) => assert_eq!(
            after.state, from,
            "{from} -> {to} refused but changed the job"
        ),
    }
    result
}

#[test]
fn every_legal_transition_is_taken_and_every_illegal_one_refused() {
    let (_dir, path) = temp_store();
    let mut store = open(&path);
    let mut t = 0;
    for from in JobState::ALL {
        for to in JobState::ALL {
            if from == to {
                continue;
            }
            let result = attempt(&mut store, from, to, &mut t);
            if from.can_go_to(to) {
                assert!(result.is_ok(), "{from} -> {to}: {result:?}");
            } else {
                assert!(result.is_err(), "{from} -> {to} was allowed");
            }
        }
    }
}

#[test]
fn an_illegal_transition_is_an_error_that_names_it_and_writes_nothing() {
    let (_dir, path) = temp_store();
    let mut store = open(&path);
    let mut t = 0;
    let (id, offer) = job_in(&mut store, JobState::Done, &mut t);
    let before = store.history(id).expect("history");
    let err = store
        .cancel(id, "too late", 99)
        .expect_err("done cannot be cancelled");
    assert!(
        matches!(
            err,
            DispatchError::IllegalTransition {
                from: JobState::Done,
                to: JobState::Cancelled,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("done -> cancelled"), "{err}");
    // The done job's offer is closed: a late record of it is stale, not a transition.
    let late = store.apply(id, offer.expect("offered"), &requeue(), 100);
    assert!(
        matches!(late, Err(DispatchError::StaleOffer { .. })),
        "{late:?}"
    );
    assert_eq!(store.history(id).expect("history"), before);
    let (queued, _) = job_in(&mut store, JobState::Queued, &mut t);
    assert!(matches!(
        store.expire(id, 101),
        Err(DispatchError::IllegalTransition { .. })
    ));
    // A queued job has no offer: a record for it is stale.
    assert!(matches!(
        store.apply(queued, 1, &Disposition::Done, 102),
        Err(DispatchError::StaleOffer { current: None, .. })
    ));
    // Only a queued job expires: an offered one past its deadline is the robot's.
    let (offered, _) = job_in(&mut store, JobState::Offered, &mut t);
    assert!(matches!(
        store.expire(offered, 103),
        Err(DispatchError::IllegalTransition {
            from: JobState::Offered,
            to: JobState::Failed,
            ..
        })
    ));
    assert_eq!(store.job(offered).expect("job").state, JobState::Offered);
    assert!(matches!(store.job(999), Err(DispatchError::NoSuchJob(999))));
    assert!(matches!(
        store.cancel(999, "x", 1),
        Err(DispatchError::NoSuchJob(999))
    ));
}

#[test]
fn a_record_of_an_earlier_offer_is_stale() {
    let (_dir, path) = temp_store();
    let mut store = open(&path);
    let policy = RetryPolicy::default();
    let id = store.submit(&new_job("j"), 0).expect("submit");
    let first = store.offer(id, "M1", 1).expect("offer");
    store
        .record(
            id,
            &record(
                first,
                "j",
                "M1",
                JobStatus::Failed,
                Some("M1 is not idle (Busy)"),
            ),
            &policy,
            2,
        )
        .expect("busy");
    let t = store.job(id).expect("job").next_try_at_ms;
    let second = store.offer(id, "L1", t).expect("offer again");
    assert_ne!(first, second);
    // M1's late "done" for the first offer must not finish the job L1 is doing.
    let late = store.record(
        id,
        &record(first, "j", "M1", JobStatus::Done, None),
        &policy,
        t + 1,
    );
    assert!(
        matches!(late, Err(DispatchError::StaleOffer { offer_id, current: Some(c), .. }) if offer_id == first && c == second),
        "{late:?}"
    );
    assert_eq!(store.job(id).expect("job").state, JobState::Offered);
}

#[test]
fn a_take_over_moves_the_responsible_robot_and_says_so() {
    let (_dir, path) = temp_store();
    let mut store = open(&path);
    let policy = RetryPolicy::default();
    let id = store.submit(&new_job("j"), 0).expect("submit");
    let offer = store.offer(id, "M2", 1).expect("offer");
    store
        .record(
            id,
            &record(offer, "j", "M2", JobStatus::Committed, None),
            &policy,
            2,
        )
        .expect("committed");
    store
        .record(
            id,
            &record(offer, "j", "S1", JobStatus::Committed, None),
            &policy,
            3,
        )
        .expect("taken over");
    let job = store.job(id).expect("job");
    assert_eq!(job.state, JobState::Running);
    let current = job.offer.expect("an offer");
    assert_eq!(
        (current.robot.as_str(), current.responsible.as_str()),
        ("M2", "S1")
    );
    let last = store.history(id).expect("history").pop().expect("a line");
    assert_eq!(
        (last.from, last.to),
        (Some(JobState::Running), JobState::Running)
    );
    assert!(
        last.reason.contains("S1 responsible (was M2)"),
        "{}",
        last.reason
    );
    assert_eq!(store.resume().expect("resume")[0].robot, "S1");
}
