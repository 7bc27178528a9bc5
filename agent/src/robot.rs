//! One robot on the mesh: its own zenoh session, a state machine (idle, agent, seeking help,
//! helper, busy, low battery) and its handlers. The decisions are the ones of
//! [`capmesh_core::exchange`] and [`capmesh_core::plan`]; the robot only moves their
//! messages.
//!
//! What a robot declares (key expressions from [`capmesh_protocol::keys`]), four entities
//! whatever its neighbourhood ([`Robot::declarations`] counts them):
//! - one queryable on `favor_of(own scope, id)`: Phase 1 requests (an agent asks
//!   `favor(scope)` on every scope of its neighbourhood, so it reaches every robot whose own
//!   scope is among them), answered on that key of its own;
//! - one queryable on `addressed(id)` (`robot/<id>/*/*`) for what is addressed to it, by the
//!   key's kind chunk: `offer/*`, job offers (from operators) and questions about them (what
//!   became of an offer); `rpc/<from>`, what robots say
//!   to each other (acceptances, renewals, releases, leaves, steps to perform, a subcontract
//!   handed over by its own agent), an observer's hello; `body/<from>`, its body's pose and
//!   battery (told by the physics stub or its driver, taken in order);
//! - one publisher on `telemetry(id)`: its status and events, which zenoh sends only when
//!   someone subscribes;
//! - a liveliness token `alive(id)`.
//!
//! Its `decision(id)` is a plain put (an operator always waits for it). While it works in a
//! team it adds what the team needs, counted too and gone with the team: the team graph's
//! subscriber, liveliness subscribers on its agent (a helper) or its helpers (an agent), a
//! subcontract's decision subscriber.
//!
//! # Rooms: a hub with spokes
//! One robot keeps switching roles, so its rooms are built as zenoh's routing `hat` is:
//! `hub` holds what every role shares (the state behind one lock, a helper's membership,
//! the team graph it follows, its body, its voice on the mesh) and the contracts between
//! the roles and this file; each role imports the hub and never another role.
//! Following a job offer, the rooms in the order it meets them:
//! 1. **here**: [`Robot::start`] declares the keys; `handle_offer` takes a `JobOffer` on
//!    `offer(id)` (the `offer` kind of `addressed(id)`) to the agent;
//! 2. **`agent`**: the robot becomes the agent, recruits in Phase 1 (`agent/recruit`, on its
//!    neighbourhood's scopes), answers with the Phase 1 record, then supervises the committed team
//!    (`agent/supervise`) while it works through Phases 2 and 3 (`agent/execute`);
//! 3. **`neighbour`** (every other robot whose own scope was asked): answers the favor, is held, joins
//!    the team on an acceptance or is released;
//! 4. **`helper`** (a member): performs the steps its agent hands it, watches its agent.
//!
//! This file is the switchboard above the roles: it routes every query to its role, and where
//! one role's outcome starts another it calls the next: a neighbour that [`hub::Joined`] a
//! team follows its agent as a helper; a helper whose agent is lost and that is its
//! successor ([`hub::Succession`]) takes the job over as the agent.
//!
//! Every kind of query (favors, offers, rpc) is handled at most `Timing::max_in_flight` at
//! once (each in a task of its own); one more is refused at once ([`shed`]) and counted as
//! `overloaded`, so a burst of requests costs bounded memory and every job offer still gets
//! an answer (a burst of rpc does not take the offers' slots).

mod agent;
mod helper;
mod hub;
mod neighbour;

pub use hub::{RobotConfig, RobotError, RobotStats, Scopes, Timing};

use capmesh_protocol::messages::robot_to_observer::RobotState;
use capmesh_protocol::Message;
use hub::{declare_error, Declared, Hub, Joined};
use std::sync::Arc;
use std::time::Instant;
use zenoh::query::Query;
use zenoh::Session;

/// A running robot. Dropping it does not stop it: call [`Robot::stop`].
pub struct Robot {
    hub: Arc<Hub>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    _token: (zenoh::liveliness::LivelinessToken, Declared),
}

