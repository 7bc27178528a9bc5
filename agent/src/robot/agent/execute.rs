//! Phases 2 and 3 on the mesh (Fig. 2), the agent's side: the committed team plans
//! ([`capmesh_core::plan`]) and executes through its members' bodies, while every member
//! keeps the team's graph (the hub follows and shares it).
//!
//! [`execute`] writes the team's robot layer and `G^job_initial` into the graph (Phase 2),
//! asks every member's body where it is, builds the [`Planner`] for the team's [`Roster`]
//! and runs one task per lane of the plan (Phase 3). Each step goes to the member whose
//! component the hardware control chose ([`dispatch`]): the agent's own steps go straight
//! to its body (`Hub::perform`), a helper's as a [`Perform`] on its `rpc` key (the helper
//! performs it with its own body and answers with a `Performed`). The agent, which planned
//! the step, turns its outcome into observations ([`plan::observations`]: it knows which box
//! the step was for) and shares them with the team. The job is done when the job layer is
//! connected and its kinematic relations are the goal's (`Odkg::completion`);
//! `completion_s` is the world's clock then, minus the offer's `issued_s`. The agent takes
//! only the outcome of the action it asked, from the robot it asked: a `Performed` of
//! another action or robot is counted as unexpected. It imports only the hub.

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
use std::sync::atomic::{AtomicU32, Ordering};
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

/// The agent's side: plans for `roster` and runs every lane until the job is done.
pub(super) async fn execute(
    hub: &Arc<Hub>,
    offer: &JobOffer,
    site: &Site,
    roster: Roster,
    graph: &GraphHandle,
    tokens: &Tokens,
) -> Result<Executed, String> {
    let crew = Arc::new(Crew {
        hub: hub.clone(),
        job: offer.job.id.clone(),
        tokens: tokens.clone(),
        graph: graph.clone(),
        site_objects: site.objects.iter().map(|o| o.id.clone()).collect(),
    });
    let known = crew.phase_two(&roster, site).await?;
    let planner = Planner::new(&offer.job, roster, site, &graph.lock().odkg)
        .map_err(|e| format!("no plan for {}: {e}", crew.job))?;
    let lanes = planner.lanes();
    let progress = Arc::new(Progress {
        planner: Mutex::new(planner),
        bodies: Mutex::new(known),
        done_at: Mutex::new(None),
        actions: AtomicU32::new(0),
    });
    let mut tasks = tokio::task::JoinSet::new();
    for lane in 0..lanes {
        let (crew, progress) = (crew.clone(), progress.clone());
        tasks.spawn(async move { crew.run_lane(lane, &progress).await });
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
        crew.take_the_tower_apart(&progress).await;
    }
    // Anti-entropy: the whole log, for members that missed a publication.
    crew.share_log().await;
    let actions = progress.actions.load(Ordering::Relaxed);
    let done = *lock(&progress.done_at);
    match (done, failure) {
        (Some(at), None) => Ok(Executed {
            completion_s: (at - site.issued_s).max(0.0),
            actions,
        }),
        (_, Some(reason)) => Err(reason),
        (None, None) => Err(format!(
            "every lane of {} finished but the job layer is not the goal",
            crew.job
        )),
    }
}

/// The team at work as its agent drives it: the job, every helper's token (a step handed
/// to a helper carries it), the team's graph and the site's objects. Shared by the lanes.
struct Crew {
    hub: Arc<Hub>,
    job: String,
    tokens: Tokens,
    graph: GraphHandle,
    site_objects: BTreeSet<String>,
}

/// How far the lanes are: the plan, every member's body as last seen, when the job layer
/// reached the goal (the world's clock), and the actions executed.
struct Progress {
    planner: Mutex<Planner>,
    bodies: Mutex<BTreeMap<String, Body>>,
    done_at: Mutex<Option<f64>>,
    actions: AtomicU32,
}

