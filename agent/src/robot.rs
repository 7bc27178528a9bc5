//! One robot on the mesh: its own zenoh session, a state machine (idle, agent, seeking help,
//! helper, busy, low battery) and the handlers of Phase 1. The decisions are the ones of
//! [`capmesh_core::exchange`]; this module only moves their messages.
//!
//! What a robot declares (key expressions from [`capmesh_protocol::keys`]):
//! - a queryable on `favor(scope)` for every scope it listens to: Phase 1 requests;
//! - a queryable on `rpc(id)`: job offers, acceptances, releases;
//! - a liveliness token `alive(id)`, and publications on `status(id)` and `decision(id)`.
//!
//! # Phase 1 on the mesh
//! 1. A job offer arrives on `rpc(id)`; the robot, if idle, becomes the agent.
//! 2. It asks on its own scope with `get` (all queryables, no consolidation): a [`Routed`]
//!    favor request (Method 1) or capability request (Method 2), with a hop limit and a time
//!    budget. The first round has no hops; only if the neighbourhood cannot make a team does
//!    a Method 1 agent ask again with hops (an expanding ring). The router delivers it only to the robots listening on that scope.
//! 3. Every robot answers: a grant or configuration (and it is then *held* for this agent),
//!    or a decline. A Method 1 neighbour that cannot help forwards the request on its own
//!    scope while hops and budget are left (and its scope was not asked already: its
//!    neighbours have heard the request), and relays the grants it gathers, so grants reach
//!    the agent whatever the number of hops. Requests seen before are declined as
//!    duplicates. The `get` ends when every queryable has answered, so the common case never
//!    waits out the timer; a neighbour that stays silent costs at most the budget.
//! 4. The agent decides, sends an acceptance to each chosen helper (acknowledged), and
//!    releases every other robot that answered with help. A helper that hears nothing within
//!    its hold time is free again (timeout means rejection). A held or busy robot declines
//!    every other agent, so no robot is ever committed to two teams.
//! 5. The agent reports a [`JobRecord`] (reply to the offer, and on `decision(id)`), then
//!    the team works: with a site, it plans and executes through its members' bodies
//!    (the private `robot::execute`); without one (Phase 1 studies), work is a wait of
//!    `work_ms`.

use capmesh_core::decision::{DecideOptions, Decision};
use capmesh_core::exchange::{self, Exchange};
use capmesh_core::{passive, Method, WorkingMode};
use capmesh_mesh::{encode, DropCounter};
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::agent_to_neighbour::{Accept, Ask, Release, Routed};
use capmesh_protocol::messages::driver_to_robot::Body;
use capmesh_protocol::messages::neighbour_to_agent::{AcceptAck, Answer, DeclineReason, Leave};
use capmesh_protocol::messages::robot_to_observer::{
    Event, EventKind, JobRecord, JobStatus, Matrices, RobotState, Status,
};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::{Message, RobotSpec};
use std::collections::{BTreeMap, HashSet, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use zenoh::query::{ConsolidationMode, Query, QueryTarget};
use zenoh::Session;

mod execute;

/// Timeouts and limits of the protocol.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Timing {
    /// The longest an agent gathers answers in one round.
    pub round_timeout_ms: u64,
    /// How long a helper that answered with help stays held without an acceptance.
    pub hold_ms: u64,
    /// The longest an acceptance (or release) round trip may take.
    pub rpc_timeout_ms: u64,
    /// How many times a favor request may be forwarded (in the second round, when the
    /// agent's own neighbourhood cannot make a team; 1 reaches helpers two hops away).
    pub hop_limit: u8,
    /// Time a forwarder keeps back for relaying its answers, per hop.
    pub forward_margin_ms: u64,
    /// Rounds an agent runs before it gives up on a job (acceptances refused, neighbours
    /// held by other agents, the expanding ring).
    pub max_rounds: u32,
    /// How long a committed team "works" on a job that has no task (no world to act in:
    /// Phase 1 studies).
    pub work_ms: u64,
    /// The longest one action of a body (a drive across the floor, an assembly) may take,
    /// in wall time, before the agent counts it failed.
    pub action_timeout_ms: u64,
}

impl Default for Timing {
    fn default() -> Self {
        Self {
            round_timeout_ms: 500,
            hold_ms: 2_000,
            rpc_timeout_ms: 500,
            hop_limit: 1,
            forward_margin_ms: 50,
            max_rounds: 5,
            work_ms: 0,
            action_timeout_ms: 120_000,
        }
    }
}

/// Where a robot asks and listens (see [`capmesh_protocol::keys`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Scopes {
    /// The scope its own requests go to.
    pub ask: String,
    /// The scopes whose requests it answers.
    pub listen: Vec<String>,
}

impl Scopes {
    /// One scope for everything: every robot on the network is a neighbour.
    pub fn single(name: &str) -> Self {
        Self {
            ask: name.to_string(),
            listen: vec![name.to_string()],
        }
    }
}

/// Everything a robot needs to run.
#[derive(Debug, Clone)]
pub struct RobotConfig {
    /// The fleet's key expressions.
    pub keys: Keys,
    /// The robot.
    pub spec: RobotSpec,
    /// Its neighbourhood.
    pub scopes: Scopes,
    /// `world_from_robot` pose: x, y (units), heading (rad).
    pub pose: [f64; 3],
    /// Protocol timing.
    pub timing: Timing,
    /// Decision knobs (the same as offline).
    pub options: DecideOptions,
}

/// A robot's counters, for tests and benchmarks.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RobotStats {
    /// Messages dropped, by reason.
    pub dropped: BTreeMap<String, u64>,
    /// Requests answered with help (grants and configurations).
    pub helped: u64,
    /// Requests declined.
    pub declined: u64,
    /// Requests forwarded.
    pub forwarded: u64,
    /// Acceptances taken (teams joined).
    pub joined: u64,
}

