//! What a neighbour does in Phase 1 (Sec. II-B, Fig. 5): it answers a favor or
//! capability request on a scope it listens to ([`handle_ask`]), is then *held* for that
//! agent until the agent's round closes plus `hold_ms` ([`hold_for`]; a hold that runs out
//! frees it: "a timeout approach is used to indicate favor rejection"), forwards a Method 1
//! request it cannot help with to its own scope while hops are left ([`forward`]), takes an
//! acceptance into the agent's team ([`handle_accept`]) or a release out of it
//! ([`handle_release`]), and, while in a team, watches its agent's liveliness token
//! ([`watch_agent`]). A held or busy robot declines every other agent, so no robot is ever
//! committed to two teams. What it offers is [`capmesh_core::exchange::answer`]'s, the same
//! check as offline. With capmesh's chained favor, a Method 1 neighbour that grants part of
//! `C_req` also asks its own scope for the rest and relays those grants ([`chain_on`]).

use super::graph::join_graph;
use super::state::{Hold, Inner, Timing};
use capmesh_core::exchange;
use capmesh_protocol::messages::agent_to_neighbour::{Accept, Ask, Release, Routed};
use capmesh_protocol::messages::neighbour_to_agent::{AcceptAck, Answer, DeclineReason};
use capmesh_protocol::messages::robot_to_observer::{EventKind, RobotState};
use capmesh_protocol::{Message, RobotSpec};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::query::Query;

enum Verdict {
    Help(Answer),
    Decline(DeclineReason),
    Forward,
}

/// A Phase 1 request heard on one of this robot's scopes.
pub(super) async fn handle_ask(inner: Arc<Inner>, query: Query) {
    let started = Instant::now();
    let Some(message) = inner.decode(&query) else {
        return; // dropping the query sends the final reply
    };
    let Message::Ask(routed) = message else {
        inner
            .drops()
            .unexpected(query.key_expr().as_str(), &message);
        return;
    };
    let agent = routed.ask.agent().to_string();
    let request_id = routed.ask.request_id();
    if agent == inner.id() {
        return; // its own request, heard on its own scope
    }
    let me = inner.spec_now();
    // Method 2's wider ring: every robot that hears a capability request with hops left
    // passes it on to its own scope (unless that scope was asked already) and relays the
    // configurations it gathers, besides answering for itself. (A Method 1 neighbour
    // forwards only when it cannot help: it judges the favor itself.)
    let relay = matches!(routed.ask, Ask::Capability(_))
        && routed.hops_left > 0
        && !routed.asked.contains(&inner.cfg().scopes.ask);
    let verdict = {
        let mut s = inner.state();
        s.expire(Instant::now());
        if !s.remember(&agent, request_id) {
            Verdict::Decline(DeclineReason::Duplicate)
        } else if s.team_of.as_deref() == Some(agent.as_str()) {
            // Already in this agent's team: it asks again to replace a lost member; keep
            // offering help without a new hold.
            help(&me, &routed).map_or(Verdict::Decline(DeclineReason::CannotHelp), Verdict::Help)
        } else if s.low_battery() {
            Verdict::Decline(DeclineReason::LowBattery)
        } else if let Some(h) = s.hold.as_ref().filter(|h| h.agent != agent) {
            Verdict::Decline(DeclineReason::Held {
                agent: h.agent.clone(),
            })
        } else if s.mode != RobotState::Idle && s.hold.is_none() {
            Verdict::Decline(DeclineReason::Busy)
        } else if let Some(answer) = help(&me, &routed) {
            // The agent decides only once its round closes, up to `budget_ms` from now: the
            // hold covers that, then `hold_ms` for the acceptance to arrive.
            s.hold = Some(Hold {
                agent: agent.clone(),
                request_id,
                until: Instant::now() + hold_for(inner.timing(), &routed),
            });
            s.mode = RobotState::Helper;
            Verdict::Help(answer)
        } else if matches!(routed.ask, Ask::Favor(_))
            && routed.hops_left > 0
            && !routed.asked.contains(&inner.cfg().scopes.ask)
        {
            Verdict::Forward
        } else {
            Verdict::Decline(DeclineReason::CannotHelp)
        }
    };
    let duplicate = matches!(verdict, Verdict::Decline(DeclineReason::Duplicate));
    if relay && !duplicate {
        let detail = format!("passes {agent}'s request {request_id} on to its scope");
        relay_configurations(&inner, &query, routed.clone(), started).await;
        inner
            .event(EventKind::FavorForwarded, "", Some(&agent), detail)
            .await;
    }
    match verdict {
        Verdict::Help(answer) => {
            inner.state().stats.helped += 1;
            let rest = chain_on(&inner, &routed, &answer, &me);
            inner.reply(&query, &Message::Answer(answer)).await;
            if let Some(rest) = rest {
                let detail = format!("asks its scope for the rest of {agent}'s C_req");
                pass_on(&inner, &query, rest, started, |a| {
                    matches!(a, Answer::Grant(_))
                })
                .await;
                inner
                    .event(EventKind::FavorForwarded, "", Some(&agent), detail)
                    .await;
            }
            inner.publish_status().await;
            let detail = format!("helps {agent} (request {request_id})");
            inner
                .event(EventKind::FavorGranted, "", Some(&agent), detail)
                .await;
            let hold = hold_for(inner.timing(), &routed);
            expire_hold_later(inner.clone(), agent, request_id, hold);
        }
        Verdict::Decline(reason) => {
            inner.state().stats.declined += 1;
            let detail = format!("declines {agent} (request {request_id}): {reason:?}");
            let decline = Answer::Decline {
                request_id,
                robot: inner.id().to_string(),
                reason,
            };
            inner.reply(&query, &Message::Answer(decline)).await;
            inner
                .event(EventKind::FavorDeclined, "", Some(&agent), detail)
                .await;
        }
        Verdict::Forward => {
            let detail = format!("forwards {agent}'s request {request_id}");
            forward(&inner, &query, routed, started).await;
            inner
                .event(EventKind::FavorForwarded, "", Some(&agent), detail)
                .await;
        }
    }
}

