//! What the agent does in Phase 1: it takes a job offer ([`take_offer`]), recruits a team
//! ([`recruit`], the one routine for the first round and for replacing a lost helper),
//! reports the outcome as a [`JobRecord`] and hands the committed team to
//! [`super::team::supervise`].
//!
//! A round ([`phase_one_round`]) asks the agent's own scope once: a [`Routed`] favor request
//! (Method 1) or capability request (Method 2) built by the method's [`Exchange`], gathered
//! by one `get` that ends when every queryable has answered (or the round's budget runs
//! out), and decided by the same [`Exchange`] as offline. [`commit`] then sends an
//! acceptance to each chosen helper (echoing the token of its hold) and releases every other
//! robot that answered with help (with the token of its hold).
//!
//! A member whose agent is lost and that is the team's successor takes the job over
//! ([`take_over`]): it becomes the agent of the same offer, keeps the team's graph (what
//! the team knows of the job), recruits afresh and finishes; its records say so in their
//! `history` (`taken over by S1 after M2 was lost`).

use super::graph::{join_graph, join_graph_with, GraphHandle};
use super::state::Inner;
use capmesh_core::decision::Decision;
use capmesh_core::exchange::Exchange;
use capmesh_core::{passive, WorkingMode};
use capmesh_protocol::messages::agent_to_neighbour::{Accept, Release, Routed};
use capmesh_protocol::messages::neighbour_to_agent::{Answer, DeclineReason, Response};
use capmesh_protocol::messages::robot_to_observer::{
    EventKind, JobRecord, JobStatus, Matrices, RobotState,
};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::{Message, RobotSpec};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A robot that answered a round with help: its description and the token of its hold
/// (its token in the team, once accepted).
#[derive(Debug, Clone)]
pub(super) struct Answerer {
    pub spec: RobotSpec,
    pub token: u64,
}

/// The helpers that answered with help, by id.
pub(super) type Answered = BTreeMap<String, Answerer>;

/// A job offer on this robot's `rpc` key: the robot, if idle, becomes the agent, recruits a
/// team and answers with the Phase 1 record (also published on `decision(id)`); a
/// committed team then works on in the background ([`super::team::supervise`]).
pub(super) async fn take_offer(inner: &Arc<Inner>, offer: JobOffer) -> JobRecord {
    let started = Instant::now();
    let mut record = first_record(inner, &offer);
    super::neighbour::drop_orphan_hold(inner, None).await;
    if let Some(reason) = become_agent(inner, &offer) {
        record.reason = Some(reason);
        return record;
    }
    lead(inner, offer, record, started, None).await
}

/// The record of a refused `offer` (its reason still to be said): failed, no team.
pub(super) fn refusal(inner: &Inner, offer: &JobOffer) -> JobRecord {
    first_record(inner, offer)
}

/// The record of `offer` before anything happened: failed, no team.
fn first_record(inner: &Inner, offer: &JobOffer) -> JobRecord {
    JobRecord::failed_offer(offer, inner.id())
}

/// This robot is the agent of `offer`: recruits (unless told to work solo), publishes the
/// Phase 1 record and hands a committed team to [`super::team::supervise`]. `graph` is what
/// the team already knows of the job (a take-over), else the team starts a graph of its own.
async fn lead(
    inner: &Arc<Inner>,
    offer: JobOffer,
    mut record: JobRecord,
    started: Instant,
    graph: Option<GraphHandle>,
) -> JobRecord {
    inner.publish_status().await;

    record.matrices = Some(matrices(&inner.spec_now(), &offer.job));
    let recruited = if offer.mode == Some(WorkingMode::Solo) {
        // Told to work alone (a job handed over, an experiment): no favor to ask for.
        let me = inner.spec_now();
        let d = Exchange::new(offer.method, &me, &offer.job).solo(&me, &offer.job);
        if d.feasible {
            Recruited::Team(d, Answered::new())
        } else {
            Recruited::Infeasible(d)
        }
    } else {
        let recruitment = recruit(inner, &offer, &Answered::new()).await;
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
            inner.set_mode(RobotState::Busy);
            if offer.site.is_some() {
                let membership = match graph {
                    Some(known) => join_graph_with(inner, inner.id(), known).await,
                    None => join_graph(inner, inner.id()).await,
                };
                inner.state().follow(membership);
            }
            super::team::supervise(inner.clone(), offer.clone(), record.clone(), d, answered);
        }
        Recruited::Infeasible(d) => {
            record.status = JobStatus::Infeasible;
            record.why = d.why.clone();
            record.reason = d.reason;
            finish_as_agent(inner);
        }
        Recruited::AcceptancesFailed => {
            record.reason = Some(format!(
                "no team after {} round(s): acceptances kept failing",
                record.rounds
            ));
            finish_as_agent(inner);
        }
    }
    inner.publish_record(&record).await;
    inner.publish_status().await;
    record
}

