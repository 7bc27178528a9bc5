//! Jobs 1-5 end to end over the mesh: the paper's fleet placed from seed 1 (as `capmesh sim`
//! places it), every job run from injection to its final record through the physics stub,
//! the viewer bridge recording the run to an `.rrd` that is read back with
//! `capmesh_viz::rrd`; the members of a team agreeing on its knowledge graph; a robot that
//! drains its battery below the idle threshold not becoming idle; the recording drawing
//! every robot of the fleet. Every await that could hang is under a timeout.

use capmesh_agent::robot::Timing;
use capmesh_agent::spec::Scenario;
use capmesh_core::odkg::{Canonical, Layer, Node, Observation, Odkg};
use capmesh_core::plan;
use capmesh_orchestrator::local_fleet::FleetOptions;
use capmesh_orchestrator::placement::{fill, floor_side_units, place, Layout};
use capmesh_orchestrator::simulation::{JobRun, SimOptions, Simulation};
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus, RobotState};
use capmesh_protocol::model::IDLE_BATTERY_PCT;
use capmesh_protocol::{Method, WorkingMode};
use capmesh_tests::paper;
use capmesh_viz::logger::paths;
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
    let record = within(
        &what,
        sim.run_job(JobRun {
            job: spec,
            agent,
            method,
            chain: false,
            mode: None,
        }),
    )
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

