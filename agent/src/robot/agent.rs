//! The agent: the robot that takes a job offer and runs it. It becomes the agent
//! ([`take_offer`], or [`take_over`] for a lost agent whose successor it is), recruits a
//! team in Phase 1, reports the outcome as a [`JobRecord`] ([`lead`]) and hands a committed
//! team to its supervisor, which runs the team's work to the final record. Its rooms read
//! in that order, each importing only the ones after it and the hub:
//! - `agent/recruit`: Phase 1 rounds on the agent's neighbourhood, the commit (acceptances,
//!   releases); the one recruiting routine, for the first round and for a replacement;
//! - `agent/supervise`: the committed team at work: leases, lost helpers and their
//!   replacement, the hand-over of a subcontract, the final record;
//! - `agent/execute`: Phases 2 and 3: the plan, one task per lane, each step to its member.
//!
//! It imports only the hub (its own rooms aside), never another role.
//!
//! A member whose agent is lost and that is the team's successor takes the job over
//! ([`take_over`]): it becomes the agent of the same offer, keeps the team's graph (what
//! the team knows of the job), recruits afresh and finishes; its records say so in their
//! `history` (`taken over by S1 after M2 was lost`).

mod execute;
mod recruit;
mod supervise;

use super::hub::{GraphHandle, Hub, OfferKey, Succession};
use capmesh_core::exchange::Exchange;
use capmesh_core::{passive, WorkingMode};
use capmesh_protocol::messages::robot_to_observer::{
    EventKind, JobRecord, JobStatus, Matrices, RobotState,
};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::RobotSpec;
use recruit::{recruit, Answered, Recruited};
use std::sync::Arc;
use std::time::{Duration, Instant};
use supervise::supervise;

/// A job offer (an operator's on this robot's `offer` key, or a subcontract its own agent
/// hands over on `rpc`): the robot, if idle, becomes the agent, recruits a team and answers
/// with the Phase 1 record (also published on `decision(id)`); a committed team then works
/// on in the background ([`supervise`]). An offer it already holds (running, or finished
/// within its window) is not started again, whatever the robot is doing now: it is
/// answered with the robot's latest record of it, its final record once it finished
/// ([`Hub::held_again`]).
pub(super) async fn take_offer(hub: &Arc<Hub>, offer: JobOffer) -> JobRecord {
    let started = Instant::now();
    let mut record = first_record(hub, &offer);
    hub.drop_orphan_hold(None).await;
    match become_agent(hub, &offer) {
        Became::Agent => lead(hub, offer, record, started, None).await,
        Became::Refused(reason) => {
            record.reason = Some(reason);
            record
        }
        Became::Held => hub.held_again(&offer).await,
    }
}

/// What [`become_agent`] made of an offer.
enum Became {
    /// This robot is its agent now (the offer is held).
    Agent,
    /// It cannot be, and why.
    Refused(String),
    /// It already holds the offer (running or finished): not started again.
    Held,
}

/// The record of a refused `offer` (its reason still to be said): failed, no team.
pub(super) fn refusal(hub: &Hub, offer: &JobOffer) -> JobRecord {
    first_record(hub, offer)
}

/// The record of `offer` before anything happened: failed, no team.
fn first_record(hub: &Hub, offer: &JobOffer) -> JobRecord {
    JobRecord::failed_offer(offer, hub.id())
}

/// Makes this robot the agent of `offer` (and holds the offer, in the same lock: two copies
/// of one offer at once start it once), or says why it cannot be. An offer it already holds
/// is checked first: it is not refused as busy (which would re-queue a running job).
fn become_agent(hub: &Hub, offer: &JobOffer) -> Became {
    let mut s = hub.state();
    s.expire(Instant::now());
    let key = OfferKey::of(offer);
    if s.offers.held(&key).is_some() {
        Became::Held
    } else if let Err(e) = offer.job.validate() {
        Became::Refused(format!("job {}: {e}", offer.job.id))
    } else if s.low_battery() {
        Became::Refused(format!("{} is low on battery", hub.id()))
    } else if s.handed_over_by_my_agent(offer) {
        // A subcontract: the agent whose team this robot is in hands it the job.
        s.mode = RobotState::Agent;
        s.team_of = Some(hub.id().to_string());
        s.membership = None;
        s.stop_following();
        s.offers.take(key);
        Became::Agent
    } else if s.mode != RobotState::Idle || s.hold.is_some() {
        Became::Refused(format!("{} is not idle ({:?})", hub.id(), s.mode))
    } else {
        s.mode = RobotState::Agent;
        s.team_of = Some(hub.id().to_string());
        s.offers.take(key);
        Became::Agent
    }
}

