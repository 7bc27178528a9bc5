//! The hub of a robot: what every role shares, in one room. [`Hub`] holds the robot's
//! configuration, its [`State`] behind one lock (mode, hold, a helper's [`Membership`], the
//! team graph it follows, its body, counters), and its voice on the mesh: its status, its
//! events for the viewer, its job records, the team graph it follows and shares, the
//! actions of its own body ([`Hub::perform`]: the agent's own steps and a helper's alike),
//! and the request/reply calls it makes (its `rpc` to another robot, which takes only the
//! reply of the kind and sender it expects; its round on the scopes of its neighbourhood),
//! and the count of what the robot declares on the mesh ([`Hub::declared`]). The roles above it
//! (`neighbour`, `helper`, `agent`) go through this API and never through each other; none
//! touches the session or the counters directly. The contracts between the
//! roles and the switchboard (`robot.rs`) live here too: [`Lost`], [`Joined`],
//! [`Succession`].
//!
//! It imports only its own rooms below it (`config`: what the robot is told; `state`: the
//! state and its transitions; `graph`: the team graph's data; `offers`: the offers it took,
//! running and finished) and the core, protocol and
//! mesh crates.

mod config;
mod graph;
mod offers;
mod state;

pub(super) use config::declare_error;
pub use config::{RobotConfig, RobotError, RobotStats, Scopes, Timing};
pub(super) use graph::{GraphFeed, GraphHandle};
pub(super) use offers::OfferKey;
pub(super) use state::{fresh_token, Hold, Membership, State};

use capmesh_core::odkg::Update;
use capmesh_mesh::{self as mesh, DropCounter, Replies};
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::agent_to_neighbour::Routed;
use capmesh_protocol::messages::driver_to_robot::{Body, Outcome};
use capmesh_protocol::messages::neighbour_to_agent::{Leave, Response};
use capmesh_protocol::messages::robot_to_driver::Act;
use capmesh_protocol::messages::robot_to_observer::{
    Event, EventKind, Fate, JobRecord, OfferFate, RobotState, Status,
};
use capmesh_protocol::messages::team::Shared;
use capmesh_protocol::messages::to_robot::{JobOffer, WhatBecameOf};
use capmesh_protocol::{Message, RobotSpec};
use std::collections::BTreeSet;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use zenoh::query::Query;
use zenoh::Session;

