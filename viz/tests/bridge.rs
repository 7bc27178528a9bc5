//! The rerun bridge end to end without a viewer: synthetic capmesh messages go into a
//! `Logger` saving to a temporary `.rrd`, and the file is read back with
//! [`capmesh_viz::rrd`] (rerun's own decoder) to check what a viewer would see.
//! Also: the `--rerun` target parser, and the zenoh subscribers on one loopback session.

use capmesh_core::odkg::{
    tower_observations, Edge, JobGraph, NodeKey, Observation, Odkg, PickAndPlace, PickBox,
    Relation, Update,
};
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::driver_to_robot::{Body, Snapshot};
use capmesh_protocol::messages::robot_to_observer::{
    Event, EventKind, JobRecord, JobStatus, Matrices, RobotState, Status,
};
use capmesh_protocol::messages::team::Shared;
use capmesh_protocol::{
    CapabilityRow, CapabilityRows, Component, Domain, Message, Method, RobotModel, RobotSpec,
    WorkingMode,
};
use capmesh_viz::logger::{paths, SIM_TIME};
use capmesh_viz::rrd::{self, component};
use capmesh_viz::EntityPath;
use capmesh_viz::{Bridge, Logger, RerunTarget, VizError};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

// ---- synthetic messages ----

fn robot(id: &str, height: u32, components: Vec<Component>) -> RobotSpec {
    RobotSpec {
        id: id.into(),
        battery_pct: 90.0,
        model: RobotModel {
            name: id[..1].into(),
            height_units: height,
            ports: 2,
            collaborability_level: 1,
            collaborability_types: vec![1],
            speed_units_per_s: 1.0,
            components,
        },
    }
}

fn component(domain: Domain, level: u32, position: [u32; 3]) -> Component {
    Component {
        domain,
        level,
        kind: 1,
        count: 1,
        position,
    }
}

fn status(id: &str, state: RobotState, pose: [f64; 3]) -> Message {
    Message::Status(Status {
        robot: id.into(),
        state,
        led: state.led(),
        pose,
        battery_pct: 80.0,
        team_of: None,
    })
}

fn body(id: &str, x: f64, z: f64, base: f64, height: f64, on: Option<&str>) -> Body {
    Body {
        robot: id.into(),
        pose: [x, z, 0.3],
        base_height_units: base,
        height_units: height,
        battery_pct: 80.0,
        carried_by: on.map(str::to_string),
        holding: vec![],
    }
}

fn snapshot(t: f64, bodies: Vec<Body>, job: &JobGraph) -> Message {
    Message::Snapshot(Snapshot {
        sim_time_s: t,
        bodies,
        objects: job
            .objects
            .iter()
            .map(|(id, a)| capmesh_core::odkg::ObjectNode {
                id: id.clone(),
                attributes: a.clone(),
            })
            .collect(),
        relations: job.relations.iter().cloned().collect(),
    })
}

fn rows(rows: &[(Domain, u32, u32, [u32; 3])]) -> CapabilityRows {
    CapabilityRows {
        rows: rows
            .iter()
            .map(|&(domain, level, quantity, position)| CapabilityRow {
                domain,
                level,
                quantity,
                position,
            })
            .collect(),
    }
}

fn record(status: JobStatus) -> Message {
    Message::JobRecord(JobRecord {
        offer_id: 1,
        history: Vec::new(),
        job: "job3b".into(),
        agent: "L1".into(),
        method: Method::Passive,
        mode: Some(WorkingMode::Assembly),
        helpers: vec!["M1".into()],
        stack: vec!["L1".into(), "M1".into()],
        phase1_ms: 12.5,
        status,
        reason: None,
        responsive: 1,
        rounds: 1,
        completion_s: (status == JobStatus::Done).then_some(42.0),
        actions: 7,
        why: "L1 lacks reach; M1 on top reaches the table".into(),
        matrices: Some(Matrices {
            c_job: rows(&[
                (Domain::Perception, 1, 1, [1, 4, 1]),
                (Domain::Manipulation, 1, 1, [1, 8, 1]),
            ]),
            c_self: rows(&[
                (Domain::Perception, 1, 1, [1, 4, 1]),
                (Domain::Manipulation, 1, 1, [1, 4, 1]),
            ]),
            c_req: rows(&[(Domain::Manipulation, 1, 1, [0, 4, 0])]),
        }),
    })
}