/// This robot is the agent of `offer`: recruits (unless told to work solo), publishes the
/// Phase 1 record and hands a committed team to [`supervise`]. `graph` is what
/// the team already knows of the job (a take-over), else the team starts a graph of its own.
async fn lead(
    hub: &Arc<Hub>,
    offer: JobOffer,
    mut record: JobRecord,
    started: Instant,
    graph: Option<GraphHandle>,
) -> JobRecord {
    hub.publish_status().await;

    record.matrices = Some(matrices(&hub.spec_now(), &offer.job));
    let recruited = if offer.mode == Some(WorkingMode::Solo) {
        // Told to work alone (a job handed over, an experiment): no favor to ask for.
        let me = hub.spec_now();
        let d = Exchange::new(offer.method, &me, &offer.job).solo(&me, &offer.job);
        if d.feasible {
            Recruited::Team(d, Answered::new())
        } else {
            Recruited::Infeasible(d)
        }
    } else {
        let recruitment = recruit(hub, &offer, &Answered::new()).await;
        record.rounds += recruitment.rounds;
        record.responsive = recruitment.responsive;
        recruitment.outcome
    };
    record.phase1_ms = started.elapsed().as_secs_f64() * 1e3;
    match recruited {
        Recruited::Team(d, answered) => {
            record.status = JobStatus::Committed;
            record.mode = d.mode;
            record.helpers = d.helpers.clone();
            record.stack = d.stack.clone();
            record.why = d.why.clone();
            hub.set_mode(RobotState::Busy);
            if offer.site.is_some() {
                let graph = graph.unwrap_or_else(|| GraphHandle::new(hub.id(), &offer.job.id));
                let feed = hub.follow_graph(hub.id(), graph).await;
                hub.state().follow(feed);
            }
            supervise(hub.clone(), offer.clone(), record.clone(), d, answered);
        }
        Recruited::Infeasible(d) => {
            record.status = JobStatus::Infeasible;
            record.why = d.why.clone();
            record.reason = d.reason;
            hub.state().finish_as_agent();
        }
        Recruited::AcceptancesFailed => {
            record.reason = Some(format!(
                "no team after {} round(s): acceptances kept failing",
                record.rounds
            ));
            hub.state().finish_as_agent();
        }
    }
    hub.publish_record(&offer, &record).await;
    hub.publish_status().await;
    record
}

/// `C_job`, the agent's `C_self` and `C_req` on the job's level structure (Fig. 14).
fn matrices(me: &RobotSpec, job: &capmesh_protocol::JobSpec) -> Matrices {
    let agent = passive::PassiveAgent::new(me, job);
    let c_self = capmesh_core::capability::CapabilityMatrix::from_components(
        agent.c_job().structure(),
        &me.model.components,
    );
    Matrices {
        c_job: agent.c_job().to_wire(),
        c_self: c_self.to_wire(),
        c_req: agent.verification().c_req.to_wire(),
    }
}

/// The longest a successor waits for the steps it still performs for the lost agent.
const STEPS_IN_FLIGHT_WAIT: Duration = Duration::from_secs(60);

/// This robot, a member of `lost`'s team under `token`, is the successor (the `helper`
/// found it so): it becomes the agent of the same offer, with the
/// team's graph as it holds it. It says so at once (a `committed` record with the history
/// line, so that whoever offered the job knows it is not lost), waits for the steps it still
/// performs for the lost agent to end, then recruits afresh and leads the job to its final
/// record like any agent ([`lead`]); the team's plan starts from what the graph knows.
pub(super) async fn take_over(hub: &Arc<Hub>, succession: Succession) {
    let Succession {
        mut offer,
        graph,
        lost,
        token,
    } = succession;
    let started = Instant::now();
    {
        let mut s = hub.state();
        if !s.member_of(&lost, token) {
            return;
        }
        s.membership = None;
        s.team_of = Some(hub.id().to_string());
        s.mode = RobotState::Agent;
        s.stats.taken_over += 1;
        // Stop following the lost agent's key; the graph goes on under this robot's.
        s.stop_following();
    }
    let line = format!("taken over by {} after {lost} was lost", hub.id());
    tracing::info!(robot = hub.id(), job = %offer.job.id, "{line}");
    offer.history.push(line.clone());
    offer.handed_over_by = None;
    graph.lock().agent = hub.id().to_string();
    let mut record = first_record(hub, &offer);
    record.status = JobStatus::Committed;
    record.why = line.clone();
    hub.publish_record(&offer, &record).await;
    hub.publish_status().await;
    hub.event(EventKind::HelperLost, &offer.job.id, Some(&lost), line)
        .await;
    let deadline = Instant::now() + STEPS_IN_FLIGHT_WAIT;
    while hub.is_performing() && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let mut record = first_record(hub, &offer);
    record.rounds = 0;
    let _ = lead(hub, offer, record, started, Some(graph)).await;
}
