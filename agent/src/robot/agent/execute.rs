//! Phases 2 and 3 on the mesh (Fig. 2), the agent's side: the committed team plans
//! ([`capmesh_core::plan`]) and executes through its members' bodies, while every member
//! keeps the team's graph (the hub follows and shares it).
//!
//! [`execute`] writes the team's robot layer and `G^job_initial` into the graph (Phase 2),
//! asks every member's body where it is, builds the [`Planner`] for the team's [`Roster`]
//! and runs one task per lane of the plan (Phase 3). Each step goes to the member whose
//! component the hardware control chose ([`dispatch`]): the agent's own steps go straight
//! to its body (`body::perform`), a helper's as a [`Perform`] on its `rpc` key (the helper
//! performs it with its own body and answers with a `Performed`). The agent, which planned
//! the step, turns its outcome into observations ([`plan::observations`]: it knows which box
//! the step was for) and shares them with the team. The job is done when the job layer is
//! connected and its kinematic relations are the goal's (`Odkg::completion`);
//! `completion_s` is the world's clock then, minus the offer's `issued_s`. The agent takes
//! only the outcome of the action it asked, from the robot it asked: a `Performed` of
//! another action or robot is counted as unexpected. It imports only the hub and the body.

use super::super::body;
use super::super::hub::{GraphHandle, Hub};
use capmesh_core::odkg::{self, NodeKey, Observation, Odkg};
use capmesh_core::plan::{self, LaneStep, Planner, Roster, Step};
use capmesh_core::WorkingMode;
use capmesh_protocol::messages::driver_to_robot::{Body, Outcome};
use capmesh_protocol::messages::robot_to_driver::{Act, Command};
use capmesh_protocol::messages::team::Perform;
use capmesh_protocol::messages::to_robot::{JobOffer, Site};
use capmesh_protocol::{Message, RobotSpec};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What a finished execution reports.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Executed {
    /// Simulated seconds from `issued_s` to the job layer reaching the goal.
    pub completion_s: f64,
    /// Actions executed.
    pub actions: u32,
}

/// Every helper's token in the team, by id (a step handed to a helper carries it).
pub(super) type Tokens = BTreeMap<String, u64>;

