//! A whole run logged to a saved `.rrd` and read back: what a viewer would see, that it
//! reads at a glance, that every view of the layout has data; entity paths of odd ids.

use super::*;

#[test]
fn a_run_reads_back_from_the_rrd() {
    let (_dir, path, rec) = saved_recording("run.rrd", "capmesh_viz_test");
    let mut logger = Logger::new(rec).unwrap();
    for m in run() {
        logger.log(&m).unwrap();
    }
    // The Logger's own view of the team (what the graph entities must show).
    let odkg = logger.team("L1").expect("L1's team has a graph");
    assert_eq!(odkg.robots().count(), 2);
    assert_eq!(odkg.components().count(), 4);
    let stats = logger.finish().unwrap();
    assert_eq!(stats.robot_batches, 4, "{stats:?}");
    assert_eq!(
        stats.object_batches, 1,
        "objects did not change after the first snapshot"
    );
    assert_eq!(stats.graph_logs, 2);
    assert_eq!(stats.bad_updates, 0);
    assert_eq!(stats.ignored, 1);
    assert_eq!(stats.logged["snapshot"], 5);
    assert_eq!(stats.logged["status"], 5);
    assert_eq!(stats.logged["event"], 7);
    assert_eq!(stats.logged["job_record"], 2);
    assert_eq!(stats.logged["shared"], 2);

    let rec = rrd::read(&path).expect("the .rrd reads back");
    let entities = rec.entity_paths();
    for e in [
        "/",
        "/world/robots",
        "/world/objects",
        "/teams/L1/robot_layer",
        "/teams/L1/job_layer",
        "/teams/L1/cross_layer",
        "/matrices/L1/c_job",
        "/matrices/L1/c_self",
        "/matrices/L1/c_req",
        "/matrices/L1/c_job/values",
        "/matrices/L1/rows",
        "/matrices/L1/rows/names",
        "/selected/matrices/c_job",
        "/selected/robot_layer",
        "/selected/job_layer",
        "/world",
        "/world/sites",
        "/legend",
        "/decisions",
        "/events",
        "/metrics/phase1_ms",
        "/metrics/jobs_done",
        "/metrics/favor_events",
        "/metrics/completion_s",
    ] {
        assert!(entities.contains(e), "{e} missing from {entities:?}");
    }
    // The fleet is one entity, not one per robot.
    assert!(
        !entities.iter().any(|e| e.starts_with("/world/robots/")),
        "{entities:?}"
    );

    // Pose updates of the fleet: one row per batch, each with every robot.
    let centers = component::box_centers();
    assert_eq!(rec.rows_with(paths::ROBOTS, centers), 4);
    assert_eq!(rec.latest_len(paths::ROBOTS, centers), Some(3));
    // L1 and M1 are in every batch; O4 first shows with the statuses of t = 0 too.
    assert_eq!(rec.robot_rows("L1"), 4);
    assert_eq!(rec.robot_rows("M1"), 4);
    assert_eq!(rec.robot_rows("O4"), 4);
    // Each batch on the clock of the changes it shows (time set and logged together).
    let mut times = rec.times(paths::ROBOTS, centers, SIM_TIME);
    times.sort();
    assert_eq!(times, [0, 500_000_000, 1_000_000_000, 2_000_000_000]);
    // The tower is one stack: M1 above L1 at L1's floor point (L1 4 high, M1 2 high).
    let c = rec
        .latest_centres(paths::ROBOTS)
        .expect("world/robots has centres");
    let (l1, m1) = (c[0], c[1]);
    assert_eq!([l1[0], l1[2]], [m1[0], m1[2]]);
    assert_eq!((l1[1], m1[1]), (2.0, 5.0));
    // M1's track: the status pose, two bodies, then on top of L1.
    assert_eq!(
        rec.robot_track("M1"),
        vec![
            [3.0, 0.5, 0.0],
            [3.0, 1.0, 0.0],
            [2.0, 1.0, 0.0],
            [1.0, 5.0, 0.0]
        ]
    );

    // The team's graph as the last Shared left it.
    let nodes = component::graph_nodes();
    // Robot layer: 2 robots + 4 components; 4 control edges + 1 collaboration.
    assert_eq!(rec.graph_counts(paths::robot_layer("L1")), Some((6, 5)));
    assert_eq!(
        rec.graph_nodes(paths::robot_layer("L1")).unwrap(),
        ["L1", "L1#0", "L1#1", "M1", "M1#0", "M1#1"]
    );
    // Job layer: ground, table, place, two boxes; the safe box is off the table.
    assert_eq!(rec.graph_counts(paths::job_layer("L1")), Some((5, 3)));
    assert_eq!(rec.rows_with(paths::job_layer("L1"), nodes), 2);
    // Cross layer: M1's gripper holds the safe box.
    assert_eq!(rec.graph_counts(paths::cross_layer("L1")), Some((2, 1)));
    assert_eq!(rec.graph_counts(paths::robot_layer("M1")), None);

    // Decisions and events: one line each; objects without the ground.
    let text = component::text();
    assert_eq!(rec.rows_with(paths::DECISIONS, text), 2);
    assert_eq!(rec.rows_with(paths::EVENTS, text), 7);
    let lines = rec.text_lines(paths::DECISIONS);
    assert!(lines[0].starts_with("job3b @ L1: committed"), "{lines:?}");
    assert!(lines[1].contains("done in 42.0 s"), "{lines:?}");
    let scalars = component::scalars();
    assert_eq!(
        rec.rows_with(paths::PHASE1_MS, scalars),
        1,
        "one point per job"
    );
    assert_eq!(rec.rows_with(paths::FAVOR_EVENTS, scalars), 5);
    assert_eq!(rec.rows_with(paths::JOBS_DONE, scalars), 1);
    assert_eq!(rec.latest_len(paths::OBJECTS, centers), Some(4));
    let buffer = component::image_buffer();
    assert_eq!(rec.rows_with(paths::matrix("L1", "c_job"), buffer), 2);

    // Every logged row is on the simulated clock.
    for c in rec.chunks() {
        if !c.is_static() {
            assert!(
                c.timelines().keys().any(|t| t.as_str() == SIM_TIME),
                "{} is not on sim_time",
                c.entity_path()
            );
        }
    }

    readable_at_a_glance(&rec);
    the_layout_has_data_in_every_view(&rec);
}