/// The robot's state shared by its handlers, and its voice on the mesh.
pub(super) struct Hub {
    cfg: RobotConfig,
    session: Session,
    state: Mutex<State>,
    drops: DropCounter,
    next_request: AtomicU64,
    /// What the robot has declared on the mesh right now (queryables, its publisher,
    /// subscribers, liveliness tokens and subscribers), counted up by each [`Declared`] and
    /// down when it drops: [`Hub::declarations`].
    declared: Arc<AtomicUsize>,
    /// The one publisher of the robot's status and events (`telemetry(id)`): declared, so
    /// zenoh sends nothing when nobody subscribes (a plain put goes to the router whether
    /// anyone listens or not, which doubled Phase 1's time at 200 robots: every neighbour
    /// reports each favor it forwards, grants or declines). Its decisions are plain puts:
    /// the operator that offered the job always waits for them.
    telemetry: (zenoh::pubsub::Publisher<'static>, Declared),
    /// Ids of the actions this robot (as an agent) hands out.
    next_action: AtomicU64,
    /// While this robot's team works: where lost helpers are reported.
    lost: Mutex<Option<tokio::sync::mpsc::UnboundedSender<Lost>>>,
    /// Steps this robot performs for an agent right now (a successor waits for them).
    performing: std::sync::atomic::AtomicUsize,
    /// Held while the body does an action: one at a time, each to its end.
    body_lock: tokio::sync::Mutex<()>,
    /// Notified on every record it publishes as an agent (an offer held again waits on it
    /// for its Phase 1 record).
    records: tokio::sync::Notify,
}

/// A helper of this robot's team is lost: its liveliness token vanished (`token: None`, the
/// robot's own observation), or it says it leaves (`token`: what its `Leave` carried, to be
/// checked against the helper's token in the team), or it no longer knows the team.
#[derive(Debug, Clone)]
pub(super) struct Lost {
    pub helper: String,
    pub token: Option<u64>,
}

/// A robot newly joined `agent`'s team under `token` (what `neighbour` tells the switchboard,
/// which has the `helper` follow its agent).
#[derive(Debug, Clone)]
pub(super) struct Joined {
    pub agent: String,
    pub token: u64,
}

/// The agent of this robot's team is lost and this robot is its successor (what `helper`
/// tells the switchboard, which has the `agent` take the job over): the job, the team's
/// graph as this robot holds it, the lost agent and this robot's token in its team.
#[derive(Debug)]
pub(super) struct Succession {
    pub offer: JobOffer,
    pub graph: GraphHandle,
    pub lost: String,
    pub token: u64,
}

impl Hub {
    /// The robot's hub on `session`, with its telemetry publisher declared (`Robot::start`
    /// declares the robot's other entities, each counted with [`Hub::declared`]).
    pub async fn new(session: Session, cfg: RobotConfig) -> Result<Arc<Hub>, RobotError> {
        let key = cfg.keys.telemetry(&cfg.spec.id);
        let publisher = session
            .declare_publisher(key.clone())
            .await
            .map_err(declare_error(&cfg.spec.id, format!("publisher {key}")))?;
        let declared = Arc::new(AtomicUsize::new(1));
        let telemetry = (publisher, Declared(declared.clone()));
        Ok(Arc::new(Hub {
            declared,
            telemetry,
            next_action: AtomicU64::new(1),
            state: Mutex::new(State::new(&cfg)),
            drops: DropCounter::default(),
            lost: Mutex::new(None),
            performing: std::sync::atomic::AtomicUsize::new(0),
            body_lock: tokio::sync::Mutex::new(()),
            records: tokio::sync::Notify::new(),
            next_request: AtomicU64::new(seed_request_ids(&cfg.spec.id)),
            session,
            cfg,
        }))
    }

    /// Counts one entity declared on the mesh while the [`Declared`] lives (keep it with
    /// the entity: in the task that owns a subscriber, next to a token).
    pub fn declared(&self) -> Declared {
        self.declared.fetch_add(1, Ordering::SeqCst);
        Declared(self.declared.clone())
    }

    /// How many entities the robot has declared on the mesh now.
    pub fn declarations(&self) -> usize {
        self.declared.load(Ordering::SeqCst)
    }

    /// The state, locked. Hold the guard briefly and never across an await.
    pub fn state(&self) -> MutexGuard<'_, State> {
        // A poisoned lock means a handler panicked mid-update; the state is still the best
        // information there is, so keep going rather than take the robot down.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn id(&self) -> &str {
        &self.cfg.spec.id
    }

    pub fn cfg(&self) -> &RobotConfig {
        &self.cfg
    }

    pub fn keys(&self) -> &Keys {
        &self.cfg.keys
    }

    pub fn timing(&self) -> &Timing {
        &self.cfg.timing
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Where what does not decode is counted.
    pub fn drops(&self) -> &DropCounter {
        &self.drops
    }

    /// A fresh request id (a favor round, a handed-over offer).
    pub fn next_request_id(&self) -> u64 {
        self.next_request.fetch_add(1, Ordering::Relaxed)
    }

    /// A fresh action id (a step of the plan).
    pub fn next_action_id(&self) -> u64 {
        self.next_action.fetch_add(1, Ordering::Relaxed)
    }

    /// Steps performed for an agent right now (counted while [`Performing`] lives).
    pub fn performing(&self) -> Performing<'_> {
        self.performing.fetch_add(1, Ordering::SeqCst);
        Performing(&self.performing)
    }

