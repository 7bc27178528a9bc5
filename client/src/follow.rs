//! Following an offered job to its one final record, as whoever offered it does (`capmesh
//! sim`'s orchestrator, `capmesh inject --follow`, a user's dispatcher): no job is silently
//! dropped.
//!
//! Every record of one offered job carries its `offer_id`, whichever robot ends up its agent.
//! [`Client::follow`] reads them from `robot/*/decision` (a subscriber declared before the
//! offer, [`Client::subscribe_records`]) and watches, in the client's presence, the
//! liveliness token of the robot responsible for the job: the agent of the last `committed`
//! record. When that robot is lost:
//! - a member of its team that takes the job over says so at once (a `committed` record
//!   from another robot, `taken over by S1 after M2 was lost`): the successor is followed;
//! - when no such record comes within [`FollowOptions::takeover_grace`] (no survivor, or a
//!   team without a shared graph), the job is **re-offered** with the same `offer_id` to
//!   another live robot, chosen by the caller ([`Reoffer`]), which starts Phase 1 afresh
//!   (a robot that refuses it, or finds it infeasible from where it stands, passes it on to
//!   the next candidate);
//!   its records say so in their `history` (`re-offered to L1 after M2 was lost and no
//!   member took the job over`).
//!
//! - when the lost robot had handed the job over (a subcontract), the helper it handed it
//!   to is doing it: its final record of the job is the job's (`finished by S1, to whom S2
//!   had handed it over, after S2 was lost`); only when that helper is gone too is the job
//!   re-offered.
//!
//! The first record of the offer that is not `committed` (done, failed, infeasible) is the
//! final one. When no robot takes a re-offer, [`Client::follow`] makes the final record
//! itself: failed, with the reason.

use crate::{Client, ClientError};
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::Message;
use std::collections::BTreeSet;
use std::future::Future;
use std::time::Duration;

/// A subscriber to the fleet's records (`robot/*/decision`), declared
/// `.with(flume::unbounded())`. Unbounded on purpose: zenoh's default FIFO (256 samples)
/// blocks the session's receiving thread while it is full, and a task that follows one job
/// among many (50 jobs at once in `experiment throughput`, each with its own subscriber to
/// every robot's records) is not draining it while it awaits that job's offer, whose reply
/// needs that very thread: the session deadlocked (seen in a 1000-robot throughput run).
/// A subscriber lives as long as its job is followed, so what it holds stays bounded.
pub type Records = zenoh::pubsub::Subscriber<flume::Receiver<zenoh::sample::Sample>>;

/// Passes over the live robots when re-offering a lost job.
const REOFFER_PASSES: usize = 3;

/// The pause between two passes.
const REOFFER_PAUSE: Duration = Duration::from_secs(1);

/// How [`Client::follow`] waits and re-offers.
#[derive(Debug, Clone)]
pub struct FollowOptions {
    /// How long after the responsible robot is lost a successor may take to say it took the
    /// job over, before the job is re-offered.
    pub takeover_grace: Duration,
    /// The most robots a lost job is re-offered to, in all.
    pub max_reoffers: u32,
    /// How long one re-offer may take to be answered (its Phase 1 outcome).
    pub offer_timeout: Duration,
    /// The longest the whole job may take, from the first record to the final one.
    pub job_timeout: Duration,
}

impl Default for FollowOptions {
    fn default() -> Self {
        Self {
            takeover_grace: Duration::from_secs(3),
            max_reoffers: 24,
            offer_timeout: Duration::from_secs(30),
            job_timeout: Duration::from_secs(300),
        }
    }
}

/// What the caller knows about re-offering a lost job.
pub trait Reoffer: Sync {
    /// The robots to re-offer the job to, best first, among the `live` ones (never one in
    /// `lost`).
    fn candidates(&self, live: &BTreeSet<String>, lost: &BTreeSet<String>) -> Vec<String>;

