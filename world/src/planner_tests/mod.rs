//! The Phase 2 planner ([`capmesh_core::plan`]) run against the real physics stub
//! ([`crate::physics::World`]): every action a lane asks for is submitted to the world and
//! stepped to its end, its outcome recorded and its observations applied to the team's
//! ODKG, as `capmesh_agent`'s execution does over the mesh. Unit tests of this crate's lib
//! (no test binary of their own): the builders and the run loop here, the tests by what they
//! check in [`paper_jobs`] and [`knowledge`].

use crate::physics::{World, WorldConfig};
use crate::testing::paper as paper_scenario;
use capmesh_core::control::Action;
use capmesh_core::odkg::{
    side_by_side_observations, tower_observations, Edge, Node, NodeKey, ObjectAttributes,
    ObjectNode, Observation, Odkg, Relation,
};
use capmesh_core::plan::{
    goal, hot_boxes, initial_observations, observations, site_graph, LaneStep, Phase, PlanError,
    Planner, Roster, Step, DOCK_WITHIN_UNITS,
};
use capmesh_core::{decide, DecideOptions, Method, WorkingMode};
use capmesh_protocol::messages::driver_to_robot::{Body, Outcome, Seen};
use capmesh_protocol::messages::robot_to_driver::{Act, Command};
use capmesh_protocol::messages::to_robot::Site;
use capmesh_protocol::{JobSpec, RobotSpec, TaskSpec};
use std::collections::{BTreeMap, BTreeSet};

fn on(a: &str, b: &str) -> Edge {
    Edge::objects(Relation::On, a, b).unwrap()
}

/// The paper's robots `ids` and its job `job`.
fn paper_robots_and_job<const N: usize>(
    ids: [&str; N],
    job: &str,
) -> ([&'static RobotSpec; N], &'static JobSpec) {
    let s = paper_scenario();
    (ids.map(|id| s.robot(id).unwrap()), s.job(job).unwrap())
}

/// A world with `robots` on the floor and the site of job `job`, laid out by the world
/// (prefix `<job>#1`, ids as the agent sees them): `boxes` boxes, the first `hot` of them
/// hot, on a table `height` high at [0, 0]; the place at [10, 0].
fn setup(
    job: &str,
    boxes: u32,
    hot: u32,
    height: f64,
    robots: &[(&RobotSpec, [f64; 2])],
) -> (World, Site) {
    let mut world = World::new(WorldConfig::default());
    for (r, [x, z]) in robots {
        let mut r = (*r).clone();
        r.battery_pct = 100.0;
        world.add_robot(&r, [*x, *z, 0.0]).unwrap();
    }
    let task = TaskSpec {
        boxes,
        hot_boxes: hot,
        table_height_units: height,
    };
    let site = world.add_site(&format!("{job}#1"), &task, [0.0, 0.0], [10.0, 0.0]);
    (world, site)
}

/// The site of job `job` as [`setup`] lays it out, with no robots.
fn site_of(job: &str, boxes: u32, height: f64) -> Site {
    setup(job, boxes, 0, height, &[]).1
}

/// The team's ODKG at the start: its robot layer and the site.
fn knowledge(team: &Roster, site: &Site) -> Odkg {
    let members: Vec<&RobotSpec> = team.members.iter().collect();
    let robots = if team.mode == WorkingMode::Assembly {
        tower_observations(&members)
    } else {
        side_by_side_observations(&members)
    };
    let mut g = Odkg::new();
    g.observe_all(
        &team.agent,
        robots.into_iter().chain(initial_observations(site)),
    )
    .unwrap();
    g
}

/// A plan for `team` at `site`, with the team's ODKG at the start.
fn plan_for(job: &JobSpec, team: Roster, site: &Site) -> Result<Planner, PlanError> {
    let k = knowledge(&team, site);
    Planner::new(job, team, site, &k)
}

/// Every member's body as the world has it.
fn bodies(world: &World, team: &Roster) -> BTreeMap<String, Body> {
    team.members
        .iter()
        .filter_map(|m| world.body(&m.id).map(|b| (m.id.clone(), b)))
        .collect()
}

/// Submits `step` to the world and steps the world until the action ends.
fn act(world: &mut World, step: &Step, action_id: u64) -> Outcome {
    let act = Act {
        robot: step.robot.clone(),
        action_id,
        command: step.command.clone(),
    };
    if let Err(outcome) = world.submit(act) {
        return outcome;
    }
    for _ in 0..200_000 {
        if let Some(o) = world
            .step()
            .into_iter()
            .find(|o| o.robot == step.robot && o.action_id == action_id)
        {
            return o;
        }
    }
    panic!("action {action_id} of {} never ended: {step:?}", step.robot);
}

/// What a run did.
struct Run {
    steps: Vec<Step>,
    ends: Vec<LaneStep>,
    /// The index of the step after which the ODKG said "done".
    done_at: Option<usize>,
    knowledge: Odkg,
}

fn run(planner: &mut Planner, world: &mut World, knowledge: Odkg) -> Run {
    run_with(planner, world, knowledge, |_, _| {})
}

/// Asks every lane in turn for a step, executes it in the world (after `before`), records
/// it and applies its observations, until every lane has finished or failed.
fn run_with(
    planner: &mut Planner,
    world: &mut World,
    mut knowledge: Odkg,
    mut before: impl FnMut(&mut World, &Step),
) -> Run {
    let n = planner.lanes();
    let team = planner.roster().clone();
    let mut ends: Vec<Option<LaneStep>> = vec![None; n];
    let (mut steps, mut done_at) = (Vec::new(), None);
    for _ in 0..500 {
        if ends.iter().all(Option::is_some) {
            break;
        }
        for (lane, end) in ends.iter_mut().enumerate() {
            if end.is_some() {
                continue;
            }
            match planner.next(lane, &knowledge, &bodies(world, &team)) {
                LaneStep::Act(step) => {
                    assert_eq!(step.lane, lane);
                    before(world, &step);
                    let outcome = act(world, &step, steps.len() as u64 + 1);
                    planner.record(&step, &outcome);
                    knowledge
                        .observe_all(&step.robot, observations(&step, &outcome))
                        .unwrap();
                    steps.push(step);
                    if done_at.is_none() && planner.done(&knowledge) {
                        done_at = Some(steps.len() - 1);
                    }
                }
                other => *end = Some(other),
            }
        }
    }
    Run {
        steps,
        ends: ends
            .into_iter()
            .map(|e| e.expect("every lane ends"))
            .collect(),
        done_at,
        knowledge,
    }
}

/// A `Detect` with `robot`'s component `component`, no context.
fn detect_step(robot: &str, component: u32) -> Step {
    Step {
        lane: 0,
        robot: robot.into(),
        command: Command::Detect { component },
        action: Action::Detect,
        route: None,
        why: String::new(),
        phase: Phase::Work,
        object: None,
        support: None,
        known_hot: BTreeSet::new(),
        support_load: 0,
    }
}

fn target(step: &Step) -> String {
    step.route
        .as_ref()
        .map(|r| r.target.to_string())
        .unwrap_or_default()
}

fn of(steps: &[Step], action: Action) -> Vec<&Step> {
    steps.iter().filter(|s| s.action == action).collect()
}

fn object_id(step: &Step) -> &str {
    step.object.as_ref().map_or("", |o| o.id.as_str())
}

mod knowledge;
mod paper_jobs;
