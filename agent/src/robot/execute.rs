//! Phases 2 and 3 on the mesh (Fig. 2): the committed team plans ([`capmesh_core::plan`]) and
//! executes through its members' bodies while every member keeps the team's ODKG.
//!
//! - **The team's graph.** Every member (agent included) keeps one [`Odkg`] per team it is
//!   in, subscribed to the team's `odkg` key (`team/<agent>/odkg`), and applies every
//!   [`Shared`] batch of [`Update`]s that arrives there. The agent, which planned each step,
//!   turns the step's outcome (what the member's body did and saw) into observations
//!   ([`plan::observations`]: it knows which box the step was for), stamps them with its
//!   Lamport clock and publishes them. The merge is order-free ([`capmesh_core::odkg`]), so members
//!   converge. A subscriber that was not declared yet misses a publication, so the agent
//!   also publishes its whole log once the job is over (anti-entropy): after that, every
//!   member that is still on the mesh holds the same graph. Anyone may publish on the key
//!   (a member with observations of its own would); updates are only ever merged.
//! - **Execution.** The agent runs one task per lane of the plan. Each step goes to the
//!   member whose component the hardware control chose: the agent's own steps go straight
//!   to its body (`robot/<id>/act`, served by the physics stub or a real driver), a
//!   helper's as a [`Perform`] on its `rpc` key, which the helper executes with its own
//!   body and answers with a [`Performed`] (the outcome). The job
//!   is done when the job layer is connected and its kinematic relations are the goal's
//!   (`Odkg::completion`); `completion_s` is the world's clock then, minus the offer's
//!   `issued_s`.

use super::{encode, reply, Inner};
use capmesh_core::odkg::{self, NodeKey, Observation, Odkg, Update};
use capmesh_core::plan::{self, LaneStep, Planner, Step, Team};
use capmesh_core::WorkingMode;
use capmesh_protocol::messages::driver_to_robot::{Body, Outcome};
use capmesh_protocol::messages::robot_to_driver::{Act, Command};
use capmesh_protocol::messages::robot_to_observer::EventKind;
use capmesh_protocol::messages::team::{Perform, Performed, Shared};
use capmesh_protocol::messages::to_robot::{JobOffer, Site};
use capmesh_protocol::{Message, RobotSpec};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use zenoh::query::{ConsolidationMode, Query, QueryTarget};

/// Updates per [`Shared`] message: well under the 64 KiB message limit.
const UPDATES_PER_MESSAGE: usize = 64;

/// One team's graph as a member holds it.
#[derive(Debug, Default)]
pub(crate) struct TeamGraph {
    /// The team's agent.
    pub agent: String,
    /// The graph.
    pub odkg: Odkg,
    /// Every update applied, in the order applied (what the agent re-publishes at the end).
    pub log: Vec<Update>,
}

impl TeamGraph {
    fn apply_all(&mut self, updates: &[Update]) {
        for u in updates {
            match self.odkg.apply(u) {
                Ok(_) => self.log.push(u.clone()),
                Err(e) => tracing::warn!(agent = %self.agent, error = %e, "team update refused"),
            }
        }
    }

    fn observe_all(&mut self, origin: &str, observations: Vec<Observation>) -> Vec<Update> {
        let mut made = Vec::new();
        for o in observations {
            match self.odkg.observe(origin, o) {
                Ok(u) => {
                    self.log.push(u.clone());
                    made.push(u);
                }
                Err(e) => tracing::warn!(robot = origin, error = %e, "observation refused"),
            }
        }
        made
    }
}

/// A team graph shared between the member's tasks.
#[derive(Debug, Clone, Default)]
pub(crate) struct GraphHandle(Arc<Mutex<TeamGraph>>);

