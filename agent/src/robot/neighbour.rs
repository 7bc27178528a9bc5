//! A neighbour answering favors in Phase 1 (Sec. II-B, Fig. 5): it answers a favor or
//! capability request on a scope it listens to ([`handle_ask`]), is then *held* for that
//! agent until the agent's round closes plus `hold_ms` ([`hold_for`]; a hold that runs out
//! frees it: "a timeout approach is used to indicate favor rejection"), forwards a Method 1
//! request it cannot help with to its neighbourhood (the scopes it asks) while hops are left
//! and some scope of its neighbourhood was not asked yet ([`forward`]), takes an
//! acceptance into the agent's team ([`handle_accept`]: it tells the switchboard it
//! [`Joined`], and the switchboard has the `helper` watch the agent) or a release out of it
//! ([`handle_release`]), and renews its membership when the agent says so
//! ([`handle_renew`]). A held or busy robot declines every other agent, so no robot is ever
//! committed to two teams. What it offers is [`capmesh_core::exchange::answer`]'s, the same
//! check as offline. It imports only the hub.
//!
//! What a request claims is bounded by this robot's own limits: the round's budget (hence
//! the hold, and a forward's query timeout) by its `round_timeout_ms`. Every hold has a
//! fresh random token that only the asking agent learns (it travels in the answer); an
//! acceptance or release is believed only when it echoes the token, so a replayed or
//! forged one changes nothing. With capmesh's chained favor, a Method 1 neighbour that
//! grants part of `C_req` also asks its neighbourhood for the rest and relays those grants
//! ([`chain_on`]).

use super::hub::{fresh_token, GraphHandle, Hold, Hub, Joined, Membership, Timing};
use capmesh_core::exchange;
use capmesh_protocol::messages::agent_to_neighbour::{Accept, Ask, Release, Renew, Routed};
use capmesh_protocol::messages::neighbour_to_agent::{AcceptAck, Answer, DeclineReason, Response};
use capmesh_protocol::messages::robot_to_observer::{EventKind, RobotState};
use capmesh_protocol::{Message, RobotSpec};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::query::Query;

enum Verdict {
    /// Help, under the token of the hold (or of the membership, for the agent's own team).
    Help(Answer, u64),
    Decline(DeclineReason),
    Forward,
}