/// The paper's fleet, placed from seed 1, runs every injection of the scenario (Jobs 1-5 to
/// the agents the paper gives them) in order through one simulation, the viewer bridge
/// recording. Every job ends done with the mode and team the paper gives it on this floor,
/// except Job 1 to B1 (non-assemblable: infeasible); every robot is free again; the
/// recording shows the fleet, the objects, every team's graph and every decision.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn jobs_1_to_5_run_to_done_over_the_mesh() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("jobs.rrd");
    let (s, mut sim) = paper_sim("jobsall").await;
    let bridge = start_bridge(&sim, &path).await;

    let mut records = Vec::new();
    for inj in &s.injections {
        let record = run(&mut sim, &s, &inj.job, &inj.agent, inj.method).await;
        assert_eq!(record.method, inj.method);
        if inj.agent == "B1" {
            // Nothing to wait for: an infeasible job leaves its agent idle at once.
            assert_eq!(
                sim.fleet().robot("B1").unwrap().state(),
                RobotState::Idle,
                "B1 after {record:?}"
            );
        }
        records.push(record);
        // As `capmesh sim`: let the releases of the last job land before the next one.
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // Let the last publications reach the bridge before it closes the recording.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let stats = within("bridge stop", bridge.stop()).await;
    assert_eq!(stats.finish_error, None, "{stats:?}");
    assert_eq!(stats.log_errors, 0, "{stats:?}");
    assert_eq!(stats.bad, 0, "{stats:?}");
    assert_eq!(stats.logger.bad_updates, 0, "{stats:?}");

    // ---- the records ----
    let summary: Vec<String> = records
        .iter()
        .map(|r| {
            format!(
                "{} to {} ({}): {:?} {:?} members {:?} stack {:?} in {:?} s, {} action(s); {}",
                r.job,
                r.agent,
                r.method,
                r.status,
                r.mode,
                r.helpers,
                r.stack,
                r.completion_s,
                r.actions,
                r.reason.as_deref().unwrap_or("")
            )
        })
        .collect();
    let summary = summary.join("\n");
    assert_eq!(records.len(), 9, "{summary}");
    for r in &records {
        if r.agent == "B1" {
            assert_eq!(r.status, JobStatus::Infeasible, "{summary}");
            let reason = r.reason.as_deref().unwrap_or_default();
            assert!(reason.contains("non-assemblable"), "{reason}");
            assert!(r.helpers.is_empty() && r.completion_s.is_none(), "{r:?}");
        } else {
            assert_eq!(r.status, JobStatus::Done, "{summary}");
            assert!(r.completion_s.is_some_and(|c| c > 0.0), "{summary}");
            assert!(r.actions > 0, "{summary}");
            assert_eq!(r.reason, None, "{summary}");
        }
    }
    let by = |job: &str, agent: &str, method: Method| {
        records
            .iter()
            .find(|r| r.job == job && r.agent == agent && r.method == method)
            .unwrap_or_else(|| panic!("no record of {job} to {agent}"))
    };
    let team = |r: &JobRecord| (r.mode, r.helpers.clone(), r.stack.clone());
    use WorkingMode::*;
    // Job 1: M1 carries O1's heat sensor (the only one).
    assert_eq!(
        team(by("job1", "M1", Method::Passive)),
        (Some(Assembly), strings(&["O1"]), strings(&["M1", "O1"]))
    );
    // Job 2 to S2: by Method 1 S2 could work alone (its level-2 gripper covers level 1) and
    // an idle neighbour grants a partnership; by Method 2 its type-2 gripper is not type 1,
    // so S1 does the job for it.
    assert_eq!(
        team(by("job2", "S2", Method::Passive)),
        (Some(Partnership), strings(&["S1"]), vec![])
    );
    assert_eq!(
        team(by("job2", "S2", Method::Active)),
        (Some(Subcontract), strings(&["S1"]), vec![])
    );
    // Job 3(a): M2 (3 units) with O3's gripper on top reaches 4 units.
    assert_eq!(
        team(by("job3a", "M2", Method::Passive)),
        (Some(Assembly), strings(&["O3"]), strings(&["M2", "O3"]))
    );
    // Job 3(b): 8 units, L1 (5 units) at the bottom and M1 (3 units) on it.
    assert_eq!(
        team(by("job3b", "L1", Method::Passive)),
        (Some(Assembly), strings(&["M1"]), strings(&["L1", "M1"]))
    );
    // Job 3(c): 9 units, three high with L1 at the bottom.
    assert_eq!(
        team(by("job3c", "M3", Method::Active)),
        (
            Some(Assembly),
            strings(&["L1", "O3"]),
            strings(&["L1", "M3", "O3"])
        )
    );
    // Job 4: S2 has the only level-2 gripper on wheels.
    assert_eq!(
        team(by("job4", "S2", Method::Passive)),
        (Some(Solo), vec![], vec![])
    );
    // Job 5: 8 units and the heat sensor: L1, M1, O1.
    assert_eq!(
        team(by("job5", "L1", Method::Active)),
        (
            Some(Assembly),
            strings(&["M1", "O1"]),
            strings(&["L1", "M1", "O1"])
        )
    );

    // ---- every robot free again ----
    for (id, robot) in sim.fleet().robots() {
        let state = robot.state();
        let pct = battery(&sim, id);
        match state {
            RobotState::Idle => assert!(pct > IDLE_BATTERY_PCT, "{id} idle at {pct}%"),
            RobotState::LowBattery => assert!(pct <= IDLE_BATTERY_PCT, "{id} low at {pct}%"),
            other => panic!("{id} is {other:?} after every job ended"),
        }
        assert_eq!(robot.team_of(), None, "{id}");
    }

    // ---- the team graphs the agents hold ----
    // A robot keeps the graph of the last team it was in. The agents whose last team was
    // one they led hold it as they finished it: the robots that acted on that job, the
    // job's objects where the goal wants them. (Whether the helpers hold the same graph is
    // `members_agree_on_the_team_graph_after_a_job`.)
    let done: Vec<&JobRecord> = records
        .iter()
        .filter(|r| r.status == JobStatus::Done)
        .collect();
    // The graph by (agent, job), as the agent holds it.
    let mut held: BTreeMap<(String, String), Canonical> = BTreeMap::new();
    for (id, robot) in sim.fleet().robots() {
        let last = done
            .iter()
            .rev()
            .find(|r| &r.agent == id || r.helpers.contains(id));
        let Some(r) = last else {
            assert_eq!(robot.team_graph(), None, "{id} was in no team");
            continue;
        };
        let g = robot
            .team_graph()
            .unwrap_or_else(|| panic!("{id} keeps its last team's graph"));
        if &r.agent != id {
            continue;
        }
        let team = acting(r);
        let what = format!("{id}'s graph of {}", r.job);
        assert_eq!(robots_in(&g), team.iter().cloned().collect(), "{what}");
        let counts = layers(&g);
        assert_eq!(counts.robot, robot_layer_of(&s, &team), "{what}: {g:?}");
        assert_eq!(counts.job, job_layer_of(&s, &r.job), "{what}: {g:?}");
        assert!(job_layer_done(&g), "{what}: the job layer is not done");
        held.insert((r.agent.clone(), r.job.clone()), g);
    }
    assert_eq!(
        held.keys()
            .map(|(a, j)| format!("{j} by {a}"))
            .collect::<Vec<_>>(),
        ["job5 by L1", "job3a by M2", "job3c by M3", "job4 by S2"],
        "the agents whose last team was their own"
    );
    // Job 5's team: L1, M1, O1 and their 7 components, 3 collaborations; 2 boxes, table,
    // place and ground, 4 relations.
    let job5 = &held[&("L1".to_string(), "job5".to_string())];
    assert_eq!((layers(job5).robot, layers(job5).job), ((10, 10), (5, 4)));
    within("stop", sim.stop()).await;

    // ---- the recording ----
    let rec = rrd::read(&path).expect("the recording reads back");
    let entities = rec.entity_paths();
    let mut want: Vec<String> = ["/world/robots", "/world/objects", "/decisions", "/events"]
        .map(String::from)
        .to_vec();
    // The last job each agent led (the graph the viewer shows on its key).
    let last_led: BTreeMap<&str, &JobRecord> =
        done.iter().map(|r| (r.agent.as_str(), *r)).collect();
    for agent in last_led.keys() {
        want.push(paths::robot_layer(agent).to_string());
        want.push(paths::job_layer(agent).to_string());
        want.push(paths::cross_layer(agent).to_string());
        want.push(paths::boxes_placed(agent).to_string());
    }
    for r in &records {
        for m in ["c_job", "c_self", "c_req"] {
            want.push(paths::matrix(&r.agent, m).to_string());
        }
    }
    for e in &want {
        assert!(entities.contains(e), "{e} missing from {entities:?}");
    }
    // Only robots that led a team have a team graph (helpers publish on their agent's key):
    // the agents, and the helpers a subcontract was handed over to (they do the job as its
    // agent).
    let subcontractors: BTreeSet<&str> = records
        .iter()
        .filter(|r| r.mode == Some(WorkingMode::Subcontract))
        .flat_map(|r| r.helpers.iter().map(String::as_str))
        .collect();
    assert!(!subcontractors.is_empty(), "seed 1 has a subcontract");
    for e in entities.iter().filter(|e| e.starts_with("/teams/")) {
        let agent = e.split('/').nth(2).unwrap();
        assert!(
            last_led.contains_key(agent) || subcontractors.contains(agent),
            "{e}"
        );
    }
    for helper in &subcontractors {
        assert!(
            entities.contains(&paths::job_layer(helper).to_string()),
            "{helper} did a handed-over job: its own team graph"
        );
    }
    // One decision line per record: committed then done, or infeasible.
    let lines = rec.text_lines(paths::DECISIONS);
    for r in &records {
        let status = format!("{:?}", r.status).to_lowercase();
        let head = format!("{} @ {}: {status}", r.job, r.agent);
        assert!(
            lines.iter().any(|l| l.starts_with(&head)),
            "{head} not in {lines:#?}"
        );
    }
    // ... and a subcontractor's own two (it does the handed-over job as its agent).
    assert_eq!(
        lines.len(),
        8 * 2 + 1 + 2 * subcontractors.len(),
        "{lines:#?}"
    );
    assert!(!rec.text_lines(paths::EVENTS).is_empty());

    // Every robot is drawn, in pose updates of the fleet's batch; the robots that worked
    // (drove, or were carried in a tower) were drawn at many places.
    let worked: BTreeSet<String> = records
        .iter()
        .filter(|r| r.status == JobStatus::Done)
        .flat_map(|r| r.helpers.iter().chain([&r.agent]).cloned())
        .collect();
    for id in sim_ids(&s) {
        let rows = rec.robot_rows(&id);
        assert!(rows >= 1, "{id} has no pose update");
        let track = rec.robot_track(&id);
        assert_eq!(track.len(), rows, "{id}");
        // Where on the floor (a box's height may change when its body first reports).
        let mut floor: Vec<[f32; 2]> = track.iter().map(|c| [c[0], c[2]]).collect();
        floor.dedup();
        if worked.contains(&id) {
            assert!(floor.len() >= 2, "{id} worked but was drawn at {floor:?}");
        } else {
            assert_eq!(floor.len(), 1, "{id} never worked but moved: {floor:?}");
        }
    }

    // The teams' graphs as the viewer shows them: each agent's last team (as the agent
    // holds it, when that is still its last team).
    for (agent, r) in &last_led {
        let team = acting(r);
        let robot_layer = paths::robot_layer(agent);
        let (robot, job, cross) = (
            rec.graph_counts(robot_layer.clone()),
            rec.graph_counts(paths::job_layer(agent)),
            rec.graph_counts(paths::cross_layer(agent)),
        );
        assert_eq!(robot, Some(robot_layer_of(&s, &team)), "{agent}");
        assert_eq!(job, Some(job_layer_of(&s, &r.job)), "{agent}");
        if let Some(g) = held.get(&(agent.to_string(), r.job.clone())) {
            let counts = layers(g);
            assert_eq!(
                (robot, job, cross),
                (Some(counts.robot), Some(counts.job), Some(counts.cross)),
                "{agent}"
            );
        }
        let robots: BTreeSet<String> = rec
            .graph_nodes(robot_layer)
            .unwrap()
            .into_iter()
            .filter(|id| !id.contains('#'))
            .collect();
        assert_eq!(robots, team.iter().cloned().collect(), "{agent}");
    }
}

