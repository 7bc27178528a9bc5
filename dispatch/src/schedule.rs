//! The dispatcher's decisions, as pure functions of the jobs and the clock (no I/O, no clock
//! of their own: every function takes `now_ms`): which queued job goes next ([`next`]), what
//! a robot's record means for its job ([`classify`], [`after_record`]), how long a re-queued
//! job waits ([`RetryPolicy::backoff_ms`]), what to do, after a restart, with the jobs
//! that were in flight ([`resume`]), and what a robot's answer to "what became of offer N"
//! means for its job ([`after_asking`]).
//!
//! # Infeasible, transient or permanent
//!
//! An agent's `infeasible` record judges the job *from where it stands*: against the idle
//! robots of its neighbourhood at that moment (every reason `capmesh_core` writes says
//! "idle neighbour(s)"). So "infeasible" is transient unless nothing could change it: the
//! job itself is invalid, or the agent's whole pool lacks a capability (Method 2's "even the
//! agent with all N assemblable idle neighbour(s) lacks perception type 3 (needs 1, all have
//! 0)") while no robot of the fleet was busy with another of this dispatcher's jobs
//! ([`Sight::others_in_flight`]). That last judgment is only as good as its premises: the
//! agent's neighbourhood is the fleet (one scope, `capmesh-agent --scope lab`) and this
//! dispatcher is the only one giving work. [`Infeasible`] says which kind, and why.
//!
//! # Reading the record's reason (a stopgap)
//!
//! A [`JobRecord`] carries its reason as text only, so [`classify`] matches the phrases the
//! robot writes. This is a stopgap until the record carries a machine-readable reason (a
//! `ReasonKind` beside `reason`, a protocol change); the phrases and where they map, with
//! where the robot writes them:
//!
//! The first row that matches, top to bottom, decides (a reason that quotes another, as the
//! client's own final record quotes every refusal, matches its own row first):
//!
//! | status | reason contains | written by | verdict |
//! |---|---|---|---|
//! | failed | starts with `job <spec id>: ` (the spec failed validation) | `agent.rs` `become_agent` | final: [`Permanent::InvalidJob`] |
//! | failed | `takes job offers on` (sent on the wrong key) | `robot.rs` `handle_rpc` | final: [`Final::Misaddressed`] |
//! | failed | `there is no lane` (a planner bug) | `capmesh_core::plan::planner` | final: [`Final::Bug`] |
//! | failed | `lost helper`, `vanished`, `did not take the job over`, `did not answer the handover`, `records stopped` | `agent/supervise.rs` | retry: [`Transient::TeamLost`] |
//! | failed | `was lost and nobody took the job over`, `no final record within` | `capmesh_client::follow` (its own final record) | retry: [`Transient::TeamLost`] |
//! | failed | `already holds offer` (the robot runs that very offer: sent again while its Phase 1 was not over) | `agent/src/robot/hub.rs` `held_again` | [`Verdict::Committed`]: follow it, never offer it elsewhere |
//! | failed | `is not idle` | `agent.rs` `become_agent` | retry: [`Transient::Busy`] |
//! | failed | `is low on battery` | `agent.rs` `become_agent` | retry: [`Transient::Busy`] |
//! | failed | `is overloaded` | `robot.rs` `shed` | retry: [`Transient::Busy`] |
//! | failed | `acceptances kept failing` (no team, or no replacement) | `agent.rs` `lead`, `agent/supervise.rs` `no_replacement` | retry: [`Transient::Contention`] |
//! | failed | ` could not ` (a step of the plan failed in the world) | `capmesh_core::plan::planner` | retry: [`Transient::WorkFailed`] |
//! | failed | anything else, or no reason | | retry: [`Transient::Unknown`] (the attempt limit bounds it) |
//! | infeasible | `lacks` + `all have` (the pool lacks a type), no other job in flight | `capmesh_core::active` | final: [`Permanent::FleetLacks`] |
//! | infeasible | anything else (`idle neighbour`, `granted`, `asks for solo`, ...) | `capmesh_core::{passive, active, decision}` | retry: [`Transient::NeighboursBusy`] |
//!
//! # Resuming after a crash
//!
//! An offer carries its id (`JobOffer::offer_id`), and every record of it carries the same
//! id, whichever robot ends up its agent. A job that was `offered` or `running` when the
//! dispatcher died may be held by that robot right now: offering it to a second robot would
//! run it twice. So after a restart [`resume`] returns, for each such job, a [`Resume`]
//! ("follow robot X for offer O of job J"), never a new offer: the dispatcher re-attaches to
//! the robot responsible for it and asks it what became of the offer (robots hold the offers
//! they took, running and a window of finished ones, and never start one twice):
//! [`after_asking`] turns the answer into what to do. A final record the robot kept is
//! stored as if it had just come; a running offer is followed to its final record; an offer
//! the robot never saw is re-queued; a robot that does not answer (gone, or of a build that
//! does not know the question) is followed as before, and the job re-queued only after that
//! robot's final record says so, or after the robot is lost and no successor speaks up
//! ([`Transient::TeamLost`]). The same question is asked when an offer got no answer in
//! time, before it is taken for lost.