/// A Phase 1 request heard on this robot's own scope (asked by an agent whose neighbourhood
/// holds it).
pub(super) async fn handle_ask(hub: Arc<Hub>, query: Query) {
    let started = Instant::now();
    let Some(message) = hub.decode_proven(&query) else {
        return; // dropping the query sends the final reply
    };
    let Message::Ask(mut routed) = message else {
        hub.drops().unexpected(query.key_expr().as_str(), &message);
        return;
    };
    // What the request claims is bounded by this robot's own limits: a forged budget of
    // u32::MAX ms would otherwise hold it for 50 days.
    routed.budget_ms = bounded_budget(hub.timing(), routed.budget_ms);
    let agent = routed.ask.agent().to_string();
    let request_id = routed.ask.request_id();
    if agent == hub.id() {
        return; // its own request, heard on its own scope
    }
    hub.drop_orphan_hold(Some(&agent)).await;
    let me = hub.spec_now();
    // Method 2's wider ring: every robot that hears a capability request with hops left
    // passes it on to its neighbourhood (unless every scope of it was asked already:
    // `Routed::asked` holds every scope asked on the request's way) and relays the
    // configurations it gathers, besides answering for itself. (A Method 1 neighbour
    // forwards only when it cannot help: it judges the favor itself.)
    let relay = matches!(routed.ask, Ask::Capability(_))
        && routed.hops_left > 0
        && !hub.cfg().scopes.not_asked(&routed.asked).is_empty();
    let verdict = {
        let mut s = hub.state();
        s.expire(Instant::now());
        if !s.remember(&agent, request_id) {
            Verdict::Decline(DeclineReason::Duplicate)
        } else if s.membership.as_ref().is_some_and(|m| m.agent == agent) {
            // Already in this agent's team: it asks again to replace a lost member; keep
            // offering help without a new hold. The answer carries no token (0): the agent
            // knows the membership's, and whoever else asks in its name must not learn it.
            help(&me, &routed).map_or(Verdict::Decline(DeclineReason::CannotHelp), |a| {
                Verdict::Help(a, 0)
            })
        } else if s.low_battery() {
            Verdict::Decline(DeclineReason::LowBattery)
        } else if s.hold.is_some() {
            // Held, whoever asks (the holding agent too): a request never replaces a hold,
            // which ends only by its agent's acceptance or release (under its token) or when
            // it expires. A request in the holding agent's name could otherwise take the
            // robot over with a fresh token.
            Verdict::Decline(DeclineReason::Held)
        } else if s.mode != RobotState::Idle {
            Verdict::Decline(DeclineReason::Busy)
        } else if let Some(answer) = help(&me, &routed) {
            // The agent decides only once its round closes, up to `budget_ms` from now: the
            // hold covers that, then `hold_ms` for the acceptance to arrive.
            let token = fresh_token();
            s.hold = Some(Hold {
                agent: agent.clone(),
                request_id,
                token,
                until: Instant::now() + hold_for(hub.timing(), &routed),
            });
            s.mode = RobotState::Helper;
            Verdict::Help(answer, token)
        } else if matches!(routed.ask, Ask::Favor(_))
            && routed.hops_left > 0
            && !hub.cfg().scopes.not_asked(&routed.asked).is_empty()
        {
            Verdict::Forward
        } else {
            Verdict::Decline(DeclineReason::CannotHelp)
        }
    };
    let duplicate = matches!(verdict, Verdict::Decline(DeclineReason::Duplicate));
    if relay && !duplicate {
        let detail = format!("passes {agent}'s request {request_id} on to its neighbourhood");
        relay_configurations(&hub, &query, routed.clone(), started).await;
        hub.event(EventKind::FavorForwarded, "", Some(&agent), detail)
            .await;
    }
    match verdict {
        Verdict::Help(answer, token) => {
            hub.state().stats.helped += 1;
            let rest = chain_on(&hub, &routed, &answer, &me);
            let response = Response { answer, token };
            hub.reply(&query, &Message::Answer(response)).await;
            if let Some(rest) = rest {
                let detail = format!("asks its neighbourhood for the rest of {agent}'s C_req");
                pass_on(&hub, &query, rest, started, |a| {
                    matches!(a, Answer::Grant(_))
                })
                .await;
                hub.event(EventKind::FavorForwarded, "", Some(&agent), detail)
                    .await;
            }
            hub.publish_status().await;
            let detail = format!("helps {agent} (request {request_id})");
            hub.event(EventKind::FavorGranted, "", Some(&agent), detail)
                .await;
            let hold = hold_for(hub.timing(), &routed);
            expire_hold_later(hub.clone(), agent, token, hold);
        }
        Verdict::Decline(reason) => {
            hub.state().stats.declined += 1;
            let detail = format!("declines {agent} (request {request_id}): {reason:?}");
            hub.reply(&query, &decline(hub.id(), request_id, reason))
                .await;
            hub.event(EventKind::FavorDeclined, "", Some(&agent), detail)
                .await;
        }
        Verdict::Forward => {
            let detail = format!("forwards {agent}'s request {request_id}");
            forward(&hub, &query, routed, started).await;
            hub.event(EventKind::FavorForwarded, "", Some(&agent), detail)
                .await;
        }
    }
}

/// A decline of `request_id` by `robot`, as it goes on the wire (no hold: token 0).
pub(super) fn decline(robot: &str, request_id: u64, reason: DeclineReason) -> Message {
    Message::Answer(Response {
        answer: Answer::Decline {
            request_id,
            robot: robot.to_string(),
            reason,
        },
        token: 0,
    })
}

/// The budget a request may claim here: at most this robot's own round budget
/// (`round_timeout_ms`), whatever the message says.
pub(super) fn bounded_budget(timing: &Timing, claimed_ms: u32) -> u32 {
    let own = timing.round_timeout_ms.min(u64::from(u32::MAX)) as u32;
    claimed_ms.min(own)
}

/// How long a robot that answered `routed` with help stays held: what is left of the
/// agent's round (it cannot accept before the round closes; already bounded by
/// [`bounded_budget`]) plus `hold_ms`. A hold shorter than the round made acceptances fail
/// whenever a round ran its whole budget (a silent neighbour, e.g. one that had just died).
fn hold_for(timing: &Timing, routed: &Routed) -> Duration {
    let budget = bounded_budget(timing, routed.budget_ms);
    Duration::from_millis(u64::from(budget).saturating_add(timing.hold_ms))
}