/// How long a robot that answered `routed` with help stays held: what is left of the
/// agent's round (it cannot accept before the round closes) plus `hold_ms`. A hold shorter
/// than the round made acceptances fail whenever a round ran its whole budget (a silent
/// neighbour, e.g. one that had just died).
fn hold_for(timing: &Timing, routed: &Routed) -> Duration {
    Duration::from_millis(u64::from(routed.budget_ms) + timing.hold_ms)
}

/// A hold that is still there when its time is up ends ("a timeout approach is used to
/// indicate favor rejection"): the robot is free again, says so, and logs the timeout.
fn expire_hold_later(inner: Arc<Inner>, agent: String, request_id: u64, hold: Duration) {
    tokio::spawn(async move {
        tokio::time::sleep(hold + Duration::from_millis(1)).await;
        let expired = {
            let mut s = inner.state();
            let still = s
                .hold
                .as_ref()
                .is_some_and(|h| h.agent == agent && h.request_id == request_id);
            if still {
                s.expire(Instant::now());
            }
            still && s.hold.is_none()
        };
        if expired {
            inner.publish_status().await;
            let detail = format!(
                "{}'s hold for {agent} (request {request_id}) ran out: no acceptance",
                inner.id()
            );
            inner
                .event(EventKind::HoldExpired, "", Some(&agent), detail)
                .await;
        }
    });
}

