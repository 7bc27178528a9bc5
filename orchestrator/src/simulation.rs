//! A whole simulation in one process: the fleet ([`crate::fleet`]), the physics stub on its
//! own mesh session ([`capmesh_world`]) with every robot's body in it, and jobs run from
//! injection to done. `capmesh sim`, `capmesh experiment` and the end-to-end tests all run
//! jobs through [`Simulation::run_job`].
//!
//! A job's site (its table and place) is drawn from the simulation's seed and the job's
//! number: the table near the agent the job is given to (a job arrives at the robot where
//! the work is, so helpers come to it), the place [`MIN_TABLE_TO_PLACE_UNITS`] to twice
//! that from the table; the agent gets it with the offer, as `G^job_initial`. A finished job's
//! site is cleared from the floor.

use crate::fleet::{Fleet, FleetOptions, Member};
use anyhow::{anyhow, Context, Result};
use capmesh_protocol::messages::robot_to_driver::{Act, Command};
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::{JobSpec, Message, Method, WorkingMode};
use capmesh_viz::{Bridge, Logger, RerunTarget};
use capmesh_world::physics::{World, WorldConfig};
use capmesh_world::service::{Clock, WorldService};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::time::Duration;

/// The nearest a job's place is to its table.
pub const MIN_TABLE_TO_PLACE_UNITS: f64 = 6.0;

/// How a simulation runs.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// The fleet's settings.
    pub fleet: FleetOptions,
    /// The physics.
    pub world: WorldConfig,
    /// The simulated clock.
    pub clock: Clock,
    /// The side of the square floor the sites are drawn on, in units.
    pub floor_side_units: f64,
    /// Seed of the sites.
    pub seed: u64,
    /// The longest one job may take, in wall time, from offer to its final record.
    pub job_timeout: Duration,
    /// Leave finished jobs' sites on the floor (default: cleared once the job ends).
    pub keep_sites: bool,
    /// A job's table stands this near the agent it is given to (`None`: anywhere on the
    /// floor).
    pub site_from_agent_units: Option<f64>,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            fleet: FleetOptions::default(),
            world: WorldConfig::default(),
            clock: Clock::default(),
            floor_side_units: 20.0,
            seed: 1,
            job_timeout: Duration::from_secs(300),
            keep_sites: false,
            site_from_agent_units: Some(4.0),
        }
    }
}

/// One job to run.
#[derive(Debug, Clone)]
pub struct JobRun<'a> {
    /// The job (it must have a task to be executed; without one only Phase 1 runs).
    pub job: &'a JobSpec,
    /// The robot that receives it.
    pub agent: &'a str,
    /// The matching method.
    pub method: Method,
    /// Work only in this mode (experiments), or let Fig. 3 decide.
    pub mode: Option<WorkingMode>,
}

/// A running simulation.
pub struct Simulation {
    fleet: Fleet,
    world: WorldService,
    opts: SimOptions,
    jobs_run: std::sync::atomic::AtomicU64,
}

impl Simulation {
    /// Starts the fleet and the world, with every robot's body at its placement.
    pub async fn start(members: Vec<Member>, opts: SimOptions) -> Result<Simulation> {
        Self::start_with_progress(members, opts, |_| {}).await
    }

    /// [`Simulation::start`] with a callback per robot session opened.
    pub async fn start_with_progress(
        members: Vec<Member>,
        opts: SimOptions,
        opened: impl Fn(usize),
    ) -> Result<Simulation> {
        let mut world = World::new(opts.world.clone());
        for m in &members {
            world
                .add_robot(&m.spec, m.pose)
                .map_err(|e| anyhow!("physics stub: robot {}: {e}", m.spec.id))?;
        }
        let fleet = Fleet::start_with_progress(members, &opts.fleet, opened).await?;
        let session = fleet.open_session().await.context("physics stub session")?;
        let world = WorldService::start(session, fleet.keys().clone(), world, opts.clock.clone())
            .await
            .map_err(|e| anyhow!("physics stub: {e}"))?;
        if let Some(id) = fleet.robots().keys().next() {
            wait_for_bodies(&fleet, id).await?;
        }
        Ok(Simulation {
            fleet,
            world,
            opts,
            jobs_run: std::sync::atomic::AtomicU64::new(0),
        })
    }