/// Locks one part of [`Progress`] (a lane that panicked leaves it as the best there is).
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Crew {
    /// Phase 2: the team's robot layer and G_initial into the graph, then every member's
    /// body as it is (off any tower from before the job). After a lost helper was replaced
    /// the graph already knows the job: the robot layer changes (the lost member's nodes go),
    /// the job layer stays what the team observed.
    async fn phase_two(
        &self,
        roster: &Roster,
        site: &Site,
    ) -> Result<BTreeMap<String, Body>, String> {
        let me = self.hub.id().to_string();
        let graph = &self.graph;
        let members: Vec<&RobotSpec> = roster.members.iter().collect();
        let mut observations = gone_members(&graph.lock().odkg, roster);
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
        self.share_log().await;
        // Where everyone is: the planner needs every member's body before the first step.
        let mut known = BTreeMap::new();
        for member in &roster.members {
            let outcome = self.dispatch(&member.id, Command::Report).await;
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
            let outcome = self.dispatch(&id, Command::Detach).await;
            if let Some(e) = outcome.error {
                return Err(format!("{id} cannot leave the tower it stands on: {e}"));
            }
            tracing::info!(robot = %id, job = %self.job, "left a tower from before the job");
            known.insert(id, outcome.body);
        }
        // What the bodies hold that the graph does not know: a grasp whose outcome never
        // reached the graph (a step cut short when a helper was lost, or one a successor
        // performed for the agent it replaces).
        let held = held_observations(&graph.lock().odkg, &known, &self.site_objects);
        if !held.is_empty() {
            let made = graph.lock().observe_all(&me, held);
            self.hub.share_graph(graph, &made).await;
        }
        Ok(known)
    }

    /// Phase 3, one lane of the plan: its next step, run and recorded, until the lane is
    /// finished (or fails).
    async fn run_lane(&self, lane: usize, progress: &Progress) -> Result<(), String> {
        loop {
            let next = {
                let g = self.graph.lock();
                let b = lock(&progress.bodies);
                lock(&progress.planner).next(lane, &g.odkg, &b)
            };
            let step = match next {
                LaneStep::Act(step) => step,
                LaneStep::Finished => return Ok(()),
                LaneStep::Failed(reason) => return Err(reason),
            };
            let outcome = self.run_step(&step).await;
            progress.actions.fetch_add(1, Ordering::Relaxed);
            lock(&progress.bodies).insert(outcome.body.robot.clone(), outcome.body.clone());
            lock(&progress.planner).record(&step, &outcome);
            let finished = lock(&progress.planner).done(&self.graph.lock().odkg);
            let mut done = lock(&progress.done_at);
            if done.is_none() && finished {
                *done = Some(outcome.sim_time_s);
            }
        }
    }

    /// One step: on this robot's body, or handed to the member that owns the component;
    /// then what it taught the team goes into the graph and out to the members.
    async fn run_step(&self, step: &Step) -> Outcome {
        let outcome = self.dispatch(&step.robot, step.command.clone()).await;
        let me = self.hub.id().to_string();
        // Sensors see every object in range, other jobs' too; the job layer holds this job's.
        let observations = plan::observations(step, &outcome)
            .into_iter()
            .filter(|o| concerns(o, &self.site_objects))
            .collect();
        let made = self.graph.lock().observe_all(&me, observations);
        self.hub.share_graph(&self.graph, &made).await;
        outcome
    }

    /// A failed tower does not stay a tower: every member still standing on another gets
    /// off, top first, so that the robots are free for the next job.
    async fn take_the_tower_apart(&self, progress: &Progress) {
        let stack = lock(&progress.planner).roster().stack.clone();
        for id in stack.iter().rev() {
            let carried = lock(&progress.bodies)
                .get(id)
                .is_some_and(|b| b.carried_by.is_some());
            if carried {
                let outcome = self.dispatch(id, Command::Detach).await;
                if let Some(e) = &outcome.error {
                    tracing::warn!(robot = %id, error = %e, "could not leave the failed tower");
                }
                lock(&progress.bodies).insert(id.clone(), outcome.body);
            }
        }
    }

    /// Publishes the team graph's whole log.
    async fn share_log(&self) {
        let log = self.graph.lock().log.clone();
        self.hub.share_graph(&self.graph, &log).await;
    }

    /// Hands `command` to `robot`'s body: this robot's own, or a member's through a
    /// [`Perform`] (with the member's token).
    async fn dispatch(&self, robot: &str, command: Command) -> Outcome {
        let hub = &self.hub;
        let act = Act {
            robot: robot.to_string(),
            action_id: hub.next_action_id(),
            command,
        };
        let me = hub.id().to_string();
        if robot == me {
            return hub.perform(&me, &self.job, act).await;
        }
        let perform = Message::Perform(Perform {
            agent: me.clone(),
            token: self.tokens.get(robot).copied().unwrap_or(0),
            job: self.job.clone(),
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
}

/// Removals of the robots (and their components) the graph has that are not in `roster`, and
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