    /// True while some step is performed for an agent.
    pub fn is_performing(&self) -> bool {
        self.performing.load(Ordering::SeqCst) > 0
    }

    /// The robot's description with its battery now.
    pub fn spec_now(&self) -> RobotSpec {
        let mut spec = self.cfg.spec.clone();
        spec.battery_pct = self.state().battery_pct;
        spec
    }

    pub fn status(&self) -> Status {
        let s = self.state();
        Status {
            robot: self.id().to_string(),
            state: s.mode,
            led: s.mode.led(),
            pose: s.pose,
            battery_pct: s.battery_pct,
            team_of: s.team_of.clone(),
        }
    }

    pub async fn publish_status(&self) {
        let status = self.status();
        if let Err(e) = mesh::publish(&self.telemetry.0, &Message::Status(status)).await {
            tracing::debug!(robot = self.id(), error = %e, "status not published");
        }
    }

    /// Publishes a job record of `offer` on `decision(id)`, after taking it into the offers
    /// it holds ([`offers::Offers::record`]: `committed` is running, anything else
    /// finished), so that a question asked once the record is out finds it.
    pub async fn publish_record(&self, offer: &JobOffer, record: &JobRecord) {
        self.state().offers.record(OfferKey::of(offer), record);
        self.records.notify_waiters();
        let message = Message::JobRecord(record.clone());
        let key = self.keys().decision(self.id());
        if let Err(e) = mesh::put(&self.session, &key, &message).await {
            tracing::debug!(robot = self.id(), error = %e, "decision not published");
        }
    }

    /// The answer to `offer` when this robot already holds it (taken before: see
    /// [`offers`]'s "Held again"): its latest record of it with a line that says so, its
    /// final record once it finished. While its Phase 1 is not over it waits for that
    /// record, at most `handover_timeout_ms` (what a Phase 1 may take, as an agent that
    /// hands a job over waits for it); then, or if the robot forgot it meanwhile, a failed
    /// record whose reason names the offer (`S2 already holds offer 7 of job2 ...`).
    pub async fn held_again(&self, offer: &JobOffer) -> JobRecord {
        let key = OfferKey::of(offer);
        let deadline =
            tokio::time::Instant::now() + Duration::from_millis(self.timing().handover_timeout_ms);
        loop {
            let news = self.records.notified();
            tokio::pin!(news);
            news.as_mut().enable();
            let held = self.state().offers.held(&key);
            let why = match held {
                Some(offers::Held::Finished(r) | offers::Held::Running(Some(r))) => {
                    return offers::again(self.id(), &key, r)
                }
                Some(offers::Held::Running(None)) => {
                    if tokio::time::timeout_at(deadline, news).await.is_ok() {
                        continue;
                    }
                    "its Phase 1 is not over"
                }
                None => "it left the robot's window meanwhile",
            };
            let mut record = JobRecord::failed_offer(offer, self.id());
            record.reason = Some(format!(
                "{} already holds offer {} of {} ({why}); not started again",
                self.id(),
                key.offer_id,
                key.job
            ));
            return record;
        }
    }

    /// [`Hub::held_again`] without the wait: `None` when this robot does not hold `offer` or
    /// its Phase 1 is not over.
    pub fn held_record(&self, offer: &JobOffer) -> Option<JobRecord> {
        let key = OfferKey::of(offer);
        match self.state().offers.held(&key)? {
            offers::Held::Finished(r) | offers::Held::Running(Some(r)) => {
                Some(offers::again(self.id(), &key, r))
            }
            offers::Held::Running(None) => None,
        }
    }

    /// What became of the operator's offer `question` names, as this robot holds it; a
    /// question that is not one (an empty or oversized job id) is refused, saying why.
    pub fn fate_of(&self, question: &WhatBecameOf) -> OfferFate {
        let fate = match question.validate() {
            Err(e) => Fate::Refused(format!("not a question about an offer: {e}")),
            Ok(()) => self
                .state()
                .offers
                .fate(&OfferKey::operator(&question.job, question.offer_id)),
        };
        OfferFate {
            robot: self.id().to_string(),
            offer_id: question.offer_id,
            job: question.job.clone(),
            fate,
        }
    }

