//! The rerun bridge end to end without a viewer: synthetic capmesh messages go into a
//! `Logger` saving to a temporary `.rrd`, and the file is read back with
//! [`capmesh_viz::rrd`] (rerun's own decoder) to check what a viewer would see.
//! Also: the `--rerun` target parser, and the zenoh subscribers on one loopback session.
//! One test binary: the builders of synthetic messages are here, the tests by what they check
//! in the modules below.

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
use capmesh_viz::paths::{self, SIM_TIME};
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

/// A recording saved to `file_name` in a new temporary directory: the directory (removed
/// when dropped), the file's path, and the open recording of `application_id`.
fn saved_recording(
    file_name: &str,
    application_id: &str,
) -> (tempfile::TempDir, PathBuf, capmesh_viz::RecordingStream) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(file_name);
    let rec = RerunTarget::Save(path.clone())
        .recording(application_id)
        .unwrap()
        .expect("save opens a recording");
    (dir, path, rec)
}

mod recording;
mod selection;
mod subscribers;
mod targets;
