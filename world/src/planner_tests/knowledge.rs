//! How the planner reads what the team knows: sites it cannot do, failed outcomes, what
//! the team already knows, observations and the goal, a member dropped from the robot layer.

use super::*;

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
