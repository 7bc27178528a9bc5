//! What a neighbour does in Phase 1 (Sec. II-B, Fig. 5): it answers a favor or
//! capability request on a scope it listens to ([`handle_ask`]), is then *held* for that
//! agent until the agent's round closes plus `hold_ms` ([`hold_for`]; a hold that runs out
//! frees it: "a timeout approach is used to indicate favor rejection"), forwards a Method 1
//! request it cannot help with to its own scope while hops are left ([`forward`]), takes an
//! acceptance into the agent's team ([`handle_accept`]) or a release out of it
//! ([`handle_release`]), and, while in a team, watches its agent ([`watch_team`]): its
//! liveliness token and the lease the agent renews ([`handle_renew`]). A held or busy robot
//! declines every other agent, so no robot is ever committed to two teams. What it offers is
//! [`capmesh_core::exchange::answer`]'s, the same check as offline.
//!
//! What a request claims is bounded by this robot's own limits: the round's budget (hence
//! the hold, and a forward's query timeout) by its `round_timeout_ms`. Every hold has a
//! fresh random token that only the asking agent learns (it travels in the answer); an
//! acceptance or release is believed only when it echoes the token, so a replayed or
//! forged one changes nothing. Every membership ends on its own: when the agent's
//! liveliness token vanishes (or is already gone when the helper starts watching), or when
//! the agent has not renewed it for `lease_ms`. A member that outlives its agent takes the
//! job over when it is the successor ([`agent_lost`]: the lowest id among the live members
//! of the team's shared graph). With capmesh's chained favor, a Method 1 neighbour that
//! grants part of `C_req` also asks its own scope for the rest and relays those grants
//! ([`chain_on`]).

use super::graph::{join_graph, GraphHandle};
use super::state::{fresh_token, AliveSubscriber, Hold, Inner, Team, Timing};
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