    /// Starts the viewer bridge on one more session of this mesh, recording to `target`
    /// (`None` for `off`), and has everyone announce themselves to it.
    pub async fn attach_bridge(&self, target: &RerunTarget) -> Result<Option<Bridge>> {
        let Some(rec) = target
            .recording("capmesh")
            .map_err(|e| anyhow!("--rerun {target}: {e}"))?
        else {
            return Ok(None);
        };
        let logger = Logger::new(rec).context("rerun recording")?;
        let session = self
            .fleet
            .open_session()
            .await
            .context("viewer bridge session")?;
        let bridge = Bridge::start(session, self.fleet.keys().clone(), logger)
            .await
            .context("viewer bridge")?;
        // The fleet and the world announced themselves before the bridge listened: the
        // bridge's hello gets their state (robots' status, the whole world); let its
        // subscriptions reach the router before the first job.
        tokio::time::sleep(Duration::from_millis(100)).await;
        Ok(Some(bridge))
    }

    /// The fleet.
    pub fn fleet(&self) -> &Fleet {
        &self.fleet
    }

    /// The fleet, to kill robots in tests.
    pub fn fleet_mut(&mut self) -> &mut Fleet {
        &mut self.fleet
    }

    /// The physics stub.
    pub fn world(&self) -> &WorldService {
        &self.world
    }

