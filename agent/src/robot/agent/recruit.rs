//! The agent's Phase 1: [`recruit`], the one recruiting routine for the first Phase 1 of
//! a job and for replacing a lost helper. A round ([`phase_one_round`]) asks the agent's
//! neighbourhood once: a [`Routed`] favor request (Method 1) or capability request (Method 2)
//! built by the method's [`Exchange`], gathered by one `get` per scope of the neighbourhood,
//! at once, which end when every queryable has answered (or the round's budget runs out),
//! and decided by the same [`Exchange`] as
//! offline. [`commit`] then sends an acceptance to each chosen helper (echoing the token of
//! its hold) and releases every other robot that answered with help (with the token of its
//! hold). It imports only the hub.

use super::super::hub::Hub;
use capmesh_core::decision::Decision;
use capmesh_core::exchange::Exchange;
use capmesh_core::WorkingMode;
use capmesh_protocol::messages::agent_to_neighbour::{Accept, Release, Routed};
use capmesh_protocol::messages::neighbour_to_agent::{Answer, DeclineReason, Response};
use capmesh_protocol::messages::robot_to_observer::{EventKind, RobotState};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::{Message, RobotSpec};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

/// A robot that answered a round with help: its description and the token of its hold
/// (its token in the team, once accepted).
#[derive(Debug, Clone)]
pub(super) struct Answerer {
    pub spec: RobotSpec,
    pub token: u64,
}

/// The helpers that answered with help, by id.
pub(super) type Answered = BTreeMap<String, Answerer>;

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
/// - **Budget**: at most [`Timing::max_rounds`](crate::robot::Timing::max_rounds) rounds.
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
///   once with [`Timing::hop_limit`](crate::robot::Timing::hop_limit) hops. Method 1's
///   neighbours that cannot help pass the favor on; Method 2's neighbours all pass the
///   capability request on to their own scopes and relay the configurations (the agent
///   alone judges them).
/// - Otherwise an infeasible round is the answer ([`Recruited::Infeasible`]).
///
/// When the budget runs out, the last round decides: infeasible, or acceptances failed.
pub(super) async fn recruit(hub: &Arc<Hub>, offer: &JobOffer, members: &Answered) -> Recruitment {
    let timing = hub.timing().clone();
    let mut hops = 0;
    let mut rounds = 0;
    let mut responsive = 0;
    let mut last_infeasible = None;
    while rounds < timing.max_rounds {
        rounds += 1;
        let round = phase_one_round(hub, offer, hops, members).await;
        responsive = round.answered.len() as u32;
        let decision = round.decision;
        // Not feasible: `commit` only releases everyone who answered.
        let acknowledged = commit(hub, offer, &decision, &round.answered, round.request_id).await;
        if decision.feasible && acknowledged {
            return Recruitment {
                outcome: Recruited::Team(decision, round.answered),
                rounds,
                responsive,
            };
        }
        if decision.feasible {
            last_infeasible = None;
            tracing::info!(robot = hub.id(), job = %offer.job.id, "an acceptance failed; asking again");
            continue;
        }
        last_infeasible = Some(decision);
        if round.contended {
            tracing::info!(robot = hub.id(), job = %offer.job.id, "neighbours held by others, or not all answered in time; asking again");
            tokio::time::sleep(backoff(hub.id(), rounds)).await;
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

/// One favor round: ask the agent's neighbourhood, gather, decide. A member of the team
/// (`members`) answers without a token: its token is the membership's.
async fn phase_one_round(hub: &Arc<Hub>, offer: &JobOffer, hops: u8, members: &Answered) -> Round {
    let me = hub.spec_now();
    let request_id = hub.next_request_id();
    let timing = hub.timing();
    // The round asks every scope of the neighbourhood and records them in `asked` (a
    // neighbour whose neighbourhood holds no other scope does not pass the request on).
    let scope = &hub.cfg().scopes.own;
    let chain = offer.chain || hub.cfg().options.chain;
    let exchange = Exchange::new(offer.method, &me, &offer.job).chained(chain);
    let ask = exchange.request(request_id);
    let routed = Routed {
        ask,
        hops_left: hops,
        budget_ms: timing.round_timeout_ms.min(u64::from(u32::MAX)) as u32,
        path: vec![me.id.clone()],
        asked: hub.cfg().scopes.ask.clone(),
    };
    tracing::debug!(robot = %me.id, job = %offer.job.id, request_id, hops, "favor round");
    hub.set_mode(RobotState::SeekingHelp);
    hub.publish_status().await;
    hub.event(
        EventKind::FavorRequested,
        &offer.job.id,
        None,
        format!(
            "{} asks the scopes around {scope} for {} ({}, request {request_id}, {hops} hop(s))",
            me.id, offer.job.id, offer.method
        ),
    )
    .await;
    // The get ends early when every queryable has answered; one that lasted the whole
    // budget missed somebody.
    let (answers, timed_out) = hub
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
    hub.set_mode(RobotState::Agent);
    let mut decision = exchange.decide(&helpful, &hub.cfg().options);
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
    hub: &Arc<Hub>,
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
            agent: hub.id().to_string(),
            token,
            offer: offer.clone(),
            mode: d.mode.unwrap_or(WorkingMode::Solo),
            stack: d.stack.clone(),
            executes: offer.site.is_some(),
        };
        let hub = hub.clone();
        let helper = helper.clone();
        acks.spawn(async move {
            let reply = hub.rpc(&helper, &Message::Accept(accept)).await;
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
        let (hub, id, token) = (hub.clone(), id.clone(), a.token);
        releases.spawn(async move { release(&hub, &id, request_id, token).await });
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
pub(super) async fn release(hub: &Hub, helper: &str, request_id: u64, token: u64) {
    let release = Release {
        request_id,
        agent: hub.id().to_string(),
        token,
    };
    let _ = hub.rpc(helper, &Message::Release(release)).await;
}
