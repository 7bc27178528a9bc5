//! A helper, a member of an agent's team: it performs the steps its agent hands it
//! ([`handle_perform`], with its own body), and watches its agent while the membership lasts
//! ([`watch_agent`]: the agent's liveliness token and the lease the agent renews). When the
//! agent is lost the membership ends; the member that is the team's successor (the lowest
//! id among the live members of the team's shared graph, [`successor`]) returns a
//! [`Succession`] to the switchboard, which has it take the job over as the agent; every
//! other member is free again. It imports only the hub.

use super::hub::{AliveSubscriber, GraphHandle, Hub, Succession};
use capmesh_protocol::messages::driver_to_robot::Outcome;
use capmesh_protocol::messages::robot_to_observer::{EventKind, RobotState};
use capmesh_protocol::messages::team::{Perform, Performed};
use capmesh_protocol::Message;
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::query::Query;

/// A member's side of a [`Perform`]: only for the team it is in, under its token there
/// (the step renews the membership), and only for its own body.
pub(super) async fn handle_perform(hub: Arc<Hub>, query: Query, perform: Perform) {
    let in_team = hub.renew_lease(&perform.agent, perform.token) && perform.act.robot == hub.id();
    let performed = if in_team {
        let _performing = hub.performing();
        Performed {
            outcome: hub.perform(&perform.agent, &perform.job, perform.act).await,
        }
    } else {
        hub.drops().refused(query.key_expr().as_str(), "perform");
        Performed {
            outcome: Outcome::failed(
                hub.body_now(),
                perform.act.action_id,
                format!(
                    "{} is not in {}'s team; it does not act for it",
                    hub.id(),
                    perform.agent
                ),
            ),
        }
    };
    hub.reply(&query, &Message::Performed(performed)).await;
}

/// While in `agent`'s team (under `token`), a helper watches the agent: its liveliness token
/// (one already gone when the subscriber is declared sends no `Delete`, so its presence is
/// checked first) and the lease the agent renews. When either says the agent is gone the
/// membership ends ([`agent_lost`]); `None` also when the membership ended otherwise.
pub(super) async fn watch_agent(hub: &Arc<Hub>, agent: &str, token: u64) -> Option<Succession> {
    let sub = hub.watch_alive(agent).await;
    let tick = Duration::from_millis((hub.timing().lease_ms / 4).clamp(20, 500));
    let mut gone = !present(hub, agent, sub.as_deref()).await;
    let why = loop {
        if gone {
            break format!("{agent} vanished");
        }
        {
            let s = hub.state();
            let membership = s
                .membership
                .as_ref()
                .filter(|_| s.member_of(agent, token))?;
            if membership.lease_until <= Instant::now() {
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
    agent_lost(hub, agent, token, &why).await
}

/// True when `robot`'s liveliness token is there: the subscriber's history shows it (a first
/// `Put`), or a liveliness `get` finds it. Both must miss it to call it absent.
async fn present(hub: &Hub, robot: &str, sub: Option<&AliveSubscriber>) -> bool {
    if let Some(sub) = sub {
        let wait = Duration::from_millis(hub.timing().rpc_timeout_ms);
        match tokio::time::timeout(wait, sub.recv_async()).await {
            Ok(Ok(s)) if s.kind() == zenoh::sample::SampleKind::Put => return true,
            Ok(Ok(_)) => return false, // a Delete: it just went
            _ => {}
        }
    }
    hub.is_alive(robot).await
}

/// The helper's agent is gone (`why`). The membership ends; if the team shares a graph and
/// this robot is its successor ([`successor`]), the [`Succession`] says so (the switchboard
/// has the agent role take the job over); every other member is simply free again (and
/// answers the successor's round like any neighbour).
async fn agent_lost(hub: &Arc<Hub>, agent: &str, token: u64, why: &str) -> Option<Succession> {
    let (offer, graph) = {
        let mut s = hub.state();
        if !s.member_of(agent, token) {
            return None;
        }
        s.stats.orphaned += 1;
        // Not idle while the successor is elected: it takes no other job meanwhile.
        s.mode = RobotState::Busy;
        let offer = s.membership.as_ref().map(|m| m.offer.clone());
        let graph = s.graph_feed.as_ref().map(|feed| feed.graph.clone());
        (offer, graph)
    };
    tracing::info!(robot = hub.id(), %agent, %why, "the team's agent is gone");
    if let (Some(offer), Some(graph)) = (offer, graph) {
        if offer.site.is_some() && successor(hub, agent, &graph).await.as_deref() == Some(hub.id())
        {
            let lost = agent.to_string();
            return Some(Succession {
                offer,
                graph,
                lost,
                token,
            });
        }
    }
    {
        let mut s = hub.state();
        if s.member_of(agent, token) {
            s.leave_team();
        }
    }
    hub.publish_status().await;
    let detail = format!("{} is free again: {why}", hub.id());
    hub.event(EventKind::Released, "", Some(agent), detail)
        .await;
    None
}

/// The one successor of `lost` as agent of the team whose graph is `graph`: the lowest id
/// among the team's members (the robot layer of the shared graph) whose liveliness token is
/// on the mesh. `None` when the graph names no member but `lost`, when `lost` is still on
/// the mesh (its lease ran out, but it is not gone: no take-over), or when the liveliness
/// `get` cannot be trusted (it does not even see this robot).
async fn successor(hub: &Hub, lost: &str, graph: &GraphHandle) -> Option<String> {
    let members: Vec<String> = graph
        .lock()
        .odkg
        .robots()
        .map(|r| r.id.clone())
        .filter(|id| id != lost)
        .collect();
    if !members.iter().any(|m| m == hub.id()) {
        return None;
    }
    // Only the team's tokens (its members', the lost agent's): never the whole fleet's.
    let mut asked = members.clone();
    asked.push(lost.to_string());
    let alive = hub.alive_among(&asked).await?;
    if !alive.contains(hub.id()) || alive.contains(lost) {
        return None;
    }
    members.into_iter().filter(|m| alive.contains(m)).min()
}