/// What is wrong with how the recording draws the fleet at its end: robots it never shows,
/// robots not drawn standing on the floor at their model's height (every robot stands on
/// the floor once the jobs are over: towers come apart).
fn drawn_wrong(rec: &rrd::Recording, s: &Scenario) -> Vec<String> {
    let mut wrong = Vec::new();
    for id in sim_ids(s) {
        let height = s.robot(&id).unwrap().model.height_units as f32;
        match rec.robot_track(&id).last() {
            None => wrong.push(format!("{id} is not drawn at all")),
            Some(last) if (last[1] - height / 2.0).abs() > 1e-3 => wrong.push(format!(
                "{id} (height {height}) is drawn with its centre at y = {} (not {})",
                last[1],
                height / 2.0
            )),
            Some(_) => {}
        }
    }
    wrong
}

/// The robots that act on a job (and are in its graph): a subcontracting agent only
/// coordinates.
fn acting(r: &JobRecord) -> Vec<String> {
    if r.mode == Some(WorkingMode::Subcontract) {
        r.helpers.clone()
    } else {
        std::iter::once(r.agent.clone())
            .chain(r.helpers.iter().cloned())
            .collect()
    }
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

fn sim_ids(s: &Scenario) -> Vec<String> {
    s.robots.iter().map(|r| r.id.clone()).collect()
}

/// After an assembly job, the helper holds the same team graph as its agent (the agent
/// re-publishes its whole log when the job ends), and in that graph the job is done.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn members_agree_on_the_team_graph_after_a_job() {
    let (s, mut sim) = paper_sim("jobsgraph").await;
    let record = run(&mut sim, &s, "job3b", "L1", Method::Passive).await;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert_eq!(record.stack, strings(&["L1", "M1"]), "{record:?}");
    let agent = sim.fleet().robot("L1").unwrap();
    let helper = sim.fleet().robot("M1").unwrap();
    let theirs = agent.team_graph().expect("L1 keeps its team's graph");
    // The final sync is published as the job ends: give it a few seconds to land.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while helper.team_graph().as_ref() != Some(&theirs) && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let mine = helper.team_graph().expect("M1 keeps its last team's graph");
    if mine != theirs {
        let (a, b) = (layers(&theirs), layers(&mine));
        let missing: Vec<_> = theirs
            .edges
            .iter()
            .filter(|e| !mine.edges.contains(e))
            .collect();
        panic!("M1's graph differs from L1's: L1 {a:?}, M1 {b:?}; edges M1 lacks: {missing:?}");
    }
    assert!(job_layer_done(&mine), "{mine:?}");
    // The tower as the graph knows it: L1 at the bottom, M1 on it.
    let towers: BTreeMap<String, Option<u32>> = mine
        .nodes
        .iter()
        .filter_map(|n| match n {
            Node::Robot(r) => Some((r.id.clone(), r.tower_position)),
            _ => None,
        })
        .collect();
    assert_eq!(
        towers,
        BTreeMap::from([("L1".to_string(), Some(0)), ("M1".to_string(), Some(1))])
    );
    assert_eq!(
        layers(&mine).robot,
        robot_layer_of(&s, &strings(&["L1", "M1"]))
    );
    assert_eq!(layers(&mine).job, job_layer_of(&s, "job3b"));
    within("stop", sim.stop()).await;
}

