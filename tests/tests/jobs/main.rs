//! Jobs 1-5 end to end over the mesh: the paper's fleet placed from seed 1 (as `capmesh sim`
//! places it), every job run from injection to its final record through the physics stub,
//! the viewer bridge recording the run to an `.rrd` that is read back with
//! `capmesh_viz::rrd`; the members of a team agreeing on its knowledge graph; a robot that
//! drains its battery below the idle threshold not becoming idle; the recording drawing
//! every robot of the fleet. Every await that could hang is under a timeout.
//!
//! One test binary (each links zenoh and rerun): what the tests share is here and in
//! `capmesh_tests`, the tests by what they check in the modules below.

use capmesh_agent::robot::Timing;
use capmesh_agent::spec::Scenario;
use capmesh_core::odkg::{Canonical, Layer, Node, Observation, Odkg};
use capmesh_core::plan;
use capmesh_orchestrator::local_fleet::FleetOptions;
use capmesh_orchestrator::placement::{fill, floor_side_units, place, Layout};
use capmesh_orchestrator::simulation::{JobRun, SimOptions, Simulation};
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus, RobotState};
use capmesh_protocol::model::IDLE_BATTERY_PCT;
use capmesh_protocol::{JobSpec, Method, WorkingMode};
use capmesh_tests::paper;
use capmesh_viz::paths;
use capmesh_viz::{rrd, Bridge, RerunTarget};
use capmesh_world::service::Clock;
use std::collections::{BTreeMap, BTreeSet};
use std::future::Future;
use std::path::Path;
use std::time::Duration;

/// The longest any one await may take (a whole job included).
const DEADLINE: Duration = Duration::from_secs(180);

async fn within<T>(what: &str, f: impl Future<Output = T>) -> T {
    capmesh_tests::within(DEADLINE, what, f).await
}

/// The paper's fleet placed from seed 1 on the floor `capmesh sim` uses, on a fleet named
/// `name`. Timing is generous (tests run side by side on few cores), which changes no
/// decision: a round ends when every neighbour has answered.
async fn paper_sim(name: &str) -> (Scenario, Simulation) {
    paper_sim_at(name, Clock::default()).await
}

/// [`paper_sim`] on the simulated clock `clock`.
async fn paper_sim_at(name: &str, clock: Clock) -> (Scenario, Simulation) {
    paper_sim_with(name, clock, None).await
}

/// [`paper_sim`] on the simulated clock `clock`, with the certificates of `secure` (mutual
/// TLS and access control) or on plain TCP.
async fn paper_sim_with(
    name: &str,
    clock: Clock,
    secure: Option<std::path::PathBuf>,
) -> (Scenario, Simulation) {
    let scenario = paper();
    let n = scenario.robots.len();
    let layout = Layout {
        seed: 1,
        ..Layout::default()
    };
    let members = place(fill(&scenario.robots, n), &layout);
    let opts = SimOptions {
        fleet: FleetOptions {
            name: name.to_string(),
            timing: Timing {
                round_timeout_ms: 2_000,
                rpc_timeout_ms: 2_000,
                hold_ms: 6_000,
                ..Timing::default()
            },
            secure,
            ..FleetOptions::default()
        },
        floor_side_units: floor_side_units(n, &layout),
        seed: 1,
        job_timeout: Duration::from_secs(150),
        clock,
        ..SimOptions::default()
    };
    let sim = within("start", Simulation::start(members, opts))
        .await
        .unwrap();
    (scenario, sim)
}

/// Runs `job` given to `agent` and returns its final record.
async fn run(
    sim: &mut Simulation,
    s: &Scenario,
    job: &str,
    agent: &str,
    method: Method,
) -> JobRecord {
    let spec = s.job(job).unwrap();
    let what = format!("{job} to {agent}");
    let record = within(&what, sim.run_job(first_run(spec, agent, method)))
        .await
        .unwrap();
    assert_eq!((record.job.as_str(), record.agent.as_str()), (job, agent));
    record
}

/// The viewer bridge as `capmesh sim` starts it: one more session on the simulation's
/// mesh, saving to `path`, and everyone announced to it.
async fn start_bridge(sim: &Simulation, path: &Path) -> Bridge {
    within(
        "bridge",
        sim.attach_bridge(&RerunTarget::Save(path.to_path_buf())),
    )
    .await
    .unwrap()
    .expect("save opens a recording")
}

fn strings(ids: &[&str]) -> Vec<String> {
    ids.iter().map(|s| s.to_string()).collect()
}

/// The world's battery of a robot.
fn battery(sim: &Simulation, id: &str) -> f64 {
    sim.world()
        .with_world(|w| w.body(id))
        .unwrap_or_else(|| panic!("{id} has a body"))
        .battery_pct
}

