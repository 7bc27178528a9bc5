//! A whole simulation in one process: the fleet ([`crate::local_fleet`]), the physics stub on
//! its own mesh session ([`capmesh_world`]) with every robot's body in it, and jobs run from
//! injection to done. `capmesh sim`, `capmesh experiment` and the end-to-end tests all run
//! jobs through [`Simulation::run_job`].
//!
//! A job's site (its table and place) is drawn from the simulation's seed and the job's
//! number: the table near the agent the job is given to (a job arrives at the robot where
//! the work is, so helpers come to it), the place [`MIN_TABLE_TO_PLACE_UNITS`] to twice
//! that from the table; the agent gets it with the offer, as `G^job_initial`. A finished job's
//! site is cleared from the floor.
//!
//! A job is followed to its one final record ([`capmesh_client::follow`]): when its agent is
//! lost
//! and no member takes it over, the simulation re-offers it to the live robot nearest its
//! table, with the site as the world holds it then (boxes already placed stay placed).

use crate::local_fleet::{Fleet, FleetOptions, Member};
use anyhow::{anyhow, Context, Result};
use capmesh_client::{FollowOptions, Followed, Reoffer};
use capmesh_protocol::graph::{Edge, ObjectKind, ObjectNode, Relation};
use capmesh_protocol::messages::robot_to_driver::{Act, Command};
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus};
use capmesh_protocol::messages::to_robot::{JobOffer, Site};
use capmesh_protocol::{JobSpec, Message, Method, WorkingMode};
use capmesh_viz::{Bridge, Logger, RerunTarget};
use capmesh_world::physics::{World, WorldConfig};
use capmesh_world::service::{Clock, WorldService};
use capmesh_world::sites::SiteRules;
use std::collections::BTreeSet;
use std::time::Duration;

