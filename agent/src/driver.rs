//! The robot's body on real hardware: implement [`Driver`] and [`serve`] puts it on the mesh.
//!
//! A capmesh robot moves its body only through two key expressions (the physics stub serves
//! the same ones in a simulation, `capmesh world` across processes):
//! - `capmesh/<fleet>/robot/<id>/act`: an [`Act`] to perform, answered with an [`Outcome`]
//!   once the action is over;
//! - `capmesh/<fleet>/robot/<id>/body/<id>`: [`Body`] reports (pose, battery, tower, what
//!   it holds), told to the robot's addressed queryable ([`capmesh_mesh::tell`]); the robot
//!   takes its battery from them.
//!
//! Wiring a real robot is writing a [`Driver`]: [`Driver::perform`] does one [`Command`] with
//! the motors and sensors and returns when it is over (what a `Detect` saw, or why it
//! failed), and [`Driver::body`] says where the body is now. [`serve`] does the rest: the
//! queryable and the body reports, decoding and checking every `Act` (one for another robot, or
//! bytes that are not one, never reach the driver), `Report` answered from [`Driver::body`]
//! without a call to `perform`, each action bounded by [`DriverOptions::action_timeout`],
//! the outcome's clock, and the body told after every action and every
//! [`DriverOptions::body_every`] (so a robot that starts after its driver learns its
//! battery). Actions run one at a time, in the order they arrive; a query that comes while
//! one runs waits for it.
//!
//! [`DryRun`] is the example driver: a body without motors or sensors that a Pi can run on
//! a bench (`capmesh-agent --driver dry-run`). Copy it and replace each arm of its `perform`
//! with the hardware's code.
//!
//! ```no_run
//! # async fn wire(session: zenoh::Session, spec: capmesh_protocol::RobotSpec) -> Result<(), capmesh_agent::driver::DriverError> {
//! use capmesh_agent::driver::{serve, DriverOptions, DryRun};
//! use capmesh_protocol::keys::Keys;
//! let keys = Keys::new("capmesh").unwrap();
//! let driver = DryRun::new(&spec, [0.0, 0.0, 0.0]);
//! let body = serve(&session, &keys, &spec.id, driver, DriverOptions::default()).await?;
//! // ... run the robot (capmesh_agent::robot::run) on the same or another session ...
//! body.stop().await;
//! # Ok(()) }
//! ```

use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::driver_to_robot::{Body, Outcome, Seen};
use capmesh_protocol::messages::robot_to_driver::{Act, Command};
use capmesh_protocol::{Domain, Message, RobotSpec};
use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Session;

/// A robot's hardware, as capmesh drives it (see the module documentation).
pub trait Driver: Send + 'static {
    /// The body as it is now: `world_from_robot` pose on the floor (x, z, heading), base
    /// height, the robot's own height, battery, the robot it stands on, what it holds. Called
    /// after every action, for every `Report` and every [`DriverOptions::body_every`]; keep it
    /// cheap (return what the last reading said).
    fn body(&self) -> Body;

    /// Performs `command` (never [`Command::Report`], which [`serve`] answers from
    /// [`Driver::body`]) and returns when it is over: for a `Detect`, the objects seen; for
    /// the other commands, nothing; `Err` with a reason the team can read when it failed
    /// (an obstacle, a missed grasp, a command this hardware cannot do).
    fn perform(
        &mut self,
        command: &Command,
    ) -> impl Future<Output = Result<Vec<Seen>, String>> + Send;
}

/// How [`serve`] runs a driver.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverOptions {
    /// The longest one action may take; past it the action is answered as failed (the agent
    /// waits up to its own `action_timeout_ms`, 120 s by default).
    pub action_timeout: Duration,
    /// The body is published at least this often, even when nothing changed.
    pub body_every: Duration,
}

impl Default for DriverOptions {
    fn default() -> Self {
        Self {
            action_timeout: Duration::from_secs(110),
            body_every: Duration::from_secs(5),
        }
    }
}