/// Nodes and edges of one layer of a team graph, split as the viewer draws it: the robot
/// layer (robots, components, collaboration and control), the job layer (objects and their
/// relations), the cross layer (component -> object edges, and their endpoints).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Layers {
    robot: (usize, usize),
    job: (usize, usize),
    cross: (usize, usize),
}

fn layers(g: &Canonical) -> Layers {
    let count = |layer: Layer| g.nodes.iter().filter(|n| n.key().layer() == layer).count();
    let edges = |a: Layer, b: Layer| {
        g.edges
            .iter()
            .filter(|e| e.from.layer() == a && e.to.layer() == b)
            .count()
    };
    let cross_edges: Vec<_> = g
        .edges
        .iter()
        .filter(|e| e.from.layer() != e.to.layer())
        .collect();
    let cross_nodes: BTreeSet<_> = cross_edges
        .iter()
        .flat_map(|e| [e.from.clone(), e.to.clone()])
        .collect();
    Layers {
        robot: (count(Layer::Robot), edges(Layer::Robot, Layer::Robot)),
        job: (count(Layer::Job), edges(Layer::Job, Layer::Job)),
        cross: (cross_nodes.len(), cross_edges.len()),
    }
}

/// The graph as an ODKG again (to ask it about the job).
fn rebuild(g: &Canonical) -> Odkg {
    let mut odkg = Odkg::new();
    let observations = g
        .nodes
        .iter()
        .cloned()
        .map(Observation::PutNode)
        .chain(g.edges.iter().cloned().map(Observation::PutEdge));
    odkg.observe_all("test", observations.collect::<Vec<_>>())
        .unwrap();
    assert_eq!(&odkg.canonical(), g, "the graph rebuilds as it was");
    odkg
}

/// The job layer is `G^job_goal`: connected, every box not known hot on the place.
fn job_layer_done(g: &Canonical) -> bool {
    let odkg = rebuild(g);
    let goal = plan::goal(&odkg.job_layer(), &plan::hot_boxes(&odkg));
    odkg.completion(&goal).done()
}

/// What the robot layer of a team with these members must hold: every member, every
/// component of each (a tower's members keep their unusable locomotion as nodes), one
/// control edge per component and one collaboration edge between every two members.
fn robot_layer_of(s: &Scenario, members: &[String]) -> (usize, usize) {
    let components: usize = members
        .iter()
        .map(|m| s.robot(m).unwrap().model.components.len())
        .sum();
    let n = members.len();
    (n + components, components + n * (n - 1) / 2)
}

/// What the job layer of a finished pick-and-place job must hold: ground, table, place and
/// the boxes; each box on the place (or, hot, on its table), table and place on the ground.
fn job_layer_of(s: &Scenario, job: &str) -> (usize, usize) {
    let boxes = s.job(job).unwrap().task.as_ref().unwrap().boxes as usize;
    (3 + boxes, boxes + 2)
}

/// A first run of `job` to `agent` by `method`: the paper's (no chained favor), Fig. 3
/// decides the mode.
fn first_run<'a>(job: &'a JobSpec, agent: &'a str, method: Method) -> JobRun<'a> {
    JobRun {
        job,
        agent,
        method,
        chain: false,
        mode: None,
    }
}

/// The paper's fleet on a clock slow enough (5 simulated seconds per wall second) that a
/// job is still running while a test acts on it, and a subscription to `agent`'s records.
async fn slow_sim_watching(name: &str, agent: &str) -> (Scenario, Simulation, Decisions) {
    let clock = Clock {
        time_scale: 5.0,
        ..Clock::default()
    };
    let (s, sim) = paper_sim_at(name, clock).await;
    let key = sim.fleet().keys().decision(agent);
    let decisions = within("decisions", async {
        sim.fleet().client().declare_subscriber(key).await
    })
    .await
    .unwrap();
    (s, sim, decisions)
}

/// A subscription to decision records.
type Decisions =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The ids of the scenario's robots.
fn sim_ids(s: &Scenario) -> Vec<String> {
    s.robots.iter().map(|r| r.id.clone()).collect()
}

/// The robot id of a `.../robot/<id>/...` key.
fn keys_robot(key: &str) -> String {
    let mut parts = key.split('/');
    while let Some(p) = parts.next() {
        if p == "robot" {
            return parts.next().unwrap_or_default().to_string();
        }
    }
    String::new()
}

/// The robot nodes of a graph.
fn robots_in(g: &Canonical) -> BTreeSet<String> {
    g.nodes
        .iter()
        .filter_map(|n| match n {
            Node::Robot(r) => Some(r.id.clone()),
            _ => None,
        })
        .collect()
}

mod dispatch;
mod hostile;
mod losses;
mod paper_jobs;
mod secure;
