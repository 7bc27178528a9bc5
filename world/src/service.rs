//! The world on the mesh: [`WorldService`] serves every robot's body from one [`World`].
//!
//! - **One queryable** on `capmesh/<fleet>/robot/*/act` ([`Keys::all_act`]). Each query
//!   carries a `Message::Act` whose `robot` must be the key's robot. The service submits it
//!   and keeps the `Query` until the action ends, then replies the `Message::Outcome` on the
//!   query's own key; an action that fails at once (unknown robot, already acting, a
//!   precondition) is replied at once. Whatever does not decode is logged (`tracing::warn`,
//!   naming the key and the error), counted ([`ServiceStats::dropped`]) and not answered; the
//!   service keeps serving. A robot's `get` should use a long timeout: the reply comes when
//!   the action is over in simulated time.
//! - **The clock** advances only while some action is in progress, so the robots' thinking
//!   (and Phase 1) costs no simulated time. After any action ends the clock pauses until every
//!   robot whose action just ended has submitted its next one, or [`Clock::settle_ms`] of
//!   wall time passed: concurrent robots stay in lockstep and runs are nearly deterministic.
//!   With [`Clock::time_scale`] > 0 each wall tick ([`Clock::tick_ms`]) advances
//!   `time_scale * tick` of simulated time (in `dt_s` steps); with 0 the world steps as fast
//!   as it can, yielding to tokio every [`FAST_BATCH_STEPS`] steps.
//! - **What it sends**: `Message::Body` told to each robot on [`Keys::body`] (a query to the
//!   robot's addressed queryable, [`capmesh_mesh::tell`]: nothing declared per robot) after
//!   each action ends (for the acting robot and the robots standing on it) and whenever a
//!   robot's battery crossed a whole percent; on one declared publisher, `Message::Snapshot`s on
//!   [`Keys::world_snapshot`] once at start, then every [`Clock::snapshot_every_s`] of
//!   simulated time while anything changes, and whenever the clock stops with changes not yet
//!   shown (at most [`BODIES_PER_SNAPSHOT`] bodies per message).
//!
//! - **Robots that leave the mesh** (a liveliness subscriber on [`Keys::all_alive`]): when a
//!   robot's token goes, its body powers down ([`World::power_down`]): its action stops
//!   (its query is answered with why) and what it holds drops beside it, so that the team
//!   that replaces it can pick the box up. A real robot's driver goes with its robot; this
//!   is the simulation's stand-in for the body that stays on the floor.
//! - **Job sites**, when asked ([`WorldService::serve_sites`], as `capmesh world` does): a
//!   queryable on [`Keys::world_site`] lays out a job's site for an injector in another
//!   process and clears it when the job is over.
//!
//! Every await on the network is under [`NET_TIMEOUT`].

use super::physics::World;
use super::sites::SiteRules;
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::driver_to_robot::{Body, Outcome};
use capmesh_protocol::messages::robot_to_driver::{Act, Command};
use capmesh_protocol::messages::to_robot::Site;
use capmesh_protocol::messages::to_world::SiteLaid;
use capmesh_protocol::wire::{self, Message};
use capmesh_protocol::TaskSpec;
use std::collections::{BTreeMap, BTreeSet};
use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use zenoh::pubsub::Publisher;
use zenoh::query::Query;
use zenoh::Session;

/// The longest any network operation of the service may take.
pub const NET_TIMEOUT: Duration = Duration::from_secs(5);

/// Steps taken between yields to tokio when the clock runs as fast as it can.
pub const FAST_BATCH_STEPS: usize = 200;

/// The sender chunk of the world's body reports (`Keys::body(robot, "world")`).
pub const WORLD_SENDER: &str = "world";

/// The most bodies in one snapshot message.
pub const BODIES_PER_SNAPSHOT: usize = 200;

/// How the simulated clock runs against the wall clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Clock {
    /// Simulated seconds per wall second; 0: as fast as possible.
    pub time_scale: f64,
    /// Wall time of one tick, in ms.
    pub tick_ms: u64,
    /// After actions end, how long (wall ms) the clock waits for their robots' next actions.
    pub settle_ms: u64,
    /// Simulated seconds between snapshots while something changes.
    pub snapshot_every_s: f64,
}

impl Default for Clock {
    fn default() -> Self {
        Clock {
            time_scale: 0.0,
            tick_ms: 10,
            settle_ms: 30,
            snapshot_every_s: 0.25,
        }
    }
}

/// Why the service could not start.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// Zenoh refused a declaration.
    #[error("world service: cannot declare {what}: {message}")]
    Declare {
        /// The key expression and what was declared on it.
        what: String,
        /// Zenoh's error.
        message: String,
    },
    /// A declaration did not finish in time.
    #[error("world service: declaring {what} took longer than {after:?}")]
    Timeout {
        /// The key expression and what was declared on it.
        what: String,
        /// The time allowed.
        after: Duration,
    },
}

