//! The paper's jobs planned and run in the world, by working mode: Solo, Partnership,
//! Subcontract, and the assemblies of Jobs 3b, 5 and 1.

use super::*;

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
    let ([m2, m1], job) = paper_robots_and_job(["M2", "M1"], "job2");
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
    let ([s2, s1], job) = paper_robots_and_job(["S2", "S1"], "job2");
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
    let ([l1, m1], job) = paper_robots_and_job(["L1", "M1"], "job3b");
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
    let ([l1, m1, o1], job) = paper_robots_and_job(["L1", "M1", "O1"], "job5");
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
    let ([m1, o1], job) = paper_robots_and_job(["M1", "O1"], "job1");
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
