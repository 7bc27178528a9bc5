//! The Phase 2 planner ([`capmesh_core::plan`]) run against the real physics stub
//! ([`crate::physics::World`]): every action a lane asks for is submitted to the world and
//! stepped to its end, its outcome recorded and its observations applied to the team's
//! ODKG, as `capmesh_agent`'s execution does over the mesh. Unit tests of this crate's lib
//! (no test binary of their own).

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

#[test]
fn solo_job_2_moves_detects_grasps_and_releases_each_box() {
    let s = paper_scenario();
    let (m2, job) = (s.robot("M2").unwrap(), s.job("job2").unwrap());
    let (mut world, site) = setup("job2", 2, 0, 2.0, &[(m2, [-6.0, 6.0])]);
    let team = Roster::solo(m2, Method::Passive);
    let mut planner = Planner::new(job, team.clone(), &site, &knowledge(&team, &site)).unwrap();
    assert_eq!(planner.lanes(), 1);
    assert_eq!(planner.table(), "job2#1.table");
    assert_eq!(planner.place(), "job2#1.place");
    assert_eq!(planner.lane_boxes(0), ["job2#1.box1", "job2#1.box2"]);
    let start = knowledge(&team, &site);
    assert!(!planner.done(&start));
    let run = run(&mut planner, &mut world, start);
    assert_eq!(run.ends, [LaneStep::Finished]);

    // move, detect, then per box: move?, grasp, move, release.
    let actions: Vec<Action> = run.steps.iter().map(|s| s.action).collect();
    assert_eq!(actions[..2], [Action::Move, Action::Detect]);
    assert_eq!(object_id(&run.steps[0]), "job2#1.table");
    let skeleton: Vec<Action> = actions
        .iter()
        .copied()
        .filter(|a| *a != Action::Move)
        .collect();
    use Action::{Detect, Grasp, Release};
    assert_eq!(skeleton, [Detect, Grasp, Release, Grasp, Release]);
    for (i, step) in run.steps.iter().enumerate() {
        match step.action {
            Action::Release => {
                let before = &run.steps[i - 1];
                assert_eq!(
                    (before.action, object_id(before)),
                    (Action::Move, "job2#1.place")
                );
            }
            Action::Grasp => assert!(matches!(
                run.steps[i - 1].action,
                Action::Move | Action::Detect | Action::Release
            )),
            _ => {}
        }
    }
    assert!(run.steps.len() <= 2 + 2 * 4, "{actions:?}");

    // Everything by M2: its camera, its gripper, its wheels.
    assert!(run.steps.iter().all(|s| s.robot == "M2"));
    assert!(of(&run.steps, Action::Grasp)
        .iter()
        .all(|s| target(s) == "M2#1"));
    assert!(of(&run.steps, Action::Move)
        .iter()
        .all(|s| target(s) == "M2#2"));
    assert_eq!(target(&run.steps[1]), "M2#0");
    let grasped: Vec<&Command> = of(&run.steps, Action::Grasp)
        .iter()
        .map(|s| &s.command)
        .collect();
    assert_eq!(
        grasped,
        [
            &Command::Grasp {
                component: 1,
                object: "job2#1.box1".into()
            },
            &Command::Grasp {
                component: 1,
                object: "job2#1.box2".into()
            }
        ]
    );

    // The ODKG says the job is done, with the last release.
    assert_eq!(run.done_at, Some(run.steps.len() - 1));
    let goal = planner.goal(&run.knowledge);
    assert!(run.knowledge.completion(&goal).done());
    for b in planner.boxes() {
        assert!(run.knowledge.contains_edge(&on(b, "job2#1.place")));
    }
    // Where each box landed, the team knows by the world's own landing rule.
    for b in planner.boxes() {
        let Some(Node::Object(known)) = run.knowledge.node(&NodeKey::Object(b.clone())) else {
            panic!("the team lost {b}")
        };
        let there = &world.object(b).unwrap().attributes;
        assert_eq!(known.attributes.location, there.location, "{b}");
    }
    // Asking again: still finished.
    assert_eq!(
        planner.next(0, &run.knowledge, &bodies(&world, planner.roster())),
        LaneStep::Finished
    );
}

