//! Jobs 1-5 run to done over the mesh with the viewer bridge recording; the members of a
//! team agreeing on its knowledge graph; a robot drained below the idle threshold not idle
//! again; the recording drawing every robot at its height.

use super::*;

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
    // The body's reports reach the robot on robot/S2/body/world; its state follows.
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