/// Makes this robot the agent of `offer`, or says why it cannot be.
fn become_agent(inner: &Inner, offer: &JobOffer) -> Option<String> {
    let mut s = inner.state();
    s.expire(Instant::now());
    if let Err(e) = offer.job.validate() {
        Some(format!("job {}: {e}", offer.job.id))
    } else if s.low_battery() {
        Some(format!("{} is low on battery", inner.id()))
    } else if offer
        .handed_over_by
        .as_ref()
        .is_some_and(|h| s.member_of(&h.agent, h.token))
    {
        // A subcontract: the agent whose team this robot is in hands it the job.
        s.mode = RobotState::Agent;
        s.team_of = Some(inner.id().to_string());
        s.team = None;
        s.end_membership();
        None
    } else if s.mode != RobotState::Idle || s.hold.is_some() {
        Some(format!("{} is not idle ({:?})", inner.id(), s.mode))
    } else {
        s.mode = RobotState::Agent;
        s.team_of = Some(inner.id().to_string());
        None
    }
}

/// How a recruitment ended.
pub(super) enum Recruited {
    /// A feasible decision, and every chosen helper acknowledged its acceptance.
    Team(Decision, Answered),
    /// The last round's decision is not feasible.
    Infeasible(Decision),
    /// The budget of rounds went on feasible decisions whose acceptances failed.
    AcceptancesFailed,
}

/// A recruitment's outcome and what it cost.
pub(super) struct Recruitment {
    pub outcome: Recruited,
    /// Favor rounds run.
    pub rounds: u32,
    /// Robots that answered the last round with help.
    pub responsive: u32,
}