/// The agent's side: plans for `team` and runs every lane until the job is done.
pub(super) async fn execute(
    hub: &Arc<Hub>,
    offer: &JobOffer,
    site: &Site,
    roster: Roster,
    graph: &GraphHandle,
    tokens: &Tokens,
) -> Result<Executed, String> {
    let tokens = Arc::new(tokens.clone());
    let job = offer.job.id.clone();
    let me = hub.id().to_string();
    // Phase 2: the team's robot layer and G_initial. After a lost helper was replaced the
    // graph already knows the job: the robot layer changes (the lost member's nodes go),
    // the job layer stays what the team observed.
    let members: Vec<&RobotSpec> = roster.members.iter().collect();
    let mut observations = gone_members(&graph.lock().odkg, &roster);
    observations.extend(if roster.mode == WorkingMode::Assembly {
        odkg::tower_observations(&members)
    } else {
        odkg::side_by_side_observations(&members)
    });
    let knows_the_job = graph
        .lock()
        .odkg
        .nodes()
        .any(|n| matches!(n, odkg::Node::Object(_)));
    if !knows_the_job {
        observations.extend(plan::initial_observations(site));
    }
    graph.lock().observe_all(&me, observations);
    // The whole log, not only what was just observed: members that joined now (a
    // replacement, a take-over's new team) learn what the team knew, so that any of them
    // can finish the job if this agent is lost.
    let log = graph.lock().log.clone();
    hub.share_graph(&me, &job, &log).await;
    // Where everyone is: the planner needs every member's body before the first step.
    let mut known = BTreeMap::new();
    for member in &roster.members {
        let outcome = dispatch(hub, &tokens, &job, &member.id, Command::Report).await;
        if let Some(e) = outcome.error {
            return Err(format!("{} cannot report its body: {e}", member.id));
        }
        known.insert(member.id.clone(), outcome.body);
    }
    // The planner starts from robots on the floor: a member still standing on another (a
    // tower whose team was lost before it could take it apart, or one a successor finds
    // half built) gets off first, top first.
    let mut carried: Vec<&Body> = known.values().filter(|b| b.carried_by.is_some()).collect();
    carried.sort_by(|a, b| b.base_height_units.total_cmp(&a.base_height_units));
    let carried: Vec<String> = carried.iter().map(|b| b.robot.clone()).collect();
    for id in carried {
        let outcome = dispatch(hub, &tokens, &job, &id, Command::Detach).await;
        if let Some(e) = outcome.error {
            return Err(format!("{id} cannot leave the tower it stands on: {e}"));
        }
        tracing::info!(robot = %id, job = %job, "left a tower from before the job");
        known.insert(id, outcome.body);
    }
    let site_objects: Arc<BTreeSet<String>> =
        Arc::new(site.objects.iter().map(|o| o.id.clone()).collect());
    // What the bodies hold that the graph does not know: a grasp whose outcome never
    // reached the graph (a step cut short when a helper was lost, or one a successor
    // performed for the agent it replaces).
    let held = held_observations(&graph.lock().odkg, &known, &site_objects);
    if !held.is_empty() {
        let made = graph.lock().observe_all(&me, held);
        hub.share_graph(&me, &job, &made).await;
    }
    let planner = Planner::new(&offer.job, roster, site, &graph.lock().odkg)
        .map_err(|e| format!("no plan for {job}: {e}"))?;
    let lanes = planner.lanes();
    let planner = Arc::new(Mutex::new(planner));
    let bodies: Arc<Mutex<BTreeMap<String, Body>>> = Arc::new(Mutex::new(known));
    let done_at: Arc<Mutex<Option<f64>>> = Arc::default();
    let actions = Arc::new(std::sync::atomic::AtomicU32::new(0));
    let mut tasks = tokio::task::JoinSet::new();
    for lane in 0..lanes {
        let site_objects = site_objects.clone();
        let (hub, tokens, planner, bodies, done_at, actions, graph, job) = (
            hub.clone(),
            tokens.clone(),
            planner.clone(),
            bodies.clone(),
            done_at.clone(),
            actions.clone(),
            graph.clone(),
            job.clone(),
        );
        tasks.spawn(async move {
            loop {
                let next = {
                    let g = graph.lock();
                    let b = bodies.lock().unwrap_or_else(|p| p.into_inner());
                    planner
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .next(lane, &g.odkg, &b)
                };
                let step = match next {
                    LaneStep::Act(step) => step,
                    LaneStep::Finished => return Ok(()),
                    LaneStep::Failed(reason) => return Err(reason),
                };
                let outcome = run_step(&hub, &tokens, &job, &step, &graph, &site_objects).await;
                actions.fetch_add(1, Ordering::Relaxed);
                bodies
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .insert(outcome.body.robot.clone(), outcome.body.clone());
                planner
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .record(&step, &outcome);
                let finished = planner
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .done(&graph.lock().odkg);
                let mut done = done_at.lock().unwrap_or_else(|p| p.into_inner());
                if done.is_none() && finished {
                    *done = Some(outcome.sim_time_s);
                }
            }
        });
    }
    let mut failure = None;
    while let Some(joined) = tasks.join_next().await {
        match joined {
            Ok(Ok(())) => {}
            Ok(Err(reason)) => {
                failure.get_or_insert(reason);
            }
            Err(e) => {
                failure.get_or_insert(format!("a lane stopped: {e}"));
            }
        }
    }
    if failure.is_some() {
        // A failed tower does not stay a tower: every member still standing on another gets
        // off, top first, so that the robots are free for the next job.
        let stack = planner
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .roster()
            .stack
            .clone();
        for id in stack.iter().rev() {
            let carried = bodies
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .get(id)
                .is_some_and(|b| b.carried_by.is_some());
            if carried {
                let outcome = dispatch(hub, &tokens, &job, id, Command::Detach).await;
                if let Some(e) = &outcome.error {
                    tracing::warn!(robot = %id, error = %e, "could not leave the failed tower");
                }
                bodies
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .insert(id.clone(), outcome.body);
            }
        }
    }
    // Anti-entropy: the whole log, for members that missed a publication.
    let log = graph.lock().log.clone();
    hub.share_graph(&me, &job, &log).await;
    let actions = actions.load(Ordering::Relaxed);
    let done = *done_at.lock().unwrap_or_else(|p| p.into_inner());
    match (done, failure) {
        (Some(at), None) => Ok(Executed {
            completion_s: (at - site.issued_s).max(0.0),
            actions,
        }),
        (_, Some(reason)) => Err(reason),
        (None, None) => Err(format!(
            "every lane of {job} finished but the job layer is not the goal"
        )),
    }
}

/// One step: on this robot's body, or handed to the member that owns the component; then
/// what it taught the team goes into the graph and out to the members.
async fn run_step(
    hub: &Arc<Hub>,
    tokens: &Tokens,
    job: &str,
    step: &Step,
    graph: &GraphHandle,
    site_objects: &BTreeSet<String>,
) -> Outcome {
    let outcome = dispatch(hub, tokens, job, &step.robot, step.command.clone()).await;
    let me = hub.id().to_string();
    // Sensors see every object in range, other jobs' too; the job layer holds this job's.
    let observations = plan::observations(step, &outcome)
        .into_iter()
        .filter(|o| concerns(o, site_objects))
        .collect();
    let made = graph.lock().observe_all(&me, observations);
    hub.share_graph(&me, job, &made).await;
    outcome
}