pub use capmesh_world::sites::MIN_TABLE_TO_PLACE_UNITS;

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
    /// How a job whose agent is lost is waited for and re-offered (its `job_timeout` is
    /// replaced by [`SimOptions::job_timeout`]).
    pub follow: FollowOptions,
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
            follow: FollowOptions::default(),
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
    /// Method 1 with capmesh's chained favor (its own extension; `false` is the paper's).
    pub chain: bool,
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
        let session = fleet
            .open_session_as(crate::local_fleet::WORLD)
            .await
            .context("physics stub session")?;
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
        self.attach_recording(rec).await.map(Some)
    }

    /// Attaches the viewer bridge logging to `rec` (an open [`capmesh_viz::target::Sink`]'s
    /// stream, e.g. one served to the web viewer), as [`Simulation::attach_bridge`] does.
    pub async fn attach_recording(&self, rec: capmesh_viz::RecordingStream) -> Result<Bridge> {
        let logger = Logger::new(rec).context("rerun recording")?;
        let session = self
            .fleet
            .open_session_as(crate::local_fleet::VIEWER)
            .await
            .context("viewer bridge session")?;
        let bridge = Bridge::start(session, self.fleet.keys().clone(), logger)
            .await
            .context("viewer bridge")?;
        // The fleet and the world announced themselves before the bridge listened: the
        // bridge's hello gets their state (robots' status, the whole world); let its
        // subscriptions reach the router before the first job.
        tokio::time::sleep(Duration::from_millis(100)).await;
        Ok(bridge)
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

    /// Runs one job: lays out its site (when it has a task), offers it, and follows it to
    /// its final record (done, failed or infeasible), re-offering it when its agent is lost
    /// with no successor. A job without a task ends at Phase 1.
    pub async fn run_job(&self, run: JobRun<'_>) -> Result<JobRecord> {
        Ok(self.run_job_followed(run).await?.record)
    }

    /// [`Simulation::run_job`], with what happened on the way (robots lost, re-offers).
    pub async fn run_job_followed(&self, run: JobRun<'_>) -> Result<Followed> {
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
        // Subscribe before offering so no record of the job can slip by (a successor's
        // comes from another robot).
        let records = self.fleet.operator().subscribe_records().await?;
        let has_site = site.is_some();
        let offer = JobOffer {
            offer_id: self.fleet.next_offer_id(),
            job: run.job.clone(),
            method: run.method,
            chain: run.chain,
            mode: run.mode,
            site,
            handed_over_by: None,
            history: Vec::new(),
        };
        let first = self.fleet.offer_exactly(run.agent, &offer).await?;
        if first.status != JobStatus::Committed || !has_site {
            self.clear_site(&prefix);
            return Ok(Followed {
                record: first,
                reoffers: 0,
                lost: Vec::new(),
                refusals: Vec::new(),
            });
        }
        let opts = FollowOptions {
            job_timeout: self.opts.job_timeout,
            ..self.opts.follow.clone()
        };
        let table = offer
            .site
            .iter()
            .flat_map(|s| &s.objects)
            .find(|o| o.attributes.kind == ObjectKind::Table)
            .map_or([0.0; 2], |t| {
                [t.attributes.location[0], t.attributes.location[2]]
            });
        let reoffer = Nearest { sim: self, table };
        let followed = self
            .fleet
            .operator()
            .follow(
                &records,
                &offer,
                first,
                &opts,
                &reoffer,
                std::future::pending(),
            )
            .await;
        self.clear_site(&prefix);
        Ok(followed?)
    }

    /// The site of `offer` as the world holds it now: the objects where they are (heat
    /// still unknown), each on what it rests on; a box a robot holds has no support.
    fn site_now(&self, site: &Site) -> Site {
        self.world.with_world(|w| {
            let objects: Vec<ObjectNode> = site
                .objects
                .iter()
                .map(|o| {
                    let mut now = w.object(&o.id).cloned().unwrap_or_else(|| o.clone());
                    now.attributes.hot = false;
                    now
                })
                .collect();
            let relations = objects
                .iter()
                .filter_map(|o| {
                    let support = w.support_of(&o.id)?;
                    Edge::objects(Relation::On, &o.id, support).ok()
                })
                .collect();
            Site {
                objects,
                relations,
                issued_s: site.issued_s,
            }
        })
    }

    /// Where job `n`'s table and place stand ([`SiteRules::draw`] with the simulation's
    /// seed, floor and [`SimOptions::site_from_agent_units`]).
    fn site_for(&self, n: u64, agent_at: Option<[f64; 2]>) -> ([f64; 2], [f64; 2]) {
        SiteRules {
            floor_side_units: self.opts.floor_side_units,
            seed: self.opts.seed,
            from_agent_units: self.opts.site_from_agent_units,
        }
        .draw(n, agent_at)
    }

    /// A finished job's site leaves the floor (unless [`SimOptions::keep_sites`]), so that a
    /// long run does not fill the floor with tables.
    fn clear_site(&self, prefix: &str) {
        if !self.opts.keep_sites {
            self.world.with_world(|w| w.remove_site(prefix));
        }
    }

    /// Stops the world, every robot and the mesh.
    pub async fn stop(self) {
        self.world.stop().await;
        self.fleet.stop().await;
    }
}

/// A lost job goes to the live robot nearest its table, with the site as it is now.
struct Nearest<'a> {
    sim: &'a Simulation,
    /// The job's table on the floor (`[x, z]`).
    table: [f64; 2],
}

impl Reoffer for Nearest<'_> {
    fn candidates(&self, live: &BTreeSet<String>, lost: &BTreeSet<String>) -> Vec<String> {
        let world = &self.sim.world;
        let mut ranked: Vec<(f64, String)> = live
            .difference(lost)
            .filter_map(|id| {
                let body = world.with_world(|w| w.body(id))?;
                let d = (body.pose[0] - self.table[0]).hypot(body.pose[1] - self.table[1]);
                Some((d, id.clone()))
            })
            .collect();
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0).then_with(|| a.1.cmp(&b.1)));
        ranked.into_iter().map(|(_, id)| id).collect()
    }

    fn refresh(&self, offer: &mut JobOffer) {
        if let Some(site) = &offer.site {
            let now = self.sim.site_now(site);
            offer.site = Some(now);
        }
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