    pub fn set_mode(&self, mode: RobotState) {
        self.state().mode = mode;
    }

    /// Publishes an event for the viewer on the telemetry publisher (sent only when someone
    /// subscribes).
    pub async fn event(&self, kind: EventKind, job: &str, peer: Option<&str>, detail: String) {
        let event = Event {
            robot: self.id().to_string(),
            job: job.to_string(),
            kind,
            peer: peer.map(str::to_string),
            detail,
        };
        if let Err(e) = mesh::publish(&self.telemetry.0, &Message::Event(event)).await {
            tracing::debug!(robot = self.id(), error = %e, "event not published");
        }
    }

    /// The body as last reported, or what the robot's description says.
    pub fn body_now(&self) -> Body {
        let s = self.state();
        s.body.clone().unwrap_or_else(|| Body {
            robot: self.id().to_string(),
            pose: s.pose,
            base_height_units: 0.0,
            height_units: f64::from(self.cfg.spec.model.height_units),
            battery_pct: s.battery_pct,
            carried_by: None,
            holding: Vec::new(),
        })
    }

    /// Takes the body's report: pose (and, through [`Hub::set_battery`], the battery).
    pub fn take_body(&self, body: &Body) {
        let mut s = self.state();
        s.pose = body.pose;
        s.body = Some(body.clone());
    }

    /// Executes `act` with this robot's body for `agent`'s team (`agent` is this robot for
    /// its own steps), with its events for the viewer: the agent's own steps and a helper's
    /// for its agent alike.
    pub async fn perform(self: &Arc<Self>, agent: &str, job: &str, act: Act) -> Outcome {
        let command = act.command.clone();
        let started = format!("{command:?}");
        self.event(EventKind::ActionStarted, job, Some(agent), started)
            .await;
        let outcome = self.drive(act).await;
        let (kind, detail) = match &outcome.error {
            None => (EventKind::ActionDone, format!("{command:?}")),
            Some(e) => (EventKind::ActionFailed, format!("{command:?}: {e}")),
        };
        self.event(kind, job, Some(agent), detail).await;
        outcome
    }

    /// One action of this robot's own body: a `get` on its `act` key, answered by the
    /// driver when the action is over. A missing or broken driver is a failed outcome, never
    /// a hang.
    ///
    /// A body does one action at a time, to its end: the action runs in a task of its own
    /// under the body's lock, so an action whose caller gave up (the team's work cut short
    /// when a helper was lost, a step performed for an agent that is gone) still ends before
    /// the next one starts, and the next plan begins from a body that is not in the middle
    /// of something (its `Report` waits for it).
    async fn drive(self: &Arc<Self>, act: Act) -> Outcome {
        let (own, action_id) = (self.clone(), act.action_id);
        let run = tokio::spawn(async move {
            let _body = own.body_lock.lock().await;
            own.drive_now(act).await
        });
        match run.await {
            Ok(outcome) => outcome,
            Err(e) => Outcome::failed(
                self.body_now(),
                action_id,
                format!("the action stopped: {e}"),
            ),
        }
    }