#[test]
fn partnership_splits_the_boxes_and_each_lane_keeps_to_its_robot() {
    let s = paper_scenario();
    let (m2, m1, job) = (
        s.robot("M2").unwrap(),
        s.robot("M1").unwrap(),
        s.job("job2").unwrap(),
    );
    let d = decide(Method::Passive, m2, &[m1], job, &DecideOptions::default());
    assert_eq!(d.mode, Some(WorkingMode::Partnership));
    let team = Roster::from_decision(&d, &s.robots).unwrap();
    let ids: Vec<&str> = team.members.iter().map(|m| m.id.as_str()).collect();
    assert_eq!(ids, ["M2", "M1"]);
    let (mut world, site) = setup("job2", 4, 0, 2.0, &[(m2, [-6.0, 6.0]), (m1, [6.0, -6.0])]);
    let mut planner = Planner::new(job, team.clone(), &site, &knowledge(&team, &site)).unwrap();
    assert_eq!(planner.lanes(), 2);
    assert_eq!(planner.lane_members(0), ["M2"]);
    assert_eq!(planner.lane_boxes(0), ["job2#1.box1", "job2#1.box3"]);
    assert_eq!(planner.lane_boxes(1), ["job2#1.box2", "job2#1.box4"]);
    let run = run(&mut planner, &mut world, knowledge(&team, &site));
    assert_eq!(run.ends, [LaneStep::Finished, LaneStep::Finished]);

    for (lane, robot) in [(0, "M2"), (1, "M1")] {
        let steps: Vec<&Step> = run.steps.iter().filter(|s| s.lane == lane).collect();
        for step in &steps {
            assert_eq!(step.robot, robot);
            let route = step.route.as_ref().unwrap();
            assert_eq!(route.target.member, robot);
            assert!(route.path.iter().all(|p| p.starts_with(robot)), "{route:?}");
        }
        let grasped: BTreeSet<&str> = steps
            .iter()
            .filter_map(|s| match &s.command {
                Command::Grasp { object, .. } => Some(object.as_str()),
                _ => None,
            })
            .collect();
        let mine: BTreeSet<&str> = planner
            .lane_boxes(lane)
            .iter()
            .map(|b| b.as_str())
            .collect();
        assert_eq!(grasped, mine);
        assert_eq!(
            steps.iter().filter(|s| s.action == Action::Release).count(),
            2
        );
    }
    assert!(planner.done(&run.knowledge));
}

#[test]
fn subcontract_works_with_the_helper_alone() {
    let s = paper_scenario();
    let (s2, s1, job) = (
        s.robot("S2").unwrap(),
        s.robot("S1").unwrap(),
        s.job("job2").unwrap(),
    );
    let d = decide(Method::Active, s2, &[s1], job, &DecideOptions::default());
    assert_eq!(d.mode, Some(WorkingMode::Subcontract));
    let team = Roster::from_decision(&d, &s.robots).unwrap();
    assert_eq!(team.agent, "S2");
    let (mut world, site) = setup("job2", 2, 0, 2.0, &[(s1, [-3.0, 5.0])]);
    let mut planner = Planner::new(job, team.clone(), &site, &knowledge(&team, &site)).unwrap();
    assert_eq!((planner.lanes(), planner.lane_members(0)), (1, vec!["S1"]));
    let run = run(&mut planner, &mut world, knowledge(&team, &site));
    assert_eq!(run.ends, [LaneStep::Finished]);
    assert!(run.steps.iter().all(|s| s.robot == "S1"));
    assert!(planner.done(&run.knowledge));
}