/// The service's counters.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ServiceStats {
    /// Act messages received (decoded).
    pub received: u64,
    /// Actions submitted to the world (they end with a reply when they are over).
    pub started: u64,
    /// Actions that ended in the world (ok or not) and were replied to.
    pub served: u64,
    /// Actions that failed at once (replied at once).
    pub failed_at_once: u64,
    /// Queries whose payload was not an Act (not answered).
    pub dropped: u64,
    /// Body reports told to their robots.
    pub bodies_told: u64,
    /// Snapshot messages published.
    pub snapshots_published: u64,
    /// Job sites laid out on request ([`WorldService::serve_sites`]).
    pub sites_laid: u64,
    /// Site requests refused (a job without a task, a bad job; answered with the reason).
    pub sites_refused: u64,
    /// Job sites cleared on request.
    pub sites_cleared: u64,
}

struct State {
    world: World,
    /// The query of each robot's action in progress.
    pending: BTreeMap<String, (u64, Query)>,
    /// Robots whose action just ended and that have not submitted their next one.
    waiting: BTreeSet<String>,
    settle_until: Option<Instant>,
    stats: ServiceStats,
}

struct Inner {
    state: Mutex<State>,
    wake: tokio::sync::Notify,
    keys: Keys,
    clock: Clock,
    session: Session,
    snapshot_pub: Publisher<'static>,
    stopped: AtomicBool,
}

impl Inner {
    fn state(&self) -> MutexGuard<'_, State> {
        // A panic while the lock was held leaves consistent data (every update is one
        // statement): keep serving.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The world on the mesh (see the module documentation).
pub struct WorldService {
    inner: Arc<Inner>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

async fn within<T, E: std::fmt::Display>(
    what: String,
    f: impl std::future::IntoFuture<Output = Result<T, E>>,
) -> Result<T, WorldError> {
    match tokio::time::timeout(NET_TIMEOUT, f).await {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(WorldError::Declare {
            what,
            message: capmesh_mesh::tidy(&e.to_string()),
        }),
        Err(_) => Err(WorldError::Timeout {
            what,
            after: NET_TIMEOUT,
        }),
    }
}

/// Replies `message` to `query` (the mesh's one send path: a message that does not encode
/// is not sent). True when it was sent.
async fn reply(query: Query, message: &Message) -> bool {
    match capmesh_mesh::reply(&query, message).await {
        Ok(()) => true,
        Err(e) => {
            tracing::warn!(error = %e, "world: reply not sent");
            false
        }
    }
}

/// Tells a robot its body (`body(robot, "world")`, a query to the robot's addressed
/// queryable: the world declares nothing per robot, and the robot no subscriber). True when
/// it was sent.
async fn tell_body(inner: &Inner, body: Body) -> bool {
    let key = inner.keys.body(&body.robot, WORLD_SENDER);
    match capmesh_mesh::tell(
        &inner.session,
        &key,
        &Message::Body(body),
        capmesh_mesh::TELL_TIMEOUT,
    )
    .await
    {
        Ok(()) => true,
        Err(e) => {
            tracing::warn!(error = %e, "world: body not sent");
            false
        }
    }
}

/// Publishes `message` (the mesh's one send path). True when it was published.
async fn put(publisher: &Publisher<'static>, message: &Message) -> bool {
    match capmesh_mesh::publish(publisher, message).await {
        Ok(()) => true,
        Err(e) => {
            tracing::warn!(error = %e, "world: publication failed");
            false
        }
    }
}

impl WorldService {
    /// Declares the queryable and the publishers on `session`, publishes the first snapshot
    /// and starts serving `world`.
    pub async fn start(
        session: Session,
        keys: Keys,
        world: World,
        clock: Clock,
    ) -> Result<WorldService, WorldError> {
        let snapshot_key = keys.world_snapshot();
        let snapshot_pub = within(
            format!("publisher {snapshot_key}"),
            session.declare_publisher(snapshot_key.clone()),
        )
        .await?;
        let hello = within(
            format!("queryable {snapshot_key}"),
            session.declare_queryable(snapshot_key.clone()),
        )
        .await?;
        let act_key = keys.all_act();
        let queryable = within(
            format!("queryable {act_key}"),
            session.declare_queryable(act_key.clone()),
        )
        .await?;
        let inner = Arc::new(Inner {
            state: Mutex::new(State {
                world,
                pending: BTreeMap::new(),
                waiting: BTreeSet::new(),
                settle_until: None,
                stats: ServiceStats::default(),
            }),
            wake: tokio::sync::Notify::new(),
            keys,
            clock,
            session,
            snapshot_pub,
            stopped: AtomicBool::new(false),
        });
        // The first snapshot, and every body once.
        let (snaps, first_bodies) = {
            let mut st = inner.state();
            let snaps = st.world.snapshots(BODIES_PER_SNAPSHOT);
            let b: Vec<Body> = st
                .world
                .robot_ids()
                .iter()
                .filter_map(|id| st.world.body(id))
                .collect();
            (snaps, b)
        };
        let mut published = (0, 0);
        for s in snaps {
            published.0 += u64::from(put(&inner.snapshot_pub, &Message::Snapshot(s)).await);
        }
        for b in first_bodies {
            published.1 += u64::from(tell_body(&inner, b).await);
        }
        {
            let mut st = inner.state();
            st.stats.snapshots_published += published.0;
            st.stats.bodies_told += published.1;
        }
        let serve = {
            let inner = inner.clone();
            tokio::spawn(async move {
                while let Ok(query) = queryable.recv_async().await {
                    handle_query(&inner, query).await;
                }
            })
        };
        // An observer that joined late asks on the snapshot key: the whole world.
        let greet = {
            let inner = inner.clone();
            tokio::spawn(async move {
                while let Ok(query) = hello.recv_async().await {
                    let snaps = inner.state().world.full_snapshots(BODIES_PER_SNAPSHOT);
                    for s in snaps {
                        if let Err(e) = capmesh_mesh::reply(&query, &Message::Snapshot(s)).await {
                            tracing::debug!(error = %e, "world: snapshot reply not sent");
                        }
                    }
                }
            })
        };
        // Robots that leave the mesh power down (`World::power_down`). Unbounded: a fleet's
        // tokens all arrive at once when the watch starts, and a full FIFO would stall the
        // session's receiving thread.
        let alive_key = inner.keys.all_alive();
        let alive = within(
            format!("liveliness subscriber {alive_key}"),
            inner
                .session
                .liveliness()
                .declare_subscriber(alive_key.clone())
                .history(true)
                .with(flume::unbounded()),
        )
        .await?;
        let watch = {
            let inner = inner.clone();
            tokio::spawn(async move {
                while let Ok(sample) = alive.recv_async().await {
                    if sample.kind() == zenoh::sample::SampleKind::Delete {
                        let key = sample.key_expr().as_str();
                        if let Some(robot) = inner.keys.robot_of(key) {
                            robot_lost(&inner, robot).await;
                        }
                    }
                }
            })
        };
        let clock = tokio::spawn(run_clock(inner.clone()));
        Ok(WorldService {
            inner,
            tasks: vec![serve, greet, watch, clock],
        })
    }