impl Robot {
    /// Declares the robot on `session` and starts its handlers.
    pub async fn start(session: Session, cfg: RobotConfig) -> Result<Robot, RobotError> {
        let hub = Hub::new(session.clone(), cfg).await?;
        let declare = |what: String| declare_error(hub.id(), what);
        let mut tasks = Vec::new();
        let favor_key = hub.keys().favor_of(&hub.cfg().scopes.own, hub.id());
        let favors = session
            .declare_queryable(&favor_key)
            .await
            .map_err(declare(favor_key.clone()))?;
        tasks.push(serve(&hub, favors, |_| Some(Kind::Favor)));
        let addressed_key = hub.keys().addressed(hub.id());
        let addressed = session
            .declare_queryable(&addressed_key)
            .await
            .map_err(declare(addressed_key.clone()))?;
        let keys = hub.keys().clone();
        tasks.push(serve(&hub, addressed, move |key| {
            match keys.addressed_kind(key) {
                Some("offer") => Some(Kind::Offer),
                Some("rpc") => Some(Kind::Rpc),
                Some("body") => Some(Kind::Body),
                _ => None,
            }
        }));
        let alive_key = hub.keys().alive(hub.id());
        let token = session
            .liveliness()
            .declare_token(&alive_key)
            .await
            .map_err(declare(alive_key))?;
        let token = (token, hub.declared());
        hub.publish_status().await;
        Ok(Robot {
            hub,
            tasks,
            _token: token,
        })
    }

    /// How many entities the robot has declared on the mesh right now (queryables, its
    /// publisher, subscribers, liveliness tokens and subscribers): 4 when it is not in a team
    /// (its favor queryable, the queryable of what is addressed to it, its telemetry
    /// publisher, its liveliness token), more while a team it is in works (the team graph's
    /// subscriber, the liveliness subscribers that watch its agent or helpers), counted as
    /// each is declared and undeclared. Its decisions are plain puts and declare nothing.
    pub fn declarations(&self) -> usize {
        self.hub.declarations()
    }

    /// The robot's id.
    pub fn id(&self) -> &str {
        self.hub.id()
    }

    /// The robot's zenoh session (benchmarks declare a raw echo on it to measure the floor).
    pub fn session(&self) -> &Session {
        self.hub.session()
    }

    /// Where it asks and listens.
    pub fn scopes(&self) -> &Scopes {
        &self.hub.cfg().scopes
    }

    /// Its current state.
    pub fn state(&self) -> RobotState {
        let mut s = self.hub.state();
        s.expire(Instant::now());
        s.mode
    }

    /// How many request ids its duplicate filter holds now (at most a fixed capacity): for
    /// memory accounting (`capmesh bench burst`).
    pub fn remembered_requests(&self) -> usize {
        self.hub.state().remembered()
    }

    /// The agent whose team it is in, if any.
    pub fn team_of(&self) -> Option<String> {
        self.hub.state().team_of.clone()
    }

    /// Its counters so far.
    pub fn stats(&self) -> RobotStats {
        let mut stats = self.hub.state().stats.clone();
        stats.dropped = self.hub.drops().counts();
        stats
    }

    /// Sets the battery (the body's driver reports it; tests set it by hand). A helper
    /// whose battery falls to the idle threshold or below leaves its team and tells its
    /// agent.
    pub async fn set_battery(&self, pct: f64) {
        self.hub.set_battery(pct).await;
    }

    /// The graph of the team this robot is in, or of the last team it was in.
    pub fn team_graph(&self) -> Option<capmesh_core::odkg::Canonical> {
        self.hub.team_graph().map(|g| g.lock().odkg.canonical())
    }

    /// Stops the handlers and closes the session (the liveliness token goes with it).
    pub async fn stop(self) {
        for t in &self.tasks {
            t.abort();
        }
        let _ = self.hub.session().close().await;
    }
}