/// Errors that stop a robot from starting.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// A zenoh declaration failed.
    #[error("robot {robot}: cannot declare {what}: {message}")]
    Declare {
        /// The robot.
        robot: String,
        /// What it tried to declare.
        what: String,
        /// zenoh's error.
        message: String,
    },
}

#[derive(Debug, Clone)]
struct Hold {
    agent: String,
    request_id: u64,
    until: Instant,
}

#[derive(Debug)]
struct State {
    mode: RobotState,
    /// Held for an agent's round (answered with help, no acceptance yet).
    hold: Option<Hold>,
    /// The agent whose team it is in (its own id when it is the agent).
    team_of: Option<String>,
    /// The round in which it joined that team.
    team_since: u64,
    battery_pct: f64,
    /// `world_from_robot` on the floor: x, z, heading (from the body, once it reports).
    pose: [f64; 3],
    /// The body's last report.
    body: Option<Body>,
    /// The graph of the team it is in, while it is in one.
    membership: Option<execute::Membership>,
    /// The graph of the last team it was in (kept for inspection once the job is over).
    last_graph: Option<execute::GraphHandle>,
    seen: HashSet<(String, u64)>,
    seen_order: VecDeque<(String, u64)>,
    stats: RobotStats,
}

const SEEN_CAPACITY: usize = 4096;

impl State {
    fn remember(&mut self, agent: &str, request_id: u64) -> bool {
        let key = (agent.to_string(), request_id);
        if !self.seen.insert(key.clone()) {
            return false;
        }
        self.seen_order.push_back(key);
        if self.seen_order.len() > SEEN_CAPACITY {
            if let Some(old) = self.seen_order.pop_front() {
                self.seen.remove(&old);
            }
        }
        true
    }

    /// Frees an expired hold.
    fn expire(&mut self, now: Instant) {
        if self.hold.as_ref().is_some_and(|h| h.until <= now) {
            self.hold = None;
            if self.mode == RobotState::Helper && self.team_of.is_none() {
                self.mode = RobotState::Idle;
            }
        }
    }

    fn low_battery(&self) -> bool {
        self.battery_pct <= capmesh_protocol::model::IDLE_BATTERY_PCT
    }
}

struct Inner {
    cfg: RobotConfig,
    session: Session,
    state: Mutex<State>,
    drops: DropCounter,
    next_request: AtomicU64,
    /// Declared once: a put on a declared publisher costs the router far less than a put
    /// on a bare key (measured: 4.4 vs 6.5 ms Phase 1 p50 at 1000 robots).
    status_pub: zenoh::pubsub::Publisher<'static>,
    decision_pub: zenoh::pubsub::Publisher<'static>,
    event_pub: zenoh::pubsub::Publisher<'static>,
    /// Somebody subscribes to this robot's events (zenoh's matching status): events are
    /// only encoded and sent when someone watches, so they cost Phase 1 nothing otherwise.
    events_watched: Arc<std::sync::atomic::AtomicBool>,
    /// Ids of the actions this robot (as an agent) hands out.
    next_action: AtomicU64,
    /// While this robot's team works: where lost helpers are reported.
    lost: Mutex<Option<tokio::sync::mpsc::UnboundedSender<String>>>,
}

