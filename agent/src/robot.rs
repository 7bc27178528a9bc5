//! One robot on the mesh: its own zenoh session, a state machine (idle, agent, seeking help,
//! helper, busy, low battery) and its handlers. The decisions are the ones of
//! [`capmesh_core::exchange`] and [`capmesh_core::plan`]; the robot only moves their
//! messages.
//!
//! What a robot declares (key expressions from [`capmesh_protocol::keys`]):
//! - a queryable on `favor_of(scope, id)` for every scope it listens to: Phase 1 requests
//!   (asked on `favor(scope)`, every listener's key), answered on that key of its own;
//! - a queryable on `offer(id)`: job offers (from operators);
//! - a queryable on `rpc(id)`: what robots say to each other (acceptances, renewals,
//!   releases, leaves, steps to perform, a subcontract handed over by its own agent), an
//!   observer's hello;
//! - a subscriber on `body(id)`: its body's pose and battery;
//! - a liveliness token `alive(id)`, and publications on `status(id)`, `decision(id)` and
//!   `event(id)`.
//!
//! # Following a job offer, room by room
//! 1. **Here**: [`Robot::start`] declares the keys; `handle_offer` takes a `JobOffer` on
//!    `offer(id)`.
//! 2. **`recruit`** (the agent's Phase 1): the robot, if idle, becomes the agent
//!    (`take_offer`) and recruits a team with the one recruiting routine (`recruit`: its
//!    rules, rounds budget, contended retry with backoff, the expanding ring for Method 1,
//!    acceptances, are documented there). Each round is a `get` on the agent's own scope;
//!    the record of Phase 1 is the offer's reply and goes out on `decision(id)`.
//! 3. **`neighbour`** (every other robot on that scope): answers with a grant or
//!    configuration (and is then *held*), or declines, or forwards a Method 1 request it
//!    cannot help with; takes the acceptance into the team, or the release out of it.
//! 4. **`team`** (the agent, after the commit): supervises the team's work, replaces a
//!    lost helper with the same recruiting routine, releases the helpers and publishes the
//!    final record; a subcontract is handed over to the helper instead.
//! 5. **`execute`** (Phases 2 and 3): with a site, plans and runs every lane through the
//!    members' bodies, sharing the team's graph (`graph`); without one (Phase 1 studies),
//!    work is a wait of `work_ms`.
//!
//! `state` holds what every room shares: the configuration, the state behind its lock,
//! and the robot's voice on the mesh (status, events, records, its `rpc` and scope calls).
//!
//! Every queryable handles at most `Timing::max_in_flight` queries at once (each in a task
//! of its own); one more is refused at once ([`shed`]) and counted as `overloaded`, so a
//! burst of requests costs bounded memory and every job offer still gets an answer.

mod execute;
mod graph;
mod neighbour;
mod recruit;
mod state;
mod team;

pub use state::{RobotConfig, RobotError, RobotStats, Scopes, Timing};

use capmesh_protocol::messages::robot_to_observer::RobotState;
use capmesh_protocol::Message;
use state::{declare_error, Inner};
use std::sync::Arc;
use std::time::Instant;
use zenoh::query::Query;
use zenoh::Session;

/// A running robot. Dropping it does not stop it: call [`Robot::stop`].
pub struct Robot {
    inner: Arc<Inner>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Robot {
    /// Declares the robot on `session` and starts its handlers.
    pub async fn start(session: Session, cfg: RobotConfig) -> Result<Robot, RobotError> {
        let inner = Inner::declare(session.clone(), cfg).await?;
        let declare = |what: String| declare_error(inner.id(), what);
        let mut tasks = Vec::new();
        for scope in inner.cfg().scopes.listen.clone() {
            let key = inner.keys().favor_of(&scope, inner.id());
            let queryable = session
                .declare_queryable(&key)
                .await
                .map_err(declare(key.clone()))?;
            tasks.push(serve(&inner, queryable, neighbour::handle_ask));
        }
        let rpc_key = inner.keys().rpc_of(inner.id());
        let rpc = session
            .declare_queryable(&rpc_key)
            .await
            .map_err(declare(rpc_key.clone()))?;
        tasks.push(serve(&inner, rpc, handle_rpc));
        let offer_key = inner.keys().offer(inner.id());
        let offers = session
            .declare_queryable(&offer_key)
            .await
            .map_err(declare(offer_key.clone()))?;
        tasks.push(serve(&inner, offers, handle_offer));
        let body_key = inner.keys().body(inner.id());
        let bodies = session
            .declare_subscriber(&body_key)
            .await
            .map_err(declare(body_key))?;
        let body_inner = inner.clone();
        tasks.push(tokio::spawn(async move {
            while let Ok(sample) = bodies.recv_async().await {
                let key = sample.key_expr().as_str().to_string();
                match body_inner
                    .drops()
                    .decode(&key, &sample.payload().to_bytes())
                {
                    Some(Message::Body(body)) if body.robot == body_inner.id() => {
                        body_inner.take_body(&body);
                        body_inner.set_battery(body.battery_pct).await;
                    }
                    Some(other) => body_inner.drops().unexpected(&key, &other),
                    None => {}
                }
            }
        }));
        let alive_key = inner.keys().alive(inner.id());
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
        self.inner.session()
    }

    /// Where it asks and listens.
    pub fn scopes(&self) -> &Scopes {
        &self.inner.cfg().scopes
    }

    /// Its current state.
    pub fn state(&self) -> RobotState {
        let mut s = self.inner.state();
        s.expire(Instant::now());
        s.mode
    }

    /// How many request ids its duplicate filter holds now (at most a fixed capacity): for
    /// memory accounting (`capmesh bench burst`).
    pub fn remembered_requests(&self) -> usize {
        self.inner.state().remembered()
    }

    /// The agent whose team it is in, if any.
    pub fn team_of(&self) -> Option<String> {
        self.inner.state().team_of.clone()
    }

    /// Its counters so far.
    pub fn stats(&self) -> RobotStats {
        let mut stats = self.inner.state().stats.clone();
        stats.dropped = self.inner.drops().counts();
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
        let _ = self.inner.session().close().await;
    }
}

/// Handles every query of `queryable` in a task of its own, so a slow one (a forward, a job
/// offer that runs a whole Phase 1) never holds up the next; at most
/// `Timing::max_in_flight` at once, the rest refused at once ([`shed`]).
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
    let slots = Arc::new(tokio::sync::Semaphore::new(
        inner.timing().max_in_flight.max(1),
    ));
    tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            match slots.clone().try_acquire_owned() {
                Ok(slot) => {
                    let work = handler(inner.clone(), query);
                    tokio::spawn(async move {
                        work.await;
                        drop(slot);
                    });
                }
                Err(_) => shed(&inner, query).await,
            }
        }
    })
}