/// A hold that is still there when its time is up ends ("a timeout approach is used to
/// indicate favor rejection"): the robot is free again, says so, and logs the timeout.
fn expire_hold_later(hub: Arc<Hub>, agent: String, token: u64, hold: Duration) {
    tokio::spawn(async move {
        tokio::time::sleep(hold + Duration::from_millis(1)).await;
        let expired = {
            let mut s = hub.state();
            let still = s
                .hold
                .as_ref()
                .is_some_and(|h| h.agent == agent && h.token == token);
            if still {
                s.expire(Instant::now());
            }
            still && s.hold.is_none()
        };
        if expired {
            hub.publish_status().await;
            let detail = format!("{}'s hold for {agent} ran out: no acceptance", hub.id());
            hub.event(EventKind::HoldExpired, "", Some(&agent), detail)
                .await;
        }
    });
}

/// The chained favor to pass on after granting part of `C_req` (capmesh's extension of
/// Method 1): the request narrowed to what this robot leaves of `C_req`, while hops are left
/// and some scope of its neighbourhood was not asked yet.
fn chain_on(hub: &Hub, routed: &Routed, answer: &Answer, me: &RobotSpec) -> Option<Routed> {
    let (Ask::Favor(request), Answer::Grant(grant)) = (&routed.ask, answer) else {
        return None;
    };
    if !grant.covers_part
        || routed.hops_left == 0
        || hub.cfg().scopes.not_asked(&routed.asked).is_empty()
    {
        return None;
    }
    let rest = capmesh_core::passive::residual_request(request, me)?;
    Some(Routed {
        ask: Ask::Favor(rest),
        ..routed.clone()
    })
}

/// What this robot offers for a request, if anything (the same checks as offline).
fn help(me: &RobotSpec, routed: &Routed) -> Option<Answer> {
    exchange::answer(&routed.ask, me)
}

/// Passes a request on to this robot's neighbourhood (every scope it asks, the robots of the
/// ones asked already declining it as a duplicate; those not yet in `Routed::asked` are
/// added; one hop fewer, the budget, already bounded
/// by this robot's own, less what is spent and a margin for relaying) and relays to the
/// asker every answer it gathers that `relayed` keeps, with the token of its hold. Nothing is
/// passed on when too little of the budget is left.
async fn pass_on(
    hub: &Arc<Hub>,
    query: &Query,
    mut routed: Routed,
    started: Instant,
    relayed: fn(&Answer) -> bool,
) {
    let spent = started.elapsed().as_millis() as u64 + hub.timing().forward_margin_ms;
    let claimed = bounded_budget(hub.timing(), routed.budget_ms);
    let budget = u64::from(claimed).saturating_sub(spent);
    if budget <= hub.timing().forward_margin_ms {
        return;
    }
    routed.hops_left -= 1;
    routed.budget_ms = budget as u32;
    routed.path.push(hub.id().to_string());
    let fresh = hub.cfg().scopes.not_asked(&routed.asked);
    routed.asked.extend(fresh);
    hub.state().stats.forwarded += 1;
    let (answers, _) = hub.ask_scope(&routed, Duration::from_millis(budget)).await;
    for response in answers.into_iter().filter(|r| relayed(&r.answer)) {
        hub.reply(query, &Message::Answer(response)).await;
    }
}

/// A Method 1 neighbour that cannot help passes the favor on and relays every grant it
/// gathers, then declines for itself (Fig. 5).
async fn forward(hub: &Arc<Hub>, query: &Query, routed: Routed, started: Instant) {
    let request_id = routed.ask.request_id();
    pass_on(hub, query, routed, started, |a| {
        matches!(a, Answer::Grant(_))
    })
    .await;
    hub.state().stats.declined += 1;
    let declined = decline(hub.id(), request_id, DeclineReason::CannotHelp);
    hub.reply(query, &declined).await;
}

/// Method 2's wider ring: a capability request passed on, every configuration gathered
/// relayed. The robots that answer are held for the agent as in its own round; the agent
/// releases those it does not choose.
async fn relay_configurations(hub: &Arc<Hub>, query: &Query, routed: Routed, started: Instant) {
    pass_on(hub, query, routed, started, |a| {
        matches!(a, Answer::Configuration(_))
    })
    .await;
}