/// A robot whose battery falls to the idle threshold during its job is low on battery, not
/// idle, once the job is done, and takes no further job.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_drained_below_30_pct_is_not_idle_after_its_job() {
    let (s, mut sim) = paper_sim("jobsbattery").await;
    // 31%: above the threshold, so S2 takes the job; Job 4 (four boxes, each a drive of at
    // least 6 units to the place and back, at 0.1% per unit, plus 0.2% per action) drains
    // far more than the 1% left (seen: 31% -> about 26%, 18 actions).
    sim.world().with_world(|w| w.set_battery("S2", 31.0));
    within(
        "battery",
        sim.fleet().robot("S2").unwrap().set_battery(31.0),
    )
    .await;
    assert_eq!(sim.fleet().robot("S2").unwrap().state(), RobotState::Idle);
    let record = run(&mut sim, &s, "job4", "S2", Method::Passive).await;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert_eq!(record.mode, Some(WorkingMode::Solo), "{record:?}");
    let pct = battery(&sim, "S2");
    assert!(pct <= IDLE_BATTERY_PCT, "S2 drained only to {pct}%");
    // The body's reports reach the robot on robot/S2/body; its state follows.
    let s2 = sim.fleet().robot("S2").unwrap();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while s2.state() != RobotState::LowBattery && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(s2.state(), RobotState::LowBattery, "at {pct}%");
    // And it takes no further job.
    let next = run(&mut sim, &s, "job2", "S2", Method::Passive).await;
    assert_eq!(next.status, JobStatus::Failed, "{next:?}");
    assert!(
        next.reason
            .as_deref()
            .unwrap_or_default()
            .contains("low on battery"),
        "{next:?}"
    );
    within("stop", sim.stop()).await;
}

/// The recording `capmesh sim` makes shows every robot of the fleet as it stands, the ones
/// that never moved too. The bridge is started as `capmesh sim` starts it: after the fleet
/// and the world.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_recording_draws_every_robot_at_its_height() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fleet.rrd");
    let (s, mut sim) = paper_sim("jobsdrawn").await;
    let bridge = start_bridge(&sim, &path).await;
    let record = run(&mut sim, &s, "job3b", "L1", Method::Passive).await;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    tokio::time::sleep(Duration::from_millis(200)).await;
    let stats = within("bridge stop", bridge.stop()).await;
    assert_eq!(stats.finish_error, None, "{stats:?}");
    within("stop", sim.stop()).await;
    let rec = rrd::read(&path).expect("the recording reads back");
    let wrong = drawn_wrong(&rec, &s);
    assert!(
        wrong.is_empty(),
        "the recording misdraws the fleet:\n{}",
        wrong.join("\n")
    );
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

type Decisions =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The next `committed` record on `decisions`.
async fn committed(decisions: &Decisions) -> JobRecord {
    use capmesh_protocol::{wire, Message};
    loop {
        let sample = decisions.recv_async().await.unwrap();
        if let Ok(Message::JobRecord(r)) = wire::decode(&sample.payload().to_bytes()) {
            if r.status == JobStatus::Committed {
                return r;
            }
        }
    }
}

/// Takes robot `id` off the mesh: its session closes (its liveliness token goes, its steps
/// fail).
async fn close_robot(sim: &Simulation, id: &str) {
    sim.fleet()
        .robot(id)
        .unwrap()
        .session()
        .close()
        .await
        .unwrap();
}

/// Runs job2 (Method 1) to S2 to its final record while `beside` runs; the record and what
/// `beside` gave.
async fn job2_to_s2_while<T>(
    sim: &Simulation,
    s: &Scenario,
    what: &str,
    beside: impl Future<Output = T>,
) -> (JobRecord, T) {
    let job = s.job("job2").unwrap();
    let (record, out) = within(what, async {
        tokio::join!(
            sim.run_job(JobRun {
                job,
                agent: "S2",
                method: Method::Passive,
                chain: false,
                mode: None,
            }),
            beside
        )
    })
    .await;
    (record.unwrap(), out)
}

/// A helper that vanishes in the middle of the job (its session closes: its liveliness
/// token goes, its steps fail) is replaced by a new favor round, the team plans again from
/// what its graph knows, and the job still ends done, with the new helper.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_helper_lost_mid_job_is_replaced_and_the_job_ends_done() {
    let (s, sim, decisions) = slow_sim_watching("jobslost", "S2").await;
    let lose_the_helper = async {
        let r = committed(&decisions).await;
        assert_eq!(r.helpers, strings(&["S1"]), "{r:?}");
        // Let S1 get going, then take it off the mesh.
        tokio::time::sleep(Duration::from_millis(500)).await;
        close_robot(&sim, "S1").await;
    };
    let (record, ()) = job2_to_s2_while(&sim, &s, "job2 with a lost helper", lose_the_helper).await;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert!(record.rounds > 1, "a replacement round ran: {record:?}");
    assert_eq!(record.mode, Some(WorkingMode::Partnership), "{record:?}");
    assert_eq!(record.helpers.len(), 1, "{record:?}");
    assert_ne!(record.helpers, strings(&["S1"]), "{record:?}");
    let g = sim.fleet().robot("S2").unwrap().team_graph().unwrap();
    assert!(job_layer_done(&g), "the graph says the job is done");
    assert!(!robots_in(&g).contains("S1"), "S1 left the robot layer");
}

/// A helper lost while it holds a box: the world drops the box beside the lost robot's body
/// (`World::power_down`), the team no longer takes it as located, looks for it, and the
/// replacement picks it up; the job ends done. (Before, the new plan grasped at the box's
/// old place and the job failed: "robot `S1`'s component 1 holds it".)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_helper_lost_holding_a_box_drops_it_and_the_job_ends_done() {
    let (s, sim, decisions) = slow_sim_watching("jobslostbox", "S2").await;
    let lose_the_helper = async {
        let r = committed(&decisions).await;
        assert_eq!(r.helpers, strings(&["S1"]), "{r:?}");
        let held = loop {
            let body = sim.world().with_world(|w| w.body("S1")).unwrap();
            if let Some((_, b)) = body.holding.first() {
                break b.clone();
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        };
        close_robot(&sim, "S1").await;
        held
    };
    let what = "job2 with a helper lost holding a box";
    let (record, held) = job2_to_s2_while(&sim, &s, what, lose_the_helper).await;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert!(record.rounds > 1, "a replacement round ran: {record:?}");
    assert!(!record.helpers.contains(&"S1".to_string()), "{record:?}");
    // S1's body stays where it stopped, holding nothing (the site, cleared at the end, took
    // the box with it).
    let s1 = sim.world().with_world(|w| w.body("S1")).unwrap();
    assert!(s1.holding.is_empty(), "{held}: {s1:?}");
    let g = sim.fleet().robot("S2").unwrap().team_graph().unwrap();
    assert!(job_layer_done(&g), "the graph says the job is done");
}

