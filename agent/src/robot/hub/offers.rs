//! The offers a robot holds: every offer it took as its agent (the ones running, and a bounded
//! window of the last finished ones, each with its final record), so that an offer it already
//! holds is never started again, and it can say what became of one ([`Offers::fate`]).
//! Plain data below the hub's lock: it imports only the protocol.
//!
//! # What identifies an offer
//!
//! [`OfferKey`]: who handed it over (`None` for an operator's offer, on the `offer` key),
//! the job's id, and the offer id. Offer ids come from several senders that do not know of
//! each other: operators' `capmesh inject` and `capmesh sim` (a counter from 1 per fleet
//! session), a dispatcher (its store's counter, from 1), and an agent that hands a
//! subcontract over (its `next_request_id`, seeded per robot and start). The key of an
//! operator's offer names no sender (`robot/<id>/offer/*`: access control lets only
//! operators ask there), so the robot cannot tell two operators apart; what it can tell
//! apart is the job, so an operator's offer is its job's id and its offer id, the pair every
//! record of it carries and every follower matches records by (the client's `follow`, the
//! robots' `expected_reply`). Two operators that give the same job id the same offer id are
//! taken for one offer (the second is answered as a repeat, never run twice): a dispatcher
//! next to a `capmesh inject` on one fleet should use ids of its own range. A hand-over
//! names its agent (checked against the team's token), so it is keyed by that agent too:
//! its id, from the agent's own counter, can never be taken for an operator's offer of the
//! same number.
//!
//! # Held again
//!
//! An offer the robot already holds is answered with the latest record it has of it, one
//! more `history` line saying so (`offer 7 of job2 offered again: S2 already holds it; not
//! started again`): its final record again once it finished (so whoever re-sent it learns
//! the outcome it may have missed), its `committed` record while it runs (so it follows the
//! job as after a first answer); while its Phase 1 is not over, the robot waits for that
//! record. Never a refusal that reads like a failed job: that would re-queue the job
//! elsewhere and run it twice.

use capmesh_protocol::messages::robot_to_observer::{Fate, JobRecord, JobStatus};
use capmesh_protocol::messages::to_robot::JobOffer;
use std::collections::VecDeque;

/// How many finished offers a robot remembers (with their final records), oldest forgotten
/// first: at about 2 KiB a record, half a MiB at most.
pub(crate) const FINISHED_WINDOW: usize = 256;

/// How many running offers a robot remembers: one as an agent, a few more as an agent that
/// handed a subcontract over and relays its end. More than this means records that never
/// came (a bug); the oldest is forgotten rather than memory grown.
pub(crate) const RUNNING_LIMIT: usize = 64;

/// What identifies an offer on a robot (see the module documentation).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub(crate) struct OfferKey {
    /// The agent that handed it over; `None` for an operator's offer.
    pub from: Option<String>,
    /// The job's id.
    pub job: String,
    /// The offer id.
    pub offer_id: u64,
}

impl OfferKey {
    /// The key of `offer`.
    pub fn of(offer: &JobOffer) -> OfferKey {
        OfferKey {
            from: offer.handed_over_by.as_ref().map(|h| h.agent.clone()),
            job: offer.job.id.clone(),
            offer_id: offer.offer_id,
        }
    }

    /// The key of an operator's offer `offer_id` of job `job`.
    pub fn operator(job: &str, offer_id: u64) -> OfferKey {
        OfferKey {
            from: None,
            job: job.to_string(),
            offer_id,
        }
    }
}

/// What the robot holds of one offer.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Held {
    /// Running, as its agent: the latest `committed` record, `None` while Phase 1 runs.
    Running(Option<JobRecord>),
    /// Finished: the final record.
    Finished(JobRecord),
}

/// The offers a robot took (see the module documentation).
#[derive(Debug, Default)]
pub(crate) struct Offers {
    running: VecDeque<(OfferKey, Option<JobRecord>)>,
    finished: VecDeque<(OfferKey, JobRecord)>,
}

impl Offers {
    /// What the robot holds of `key`, if anything.
    pub fn held(&self, key: &OfferKey) -> Option<Held> {
        if let Some((_, r)) = self.running.iter().find(|(k, _)| k == key) {
            return Some(Held::Running(r.clone()));
        }
        self.finished
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, r)| Held::Finished(r.clone()))
    }

    /// Takes `key` as running (no record yet); false, and nothing changes, when the robot
    /// already holds it.
    pub fn take(&mut self, key: OfferKey) -> bool {
        if self.held(&key).is_some() {
            return false;
        }
        self.running.push_back((key, None));
        if self.running.len() > RUNNING_LIMIT {
            self.running.pop_front();
        }
        true
    }

    /// A record the robot published as the agent of `key`: a `committed` one is the running
    /// offer's latest; any other ends it, into the window of finished ones (the oldest
    /// beyond [`FINISHED_WINDOW`] forgotten). A record of an offer not taken (a take-over's
    /// first) takes it.
    pub fn record(&mut self, key: OfferKey, record: &JobRecord) {
        let running = self.running.iter().position(|(k, _)| *k == key);
        if record.status == JobStatus::Committed {
            match running {
                Some(i) => self.running[i].1 = Some(record.clone()),
                None => {
                    self.finished.retain(|(k, _)| *k != key);
                    self.running.push_back((key, Some(record.clone())));
                    if self.running.len() > RUNNING_LIMIT {
                        self.running.pop_front();
                    }
                }
            }
            return;
        }
        if let Some(i) = running {
            self.running.remove(i);
        }
        self.finished.retain(|(k, _)| *k != key);
        self.finished.push_back((key, record.clone()));
        if self.finished.len() > FINISHED_WINDOW {
            self.finished.pop_front();
        }
    }

    /// What became of `key`, as the answer to a [`capmesh_protocol::messages::to_robot::WhatBecameOf`] says it.
    pub fn fate(&self, key: &OfferKey) -> Fate {
        match self.held(key) {
            None => Fate::NeverSeen,
            Some(Held::Running(r)) => Fate::Running(r.map(Box::new)),
            Some(Held::Finished(r)) => Fate::Finished(Box::new(r)),
        }
    }

    /// How many offers it holds: (running, finished).
    #[cfg(test)]
    pub fn len(&self) -> (usize, usize) {
        (self.running.len(), self.finished.len())
    }
}

