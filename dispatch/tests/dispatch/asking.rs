//! What a robot's answer to "what became of offer N" means for a job in flight
//! ([`after_asking`]), and the store taking it: a final record the robot kept ends the job
//! as if it had just come (one offer, no second run); an offer it never saw is re-queued; no
//! answer, or one not about this offer, is nothing to go by.

use crate::support::{new_job, open, record, temp_store};
use capmesh_dispatch::{after_asking, Disposition, JobState, Learned, RetryPolicy, Store};
use capmesh_protocol::messages::robot_to_observer::{Fate, JobStatus, OfferFate};

fn answer(robot: &str, offer_id: u64, job: &str, fate: Fate) -> OfferFate {
    OfferFate {
        robot: robot.into(),
        offer_id,
        job: job.into(),
        fate,
    }
}

#[test]
fn the_robots_answer_says_what_to_do() {
    let done = record(7, "j", "S2", JobStatus::Done, None);
    let committed = record(7, "j", "S2", JobStatus::Committed, None);
    let finished = answer("S2", 7, "j", Fate::Finished(Box::new(done.clone())));
    assert_eq!(
        after_asking("S2", 7, "j", Some(&finished)),
        Learned::Final(done.clone())
    );
    let running = answer(
        "S2",
        7,
        "j",
        Fate::Running(Some(Box::new(committed.clone()))),
    );
    assert_eq!(
        after_asking("S2", 7, "j", Some(&running)),
        Learned::Running(Some(committed.clone()))
    );
    let phase1 = answer("S2", 7, "j", Fate::Running(None));
    assert_eq!(
        after_asking("S2", 7, "j", Some(&phase1)),
        Learned::Running(None)
    );
    let never = answer("S2", 7, "j", Fate::NeverSeen);
    assert!(matches!(
        after_asking("S2", 7, "j", Some(&never)),
        Learned::NeverSeen(why) if why.contains("S2 does not hold offer 7")
    ));
    // The record's status decides: a `committed` record is never taken for a final one,
    // and a final record reported as running ends the job.
    let odd = answer("S2", 7, "j", Fate::Finished(Box::new(committed.clone())));
    assert_eq!(
        after_asking("S2", 7, "j", Some(&odd)),
        Learned::Running(Some(committed))
    );
    let odd = answer("S2", 7, "j", Fate::Running(Some(Box::new(done.clone()))));
    assert_eq!(after_asking("S2", 7, "j", Some(&odd)), Learned::Final(done));
}

#[test]
fn no_answer_or_one_about_something_else_is_nothing_to_go_by() {
    let unknown = |l: Learned| matches!(l, Learned::Unknown(_));
    assert!(unknown(after_asking("S2", 7, "j", None)));
    let refused = answer("S2", 7, "j", Fate::Refused("job: must not be empty".into()));
    assert!(matches!(
        after_asking("S2", 7, "j", Some(&refused)),
        Learned::Unknown(why) if why.contains("must not be empty")
    ));
    let done = record(7, "j", "S2", JobStatus::Done, None);
    // Another robot, offer or job than asked.
    for (robot, offer, job) in [("M1", 7, "j"), ("S2", 8, "j"), ("S2", 7, "k")] {
        let a = answer(robot, offer, job, Fate::Finished(Box::new(done.clone())));
        assert!(
            unknown(after_asking("S2", 7, "j", Some(&a))),
            "{robot} {offer} {job}"
        );
    }
    // The right answer carrying another offer's, or another agent's, record.
    for r in [
        record(8, "j", "S2", JobStatus::Done, None),
        record(7, "k", "S2", JobStatus::Done, None),
        record(7, "j", "M1", JobStatus::Done, None),
    ] {
        let a = answer("S2", 7, "j", Fate::Finished(Box::new(r)));
        assert!(unknown(after_asking("S2", 7, "j", Some(&a))));
    }
}

/// A job the store holds as running (or only offered: its `committed` record was never
/// stored) whose final record the robot kept: stored, the job is done with its one offer.
#[test]
fn a_final_record_learned_by_asking_ends_the_job_with_its_one_offer() {
    let policy = RetryPolicy::default();
    for committed_first in [true, false] {
        let (_dir, path) = temp_store();
        let mut store: Store = open(&path);
        let id = store.submit(&new_job("j"), 0).expect("submit");
        let offer = store.offer(id, "S2", 1).expect("offer");
        if committed_first {
            let c = record(offer, "j", "S2", JobStatus::Committed, None);
            store.record(id, &c, &policy, 2).expect("committed");
        }
        let kept = record(offer, "j", "S2", JobStatus::Done, None);
        let fate = answer("S2", offer, "j", Fate::Finished(Box::new(kept)));
        let Learned::Final(r) = after_asking("S2", offer, "j", Some(&fate)) else {
            panic!("a final record");
        };
        assert_eq!(
            store.record(id, &r, &policy, 3).expect("stored"),
            Disposition::Done
        );
        let job = store.job(id).expect("job");
        assert_eq!((job.state, job.attempts), (JobState::Done, 1));
        assert_eq!(store.offers(id).expect("offers").len(), 1);
    }
}

#[test]
fn an_offer_the_robot_never_saw_is_requeued() {
    let policy = RetryPolicy::default();
    let (_dir, path) = temp_store();
    let mut store: Store = open(&path);
    let id = store.submit(&new_job("j"), 0).expect("submit");
    let offer = store.offer(id, "S2", 1).expect("offer");
    let fate = answer("S2", offer, "j", Fate::NeverSeen);
    let Learned::NeverSeen(why) = after_asking("S2", offer, "j", Some(&fate)) else {
        panic!("never seen");
    };
    let d = store.lost(id, offer, &why, &policy, 2).expect("lost");
    assert!(
        matches!(&d, Disposition::Requeue { reason, .. } if reason.contains("does not hold offer")),
        "{d:?}"
    );
    assert_eq!(store.job(id).expect("job").state, JobState::Queued);
}