/// A subcontract hands the job over: the helper does it as its own agent, and the robot
/// that received it is free (idle) while the helper works; it reports the job done when
/// the helper does.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_subcontract_hands_the_job_over_and_frees_the_agent() {
    let (s, sim, decisions) = slow_sim_watching("jobsover", "S2").await;
    let watch = async {
        let r = committed(&decisions).await;
        assert_eq!(r.mode, Some(WorkingMode::Subcontract), "{r:?}");
        // While S1 works, S2 is free.
        loop {
            let (s2, s1) = (
                sim.fleet().robot("S2").unwrap().state(),
                sim.fleet().robot("S1").unwrap().state(),
            );
            if s2 == RobotState::Idle {
                assert!(
                    matches!(s1, RobotState::Agent | RobotState::Busy),
                    "S1 works the job: {s1:?}"
                );
                return;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    };
    let job = s.job("job2").unwrap();
    let (record, ()) = within("job2 subcontracted", async {
        tokio::join!(
            sim.run_job(JobRun {
                job,
                agent: "S2",
                method: Method::Active,
                chain: false,
                mode: None,
            }),
            watch
        )
    })
    .await;
    let record = record.unwrap();
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert_eq!(record.helpers, strings(&["S1"]), "{record:?}");
    assert!(
        record.completion_s.unwrap() > 0.0 && record.actions > 0,
        "{record:?}"
    );
    // The job's graph is S1's: it led the job.
    let g = sim.fleet().robot("S1").unwrap().team_graph().unwrap();
    assert!(job_layer_done(&g));
    assert_eq!(robots_in(&g), BTreeSet::from(["S1".to_string()]));
}

/// Every record on the fleet's decision keys: declared before a job is offered, so that
/// [`finals_of`] can count its final records.
async fn all_records(sim: &Simulation) -> Decisions {
    let key = sim.fleet().keys().all_decisions();
    within("records", async {
        sim.fleet().client().declare_subscriber(key).await
    })
    .await
    .unwrap()
}

/// The final records (not `committed`) of offer `offer_id` published so far (and in the
/// next half second).
async fn finals_of(records: &Decisions, offer_id: u64) -> Vec<JobRecord> {
    use capmesh_protocol::{wire, Message};
    let mut out = Vec::new();
    while let Ok(Ok(sample)) =
        tokio::time::timeout(Duration::from_millis(500), records.recv_async()).await
    {
        if let Ok(Message::JobRecord(r)) = wire::decode(&sample.payload().to_bytes()) {
            if r.offer_id == offer_id && r.status != JobStatus::Committed {
                out.push(r);
            }
        }
    }
    out
}

/// Waits until `robot` holds a team graph in which it is a member (the agent shared the
/// team's robot layer): what a member needs to take the job over.
async fn knows_its_team(sim: &Simulation, robot: &str) {
    within("the team's graph reaches the member", async {
        loop {
            let g = sim.fleet().robot(robot).unwrap().team_graph();
            if g.is_some_and(|g| robots_in(&g).contains(robot)) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await
}

/// The agent vanishes in the middle of the job (its session closes: its liveliness token
/// goes): S1, the only surviving member, is the successor (the lowest live id of the team's
/// graph), takes the job over as its agent and finishes it from what the graph knows; the
/// final record says so, and it is the job's one final record.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_lost_mid_job_is_taken_over_by_a_member() {
    let (s, sim, decisions) = slow_sim_watching("jobstakeover", "S2").await;
    let records = all_records(&sim).await;
    let lose_the_agent = async {
        let r = committed(&decisions).await;
        assert_eq!(r.helpers, strings(&["S1"]), "{r:?}");
        knows_its_team(&sim, "S1").await;
        close_robot(&sim, "S2").await;
    };
    let job = s.job("job2").unwrap();
    let (followed, ()) = within("job2 with a lost agent", async {
        tokio::join!(
            sim.run_job_followed(JobRun {
                job,
                agent: "S2",
                method: Method::Passive,
                chain: false,
                mode: None,
            }),
            lose_the_agent
        )
    })
    .await;
    let followed = followed.unwrap();
    let record = &followed.record;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert_eq!(record.agent, "S1", "{record:?}");
    assert_eq!(
        record.history,
        strings(&["taken over by S1 after S2 was lost"]),
        "{record:?}"
    );
    assert_eq!(followed.reoffers, 0, "{followed:?}");
    assert_eq!(followed.lost, strings(&["S2"]), "{followed:?}");
    assert!(record.completion_s.is_some_and(|c| c > 0.0), "{record:?}");
    let s1 = sim.fleet().robot("S1").unwrap();
    assert_eq!(s1.stats().taken_over, 1);
    let g = s1.team_graph().unwrap();
    assert!(job_layer_done(&g), "S1's graph says the job is done");
    assert!(!robots_in(&g).contains("S2"), "S2 left the robot layer");
    let finals = finals_of(&records, record.offer_id).await;
    assert_eq!(finals.len(), 1, "one final record: {finals:?}");
}

/// The agent and its only helper vanish mid-job: no member survives, so whoever offered
/// the job (the simulation, watching the agent's liveliness) re-offers it, with the site as
/// it stands, to the live robot nearest the table (or the next, when that one cannot take
/// it), which starts Phase 1 afresh and finishes it; the final record says so.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_lost_with_its_team_is_re_offered_and_done_by_others() {
    let (s, sim, decisions) = slow_sim_watching("jobsreoffer", "S2").await;
    let records = all_records(&sim).await;
    let lose_the_team = async {
        let r = committed(&decisions).await;
        assert_eq!(r.helpers, strings(&["S1"]), "{r:?}");
        knows_its_team(&sim, "S1").await;
        for id in ["S1", "S2"] {
            close_robot(&sim, id).await;
        }
    };
    let job = s.job("job2").unwrap();
    let (followed, ()) = within("job2 with its team lost", async {
        tokio::join!(
            sim.run_job_followed(JobRun {
                job,
                agent: "S2",
                method: Method::Passive,
                chain: false,
                mode: None,
            }),
            lose_the_team
        )
    })
    .await;
    let followed = followed.unwrap();
    let record = &followed.record;
    assert_eq!(record.status, JobStatus::Done, "{:?}", followed.refusals);
    assert!(
        !["S1", "S2"].contains(&record.agent.as_str()),
        "done by another robot: {record:?}"
    );
    assert!(
        !record.helpers.iter().any(|h| h == "S1" || h == "S2"),
        "{record:?}"
    );
    // The nearest live robot may refuse it or find it infeasible from where it stands; the
    // next one is asked then.
    assert!(followed.reoffers >= 1, "{followed:?}");
    assert_eq!(
        record.history,
        [format!(
            "re-offered to {} after S2 was lost and no member took the job over",
            record.agent
        )],
        "{record:?}"
    );
    assert!(record.completion_s.is_some_and(|c| c > 0.0), "{record:?}");
    let finals = finals_of(&records, record.offer_id).await;
    assert_eq!(finals.len(), 1, "one final record: {finals:?}");
}

/// A subcontracting agent lost *after* it handed the job over: the helper does the job as
/// its own agent, so whoever follows the job takes the helper's final record as the job's
/// (`finished by S1, ...`) instead of re-offering it: the job is done once, by S1.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_subcontracting_agent_lost_after_the_hand_over_does_not_have_the_job_done_twice() {
    let (s, sim, decisions) = slow_sim_watching("jobssubcontractlost", "S2").await;
    let records = all_records(&sim).await;
    let lose_the_agent = async {
        let r = committed(&decisions).await;
        assert_eq!(r.mode, Some(WorkingMode::Subcontract), "{r:?}");
        // S1 works the job as its own agent.
        loop {
            let s1 = sim.fleet().robot("S1").unwrap().state();
            if matches!(s1, RobotState::Agent | RobotState::Busy) {
                break;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        close_robot(&sim, "S2").await;
    };
    let job = s.job("job2").unwrap();
    let (followed, ()) = within("job2 subcontracted, its agent lost", async {
        tokio::join!(
            sim.run_job_followed(JobRun {
                job,
                agent: "S2",
                method: Method::Active,
                chain: false,
                mode: None,
            }),
            lose_the_agent
        )
    })
    .await;
    let followed = followed.unwrap();
    let record = &followed.record;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert_eq!(followed.reoffers, 0, "not re-offered: {followed:?}");
    assert_eq!(
        record.history,
        strings(&["finished by S1, to whom S2 had handed it over, after S2 was lost"]),
        "{record:?}"
    );
    // Nobody else did it: no other robot's record of this offer says done.
    let finals = finals_of(&records, record.offer_id).await;
    assert!(
        finals
            .iter()
            .all(|r| r.status != JobStatus::Done || r.agent == "S2"),
        "{finals:?}"
    );
}

/// The worker threads of the hostile test's own runtime (its robots' tasks run there).
const HOSTILE_THREADS: &str = "hostile-worker";

/// Panics on the hostile test's runtime (robot tasks included: a panic in a spawned task
/// does not fail a test by itself), counted by a hook installed once. Other tests of this
/// binary run on threads of other names and are not counted.
fn count_panics() -> &'static std::sync::atomic::AtomicU64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static PANICS: AtomicU64 = AtomicU64::new(0);
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if std::thread::current().name() == Some(HOSTILE_THREADS) {
                PANICS.fetch_add(1, Ordering::SeqCst);
            }
            default(info);
        }));
    });
    &PANICS
}