/// An acceptance from an agent: joins its team if held for that round under the token it
/// echoes (or already in it under that token), following the team's graph first when the
/// team executes. [`Joined`] when it newly joined (the switchboard then has the helper watch
/// the agent).
pub(super) async fn handle_accept(hub: &Arc<Hub>, query: &Query, accept: Accept) -> Option<Joined> {
    let (ack, newly) = take_acceptance(hub, &accept);
    let joined = ack.accepted;
    if newly && accept.executes {
        // Follow the team's graph before acknowledging, so the agent's first
        // updates find the subscriber declared.
        let graph = GraphHandle::new(&accept.agent, &accept.offer.job.id);
        let feed = hub.follow_graph(&accept.agent, graph).await;
        let mut s = hub.state();
        if s.member_of(&accept.agent, accept.token) {
            s.follow(feed);
        } else {
            drop(s);
            feed.end();
        }
    }
    hub.reply(query, &Message::AcceptAck(ack)).await;
    hub.publish_status().await;
    if newly {
        hub.event(
            EventKind::Accepted,
            &accept.offer.job.id,
            Some(&accept.agent),
            format!("joined {}'s team ({})", accept.agent, accept.mode),
        )
        .await;
        return Some(Joined {
            agent: accept.agent,
            token: accept.token,
        });
    }
    if !joined {
        hub.drops().refused(query.key_expr().as_str(), "accept");
    }
    None
}

/// The acknowledgement of `accept`, and whether the robot newly joined the team (an agent
/// that asks again to replace a lost member accepts the members it kept once more).
fn take_acceptance(hub: &Hub, accept: &Accept) -> (AcceptAck, bool) {
    let mut s = hub.state();
    s.expire(Instant::now());
    let held_for_it = s.hold.as_ref().is_some_and(|h| {
        h.agent == accept.agent && h.request_id == accept.request_id && h.token == accept.token
    });
    let already_in = s.member_of(&accept.agent, accept.token);
    let accepted = held_for_it || already_in;
    if !accepted {
        tracing::debug!(
            robot = hub.id(),
            agent = %accept.agent,
            request_id = accept.request_id,
            hold = ?s.hold.as_ref().map(|h| (&h.agent, h.request_id)),
            team_of = ?s.team_of,
            mode = ?s.mode,
            "acceptance refused"
        );
    }
    let lease_until = Instant::now() + Duration::from_millis(hub.timing().lease_ms);
    if held_for_it {
        s.hold = None;
        s.team_of = Some(accept.agent.clone());
        s.membership = Some(Membership {
            agent: accept.agent.clone(),
            since: accept.request_id,
            token: accept.token,
            lease_until,
            offer: accept.offer.clone(),
        });
        s.mode = RobotState::Helper;
        s.stats.joined += 1;
    } else if let Some(membership) = s.membership.as_mut().filter(|_| already_in) {
        membership.lease_until = lease_until;
        membership.since = accept.request_id;
    }
    let ack = AcceptAck {
        request_id: accept.request_id,
        robot: hub.id().to_string(),
        accepted,
    };
    (ack, held_for_it)
}

/// A release from an agent (acknowledged whether or not it freed anything).
pub(super) async fn handle_release(hub: Arc<Hub>, query: Query, release: Release) {
    let freed = release_from(&hub, &release);
    hub.reply(&query, &Message::Ack).await;
    if freed {
        hub.publish_status().await;
        hub.event(
            EventKind::Released,
            "",
            Some(&release.agent),
            format!("released by {}", release.agent),
        )
        .await;
    } else {
        hub.drops().refused(query.key_expr().as_str(), "release");
    }
}

/// Frees the robot from `release.agent`'s hold or team, when the release carries that
/// hold's or membership's token; a release with another token (replayed, stale, forged)
/// frees nothing. True when it freed something.
fn release_from(hub: &Hub, release: &Release) -> bool {
    let mut s = hub.state();
    let mut freed = false;
    if s.hold
        .as_ref()
        .is_some_and(|h| h.agent == release.agent && h.token == release.token)
    {
        s.hold = None;
        freed = true;
    }
    if s.member_of(&release.agent, release.token) {
        s.leave_team();
        freed = true;
    }
    if s.hold.is_none() && s.team_of.is_none() && s.mode == RobotState::Helper {
        s.mode = s.free_mode();
    }
    freed
}

/// The agent renews this helper's membership: the lease runs `lease_ms` from now. The reply
/// says whether the helper is still in that team (false: the agent counts it lost).
pub(super) async fn handle_renew(hub: Arc<Hub>, query: Query, renew: Renew) {
    let renewed = hub.renew_lease(&renew.agent, renew.token);
    if !renewed {
        hub.drops().refused(query.key_expr().as_str(), "renew");
    }
    let ack = AcceptAck {
        request_id: 0,
        robot: hub.id().to_string(),
        accepted: renewed,
    };
    hub.reply(&query, &Message::AcceptAck(ack)).await;
}
