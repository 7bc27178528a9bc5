//! A fleet in one process: an embedded zenoh router (or a peer mesh), one zenoh session per
//! robot, and an operator's [`Client`] to offer jobs and watch. Used by `capmesh sim`,
//! `capmesh fleet`, `capmesh bench` and by the end-to-end tests, so all of them run the same
//! mesh.

use anyhow::{anyhow, Context, Result};
use capmesh_agent::robot::{Robot, RobotConfig, Scopes, Timing};
use capmesh_agent::DecideOptions;
use capmesh_client::Client;
use capmesh_mesh::secure::{FleetDir, SecureLink};
use capmesh_mesh::{self as mesh, Topology};
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::robot_to_observer::JobRecord;
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::{JobSpec, Method, RobotSpec};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use zenoh::Session;

/// One robot to start: its description, where it asks and listens, its pose.
#[derive(Debug, Clone)]
pub struct Member {
    /// The robot.
    pub spec: RobotSpec,
    /// Its neighbourhood.
    pub scopes: Scopes,
    /// `world_from_robot`: x, y (units), heading (rad).
    pub pose: [f64; 3],
}

/// How the sessions connect.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Mesh {
    /// Every robot a client of a router embedded in this process (large fleets).
    EmbeddedRouter,
    /// Every robot a client of a router elsewhere (`zenohd`), at these endpoints: `capmesh
    /// fleet`, a fleet spread over processes and hosts.
    Router(Vec<String>),
    /// Every robot a peer, each connected to every other by explicit endpoints (small
    /// fleets; zenoh peers do not route for each other).
    Peers,
}

/// Fleet-wide settings.
#[derive(Debug, Clone)]
pub struct FleetOptions {
    /// The fleet's name in key expressions.
    pub name: String,
    /// Protocol timing for every robot.
    pub timing: Timing,
    /// Decision knobs for every robot.
    pub options: DecideOptions,
    /// Topology.
    pub mesh: Mesh,
    /// How many sessions open at once while the fleet starts.
    pub open_concurrency: usize,
    /// Mutual TLS and access control with the certificates of this fleet directory
    /// (`capmesh certs`; it must hold every robot, `operator`, `viewer`, `world` and, for
    /// the embedded router, `router`): every endpoint is `quic/`, every session its own
    /// identity. `None`: plain TCP, no rules.
    pub secure: Option<std::path::PathBuf>,
    /// Whether [`Fleet::start`] waits until its client sees every robot's liveliness token
    /// (up to [`VISIBLE_TIMEOUT`], then fails). `capmesh fleet`, which only hosts robots for
    /// an injector elsewhere (that checks liveliness itself), does not wait: on a saturated
    /// router mesh the wait is what would fail.
    pub wait_until_visible: bool,
}

impl Default for FleetOptions {
    fn default() -> Self {
        Self {
            name: "capmesh".into(),
            timing: Timing::default(),
            options: DecideOptions::default(),
            mesh: Mesh::EmbeddedRouter,
            open_concurrency: 32,
            secure: None,
            wait_until_visible: true,
        }
    }
}

/// A running fleet.
pub struct Fleet {
    keys: Keys,
    router: Option<Session>,
    operator: Client,
    robots: BTreeMap<String, Robot>,
    next_offer: AtomicU64,
    offer_timeout: Duration,
    /// How one more session (the physics stub, the viewer bridge) joins this mesh.
    observer: Topology,
    /// The fleet directory of a secure fleet.
    secure: Option<FleetDir>,
}

/// The identity of the session that offers jobs in a secure fleet.
pub const OPERATOR: &str = "operator";
/// The identity of the viewer bridge in a secure fleet.
pub const VIEWER: &str = "viewer";
/// The identity of the physics stub in a secure fleet.
pub const WORLD: &str = "world";
/// The identity of the dispatcher (`capmesh dispatch`) in a secure fleet.
pub const DISPATCHER: &str = "dispatcher";
/// The identity of the embedded router in a secure fleet.
pub const ROUTER: &str = "router";

/// How long [`Fleet::start`] waits, once its robots are started, for the fleet's client to
/// see every robot's liveliness token.
pub const VISIBLE_TIMEOUT: Duration = Duration::from_secs(30);

/// Opens a session of `topology`; in a secure fleet as `name` (its certificate, the rules).
async fn open(topology: &Topology, secure: Option<&FleetDir>, name: &str) -> Result<Session> {
    let mut config = topology.config()?;
    if let Some(fleet) = secure {
        fleet.apply(&mut config, name, SecureLink::default())?;
    }
    zenoh::open(config)
        .await
        .map_err(|e| anyhow!("cannot open a zenoh session as {name}: {e}"))
}