/// What a hostile session sends in one burst on every key a robot listens to.
struct Hostile {
    rng: rand::rngs::StdRng,
    /// Real messages it overheard (team graph updates, bodies), to replay out of order.
    heard: Vec<(String, Vec<u8>)>,
}

impl Hostile {
    /// Random bytes, a truncated and a wrong-version encoding of `valid`, an oversized
    /// message, and `valid` itself.
    fn variants(&mut self, valid: &capmesh_protocol::Message) -> Vec<Vec<u8>> {
        use capmesh_protocol::wire;
        use rand::Rng;
        let good = wire::encode(valid).unwrap();
        let len = self.rng.random_range(0..64);
        let random: Vec<u8> = (0..len).map(|_| self.rng.random()).collect();
        let cut = self.rng.random_range(4..good.len().max(5));
        let mut truncated = good.clone();
        truncated.truncate(cut.min(good.len().saturating_sub(1)).max(4));
        let mut version = good.clone();
        version[2] = version[2].wrapping_add(1);
        let mut oversized = good.clone();
        oversized.resize(wire::MAX_MESSAGE_BYTES + 1, 0);
        let mut capmesh_garbage = good[..4].to_vec();
        capmesh_garbage.extend((0..len).map(|_| self.rng.random::<u8>()));
        vec![random, truncated, version, oversized, capmesh_garbage, good]
    }
}

/// While a job runs, a hostile session sends random bytes, truncated, oversized and
/// wrong-version messages, and well-formed but stale or misdirected ones (acceptances and
/// releases with tokens nobody granted, renewals, leaves and steps for teams it is not in,
/// outcomes for actions never asked, replayed team-graph updates in reverse order) on every
/// key a robot listens to: the favor scopes, every robot's `rpc` and `body`, the teams'
/// `odkg`; and it answers on every robot's `act` key before the physics stub does. The job
/// still ends done with its team, the robots count what they dropped, nothing panics, and
/// afterwards every robot is free and the team's members hold the same, finished graph.
#[test]
fn a_hostile_session_does_not_stop_a_job() {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name(HOSTILE_THREADS)
        .enable_all()
        .build()
        .unwrap()
        .block_on(hostile_session_during_a_job());
}