/// Robots say who they are and what they do; the LED classes name the colours; graph labels
/// do not overlap; the matrices carry their values and names.
fn readable_at_a_glance(rec: &rrd::Recording) {
    use capmesh_viz::layout::first_overlap;
    use capmesh_viz::led;
    // Robot labels: id and state (M1 ended as L1's helper, on top of L1).
    let labels = rec.latest_robot_labels();
    assert_eq!(
        labels,
        ["L1 · seeking help", "M1 · helper", "O4 · idle"],
        "{labels:?}"
    );
    // One LED class per robot: L1 seeking help, M1 helper, O4 idle.
    let classes = rec.rows_with(paths::ROBOTS, component::box_class_ids());
    assert_eq!(classes, 4);
    assert_eq!(
        led::class_of(Some(RobotState::SeekingHelp.led())),
        led::SEEKING_HELP
    );
    assert_eq!(led::CLASSES.len(), led::SHORT.len());

    // The team's layers, placed: every node has a position and no two labels overlap.
    for layer in [
        paths::robot_layer("L1"),
        paths::job_layer("L1"),
        paths::cross_layer("L1"),
        paths::SELECTED_ROBOT_LAYER.into(),
        paths::SELECTED_JOB_LAYER.into(),
        paths::LEGEND.into(),
    ] {
        let nodes = rec.graph_layout(layer.clone()).expect("a graph");
        assert!(!nodes.is_empty(), "{layer}");
        let placed: Vec<(String, [f32; 2])> = nodes
            .iter()
            .map(|(_, label, pos)| (label.clone(), *pos))
            .collect();
        assert!(
            placed
                .iter()
                .all(|(l, p)| !l.is_empty() && p.iter().all(|v| v.is_finite())),
            "{layer}: {nodes:?}"
        );
        assert_eq!(first_overlap(&placed), None, "{layer}: {nodes:?}");
    }
    // The robot layer: the agent said so, the tower bottom first, components under robots.
    let robot = rec.graph_layout(paths::robot_layer("L1")).unwrap();
    let at = |id: &str| robot.iter().find(|(n, _, _)| n == id).unwrap().clone();
    assert_eq!(at("L1").1, "L1 (agent, L, tower 0)");
    assert_eq!(at("M1").1, "M1 (M, tower 1)");
    assert!(at("L1").2[0] < at("M1").2[0]);
    assert_eq!(at("M1#1").1, "manipulation lv1 t1");
    assert_eq!(at("M1#1").2[0], at("M1").2[0]);
    assert!(at("M1#1").2[1] > at("M1#0").2[1]);
    // The job layer, from the ground up: the hot box on the table, the safe one in M1's
    // gripper (on nothing).
    let job = rec.graph_layout(paths::job_layer("L1")).unwrap();
    let at = |id: &str| job.iter().find(|(n, _, _)| n == id).unwrap().clone();
    assert!(at("hot").2[1] < at("table").2[1] && at("table").2[1] < at("ground").2[1]);
    assert_eq!(at("hot").1, "hot (hot)");
    // The selected team is L1's: the same nodes as its own entity.
    assert_eq!(
        rec.graph_nodes(paths::SELECTED_ROBOT_LAYER),
        rec.graph_nodes(paths::robot_layer("L1"))
    );

    // The matrices: values on the cells, columns and rows named, a title.
    let labels = component::point_labels();
    let values =
        |m: &str| rec.latest_strings(paths::matrix("L1", m).join(&"values".into()), labels);
    // C_job of the test record: perception (1, 1, [1 4 1]), manipulation (1, 1, [1 8 1]).
    assert_eq!(
        values("c_job"),
        ["1", "1", "1", "4", "1", "1", "1", "1", "8", "1"]
    );
    assert_eq!(values("c_req"), ["1", "1", "0", "4", "0"]);
    let columns = rec.latest_strings(paths::matrix("L1", "c_job").join(&"columns".into()), labels);
    assert_eq!(
        columns,
        ["s", "q", "Px", "Py", "Pz", "C_job: what job3b needs"]
    );
    let rows = rec.latest_strings(
        paths::matrices("L1")
            .join(&"rows".into())
            .join(&"names".into()),
        labels,
    );
    assert_eq!(rows, ["perception, s=1", "manipulation, s=1"]);
    assert_eq!(
        rec.latest_strings(
            EntityPath::from(paths::SELECTED_MATRICES)
                .join(&"rows".into())
                .join(&"names".into()),
            labels
        ),
        rows
    );
    // The strip under the names: one pixel row per matrix row, three wide.
    assert_eq!(
        rec.rows_with(
            paths::matrices("L1").join(&"rows".into()),
            component::image_buffer()
        ),
        2
    );
}

