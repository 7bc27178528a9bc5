//! The robot's own body, below the roles: one action at a time ([`drive`]: a `get` on the
//! robot's `act` key, served by the physics stub or a real driver), and a step performed
//! for a team with its events for the viewer ([`perform`]), whether the agent does its own
//! step or a helper does one for its agent. It imports only the hub.

use super::hub::Hub;
use capmesh_protocol::messages::driver_to_robot::Outcome;
use capmesh_protocol::messages::robot_to_driver::Act;
use capmesh_protocol::messages::robot_to_observer::EventKind;
use capmesh_protocol::Message;
use std::sync::Arc;
use std::time::Duration;

/// One action of this robot's own body: a `get` on its `act` key, answered by the driver
/// when the action is over. A missing or broken driver is a failed outcome, never a hang.
///
/// A body does one action at a time, to its end: the action runs in a task of its own under
/// the body's lock, so an action whose caller gave up (the team's work cut short when a
/// helper was lost, a step performed for an agent that is gone) still ends before the next
/// one starts, and the next plan begins from a body that is not in the middle of something
/// (its `Report` waits for it).
async fn drive(hub: &Arc<Hub>, act: Act) -> Outcome {
    let (own, action_id) = (hub.clone(), act.action_id);
    let run = tokio::spawn(async move {
        let _body = own.body_lock().lock().await;
        drive_now(&own, act).await
    });
    match run.await {
        Ok(outcome) => outcome,
        Err(e) => Outcome::failed(
            hub.body_now(),
            action_id,
            format!("the action stopped: {e}"),
        ),
    }
}

async fn drive_now(hub: &Hub, act: Act) -> Outcome {
    let failed = |error: String, hub: &Hub| Outcome::failed(hub.body_now(), act.action_id, error);
    let key = hub.keys().act(hub.id());
    let timeout = Duration::from_millis(hub.timing().action_timeout_ms);
    let mut replies =
        match capmesh_mesh::call(hub.session(), &key, &Message::Act(act.clone()), timeout).await {
            Ok(r) => r,
            Err(e) => return failed(format!("cannot reach the body on {key}: {e}"), hub),
        };
    let outcome = replies
        .first(hub.drops(), |m| match m {
            Message::Outcome(o) if o.action_id == act.action_id && o.robot == act.robot => Some(o),
            _ => None,
        })
        .await;
    if let Some(o) = outcome {
        hub.take_body(&o.body);
        return o;
    }
    let why = if !replies.ran_out() {
        format!("nothing serves {key}")
    } else {
        format!(
            "no body answered on {key} within {} ms",
            timeout.as_millis()
        )
    };
    failed(
        format!("{why} (is the physics stub or the robot's driver running?)"),
        hub,
    )
}

/// Executes `act` with this robot's body for `agent`'s team (`agent` is this robot for its
/// own steps).
pub(super) async fn perform(hub: &Arc<Hub>, agent: &str, job: &str, act: Act) -> Outcome {
    let command = act.command.clone();
    hub.event(
        EventKind::ActionStarted,
        job,
        Some(agent),
        format!("{command:?}"),
    )
    .await;
    let outcome = drive(hub, act).await;
    let (kind, detail) = match &outcome.error {
        None => (EventKind::ActionDone, format!("{command:?}")),
        Some(e) => (EventKind::ActionFailed, format!("{command:?}: {e}")),
    };
    hub.event(kind, job, Some(agent), detail).await;
    outcome
}