    async fn drive_now(&self, act: Act) -> Outcome {
        let failed = |error: String| Outcome::failed(self.body_now(), act.action_id, error);
        let key = self.keys().act(self.id());
        let timeout = Duration::from_millis(self.timing().action_timeout_ms);
        let act_message = Message::Act(act.clone());
        let mut replies = match mesh::call(&self.session, &key, &act_message, timeout).await {
            Ok(r) => r,
            Err(e) => return failed(format!("cannot reach the body on {key}: {e}")),
        };
        let outcome = replies
            .first(&self.drops, |m| match m {
                Message::Outcome(o) if o.action_id == act.action_id && o.robot == act.robot => {
                    Some(o)
                }
                _ => None,
            })
            .await;
        if let Some(o) = outcome {
            self.take_body(&o.body);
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
        failed(format!(
            "{why} (is the physics stub or the robot's driver running?)"
        ))
    }

    /// The graph of the team it is in, else of the last one.
    pub fn team_graph(&self) -> Option<GraphHandle> {
        let s = self.state();
        s.graph_feed
            .as_ref()
            .map(|feed| feed.graph.clone())
            .or_else(|| s.last_graph.clone())
    }

    /// Follows `agent`'s team graph (the agent itself too), starting from `graph` (a fresh
    /// one, or what a member that takes a job over already knows of it).
    pub async fn follow_graph(self: &Arc<Self>, agent: &str, graph: GraphHandle) -> GraphFeed {
        let key = self.keys().team_odkg(agent);
        let task = match self.session.declare_subscriber(&key).await {
            Ok(sub) => {
                let (hub, graph, agent) = (self.clone(), graph.clone(), agent.to_string());
                let counted = self.declared();
                tokio::spawn(async move {
                    let _counted = counted;
                    while let Ok(sample) = sub.recv_async().await {
                        let key = sample.key_expr().as_str();
                        match hub.drops.decode(key, &sample.payload().to_bytes()) {
                            Some(Message::Shared(shared)) if shared.agent == agent => {
                                graph.lock().apply_all(&shared.updates);
                            }
                            Some(other) => hub.drops.unexpected(key, &other),
                            None => {}
                        }
                    }
                })
            }
            Err(e) => {
                tracing::warn!(robot = self.id(), %key, error = %e, "cannot follow the team graph");
                tokio::spawn(async {})
            }
        };
        GraphFeed::new(graph, task)
    }

    /// Publishes `updates` of `graph` on its agent's team key, in chunks under the message
    /// limit.
    pub async fn share_graph(&self, graph: &GraphHandle, updates: &[Update]) {
        let (agent, job) = {
            let g = graph.lock();
            (g.agent.clone(), g.job.clone())
        };
        let key = self.keys().team_odkg(&agent);
        for chunk in updates.chunks(graph::UPDATES_PER_MESSAGE) {
            let shared = Message::Shared(Shared {
                agent: agent.clone(),
                job: job.clone(),
                updates: chunk.to_vec(),
            });
            if let Err(e) = mesh::put(&self.session, &key, &shared).await {
                tracing::debug!(robot = self.id(), error = %e, "team update not published");
            }
        }
    }

    /// A hold for an agent that is gone ends at once: its acceptance or release will never
    /// come (an agent that dies right after its round takes its releases with it). Checked
    /// when another agent asks (`except`: that agent) or a job is offered, with a liveliness
    /// `get`.
    pub async fn drop_orphan_hold(&self, except: Option<&str>) {
        let held = {
            let s = self.state();
            s.hold
                .as_ref()
                .filter(|h| Some(h.agent.as_str()) != except)
                .map(|h| (h.agent.clone(), h.token))
        };
        let Some((agent, token)) = held else {
            return;
        };
        if self.is_alive(&agent).await {
            return;
        }
        let freed = {
            let mut s = self.state();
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
            tracing::info!(robot = self.id(), %agent, "the agent that holds this robot is gone; free again");
            self.publish_status().await;
        }
    }

    /// Renews this robot's membership of `agent`'s team under `token` for `lease_ms`, if it
    /// is in it.
    pub fn renew_lease(&self, agent: &str, token: u64) -> bool {
        let lease = Duration::from_millis(self.timing().lease_ms);
        self.state().renew_lease(agent, token, lease)
    }

    /// Sets the battery. A helper whose battery falls to the idle threshold or below leaves
    /// its team and tells its agent; a robot at or below it is never idle.
    pub async fn set_battery(&self, pct: f64) {
        let Some(leaving) = self.state().take_battery(pct) else {
            return;
        };
        if let Some((agent, token)) = leaving {
            let leave = Leave {
                robot: self.id().to_string(),
                agent: agent.clone(),
                token,
                reason: format!("battery at {pct:.0}%"),
            };
            let _ = self.rpc(&agent, &Message::Leave(leave)).await;
        }
        self.publish_status().await;
    }

    /// While this robot's team works, lost helpers (a vanished token, a `Leave`) are sent
    /// to `lost`; `None` when the work is over.
    pub fn report_losses_to(&self, lost: Option<tokio::sync::mpsc::UnboundedSender<Lost>>) {
        *self.lost.lock().unwrap_or_else(|p| p.into_inner()) = lost;
    }

    /// A helper's `Leave` (its battery ran low): a lost helper, if this robot's team works
    /// and the leave carries the helper's token (the supervisor checks it).
    pub fn helper_left(&self, leave: &Leave) {
        if leave.agent != self.id() {
            return;
        }
        tracing::info!(robot = self.id(), helper = %leave.robot, reason = %leave.reason, "a helper leaves");
        let lost = Lost {
            helper: leave.robot.clone(),
            token: Some(leave.token),
        };
        if let Some(tx) = self.lost.lock().unwrap_or_else(|p| p.into_inner()).as_ref() {
            let _ = tx.send(lost);
        }
    }

    /// True when `robot`'s liveliness token is on the mesh now (a liveliness `get`; false
    /// when nothing answers within `rpc_timeout_ms`).
    pub async fn is_alive(&self, robot: &str) -> bool {
        self.alive_among(&[robot.to_string()])
            .await
            .is_some_and(|alive| alive.contains(robot))
    }

    /// Which of `robots` have their liveliness tokens on the mesh now: one liveliness `get`
    /// per robot's own key, at once ([`mesh::presence::live_now`], gathering for
    /// `rpc_timeout_ms`), never one on `alive/*`, which would pull the whole fleet's tokens
    /// (and cost the router tokens x tokens). `None` when some `get` could not be asked.
    pub async fn alive_among(&self, robots: &[String]) -> Option<BTreeSet<String>> {
        let timeout = Duration::from_millis(self.cfg.timing.rpc_timeout_ms);
        let asks =
            robots.iter().map(|robot| {
                let key = self.cfg.keys.alive(robot);
                async move {
                    mesh::presence::live_now(&self.session, &self.cfg.keys, &key, timeout).await
                }
            });
        let mut alive = BTreeSet::new();
        for answer in futures_join_all(asks).await {
            alive.extend(answer?);
        }
        Some(alive)
    }

    /// Follows `robot`'s liveliness token (with history: a token already there shows as a
    /// first `Put`); `None` (logged) when zenoh refuses.
    pub async fn watch_alive(&self, robot: &str) -> Option<Counted<AliveSubscriber>> {
        let key = self.cfg.keys.alive(robot);
        let declared = self
            .session
            .liveliness()
            .declare_subscriber(&key)
            .history(true);
        match tokio::time::timeout(mesh::SEND_TIMEOUT, declared).await {
            Ok(Ok(sub)) => Some(Counted {
                inner: sub,
                _declared: self.declared(),
            }),
            Ok(Err(e)) => {
                tracing::warn!(robot = self.id(), %key, error = %e, "cannot follow a liveliness token");
                None
            }
            Err(_) => {
                tracing::warn!(robot = self.id(), %key, "following a liveliness token timed out");
                None
            }
        }
    }

    /// One request/reply to `robot`'s `rpc` key: its first reply of the kind `message`
    /// expects from `robot` ([`expected_reply`]), if any within `rpc_timeout_ms`; every
    /// other reply (another kind, another sender, another round) is counted as unexpected.
    pub async fn rpc(&self, robot: &str, message: &Message) -> Option<Message> {
        let timeout = Duration::from_millis(self.cfg.timing.rpc_timeout_ms);
        self.rpc_within(robot, message, timeout).await
    }

    /// [`Hub::rpc`] with its own `timeout`.
    pub async fn rpc_within(
        &self,
        robot: &str,
        message: &Message,
        timeout: Duration,
    ) -> Option<Message> {
        let mut replies = self
            .call(&self.cfg.keys.rpc(robot, self.id()), message, timeout)
            .await?;
        replies
            .first(&self.drops, |reply| {
                expected_reply(robot, message, &reply).then_some(reply)
            })
            .await
    }

    /// A [`mesh::call`] on this robot's session; `None` (logged) when it could not be sent.
    pub async fn call(&self, key: &str, message: &Message, timeout: Duration) -> Option<Replies> {
        match mesh::call(&self.session, key, message, timeout).await {
            Ok(r) => Some(r),
            Err(e) => {
                tracing::warn!(robot = self.id(), %key, error = %e, "request not sent");
                None
            }
        }
    }

    /// One round on the scopes of this robot's neighbourhood (`Scopes::ask`: one `get` per
    /// scope, at once, within the same `timeout`, the answers merged): every answer that
    /// arrives before they close, and whether one closed only when `timeout` ran out
    /// (someone did not answer).
    pub async fn ask_scope(&self, routed: &Routed, timeout: Duration) -> (Vec<Response>, bool) {
        let keys: Vec<String> = (self.cfg.scopes.ask.iter())
            .map(|scope| self.cfg.keys.favor(scope, self.id()))
            .collect();
        let message = Message::Ask(routed.clone());
        let mut replies = match mesh::call_all(&self.session, &keys, &message, timeout).await {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!(robot = self.id(), keys = ?keys, error = %e, "favor round not sent");
                return (Vec::new(), false);
            }
        };
        // An answer comes on its answerer's own key (`favor_of`), which access control lets
        // only that robot answer on. One that names another robot is a relay, believed only
        // when the request lets neighbours relay (hops left, or the chained favor); a relayed
        // helper still has to acknowledge its acceptance on its own `rpc` key.
        let relays = routed.hops_left > 0
            || matches!(&routed.ask, capmesh_protocol::messages::agent_to_neighbour::Ask::Favor(f) if f.chain);
        let mut answers = Vec::new();
        while let Some(received) = replies.recv_raw().await {
            match received.message {
                Ok(Message::Answer(r)) => {
                    let from = self.cfg.keys.robot_of(&received.key);
                    if from == Some(r.answer.robot()) || (relays && from.is_some()) {
                        answers.push(r);
                    } else {
                        self.drops.refused(&received.key, "answer");
                    }
                }
                Ok(other) => self.drops.unexpected(&received.key, &other),
                Err(e) => self.drops.dropped(&received.key, &e),
            }
        }
        (answers, replies.ran_out())
    }