impl Inner {
    fn state(&self) -> MutexGuard<'_, State> {
        // A poisoned lock means a handler panicked mid-update; the state is still the best
        // information there is, so keep going rather than take the robot down.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn id(&self) -> &str {
        &self.cfg.spec.id
    }

    fn spec_now(&self) -> RobotSpec {
        let mut spec = self.cfg.spec.clone();
        spec.battery_pct = self.state().battery_pct;
        spec
    }

    fn status(&self) -> Status {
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

    async fn publish_status(&self) {
        let status = self.status();
        if let Err(e) = self.status_pub.put(encode(&Message::Status(status))).await {
            tracing::debug!(robot = self.id(), error = %e, "status not published");
        }
    }

    fn set_mode(&self, mode: RobotState) {
        self.state().mode = mode;
    }

    /// Publishes an event for the viewer, off the caller's critical path.
    async fn event(&self, kind: EventKind, job: &str, peer: Option<&str>, detail: String) {
        if !self.events_watched.load(Ordering::Relaxed) {
            return;
        }
        let event = Event {
            robot: self.id().to_string(),
            job: job.to_string(),
            kind,
            peer: peer.map(str::to_string),
            detail,
        };
        if let Err(e) = self.event_pub.put(encode(&Message::Event(event))).await {
            tracing::debug!(robot = self.id(), error = %e, "event not published");
        }
    }

    /// The body as last reported, or what the robot's description says.
    fn body_now(&self) -> Body {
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

    /// Takes the body's report: pose (and, through [`Inner::set_battery`], the battery).
    fn take_body(&self, body: &Body) {
        let mut s = self.state();
        s.pose = body.pose;
        s.body = Some(body.clone());
    }

    /// The graph of the team it is in, else of the last one.
    fn team_graph(&self) -> Option<execute::GraphHandle> {
        let s = self.state();
        s.membership
            .as_ref()
            .map(|m| m.graph.clone())
            .or_else(|| s.last_graph.clone())
    }

    /// Leaves the team graph it follows (the graph is kept as the last one).
    fn end_membership(&self) {
        let mut s = self.state();
        if let Some(m) = s.membership.take() {
            s.last_graph = Some(m.end());
        }
    }

    /// Sets the battery. A helper whose battery falls to the idle threshold or below leaves
    /// its team and tells its agent; a robot at or below it is never idle.
    async fn set_battery(self: &Arc<Self>, pct: f64) {
        let leaving = {
            let mut s = self.state();
            let was = s.battery_pct;
            s.battery_pct = pct;
            let leaving = match &s.team_of {
                Some(agent) if s.low_battery() && agent != self.id() => Some(agent.clone()),
                _ => None,
            };
            if leaving.is_some() {
                s.team_of = None;
                s.hold = None;
            }
            let changed_mode =
                if s.low_battery() && matches!(s.mode, RobotState::Idle | RobotState::Helper) {
                    s.mode = RobotState::LowBattery;
                    true
                } else if !s.low_battery() && s.mode == RobotState::LowBattery {
                    s.mode = RobotState::Idle;
                    true
                } else {
                    false
                };
            if !changed_mode && leaving.is_none() && (was - pct).abs() < 1.0 {
                return;
            }
            leaving
        };
        if let Some(agent) = leaving {
            self.end_membership();
            let leave = Leave {
                robot: self.id().to_string(),
                agent: agent.clone(),
                reason: format!("battery at {pct:.0}%"),
            };
            let _ = rpc(self, &agent, &Message::Leave(leave)).await;
        }
        self.publish_status().await;
    }
}

/// A running robot. Dropping it does not stop it: call [`Robot::stop`].
pub struct Robot {
    inner: Arc<Inner>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Robot {
    /// Declares the robot on `session` and starts its handlers.
    pub async fn start(session: Session, cfg: RobotConfig) -> Result<Robot, RobotError> {
        let robot_id = cfg.spec.id.clone();
        let declare = |what: String| {
            let robot = robot_id.clone();
            move |e: zenoh::Error| RobotError::Declare {
                robot,
                what,
                message: e.to_string(),
            }
        };
        let status_key = cfg.keys.status(&cfg.spec.id);
        let status_pub = session
            .declare_publisher(status_key.clone())
            .await
            .map_err(declare(status_key))?;
        let decision_key = cfg.keys.decision(&cfg.spec.id);
        let decision_pub = session
            .declare_publisher(decision_key.clone())
            .await
            .map_err(declare(decision_key))?;
        let event_key = cfg.keys.event(&cfg.spec.id);
        let event_pub = session
            .declare_publisher(event_key.clone())
            .await
            .map_err(declare(event_key.clone()))?;
        let events_watched = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let watched = events_watched.clone();
        event_pub
            .matching_listener()
            .callback(move |status| watched.store(status.matching(), Ordering::Relaxed))
            .background()
            .await
            .map_err(declare(format!("matching listener of {event_key}")))?;
        let inner = Arc::new(Inner {
            status_pub,
            decision_pub,
            event_pub,
            events_watched,
            next_action: AtomicU64::new(1),
            state: Mutex::new(State {
                mode: if cfg.spec.has_idle_battery() {
                    RobotState::Idle
                } else {
                    RobotState::LowBattery
                },
                hold: None,
                team_of: None,
                team_since: 0,
                battery_pct: cfg.spec.battery_pct,
                pose: cfg.pose,
                body: None,
                membership: None,
                last_graph: None,
                seen: HashSet::new(),
                seen_order: VecDeque::new(),
                stats: RobotStats::default(),
            }),
            drops: DropCounter::default(),
            lost: Mutex::new(None),
            next_request: AtomicU64::new(seed_request_ids(&cfg.spec.id)),
            session: session.clone(),
            cfg,
        });
        let mut tasks = Vec::new();
        for scope in inner.cfg.scopes.listen.clone() {
            let key = inner.cfg.keys.favor(&scope);
            let queryable = session
                .declare_queryable(&key)
                .await
                .map_err(declare(key.clone()))?;
            tasks.push(serve(&inner, queryable, handle_ask));
        }
        let rpc_key = inner.cfg.keys.rpc(inner.id());
        let rpc = session
            .declare_queryable(&rpc_key)
            .await
            .map_err(declare(rpc_key.clone()))?;
        tasks.push(serve(&inner, rpc, handle_rpc));
        let body_key = inner.cfg.keys.body(inner.id());
        let bodies = session
            .declare_subscriber(&body_key)
            .await
            .map_err(declare(body_key))?;
        let body_inner = inner.clone();
        tasks.push(tokio::spawn(async move {
            while let Ok(sample) = bodies.recv_async().await {
                let key = sample.key_expr().as_str().to_string();
                match body_inner.drops.decode(&key, &sample.payload().to_bytes()) {
                    Some(Message::Body(body)) if body.robot == body_inner.id() => {
                        body_inner.take_body(&body);
                        body_inner.set_battery(body.battery_pct).await;
                    }
                    Some(other) => body_inner.drops.unexpected(&key, &other),
                    None => {}
                }
            }
        }));
        let alive_key = inner.cfg.keys.alive(inner.id());
        let token = session
            .liveliness()
            .declare_token(&alive_key)
            .await
            .map_err(declare(alive_key))?;
        inner.publish_status().await;
        Ok(Robot {
            inner,
            tasks,
            _token: token,
        })
    }

    /// The robot's id.
    pub fn id(&self) -> &str {
        self.inner.id()
    }

    /// The robot's zenoh session (benchmarks declare a raw echo on it to measure the floor).
    pub fn session(&self) -> &Session {
        &self.inner.session
    }

    /// Where it asks and listens.
    pub fn scopes(&self) -> &Scopes {
        &self.inner.cfg.scopes
    }

    /// Its current state.
    pub fn state(&self) -> RobotState {
        let mut s = self.inner.state();
        s.expire(Instant::now());
        s.mode
    }

    /// The agent whose team it is in, if any.
    pub fn team_of(&self) -> Option<String> {
        self.inner.state().team_of.clone()
    }

    /// Its counters so far.
    pub fn stats(&self) -> RobotStats {
        let mut stats = self.inner.state().stats.clone();
        stats.dropped = self.inner.drops.counts();
        stats
    }

    /// Sets the battery (the body's driver reports it; tests set it by hand). A helper
    /// whose battery falls to the idle threshold or below leaves its team and tells its
    /// agent.
    pub async fn set_battery(&self, pct: f64) {
        self.inner.set_battery(pct).await;
    }

    /// The graph of the team this robot is in, or of the last team it was in.
    pub fn team_graph(&self) -> Option<capmesh_core::odkg::Canonical> {
        self.inner.team_graph().map(|g| g.lock().odkg.canonical())
    }

    /// Stops the handlers and closes the session (the liveliness token goes with it).
    pub async fn stop(self) {
        for t in &self.tasks {
            t.abort();
        }
        let _ = self.inner.session.close().await;
    }
}

/// Handles every query of `queryable` in a task of its own, so a slow one (a forward, a job
/// offer that runs a whole Phase 1) never holds up the next.
fn serve<F, Fut>(
    inner: &Arc<Inner>,
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<Query>>,
    handler: F,
) -> tokio::task::JoinHandle<()>
where
    F: Fn(Arc<Inner>, Query) -> Fut + Send + Copy + 'static,
    Fut: std::future::Future<Output = ()> + Send + 'static,
{
    let inner = inner.clone();
    tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            tokio::spawn(handler(inner.clone(), query));
        }
    })
}