use crate::job::{Job, JobId, JobState};
use capmesh_protocol::messages::robot_to_observer::{Fate, JobRecord, JobStatus, OfferFate};

/// How re-queued jobs wait and how often a job is tried.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RetryPolicy {
    /// The wait after the first failed attempt; each further attempt doubles it.
    pub base_ms: i64,
    /// The longest wait.
    pub cap_ms: i64,
    /// Offers made in all before a job that keeps failing transiently fails for good.
    pub max_attempts: u32,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        RetryPolicy {
            base_ms: 1_000,
            cap_ms: 60_000,
            max_attempts: 10,
        }
    }
}

impl RetryPolicy {
    /// The wait before the next offer of a job that has had `attempts` offers (>= 1):
    /// `base_ms * 2^(attempts - 1)`, at most `cap_ms` (no overflow however many attempts).
    pub fn backoff_ms(&self, attempts: u32) -> i64 {
        let doublings = attempts.saturating_sub(1).min(62);
        self.base_ms
            .max(0)
            .saturating_mul(1_i64 << doublings)
            .min(self.cap_ms.max(0))
    }
}

/// Why a job was infeasible.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Infeasible {
    /// Another try can succeed: the robots it needs were busy, held or out of reach.
    Transient(Transient),
    /// No robot of this fleet can ever do it.
    Permanent(Permanent),
}

/// A reason another try can survive.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Transient {
    /// The robot offered the job was not idle (busy, held, low battery, overloaded).
    Busy(String),
    /// Infeasible from where the agent stood: its idle neighbours could not help, and
    /// others may be idle later.
    NeighboursBusy(String),
    /// Acceptances kept failing: helpers taken by other agents' rounds meanwhile.
    Contention(String),
    /// The team (or the robot responsible) was lost and nobody took the job over.
    TeamLost(String),
    /// A step of the work failed in the world.
    WorkFailed(String),
    /// A failure this crate does not recognise (see the module's table).
    Unknown(String),
}

impl Transient {
    /// The robot's (or the dispatcher's) words.
    pub fn text(&self) -> &str {
        match self {
            Transient::Busy(t)
            | Transient::NeighboursBusy(t)
            | Transient::Contention(t)
            | Transient::TeamLost(t)
            | Transient::WorkFailed(t)
            | Transient::Unknown(t) => t,
        }
    }
}

/// A reason no robot of the fleet can ever get past.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Permanent {
    /// The job's spec is invalid (the robot's validation says what).
    InvalidJob(String),
    /// The whole fleet lacks a capability the job requires (what is missing).
    FleetLacks(String),
}

impl Permanent {
    /// The robot's words.
    pub fn text(&self) -> &str {
        match self {
            Permanent::InvalidJob(t) | Permanent::FleetLacks(t) => t,
        }
    }
}

/// A failure that is final but is no judgment of the job: retrying repeats it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Final {
    /// Permanently infeasible.
    Infeasible(Permanent),
    /// The offer went to a key robots do not take offers on (a dispatcher bug).
    Misaddressed(String),
    /// The robot hit a bug of its own.
    Bug(String),
}

impl Final {
    /// The robot's words.
    pub fn text(&self) -> &str {
        match self {
            Final::Infeasible(p) => p.text(),
            Final::Misaddressed(t) | Final::Bug(t) => t,
        }
    }
}

/// What one record means for its job.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// `committed`: the job is running, `agent` responsible for it.
    Committed {
        /// The robot responsible (the record's agent).
        agent: String,
    },
    /// `done`.
    Done,
    /// Infeasible or failed, but another try can survive it.
    Retry(Transient),
    /// Infeasible or failed for good.
    Final(Final),
}

/// What the dispatcher knew when a record came, beyond the record itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Sight {
    /// Other jobs of this dispatcher were offered or running then: robots of the fleet were
    /// busy, so "the pool lacks it" may only mean "the idle pool lacks it".
    pub others_in_flight: bool,
}