/// Why a driver could not be put on the mesh.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    /// Zenoh refused a declaration, or it did not finish within 5 s.
    #[error("driver of robot {robot}: cannot declare {what}: {message}")]
    Declare {
        /// The robot.
        robot: String,
        /// The key expression and what was declared on it.
        what: String,
        /// Zenoh's error.
        message: String,
    },
}

/// What a served driver did so far.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DriverStats {
    /// Actions performed (ok or not), `Report`s excluded.
    pub performed: u64,
    /// Actions that failed (the driver's error, or its timeout).
    pub failed: u64,
    /// `Report`s answered.
    pub reports: u64,
    /// Acts for another robot, answered with an error at once.
    pub misaddressed: u64,
    /// Queries that were not an `Act` (not answered).
    pub dropped: u64,
    /// Body reports told to the robot.
    pub bodies_told: u64,
}

/// A driver on the mesh; [`DriverService::stop`] takes it off.
pub struct DriverService {
    task: tokio::task::JoinHandle<()>,
    stats: Arc<Mutex<DriverStats>>,
}

impl DriverService {
    /// The counters so far.
    pub fn stats(&self) -> DriverStats {
        self.stats.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Stops serving (an action in progress is abandoned; its query gets no answer, and the
    /// agent's own timeout ends it).
    pub async fn stop(self) {
        self.task.abort();
        let _ = self.task.await;
    }
}

const DECLARE_TIMEOUT: Duration = Duration::from_secs(5);

/// Serves `driver` as robot `robot`'s body on `session` (see the module documentation).
pub async fn serve<D: Driver>(
    session: &Session,
    keys: &Keys,
    robot: &str,
    mut driver: D,
    options: DriverOptions,
) -> Result<DriverService, DriverError> {
    let declare_error = |what: String, message: String| DriverError::Declare {
        robot: robot.to_string(),
        what,
        message,
    };
    let act_key = keys.act(robot);
    let queryable =
        match tokio::time::timeout(DECLARE_TIMEOUT, session.declare_queryable(act_key.clone()))
            .await
        {
            Ok(Ok(q)) => q,
            Ok(Err(e)) => return Err(declare_error(format!("queryable {act_key}"), e.to_string())),
            Err(_) => {
                return Err(declare_error(
                    format!("queryable {act_key}"),
                    "timed out".into(),
                ))
            }
        };
    let body_key = keys.body(robot, robot);
    let stats = Arc::new(Mutex::new(DriverStats::default()));
    let count = {
        let stats = stats.clone();
        move |f: &dyn Fn(&mut DriverStats)| f(&mut stats.lock().unwrap_or_else(|p| p.into_inner()))
    };
    let robot = robot.to_string();
    let started = Instant::now();
    let drops = capmesh_mesh::DropCounter::default();
    let session = session.clone();
    let task = tokio::spawn(async move {
        let mut tick = tokio::time::interval(options.body_every.max(Duration::from_millis(10)));
        loop {
            let query = tokio::select! {
                q = queryable.recv_async() => match q {
                    Ok(q) => q,
                    Err(_) => break,
                },
                _ = tick.tick() => {
                    let told = capmesh_mesh::tell(&session, &body_key, &Message::Body(driver.body()), capmesh_mesh::TELL_TIMEOUT).await;
                    if told.is_ok() {
                        count(&|s| s.bodies_told += 1);
                    }
                    continue;
                }
            };
            let key = query.key_expr().as_str().to_string();
            let bytes = query
                .payload()
                .map(|p| p.to_bytes().into_owned())
                .unwrap_or_default();
            let act: Act = match drops.decode(&key, &bytes) {
                Some(Message::Act(act)) => act,
                Some(other) => {
                    drops.unexpected(&key, &other);
                    count(&|s| s.dropped += 1);
                    continue;
                }
                None => {
                    count(&|s| s.dropped += 1);
                    continue;
                }
            };
            let clock_s = |started: Instant| started.elapsed().as_secs_f64();
            let outcome = if act.robot != robot {
                count(&|s| s.misaddressed += 1);
                Outcome {
                    error: Some(format!(
                        "an act for robot `{}` was asked of robot `{robot}`'s driver",
                        act.robot
                    )),
                    sim_time_s: clock_s(started),
                    ..Outcome::failed(Body::unknown(&act.robot), act.action_id, "")
                }
            } else if act.command == Command::Report {
                count(&|s| s.reports += 1);
                Outcome {
                    robot: robot.clone(),
                    action_id: act.action_id,
                    error: None,
                    sim_time_s: clock_s(started),
                    seen: Vec::new(),
                    body: driver.body(),
                }
            } else {
                let result = match tokio::time::timeout(
                    options.action_timeout,
                    driver.perform(&act.command),
                )
                .await
                {
                    Ok(r) => r,
                    Err(_) => Err(format!(
                        "the driver did not finish {:?} within {} ms",
                        act.command,
                        options.action_timeout.as_millis()
                    )),
                };
                let failed = result.is_err();
                count(&|s| {
                    s.performed += 1;
                    s.failed += u64::from(failed);
                });
                let (seen, error) = match result {
                    Ok(seen) => (seen, None),
                    Err(e) => (Vec::new(), Some(e)),
                };
                Outcome {
                    robot: robot.clone(),
                    action_id: act.action_id,
                    error,
                    sim_time_s: clock_s(started),
                    seen,
                    body: driver.body(),
                }
            };
            let is_action = outcome.robot == robot && act.command != Command::Report;
            if let Err(e) = capmesh_mesh::reply(&query, &Message::Outcome(outcome)).await {
                tracing::warn!(robot = %robot, error = %e, "driver: outcome not sent");
            }
            if is_action
                && capmesh_mesh::tell(
                    &session,
                    &body_key,
                    &Message::Body(driver.body()),
                    capmesh_mesh::TELL_TIMEOUT,
                )
                .await
                .is_ok()
            {
                count(&|s| s.bodies_told += 1);
            }
        }
    });
    Ok(DriverService { task, stats })
}

/// The example driver: a body without motors or sensors, for a Pi on a bench (and the
/// template for a real one). It does in real time what a body of the robot's model would
/// (scaled by [`DryRun::time_scale`]) and keeps its state:
/// - `MoveTo`: drives in a straight line at the model's `speed_units_per_s` to within
///   `within_units` of the goal; 0.05% of battery per unit driven. A model without
///   locomotion (speed 0) fails.
/// - `Detect`: with a perception component, sees nothing (no camera): a job that must find
///   boxes fails there, with that reason.
/// - `Grasp` / `Release`: with a manipulation component, takes or lets go of the object
///   (1 s each); no gripper, or nothing held, fails.
/// - `Assemble` / `Detach`: fail (no docking hardware).
pub struct DryRun {
    spec: RobotSpec,
    body: Body,
    /// Wall seconds per simulated second are `1 / time_scale` (1: real time).
    pub time_scale: f64,
}

impl DryRun {
    /// A body of `spec`'s model at `pose` (x, z, heading), battery from the spec.
    pub fn new(spec: &RobotSpec, pose: [f64; 3]) -> Self {
        Self {
            spec: spec.clone(),
            body: Body {
                robot: spec.id.clone(),
                pose,
                base_height_units: 0.0,
                height_units: f64::from(spec.model.height_units),
                battery_pct: spec.battery_pct,
                carried_by: None,
                holding: Vec::new(),
            },
            time_scale: 1.0,
        }
    }

    fn component(&self, index: u32, domain: Domain) -> Result<(), String> {
        match self.spec.model.components.get(index as usize) {
            Some(c) if c.domain == domain => Ok(()),
            Some(c) => Err(format!(
                "component {index} of {} is {}, not {domain}",
                self.spec.id, c.domain
            )),
            None => Err(format!("{} has no component {index}", self.spec.id)),
        }
    }

    async fn take(&self, seconds: f64) {
        let scale = if self.time_scale.is_finite() && self.time_scale > 0.0 {
            self.time_scale
        } else {
            1.0
        };
        let wall = (seconds / scale).clamp(0.0, 3600.0);
        tokio::time::sleep(Duration::from_secs_f64(wall)).await;
    }
}

/// 0.05% of battery per unit driven.
const DRAIN_PCT_PER_UNIT: f64 = 0.05;

impl Driver for DryRun {
    fn body(&self) -> Body {
        self.body.clone()
    }

    async fn perform(&mut self, command: &Command) -> Result<Vec<Seen>, String> {
        tracing::info!(robot = %self.spec.id, ?command, "dry run");
        match command {
            Command::MoveTo {
                goal_units,
                within_units,
            } => {
                let speed = self.spec.model.speed_units_per_s;
                if !(speed.is_finite() && speed > 0.0) {
                    return Err(format!(
                        "{} has no locomotion: it cannot move",
                        self.spec.id
                    ));
                }
                if !(goal_units.iter().all(|v| v.is_finite()) && within_units.is_finite()) {
                    return Err(format!("MoveTo: goal {goal_units:?} is not on the floor"));
                }
                let [x, z, heading] = self.body.pose;
                let (dx, dz) = (goal_units[0] - x, goal_units[1] - z);
                let distance = dx.hypot(dz);
                let drive = (distance - within_units.max(0.0)).max(0.0);
                if drive > 0.0 {
                    self.take(drive / speed).await;
                    let f = drive / distance;
                    self.body.pose = [x + dx * f, z + dz * f, dz.atan2(dx)];
                    self.body.battery_pct =
                        (self.body.battery_pct - drive * DRAIN_PCT_PER_UNIT).max(0.0);
                } else {
                    self.body.pose = [x, z, heading];
                }
                Ok(Vec::new())
            }
            Command::Detect { component } => {
                self.component(*component, Domain::Perception)?;
                self.take(0.5).await;
                Ok(Vec::new())
            }
            Command::Grasp { component, object } => {
                self.component(*component, Domain::Manipulation)?;
                if self.body.holding.iter().any(|(c, _)| c == component) {
                    return Err(format!("component {component} already holds something"));
                }
                self.take(1.0).await;
                self.body.holding.push((*component, object.clone()));
                Ok(Vec::new())
            }
            Command::Release { component, .. } => {
                self.component(*component, Domain::Manipulation)?;
                let before = self.body.holding.len();
                self.body.holding.retain(|(c, _)| c != component);
                if self.body.holding.len() == before {
                    return Err(format!("component {component} holds nothing"));
                }
                self.take(1.0).await;
                Ok(Vec::new())
            }
            Command::Assemble { .. } | Command::Detach => Err(format!(
                "{}'s dry-run body has no docking hardware",
                self.spec.id
            )),
            Command::Report => Ok(Vec::new()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use capmesh_mesh::Topology;

    async fn ask(session: &Session, keys: &Keys, robot: &str, payload: Vec<u8>) -> Vec<Message> {
        let replies = session
            .get(keys.act(robot))
            .payload(payload)
            .timeout(Duration::from_secs(10))
            .await
            .unwrap();
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                out.push(capmesh_protocol::decode(&sample.payload().to_bytes()).unwrap());
            }
        }
        out
    }

    fn act(robot: &str, action_id: u64, command: Command) -> Vec<u8> {
        capmesh_protocol::encode(&Message::Act(Act {
            robot: robot.into(),
            action_id,
            command,
        }))
        .unwrap()
    }

    fn outcome(replies: Vec<Message>) -> Outcome {
        match replies.as_slice() {
            [Message::Outcome(o)] => o.clone(),
            other => panic!("not one outcome: {other:?}"),
        }
    }

    /// The dry-run driver on an isolated session: Report, a move (pose, battery, the body
    /// published), a grasp and release, and what it refuses, each answered on `act`.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_driver_serves_the_act_key_and_publishes_the_body() {
        let test = async {
            let session = zenoh::open(
                Topology::Peer {
                    listen: Vec::new(),
                    connect: Vec::new(),
                    multicast: false,
                }
                .config()
                .unwrap(),
            )
            .await
            .unwrap();
            let keys = Keys::new("drivertest").unwrap();
            let path =
                std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/robots/S1.toml");
            let spec = crate::spec::load_robot(&path).unwrap();
            let mut driver = DryRun::new(&spec, [1.0, 1.0, 0.0]);
            driver.time_scale = 20.0;
            // S1's body reports, as S1's addressed queryable takes them.
            let bodies = session
                .declare_queryable(keys.body("S1", "S1"))
                .await
                .unwrap();
            let service = serve(&session, &keys, "S1", driver, DriverOptions::default())
                .await
                .unwrap();

            let o = outcome(ask(&session, &keys, "S1", act("S1", 1, Command::Report)).await);
            assert_eq!((o.error.as_deref(), o.body.pose), (None, [1.0, 1.0, 0.0]));
            assert_eq!((o.robot.as_str(), o.action_id), ("S1", 1));

            let go = Command::MoveTo {
                goal_units: [4.0, 5.0],
                within_units: 0.5,
            };
            let o = outcome(ask(&session, &keys, "S1", act("S1", 2, go)).await);
            assert_eq!(o.error, None, "{o:?}");
            let left = (4.0 - o.body.pose[0]).hypot(5.0 - o.body.pose[1]);
            assert!((left - 0.5).abs() < 1e-9, "{o:?}");
            assert!((o.body.battery_pct - (100.0 - 4.5 * DRAIN_PCT_PER_UNIT)).abs() < 1e-9);
            // The body after the move is published (the first publication is the tick's at
            // start).
            let moved = loop {
                let query = tokio::time::timeout(Duration::from_secs(5), bodies.recv_async())
                    .await
                    .expect("a body report")
                    .unwrap();
                let bytes = query.payload().map(|p| p.to_bytes().into_owned());
                match capmesh_protocol::decode(&bytes.unwrap_or_default()).unwrap() {
                    Message::Body(b) if b.pose[0] > 1.0 => break b,
                    Message::Body(_) => continue,
                    other => panic!("not a body: {other:?}"),
                }
            };
            assert_eq!(moved, o.body);

            // S1: perception 0, manipulation 1, locomotion 2.
            let grasp = Command::Grasp {
                component: 1,
                object: "job2#1.box1".into(),
            };
            let o = outcome(ask(&session, &keys, "S1", act("S1", 3, grasp)).await);
            assert_eq!(
                o.body.holding,
                vec![(1, "job2#1.box1".to_string())],
                "{o:?}"
            );
            let wrong = Command::Grasp {
                component: 0,
                object: "x".into(),
            };
            let o = outcome(ask(&session, &keys, "S1", act("S1", 4, wrong)).await);
            assert!(o.error.unwrap().contains("is perception, not manipulation"));
            let release = Command::Release {
                component: 1,
                onto: "job2#1.place".into(),
            };
            let o = outcome(ask(&session, &keys, "S1", act("S1", 5, release)).await);
            assert_eq!((o.error, o.body.holding.len()), (None, 0));
            let o = outcome(ask(&session, &keys, "S1", act("S1", 6, Command::Detach)).await);
            assert!(o.error.unwrap().contains("no docking hardware"));

            // Another robot's act on this key, and garbage.
            let o = outcome(ask(&session, &keys, "S1", act("S2", 7, Command::Report)).await);
            assert!(o.error.unwrap().contains("asked of robot `S1`'s driver"));
            assert!(ask(&session, &keys, "S1", b"garbage".to_vec())
                .await
                .is_empty());

            let stats = service.stats();
            assert_eq!(
                (
                    stats.performed,
                    stats.failed,
                    stats.reports,
                    stats.misaddressed,
                    stats.dropped
                ),
                (5, 2, 1, 1, 1)
            );
            assert!(stats.bodies_told >= 5, "{stats:?}");
            service.stop().await;
            let _ = session.close().await;
        };
        tokio::time::timeout(Duration::from_secs(60), test)
            .await
            .expect("the driver test did not finish in time");
    }
}