/// Recruits a team for `offer`: the first Phase 1 of a job, and the replacement of a lost
/// helper (the team's remaining `members` answer that round too, without a new hold and
/// without their token, which the agent has in `members`; empty for a first Phase 1).
///
/// The rules, one round after the other:
/// - **Budget**: at most [`Timing::max_rounds`](super::Timing::max_rounds) rounds.
/// - **Committed**: a feasible decision whose chosen helpers all acknowledged their
///   acceptance is the team ([`Recruited::Team`]).
/// - **Acceptance refused**: a feasible decision some helper refused (its hold ran out, or
///   another agent took it) releases everyone who answered and asks again at once.
/// - **Contended**: an infeasible round in which a neighbour was held by another agent or
///   busy, or that ran its whole budget (not every neighbour answered in time), may succeed
///   a moment later: it is asked again after a [`backoff`] (10-60 ms, different per robot
///   and round, so that agents that collided do not collide again).
/// - **Expanding ring** (both methods): the first rounds carry no hops, so the common case
///   costs no forwarding; an infeasible, uncontended round without hops is asked again at
///   once with [`Timing::hop_limit`](super::Timing::hop_limit) hops. Method 1's
///   neighbours that cannot help pass the favor on; Method 2's neighbours all pass the
///   capability request on to their own scopes and relay the configurations (the agent
///   alone judges them).
/// - Otherwise an infeasible round is the answer ([`Recruited::Infeasible`]).
///
/// When the budget runs out, the last round decides: infeasible, or acceptances failed.
pub(super) async fn recruit(
    inner: &Arc<Inner>,
    offer: &JobOffer,
    members: &Answered,
) -> Recruitment {
    let timing = inner.timing().clone();
    let mut hops = 0;
    let mut rounds = 0;
    let mut responsive = 0;
    let mut last_infeasible = None;
    while rounds < timing.max_rounds {
        rounds += 1;
        let round = phase_one_round(inner, offer, hops, members).await;
        responsive = round.answered.len() as u32;
        let decision = round.decision;
        // Not feasible: `commit` only releases everyone who answered.
        let acknowledged = commit(inner, offer, &decision, &round.answered, round.request_id).await;
        if decision.feasible && acknowledged {
            return Recruitment {
                outcome: Recruited::Team(decision, round.answered),
                rounds,
                responsive,
            };
        }
        if decision.feasible {
            last_infeasible = None;
            tracing::info!(robot = inner.id(), job = %offer.job.id, "an acceptance failed; asking again");
            continue;
        }
        last_infeasible = Some(decision);
        if round.contended {
            tracing::info!(robot = inner.id(), job = %offer.job.id, "neighbours held by others, or not all answered in time; asking again");
            tokio::time::sleep(backoff(inner.id(), rounds)).await;
            continue;
        }
        if hops < timing.hop_limit {
            hops = timing.hop_limit;
            continue;
        }
        break;
    }
    Recruitment {
        outcome: last_infeasible.map_or(Recruited::AcceptancesFailed, Recruited::Infeasible),
        rounds,
        responsive,
    }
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

/// The agent is done with its job (or the job with it): free again, off its team's graph.
pub(super) fn finish_as_agent(inner: &Inner) {
    let mut s = inner.state();
    s.team_of = None;
    s.end_membership();
    s.mode = s.free_mode();
}

/// A pause before asking again, different per robot and round so that agents that
/// collided do not collide again: 10-60 ms.
fn backoff(id: &str, round: u32) -> Duration {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    (id, round).hash(&mut h);
    Duration::from_millis(10 + h.finish() % 51)
}

/// One favor round's outcome.
struct Round {
    decision: Decision,
    answered: Answered,
    request_id: u64,
    /// Some robot declined because another agent holds it or it is busy, or the round ran
    /// out of time before every neighbour answered (a loaded machine, a lossy link): the
    /// round may succeed when tried again a moment later.
    contended: bool,
}

/// One favor round: ask the agent's own scope, gather, decide. A member of the team
/// (`members`) answers without a token: its token is the membership's.
async fn phase_one_round(
    inner: &Arc<Inner>,
    offer: &JobOffer,
    hops: u8,
    members: &Answered,
) -> Round {
    let me = inner.spec_now();
    let request_id = inner.next_request_id();
    let timing = inner.timing();
    let scope = &inner.cfg().scopes.ask;
    let chain = offer.chain || inner.cfg().options.chain;
    let exchange = Exchange::new(offer.method, &me, &offer.job).chained(chain);
    let ask = exchange.request(request_id);
    let routed = Routed {
        ask,
        hops_left: hops,
        budget_ms: timing.round_timeout_ms.min(u64::from(u32::MAX)) as u32,
        path: vec![me.id.clone()],
        asked: vec![scope.clone()],
    };
    tracing::debug!(robot = %me.id, job = %offer.job.id, request_id, hops, "favor round");
    inner.set_mode(RobotState::SeekingHelp);
    inner.publish_status().await;
    inner
        .event(
            EventKind::FavorRequested,
            &offer.job.id,
            None,
            format!(
                "{} asks scope {scope} for {} ({}, request {request_id}, {hops} hop(s))",
                me.id, offer.job.id, offer.method
            ),
        )
        .await;
    // The get ends early when every queryable has answered; one that lasted the whole
    // budget missed somebody.
    let (answers, timed_out) = inner
        .ask_scope(&routed, Duration::from_millis(timing.round_timeout_ms))
        .await;
    let mut helpful: Vec<Answer> = Vec::new();
    let mut answered = Answered::new();
    let mut contended = timed_out;
    for Response { answer, token } in answers {
        let helper = match &answer {
            Answer::Grant(g) if g.request_id == request_id => &g.helper,
            Answer::Configuration(c) if c.request_id == request_id => &c.robot,
            Answer::Decline {
                reason: DeclineReason::Held | DeclineReason::Busy,
                ..
            } => {
                contended = true;
                continue;
            }
            _ => continue,
        };
        let token = match token {
            0 => match members.get(&helper.id) {
                Some(member) => member.token,
                // Help without a hold, from a robot not in the team: nothing to accept.
                None => continue,
            },
            token => token,
        };
        if !answered.contains_key(&helper.id) {
            let answerer = Answerer {
                spec: helper.clone(),
                token,
            };
            answered.insert(helper.id.clone(), answerer);
            helpful.push(answer);
        }
    }
    inner.set_mode(RobotState::Agent);
    let mut decision = exchange.decide(&helpful, &inner.cfg().options);
    if let Some(mode) = offer.mode {
        exchange.restrict(&mut decision, mode);
    }
    Round {
        decision,
        answered,
        request_id,
        contended,
    }
}

/// Accepts the chosen helpers (each under the token of its hold) and releases everyone
/// else who answered (everyone, when not every chosen helper acknowledged). True when every
/// chosen helper acknowledged (or none was needed).
async fn commit(
    inner: &Arc<Inner>,
    offer: &JobOffer,
    d: &Decision,
    answered: &Answered,
    request_id: u64,
) -> bool {
    let chosen: Vec<String> = if d.feasible {
        d.helpers.clone()
    } else {
        Vec::new()
    };
    let mut acks = tokio::task::JoinSet::new();
    for helper in &chosen {
        let Some(token) = answered.get(helper).map(|a| a.token) else {
            // The decision names only robots that answered; never trust one that did not.
            return false;
        };
        let accept = Accept {
            request_id,
            agent: inner.id().to_string(),
            token,
            offer: offer.clone(),
            mode: d.mode.unwrap_or(WorkingMode::Solo),
            stack: d.stack.clone(),
            executes: offer.site.is_some(),
        };
        let inner = inner.clone();
        let helper = helper.clone();
        acks.spawn(async move {
            let reply = inner.rpc(&helper, &Message::Accept(accept)).await;
            (
                helper,
                matches!(reply, Some(Message::AcceptAck(a)) if a.accepted),
            )
        });
    }
    let mut all = true;
    while let Some(joined) = acks.join_next().await {
        if !matches!(joined, Ok((_, true))) {
            all = false;
        }
    }
    let mut releases = tokio::task::JoinSet::new();
    for (id, a) in answered
        .iter()
        .filter(|(id, _)| !all || !chosen.contains(id))
    {
        let (inner, id, token) = (inner.clone(), id.clone(), a.token);
        releases.spawn(async move { release(&inner, &id, request_id, token).await });
    }
    if d.feasible && all {
        releases.detach_all();
    } else {
        // Another round follows: a robot still held by this round would decline it (a
        // request never replaces a hold), so the releases arrive first.
        while releases.join_next().await.is_some() {}
    }
    all
}

/// Releases `helper` from this agent's hold or team under `token` (round `request_id`).
pub(super) async fn release(inner: &Inner, helper: &str, request_id: u64, token: u64) {
    let release = Release {
        request_id,
        agent: inner.id().to_string(),
        token,
    };
    let _ = inner.rpc(helper, &Message::Release(release)).await;
}

/// The longest a successor waits for the steps it still performs for the lost agent.
const STEPS_IN_FLIGHT_WAIT: Duration = Duration::from_secs(60);

/// This robot, a member of `lost`'s team under `token`, is the successor
/// ([`super::neighbour::successor`]): it becomes the agent of the same offer, with the
/// team's graph as it holds it. It says so at once (a `committed` record with the history
/// line, so that whoever offered the job knows it is not lost), waits for the steps it still
/// performs for the lost agent to end, then recruits afresh and leads the job to its final
/// record like any agent ([`lead`]); the team's plan starts from what the graph knows.
pub(super) async fn take_over(
    inner: &Arc<Inner>,
    mut offer: JobOffer,
    graph: GraphHandle,
    lost: &str,
    token: u64,
) {
    let started = Instant::now();
    {
        let mut s = inner.state();
        if !s.member_of(lost, token) {
            return;
        }
        s.team = None;
        s.team_of = Some(inner.id().to_string());
        s.mode = RobotState::Agent;
        s.stats.taken_over += 1;
        // Stop following the lost agent's key; the graph goes on under this robot's.
        s.end_membership();
    }
    let line = format!("taken over by {} after {lost} was lost", inner.id());
    tracing::info!(robot = inner.id(), job = %offer.job.id, "{line}");
    offer.history.push(line.clone());
    offer.handed_over_by = None;
    graph.lock().agent = inner.id().to_string();
    let mut record = first_record(inner, &offer);
    record.status = JobStatus::Committed;
    record.why = line.clone();
    inner.publish_record(&record).await;
    inner.publish_status().await;
    inner
        .event(EventKind::HelperLost, &offer.job.id, Some(lost), line)
        .await;
    let deadline = Instant::now() + STEPS_IN_FLIGHT_WAIT;
    while inner.is_performing() && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let mut record = first_record(inner, &offer);
    record.rounds = 0;
    let _ = lead(inner, offer, record, started, Some(graph)).await;
}