/// A Phase 1 request heard on one of this robot's scopes.
pub(super) async fn handle_ask(inner: Arc<Inner>, query: Query) {
    let started = Instant::now();
    let Some(message) = inner.decode_proven(&query) else {
        return; // dropping the query sends the final reply
    };
    let Message::Ask(mut routed) = message else {
        inner
            .drops()
            .unexpected(query.key_expr().as_str(), &message);
        return;
    };
    // What the request claims is bounded by this robot's own limits: a forged budget of
    // u32::MAX ms would otherwise hold it for 50 days.
    routed.budget_ms = bounded_budget(inner.timing(), routed.budget_ms);
    let agent = routed.ask.agent().to_string();
    let request_id = routed.ask.request_id();
    if agent == inner.id() {
        return; // its own request, heard on its own scope
    }
    drop_orphan_hold(&inner, Some(&agent)).await;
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
        } else if s.team.as_ref().is_some_and(|t| t.agent == agent) {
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
                until: Instant::now() + hold_for(inner.timing(), &routed),
            });
            s.mode = RobotState::Helper;
            Verdict::Help(answer, token)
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
        Verdict::Help(answer, token) => {
            inner.state().stats.helped += 1;
            let rest = chain_on(&inner, &routed, &answer, &me);
            let response = Response { answer, token };
            inner.reply(&query, &Message::Answer(response)).await;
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
            expire_hold_later(inner.clone(), agent, token, hold);
        }
        Verdict::Decline(reason) => {
            inner.state().stats.declined += 1;
            let detail = format!("declines {agent} (request {request_id}): {reason:?}");
            inner
                .reply(&query, &decline(inner.id(), request_id, reason))
                .await;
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

/// A hold for an agent that is gone ends at once: its acceptance or release will never come
/// (an agent that dies right after its round takes its releases with it). Checked when
/// another agent asks (`except`: that agent) or a job is offered, with a liveliness `get`.
pub(super) async fn drop_orphan_hold(inner: &Inner, except: Option<&str>) {
    let held = {
        let s = inner.state();
        s.hold
            .as_ref()
            .filter(|h| Some(h.agent.as_str()) != except)
            .map(|h| (h.agent.clone(), h.token))
    };
    let Some((agent, token)) = held else {
        return;
    };
    if inner.is_alive(&agent).await {
        return;
    }
    let freed = {
        let mut s = inner.state();
        let same = s.hold.as_ref().is_some_and(|h| h.token == token);
        if same {
            s.hold = None;
            if s.mode == RobotState::Helper && s.team_of.is_none() {
                s.mode = s.free_mode();
            }
        }
        same
    };
    if freed {
        tracing::info!(robot = inner.id(), %agent, "the agent that holds this robot is gone; free again");
        inner.publish_status().await;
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
fn expire_hold_later(inner: Arc<Inner>, agent: String, token: u64, hold: Duration) {
    tokio::spawn(async move {
        tokio::time::sleep(hold + Duration::from_millis(1)).await;
        let expired = {
            let mut s = inner.state();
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
            inner.publish_status().await;
            let detail = format!("{}'s hold for {agent} ran out: no acceptance", inner.id());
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

/// Passes a request on to this robot's own scope (one hop fewer, the budget, already bounded
/// by this robot's own, less what is spent and a margin for relaying) and relays to the
/// asker every answer it gathers that `relayed` keeps, with the token of its hold. Nothing is
/// passed on when too little of the budget is left.
async fn pass_on(
    inner: &Arc<Inner>,
    query: &Query,
    mut routed: Routed,
    started: Instant,
    relayed: fn(&Answer) -> bool,
) {
    let spent = started.elapsed().as_millis() as u64 + inner.timing().forward_margin_ms;
    let claimed = bounded_budget(inner.timing(), routed.budget_ms);
    let budget = u64::from(claimed).saturating_sub(spent);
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
    for response in answers.into_iter().filter(|r| relayed(&r.answer)) {
        inner.reply(query, &Message::Answer(response)).await;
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
    let declined = decline(inner.id(), request_id, DeclineReason::CannotHelp);
    inner.reply(query, &declined).await;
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

/// An acceptance from an agent: joins its team if held for that round under the token it
/// echoes (or already in it under that token), following the team's graph first when the
/// team executes; then watches the agent ([`watch_team`]).
pub(super) async fn handle_accept(inner: Arc<Inner>, query: Query, accept: Accept) {
    let (ack, newly) = take_acceptance(&inner, &accept);
    let joined = ack.accepted;
    if newly && accept.executes {
        // Follow the team's graph before acknowledging, so the agent's first
        // updates find the subscriber declared.
        let membership = join_graph(&inner, &accept.agent).await;
        let mut s = inner.state();
        if s.member_of(&accept.agent, accept.token) {
            s.follow(membership);
        } else {
            drop(s);
            membership.end();
        }
    }
    inner.reply(&query, &Message::AcceptAck(ack)).await;
    inner.publish_status().await;
    if newly {
        inner
            .event(
                EventKind::Accepted,
                &accept.offer.job.id,
                Some(&accept.agent),
                format!("joined {}'s team ({})", accept.agent, accept.mode),
            )
            .await;
        watch_team(inner.clone(), accept.agent.clone(), accept.token);
    } else if !joined {
        inner.drops().refused(query.key_expr().as_str(), "accept");
    }
}

/// A release from an agent (acknowledged whether or not it freed anything).
pub(super) async fn handle_release(inner: Arc<Inner>, query: Query, release: Release) {
    let freed = release_from(&inner, &release);
    inner.reply(&query, &Message::Ack).await;
    if freed {
        inner.publish_status().await;
        inner
            .event(
                EventKind::Released,
                "",
                Some(&release.agent),
                format!("released by {}", release.agent),
            )
            .await;
    } else {
        inner.drops().refused(query.key_expr().as_str(), "release");
    }
}

/// The agent renews this helper's membership: the lease runs `lease_ms` from now. The reply
/// says whether the helper is still in that team (false: the agent counts it lost).
pub(super) async fn handle_renew(inner: Arc<Inner>, query: Query, renew: Renew) {
    let renewed = renew_lease(&inner, &renew.agent, renew.token);
    if !renewed {
        inner.drops().refused(query.key_expr().as_str(), "renew");
    }
    let ack = AcceptAck {
        request_id: 0,
        robot: inner.id().to_string(),
        accepted: renewed,
    };
    inner.reply(&query, &Message::AcceptAck(ack)).await;
}

/// Renews the membership of `agent`'s team under `token`, if this robot is in it.
pub(super) fn renew_lease(inner: &Inner, agent: &str, token: u64) -> bool {
    let lease = Duration::from_millis(inner.timing().lease_ms);
    let mut s = inner.state();
    if !s.member_of(agent, token) {
        return false;
    }
    if let Some(team) = s.team.as_mut() {
        team.lease_until = Instant::now() + lease;
    }
    true
}

/// The acknowledgement of `accept`, and whether the robot newly joined the team (an agent
/// that asks again to replace a lost member accepts the members it kept once more).
fn take_acceptance(inner: &Inner, accept: &Accept) -> (AcceptAck, bool) {
    let mut s = inner.state();
    s.expire(Instant::now());
    let held_for_it = s.hold.as_ref().is_some_and(|h| {
        h.agent == accept.agent && h.request_id == accept.request_id && h.token == accept.token
    });
    let already_in = s.member_of(&accept.agent, accept.token);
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
    let lease_until = Instant::now() + Duration::from_millis(inner.timing().lease_ms);
    if held_for_it {
        s.hold = None;
        s.team_of = Some(accept.agent.clone());
        s.team = Some(Team {
            agent: accept.agent.clone(),
            since: accept.request_id,
            token: accept.token,
            lease_until,
            offer: accept.offer.clone(),
        });
        s.mode = RobotState::Helper;
        s.stats.joined += 1;
    } else if let Some(team) = s.team.as_mut().filter(|_| already_in) {
        team.lease_until = lease_until;
        team.since = accept.request_id;
    }
    let ack = AcceptAck {
        request_id: accept.request_id,
        robot: inner.id().to_string(),
        accepted,
    };
    (ack, held_for_it)
}

/// Frees the robot from `release.agent`'s hold or team, when the release carries that
/// hold's or membership's token; a release with another token (replayed, stale, forged)
/// frees nothing. True when it freed something.
fn release_from(inner: &Inner, release: &Release) -> bool {
    let mut s = inner.state();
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

/// While in `agent`'s team (under `token`), a helper watches the agent: its liveliness token
/// (one already gone when the subscriber is declared sends no `Delete`, so its presence is
/// checked first) and the lease the agent renews. When either says the agent is gone the
/// membership ends ([`agent_lost`]).
fn watch_team(inner: Arc<Inner>, agent: String, token: u64) {
    tokio::spawn(async move {
        let sub = inner.watch_alive(&agent).await;
        let tick = Duration::from_millis((inner.timing().lease_ms / 4).clamp(20, 500));
        let mut gone = !present(&inner, &agent, sub.as_ref()).await;
        let why = loop {
            if gone {
                break format!("{agent} vanished");
            }
            {
                let s = inner.state();
                let Some(team) = s.team.as_ref().filter(|_| s.member_of(&agent, token)) else {
                    return;
                };
                if team.lease_until <= Instant::now() {
                    break format!("{agent} did not renew the membership in time");
                }
            }
            match &sub {
                Some(sub) => match tokio::time::timeout(tick, sub.recv_async()).await {
                    Ok(Ok(sample)) => gone = sample.kind() == zenoh::sample::SampleKind::Delete,
                    Ok(Err(_)) => tokio::time::sleep(tick).await,
                    Err(_) => {}
                },
                None => tokio::time::sleep(tick).await,
            }
        };
        agent_lost(&inner, &agent, token, &why).await;
    });
}

/// True when `robot`'s liveliness token is there: the subscriber's history shows it (a first
/// `Put`), or a liveliness `get` finds it. Both must miss it to call it absent.
async fn present(inner: &Inner, robot: &str, sub: Option<&AliveSubscriber>) -> bool {
    if let Some(sub) = sub {
        let wait = Duration::from_millis(inner.timing().rpc_timeout_ms);
        match tokio::time::timeout(wait, sub.recv_async()).await {
            Ok(Ok(s)) if s.kind() == zenoh::sample::SampleKind::Put => return true,
            Ok(Ok(_)) => return false, // a Delete: it just went
            _ => {}
        }
    }
    inner.is_alive(robot).await
}

/// The helper's agent is gone (`why`). The membership ends; if the team shares a graph and
/// this robot is its successor ([`successor`]), it takes the job over as the new agent
/// ([`super::recruit::take_over`]); every other member is simply free again (and answers
/// the successor's round like any neighbour).
pub(super) async fn agent_lost(inner: &Arc<Inner>, agent: &str, token: u64, why: &str) {
    let (offer, graph) = {
        let mut s = inner.state();
        if !s.member_of(agent, token) {
            return;
        }
        s.stats.orphaned += 1;
        // Not idle while the successor is elected: it takes no other job meanwhile.
        s.mode = RobotState::Busy;
        let offer = s.team.as_ref().map(|t| t.offer.clone());
        let graph = s.membership.as_ref().map(|m| m.graph.clone());
        (offer, graph)
    };
    tracing::info!(robot = inner.id(), %agent, %why, "the team's agent is gone");
    let take_over = match (&offer, &graph) {
        (Some(offer), Some(graph)) if offer.site.is_some() => {
            successor(inner, agent, graph).await.as_deref() == Some(inner.id())
        }
        _ => false,
    };
    match (take_over, offer, graph) {
        (true, Some(offer), Some(graph)) => {
            super::recruit::take_over(inner, offer, graph, agent, token).await
        }
        _ => {
            {
                let mut s = inner.state();
                if s.member_of(agent, token) {
                    s.leave_team();
                }
            }
            inner.publish_status().await;
            inner
                .event(
                    EventKind::Released,
                    "",
                    Some(agent),
                    format!("{} is free again: {why}", inner.id()),
                )
                .await;
        }
    }
}

/// The one successor of `lost` as agent of the team whose graph is `graph`: the lowest id
/// among the team's members (the robot layer of the shared graph) whose liveliness token is
/// on the mesh. `None` when the graph names no member but `lost`, when `lost` is still on
/// the mesh (its lease ran out, but it is not gone: no take-over), or when the liveliness
/// `get` cannot be trusted (it does not even see this robot).
pub(super) async fn successor(inner: &Inner, lost: &str, graph: &GraphHandle) -> Option<String> {
    let members: Vec<String> = graph
        .lock()
        .odkg
        .robots()
        .map(|r| r.id.clone())
        .filter(|id| id != lost)
        .collect();
    if !members.iter().any(|m| m == inner.id()) {
        return None;
    }
    let alive = inner.alive_among(&inner.keys().all_alive()).await?;
    if !alive.contains(inner.id()) || alive.contains(lost) {
        return None;
    }
    members.into_iter().filter(|m| alive.contains(m)).min()
}