/// The recording carries the layout, and each of its views has data to show.
fn the_layout_has_data_in_every_view(rec: &rrd::Recording) {
    use capmesh_viz::blueprint::{TABS, VIEWS};
    assert!(rec.has_blueprint());
    let views = rec.blueprint_views();
    let mut want: Vec<&str> = VIEWS.iter().map(|v| v.name).collect();
    want.sort();
    assert_eq!(
        views.iter().map(|v| v.name.as_str()).collect::<Vec<_>>(),
        want
    );
    // The first tab is a container of views, the others one view each.
    let names = rec.blueprint_names();
    assert!(names.iter().any(|n| n == TABS[0]), "{names:?}");
    assert!(TABS[1..].iter().all(|t| views.iter().any(|v| v.name == *t)));
    let entities = rec.entity_paths();
    for spec in VIEWS {
        let v = views.iter().find(|v| v.name == spec.name).unwrap();
        assert_eq!(v.class, spec.class, "{}", v.name);
        assert_eq!(
            v.origin,
            EntityPath::from(spec.origin).to_string(),
            "{}",
            v.name
        );
        assert_eq!(v.contents, spec.contents, "{}", v.name);
        // Fixed bounds where rerun would keep those of the first data it drew (graphs, 2D).
        if matches!(v.class.as_str(), "Graph" | "2D") {
            assert!(
                v.properties.iter().any(|p| p == "VisualBounds2D"),
                "{}: {:?}",
                v.name,
                v.properties
            );
        }
        for q in &v.contents {
            let q = q.replace("$origin", v.origin.trim_end_matches('/'));
            let (path, subtree) = match q.strip_suffix("/**") {
                Some(p) => (EntityPath::from(p).to_string(), true),
                None => (EntityPath::from(q.as_str()).to_string(), false),
            };
            let shown = entities.iter().any(|e| {
                *e == path
                    || (subtree && e.starts_with(&format!("{}/", path.trim_end_matches('/'))))
            });
            assert!(shown, "{}: nothing under {q} in {entities:?}", v.name);
        }
    }
}

#[test]
fn entity_paths_escape_odd_robot_ids() {
    assert_eq!(
        paths::robot_layer("M1").to_string(),
        "/teams/M1/robot_layer"
    );
    assert_eq!(
        paths::matrix("L-2_a", "c_req").to_string(),
        "/matrices/L-2_a/c_req"
    );
}