/// What a query asks, by its key: its handler and its own `max_in_flight` slots.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// A Phase 1 request on the robot's own scope.
    Favor,
    /// A job offer (`offer` under `addressed(id)`).
    Offer,
    /// A robot's request or an observer's hello (`rpc` under `addressed(id)`).
    Rpc,
    /// Its body's state, from the physics stub or its driver (`body` under
    /// `addressed(id)`): taken in the order it comes, before the next query.
    Body,
}

impl Kind {
    /// Which of a queryable's `max_in_flight` slots the kind takes; `None` for a body's
    /// report, taken in order in the queryable's own task.
    fn slot(self) -> Option<usize> {
        match self {
            Kind::Favor => Some(0),
            Kind::Offer => Some(1),
            Kind::Rpc => Some(2),
            Kind::Body => None,
        }
    }

    async fn handle(self, hub: Arc<Hub>, query: Query) {
        match self {
            Kind::Favor => neighbour::handle_ask(hub, query).await,
            Kind::Offer => handle_offer(hub, query).await,
            Kind::Rpc => handle_rpc(hub, query).await,
            Kind::Body => take_body(&hub, &query).await,
        }
    }
}

/// Handles every query of `queryable` in a task of its own, so a slow one (a forward, a job
/// offer that runs a whole Phase 1) never holds up the next; `kind_of` tells each query's
/// [`Kind`] from its key (`None`: nothing of the robot's, counted as unexpected). At most
/// `Timing::max_in_flight` of each kind at once, the rest refused at once ([`shed`]). The
/// queryable counts in [`Robot::declarations`] while the task runs.
fn serve(
    hub: &Arc<Hub>,
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<Query>>,
    kind_of: impl Fn(&str) -> Option<Kind> + Send + 'static,
) -> tokio::task::JoinHandle<()> {
    let hub = hub.clone();
    let counted = hub.declared();
    let slots = [(); 3].map(|_| {
        Arc::new(tokio::sync::Semaphore::new(
            hub.timing().max_in_flight.max(1),
        ))
    });
    tokio::spawn(async move {
        let _counted = counted;
        while let Ok(query) = queryable.recv_async().await {
            let Some(kind) = kind_of(query.key_expr().as_str()) else {
                hub.drops()
                    .unexpected_kind(query.key_expr().as_str(), "query");
                continue;
            };
            let Some(slot) = kind.slot() else {
                // In order, before the next query: a body's reports overwrite each other.
                kind.handle(hub.clone(), query).await;
                continue;
            };
            match slots[slot].clone().try_acquire_owned() {
                Ok(slot) => {
                    let work = kind.handle(hub.clone(), query);
                    tokio::spawn(async move {
                        work.await;
                        drop(slot);
                    });
                }
                Err(_) => shed(&hub, query).await,
            }
        }
    })
}