    /// Replies `message` to `query` (logged when it cannot be sent).
    pub async fn reply(&self, query: &Query, message: &Message) {
        let key = self.reply_key(query.key_expr());
        if let Err(e) = mesh::reply_on(query, &key, message).await {
            tracing::debug!(robot = self.id(), error = %e, "reply not sent");
        }
    }

    /// The key this robot replies on to a query on `asked`: the one of its own keys the
    /// query reaches ([`capmesh_protocol::keys::Keys::answer_key`]), never the query's
    /// wildcard, so a reply always names who sent it (what access control checks).
    fn reply_key(&self, asked: &zenoh::key_expr::KeyExpr<'_>) -> String {
        self.cfg
            .keys
            .answer_key(asked.as_str(), self.id())
            .unwrap_or_else(|| asked.as_str().to_string())
    }

    /// Decodes a query's payload (counting and logging what does not decode).
    pub fn decode(&self, query: &Query) -> Option<Message> {
        let bytes = query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        self.drops.decode(query.key_expr().as_str(), &bytes)
    }

    /// Decodes a robot's request ([`Hub::decode`]) and drops it, counted as `unproven`,
    /// when the robot it speaks for ([`Message::sender`]: an acceptance's agent, a leave's
    /// helper, a forwarded request's last hop) is not the robot that asked, the last chunk
    /// of the query's key ([`capmesh_protocol::keys::Keys::sender_of`]). On a secure fleet
    /// the access control lets robot X ask only on keys that end in X, so what passes here
    /// was sent by the robot it names; on a plain fleet anyone may write any key, and the
    /// tokens of holds and memberships are what stop a forger.
    pub fn decode_proven(&self, query: &Query) -> Option<Message> {
        let message = self.decode(query)?;
        let key = query.key_expr().as_str();
        match message.sender() {
            Some(named) if self.cfg.keys.sender_of(key) != Some(named) => {
                self.drops.unproven(key, message.kind());
                None
            }
            _ => Some(message),
        }
    }
}