#[test]
fn job_3b_l_and_m_gather_then_m_grasps_l_drives_then_detach() {
    let s = paper_scenario();
    let (l1, m1, job) = (
        s.robot("L1").unwrap(),
        s.robot("M1").unwrap(),
        s.job("job3b").unwrap(),
    );
    let d = decide(Method::Passive, l1, &[m1], job, &DecideOptions::default());
    assert_eq!(d.stack, ["L1", "M1"]);
    let team = Roster::from_decision(&d, &s.robots).unwrap();
    let (mut world, site) = setup("job3b", 2, 0, 8.0, &[(l1, [-8.0, 5.0]), (m1, [-3.0, 8.0])]);
    let mut planner = Planner::new(job, team.clone(), &site, &knowledge(&team, &site)).unwrap();
    assert_eq!(planner.lanes(), 1);
    assert_eq!(planner.lane_members(0), ["L1", "M1"]);
    let run = run(&mut planner, &mut world, knowledge(&team, &site));
    assert_eq!(run.ends, [LaneStep::Finished]);
    let steps = &run.steps;

    // Gathering first: L1 (the lower, mobile) drives to M1, M1 climbs onto L1.
    assert_eq!(
        (steps[0].phase, steps[0].robot.as_str(), steps[0].action),
        (Phase::Gather, "L1", Action::Move)
    );
    assert_eq!(
        steps[0].command,
        Command::MoveTo {
            goal_units: [-3.0, 8.0],
            within_units: DOCK_WITHIN_UNITS
        }
    );
    assert_eq!(
        (steps[1].phase, steps[1].robot.as_str()),
        (Phase::Gather, "M1")
    );
    assert_eq!(steps[1].command, Command::Assemble { onto: "L1".into() });
    assert!(steps[2..].iter().all(|s| s.phase != Phase::Gather));

    // The work: L1's camera looks, M1's gripper (lifted to 8) grasps and releases, L1's
    // wheels drive the tower.
    let work: Vec<&Step> = steps.iter().filter(|s| s.phase == Phase::Work).collect();
    assert_eq!(work[0].action, Action::Move);
    for step in &work {
        match step.action {
            Action::Move => {
                assert_eq!((step.robot.as_str(), target(step)), ("L1", "L1#2".into()))
            }
            Action::Grasp | Action::Release => {
                assert_eq!((step.robot.as_str(), target(step)), ("M1", "M1#1".into()))
            }
            Action::Detect => assert_eq!(target(step), "L1#0"),
            other => panic!("{other:?} in the work"),
        }
    }
    assert_eq!(of(steps, Action::Grasp).len(), 2);

    // Detach at the end, after the ODKG says the job is done.
    let last = steps.last().unwrap();
    assert_eq!(
        (last.phase, last.robot.as_str(), &last.command),
        (Phase::Detach, "M1", &Command::Detach)
    );
    assert_eq!(of(steps, Action::Detach).len(), 1);
    assert!(run.done_at.unwrap() < steps.len() - 1);
    assert_eq!(world.body("M1").unwrap().carried_by, None);
    assert!(planner.done(&run.knowledge));
}