/// A query beyond `max_in_flight`: counted as `overloaded` and answered at once without
/// work: a job offer with a failed record that says so, a favor request with a `Busy`
/// decline, a question about an offer with its answer (a look-up, no work); anything else
/// gets no answer (the query ends).
async fn shed(hub: &Arc<Hub>, query: Query) {
    hub.drops().overloaded(query.key_expr().as_str());
    let Some(message) = hub.decode(&query) else {
        return;
    };
    let answer = match message {
        Message::JobOffer(offer) => {
            // One it already holds is answered as it would be without the load (a refusal
            // would have it re-queued and run twice), unless its Phase 1 is not over.
            if let Some(record) = hub.held_record(&offer) {
                hub.reply(&query, &Message::JobRecord(record)).await;
                return;
            }
            let mut record = agent::refusal(hub, &offer);
            record.reason = Some(format!(
                "{} is overloaded: {} requests in flight",
                hub.id(),
                hub.timing().max_in_flight
            ));
            Message::JobRecord(record)
        }
        Message::WhatBecameOf(question) => Message::OfferFate(hub.fate_of(&question)),
        Message::Ask(routed) => neighbour::decline(
            hub.id(),
            routed.ask.request_id(),
            capmesh_protocol::messages::neighbour_to_agent::DeclineReason::Busy,
        ),
        _ => return,
    };
    hub.reply(&query, &answer).await;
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

/// Its body's state, asked on `body(id, from)` by the physics stub or its driver: the pose
/// and battery taken, nothing answered (the query ends when it is dropped).
async fn take_body(hub: &Arc<Hub>, query: &Query) {
    let key = query.key_expr().as_str();
    match hub.decode(query) {
        Some(Message::Body(body)) if body.robot == hub.id() => {
            hub.take_body(&body);
            hub.set_battery(body.battery_pct).await;
        }
        Some(other) => hub.drops().unexpected(key, &other),
        None => {}
    }
}

/// A job offer on this robot's `offer` key (`offer(id)`, under `addressed(id)`) (an operator's: `capmesh inject`, `capmesh sim`, a dispatcher):
/// the agent's Phase 1, then (in the background) its team's work; an offer it already holds
/// is not started again ([`agent::take_offer`]). A hand-over is not taken here (it comes
/// from the robot's own agent on `rpc`). Whoever may offer may also ask what became of an
/// offer ([`Message::WhatBecameOf`], answered with an [`Message::OfferFate`]: never seen,
/// running, or finished with its final record; a question that is not one is refused in
/// it, saying why).
async fn handle_offer(hub: Arc<Hub>, query: Query) {
    let Some(message) = hub.decode(&query) else {
        return;
    };
    match message {
        Message::JobOffer(offer) if offer.handed_over_by.is_none() => {
            let record = agent::take_offer(&hub, offer).await;
            hub.reply(&query, &Message::JobRecord(record)).await;
        }
        Message::WhatBecameOf(question) => {
            let fate = hub.fate_of(&question);
            hub.reply(&query, &Message::OfferFate(fate)).await;
        }
        other => hub.drops().unexpected(query.key_expr().as_str(), &other),
    }
}

/// Everything asked on this robot's `rpc` keys (`rpc(id, from)`, under `addressed(id)`), each to the room it belongs to; a message
/// that speaks for another robot than the one that asked is dropped ([`Hub::decode_proven`]).
async fn handle_rpc(hub: Arc<Hub>, query: Query) {
    let Some(message) = hub.decode_proven(&query) else {
        return;
    };
    match message {
        // A subcontract handed over by the agent whose team this robot is in (job offers
        // from operators come on the `offer` key, which robots may not ask).
        Message::JobOffer(offer) => {
            let record = if hub.state().handed_over_by_my_agent(&offer) {
                agent::take_offer(&hub, offer).await
            } else {
                let mut record = agent::refusal(&hub, &offer);
                record.reason = Some(format!(
                    "{} takes job offers on {}; on rpc only a subcontract from its own agent",
                    hub.id(),
                    hub.keys().offer(hub.id())
                ));
                hub.drops().refused(query.key_expr().as_str(), "job_offer");
                record
            };
            hub.reply(&query, &Message::JobRecord(record)).await;
        }
        Message::Accept(accept) => {
            if let Some(joined) = neighbour::handle_accept(&hub, &query, accept).await {
                follow_agent(hub, joined);
            }
        }
        Message::Renew(renew) => neighbour::handle_renew(hub, query, renew).await,
        Message::Release(release) => neighbour::handle_release(hub, query, release).await,
        Message::Leave(leave) => {
            hub.helper_left(&leave);
            hub.reply(&query, &Message::Ack).await;
        }
        Message::Perform(perform) => helper::handle_perform(hub, query, perform).await,
        // An observer that joined late (the viewer bridge): the current state.
        Message::Hello => hub.reply(&query, &Message::Status(hub.status())).await,
        other => hub.drops().unexpected(query.key_expr().as_str(), &other),
    }
}

/// A helper that joined a team follows its agent until the membership ends; when the agent
/// is lost and this robot is its successor, it takes the job over as the agent.
fn follow_agent(hub: Arc<Hub>, joined: Joined) {
    tokio::spawn(async move {
        if let Some(succession) = helper::watch_agent(&hub, &joined.agent, joined.token).await {
            agent::take_over(&hub, succession).await;
        }
    });
}