fn event(kind: EventKind, peer: Option<&str>) -> Message {
    Message::Event(Event {
        robot: "L1".into(),
        job: "job3b".into(),
        kind,
        peer: peer.map(str::to_string),
        detail: format!("{kind:?}"),
    })
}

/// The team of the test: L1 (4 units) at the bottom, M1 (2 units) on top.
fn team() -> (RobotSpec, RobotSpec) {
    let l1 = robot(
        "L1",
        4,
        vec![
            component(Domain::Perception, 1, [1, 4, 1]),
            component(Domain::Locomotion, 2, [1, 1, 1]),
        ],
    );
    let m1 = robot(
        "M1",
        2,
        vec![
            component(Domain::Perception, 1, [1, 2, 1]),
            component(Domain::Manipulation, 1, [1, 2, 1]),
        ],
    );
    (l1, m1)
}

fn job() -> JobGraph {
    JobGraph::initial(&PickAndPlace::new(
        4.0,
        vec![PickBox::new("safe", false), PickBox::new("hot", true)],
    ))
}

/// The updates L1 and M1 share: the tower's robot layer and the job's initial layer, then
/// M1's gripper takes the safe box off the table.
fn shared_updates() -> (Vec<Update>, Vec<Update>) {
    let (l1, m1) = team();
    let mut g = Odkg::new();
    let mut first = g
        .observe_all("L1", tower_observations(&[&l1, &m1]))
        .unwrap();
    first.extend(g.observe_all("L1", job().observations()).unwrap());
    let grip = Edge::new(
        Relation::InContact,
        NodeKey::component("M1", 1),
        NodeKey::Object("safe".into()),
    )
    .unwrap();
    let second = g
        .observe_all(
            "M1",
            [
                Observation::PutEdge(grip),
                Observation::RemoveEdge(Edge::objects(Relation::On, "safe", "table").unwrap()),
            ],
        )
        .unwrap();
    (first, second)
}

fn shared(updates: Vec<Update>) -> Message {
    Message::Shared(Shared {
        agent: "L1".into(),
        job: "job3b".into(),
        updates,
    })
}

/// A run of job 3b: statuses, the robots moving, L1 seeking help, M1 climbing onto L1,
/// Phase 1, the team's graph and the favor traffic. The fleet's batch is logged 4 times:
/// at t = 0 (the statuses), 0.5 (the first bodies), 1.0 (two snapshots of one tick and a
/// status change, one batch) and 2.0 (the tower), each when the clock moves on.
fn run() -> Vec<Message> {
    let j = job();
    let (first, second) = shared_updates();
    vec![
        status("L1", RobotState::Idle, [0.0, 0.0, 0.0]),
        status("M1", RobotState::Idle, [3.0, 0.0, 0.0]),
        status("O4", RobotState::Idle, [6.0, 1.0, 0.0]),
        snapshot(
            0.5,
            vec![
                body("L1", 0.0, 0.0, 0.0, 4.0, None),
                body("M1", 3.0, 0.0, 0.0, 2.0, None),
                body("O4", 6.0, 1.0, 0.0, 2.0, None),
            ],
            &j,
        ),
        event(EventKind::FavorRequested, None),
        snapshot(1.0, vec![body("L1", 1.0, 0.0, 0.0, 4.0, None)], &j),
        // The same tick, the rest of the fleet.
        snapshot(1.0, vec![body("M1", 2.0, 0.0, 0.0, 2.0, None)], &j),
        status("L1", RobotState::SeekingHelp, [1.0, 0.0, 0.0]),
        event(EventKind::FavorGranted, Some("M1")),
        event(EventKind::FavorDeclined, Some("O4")),
        event(EventKind::Accepted, Some("M1")),
        record(JobStatus::Committed),
        shared(first),
        // M1 climbs onto L1: same floor point, base at L1's height.
        snapshot(2.0, vec![body("M1", 1.0, 0.0, 4.0, 2.0, Some("L1"))], &j),
        status("M1", RobotState::Helper, [1.0, 0.0, 0.0]),
        event(EventKind::ActionStarted, Some("M1")),
        shared(second),
        event(EventKind::ActionDone, Some("M1")),
        // Not shown by the viewer: counted as ignored.
        Message::Ack,
        snapshot(3.0, vec![], &j),
        event(EventKind::Released, Some("M1")),
        record(JobStatus::Done),
    ]
}