    /// The offer as it should go out now (e.g. the site as the world holds it now).
    fn refresh(&self, offer: &mut JobOffer);
}

/// Re-offers to any live robot, lowest id first, with the offer as it was.
#[derive(Debug, Clone, Copy, Default)]
pub struct AnyLiveRobot;

impl Reoffer for AnyLiveRobot {
    fn candidates(&self, live: &BTreeSet<String>, lost: &BTreeSet<String>) -> Vec<String> {
        live.difference(lost).cloned().collect()
    }

    fn refresh(&self, _offer: &mut JobOffer) {}
}

/// How a followed job ended.
#[derive(Debug, Clone)]
pub struct Followed {
    /// The final record.
    pub record: JobRecord,
    /// Robots it was re-offered to.
    pub reoffers: u32,
    /// Robots found lost while they were responsible for it: by this session's liveliness,
    /// or because another robot took the job over (its record names it as the agent).
    pub lost: Vec<String>,
    /// Robots that did not take a re-offer, and why.
    pub refusals: Vec<String>,
}

impl Client {
    /// Subscribes to the fleet's records (`robot/*/decision`), for [`Client::follow`]:
    /// declare it before the offer, so that no record of it slips by.
    pub async fn subscribe_records(&self) -> Result<Records, ClientError> {
        const WHAT: &str = "records subscriber";
        tokio::time::timeout(
            Duration::from_secs(5),
            self.session
                .declare_subscriber(self.keys.all_decisions())
                .with(flume::unbounded()),
        )
        .await
        .map_err(|_| ClientError::SubscribeTimeout { what: WHAT })?
        .map_err(|e| ClientError::Subscribe {
            what: WHAT,
            reason: capmesh_mesh::tidy(&e.to_string()),
        })
    }

    /// Follows `offer`, whose Phase 1 outcome was `first` (a `committed` record), to its
    /// final record (see the module documentation), or until `shutdown` resolves
    /// ([`ClientError::Shutdown`]). `records` must have been declared before the offer went
    /// out.
    pub async fn follow(
        &self,
        records: &Records,
        offer: &JobOffer,
        first: JobRecord,
        opts: &FollowOptions,
        reoffer: &dyn Reoffer,
        shutdown: impl Future<Output = ()>,
    ) -> Result<Followed, ClientError> {
        let job = Following {
            records,
            opts,
            reoffer,
        };
        tokio::select! {
            followed = self.follow_to_the_end(job, offer, first) => followed,
            () = shutdown => Err(ClientError::Shutdown),
        }
    }