/// Hands `command` to `robot`'s body: this robot's own, or a member's through a [`Perform`]
/// (with the member's token).
async fn dispatch(
    hub: &Arc<Hub>,
    tokens: &Tokens,
    job: &str,
    robot: &str,
    command: Command,
) -> Outcome {
    let act = Act {
        robot: robot.to_string(),
        action_id: hub.next_action_id(),
        command,
    };
    let me = hub.id().to_string();
    if robot == me {
        return body::perform(hub, &me, job, act).await;
    }
    let perform = Message::Perform(Perform {
        agent: me.clone(),
        token: tokens.get(robot).copied().unwrap_or(0),
        job: job.into(),
        act: act.clone(),
    });
    let key = hub.keys().rpc(robot, &me);
    let timeout = Duration::from_millis(hub.timing().action_timeout_ms);
    let failed = |error: String| Outcome::failed(Body::unknown(robot), act.action_id, error);
    let mut replies = match capmesh_mesh::call(hub.session(), &key, &perform, timeout).await {
        Ok(r) => r,
        Err(e) => return failed(format!("cannot reach {}: {e}", robot)),
    };
    let performed = replies
        .first(hub.drops(), |m| match m {
            Message::Performed(p)
                if p.outcome.action_id == act.action_id && p.outcome.robot == robot =>
            {
                Some(p.outcome)
            }
            _ => None,
        })
        .await;
    if let Some(outcome) = performed {
        return outcome;
    }
    failed(format!(
        "{} did not answer the step within {} ms",
        robot,
        timeout.as_millis()
    ))
}

/// Removals of the robots (and their components) the graph has that are not in `team`, and
/// of the observations that located what they held.
fn gone_members(odkg: &Odkg, roster: &Roster) -> Vec<Observation> {
    let stays = |id: &str| roster.members.iter().any(|m| m.id == id);
    let mut out = Vec::new();
    // What a gone member held is somewhere near where it stopped (the world drops it from
    // a lost robot's grippers), not where the team last saw it: not located, so that the
    // plan looks for it again (the contact edges go with the member's nodes).
    let edges = odkg.edges();
    let dropped: BTreeSet<&NodeKey> = edges
        .iter()
        .filter(|e| e.relation == odkg::Relation::InContact)
        .filter(|e| matches!(&e.from, NodeKey::Component { robot, .. } if !stays(robot)))
        .map(|e| &e.to)
        .collect();
    for e in edges.iter().filter(|e| {
        dropped.contains(&e.to)
            && matches!(e.relation, odkg::Relation::Observe)
            && matches!(&e.from, NodeKey::Component { robot, .. } if stays(robot))
    }) {
        out.push(Observation::RemoveEdge(e.clone()));
    }
    for c in odkg.components() {
        if !stays(&c.robot) {
            out.push(Observation::RemoveNode(NodeKey::component(
                &c.robot, c.index,
            )));
        }
    }
    for r in odkg.robots() {
        if !stays(&r.id) {
            out.push(Observation::RemoveNode(NodeKey::Robot(r.id.clone())));
        }
    }
    out
}

/// The observations that make the graph hold what `bodies` hold of the site's objects: the
/// object off whatever it rests on in the graph, in contact with the component that holds
/// it.
fn held_observations(
    odkg: &Odkg,
    bodies: &BTreeMap<String, Body>,
    site: &BTreeSet<String>,
) -> Vec<Observation> {
    let edges = odkg.edges();
    let mut out = Vec::new();
    for body in bodies.values() {
        for (component, object) in body.holding.iter().filter(|(_, o)| site.contains(o)) {
            let key = NodeKey::Object(object.clone());
            let Ok(contact) = odkg::Edge::new(
                odkg::Relation::InContact,
                NodeKey::component(&body.robot, *component),
                key.clone(),
            ) else {
                continue;
            };
            if odkg.contains_edge(&contact) {
                continue;
            }
            for on in edges
                .iter()
                .filter(|e| e.relation == odkg::Relation::On && e.from == key)
            {
                out.push(Observation::RemoveEdge(on.clone()));
            }
            out.push(Observation::PutEdge(contact));
        }
    }
    out
}

/// True when every object `o` names is one of the site's.
fn concerns(o: &Observation, site: &BTreeSet<String>) -> bool {
    let object = |k: &NodeKey| match k {
        NodeKey::Object(id) => site.contains(id),
        _ => true,
    };
    match o {
        Observation::PutNode(n) => object(&n.key()),
        Observation::RemoveNode(k) => object(k),
        Observation::PutEdge(e) | Observation::RemoveEdge(e) => object(&e.from) && object(&e.to),
    }
}