#[test]
fn job_5_heat_from_o1_grasp_by_m1_wheels_of_l1_hot_box_stays() {
    let s = paper_scenario();
    let (l1, m1, o1, job) = (
        s.robot("L1").unwrap(),
        s.robot("M1").unwrap(),
        s.robot("O1").unwrap(),
        s.job("job5").unwrap(),
    );
    let d = decide(
        Method::Active,
        l1,
        &[m1, o1],
        job,
        &DecideOptions::default(),
    );
    assert_eq!(d.stack, ["L1", "M1", "O1"]);
    let team = Roster::from_decision(&d, &s.robots).unwrap();
    // The world makes its first boxes hot: box1 here (the fake world of the planner's old
    // tests made box2 hot; the behaviour asserted is the same with the boxes' roles swapped).
    let (mut world, site) = setup(
        "job5",
        2,
        1,
        8.0,
        &[(l1, [-8.0, 6.0]), (m1, [-4.0, 8.0]), (o1, [-2.0, 4.0])],
    );
    let mut planner = Planner::new(job, team.clone(), &site, &knowledge(&team, &site)).unwrap();
    let run = run(&mut planner, &mut world, knowledge(&team, &site));
    assert_eq!(run.ends, [LaneStep::Finished]);
    let steps = &run.steps;

    // Top-down: M1 drives to O1 (immobile), O1 climbs onto M1; L1 drives to M1, M1
    // (carrying O1) climbs onto L1.
    let gather: Vec<(&str, &Command)> = steps
        .iter()
        .filter(|s| s.phase == Phase::Gather)
        .map(|s| (s.robot.as_str(), &s.command))
        .collect();
    assert_eq!(gather.len(), 4);
    assert_eq!(
        gather[0],
        (
            "M1",
            &Command::MoveTo {
                goal_units: [-2.0, 4.0],
                within_units: DOCK_WITHIN_UNITS
            }
        )
    );
    assert_eq!(gather[1], ("O1", &Command::Assemble { onto: "M1".into() }));
    assert_eq!(gather[2].0, "L1");
    assert_eq!(gather[3], ("M1", &Command::Assemble { onto: "L1".into() }));

    // Detection: a type-1 camera and O1's heat sensor (last).
    let detects: Vec<String> = of(steps, Action::Detect)
        .iter()
        .map(|s| target(s))
        .collect();
    assert_eq!(detects, ["L1#0", "O1#0"]);
    // The safe box only, with M1's gripper; L1's wheels.
    let grasps = of(steps, Action::Grasp);
    assert_eq!(grasps.len(), 1);
    assert_eq!(
        grasps[0].command,
        Command::Grasp {
            component: 1,
            object: "job5#1.box2".into()
        }
    );
    assert_eq!(target(grasps[0]), "M1#1");
    // Routed from the sensor that last saw the box: O1#0 -> O1 -> M1 -> M1#1.
    assert_eq!(
        grasps[0].route.as_ref().unwrap().path,
        ["O1#0", "O1", "M1", "M1#1"]
    );
    for step in steps
        .iter()
        .filter(|s| s.phase == Phase::Work && s.action == Action::Move)
    {
        assert_eq!((step.robot.as_str(), target(step)), ("L1", "L1#2".into()));
    }

    // The hot box stays on the table, known hot; the job is done; the tower comes apart
    // top first.
    let k = &run.knowledge;
    assert!(k.contains_edge(&on("job5#1.box1", "job5#1.table")));
    assert!(k.contains_edge(&on("job5#1.box2", "job5#1.place")));
    assert_eq!(hot_boxes(k), BTreeSet::from(["job5#1.box1".to_string()]));
    assert!(planner.done(k));
    let detach: Vec<&str> = of(steps, Action::Detach)
        .iter()
        .map(|s| s.robot.as_str())
        .collect();
    assert_eq!(detach, ["O1", "M1"]);
    assert!(run.done_at.unwrap() < steps.len() - 2);
}

#[test]
fn job_1_m_drives_to_immobile_o1_and_its_heat_sensor_finds_the_safe_box() {
    let s = paper_scenario();
    let (m1, o1, job) = (
        s.robot("M1").unwrap(),
        s.robot("O1").unwrap(),
        s.job("job1").unwrap(),
    );
    let d = decide(Method::Passive, m1, &[o1], job, &DecideOptions::default());
    assert_eq!(d.mode, Some(WorkingMode::Assembly));
    assert_eq!(d.stack, ["M1", "O1"]);
    let team = Roster::from_decision(&d, &s.robots).unwrap();
    let (mut world, site) = setup("job1", 2, 1, 2.0, &[(m1, [-6.0, 4.0]), (o1, [-2.0, 3.0])]);
    let mut planner = Planner::new(job, team.clone(), &site, &knowledge(&team, &site)).unwrap();
    let run = run(&mut planner, &mut world, knowledge(&team, &site));
    assert_eq!(run.ends, [LaneStep::Finished]);
    let steps = &run.steps;
    assert_eq!(
        (steps[0].robot.as_str(), &steps[0].command),
        (
            "M1",
            &Command::MoveTo {
                goal_units: [-2.0, 3.0],
                within_units: DOCK_WITHIN_UNITS
            }
        )
    );
    assert_eq!(steps[1].command, Command::Assemble { onto: "M1".into() });
    assert_eq!(steps[1].robot, "O1");
    // Only the level-3 sensor can do the job's detection.
    assert!(of(steps, Action::Detect)
        .iter()
        .all(|s| target(s) == "O1#0"));
    let grasps = of(steps, Action::Grasp);
    assert_eq!(grasps.len(), 1);
    assert_eq!(object_id(grasps[0]), "job1#1.box2");
    assert_eq!(target(grasps[0]), "M1#1");
    assert!(run
        .knowledge
        .contains_edge(&on("job1#1.box1", "job1#1.table")));
    assert!(planner.done(&run.knowledge));
}