    /// The world's clock, in simulated seconds.
    pub fn now_s(&self) -> f64 {
        self.inner.state().world.now_s()
    }

    /// The fleet's keys.
    pub fn keys(&self) -> &Keys {
        &self.inner.keys
    }

    /// Lays out a job's site in the world ([`World::add_site`]).
    pub fn add_site(
        &self,
        prefix: &str,
        task: &TaskSpec,
        table_at: [f64; 2],
        place_at: [f64; 2],
    ) -> Site {
        let site = self
            .inner
            .state()
            .world
            .add_site(prefix, task, table_at, place_at);
        self.inner.wake.notify_one();
        site
    }

    /// Serves job sites for injectors in other processes (`capmesh inject --site` against
    /// `capmesh world`): a queryable on [`Keys::world_site`] that takes a
    /// [`Message::LaySite`] (validated: a job with a task), lays the site out where `rules`
    /// draw it for the `n`-th site laid (near the body of the robot the job goes to, when the
    /// world holds it) under the name `<job>#<n>`, and replies a [`Message::SiteLaid`]; and a
    /// [`Message::ClearSite`], which clears that site and replies [`Message::Ack`]. What
    /// does not decode is logged, counted ([`ServiceStats::dropped`]) and not answered.
    pub async fn serve_sites(&mut self, rules: SiteRules) -> Result<(), WorldError> {
        let key = self.inner.keys.world_site();
        let queryable = within(
            format!("queryable {key}"),
            self.inner.session.declare_queryable(key.clone()),
        )
        .await?;
        let inner = self.inner.clone();
        self.tasks.push(tokio::spawn(async move {
            let mut laid = 0u64;
            while let Ok(query) = queryable.recv_async().await {
                handle_site(&inner, &rules, &mut laid, query).await;
            }
        }));
        Ok(())
    }

    /// Runs `f` on the world, under the service's lock (keep it short).
    pub fn with_world<R>(&self, f: impl FnOnce(&mut World) -> R) -> R {
        let r = f(&mut self.inner.state().world);
        self.inner.wake.notify_one();
        r
    }