fn temp_rrd(dir: &tempfile::TempDir, name: &str) -> PathBuf {
    dir.path().join(name)
}

#[test]
fn a_run_reads_back_from_the_rrd() {
    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "run.rrd");
    let rec = RerunTarget::Save(path.clone())
        .recording("capmesh_viz_test")
        .unwrap()
        .expect("save opens a recording");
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
    use capmesh_viz::logger::led;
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

#[test]
fn targets_parse_and_bad_ones_say_what_is_expected() {
    let ok = |s: &str| s.parse::<RerunTarget>().unwrap();
    assert_eq!(ok("save=run.rrd"), RerunTarget::Save("run.rrd".into()));
    assert_eq!(
        ok(" save = /tmp/a b.rrd "),
        RerunTarget::Save("/tmp/a b.rrd".into())
    );
    assert_eq!(ok("connect"), RerunTarget::Connect(None));
    assert_eq!(
        ok("connect=rerun+http://10.0.0.2:9876/proxy"),
        RerunTarget::Connect(Some("rerun+http://10.0.0.2:9876/proxy".into()))
    );
    assert_eq!(ok("spawn"), RerunTarget::Spawn);
    assert_eq!(ok("off"), RerunTarget::Off);
    for t in [
        RerunTarget::Save("x.rrd".into()),
        RerunTarget::Connect(None),
        RerunTarget::Connect(Some("rerun+http://h:1/proxy".into())),
        RerunTarget::Spawn,
        RerunTarget::Off,
    ] {
        assert_eq!(ok(&t.to_string()), t, "Display and FromStr agree");
    }
    for bad in [
        "",
        "save",
        "save=",
        "connect=",
        "connect=localhost",
        "spawn=1",
        "view",
        "SAVE=x",
    ] {
        let err = bad.parse::<RerunTarget>().unwrap_err();
        assert!(matches!(err, VizError::Target { .. }), "{bad}: {err}");
        let msg = err.to_string();
        assert!(
            msg.contains("save=PATH") && msg.contains("connect=URL"),
            "{msg}"
        );
    }
    assert!(RerunTarget::Off.recording("x").unwrap().is_none());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bridge_logs_what_the_mesh_publishes_and_counts_bad_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "mesh.rrd");
    let mut config = zenoh::Config::default();
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    config
        .insert_json5("listen/endpoints", r#"["tcp/127.0.0.1:0"]"#)
        .unwrap();
    let session = tokio::time::timeout(Duration::from_secs(10), zenoh::open(config))
        .await
        .expect("zenoh opens in time")
        .unwrap();
    let keys = Keys::new("viztest").unwrap();
    let rec = RerunTarget::Save(path.clone())
        .recording("capmesh_viz_mesh_test")
        .unwrap()
        .unwrap();
    let bridge = Bridge::start(session.clone(), keys.clone(), Logger::new(rec).unwrap())
        .await
        .unwrap();
    assert_eq!(bridge.subscribed().len(), 5);
    let put = |key: String, bytes: Vec<u8>| {
        let session = session.clone();
        async move {
            tokio::time::timeout(Duration::from_secs(5), session.put(key, bytes))
                .await
                .expect("put in time")
                .unwrap();
        }
    };
    let enc = |m: &Message| capmesh_protocol::encode(m).unwrap();
    put(
        keys.status("L1"),
        enc(&status("L1", RobotState::Idle, [0.0, 0.0, 0.0])),
    )
    .await;
    put(
        keys.world_snapshot(),
        enc(&snapshot(
            1.0,
            vec![body("L1", 1.0, 2.0, 0.0, 4.0, None)],
            &job(),
        )),
    )
    .await;
    put(keys.decision("L1"), enc(&record(JobStatus::Committed))).await;
    put(
        keys.event("L1"),
        enc(&event(EventKind::FavorRequested, None)),
    )
    .await;
    put(keys.team_odkg("L1"), enc(&shared(shared_updates().0))).await;
    // Bytes that are not capmesh, twice on one key, once on another.
    put(keys.status("X9"), b"hello".to_vec()).await;
    put(keys.status("X9"), b"hello again".to_vec()).await;
    put(keys.event("X9"), vec![b'C', b'M', 99, 0, 1, 2]).await;
    // Give the subscribers a moment; stop logs whatever they already received anyway.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let stats = tokio::time::timeout(Duration::from_secs(30), bridge.stop())
        .await
        .expect("stop in time");
    assert_eq!(stats.finish_error, None);
    assert_eq!(stats.log_errors, 0);
    assert_eq!(stats.bad, 3, "{stats:?}");
    assert_eq!(stats.bad_by_reason.get("not_capmesh"), Some(&2));
    assert_eq!(stats.bad_by_reason.get("version"), Some(&1));
    let logged: BTreeMap<&str, u64> = stats
        .logger
        .logged
        .iter()
        .map(|(k, v)| (k.as_str(), *v))
        .collect();
    assert_eq!(
        logged,
        BTreeMap::from([
            ("event", 1),
            ("job_record", 1),
            ("shared", 1),
            ("snapshot", 1),
            ("status", 1)
        ])
    );
    assert_eq!(stats.logged_total(), 5);
    tokio::time::timeout(Duration::from_secs(10), session.close())
        .await
        .expect("close in time")
        .unwrap();

    // The file is complete when stop returns: bad bytes noted once per key.
    let rec = rrd::read(&path).expect("the .rrd reads back");
    assert_eq!(rec.rows_with(paths::BRIDGE, component::text()), 2);
    assert_eq!(
        rec.latest_len(paths::robot_layer("L1"), component::graph_nodes()),
        Some(6)
    );
    // Status and snapshot come through different subscribers, in either order: one batch
    // or two.
    let batches = rec.rows_with(paths::ROBOTS, component::box_centers());
    assert!((1..=2).contains(&batches), "{batches}");
    assert_eq!(rec.robot_rows("L1"), batches);
    assert_eq!(batches as u64, stats.logger.robot_batches);
}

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
    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "selected.rrd");
    let rec = RerunTarget::Save(path.clone())
        .recording("capmesh_viz_selected_test")
        .unwrap()
        .unwrap();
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