async fn hostile_session_during_a_job() {
    use capmesh_protocol::messages::agent_to_neighbour::{Accept, Release, Renew};
    use capmesh_protocol::messages::driver_to_robot::{Body, Outcome};
    use capmesh_protocol::messages::neighbour_to_agent::Leave;
    use capmesh_protocol::messages::robot_to_driver::{Act, Command};
    use capmesh_protocol::messages::team::Perform;
    use capmesh_protocol::messages::to_robot::JobOffer;
    use capmesh_protocol::Message;
    use rand::{Rng, SeedableRng};
    use std::sync::atomic::{AtomicBool, Ordering};
    let panics = count_panics();
    let panics_before = panics.load(Ordering::SeqCst);
    let (s, sim, _decisions) = slow_sim_watching("jobshostile", "L1").await;
    let keys = sim.fleet().keys().clone();
    let ids = sim_ids(&s);
    let scopes: BTreeSet<String> = sim
        .fleet()
        .robots()
        .values()
        .flat_map(|r| r.scopes().listen.clone())
        .collect();
    let forger = within("hostile session", sim.fleet().open_session())
        .await
        .unwrap();
    // It overhears the teams' graphs and the bodies, to replay them.
    let overheard = within("overhear", async {
        forger.declare_subscriber(keys.all_team_odkg()).await
    })
    .await
    .unwrap();
    // It answers on every robot's `act` key, at once: junk, and outcomes of actions never
    // asked (a wrong id, a wrong robot).
    let act = within("hostile act", async {
        forger.declare_queryable(keys.all_act()).await
    })
    .await
    .unwrap();
    let acting = tokio::spawn(async move {
        let mut n = 0u64;
        while let Ok(query) = act.recv_async().await {
            n += 1;
            let key = query.key_expr().clone();
            let robot = keys_robot(key.as_str());
            let never_asked = Outcome::failed(Body::unknown(&robot), u64::MAX - n, "forged");
            let other_robot = Outcome::failed(Body::unknown("NOBODY"), n, "forged");
            for m in [never_asked, other_robot] {
                let bytes = capmesh_protocol::wire::encode(&Message::Outcome(m)).unwrap();
                let _ = query.reply(key.clone(), bytes).await;
            }
            let _ = query.reply(key.clone(), b"junk".to_vec()).await;
        }
    });
    let stop = AtomicBool::new(false);
    let hostile = async {
        let mut h = Hostile {
            rng: rand::rngs::StdRng::seed_from_u64(12),
            heard: Vec::new(),
        };
        let mut sent = 0u64;
        let job = s.job("job3b").unwrap().clone();
        while !stop.load(Ordering::Relaxed) {
            while let Ok(Some(sample)) = overheard.try_recv() {
                h.heard.push((
                    sample.key_expr().as_str().to_string(),
                    sample.payload().to_bytes().to_vec(),
                ));
            }
            let token: u64 = h.rng.random();
            let agent = ids[h.rng.random_range(0..ids.len())].clone();
            let robot = ids[h.rng.random_range(0..ids.len())].clone();
            let offer = JobOffer {
                offer_id: h.rng.random(),
                job: job.clone(),
                method: Method::Passive,
                chain: false,
                mode: None,
                site: None,
                handed_over_by: None,
                history: Vec::new(),
            };
            let rpc_messages = [
                Message::Accept(Accept {
                    request_id: h.rng.random(),
                    agent: agent.clone(),
                    token,
                    offer,
                    mode: WorkingMode::Assembly,
                    stack: vec![agent.clone(), robot.clone()],
                    executes: true,
                }),
                Message::Release(Release {
                    request_id: 0,
                    agent: agent.clone(),
                    token,
                }),
                Message::Renew(Renew {
                    agent: agent.clone(),
                    token,
                }),
                Message::Leave(Leave {
                    robot: robot.clone(),
                    agent: agent.clone(),
                    token,
                    reason: "forged".into(),
                }),
                Message::Perform(Perform {
                    agent: agent.clone(),
                    token,
                    job: "job3b".into(),
                    act: Act {
                        robot: robot.clone(),
                        action_id: h.rng.random(),
                        command: Command::Detach,
                    },
                }),
                Message::Outcome(Outcome::failed(Body::unknown(&robot), 7, "never asked")),
            ];
            let mut queries = Vec::new();
            for m in &rpc_messages {
                for bytes in h.variants(m) {
                    // As the robot the message names, so that its token is what is tried.
                    queries.push((keys.rpc(&robot, m.sender().unwrap_or("forger")), bytes));
                }
            }
            let ask = Message::Ack; // not an Ask: unexpected on a scope
            for scope in &scopes {
                for bytes in h.variants(&ask) {
                    queries.push((keys.favor(scope, "forger"), bytes));
                }
            }
            for (key, bytes) in queries {
                sent += 1;
                if let Ok(replies) = forger
                    .get(&key)
                    .payload(bytes)
                    .target(zenoh::query::QueryTarget::All)
                    .consolidation(zenoh::query::ConsolidationMode::None)
                    .timeout(Duration::from_millis(500))
                    .await
                {
                    // Do not wait for the answers: the next burst goes out at once.
                    drop(replies);
                }
            }
            // Puts: on the body of a robot, and on the teams' graphs (replayed, newest
            // first, and mangled).
            let body = Message::Body(Body::unknown("NOBODY"));
            for bytes in h.variants(&body) {
                sent += 1;
                let _ = forger.put(keys.body(&robot), bytes).await;
            }
            let replays: Vec<(String, Vec<u8>)> = h.heard.iter().rev().take(8).cloned().collect();
            for (key, bytes) in replays {
                sent += 2;
                let _ = forger.put(&key, bytes.clone()).await;
                let mut cut = bytes;
                cut.truncate(cut.len() / 2);
                let _ = forger.put(&key, cut).await;
            }
            for bytes in h.variants(&Message::Hello) {
                sent += 1;
                let _ = forger.put(keys.team_odkg("L1"), bytes).await;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        sent
    };
    let job = s.job("job3b").unwrap();
    let (record, sent) = within("job3b under a hostile session", async {
        tokio::join!(
            async {
                let r = sim
                    .run_job(JobRun {
                        job,
                        agent: "L1",
                        method: Method::Passive,
                        chain: false,
                        mode: None,
                    })
                    .await;
                stop.store(true, Ordering::Relaxed);
                r
            },
            hostile
        )
    })
    .await;
    acting.abort();
    let record = record.unwrap();
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert_eq!(record.stack, strings(&["L1", "M1"]), "{record:?}");
    assert!(sent > 100, "the hostile session sent only {sent} messages");
    // Everyone counted what it dropped, by reason.
    let mut dropped: BTreeMap<String, u64> = BTreeMap::new();
    for robot in sim.fleet().robots().values() {
        for (why, n) in robot.stats().dropped {
            *dropped.entry(why).or_default() += n;
        }
    }
    for why in [
        "malformed",
        "version",
        "too_large",
        "not_capmesh",
        "unexpected",
        "refused",
    ] {
        assert!(
            dropped.get(why).is_some_and(|&n| n > 0),
            "{why}: {dropped:?}"
        );
    }
    // Nobody was taken into a team it should not be in, and the team agrees on its graph.
    tokio::time::sleep(Duration::from_millis(500)).await;
    for (id, robot) in sim.fleet().robots() {
        assert_eq!(robot.team_of(), None, "{id}");
        assert_eq!(robot.state(), RobotState::Idle, "{id}");
    }
    let agent_graph = sim.fleet().robot("L1").unwrap().team_graph().unwrap();
    assert!(job_layer_done(&agent_graph));
    assert_eq!(
        robots_in(&agent_graph),
        BTreeSet::from(["L1".into(), "M1".into()])
    );
    assert_eq!(layers(&agent_graph).job, job_layer_of(&s, "job3b"));
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    let helper = sim.fleet().robot("M1").unwrap();
    while helper.team_graph().as_ref() != Some(&agent_graph)
        && tokio::time::Instant::now() < deadline
    {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(helper.team_graph().as_ref(), Some(&agent_graph));
    assert_eq!(panics.load(Ordering::SeqCst), panics_before, "a panic");
    eprintln!("hostile: {sent} messages sent, robots dropped {dropped:?}");
    let _ = forger.close().await;
    within("stop", sim.stop()).await;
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

/// One record of the paper's scenario, as the secure-vs-plain test compares them.
type Row = (
    String,
    String,
    Method,
    JobStatus,
    Option<WorkingMode>,
    Vec<String>,
    Vec<String>,
);

/// Every injection of the paper's scenario run once to its final record, on a fleet with
/// the certificates of `secure`, with each record's reason (for the failure message).
async fn scenario_outcomes(secure: Option<std::path::PathBuf>) -> Vec<(Row, Option<String>)> {
    let (s, sim) = paper_sim_secure("paper-secure", secure.clone()).await;
    assert_eq!(sim.fleet().secure().is_some(), secure.is_some());
    let proto = if secure.is_some() { "quic/" } else { "tcp/" };
    assert!(
        sim.fleet().endpoints().iter().all(|e| e.starts_with(proto)),
        "{:?}",
        sim.fleet().endpoints()
    );
    let mut records = Vec::new();
    for inj in &s.injections {
        let spec = s.job(&inj.job).unwrap();
        let outcome = within(
            &inj.job,
            sim.run_job(JobRun {
                job: spec,
                agent: &inj.agent,
                method: inj.method,
                chain: false,
                mode: None,
            }),
        )
        .await;
        // A job that got no record at all is a difference like any other (and says why).
        records.push(match outcome {
            Ok(r) => (
                (
                    r.job.clone(),
                    r.agent.clone(),
                    r.method,
                    r.status,
                    r.mode,
                    r.helpers.clone(),
                    r.stack.clone(),
                ),
                r.reason.clone(),
            ),
            Err(e) => (
                (
                    inj.job.clone(),
                    format!("{}: {e:#}", inj.agent),
                    inj.method,
                    JobStatus::Failed,
                    None,
                    Vec::new(),
                    Vec::new(),
                ),
                None,
            ),
        });
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    within("stop", sim.stop()).await;
    records
}

/// The records that differ, each with the secure one's reason.
fn differences(plain: &[(Row, Option<String>)], secure: &[(Row, Option<String>)]) -> Vec<String> {
    plain
        .iter()
        .zip(secure)
        .filter(|((a, _), (b, _))| a != b)
        .map(|((a, _), (b, why))| {
            let why = why.as_deref().unwrap_or("no reason given");
            format!("plain {a:?}\n  secure {b:?} ({why})")
        })
        .collect()
}

/// The paper's scenario (every injection run to its final record) on mutual TLS with the
/// fleet's access control (`capmesh sim --secure`: a temporary fleet directory, QUIC links,
/// the embedded router enforcing the rules on every robot's, the operator's and the physics
/// stub's session) reaches the same decisions and outcomes as on plain TCP, each job run
/// once. (On zenoh 1.10.2's TLS links it did not: a link now and then failed a write and was
/// closed, losing what was in flight; `docs/security.md`, "QUIC, not TLS over TCP".)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_paper_scenario_decides_the_same_over_mtls_and_access_control() {
    let s = paper();
    let ids: Vec<String> = s.robots.iter().map(|r| r.id.clone()).collect();
    let dir = capmesh_orchestrator::credentials::temporary("paper-secure", &ids).unwrap();
    let plain = scenario_outcomes(None).await;
    assert_eq!(plain.len(), s.injections.len());
    assert!(
        plain.iter().filter(|(r, _)| r.3 == JobStatus::Done).count() >= 8,
        "{plain:?}"
    );
    let secure = scenario_outcomes(Some(dir.path().to_path_buf())).await;
    let differ = differences(&plain, &secure);
    assert!(
        differ.is_empty(),
        "plain TCP vs mTLS + ACL:\n{}",
        differ.join("\n")
    );
}

/// [`paper_sim`] with the certificates of `secure` (mutual TLS and access control).
async fn paper_sim_secure(
    name: &str,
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
        ..SimOptions::default()
    };
    let sim = within("start", Simulation::start(members, opts))
        .await
        .unwrap();
    (scenario, sim)
}