/// Runs a robot until `shutdown` completes, then closes its session (the mini-redis shape:
/// the caller owns the shutdown signal).
pub async fn run(
    session: Session,
    cfg: RobotConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<RobotStats, RobotError> {
    let robot = Robot::start(session, cfg).await?;
    tracing::info!(robot = robot.id(), "on the mesh");
    shutdown.await;
    let stats = robot.stats();
    robot.stop().await;
    Ok(stats)
}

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
    // Never 0: a release with request id 0 means "everything this agent holds".
    ((h.finish() ^ nanos) & 0x0000_ffff_ffff_ffff).max(1)
}

async fn reply(query: &Query, message: &Message) {
    if let Err(e) = query.reply(query.key_expr().clone(), encode(message)).await {
        tracing::debug!(error = %e, "reply not sent");
    }
}

fn payload(query: &Query) -> Vec<u8> {
    query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default()
}

// ---------------------------------------------------------------- neighbour side

enum Verdict {
    Help(Answer),
    Decline(DeclineReason),
    Forward,
}

async fn handle_ask(inner: Arc<Inner>, query: Query) {
    let started = Instant::now();
    let key = query.key_expr().to_string();
    let Some(message) = inner.drops.decode(&key, &payload(&query)) else {
        return; // dropping the query sends the final reply
    };
    let Message::Ask(routed) = message else {
        inner.drops.unexpected(&key, &message);
        return;
    };
    let agent = routed.ask.agent().to_string();
    let request_id = routed.ask.request_id();
    if agent == inner.id() {
        return; // its own request, heard on its own scope
    }
    let me = inner.spec_now();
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
                until: Instant::now() + hold_for(&inner.cfg.timing, &routed),
            });
            s.mode = RobotState::Helper;
            Verdict::Help(answer)
        } else if matches!(routed.ask, Ask::Favor(_))
            && routed.hops_left > 0
            && !routed.asked.contains(&inner.cfg.scopes.ask)
        {
            Verdict::Forward
        } else {
            Verdict::Decline(DeclineReason::CannotHelp)
        }
    };
    match verdict {
        Verdict::Help(answer) => {
            inner.state().stats.helped += 1;
            reply(&query, &Message::Answer(answer)).await;
            inner.publish_status().await;
            let detail = format!("helps {agent} (request {request_id})");
            inner
                .event(EventKind::FavorGranted, "", Some(&agent), detail)
                .await;
            let hold = hold_for(&inner.cfg.timing, &routed);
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
            reply(&query, &Message::Answer(decline)).await;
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

/// What this robot offers for a request, if anything (the same checks as offline).
fn help(me: &RobotSpec, routed: &Routed) -> Option<Answer> {
    exchange::answer(&routed.ask, me)
}

/// Passes a request on to this robot's own scope and relays every grant it gathers, then
/// declines for itself (Fig. 5).
async fn forward(inner: &Arc<Inner>, query: &Query, mut routed: Routed, started: Instant) {
    let request_id = routed.ask.request_id();
    let spent = started.elapsed().as_millis() as u64 + inner.cfg.timing.forward_margin_ms;
    let budget = u64::from(routed.budget_ms).saturating_sub(spent);
    if budget > inner.cfg.timing.forward_margin_ms {
        routed.hops_left -= 1;
        routed.budget_ms = budget as u32;
        routed.path.push(inner.id().to_string());
        routed.asked.push(inner.cfg.scopes.ask.clone());
        inner.state().stats.forwarded += 1;
        let answers = ask_scope(inner, &routed, Duration::from_millis(budget)).await;
        for answer in answers {
            if matches!(answer, Answer::Grant(_)) {
                reply(query, &Message::Answer(answer)).await;
            }
        }
    }
    inner.state().stats.declined += 1;
    let decline = Answer::Decline {
        request_id,
        robot: inner.id().to_string(),
        reason: DeclineReason::CannotHelp,
    };
    reply(query, &Message::Answer(decline)).await;
}

/// One `get` on this robot's own scope: every answer that arrives before the round closes.
async fn ask_scope(inner: &Inner, routed: &Routed, timeout: Duration) -> Vec<Answer> {
    let key = inner.cfg.keys.favor(&inner.cfg.scopes.ask);
    let replies = match inner
        .session
        .get(&key)
        .payload(encode(&Message::Ask(routed.clone())))
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(timeout)
        .await
    {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!(robot = inner.id(), error = %e, "favor round not sent");
            return Vec::new();
        }
    };
    let mut answers = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        let bytes = sample.payload().to_bytes();
        match inner.drops.decode(sample.key_expr().as_str(), &bytes) {
            Some(Message::Answer(a)) => answers.push(a),
            Some(other) => inner.drops.unexpected(sample.key_expr().as_str(), &other),
            None => {}
        }
    }
    answers
}