/// The chained favor to pass on after granting part of `C_req` (capmesh's extension of
/// Method 1): the request narrowed to what this robot leaves of `C_req`, while hops are left
/// and its scope was not asked yet.
fn chain_on(inner: &Inner, routed: &Routed, answer: &Answer, me: &RobotSpec) -> Option<Routed> {
    let (Ask::Favor(request), Answer::Grant(grant)) = (&routed.ask, answer) else {
        return None;
    };
    if !grant.covers_part || routed.hops_left == 0 || routed.asked.contains(&inner.cfg().scopes.ask)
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

/// Passes a request on to this robot's own scope (one hop fewer, the budget less what is
/// spent and a margin for relaying) and relays to the asker every answer it gathers that
/// `relayed` keeps. Nothing is passed on when too little of the budget is left.
async fn pass_on(
    inner: &Arc<Inner>,
    query: &Query,
    mut routed: Routed,
    started: Instant,
    relayed: fn(&Answer) -> bool,
) {
    let spent = started.elapsed().as_millis() as u64 + inner.timing().forward_margin_ms;
    let budget = u64::from(routed.budget_ms).saturating_sub(spent);
    if budget <= inner.timing().forward_margin_ms {
        return;
    }
    routed.hops_left -= 1;
    routed.budget_ms = budget as u32;
    routed.path.push(inner.id().to_string());
    routed.asked.push(inner.cfg().scopes.ask.clone());
    inner.state().stats.forwarded += 1;
    let (answers, _) = inner
        .ask_scope(&routed, Duration::from_millis(budget))
        .await;
    for answer in answers.into_iter().filter(relayed) {
        inner.reply(query, &Message::Answer(answer)).await;
    }
}

/// A Method 1 neighbour that cannot help passes the favor on and relays every grant it
/// gathers, then declines for itself (Fig. 5).
async fn forward(inner: &Arc<Inner>, query: &Query, routed: Routed, started: Instant) {
    let request_id = routed.ask.request_id();
    pass_on(inner, query, routed, started, |a| {
        matches!(a, Answer::Grant(_))
    })
    .await;
    inner.state().stats.declined += 1;
    let decline = Answer::Decline {
        request_id,
        robot: inner.id().to_string(),
        reason: DeclineReason::CannotHelp,
    };
    inner.reply(query, &Message::Answer(decline)).await;
}

/// Method 2's wider ring: a capability request passed on, every configuration gathered
/// relayed. The robots that answer are held for the agent as in its own round; the agent
/// releases those it does not choose.
async fn relay_configurations(inner: &Arc<Inner>, query: &Query, routed: Routed, started: Instant) {
    pass_on(inner, query, routed, started, |a| {
        matches!(a, Answer::Configuration(_))
    })
    .await;
}

/// An acceptance from an agent: joins its team if held for that round (or already in it),
/// following the team's graph first when the team executes.
pub(super) async fn handle_accept(inner: Arc<Inner>, query: Query, accept: Accept) {
    let ack = take_acceptance(&inner, &accept);
    let joined = ack.accepted;
    if joined && accept.executes {
        // Follow the team's graph before acknowledging, so the agent's first
        // updates find the subscriber declared.
        let membership = join_graph(&inner, &accept.agent).await;
        inner.state().follow(membership);
    }
    inner.reply(&query, &Message::AcceptAck(ack)).await;
    inner.publish_status().await;
    if joined {
        inner
            .event(
                EventKind::Accepted,
                &accept.job,
                Some(&accept.agent),
                format!("joined {}'s team ({})", accept.agent, accept.mode),
            )
            .await;
        watch_agent(inner.clone(), accept.agent.clone());
    }
}

/// A release from an agent (acknowledged whether or not it freed anything).
pub(super) async fn handle_release(inner: Arc<Inner>, query: Query, release: Release) {
    let freed = release_from(&inner, &release);
    inner.reply(&query, &Message::Ack).await;
    inner.publish_status().await;
    if freed {
        inner
            .event(
                EventKind::Released,
                "",
                Some(&release.agent),
                format!("released by {}", release.agent),
            )
            .await;
    }
}

fn take_acceptance(inner: &Inner, accept: &Accept) -> AcceptAck {
    let mut s = inner.state();
    s.expire(Instant::now());
    let held_for_it = s
        .hold
        .as_ref()
        .is_some_and(|h| h.agent == accept.agent && h.request_id == accept.request_id);
    let already_in = s.team_of.as_deref() == Some(accept.agent.as_str());
    let accepted = held_for_it || already_in;
    if !accepted {
        tracing::debug!(
            robot = inner.id(),
            agent = %accept.agent,
            request_id = accept.request_id,
            hold = ?s.hold.as_ref().map(|h| (&h.agent, h.request_id)),
            team_of = ?s.team_of,
            mode = ?s.mode,
            "acceptance refused"
        );
    }

    if accepted {
        s.hold = None;
        s.team_of = Some(accept.agent.clone());
        s.team_since = accept.request_id;
        s.mode = RobotState::Helper;
        s.stats.joined += u64::from(held_for_it);
    }
    AcceptAck {
        request_id: accept.request_id,
        robot: inner.id().to_string(),
        accepted,
    }
}

/// Frees the robot from `release.agent`'s hold or team. An agent's request ids grow, so a
/// release from an older round (sent before this robot was asked again or joined) is stale
/// and ignored; request id 0 releases whatever the agent holds (the job is over).
/// True when it freed something.
fn release_from(inner: &Inner, release: &Release) -> bool {
    let applies = |since: u64| release.request_id == 0 || release.request_id >= since;
    let mut s = inner.state();
    let mut freed = false;
    if s.hold
        .as_ref()
        .is_some_and(|h| h.agent == release.agent && applies(h.request_id))
    {
        s.hold = None;
        freed = true;
    }
    if s.team_of.as_deref() == Some(release.agent.as_str()) && applies(s.team_since) {
        s.team_of = None;
        freed = true;
        s.end_membership();
    }
    if s.hold.is_none() && s.team_of.is_none() && s.mode == RobotState::Helper {
        s.mode = s.free_mode();
    }
    freed
}

/// A helper watches its agent's liveliness token while in its team: if the agent vanishes,
/// the helper frees itself.
fn watch_agent(inner: Arc<Inner>, agent: String) {
    tokio::spawn(async move {
        let Some(sub) = inner.watch_alive(&agent).await else {
            return;
        };
        loop {
            let still_in = inner.state().team_of.as_deref() == Some(agent.as_str());
            if !still_in {
                return;
            }
            match tokio::time::timeout(Duration::from_millis(500), sub.recv_async()).await {
                Ok(Ok(sample)) if sample.kind() == zenoh::sample::SampleKind::Delete => {
                    tracing::info!(robot = inner.id(), agent = %agent, "agent vanished; free again");
                    let _ = release_from(
                        &inner,
                        &Release {
                            request_id: 0,
                            agent: agent.clone(),
                        },
                    );
                    inner.publish_status().await;
                    return;
                }
                Ok(Ok(_)) | Err(_) => {}
                Ok(Err(_)) => return,
            }
        }
    });
}