    async fn follow_to_the_end(
        &self,
        job: Following<'_>,
        offer: &JobOffer,
        first: JobRecord,
    ) -> Result<Followed, ClientError> {
        let Following {
            records,
            opts,
            reoffer,
        } = job;
        let deadline = tokio::time::Instant::now() + opts.job_timeout;
        let mut responsible = first.agent.clone();
        let mut lost: Vec<String> = Vec::new();
        let mut reoffers = 0;
        let mut offer = offer.clone();
        let mut latest = first;
        'follow: loop {
            let mut gone = !self.appears(&responsible).await;
            loop {
                if gone {
                    break;
                }
                let next = tokio::time::timeout_at(deadline, async {
                    tokio::select! {
                        r = next_record(records, offer.offer_id) => Event::Record(r.map(Box::new)),
                        () = self.presence.wait_until_gone(&responsible) => Event::Lost,
                    }
                })
                .await;
                match next {
                    Err(_) => {
                        return Ok(Followed {
                            record: synthetic(
                                &latest,
                                format!(
                                    "no final record within {:?} ({responsible} was responsible)",
                                    opts.job_timeout
                                ),
                            ),
                            reoffers,
                            lost,
                            refusals: Vec::new(),
                        })
                    }
                    Ok(Event::Record(None)) => {
                        return Err(ClientError::SubscriberClosed {
                            what: "records subscriber",
                        })
                    }
                    Ok(Event::Record(Some(r))) if r.status != JobStatus::Committed => {
                        return Ok(Followed {
                            record: *r,
                            reoffers,
                            lost,
                            refusals: Vec::new(),
                        })
                    }
                    Ok(Event::Record(Some(r))) => {
                        let moved = r.agent != responsible;
                        if moved && !lost.contains(&responsible) {
                            // Another robot speaks for this offer: a member took the job
                            // over, which it does only once it found the agent lost. Its
                            // record can come before this session sees the agent's token go.
                            lost.push(responsible.clone());
                        }
                        responsible = r.agent.clone();
                        latest = *r;
                        if moved {
                            continue 'follow;
                        }
                    }
                    Ok(Event::Lost) => gone = true,
                }
            }
            // The responsible robot is lost: a successor says so, or the job is re-offered.
            tracing::info!(robot = %responsible, job = %offer.job.id, "the job's agent is lost");
            lost.push(responsible.clone());
            let grace = tokio::time::Instant::now() + opts.takeover_grace;
            loop {
                match tokio::time::timeout_at(
                    grace.min(deadline),
                    next_record(records, offer.offer_id),
                )
                .await
                {
                    Ok(Some(r)) if r.status != JobStatus::Committed => {
                        return Ok(Followed {
                            record: r,
                            reoffers,
                            lost,
                            refusals: Vec::new(),
                        })
                    }
                    Ok(Some(r)) if !lost.contains(&r.agent) => {
                        responsible = r.agent.clone();
                        latest = r;
                        continue 'follow;
                    }
                    Ok(Some(_)) => {}
                    Ok(None) => {
                        return Err(ClientError::SubscriberClosed {
                            what: "records subscriber",
                        })
                    }
                    Err(_) => break,
                }
            }
            // A subcontracting agent is free once it has handed the job over: the helper does
            // the job as its own agent (under an offer id of its own) and the agent only relays
            // its final record. With the agent lost, that helper's record is the job's.
            if let Some(r) = self.handed_over_outcome(records, &latest, deadline).await {
                return Ok(Followed {
                    record: r,
                    reoffers,
                    lost,
                    refusals: Vec::new(),
                });
            }
            let lost_set: BTreeSet<String> = lost.iter().cloned().collect();
            let mut refusals = Vec::new();
            let mut infeasible = None;
            // Robots that are busy now (held by the lost agent's last round, say, until the
            // hold runs out) may take it a moment later: a few passes, a pause between them.
            'passes: for pass in 0..REOFFER_PASSES {
                if pass > 0 {
                    if tokio::time::Instant::now() + REOFFER_PAUSE >= deadline {
                        break;
                    }
                    tokio::time::sleep(REOFFER_PAUSE).await;
                }
                let live = self.presence.live_robot_ids();
                for candidate in reoffer.candidates(&live, &lost_set) {
                    if reoffers >= opts.max_reoffers || tokio::time::Instant::now() >= deadline {
                        break 'passes;
                    }
                    reoffers += 1;
                    let mut again = offer.clone();
                    reoffer.refresh(&mut again);
                    again.handed_over_by = None;
                    again.history.push(format!(
                        "re-offered to {candidate} after {} was lost and no member took the job over",
                        lost.join(", ")
                    ));
                    let answer = self.offer(&candidate, &again, opts.offer_timeout).await;
                    match answer {
                        Ok(r) if r.status == JobStatus::Committed => {
                            offer = again;
                            responsible = r.agent.clone();
                            latest = r;
                            continue 'follow;
                        }
                        Ok(r) => {
                            // Refused (not idle), or infeasible from where it stands: the next
                            // robot may do it.
                            refusals.push(format!(
                                "{candidate}: {}",
                                r.reason.clone().unwrap_or_else(|| r.status.to_string())
                            ));
                            if r.status == JobStatus::Infeasible {
                                infeasible = Some(r);
                            }
                        }
                        Err(e) => refusals.push(format!("{candidate}: {e}")),
                    }
                }
            }
            if let Some(r) = infeasible {
                // Nobody could: the last robot that judged the job says why.
                return Ok(Followed {
                    record: r,
                    reoffers,
                    lost,
                    refusals,
                });
            }
            let why = format!(
                "{} was lost and nobody took the job over; re-offered to {reoffers} robot(s){}",
                lost.join(", "),
                if refusals.is_empty() {
                    String::new()
                } else {
                    format!(": {}", refusals.join("; "))
                }
            );
            return Ok(Followed {
                record: synthetic(&latest, why),
                reoffers,
                lost,
                refusals,
            });
        }
    }

    /// When `latest` is a subcontract whose helper is alive, that helper's final record of the
    /// job (within `deadline`), as a record of `latest`'s offer; `None` otherwise (the helper is
    /// gone too, or says nothing in time: the job is re-offered).
    async fn handed_over_outcome(
        &self,
        records: &Records,
        latest: &JobRecord,
        deadline: tokio::time::Instant,
    ) -> Option<JobRecord> {
        if latest.mode != Some(capmesh_protocol::WorkingMode::Subcontract) {
            return None;
        }
        let helper = latest.helpers.first()?;
        if !self.appears(helper).await {
            return None;
        }
        let outcome = tokio::time::timeout_at(deadline, async {
        loop {
            tokio::select! {
                sample = records.recv_async() => {
                    let sample = sample.ok()?;
                    if let Ok(Message::JobRecord(r)) =
                        capmesh_protocol::wire::decode(&sample.payload().to_bytes())
                    {
                        if &r.agent == helper && r.job == latest.job && r.status != JobStatus::Committed {
                            return Some(r);
                        }
                    }
                }
                () = self.presence.wait_until_gone(helper) => return None,
            }
        }
    })
    .await
    .ok()??;
        let mut record = latest.clone();
        record.status = outcome.status;
        record.completion_s = outcome.completion_s;
        record.actions = outcome.actions;
        record.reason = outcome.reason;
        record.history.push(format!(
            "finished by {helper}, to whom {} had handed it over, after {} was lost",
            latest.agent, latest.agent
        ));
        Some(record)
    }

    /// Whether `robot_id` is live, given a moment to appear (a robot that just answered may
    /// not be in the presence's set yet).
    async fn appears(&self, robot_id: &str) -> bool {
        let wanted = BTreeSet::from([robot_id.to_string()]);
        self.presence
            .wait_until_live(&wanted, APPEAR_WITHIN)
            .await
            .is_ok()
    }
}

/// How long a robot that is not in the presence's set may take to appear before it is taken
/// for lost.
const APPEAR_WITHIN: Duration = Duration::from_millis(500);

/// What [`Client::follow`] follows a job with.
struct Following<'a> {
    records: &'a Records,
    opts: &'a FollowOptions,
    reoffer: &'a dyn Reoffer,
}

enum Event {
    Record(Option<Box<JobRecord>>),
    Lost,
}

/// The final record [`Client::follow`] makes itself when no robot gives one: failed, with `why`.
fn synthetic(latest: &JobRecord, why: String) -> JobRecord {
    let mut r = latest.clone();
    r.status = JobStatus::Failed;
    r.completion_s = None;
    r.history.push(why.clone());
    r.reason = Some(why);
    r
}

/// The next record of offer `offer_id` (others are skipped); `None` when the subscriber
/// closed.
async fn next_record(records: &Records, offer_id: u64) -> Option<JobRecord> {
    loop {
        let sample = records.recv_async().await.ok()?;
        if let Ok(Message::JobRecord(r)) =
            capmesh_protocol::wire::decode(&sample.payload().to_bytes())
        {
            if r.offer_id == offer_id {
                return Some(r);
            }
        }
    }
}