impl Fleet {
    /// Starts the mesh and every robot; returns once the fleet's client sees every robot's
    /// liveliness token (so that an offer to any of them is routed), or fails naming the
    /// robots it does not see after [`VISIBLE_TIMEOUT`] (unless
    /// [`FleetOptions::wait_until_visible`] is off).
    pub async fn start(members: Vec<Member>, opts: &FleetOptions) -> Result<Fleet> {
        Self::start_with_progress(members, opts, |_| {}).await
    }

    /// [`Fleet::start`], calling `opened(n)` each time another `n` robots are on the mesh
    /// (for a progress bar).
    pub async fn start_with_progress(
        members: Vec<Member>,
        opts: &FleetOptions,
        opened: impl Fn(usize),
    ) -> Result<Fleet> {
        let keys = Keys::new(&opts.name).map_err(|e| anyhow!("fleet name: {e}"))?;
        let secure = match &opts.secure {
            Some(dir) => Some(FleetDir::open(dir)?),
            None => None,
        };
        // A secure fleet links over QUIC (see `SecureLink` for why not TLS over TCP).
        let link = SecureLink::default();
        let proto = if secure.is_some() {
            link.scheme()
        } else {
            "tcp"
        };
        let free_port = || {
            if secure.is_some() {
                mesh::free_local_udp_port()
            } else {
                mesh::free_local_port()
            }
        };
        let (router, topologies, client_topology, observer) = match &opts.mesh {
            Mesh::Router(endpoints) => {
                if endpoints.is_empty() {
                    return Err(anyhow!("a fleet of a router needs the router's endpoint"));
                }
                let client = Topology::Client {
                    connect: endpoints.clone(),
                };
                (
                    None,
                    vec![client.clone(); members.len()],
                    client.clone(),
                    client,
                )
            }
            Mesh::EmbeddedRouter => {
                let port = free_port()?;
                let endpoint = format!("{proto}/127.0.0.1:{port}");
                let router = open(
                    &Topology::Router {
                        listen: vec![endpoint.clone()],
                    },
                    secure.as_ref(),
                    ROUTER,
                )
                .await
                .context("embedded router")?;
                let client = Topology::Client {
                    connect: vec![endpoint],
                };
                let observer = client.clone();
                (
                    Some(router),
                    vec![client.clone(); members.len()],
                    client,
                    observer,
                )
            }
            Mesh::Peers => {
                let ports = (0..=members.len())
                    .map(|_| free_port())
                    .collect::<std::io::Result<Vec<u16>>>()?;
                let endpoint = |p: u16| format!("{proto}/127.0.0.1:{p}");
                let peer = |i: usize| Topology::Peer {
                    listen: vec![endpoint(ports[i])],
                    connect: ports[..i].iter().map(|&p| endpoint(p)).collect(),
                    multicast: false,
                };
                let topologies = (1..=members.len()).map(peer).collect();
                let observer = Topology::Peer {
                    listen: Vec::new(),
                    connect: ports.iter().map(|&p| endpoint(p)).collect(),
                    multicast: false,
                };
                (None, topologies, peer(0), observer)
            }
        };
        let session = open(&client_topology, secure.as_ref(), OPERATOR)
            .await
            .context("fleet client")?;
        let operator = Client::new(session, keys.clone())
            .await
            .context("fleet client")?;
        let mut robots = BTreeMap::new();
        let mut pending = members.into_iter().zip(topologies).collect::<Vec<_>>();
        pending.reverse();
        while !pending.is_empty() {
            let mut batch = tokio::task::JoinSet::new();
            for _ in 0..opts.open_concurrency.max(1) {
                let Some((member, topology)) = pending.pop() else {
                    break;
                };
                let cfg = RobotConfig {
                    keys: keys.clone(),
                    spec: member.spec,
                    scopes: member.scopes,
                    pose: member.pose,
                    timing: opts.timing.clone(),
                    options: opts.options.clone(),
                };
                let secure = secure.clone();
                batch.spawn(async move {
                    let id = cfg.spec.id.clone();
                    let session = open(&topology, secure.as_ref(), &id)
                        .await
                        .with_context(|| format!("robot {id}"))?;
                    let robot = Robot::start(session, cfg).await?;
                    anyhow::Ok(robot)
                });
            }
            while let Some(joined) = batch.join_next().await {
                let robot = joined.map_err(|e| anyhow!("robot task: {e}"))??;
                robots.insert(robot.id().to_string(), robot);
                opened(1);
            }
        }
        // Every robot declares its liveliness token after its queryables, on the same session
        // (`Robot::start`): once the client sees a robot's token, the router knows where to
        // route an offer to it (this replaced a fixed 200 ms pause; an offer that still
        // reaches nobody is asked again, `offer`).
        if opts.wait_until_visible {
            let ids: std::collections::BTreeSet<String> = robots.keys().cloned().collect();
            let waited = operator
                .presence()
                .wait_until_live(&ids, VISIBLE_TIMEOUT)
                .await;
            if let Err(missing) = waited {
                let shown: Vec<&str> = missing.iter().take(5).map(|s| s.as_str()).collect();
                return Err(anyhow!(
                    "{} of {} robot(s) not seen by the fleet's client {} s after they started \
                     (their liveliness tokens: {}{})",
                    missing.len(),
                    ids.len(),
                    VISIBLE_TIMEOUT.as_secs(),
                    shown.join(", "),
                    if missing.len() > shown.len() {
                        ", ..."
                    } else {
                        ""
                    }
                ));
            }
        }
        Ok(Fleet {
            keys,
            router,
            operator,
            robots,
            next_offer: AtomicU64::new(1),
            offer_timeout: Duration::from_secs(30),
            observer,
            secure,
        })
    }