    /// The counters so far.
    pub fn stats(&self) -> ServiceStats {
        self.inner.state().stats.clone()
    }

    /// Stops serving: actions in progress are answered with an error, the declarations go
    /// and the session is closed.
    pub async fn stop(mut self) {
        self.inner.stopped.store(true, Ordering::SeqCst);
        let tasks = std::mem::take(&mut self.tasks);
        for t in &tasks {
            t.abort();
        }
        // Wait until they are gone: a task mid-publication on another worker thread would
        // otherwise publish on the closed session.
        for t in tasks {
            let _ = tokio::time::timeout(NET_TIMEOUT, t).await;
        }
        let pending = std::mem::take(&mut self.inner.state().pending);
        for (robot, (action_id, query)) in pending {
            let message = {
                let st = self.inner.state();
                Message::Outcome(Outcome {
                    action_id,
                    error: Some(format!("the world stopped before `{robot}`'s action ended")),
                    sim_time_s: st.world.now_s(),
                    seen: Vec::new(),
                    body: st
                        .world
                        .body(&robot)
                        .unwrap_or_else(|| Body::unknown(&robot)),
                    robot,
                })
            };
            reply(query, &message).await;
        }
        if tokio::time::timeout(NET_TIMEOUT, self.inner.session.close())
            .await
            .is_err()
        {
            tracing::warn!("world: closing the session timed out");
        }
    }
}

impl Drop for WorldService {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// Runs a world service until `shutdown` completes (the mini-redis shape), then stops it.
pub async fn run(
    session: Session,
    keys: Keys,
    world: World,
    clock: Clock,
    shutdown: impl Future<Output = ()>,
) -> Result<ServiceStats, WorldError> {
    let service = WorldService::start(session, keys, world, clock).await?;
    shutdown.await;
    let stats = service.stats();
    service.stop().await;
    Ok(stats)
}

/// One request on the world's `site` key (see [`WorldService::serve_sites`]).
async fn handle_site(inner: &Inner, rules: &SiteRules, laid: &mut u64, query: Query) {
    let key = query.key_expr().as_str().to_string();
    let bytes = query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    let answer = match wire::decode(&bytes) {
        Ok(Message::LaySite(lay)) => {
            *laid += 1;
            let n = *laid;
            let prefix = format!("{}#{n}", lay.job.id);
            let laid_out = match (lay.validate(), &lay.job.task) {
                (Ok(()), Some(task)) => {
                    let site = {
                        let mut st = inner.state();
                        let agent_at = lay
                            .near
                            .as_deref()
                            .and_then(|id| st.world.body(id))
                            .map(|b| [b.pose[0], b.pose[1]]);
                        let (table, place) = rules.draw(n, agent_at);
                        let site = st.world.add_site(&prefix, task, table, place);
                        st.stats.sites_laid += 1;
                        site
                    };
                    tracing::info!(site = %prefix, near = ?lay.near, "world: site laid out");
                    SiteLaid {
                        prefix,
                        site: Some(site),
                        error: None,
                    }
                }
                (Err(e), _) => refused(inner, prefix, format!("LaySite: {e}")),
                (Ok(()), None) => refused(inner, prefix, "LaySite: no task".to_string()),
            };
            Message::SiteLaid(laid_out)
        }
        Ok(Message::ClearSite(clear)) => {
            let cleared = inner.state().world.remove_site(&clear.prefix);
            if cleared {
                inner.state().stats.sites_cleared += 1;
                tracing::info!(site = %clear.prefix, "world: site cleared");
            }
            Message::Ack
        }
        Ok(other) => {
            tracing::warn!(key = %key, kind = other.kind(), "world: not a site request, dropped");
            inner.state().stats.dropped += 1;
            return;
        }
        Err(e) => {
            tracing::warn!(key = %key, error = %e, "world: undecodable site request, dropped");
            inner.state().stats.dropped += 1;
            return;
        }
    };
    inner.wake.notify_one();
    reply(query, &answer).await;
}

fn refused(inner: &Inner, prefix: String, error: String) -> SiteLaid {
    tracing::warn!(site = %prefix, %error, "world: site refused");
    inner.state().stats.sites_refused += 1;
    SiteLaid {
        prefix,
        site: None,
        error: Some(error),
    }
}

async fn handle_query(inner: &Inner, query: Query) {
    let key = query.key_expr().as_str().to_string();
    let bytes = query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    let act: Act = match wire::decode(&bytes) {
        Ok(Message::Act(act)) => act,
        Ok(other) => {
            tracing::warn!(key = %key, kind = other.kind(), "world: not an act, dropped");
            inner.state().stats.dropped += 1;
            return;
        }
        Err(e) => {
            tracing::warn!(key = %key, error = %e, "world: undecodable act, dropped");
            inner.state().stats.dropped += 1;
            return;
        }
    };
    let key_robot = inner.keys.robot_of(&key).unwrap_or_default().to_string();
    let mut superseded = None;
    let immediate = {
        let mut st = inner.state();
        st.stats.received += 1;
        let result = if key_robot != act.robot {
            let robot = act.robot.clone();
            Err(Outcome {
                error: Some(format!(
                    "an act for robot `{robot}` was asked on `{key}`, the key of robot `{key_robot}`"
                )),
                sim_time_s: st.world.now_s(),
                seen: Vec::new(),
                body: st.world.body(&robot).unwrap_or_else(|| Body::unknown(&robot)),
                action_id: act.action_id,
                robot,
            })
        } else {
            // A new command supersedes the one in progress (the agent re-planned, e.g. after
            // losing a helper): the old query is answered with its failure.
            if act.command != Command::Report && st.world.is_acting(&act.robot) {
                if let Some(old) = st.world.preempt(&act.robot, act.action_id) {
                    if let Some((_, query)) = st.pending.remove(&act.robot) {
                        superseded = Some((query, old));
                    }
                }
            }
            let started = (act.robot.clone(), act.action_id);
            st.world.submit(act).map(|()| started)
        };
        st.waiting.remove(&key_robot);
        match result {
            Ok((robot, action_id)) => {
                st.stats.started += 1;
                st.pending.insert(robot, (action_id, query));
                None
            }
            Err(outcome) => {
                st.stats.failed_at_once += 1;
                Some((query, outcome))
            }
        }
    };
    inner.wake.notify_one();
    if let Some((query, outcome)) = superseded {
        reply(query, &Message::Outcome(outcome)).await;
    }
    if let Some((query, outcome)) = immediate {
        reply(query, &Message::Outcome(outcome)).await;
    }
}

/// Robot `robot`'s liveliness token went: its body powers down (it stops, what it holds
/// drops beside it), and the query of the action it was doing is answered with why.
async fn robot_lost(inner: &Inner, robot: &str) {
    let (stopped, dropped) = {
        let mut st = inner.state();
        let (outcome, dropped) = st
            .world
            .power_down(robot, "it left the mesh (its liveliness token went)");
        st.waiting.remove(robot);
        let query = st.pending.remove(robot).map(|(_, q)| q);
        (query.zip(outcome), dropped)
    };
    if !dropped.is_empty() {
        tracing::info!(robot, dropped = ?dropped, "world: a robot left the mesh; what it held drops beside it");
    }
    inner.wake.notify_one();
    if let Some((query, outcome)) = stopped {
        reply(query, &Message::Outcome(outcome)).await;
    }
}

/// What one batch of steps produced, to send once the lock is released.
#[derive(Default)]
struct Batch {
    replies: Vec<(Query, Outcome)>,
    bodies: Vec<Body>,
    snapshots: Vec<capmesh_protocol::messages::driver_to_robot::Snapshot>,
}

/// Turns the actions that just ended into replies and bodies, starts the settle pause, adds
/// the bodies whose battery crossed a whole percent and, if `snapshot_wanted` and anything
/// changed, the snapshots.
fn gather(
    st: &mut State,
    ended: Vec<Outcome>,
    settle: Duration,
    snapshot_wanted: bool,
    last_snapshot_s: &mut f64,
) -> Batch {
    let mut batch = Batch::default();
    let mut body_ids: BTreeSet<String> = BTreeSet::new();
    if !ended.is_empty() {
        st.waiting = ended.iter().map(|o| o.robot.clone()).collect();
        st.settle_until = Some(Instant::now() + settle);
        for o in ended {
            // The robot and whatever stands on it.
            let tower = st.world.tower_of(&o.robot);
            body_ids.extend(tower.into_iter().skip_while(|r| r != &o.robot));
            match st.pending.remove(&o.robot) {
                Some((_, q)) => {
                    st.stats.served += 1;
                    batch.replies.push((q, o));
                }
                // Submitted through `with_world`: nobody to answer.
                None => tracing::debug!(robot = %o.robot, "world: an action without a query ended"),
            }
        }
    }
    body_ids.extend(st.world.take_battery_crossings());
    batch.bodies = body_ids.iter().filter_map(|id| st.world.body(id)).collect();
    if snapshot_wanted {
        *last_snapshot_s = st.world.now_s();
        if st.world.has_changes() {
            batch.snapshots = st.world.snapshots(BODIES_PER_SNAPSHOT);
        }
    }
    batch
}

async fn run_clock(inner: Arc<Inner>) {
    let clock = inner.clock.clone();
    let tick = Duration::from_millis(clock.tick_ms.max(1));
    let settle = Duration::from_millis(clock.settle_ms);
    let scaled = clock.time_scale.is_finite() && clock.time_scale > 0.0;
    let every_s = if clock.snapshot_every_s.is_finite() {
        clock.snapshot_every_s.max(0.0)
    } else {
        f64::MAX
    };
    let mut debt_s = 0.0;
    let mut last_snapshot_s = inner.state().world.now_s();
    let mut next_tick = tokio::time::Instant::now() + tick;
    while !inner.stopped.load(Ordering::SeqCst) {
        // Run, or wait?
        let (run, wait) = {
            let mut st = inner.state();
            let now = Instant::now();
            if let Some(until) = st.settle_until {
                if st.waiting.is_empty() || now >= until {
                    st.settle_until = None;
                    st.waiting.clear();
                }
            }
            let wait = st
                .settle_until
                .map_or(tick, |u| u.saturating_duration_since(now).min(tick));
            (st.world.busy() && st.settle_until.is_none(), wait)
        };
        if !run {
            // The clock stands still: show what changed meanwhile (sites, batteries, the
            // last actions' results), then wait for a submission or the settle deadline.
            let batch = gather(
                &mut inner.state(),
                Vec::new(),
                settle,
                true,
                &mut last_snapshot_s,
            );
            publish(&inner, batch).await;
            let _ = tokio::time::timeout(wait, inner.wake.notified()).await;
            debt_s = 0.0;
            next_tick = tokio::time::Instant::now() + tick;
            continue;
        }

        let batch = {
            let mut st = inner.state();
            let dt = st.world.config().dt_s;
            let steps = if scaled {
                debt_s += clock.time_scale * tick.as_secs_f64();
                let n = (debt_s / dt + 1e-9).floor();
                debt_s -= n * dt;
                n as usize
            } else {
                FAST_BATCH_STEPS
            };
            let mut ended = Vec::new();
            let mut snapshot_due = false;
            for _ in 0..steps {
                ended = st.world.step();
                snapshot_due = st.world.now_s() - last_snapshot_s >= every_s - 1e-9;
                if !ended.is_empty() || !st.world.busy() || snapshot_due {
                    break;
                }
            }
            if !ended.is_empty() {
                debt_s = 0.0;
            }
            let wanted = snapshot_due || !st.world.busy();
            gather(&mut st, ended, settle, wanted, &mut last_snapshot_s)
        };
        publish(&inner, batch).await;
        if scaled {
            tokio::time::sleep_until(next_tick).await;
            next_tick += tick;
            let now = tokio::time::Instant::now();
            if next_tick < now {
                next_tick = now + tick;
            }
        } else {
            tokio::task::yield_now().await;
        }
    }
}

async fn publish(inner: &Inner, batch: Batch) {
    if batch.replies.is_empty() && batch.bodies.is_empty() && batch.snapshots.is_empty() {
        return;
    }
    for (query, outcome) in batch.replies {
        reply(query, &Message::Outcome(outcome)).await;
    }
    let mut published = (0u64, 0u64);
    for body in batch.bodies {
        published.0 += u64::from(tell_body(inner, body).await);
    }
    for s in batch.snapshots {
        published.1 += u64::from(put(&inner.snapshot_pub, &Message::Snapshot(s)).await);
    }
    let mut st = inner.state();
    st.stats.bodies_told += published.0;
    st.stats.snapshots_published += published.1;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::WorldConfig;
    use capmesh_mesh::{free_local_port, Topology};
    use capmesh_protocol::messages::robot_to_driver::Command;
    use capmesh_protocol::RobotSpec;

    const DEADLINE: Duration = Duration::from_secs(60);

    async fn open(t: &Topology) -> Session {
        zenoh::open(t.config().unwrap()).await.unwrap()
    }

    /// The paper's scenario (`orchestrator/scenarios/paper.toml`).
    fn paper_scenario() -> capmesh_core::spec::Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../orchestrator/scenarios/paper.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        capmesh_core::spec::parse_scenario(&path, &text).unwrap()
    }