/// What `record` means for its job (the module's table).
pub fn classify(record: &JobRecord, sight: Sight) -> Verdict {
    let text = record.reason.clone().unwrap_or_default();
    match record.status {
        JobStatus::Committed => Verdict::Committed {
            agent: record.agent.clone(),
        },
        JobStatus::Done => Verdict::Done,
        JobStatus::Infeasible => {
            let whole_pool_lacks = text.contains(" lacks ") && text.contains("all have");
            if whole_pool_lacks && !sight.others_in_flight {
                Verdict::Final(Final::Infeasible(Permanent::FleetLacks(text)))
            } else {
                Verdict::Retry(Transient::NeighboursBusy(text))
            }
        }
        JobStatus::Failed => classify_failure(&record.job, &record.agent, text),
    }
}

fn classify_failure(spec_id: &str, agent: &str, text: String) -> Verdict {
    let has = |p: &str| text.contains(p);
    if text.starts_with(&format!("job {spec_id}: ")) {
        Verdict::Final(Final::Infeasible(Permanent::InvalidJob(text)))
    } else if has("takes job offers on") {
        Verdict::Final(Final::Misaddressed(text))
    } else if has("there is no lane") {
        Verdict::Final(Final::Bug(text))
    } else if has("lost helper")
        || has("vanished")
        || has("did not take the job over")
        || has("did not answer the handover")
        || has("records stopped")
        || has("was lost and nobody took the job over")
        || has("no final record within")
    {
        // Before the busy phrases: these reasons quote others (the client's own final
        // record lists every refusal of its re-offers: `L1: L1 is not idle (Busy)`).
        Verdict::Retry(Transient::TeamLost(text))
    } else if has("already holds offer") {
        // The robot holds this very offer and runs it: offering it elsewhere would run it
        // twice. (After the team-lost phrases: a follower's own final record
        // may quote a re-offer's refusal.)
        Verdict::Committed {
            agent: agent.to_string(),
        }
    } else if has("is not idle") || has("is low on battery") || has("is overloaded") {
        Verdict::Retry(Transient::Busy(text))
    } else if has("acceptances kept failing") {
        Verdict::Retry(Transient::Contention(text))
    } else if has(" could not ") {
        Verdict::Retry(Transient::WorkFailed(text))
    } else {
        Verdict::Retry(Transient::Unknown(text))
    }
}

/// What to do with a job after a verdict on its current offer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Disposition {
    /// Offered -> running (or, running, a take-over: the responsible robot changed).
    Run {
        /// The robot responsible now.
        responsible: String,
    },
    /// Back in the queue, not offered before `next_try_at_ms`.
    Requeue {
        /// When it may be offered again.
        next_try_at_ms: i64,
        /// Why (the history's line).
        reason: String,
    },
    /// Done.
    Done,
    /// Failed for good.
    Fail {
        /// Why (the history's line).
        reason: String,
    },
}

/// What `verdict` on `job`'s current offer does to it: a retry is re-queued with backoff
/// unless the job is out of attempts or past its deadline (then it fails, saying which and
/// the last reason); a final verdict fails it.
pub fn after_record(
    job: &Job,
    verdict: &Verdict,
    policy: &RetryPolicy,
    now_ms: i64,
) -> Disposition {
    match verdict {
        Verdict::Committed { agent } => Disposition::Run {
            responsible: agent.clone(),
        },
        Verdict::Done => Disposition::Done,
        Verdict::Final(f) => Disposition::Fail {
            reason: format!("final: {}", f.text()),
        },
        Verdict::Retry(t) => {
            if job.attempts >= policy.max_attempts {
                return Disposition::Fail {
                    reason: format!(
                        "out of attempts ({} of {}); last: {}",
                        job.attempts,
                        policy.max_attempts,
                        t.text()
                    ),
                };
            }
            let next_try_at_ms = now_ms.saturating_add(policy.backoff_ms(job.attempts));
            if job.deadline_ms.is_some_and(|d| next_try_at_ms >= d) {
                return Disposition::Fail {
                    reason: format!("deadline passed before another try; last: {}", t.text()),
                };
            }
            Disposition::Requeue {
                next_try_at_ms,
                reason: format!("re-queued (attempt {}): {}", job.attempts, t.text()),
            }
        }
    }
}

/// The scheduler's next move over the queue.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Next {
    /// Offer this job now.
    Offer(JobId),
    /// This queued job's deadline passed: fail it (`deadline passed`).
    Expire(JobId),
    /// Nothing is due; wake at this time (a backoff ends or a deadline comes).
    WaitUntil(i64),
    /// Nothing is queued.
    Idle,
}

/// The reason [`Next::Expire`] gives.
pub const DEADLINE_PASSED: &str = "deadline passed";