    /// Runs one job: lays out its site (when it has a task), offers it, and waits for the
    /// final record (done, failed or infeasible). A job without a task ends at Phase 1.
    pub async fn run_job(&self, run: JobRun<'_>) -> Result<JobRecord> {
        let n = self
            .jobs_run
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed)
            + 1;
        let agent_at = self
            .world
            .with_world(|w| w.body(run.agent))
            .map(|b| [b.pose[0], b.pose[1]]);
        let site = run.job.task.as_ref().map(|task| {
            let (table, place) = self.site_for(n, agent_at);
            self.world
                .add_site(&format!("{}#{n}", run.job.id), task, table, place)
        });
        let prefix = format!("{}#{n}", run.job.id);
        let keys = self.fleet.keys().clone();
        // Subscribe before offering so the final record cannot slip by.
        let finals = self
            .fleet
            .client()
            .declare_subscriber(keys.decision(run.agent))
            .await
            .map_err(|e| anyhow!("decision subscriber: {e}"))?;
        let has_site = site.is_some();
        let first = self
            .fleet
            .offer_job(
                run.agent,
                JobOffer {
                    offer_id: 0,
                    job: run.job.clone(),
                    method: run.method,
                    mode: run.mode,
                    site,
                    handed_over_by: None,
                },
            )
            .await?;
        if first.status != JobStatus::Committed || !has_site {
            self.clear_site(&prefix);
            return Ok(first);
        }
        let last = self.final_record(&finals, &run).await;
        self.clear_site(&prefix);
        last
    }

    /// Where job `n`'s table and place stand: the table within
    /// [`SimOptions::site_from_agent_units`] of the agent (a job arrives at the robot where
    /// the work is), the place [`MIN_TABLE_TO_PLACE_UNITS`] to twice that from the table,
    /// both on the floor; drawn from the simulation's seed and `n`.
    fn site_for(&self, n: u64, agent_at: Option<[f64; 2]>) -> ([f64; 2], [f64; 2]) {
        let mut rng = StdRng::seed_from_u64(self.opts.seed ^ n.wrapping_mul(0x9e37_79b9));
        let side = self
            .opts
            .floor_side_units
            .max(MIN_TABLE_TO_PLACE_UNITS * 2.0);
        let margin = 2.0;
        let clamp = |v: f64| v.clamp(margin, side - margin);
        let mut around = |at: [f64; 2], near: f64, far: f64| {
            let angle = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let d = rng.random_range(near..far);
            [at[0] + d * angle.cos(), at[1] + d * angle.sin()]
        };
        let on_floor = |c: [f64; 2]| c == [clamp(c[0]), clamp(c[1])];
        let centre = [side / 2.0, side / 2.0];
        // The table: 2 units (so it does not stand on the agent) to `site_from_agent_units`
        // from the agent; anywhere when there is no agent to be near.
        let (at, near, far) = match (agent_at, self.opts.site_from_agent_units) {
            (Some(at), Some(r)) => (at, 2.0, r.max(2.5)),
            _ => (centre, 0.0, side / 2.0 - margin),
        };
        let mut table = [clamp(at[0]), clamp(at[1])];
        for _ in 0..256 {
            let c = around(at, near, far);
            if on_floor(c) {
                table = c;
                break;
            }
        }
        // The place: 6 to 12 units from the table, on the floor.
        let mut place = [clamp(table[0] + MIN_TABLE_TO_PLACE_UNITS), clamp(table[1])];
        for _ in 0..256 {
            let c = around(
                table,
                MIN_TABLE_TO_PLACE_UNITS,
                2.0 * MIN_TABLE_TO_PLACE_UNITS,
            );
            if on_floor(c) {
                place = c;
                break;
            }
        }
        (table, place)
    }

    /// A finished job's site leaves the floor (unless [`SimOptions::keep_sites`]), so that a
    /// long run does not fill the floor with tables.
    fn clear_site(&self, prefix: &str) {
        if !self.opts.keep_sites {
            self.world.with_world(|w| w.remove_site(prefix));
        }
    }

    async fn final_record(
        &self,
        finals: &zenoh::pubsub::Subscriber<
            zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
        >,
        run: &JobRun<'_>,
    ) -> Result<JobRecord> {
        let deadline = tokio::time::Instant::now() + self.opts.job_timeout;
        loop {
            let sample = tokio::time::timeout_at(deadline, finals.recv_async())
                .await
                .map_err(|_| {
                    anyhow!(
                        "{} gave no final record for {} within {:?}",
                        run.agent,
                        run.job.id,
                        self.opts.job_timeout
                    )
                })?
                .map_err(|e| anyhow!("decision subscriber: {e}"))?;
            let bytes = sample.payload().to_bytes();
            if let Ok(Message::JobRecord(r)) = capmesh_protocol::wire::decode(&bytes) {
                if r.job == run.job.id && r.status != JobStatus::Committed {
                    return Ok(r);
                }
            }
        }
    }

    /// Stops the world, every robot and the mesh.
    pub async fn stop(self) {
        self.world.stop().await;
        self.fleet.stop().await;
    }
}

/// How long [`Simulation::start`] waits for the physics stub to answer: a 1000-robot fleet
/// on a loaded 2-core machine has taken more than 10 s.
pub const WORLD_READY_TIMEOUT: Duration = Duration::from_secs(30);

/// Waits until the physics stub's `act` queryable answers (its declaration reaches the
/// router asynchronously; an action asked before that finds nobody serving it).
async fn wait_for_bodies(fleet: &Fleet, robot: &str) -> Result<()> {
    let key = fleet.keys().act(robot);
    let probe = Message::Act(Act {
        robot: robot.to_string(),
        action_id: 0,
        command: Command::Report,
    });
    let deadline = tokio::time::Instant::now() + WORLD_READY_TIMEOUT;
    while tokio::time::Instant::now() < deadline {
        if let Ok(mut replies) =
            capmesh_mesh::call(fleet.client(), &key, &probe, Duration::from_secs(1)).await
        {
            if replies.recv_raw().await.is_some() {
                return Ok(());
            }
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Err(anyhow!("the physics stub does not answer on {key}"))
}