    /// The paper's `M1`, named `id`, its battery full.
    fn spec(id: &str) -> RobotSpec {
        let scenario = paper_scenario();
        let mut r = scenario.robot("M1").unwrap().clone();
        r.id = id.to_string();
        r.battery_pct = 100.0;
        r
    }

    /// An isolated session (it listens on nothing and scouts no one: its queryables answer
    /// its own gets), the keys of fleet `fleet`, and a world of one robot `R1` at `at`.
    async fn isolated_world(fleet: &str, at: [f64; 3]) -> (Session, Keys, World) {
        let session = open(&Topology::Peer {
            listen: Vec::new(),
            connect: Vec::new(),
            multicast: false,
        })
        .await;
        let keys = Keys::new(fleet).unwrap();
        let mut world = World::new(WorldConfig::default());
        world.add_robot(&spec("R1"), at).unwrap();
        (session, keys, world)
    }

    /// One `get`: every decoded reply until the query is over.
    async fn ask(
        session: &Session,
        key: &str,
        payload: Vec<u8>,
        timeout: Duration,
    ) -> Vec<Message> {
        let replies = session
            .get(key)
            .payload(payload)
            .timeout(timeout)
            .await
            .unwrap();
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                out.push(wire::decode(&sample.payload().to_bytes()).unwrap());
            }
        }
        out
    }