/// `record` as the answer to `key` offered again to `robot`, which holds it: one more
/// history line says so.
pub(crate) fn again(robot: &str, key: &OfferKey, mut record: JobRecord) -> JobRecord {
    record.history.push(format!(
        "offer {} of {} offered again: {robot} already holds it; not started again",
        key.offer_id, key.job
    ));
    record
}

#[cfg(test)]
mod tests {
    use super::*;
    use capmesh_protocol::messages::to_robot::HandOver;
    use capmesh_protocol::{JobSpec, Method};

    fn offer(id: u64, job: &str) -> JobOffer {
        let spec = JobSpec {
            id: job.into(),
            description: String::new(),
            levels: Default::default(),
            requirements: Vec::new(),
            task: None,
        };
        JobOffer::new(id, spec, Method::Passive)
    }

    fn record(o: &JobOffer, status: JobStatus) -> JobRecord {
        let mut r = JobRecord::failed_offer(o, "S2");
        r.status = status;
        r
    }

    #[test]
    fn an_offer_is_taken_once_and_followed_to_its_final_record() {
        let mut offers = Offers::default();
        let o = offer(7, "job2");
        let key = OfferKey::of(&o);
        assert_eq!(offers.fate(&key), Fate::NeverSeen);
        assert!(offers.take(key.clone()));
        assert!(!offers.take(key.clone()), "held: not taken again");
        assert_eq!(offers.fate(&key), Fate::Running(None));
        let committed = record(&o, JobStatus::Committed);
        offers.record(key.clone(), &committed);
        assert_eq!(
            offers.held(&key),
            Some(Held::Running(Some(committed.clone())))
        );
        assert!(!offers.take(key.clone()));
        let done = record(&o, JobStatus::Done);
        offers.record(key.clone(), &done);
        assert_eq!(offers.fate(&key), Fate::Finished(Box::new(done.clone())));
        assert!(!offers.take(key.clone()), "finished: still not taken again");
        assert_eq!(offers.len(), (0, 1));
        let again = again("S2", &key, done);
        assert_eq!(again.status, JobStatus::Done);
        assert!(again
            .history
            .last()
            .unwrap()
            .contains("offer 7 of job2 offered again"));
    }

    #[test]
    fn offers_of_other_jobs_or_senders_are_other_offers() {
        let mut offers = Offers::default();
        let o = offer(7, "job2");
        assert!(offers.take(OfferKey::of(&o)));
        assert!(offers.take(OfferKey::of(&offer(7, "job3"))), "another job");
        assert!(offers.take(OfferKey::of(&offer(8, "job2"))), "another id");
        let mut handed = o.clone();
        handed.handed_over_by = Some(HandOver {
            agent: "M2".into(),
            token: 1,
        });
        assert!(offers.take(OfferKey::of(&handed)), "a hand-over of M2's");
        assert_eq!(OfferKey::operator("job2", 7), OfferKey::of(&o));
        assert_eq!(offers.len(), (4, 0));
    }

    #[test]
    fn the_window_of_finished_offers_is_bounded_oldest_forgotten_first() {
        let mut offers = Offers::default();
        for id in 0..(FINISHED_WINDOW as u64 + 10) {
            let o = offer(id, "job2");
            assert!(offers.take(OfferKey::of(&o)));
            offers.record(OfferKey::of(&o), &record(&o, JobStatus::Failed));
        }
        assert_eq!(offers.len(), (0, FINISHED_WINDOW));
        assert_eq!(offers.fate(&OfferKey::operator("job2", 0)), Fate::NeverSeen);
        assert!(matches!(
            offers.fate(&OfferKey::operator("job2", 10)),
            Fate::Finished(_)
        ));
        for id in 0..(RUNNING_LIMIT as u64 + 3) {
            offers.take(OfferKey::operator("job9", id));
        }
        assert_eq!(offers.len(), (RUNNING_LIMIT, FINISHED_WINDOW));
    }

    #[test]
    fn a_take_over_s_first_record_takes_the_offer() {
        let mut offers = Offers::default();
        let o = offer(3, "job4");
        let key = OfferKey::of(&o);
        offers.record(key.clone(), &record(&o, JobStatus::Committed));
        assert!(matches!(offers.fate(&key), Fate::Running(Some(_))));
        assert!(!offers.take(key));
    }
}