/// A query beyond `max_in_flight`: counted as `overloaded` and answered at once without
/// work: a job offer with a failed record that says so, a favor request with a `Busy`
/// decline; anything else gets no answer (the query ends).
async fn shed(inner: &Arc<Inner>, query: Query) {
    inner.drops().overloaded(query.key_expr().as_str());
    let Some(message) = inner.decode(&query) else {
        return;
    };
    let answer = match message {
        Message::JobOffer(offer) => {
            let mut record = recruit::refusal(inner, &offer);
            record.reason = Some(format!(
                "{} is overloaded: {} requests in flight",
                inner.id(),
                inner.timing().max_in_flight
            ));
            Message::JobRecord(record)
        }
        Message::Ask(routed) => neighbour::decline(
            inner.id(),
            routed.ask.request_id(),
            capmesh_protocol::messages::neighbour_to_agent::DeclineReason::Busy,
        ),
        _ => return,
    };
    inner.reply(&query, &answer).await;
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

/// True when `offer` is a subcontract handed over by the agent whose team this robot is in,
/// under this robot's token in that team.
fn handed_over_by_my_agent(
    inner: &Inner,
    offer: &capmesh_protocol::messages::to_robot::JobOffer,
) -> bool {
    let s = inner.state();
    offer
        .handed_over_by
        .as_ref()
        .is_some_and(|h| s.member_of(&h.agent, h.token))
}

/// A job offer on this robot's `offer` key (an operator's: `capmesh inject`, `capmesh sim`):
/// the agent's Phase 1, then (in the background) its team's work. A hand-over is not taken
/// here (it comes from the robot's own agent on `rpc`).
async fn handle_offer(inner: Arc<Inner>, query: Query) {
    let Some(message) = inner.decode(&query) else {
        return;
    };
    match message {
        Message::JobOffer(offer) if offer.handed_over_by.is_none() => {
            let record = recruit::take_offer(&inner, offer).await;
            inner.reply(&query, &Message::JobRecord(record)).await;
        }
        other => inner.drops().unexpected(query.key_expr().as_str(), &other),
    }
}

/// Everything asked on this robot's `rpc` key, each to the room it belongs to; a message
/// that speaks for another robot than the one that asked is dropped ([`Inner::decode_proven`]).
async fn handle_rpc(inner: Arc<Inner>, query: Query) {
    let Some(message) = inner.decode_proven(&query) else {
        return;
    };
    match message {
        // A subcontract handed over by the agent whose team this robot is in (job offers
        // from operators come on the `offer` key, which robots may not ask).
        Message::JobOffer(offer) => {
            let record = if handed_over_by_my_agent(&inner, &offer) {
                recruit::take_offer(&inner, offer).await
            } else {
                let mut record = recruit::refusal(&inner, &offer);
                record.reason = Some(format!(
                    "{} takes job offers on {}; on rpc only a subcontract from its own agent",
                    inner.id(),
                    inner.keys().offer(inner.id())
                ));
                inner
                    .drops()
                    .refused(query.key_expr().as_str(), "job_offer");
                record
            };
            inner.reply(&query, &Message::JobRecord(record)).await;
        }
        Message::Accept(accept) => neighbour::handle_accept(inner, query, accept).await,
        Message::Renew(renew) => neighbour::handle_renew(inner, query, renew).await,
        Message::Release(release) => neighbour::handle_release(inner, query, release).await,
        Message::Leave(leave) => {
            team::helper_left(&inner, &leave);
            inner.reply(&query, &Message::Ack).await;
        }
        Message::Perform(perform) => execute::handle_perform(inner, query, perform).await,
        // An observer that joined late (the viewer bridge): the current state.
        Message::Hello => inner.reply(&query, &Message::Status(inner.status())).await,
        other => inner.drops().unexpected(query.key_expr().as_str(), &other),
    }
}