impl GraphHandle {
    pub(crate) fn lock(&self) -> MutexGuard<'_, TeamGraph> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The member's membership of a team's graph: the graph and the task that applies what
/// the team publishes.
#[derive(Debug)]
pub(crate) struct Membership {
    pub graph: GraphHandle,
    task: tokio::task::JoinHandle<()>,
}

impl Membership {
    /// Stops listening; the graph stays as it was.
    pub(crate) fn end(self) -> GraphHandle {
        // Updates the agent published just before releasing this member may still be queued
        // in the subscriber (the release travels another way): let it drain for a moment.
        let task = self.task;
        tokio::spawn(async move {
            tokio::time::sleep(DRAIN_AFTER_RELEASE).await;
            task.abort();
        });
        self.graph
    }
}

/// How long a member keeps applying its last team's updates after it left the team.
const DRAIN_AFTER_RELEASE: Duration = Duration::from_secs(2);

/// Subscribes to `agent`'s team graph (the agent itself too) and returns the membership.
pub(crate) async fn join_graph(inner: &Arc<Inner>, agent: &str) -> Membership {
    let graph = GraphHandle(Arc::new(Mutex::new(TeamGraph {
        agent: agent.into(),
        ..Default::default()
    })));
    let key = inner.cfg.keys.team_odkg(agent);
    let sub = inner.session.declare_subscriber(&key).await;
    let task = match sub {
        Ok(sub) => {
            let (inner, graph, agent) = (inner.clone(), graph.clone(), agent.to_string());
            tokio::spawn(async move {
                while let Ok(sample) = sub.recv_async().await {
                    let bytes = sample.payload().to_bytes();
                    match inner.drops.decode(sample.key_expr().as_str(), &bytes) {
                        Some(Message::Shared(shared)) if shared.agent == agent => {
                            graph.lock().apply_all(&shared.updates);
                        }
                        Some(other) => inner.drops.unexpected(sample.key_expr().as_str(), &other),
                        None => {}
                    }
                }
            })
        }
        Err(e) => {
            tracing::warn!(robot = inner.id(), %key, error = %e, "cannot follow the team graph");
            tokio::spawn(async {})
        }
    };
    Membership { graph, task }
}

/// Publishes updates on `agent`'s team key, in chunks under the message limit.
async fn share(inner: &Inner, agent: &str, job: &str, updates: &[Update]) {
    let key = inner.cfg.keys.team_odkg(agent);
    for chunk in updates.chunks(UPDATES_PER_MESSAGE) {
        let shared = Message::Shared(Shared {
            agent: agent.into(),
            job: job.into(),
            updates: chunk.to_vec(),
        });
        if let Err(e) = inner.session.put(&key, encode(&shared)).await {
            tracing::debug!(robot = inner.id(), error = %e, "team update not published");
        }
    }
}

/// One action of this robot's own body: a `get` on its `act` key, answered by the driver
/// when the action is over. A missing or broken driver is a failed outcome, never a hang.
pub(crate) async fn drive(inner: &Inner, act: Act) -> Outcome {
    let failed = |error: String, inner: &Inner| Outcome {
        robot: inner.id().into(),
        action_id: act.action_id,
        error: Some(error),
        sim_time_s: 0.0,
        seen: Vec::new(),
        body: inner.body_now(),
    };
    let key = inner.cfg.keys.act(inner.id());
    let timeout = Duration::from_millis(inner.cfg.timing.action_timeout_ms);
    let asked = std::time::Instant::now();
    let replies = match inner
        .session
        .get(&key)
        .payload(encode(&Message::Act(act.clone())))
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(timeout)
        .await
    {
        Ok(r) => r,
        Err(e) => return failed(format!("cannot reach the body on {key}: {e}"), inner),
    };
    while let Ok(r) = replies.recv_async().await {
        let Ok(sample) = r.result() else { continue };
        let bytes = sample.payload().to_bytes();
        match inner.drops.decode(sample.key_expr().as_str(), &bytes) {
            Some(Message::Outcome(o)) if o.action_id == act.action_id => {
                inner.take_body(&o.body);
                return o;
            }
            Some(other) => inner.drops.unexpected(sample.key_expr().as_str(), &other),
            None => {}
        }
    }
    let why = if asked.elapsed() < timeout {
        format!("nothing serves {key}")
    } else {
        format!(
            "no body answered on {key} within {} ms",
            timeout.as_millis()
        )
    };
    failed(
        format!("{why} (is the physics stub or the robot's driver running?)"),
        inner,
    )
}

/// Executes `act` with this robot's body for `agent`'s team.
async fn perform_here(inner: &Arc<Inner>, agent: &str, job: &str, act: Act) -> Outcome {
    let command = act.command.clone();
    inner
        .event(
            EventKind::ActionStarted,
            job,
            Some(agent),
            format!("{command:?}"),
        )
        .await;
    let outcome = drive(inner, act).await;
    let (kind, detail) = match &outcome.error {
        None => (EventKind::ActionDone, format!("{command:?}")),
        Some(e) => (EventKind::ActionFailed, format!("{command:?}: {e}")),
    };
    inner.event(kind, job, Some(agent), detail).await;
    outcome
}

/// A member's side of a [`Perform`]: only for the team it is in.
pub(crate) async fn handle_perform(inner: Arc<Inner>, query: Query, perform: Perform) {
    let in_team = inner.state().team_of.as_deref() == Some(perform.agent.as_str());
    let performed = if in_team {
        Performed {
            outcome: perform_here(&inner, &perform.agent, &perform.job, perform.act).await,
            updates: Vec::new(),
        }
    } else {
        Performed {
            outcome: Outcome {
                robot: inner.id().into(),
                action_id: perform.act.action_id,
                error: Some(format!(
                    "{} is not in {}'s team; it does not act for it",
                    inner.id(),
                    perform.agent
                )),
                sim_time_s: 0.0,
                seen: Vec::new(),
                body: inner.body_now(),
            },
            updates: Vec::new(),
        }
    };
    reply(&query, &Message::Performed(performed)).await;
}

/// What a finished execution reports.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Executed {
    /// Simulated seconds from `issued_s` to the job layer reaching the goal.
    pub completion_s: f64,
    /// Actions executed.
    pub actions: u32,
}