/// True when `reply` is what `robot` answers to `request` on its `rpc` key: an
/// acceptance or renewal is answered by an `AcceptAck` of that robot (and round), a job offer
/// by a `JobRecord` of that robot for that offer, a release or leave by an `Ack`. Anything
/// else (another kind, a forged sender, a stale round) is not believed.
pub(super) fn expected_reply(robot: &str, request: &Message, reply: &Message) -> bool {
    match (request, reply) {
        (Message::Accept(a), Message::AcceptAck(ack)) => {
            ack.robot == robot && ack.request_id == a.request_id
        }
        (Message::Renew(_), Message::AcceptAck(ack)) => ack.robot == robot,
        (Message::JobOffer(o), Message::JobRecord(r)) => {
            r.agent == robot && r.offer_id == o.offer_id && r.job == o.job.id
        }
        (Message::Release(_) | Message::Leave(_), Message::Ack) => true,
        (Message::Hello, Message::Status(st)) => st.robot == robot,
        (Message::WhatBecameOf(q), Message::OfferFate(f)) => {
            f.robot == robot && f.offer_id == q.offer_id && f.job == q.job
        }
        _ => false,
    }
}

/// Counts a step performed for an agent while it lives (see [`Hub::performing`]).
pub(super) struct Performing<'a>(&'a std::sync::atomic::AtomicUsize);