    /// The fleet's key expressions.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// The session that offers jobs and watches (not a robot): [`Fleet::operator`]'s.
    pub fn client(&self) -> &Session {
        self.operator.session()
    }

    /// The operator's client that offers jobs and watches (not a robot).
    pub fn operator(&self) -> &Client {
        &self.operator
    }

    /// A running robot.
    pub fn robot(&self, id: &str) -> Option<&Robot> {
        self.robots.get(id)
    }

    /// Every running robot, by id.
    pub fn robots(&self) -> &BTreeMap<String, Robot> {
        &self.robots
    }

    /// Offers a job to `agent` and waits for its Phase 1 outcome.
    pub async fn offer(&self, job: &JobSpec, agent: &str, method: Method) -> Result<JobRecord> {
        self.offer_with(job, agent, method, false).await
    }

    /// [`Fleet::offer`], with or without Method 1's chained favor (capmesh's extension).
    pub async fn offer_with(
        &self,
        job: &JobSpec,
        agent: &str,
        method: Method,
        chain: bool,
    ) -> Result<JobRecord> {
        let mut job_offer = JobOffer::new(0, job.clone(), method);
        job_offer.chain = chain;
        self.offer_job(agent, job_offer).await
    }

    /// Offers `job_offer` (its id replaced by the fleet's next) to `agent` and waits for its
    /// Phase 1 outcome.
    pub async fn offer_job(&self, agent: &str, mut job_offer: JobOffer) -> Result<JobRecord> {
        job_offer.offer_id = self.next_offer_id();
        self.offer_exactly(agent, &job_offer).await
    }

    /// A fresh offer id of this fleet.
    pub fn next_offer_id(&self) -> u64 {
        self.next_offer.fetch_add(1, Ordering::Relaxed)
    }

    /// Offers `job_offer` as it is (its id kept) to `agent` and waits for its Phase 1
    /// outcome.
    pub async fn offer_exactly(&self, agent: &str, job_offer: &JobOffer) -> Result<JobRecord> {
        Ok(self
            .operator
            .offer(agent, job_offer, self.offer_timeout)
            .await?)
    }

    /// Where another process connects to reach this mesh (`capmesh viz --connect ...`).
    pub fn endpoints(&self) -> Vec<String> {
        match &self.observer {
            Topology::Client { connect } | Topology::Peer { connect, .. } => connect.clone(),
            _ => Vec::new(),
        }
    }

    /// Opens one more session on this fleet's mesh (not a robot), as an operator in a
    /// secure fleet.
    pub async fn open_session(&self) -> Result<Session> {
        self.open_session_as(OPERATOR).await
    }

    /// Opens one more session on this fleet's mesh (not a robot): in a secure fleet as
    /// `name` of its fleet directory ([`WORLD`] for the physics stub, [`VIEWER`] for the
    /// viewer bridge, a robot's id to speak as that robot).
    pub async fn open_session_as(&self, name: &str) -> Result<Session> {
        open(&self.observer, self.secure.as_ref(), name).await
    }

    /// The fleet directory of a secure fleet.
    pub fn secure(&self) -> Option<&FleetDir> {
        self.secure.as_ref()
    }

    /// Stops one robot: its session closes and its liveliness token vanishes.
    pub async fn kill(&mut self, id: &str) -> bool {
        match self.robots.remove(id) {
            Some(robot) => {
                robot.stop().await;
                true
            }
            None => false,
        }
    }

    /// Stops every robot, the client and the router.
    pub async fn stop(self) {
        for (_, robot) in self.robots {
            robot.stop().await;
        }
        self.operator.close(Duration::from_secs(10)).await;
        if let Some(router) = self.router {
            let _ = router.close().await;
        }
    }
}