/// `web`: the viewer's page and the recording's gRPC port are served from this process,
/// and stop with the sink. Only with the crate's `web` feature.
#[cfg(feature = "web")]
#[test]
fn web_serves_the_viewer_and_the_recording() {
    use std::io::{Read, Write};
    use std::net::TcpStream;
    let target: RerunTarget = "web=127.0.0.1:0".parse().unwrap();
    let sink = target.open("capmesh_viz_web_test").unwrap().unwrap();
    let web = sink.web.as_ref().expect("web has a viewer");
    let url = web.url().to_string();
    assert!(url.starts_with("http://127.0.0.1:"), "{url}");
    assert!(
        url.contains("?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A"),
        "{url}"
    );
    let host_port = |u: &str| {
        let rest = u.split("://").nth(1).unwrap();
        rest.split(['/', '?']).next().unwrap().to_string()
    };
    let page = host_port(&url);
    let grpc = host_port(web.grpc_url());
    assert_ne!(page, grpc);
    // The recording takes the layout and data.
    let mut logger = Logger::new(sink.stream.clone()).unwrap();
    logger
        .log(&status("L1", RobotState::Idle, [0.0, 0.0, 0.0]))
        .unwrap();
    logger.finish().unwrap();
    // The page: rerun's index.html.
    let get = |addr: &str, path: &str| -> String {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        write!(
            s,
            "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
        )
        .unwrap();
        let mut out = Vec::new();
        let _ = s.read_to_end(&mut out);
        String::from_utf8_lossy(&out[..out.len().min(4096)]).into_owned()
    };
    let index = get(&page, "/");
    assert!(index.starts_with("HTTP/1.1 200"), "{index}");
    assert!(index.to_lowercase().contains("<html"), "{index}");
    // The gRPC server listens.
    TcpStream::connect(&grpc).expect("the gRPC port listens");
    drop(sink);
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        TcpStream::connect(&page).is_err(),
        "the page is no longer served once the sink is gone"
    );
}
