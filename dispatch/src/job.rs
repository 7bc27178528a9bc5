//! A job as the dispatcher holds it, its six states and the legal transitions between them.
//!
//! ```text
//!            submit
//!              │
//!              ▼        offer (a new offer id)
//!   ┌────▶  queued ──────────────────────────▶ offered ──committed──▶ running
//!   │        │  │                               │  │ │                 │  │
//!   │        │  └─ deadline passed ─▶ failed ◀──┘  │ └─ final record ─┐ │  │
//!   │        │                          ▲          │   (done)         ▼ ▼  │
//!   │        └────── cancel ──▶ cancelled ◀────────┴── cancel ──── done    │
//!   │                                   ▲                                  │
//!   └── re-queued (busy, transient, a try that can be survived) ───────────┘
//!            (from offered or running, with backoff)
//! ```
//!
//! `done`, `failed` and `cancelled` are final: nothing leaves them. `offered -> done` is
//! legal: a dispatcher that restarted and re-attached to a robot may see the final record of
//! an offer whose `committed` record it never stored.

use capmesh_protocol::messages::to_robot::Site;
use capmesh_protocol::{JobSpec, Method};
use std::fmt;

/// The dispatcher's id of a job (the store's row id): unique in one store, never reused.
/// Not the spec's id (`JobSpec::id`, `job3c`), which many submissions may share.
pub type JobId = i64;

/// Where a job stands in the dispatcher's queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum JobState {
    /// Waiting for its turn (or for its backoff to run out).
    Queued,
    /// Offered to one robot under one offer id; no Phase 1 outcome yet.
    Offered,
    /// The robot committed a team (or works solo); no final record yet.
    Running,
    /// The final record said done.
    Done,
    /// Final without success: permanently infeasible, out of attempts, deadline passed, or a
    /// failure no other try survives.
    Failed,
    /// Cancelled by an operator.
    Cancelled,
}

impl JobState {
    /// Every state, in the order of a job's life.
    pub const ALL: [JobState; 6] = [
        JobState::Queued,
        JobState::Offered,
        JobState::Running,
        JobState::Done,
        JobState::Failed,
        JobState::Cancelled,
    ];

    /// The name in the store and in messages.
    pub fn name(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Offered => "offered",
            JobState::Running => "running",
            JobState::Done => "done",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }

    /// The state of a stored name.
    pub fn from_name(name: &str) -> Option<JobState> {
        JobState::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Nothing leaves a final state.
    pub fn is_final(self) -> bool {
        matches!(
            self,
            JobState::Done | JobState::Failed | JobState::Cancelled
        )
    }

    /// A robot holds (or may hold) the job under its current offer id: the dispatcher must
    /// not offer it to anyone else until that offer ends.
    pub fn is_in_flight(self) -> bool {
        matches!(self, JobState::Offered | JobState::Running)
    }

    /// True when `self -> to` is a legal transition (the module's diagram).
    pub fn can_go_to(self, to: JobState) -> bool {
        use JobState::*;
        matches!(
            (self, to),
            (Queued, Offered | Failed | Cancelled)
                | (Offered, Running | Queued | Done | Failed | Cancelled)
                | (Running, Queued | Done | Failed | Cancelled)
        )
    }
}

impl fmt::Display for JobState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What an operator submits.
#[derive(Debug, Clone, PartialEq)]
pub struct NewJob {
    /// What the job requires.
    pub spec: JobSpec,
    /// The method its agent matches with.
    pub method: Method,
    /// Where it is (`G^job_initial`), for a job with a task.
    pub site: Option<Site>,
    /// Higher goes first.
    pub priority: i32,
    /// Unix time in ms after which the job is not worth starting: still queued then, it
    /// fails (`deadline passed`). `None`: no deadline.
    pub deadline_ms: Option<i64>,
}

impl NewJob {
    /// `spec` at priority 0, no site, no deadline.
    pub fn new(spec: JobSpec, method: Method) -> NewJob {
        NewJob {
            spec,
            method,
            site: None,
            priority: 0,
            deadline_ms: None,
        }
    }
}

/// A job as the store holds it. Times are Unix time in ms.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    /// The dispatcher's id.
    pub id: JobId,
    /// What the job requires.
    pub spec: JobSpec,
    /// The method its agent matches with.
    pub method: Method,
    /// Where it is.
    pub site: Option<Site>,
    /// Higher goes first.
    pub priority: i32,
    /// Not worth starting after this.
    pub deadline_ms: Option<i64>,
    /// Where it stands.
    pub state: JobState,
    /// Offers made so far (the current one included).
    pub attempts: u32,
    /// Queued: not offered before this (the backoff). 0 for a fresh job.
    pub next_try_at_ms: i64,
    /// The current offer: set while offered or running, and kept after a final record (the
    /// last offer); `None` before the first offer and while re-queued.
    pub offer: Option<CurrentOffer>,
    /// Why the job is where it is (the last transition's reason).
    pub reason: Option<String>,
    /// When it was submitted.
    pub created_ms: i64,
    /// When it last changed.
    pub updated_ms: i64,
}

/// The offer a job is (or was last) in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CurrentOffer {
    /// The offer id the robot's records carry.
    pub offer_id: u64,
    /// The robot it was offered to.
    pub robot: String,
    /// The robot responsible for it now (the agent of the last `committed` record: another
    /// robot after a take-over); the one to follow after a restart.
    pub responsible: String,
}

/// One line of a job's append-only history: one transition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HistoryEntry {
    /// The job.
    pub job: JobId,
    /// 1, 2, ... in the order of the job's transitions.
    pub seq: u32,
    /// When, Unix time in ms.
    pub at_ms: i64,
    /// `None` for the submission.
    pub from: Option<JobState>,
    /// The state it went to.
    pub to: JobState,
    /// Why (`submitted`, `offered to M1 as offer 7`, the record's reason, ...).
    pub reason: String,
}

/// One offer as the store keeps it: made once, ended once.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OfferRow {
    /// The offer id: unique in the store, never reused, even after a restart.
    pub offer_id: u64,
    /// The job.
    pub job: JobId,
    /// The robot it went to.
    pub robot: String,
    /// When.
    pub offered_ms: i64,
    /// When it ended (a final record, re-queued, cancelled); `None` while open.
    pub ended_ms: Option<i64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for s in JobState::ALL {
            assert_eq!(JobState::from_name(s.name()), Some(s));
        }
        assert_eq!(JobState::from_name("lost"), None);
    }

    #[test]
    fn final_states_go_nowhere() {
        for from in JobState::ALL.into_iter().filter(|s| s.is_final()) {
            for to in JobState::ALL {
                assert!(!from.can_go_to(to), "{from} -> {to}");
            }
        }
    }

    #[test]
    fn the_legal_transitions_are_exactly_these() {
        use JobState::*;
        let legal = [
            (Queued, Offered),
            (Queued, Failed),
            (Queued, Cancelled),
            (Offered, Running),
            (Offered, Queued),
            (Offered, Done),
            (Offered, Failed),
            (Offered, Cancelled),
            (Running, Queued),
            (Running, Done),
            (Running, Failed),
            (Running, Cancelled),
        ];
        for from in JobState::ALL {
            for to in JobState::ALL {
                assert_eq!(
                    from.can_go_to(to),
                    legal.contains(&(from, to)),
                    "{from} -> {to}"
                );
            }
        }
    }
}