/// The agent's side: plans for `team` and runs every lane until the job is done.
pub(crate) async fn execute(
    inner: &Arc<Inner>,
    offer: &JobOffer,
    site: &Site,
    team: Team,
    graph: &GraphHandle,
) -> Result<Executed, String> {
    let job = offer.job.id.clone();
    let me = inner.id().to_string();
    // Phase 2: the team's robot layer and G_initial. After a lost helper was replaced the
    // graph already knows the job: the robot layer changes (the lost member's nodes go),
    // the job layer stays what the team observed.
    let members: Vec<&RobotSpec> = team.members.iter().collect();
    let mut observations = gone_members(&graph.lock().odkg, &team);
    observations.extend(if team.mode == WorkingMode::Assembly {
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
    let made = graph.lock().observe_all(&me, observations);
    share(inner, &me, &job, &made).await;
    // Where everyone is: the planner needs every member's body before the first step.
    let mut known = BTreeMap::new();
    for member in &team.members {
        let outcome = dispatch(inner, &job, &member.id, Command::Report, graph).await;
        if let Some(e) = outcome.error {
            return Err(format!("{} cannot report its body: {e}", member.id));
        }
        known.insert(member.id.clone(), outcome.body);
    }
    let planner = Planner::new(&offer.job, team, site, &graph.lock().odkg)
        .map_err(|e| format!("no plan for {job}: {e}"))?;
    let lanes = planner.lanes();
    let planner = Arc::new(Mutex::new(planner));
    let site_objects: Arc<BTreeSet<String>> =
        Arc::new(site.objects.iter().map(|o| o.id.clone()).collect());
    let bodies: Arc<Mutex<BTreeMap<String, Body>>> = Arc::new(Mutex::new(known));
    let done_at: Arc<Mutex<Option<f64>>> = Arc::default();
    let actions = Arc::new(std::sync::atomic::AtomicU32::new(0));
    let mut tasks = tokio::task::JoinSet::new();
    for lane in 0..lanes {
        let site_objects = site_objects.clone();
        let (inner, planner, bodies, done_at, actions, graph, job) = (
            inner.clone(),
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
                let outcome = run_step(&inner, &job, &step, &graph, &site_objects).await;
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
            .team()
            .stack
            .clone();
        for id in stack.iter().rev() {
            let carried = bodies
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .get(id)
                .is_some_and(|b| b.carried_by.is_some());
            if carried {
                let outcome = dispatch(inner, &job, id, Command::Detach, graph).await;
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
    share(inner, &me, &job, &log).await;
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
    inner: &Arc<Inner>,
    job: &str,
    step: &Step,
    graph: &GraphHandle,
    site_objects: &BTreeSet<String>,
) -> Outcome {
    let outcome = dispatch(inner, job, &step.robot, step.command.clone(), graph).await;
    let me = inner.id().to_string();
    // Sensors see every object in range, other jobs' too; the job layer holds this job's.
    let observations = plan::observations(step, &outcome)
        .into_iter()
        .filter(|o| concerns(o, site_objects))
        .collect();
    let made = graph.lock().observe_all(&me, observations);
    share(inner, &me, job, &made).await;
    outcome
}

/// Removals of the robots (and their components) the graph has that are not in `team`.
fn gone_members(odkg: &Odkg, team: &Team) -> Vec<Observation> {
    let stays = |id: &str| team.members.iter().any(|m| m.id == id);
    let mut out = Vec::new();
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

/// Hands `command` to `robot`'s body: this robot's own, or a member's through a [`Perform`].
async fn dispatch(
    inner: &Arc<Inner>,
    job: &str,
    robot: &str,
    command: Command,
    graph: &GraphHandle,
) -> Outcome {
    let act = Act {
        robot: robot.to_string(),
        action_id: inner.next_action.fetch_add(1, Ordering::Relaxed),
        command,
    };
    let me = inner.id().to_string();
    if robot == me {
        return perform_here(inner, &me, job, act).await;
    }
    let perform = Message::Perform(Perform {
        agent: me.clone(),
        job: job.into(),
        act: act.clone(),
    });
    let key = inner.cfg.keys.rpc(robot);
    let timeout = Duration::from_millis(inner.cfg.timing.action_timeout_ms);
    let failed = |error: String| Outcome {
        robot: robot.to_string(),
        action_id: act.action_id,
        error: Some(error),
        sim_time_s: 0.0,
        seen: Vec::new(),
        body: Body::unknown(robot),
    };
    let replies = match inner
        .session
        .get(&key)
        .payload(encode(&perform))
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(timeout)
        .await
    {
        Ok(r) => r,
        Err(e) => return failed(format!("cannot reach {}: {e}", robot)),
    };
    while let Ok(r) = replies.recv_async().await {
        let Ok(sample) = r.result() else { continue };
        let bytes = sample.payload().to_bytes();
        match inner.drops.decode(sample.key_expr().as_str(), &bytes) {
            Some(Message::Performed(p)) if p.outcome.action_id == act.action_id => {
                graph.lock().apply_all(&p.updates);
                return p.outcome;
            }
            Some(other) => inner.drops.unexpected(sample.key_expr().as_str(), &other),
            None => {}
        }
    }
    failed(format!(
        "{} did not answer the step within {} ms",
        robot,
        timeout.as_millis()
    ))
}