async fn handle_rpc(inner: Arc<Inner>, query: Query) {
    let key = query.key_expr().to_string();
    let Some(message) = inner.drops.decode(&key, &payload(&query)) else {
        return;
    };
    match message {
        Message::JobOffer(offer) => {
            let record = run_job(&inner, offer).await;
            reply(&query, &Message::JobRecord(record)).await;
        }
        Message::Accept(accept) => {
            let ack = take_acceptance(&inner, &accept);
            let joined = ack.accepted;
            if joined && accept.executes {
                // Follow the team's graph before acknowledging, so the agent's first
                // updates find the subscriber declared.
                let membership = execute::join_graph(&inner, &accept.agent).await;
                let old = inner.state().membership.replace(membership);
                if let Some(old) = old {
                    old.end();
                }
            }
            reply(&query, &Message::AcceptAck(ack)).await;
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
        Message::Leave(leave) => {
            if leave.agent == inner.id() {
                tracing::info!(robot = inner.id(), helper = %leave.robot, reason = %leave.reason, "a helper left");
                if let Some(tx) = inner
                    .lost
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .as_ref()
                {
                    let _ = tx.send(leave.robot.clone());
                }
            }
            reply(&query, &Message::Ack).await;
        }
        Message::Release(release) => {
            let freed = release_from(&inner, &release);
            reply(&query, &Message::Ack).await;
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
        Message::Perform(perform) => execute::handle_perform(inner, query, perform).await,
        // An observer that joined late (the viewer bridge): the current state.
        Message::Hello => reply(&query, &Message::Status(inner.status())).await,
        other => inner.drops.unexpected(&key, &other),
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
        if let Some(m) = s.membership.take() {
            s.last_graph = Some(m.end());
        }
    }
    if s.hold.is_none() && s.team_of.is_none() && s.mode == RobotState::Helper {
        s.mode = if s.low_battery() {
            RobotState::LowBattery
        } else {
            RobotState::Idle
        };
    }
    freed
}

// ---------------------------------------------------------------- agent side

async fn run_job(inner: &Arc<Inner>, offer: JobOffer) -> JobRecord {
    let started = Instant::now();
    let mut record = JobRecord {
        job: offer.job.id.clone(),
        agent: inner.id().to_string(),
        method: offer.method,
        mode: None,
        helpers: Vec::new(),
        stack: Vec::new(),
        phase1_ms: 0.0,
        status: JobStatus::Failed,
        reason: None,
        responsive: 0,
        rounds: 0,
        completion_s: None,
        actions: 0,
        why: String::new(),
        matrices: None,
    };
    let refusal = {
        let mut s = inner.state();
        s.expire(Instant::now());
        if let Err(e) = offer.job.validate() {
            Some(format!("job {}: {e}", offer.job.id))
        } else if s.low_battery() {
            Some(format!("{} is low on battery", inner.id()))
        } else if offer.handed_over_by.is_some() && s.team_of == offer.handed_over_by {
            // A subcontract: the agent whose team this robot is in hands it the job.
            s.mode = RobotState::Agent;
            s.team_of = Some(inner.id().to_string());
            if let Some(m) = s.membership.take() {
                s.last_graph = Some(m.end());
            }
            None
        } else if s.mode != RobotState::Idle || s.hold.is_some() {
            Some(format!("{} is not idle ({:?})", inner.id(), s.mode))
        } else {
            s.mode = RobotState::Agent;
            s.team_of = Some(inner.id().to_string());
            None
        }
    };
    if let Some(reason) = refusal {
        record.reason = Some(reason);
        return record;
    }
    inner.publish_status().await;

    // An expanding ring: the first round asks the neighbourhood only; requests are
    // forwarded (up to the hop limit) only when the neighbourhood cannot make a team, so
    // the common case costs one round and no forwarding storm.
    record.matrices = Some(matrices(&inner.spec_now(), &offer.job));
    let mut outcome = None;
    let mut hops = 0;
    let told_solo = offer.mode == Some(WorkingMode::Solo);
    if told_solo {
        // Told to work alone (a job handed over, an experiment): no favor to ask for.
        let me = inner.spec_now();
        let d = Exchange::new(offer.method, &me, &offer.job).solo(&me, &offer.job);
        outcome = Some((d, Answered::new()));
    }
    while !told_solo && record.rounds < inner.cfg.timing.max_rounds {
        record.rounds += 1;
        let round = phase_one_round(inner, &offer, hops).await;
        record.responsive = round.answered.len() as u32;
        let decision = round.decision;
        // Not feasible: `commit` only releases everyone who answered.
        let committed = commit(
            inner,
            &decision,
            &round.answered,
            round.request_id,
            offer.site.is_some(),
        )
        .await
            && decision.feasible;
        if committed {
            outcome = Some((decision, round.answered));
            break;
        }
        if !decision.feasible {
            outcome = Some((decision, round.answered));
            if round.contended {
                // Helpers held by other agents: they may be free in a moment.
                tracing::info!(robot = inner.id(), job = %offer.job.id, "neighbours held by others, or not all answered in time; asking again");
                tokio::time::sleep(backoff(inner.id(), record.rounds)).await;
                continue;
            }
            if hops < inner.cfg.timing.hop_limit && offer.method == Method::Passive {
                hops = inner.cfg.timing.hop_limit;
                continue;
            }
            break;
        }
        outcome = None;
        tracing::info!(robot = inner.id(), job = %offer.job.id, "an acceptance failed; asking again");
    }
    record.phase1_ms = started.elapsed().as_secs_f64() * 1e3;
    match outcome {
        Some((d, answered)) if d.feasible => {
            record.status = JobStatus::Committed;
            record.mode = d.mode;
            record.helpers = d.helpers.clone();
            record.stack = d.stack.clone();
            record.why = d.why.clone();
            inner.set_mode(RobotState::Busy);
            if offer.site.is_some() {
                let membership = execute::join_graph(inner, inner.id()).await;
                if let Some(old) = inner.state().membership.replace(membership) {
                    old.end();
                }
            }
            spawn_work(inner.clone(), offer.clone(), record.clone(), d, answered);
        }
        Some((d, _)) => {
            record.status = JobStatus::Infeasible;
            record.why = d.why.clone();
            record.reason = d.reason;
            finish_as_agent(inner);
        }
        None => {
            record.reason = Some(format!(
                "no team after {} round(s): acceptances kept failing",
                record.rounds
            ));
            finish_as_agent(inner);
        }
    }
    publish_record(inner, &record).await;
    inner.publish_status().await;
    record
}

/// `C_job`, the agent's `C_self` and `C_req` on the job's level structure (Fig. 14).
fn matrices(me: &RobotSpec, job: &capmesh_protocol::JobSpec) -> Matrices {
    let agent = passive::PassiveAgent::new(me, job);
    let c_self = capmesh_core::capability::CapabilityMatrix::from_components(
        agent.c_job().structure(),
        &me.model.components,
    );
    Matrices {
        c_job: agent.c_job().to_wire(),
        c_self: c_self.to_wire(),
        c_req: agent.verification().c_req.to_wire(),
    }
}

fn finish_as_agent(inner: &Inner) {
    let mut s = inner.state();
    s.team_of = None;
    if let Some(m) = s.membership.take() {
        s.last_graph = Some(m.end());
    }
    s.mode = if s.low_battery() {
        RobotState::LowBattery
    } else {
        RobotState::Idle
    };
}

async fn publish_record(inner: &Inner, record: &JobRecord) {
    if let Err(e) = inner
        .decision_pub
        .put(encode(&Message::JobRecord(record.clone())))
        .await
    {
        tracing::debug!(robot = inner.id(), error = %e, "decision not published");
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

/// The helpers that answered with help: id to their description.
type Answered = BTreeMap<String, RobotSpec>;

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

/// One favor round: ask, gather, decide.
async fn phase_one_round(inner: &Arc<Inner>, offer: &JobOffer, hops: u8) -> Round {
    let me = inner.spec_now();
    let request_id = inner.next_request.fetch_add(1, Ordering::Relaxed);
    let timing = &inner.cfg.timing;
    let exchange = Exchange::new(offer.method, &me, &offer.job);
    let ask = exchange.request(request_id);
    let routed = Routed {
        ask,
        hops_left: hops,
        budget_ms: timing.round_timeout_ms.min(u64::from(u32::MAX)) as u32,
        path: vec![me.id.clone()],
        asked: vec![inner.cfg.scopes.ask.clone()],
    };
    tracing::debug!(robot = %me.id, job = %offer.job.id, request_id, hops, "favor round");
    inner.set_mode(RobotState::SeekingHelp);
    inner.publish_status().await;
    inner
        .event(
            EventKind::FavorRequested,
            &offer.job.id,
            None,
            format!(
                "{} asks scope {} for {} ({}, request {request_id}, {hops} hop(s))",
                me.id, inner.cfg.scopes.ask, offer.job.id, offer.method
            ),
        )
        .await;
    let asked_at = Instant::now();
    let answers = ask_scope(
        inner,
        &routed,
        Duration::from_millis(timing.round_timeout_ms),
    )
    .await;
    // The get ends early when every queryable has answered; one that lasted the whole
    // budget missed somebody.
    let timed_out = asked_at.elapsed() >= Duration::from_millis(timing.round_timeout_ms);
    let mut helpful: Vec<Answer> = Vec::new();
    let mut answered = Answered::new();
    let mut contended = timed_out;
    for answer in answers {
        let helper = match &answer {
            Answer::Grant(g) if g.request_id == request_id => &g.helper,
            Answer::Configuration(c) if c.request_id == request_id => &c.robot,
            Answer::Decline {
                reason: DeclineReason::Held { .. } | DeclineReason::Busy,
                ..
            } => {
                contended = true;
                continue;
            }
            _ => continue,
        };
        if !answered.contains_key(&helper.id) {
            answered.insert(helper.id.clone(), helper.clone());
            helpful.push(answer);
        }
    }
    inner.set_mode(RobotState::Agent);
    let mut decision = exchange.decide(&helpful, &inner.cfg.options);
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

/// Accepts the chosen helpers and releases everyone else who answered. True when every
/// chosen helper acknowledged (or none was needed).
async fn commit(
    inner: &Arc<Inner>,
    d: &Decision,
    answered: &Answered,
    request_id: u64,
    executes: bool,
) -> bool {
    let chosen: Vec<String> = if d.feasible {
        d.helpers.clone()
    } else {
        Vec::new()
    };
    let mut acks = tokio::task::JoinSet::new();
    for helper in &chosen {
        let accept = Accept {
            request_id,
            agent: inner.id().to_string(),
            job: d.job.clone(),
            mode: d.mode.unwrap_or(WorkingMode::Solo),
            stack: d.stack.clone(),
            executes,
        };
        let inner = inner.clone();
        let helper = helper.clone();
        acks.spawn(async move {
            let reply = rpc(&inner, &helper, &Message::Accept(accept)).await;
            (
                helper,
                matches!(reply, Some(Message::AcceptAck(a)) if a.accepted),
            )
        });
    }
    let mut accepted = Vec::new();
    let mut all = true;
    while let Some(joined) = acks.join_next().await {
        match joined {
            Ok((helper, true)) => accepted.push(helper),
            _ => all = false,
        }
    }
    let to_release: Vec<String> = answered
        .keys()
        .filter(|id| !all || !chosen.contains(id))
        .cloned()
        .collect();
    for id in to_release {
        let inner = inner.clone();
        tokio::spawn(async move { release(&inner, &id, request_id).await });
    }
    all
}

async fn release(inner: &Inner, helper: &str, request_id: u64) {
    let release = Release {
        request_id,
        agent: inner.id().to_string(),
    };
    let _ = rpc(inner, helper, &Message::Release(release)).await;
}

/// One request/reply to a robot's `rpc` key.
async fn rpc(inner: &Inner, robot: &str, message: &Message) -> Option<Message> {
    let key = inner.cfg.keys.rpc(robot);
    let replies = inner
        .session
        .get(&key)
        .payload(encode(message))
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(Duration::from_millis(inner.cfg.timing.rpc_timeout_ms))
        .await
        .ok()?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            let bytes = sample.payload().to_bytes();
            if let Some(m) = inner.drops.decode(sample.key_expr().as_str(), &bytes) {
                return Some(m);
            }
        }
    }
    None
}

/// A helper watches its agent's liveliness token while in its team: if the agent vanishes,
/// the helper frees itself.
fn watch_agent(inner: Arc<Inner>, agent: String) {
    tokio::spawn(async move {
        let key = inner.cfg.keys.alive(&agent);
        let Ok(sub) = inner
            .session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .await
        else {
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

/// The team works while the agent watches its helpers. With a site (a job in a world) it
/// plans and executes ([`execute`]); without one, its "work" is a wait of `work_ms`. A
/// helper whose liveliness token vanishes, or that leaves (low battery), is replaced by a
/// new favor round (the remaining members answer it too) and the plan starts again for the
/// new team from what the graph knows. Then the agent releases its helpers and reports the
/// job done, or failed with the reason.
fn spawn_work(
    inner: Arc<Inner>,
    offer: JobOffer,
    mut record: JobRecord,
    d: Decision,
    answered: Answered,
) {
    tokio::spawn(async move {
        if d.mode == Some(WorkingMode::Subcontract) && offer.site.is_some() {
            return hand_over(inner, offer, record, d).await;
        }
        let (tx, mut lost_rx) = tokio::sync::mpsc::unbounded_channel();
        *inner.lost.lock().unwrap_or_else(|p| p.into_inner()) = Some(tx.clone());
        let mut members = d.helpers.clone();
        let mut specs = answered;
        let mut watchers = watch_helpers(&inner, &members, &tx).await;
        let mut failure = None;
        let mut decision = d;
        let graph = inner.team_graph().unwrap_or_default();
        let mut work = Box::pin(do_work(
            inner.clone(),
            offer.clone(),
            decision.clone(),
            specs.clone(),
            graph.clone(),
        ));
        loop {
            let lost = tokio::select! {
                    result = &mut work => {
                        match result {
                            Ok(Some(executed)) => {
                                record.completion_s = Some(executed.completion_s);
                                record.actions += executed.actions;
                                break;
                            }
                            Ok(None) => break,
                            Err(reason) => {
                                // A helper that vanished makes its steps fail before its
                                // liveliness token's deletion arrives: wait a moment for
                                // it, and replace the helper rather than fail the job.
                                match tokio::time::timeout(LOST_GRACE, lost_rx.recv()).await {
                                    Ok(Some(lost)) if members.contains(&lost) => {
                                        tracing::info!(robot = inner.id(), helper = %lost, %reason, "a step failed with its helper gone");
                                        lost
                                    }
                                    _ => {
                                        failure = Some(reason);
                                        break;
                                    }
                                }
                            }
                        }
                    }
                    Some(lost) = lost_rx.recv() => {
                        if !members.contains(&lost) {
                            continue;
                        }
                        lost
                    }
            };
            tracing::info!(robot = inner.id(), helper = %lost, job = %offer.job.id, "lost a helper; recruiting");
            inner
                .event(
                    EventKind::HelperLost,
                    &offer.job.id,
                    Some(&lost),
                    format!("lost {lost}; recruiting"),
                )
                .await;
            for w in watchers.drain(..) {
                w.abort();
            }
            // The same retries as the first Phase 1: an acceptance can fail, or
            // neighbours can be held by other agents for a moment.
            let mut replaced = None;
            let mut last_reason = None;
            for attempt in 1..=inner.cfg.timing.max_rounds {
                let Round {
                    decision,
                    answered,
                    request_id,
                    contended,
                } = phase_one_round(&inner, &offer, 0).await;
                record.rounds += 1;
                if decision.feasible
                    && commit(
                        &inner,
                        &decision,
                        &answered,
                        request_id,
                        offer.site.is_some(),
                    )
                    .await
                {
                    replaced = Some((decision, answered));
                    break;
                }
                if !decision.feasible {
                    let _ = commit(
                        &inner,
                        &decision,
                        &answered,
                        request_id,
                        offer.site.is_some(),
                    )
                    .await;
                    last_reason = decision.reason.clone();
                    if !contended {
                        break;
                    }
                }
                tokio::time::sleep(backoff(inner.id(), attempt)).await;
            }
            if let Some((new, answered)) = replaced {
                for old in members.iter().filter(|m| !new.helpers.contains(m)) {
                    release(&inner, old, 0).await;
                }
                members = new.helpers.clone();
                specs.extend(answered);
                record.mode = new.mode;
                record.helpers = new.helpers.clone();
                record.stack = new.stack.clone();
                decision = new;
                watchers = watch_helpers(&inner, &members, &tx).await;
                inner.set_mode(RobotState::Busy);
                work = Box::pin(do_work(
                    inner.clone(),
                    offer.clone(),
                    decision.clone(),
                    specs.clone(),
                    graph.clone(),
                ));
            } else {
                failure = Some(format!(
                    "lost helper {lost} and found no replacement: {}",
                    last_reason.unwrap_or_else(|| "acceptances kept failing".into())
                ));
                break;
            }
        }
        drop(work);
        for w in watchers {
            w.abort();
        }
        *inner.lost.lock().unwrap_or_else(|p| p.into_inner()) = None;
        for helper in &members {
            release(&inner, helper, 0).await;
        }
        finish_as_agent(&inner);
        match failure {
            None => {
                record.status = JobStatus::Done;
                tracing::info!(robot = inner.id(), job = %offer.job.id, completion_s = ?record.completion_s, "job done");
            }
            Some(reason) => {
                record.status = JobStatus::Failed;
                tracing::warn!(robot = inner.id(), job = %offer.job.id, %reason, "job failed");
                record.reason = Some(reason);
            }
        }
        publish_record(&inner, &record).await;
        inner.publish_status().await;
    });
}

/// A subcontract hands the job over (Sec. II-B: "the job is transferred"): the helper gets
/// it as its own agent, told to work solo, and this robot is free at once. It reports the
/// job's end when the helper reports it (or fails it if the helper vanishes first).
async fn hand_over(inner: Arc<Inner>, offer: JobOffer, mut record: JobRecord, d: Decision) {
    let Some(helper) = d.helpers.first().cloned() else {
        return;
    };
    let key = inner.cfg.keys.decision(&helper);
    let finals = inner.session.declare_subscriber(&key).await;
    let (tx, mut lost_rx) = tokio::sync::mpsc::unbounded_channel();
    let watchers = watch_helpers(&inner, std::slice::from_ref(&helper), &tx).await;
    let handover = JobOffer {
        offer_id: inner.next_request.fetch_add(1, Ordering::Relaxed),
        job: offer.job.clone(),
        method: offer.method,
        mode: Some(WorkingMode::Solo),
        site: offer.site.clone(),
        handed_over_by: Some(inner.id().to_string()),
    };
    let answer = rpc(&inner, &helper, &Message::JobOffer(handover)).await;
    finish_as_agent(&inner);
    inner.publish_status().await;
    let outcome = match (answer, finals) {
        (Some(Message::JobRecord(r)), Ok(finals)) if r.status == JobStatus::Committed => {
            inner
                .event(
                    EventKind::Released,
                    &offer.job.id,
                    Some(&helper),
                    format!("{} hands {} over to {helper}", inner.id(), offer.job.id),
                )
                .await;
            loop {
                tokio::select! {
                    sample = finals.recv_async() => {
                        let Ok(sample) = sample else { break Err("the helper's records stopped".to_string()) };
                        let key = sample.key_expr().as_str().to_string();
                        match inner.drops.decode(&key, &sample.payload().to_bytes()) {
                            Some(Message::JobRecord(r)) if r.job == offer.job.id && r.status != JobStatus::Committed => break Ok(r),
                            _ => {}
                        }
                    }
                    Some(lost) = lost_rx.recv() => {
                        break Err(format!("{lost} vanished after the job was handed over"));
                    }
                }
            }
        }
        (Some(Message::JobRecord(r)), _) => Err(format!(
            "{helper} did not take the job over: {}",
            r.reason.unwrap_or_else(|| format!("{:?}", r.status))
        )),
        _ => Err(format!("{helper} did not answer the handover")),
    };
    for w in watchers {
        w.abort();
    }
    match outcome {
        Ok(r) => {
            record.status = r.status;
            record.completion_s = r.completion_s;
            record.actions = r.actions;
            record.reason = r.reason;
        }
        Err(reason) => {
            record.status = JobStatus::Failed;
            record.reason = Some(reason);
        }
    }
    publish_record(&inner, &record).await;
}

/// The work of a committed team: the plan executed in the world when the offer has a site,
/// else a wait of `work_ms`.
async fn do_work(
    inner: Arc<Inner>,
    offer: JobOffer,
    d: Decision,
    specs: Answered,
    graph: execute::GraphHandle,
) -> Result<Option<execute::Executed>, String> {
    let Some(site) = &offer.site else {
        tokio::time::sleep(Duration::from_millis(inner.cfg.timing.work_ms)).await;
        return Ok(None);
    };
    let me = inner.spec_now();
    let team = capmesh_core::plan::Team::from_decision(&d, specs.values().chain([&me]))
        .map_err(|e| format!("no team for {}: {e}", offer.job.id))?;
    execute::execute(&inner, &offer, site, team, &graph)
        .await
        .map(Some)
}

/// How long an agent whose step failed waits to hear that the helper is gone (its
/// liveliness token's deletion travels behind the failed step).
const LOST_GRACE: Duration = Duration::from_millis(500);

/// One liveliness watcher per helper, reporting a vanished token on `lost`.
async fn watch_helpers(
    inner: &Arc<Inner>,
    members: &[String],
    lost: &tokio::sync::mpsc::UnboundedSender<String>,
) -> Vec<tokio::task::JoinHandle<()>> {
    let mut watchers = Vec::new();
    for helper in members {
        let key = inner.cfg.keys.alive(helper);
        let Ok(sub) = inner
            .session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .await
        else {
            continue;
        };
        let lost = lost.clone();
        let helper = helper.clone();
        // A helper that vanished before the subscriber existed sends no `Delete`: the
        // subscriber's history must show its token (a liveliness `get` right after declaring
        // the subscriber was seen to answer nothing, so wait for the first sample instead).
        let first = tokio::time::timeout(
            Duration::from_millis(inner.cfg.timing.rpc_timeout_ms),
            sub.recv_async(),
        )
        .await;
        if !matches!(&first, Ok(Ok(s)) if s.kind() == zenoh::sample::SampleKind::Put) {
            let _ = lost.send(helper.clone());
            continue;
        }
        watchers.push(tokio::spawn(async move {
            while let Ok(sample) = sub.recv_async().await {
                if sample.kind() == zenoh::sample::SampleKind::Delete {
                    let _ = lost.send(helper.clone());
                    return;
                }
            }
        }));
    }
    watchers
}