/// Which queued job goes next: a job whose deadline passed first (it fails); then, among
/// jobs whose backoff is over, the highest priority, then the oldest, then the lowest id.
/// Jobs that are offered or running are never chosen (one offer at a time per job).
pub fn next<'a>(jobs: impl IntoIterator<Item = &'a Job>, now_ms: i64) -> Next {
    let queued: Vec<&Job> = jobs
        .into_iter()
        .filter(|j| j.state == JobState::Queued)
        .collect();
    if let Some(expired) = queued
        .iter()
        .filter(|j| j.deadline_ms.is_some_and(|d| d <= now_ms))
        .min_by_key(|j| (j.deadline_ms, j.id))
    {
        return Next::Expire(expired.id);
    }
    if let Some(due) = queued
        .iter()
        .filter(|j| j.next_try_at_ms <= now_ms)
        .min_by_key(|j| (std::cmp::Reverse(j.priority), j.created_ms, j.id))
    {
        return Next::Offer(due.id);
    }
    queued
        .iter()
        .map(|j| match j.deadline_ms {
            Some(d) => j.next_try_at_ms.min(d),
            None => j.next_try_at_ms,
        })
        .min()
        .map_or(Next::Idle, Next::WaitUntil)
}

/// A job that was in flight when the dispatcher stopped: follow `robot` for `offer_id`
/// instead of offering the job again.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Resume {
    /// The job.
    pub job: JobId,
    /// Its current offer.
    pub offer_id: u64,
    /// The robot responsible for it (the last `committed` record's agent, else the robot
    /// it was offered to).
    pub robot: String,
    /// `offered` (ask the robot for its Phase 1 outcome) or `running` (follow it to its
    /// final record).
    pub state: JobState,
}

/// The jobs to re-attach to after a restart, by id: every `offered` or `running` one.
pub fn resume<'a>(jobs: impl IntoIterator<Item = &'a Job>) -> Vec<Resume> {
    let mut out: Vec<Resume> = jobs
        .into_iter()
        .filter(|j| j.state.is_in_flight())
        .filter_map(|j| {
            j.offer.as_ref().map(|o| Resume {
                job: j.id,
                offer_id: o.offer_id,
                robot: o.responsible.clone(),
                state: j.state,
            })
        })
        .collect();
    out.sort_by_key(|r| r.job);
    out
}

/// What a robot's answer to "what became of offer N" (or its silence) means for a job in
/// flight under that offer ([`after_asking`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Learned {
    /// The offer finished: its final record, to store as any record ([`after_record`]).
    Final(JobRecord),
    /// The robot runs it as its agent: follow it to its final record, from its latest
    /// record (`committed`), or `None` while its Phase 1 is not over.
    Running(Option<JobRecord>),
    /// The robot does not hold it (never offered to it, refused, or forgotten in a restart):
    /// nobody runs it there; re-queue it, for this reason.
    NeverSeen(String),
    /// No answer to go by (none came, the question was refused, or the answer is not about
    /// this offer), and why: do what the dispatcher did before it could ask.
    Unknown(String),
}

/// What `answer`, robot `robot`'s answer to "what became of offer `offer_id` of job
/// `spec_id`" (`None`: it gave none), means for the job: a record of another robot or offer
/// is not believed ([`Learned::Unknown`]); a record's status decides over the answer's kind
/// (a `committed` record is running, any other final), so the store never takes a
/// `committed` record for a final one.
pub fn after_asking(
    robot: &str,
    offer_id: u64,
    spec_id: &str,
    answer: Option<&OfferFate>,
) -> Learned {
    let Some(answer) = answer else {
        return Learned::Unknown(format!(
            "{robot} did not answer what became of offer {offer_id}"
        ));
    };
    if answer.robot != robot || answer.offer_id != offer_id || answer.job != spec_id {
        return Learned::Unknown(format!(
            "an answer of {} about offer {} of {}, not {robot}'s about offer {offer_id} of {spec_id}",
            answer.robot, answer.offer_id, answer.job
        ));
    }
    let record = match &answer.fate {
        Fate::NeverSeen => {
            return Learned::NeverSeen(format!(
                "{robot} does not hold offer {offer_id} (never seen, or forgotten in a restart)"
            ))
        }
        Fate::Refused(why) => {
            return Learned::Unknown(format!("{robot} refused the question: {why}"))
        }
        Fate::Running(None) => return Learned::Running(None),
        Fate::Running(Some(r)) | Fate::Finished(r) => r,
    };
    if record.offer_id != offer_id || record.job != spec_id || record.agent != robot {
        return Learned::Unknown(format!(
            "{robot} answered with {}'s record of offer {} of {}",
            record.agent, record.offer_id, record.job
        ));
    }
    if record.status == JobStatus::Committed {
        Learned::Running(Some((**record).clone()))
    } else {
        Learned::Final((**record).clone())
    }
}
