//! The latest decision: what `selected/` shows, its matrices and its team, as jobs follow one
//! another.

use super::*;

fn record_of(agent: &str, job: &str, status: JobStatus) -> Message {
    let Message::JobRecord(mut r) = record(status) else {
        unreachable!()
    };
    r.agent = agent.into();
    r.job = job.into();
    if status == JobStatus::Infeasible {
        r.mode = None;
        r.helpers.clear();
        r.stack.clear();
    }
    Message::JobRecord(r)
}

fn shared_of(agent: &str, job: &str, updates: Vec<Update>) -> Message {
    Message::Shared(Shared {
        agent: agent.into(),
        job: job.into(),
        updates,
    })
}

#[test]
fn the_latest_decision_is_selected_and_its_team_shown() {
    let (_dir, path, rec) = saved_recording("selected.rrd", "capmesh_viz_selected_test");
    let mut logger = Logger::new(rec).unwrap();
    let (first, _) = shared_updates();
    // L1 decides job3b and its team shares its graph: L1's team is shown.
    logger
        .log(&record_of("L1", "job3b", JobStatus::Committed))
        .unwrap();
    logger
        .log(&shared_of("L1", "job3b", first.clone()))
        .unwrap();
    assert_eq!(logger.selected(), Some(("L1", "job3b")));
    // M2 finds job2 infeasible: M2's decision is the latest, with no team to show.
    logger
        .log(&record_of("M2", "job2", JobStatus::Infeasible))
        .unwrap();
    assert_eq!(logger.selected(), Some(("M2", "job2")));
    // L1's team shares more (anti-entropy at its end): still M2's decision on show.
    logger
        .log(&shared_of("L1", "job3b", first.clone()))
        .unwrap();
    logger
        .log(&record_of("L1", "job3b", JobStatus::Done))
        .unwrap();
    assert_eq!(logger.selected(), Some(("M2", "job2")));
    assert_eq!(logger.stats().selections, 2);
    // S1's team's graph comes before S1's record of job4: S1's job is the latest.
    logger.log(&shared_of("S1", "job4", first)).unwrap();
    assert_eq!(logger.selected(), Some(("S1", "job4")));
    logger
        .log(&record_of("S1", "job4", JobStatus::Committed))
        .unwrap();
    assert_eq!(logger.selected(), Some(("S1", "job4")));
    let stats = logger.finish().unwrap();
    assert_eq!(stats.selections, 3, "L1, M2, S1");

    let rec = rrd::read(&path).unwrap();
    // S1's graph (the same updates as L1's) on show, and S1's matrices.
    assert!(!rec.latest_is_clear(paths::SELECTED_ROBOT_LAYER));
    assert_eq!(
        rec.graph_nodes(paths::SELECTED_ROBOT_LAYER),
        rec.graph_nodes(paths::robot_layer("S1"))
    );
    let title = rec.latest_strings(
        EntityPath::from(paths::SELECTED_MATRICES)
            .join(&"c_self".into())
            .join(&"columns".into()),
        component::point_labels(),
    );
    assert_eq!(
        title.last().map(String::as_str),
        Some("C_self: what S1 has")
    );
    // A switch to a decision without a team graph (yet) clears the team views: L1's record
    // came before its graph, M2 had no team.
    let clears = |e: &str| rec.rows_with(e, component::clear());
    assert_eq!(clears(paths::SELECTED_ROBOT_LAYER), 2);
    assert_eq!(clears(paths::SELECTED_JOB_LAYER), 2);
    // L1's later updates went to its own entity, not to the selected views: the selected
    // robot layer was logged for L1's first update and S1's, twice in all.
    assert_eq!(
        rec.rows_with(paths::SELECTED_ROBOT_LAYER, component::graph_nodes()),
        2
    );
    assert_eq!(
        rec.rows_with(paths::robot_layer("L1"), component::graph_nodes()),
        2
    );
}