impl Drop for Performing<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// An entity declared on the mesh, counted in [`Hub::declarations`] while this lives.
pub(super) struct Declared(Arc<AtomicUsize>);

impl Drop for Declared {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// A declared entity with its count ([`Declared`]): it derefs to the entity.
pub(super) struct Counted<T> {
    inner: T,
    _declared: Declared,
}

impl<T> std::ops::Deref for Counted<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.inner
    }
}

/// Awaits every future of `futures` at once, their outputs in order.
async fn futures_join_all<F: std::future::Future>(
    futures: impl IntoIterator<Item = F>,
) -> Vec<F::Output> {
    let mut pinned: Vec<std::pin::Pin<Box<F>>> = futures.into_iter().map(Box::pin).collect();
    let mut out: Vec<Option<F::Output>> = pinned.iter().map(|_| None).collect();
    std::future::poll_fn(|cx| {
        let mut pending = false;
        for (f, slot) in pinned.iter_mut().zip(out.iter_mut()) {
            if slot.is_none() {
                match f.as_mut().poll(cx) {
                    std::task::Poll::Ready(v) => *slot = Some(v),
                    std::task::Poll::Pending => pending = true,
                }
            }
        }
        if pending {
            std::task::Poll::Pending
        } else {
            std::task::Poll::Ready(())
        }
    })
    .await;
    out.into_iter().flatten().collect()
}

/// A subscriber to a robot's liveliness token.
pub(super) type AliveSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// Request ids start from a per-robot, per-start seed so that two runs of a robot do not
/// reuse ids that peers may still remember.
fn seed_request_ids(id: &str) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    id.hash(&mut h);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    ((h.finish() ^ nanos) & 0x0000_ffff_ffff_ffff).max(1)
}