#[test]
fn teams_that_cannot_do_the_site_are_plan_errors() {
    let s = paper_scenario();
    let (m1, job3b) = (s.robot("M1").unwrap(), s.job("job3b").unwrap());
    // M alone reaches 3.
    let e = plan_for(
        job3b,
        Roster::solo(m1, Method::Passive),
        &site_of("job3b", 1, 8.0),
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "no member of the team can reach height 8 (its highest gripper reaches 3)"
    );
    // Nobody drives: O3 below, O1 above.
    let immobile = Roster {
        agent: "O3".into(),
        mode: WorkingMode::Assembly,
        method: Method::Passive,
        members: vec![
            s.robot("O3").unwrap().clone(),
            s.robot("O1").unwrap().clone(),
        ],
        stack: vec!["O3".into(), "O1".into()],
    };
    let e = plan_for(s.job("job1").unwrap(), immobile, &site_of("job1", 1, 1.0)).unwrap_err();
    assert_eq!(
        e,
        PlanError::CannotMeet {
            upper: "O1".into(),
            lower: "O3".into()
        }
    );
    assert!(e
        .to_string()
        .starts_with("two members without locomotion cannot meet"));
    // No heat sensor for Job 1.
    let e = plan_for(
        s.job("job1").unwrap(),
        Roster::solo(m1, Method::Passive),
        &site_of("job1", 1, 1.0),
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "no component of the team can detect as the job requires (perception level 3)"
    );
    // Two tables.
    let mut two = site_of("job2", 1, 1.0);
    let mut table = two.objects[1].clone();
    table.id = "job2#1.table2".into();
    two.objects.push(table);
    let e = plan_for(
        s.job("job2").unwrap(),
        Roster::solo(m1, Method::Passive),
        &two,
    )
    .unwrap_err();
    assert!(matches!(
        e,
        PlanError::SeveralObjects {
            kind: "table",
            count: 2,
            ..
        }
    ));
    // An infeasible decision has no team.
    let d = decide(Method::Passive, m1, &[], job3b, &DecideOptions::default());
    assert!(matches!(
        Roster::from_decision(&d, &s.robots),
        Err(PlanError::Infeasible { .. })
    ));
}

#[test]
fn a_failed_outcome_fails_the_lane_with_its_reason() {
    let s = paper_scenario();
    let (m2, job) = (s.robot("M2").unwrap(), s.job("job2").unwrap());
    let (mut world, site) = setup("job2", 2, 0, 2.0, &[(m2, [-6.0, 6.0])]);
    let team = Roster::solo(m2, Method::Passive);
    let mut planner = Planner::new(job, team.clone(), &site, &knowledge(&team, &site)).unwrap();
    // The fake world of the old tests failed the grasp with "the box slipped"; the real one
    // fails it for a real reason: the battery runs empty just before.
    let run = run_with(
        &mut planner,
        &mut world,
        knowledge(&team, &site),
        |w, step| {
            if step.action == Action::Grasp {
                w.set_battery(&step.robot, 0.0);
            }
        },
    );
    let [LaneStep::Failed(reason)] = &run.ends[..] else {
        panic!("{:?}", run.ends)
    };
    assert!(reason.starts_with("M2 could not grasp"), "{reason}");
    assert!(reason.ends_with("the battery is empty"), "{reason}");
    // The grasp was the last step; asking again gives the same failure.
    assert_eq!(run.steps.last().unwrap().action, Action::Grasp);
    assert_eq!(
        planner.next(0, &run.knowledge, &bodies(&world, planner.roster())),
        LaneStep::Failed(reason.clone())
    );
    assert!(!planner.done(&run.knowledge));
}