    fn act(robot: &str, action_id: u64, command: Command) -> Vec<u8> {
        wire::encode(&Message::Act(Act {
            robot: robot.to_string(),
            action_id,
            command,
        }))
        .unwrap()
    }

    fn outcome(mut replies: Vec<Message>) -> Outcome {
        assert_eq!(replies.len(), 1, "{replies:?}");
        match replies.pop() {
            Some(Message::Outcome(o)) => o,
            other => panic!("not an outcome: {other:?}"),
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_robot_acts_through_the_world_on_the_mesh() {
        let test = async {
            let endpoint = format!("tcp/127.0.0.1:{}", free_local_port().unwrap());
            let router = open(&Topology::Router {
                listen: vec![endpoint.clone()],
            })
            .await;
            let client_of = Topology::Client {
                connect: vec![endpoint],
            };
            let world_session = open(&client_of).await;
            let client = open(&client_of).await;
            let keys = Keys::new("worldtest").unwrap();
            let mut world = World::new(WorldConfig::default());
            world.add_robot(&spec("R1"), [0.0, 0.0, 0.0]).unwrap();
            let service = WorldService::start(world_session, keys.clone(), world, Clock::default())
                .await
                .unwrap();
            // R1's body reports, as R1's addressed queryable takes them.
            let bodies = client
                .declare_queryable(keys.body("R1", WORLD_SENDER))
                .await
                .unwrap();

            // Until the queryable is known to the router, a get has nobody to ask: retry.
            let probe = act("nobody", 1, Command::Detect { component: 0 });
            let mut answered = Vec::new();
            for _ in 0..50 {
                answered = ask(
                    &client,
                    &keys.act("nobody"),
                    probe.clone(),
                    Duration::from_secs(2),
                )
                .await;
                if !answered.is_empty() {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            let o = outcome(answered);
            assert!(o.error.unwrap().contains("no robot `nobody`"));

            // Garbage gets no answer, and the service goes on.
            let none = ask(
                &client,
                &keys.act("R1"),
                b"garbage".to_vec(),
                Duration::from_secs(3),
            )
            .await;
            assert!(none.is_empty(), "{none:?}");
            assert_eq!(service.stats().dropped, 1);

            // An act on another robot's key.
            let mismatched = act("R1", 2, Command::Detect { component: 0 });
            let o =
                outcome(ask(&client, &keys.act("R2"), mismatched, Duration::from_secs(5)).await);
            assert!(o.error.unwrap().contains("the key of robot `R2`"));

            let go = act(
                "R1",
                42,
                Command::MoveTo {
                    goal_units: [3.0, 0.0],
                    within_units: 0.1,
                },
            );
            let o = outcome(ask(&client, &keys.act("R1"), go, Duration::from_secs(30)).await);
            assert_eq!(o.error, None, "{o:?}");
            assert_eq!((o.robot.as_str(), o.action_id), ("R1", 42));
            assert!(
                (o.body.pose[0] - 3.0).hypot(o.body.pose[1]) <= 0.1 + 1e-9,
                "{o:?}"
            );
            assert!(o.sim_time_s > 2.5 && (service.now_s() - o.sim_time_s).abs() < 1e-9);

            // Its body is told to R1 when the action ends.
            loop {
                let query = bodies.recv_async().await.unwrap();
                let bytes = query.payload().map(|p| p.to_bytes().into_owned());
                match wire::decode(&bytes.unwrap_or_default()).unwrap() {
                    Message::Body(b) if b.pose[0] > 2.8 => break,
                    Message::Body(_) => continue,
                    other => panic!("not a body: {other:?}"),
                }
            }
            let stats = service.stats();
            assert_eq!(
                (stats.started, stats.served, stats.failed_at_once),
                (1, 1, 2)
            );
            assert!(stats.snapshots_published >= 1);
            service.stop().await;
            let _ = client.close().await;
            let _ = router.close().await;
        };
        tokio::time::timeout(DEADLINE, test)
            .await
            .expect("the world service test did not finish in time");
    }

    /// One isolated session: sites are laid out near the agent's body, named `<job>#<n>`,
    /// refused with a reason when the job has no task, and cleared.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn sites_are_laid_out_near_the_agent_and_cleared_on_request() {
        use capmesh_protocol::messages::to_world::{ClearSite, LaySite};
        let test = async {
            let (session, keys, world) = isolated_world("sites", [5.0, 5.0, 0.0]).await;
            let mut service =
                WorldService::start(session.clone(), keys.clone(), world, Clock::default())
                    .await
                    .unwrap();
            let rules = SiteRules::default();
            service.serve_sites(rules.clone()).await.unwrap();
            let scenario = paper_scenario();
            let job = scenario
                .jobs
                .iter()
                .find(|j| j.id == "job2")
                .unwrap()
                .clone();
            let ask_site = |m: Message| {
                let session = session.clone();
                let key = keys.world_site();
                async move {
                    ask(
                        &session,
                        &key,
                        wire::encode(&m).unwrap(),
                        Duration::from_secs(5),
                    )
                    .await
                }
            };
            let lay = Message::LaySite(LaySite {
                job: job.clone(),
                near: Some("R1".into()),
            });
            let laid = match ask_site(lay).await.as_slice() {
                [Message::SiteLaid(l)] => l.clone(),
                other => panic!("not one SiteLaid: {other:?}"),
            };
            assert_eq!(
                (laid.prefix.as_str(), laid.error.as_deref()),
                ("job2#1", None)
            );
            let site = laid.site.unwrap();
            let table = site
                .objects
                .iter()
                .find(|o| o.id == "job2#1.table")
                .expect("the site's table");
            let at = [table.attributes.location[0], table.attributes.location[2]];
            assert_eq!(at, rules.draw(1, Some([5.0, 5.0])).0);
            let boxes = site
                .objects
                .iter()
                .filter(|o| o.id.starts_with("job2#1.box"))
                .count();
            assert_eq!(boxes, 4);
            assert!(service.with_world(|w| w.object("job2#1.box1").is_some()));

            // A job without a task: refused, with the reason; the count goes on.
            let mut no_task = job.clone();
            no_task.task = None;
            match ask_site(Message::LaySite(LaySite {
                job: no_task,
                near: None,
            }))
            .await
            .as_slice()
            {
                [Message::SiteLaid(l)] => {
                    assert_eq!(l.prefix, "job2#2");
                    assert!(l.site.is_none());
                    assert!(l.error.as_deref().unwrap().contains("job.task"), "{l:?}");
                }
                other => panic!("not one SiteLaid: {other:?}"),
            }
            // Garbage: not answered.
            let none = ask(
                &session,
                &keys.world_site(),
                b"garbage".to_vec(),
                Duration::from_secs(2),
            )
            .await;
            assert!(none.is_empty(), "{none:?}");

            let clear = Message::ClearSite(ClearSite {
                prefix: "job2#1".into(),
            });
            assert_eq!(ask_site(clear).await, vec![Message::Ack]);
            assert!(service.with_world(|w| w.object("job2#1.box1").is_none()));
            let stats = service.stats();
            assert_eq!(
                (
                    stats.sites_laid,
                    stats.sites_refused,
                    stats.sites_cleared,
                    stats.dropped
                ),
                (1, 1, 1, 1)
            );
            service.stop().await;
        };
        tokio::time::timeout(DEADLINE, test)
            .await
            .expect("the site test did not finish in time");
    }

    /// One isolated session (the queryable answers its own session's gets): the clock paces
    /// simulated time by `time_scale`.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_scaled_clock_paces_simulated_time() {
        let test = async {
            let (session, keys, world) = isolated_world("scaled", [0.0, 0.0, 0.0]).await;
            let clock = Clock {
                time_scale: 20.0,
                ..Clock::default()
            };
            let service = WorldService::start(session.clone(), keys.clone(), world, clock)
                .await
                .unwrap();
            let started = Instant::now();
            let look = act("R1", 1, Command::Detect { component: 0 });
            let o = outcome(ask(&session, &keys.act("R1"), look, Duration::from_secs(10)).await);
            assert_eq!(o.error, None, "{o:?}");
            assert!((o.sim_time_s - 0.5).abs() < 1e-9, "{o:?}");
            let go = act(
                "R1",
                2,
                Command::MoveTo {
                    goal_units: [1.0, 0.0],
                    within_units: 0.05,
                },
            );
            let o = outcome(ask(&session, &keys.act("R1"), go, Duration::from_secs(10)).await);
            assert_eq!(o.error, None, "{o:?}");
            // 0.5 s + about 1 s of simulated time at 20x: at least 70 ms of wall time.
            assert!(o.sim_time_s > 1.4, "{o:?}");
            assert!(
                started.elapsed() >= Duration::from_millis(70),
                "{:?}",
                started.elapsed()
            );
            assert_eq!(service.stats().served, 2);
            service.stop().await;
        };
        tokio::time::timeout(DEADLINE, test)
            .await
            .expect("the scaled clock test did not finish in time");
    }
}