#[test]
fn the_planner_reacts_to_what_the_team_already_knows() {
    let s = paper_scenario();
    let (m2, job) = (s.robot("M2").unwrap(), s.job("job2").unwrap());
    let (mut world, site) = setup("job2", 2, 0, 2.0, &[(m2, [-6.0, 6.0])]);
    let team = Roster::solo(m2, Method::Passive);
    let mut k = knowledge(&team, &site);
    let mut planner = Planner::new(job, team.clone(), &site, &k).unwrap();
    // A member saw both boxes, and box1 is on the place already (the world agrees).
    world.put_on("job2#1.box1", "job2#1.place");
    for b in ["job2#1.box1", "job2#1.box2"] {
        let seen = Edge::new(
            Relation::Observe,
            NodeKey::component("M2", 0),
            NodeKey::Object(b.into()),
        )
        .unwrap();
        k.observe("M2", Observation::PutEdge(seen)).unwrap();
    }
    k.observe(
        "M2",
        Observation::RemoveEdge(on("job2#1.box1", "job2#1.table")),
    )
    .unwrap();
    k.observe(
        "M2",
        Observation::PutEdge(on("job2#1.box1", "job2#1.place")),
    )
    .unwrap();
    let run = run(&mut planner, &mut world, k);
    assert_eq!(run.ends, [LaneStep::Finished]);
    // No look, one box.
    assert!(of(&run.steps, Action::Detect).is_empty());
    let grasps = of(&run.steps, Action::Grasp);
    assert_eq!(grasps.len(), 1);
    assert_eq!(object_id(grasps[0]), "job2#1.box2");
    assert!(planner.done(&run.knowledge));
}

#[test]
fn observations_keep_heat_and_goal_follows_kinds() {
    let site = site_of("job5", 2, 8.0);
    let (b1, b2, table, place) = ("job5#1.box1", "job5#1.box2", "job5#1.table", "job5#1.place");
    let objects: BTreeMap<&str, &ObjectNode> =
        site.objects.iter().map(|o| (o.id.as_str(), o)).collect();
    let body = Body {
        robot: "L1".into(),
        pose: [0.0, 3.0, 0.0],
        base_height_units: 0.0,
        height_units: 5.0,
        battery_pct: 100.0,
        carried_by: None,
        holding: Vec::new(),
    };
    let seen = |id: &str, hot_known: bool, hot: bool| Seen {
        object: ObjectNode {
            id: id.into(),
            attributes: ObjectAttributes {
                hot,
                ..objects[id].attributes.clone()
            },
        },
        hot_known,
        on: Some(table.into()),
    };
    // A camera that cannot tell heat sees box2, which the team knows is hot: it stays hot.
    let step = Step {
        known_hot: BTreeSet::from([b2.to_string()]),
        ..detect_step("L1", 0)
    };
    let outcome = Outcome {
        robot: "L1".into(),
        action_id: 1,
        error: None,
        sim_time_s: 1.0,
        seen: vec![
            seen(b1, false, false),
            seen(b2, false, false),
            seen(table, false, false),
        ],
        body: body.clone(),
    };
    let obs = observations(&step, &outcome);
    let hot_of = |obs: &[Observation], id: &str| {
        obs.iter().find_map(|o| match o {
            Observation::PutNode(Node::Object(n)) if n.id == id => Some(n.attributes.hot),
            _ => None,
        })
    };
    assert_eq!(hot_of(&obs, b2), Some(true));
    assert_eq!(hot_of(&obs, b1), Some(false));
    let observe = Edge::new(
        Relation::Observe,
        NodeKey::component("L1", 0),
        NodeKey::Object(b1.into()),
    )
    .unwrap();
    assert!(obs.contains(&Observation::PutEdge(observe)));
    assert!(obs.contains(&Observation::PutEdge(on(b1, table))));
    // A heat sensor says box1 is not hot, box2 is.
    let outcome = Outcome {
        seen: vec![seen(b1, true, false), seen(b2, true, true)],
        ..outcome
    };
    let obs = observations(
        &Step {
            known_hot: BTreeSet::new(),
            ..step
        },
        &outcome,
    );
    assert_eq!(
        (hot_of(&obs, b1), hot_of(&obs, b2)),
        (Some(false), Some(true))
    );
    // A failed action changes nothing.
    let failed = Outcome {
        error: Some("dark".into()),
        ..outcome
    };
    assert!(observations(&detect_step("L1", 0), &failed).is_empty());

    // G_goal by kinds: box2 hot stays on the table.
    let g = goal(&site_graph(&site), &BTreeSet::from([b2.to_string()]));
    let want: BTreeSet<Edge> = [
        on(b1, place),
        on(b2, table),
        on(table, "job5#1.ground"),
        on(place, "job5#1.ground"),
    ]
    .into();
    assert_eq!(g.relations, want);
    assert!(g.objects[b2].hot && !g.objects[b1].hot);
    let initial = site_graph(&site);
    assert!(!initial.completes(&g));
    assert_eq!(
        initial_observations(&site).len(),
        site.objects.len() + site.relations.len()
    );
}

/// Removes a member from the team's robot layer, as the agent's execution does for a member
/// lost mid-job: its components, then its robot node.
fn drop_member(k: &mut Odkg, id: &str) {
    let components: Vec<NodeKey> = k
        .components()
        .filter(|c| c.robot == id)
        .map(|c| NodeKey::component(&c.robot, c.index))
        .collect();
    for c in components {
        k.observe("agent", Observation::RemoveNode(c)).unwrap();
    }
    k.observe("agent", Observation::RemoveNode(NodeKey::Robot(id.into())))
        .unwrap();
}

/// Hardware control is read from the team's shared robot layer: a member dropped from it
/// (after a loss) gets no route and its hardware counts for nothing.
#[test]
fn a_member_dropped_from_the_robot_layer_controls_nothing() {
    let s = paper_scenario();
    let (m2, m1, l1) = (
        s.robot("M2").unwrap(),
        s.robot("M1").unwrap(),
        s.robot("L1").unwrap(),
    );
    // A partnership: M1's lane has nothing left to drive with.
    let job2 = s.job("job2").unwrap();
    let d = decide(Method::Passive, m2, &[m1], job2, &DecideOptions::default());
    let team = Roster::from_decision(&d, &s.robots).unwrap();
    let site = site_of("job2", 4, 2.0);
    let mut k = knowledge(&team, &site);
    drop_member(&mut k, "M1");
    let e = Planner::new(job2, team, &site, &k).unwrap_err();
    assert_eq!(
        e,
        PlanError::CannotMove {
            who: "lane 1 (M1)".into()
        }
    );
    // A tower L1 + M1 for boxes at 8: without M1 in the layer only L1's gripper (at 5) is
    // left; with M1 the gripper that reaches is M1's.
    let job3b = s.job("job3b").unwrap();
    let d = decide(Method::Passive, l1, &[m1], job3b, &DecideOptions::default());
    let team = Roster::from_decision(&d, &s.robots).unwrap();
    let site = site_of("job3b", 2, 8.0);
    let mut k = knowledge(&team, &site);
    let planner = Planner::new(job3b, team.clone(), &site, &k).unwrap();
    assert!(planner.lane_graph(0).unwrap().has_member("M1"));
    drop_member(&mut k, "M1");
    let e = Planner::new(job3b, team, &site, &k).unwrap_err();
    assert_eq!(
        e.to_string(),
        "no member of the team can reach height 8 (its highest gripper reaches 5)"
    );
}
