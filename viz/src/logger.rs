//! The synchronous half of the bridge: [`Logger`] turns decoded capmesh messages into rerun
//! calls. Every rerun call of the crate lives here, so a recording can be built (and read
//! back) without zenoh.
//!
//! What goes where (the entity paths, also in [`paths`]):
//!
//! | entity | archetype | from |
//! |---|---|---|
//! | `/` | `ViewCoordinates::RIGHT_HAND_Y_UP` (static) | — |
//! | `world/robots` | one `Boxes3D` batch of every robot, coloured by LED, labelled by id | `Snapshot` bodies, `Status` |
//! | `world/objects` | one `Boxes3D` batch of the job sites' boxes, tables and places (hot boxes red) | `Snapshot` objects |
//! | `teams/<agent>/robot_layer` | `GraphNodes` + directed `GraphEdges`: robots and components, collaboration and control | `Shared` |
//! | `teams/<agent>/job_layer` | `GraphNodes` + directed `GraphEdges`: objects, `on`/`in`/`in-contact` | `Shared` |
//! | `teams/<agent>/cross_layer` | `GraphNodes` + directed `GraphEdges`: component -> object `observe`/`in-contact` | `Shared` |
//! | `decisions/<agent>/c_job`, `c_self`, `c_req` | `Image` (L8, one pixel per entry, Fig. 14, one scale per decision) | `JobRecord` |
//! | `decisions` | `TextLog`, one line per Phase 1 record | `JobRecord` |
//! | `events` | `TextLog`, one line per event, level by kind | `Event` |
//! | `metrics/phase1_ms`, `metrics/jobs_done`, `metrics/favor_events`, `metrics/completion_s` | `Scalars` | records, events |
//! | `metrics/boxes_placed/<agent>` | `Scalars`: job progress | team graphs |
//! | `bridge` | `TextLog` of the bridge's own trouble (bad bytes, once per key) | the bridge |
//!
//! Time: every row is on the automatic wall-clock `log_time` timeline and on [`SIM_TIME`]
//! (a duration in seconds): the world's clock of the last snapshot or outcome seen (0 before
//! any). Rerun keeps the current time per thread, so the logger sets it right before each
//! call, in the same synchronous method.
//!
//! The fleet is one entity, not one per robot (the viewer slows down past about a thousand
//! entities). The logger keeps the latest body and status of every robot and re-logs the
//! batch only when something drawn changed, at most once per batch of messages: the batch
//! is logged when the world's clock moves on, when the caller says a batch of messages is
//! over ([`Logger::flush_pending`]; the bridge does when its queue runs dry), and at
//! [`Logger::finish`].

use crate::{capability_image, shared_scale, VizError};
use capmesh_core::odkg::{Layer, Node, NodeKey, ObjectKind, ObjectNode, Odkg};
use capmesh_protocol::messages::driver_to_robot::{Body, Snapshot};
use capmesh_protocol::messages::robot_to_observer::{
    Event, EventKind, JobRecord, JobStatus, Led, Status,
};
use capmesh_protocol::messages::team::Shared;
use capmesh_protocol::{CapabilityRows, Domain, Message};
use rerun::{
    AsComponents, Boxes3D, EntityPath, GraphEdges, GraphNodes, Image, RecordingStream, Scalars,
    TextLog,
};
use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::time::Duration;

/// The simulated-time timeline (seconds, as a duration).
pub const SIM_TIME: &str = "sim_time";

/// Entity paths the logger writes to.
pub mod paths {
    use rerun::EntityPath;

    /// Every robot, one `Boxes3D` batch.
    pub const ROBOTS: &str = "world/robots";
    /// Every job object, one `Boxes3D` batch.
    pub const OBJECTS: &str = "world/objects";
    /// One `TextLog` line per Phase 1 record.
    pub const DECISIONS: &str = "decisions";
    /// One `TextLog` line per event.
    pub const EVENTS: &str = "events";
    /// Phase 1 duration of each job, ms.
    pub const PHASE1_MS: &str = "metrics/phase1_ms";
    /// Jobs done so far.
    pub const JOBS_DONE: &str = "metrics/jobs_done";
    /// Favor traffic events so far.
    pub const FAVOR_EVENTS: &str = "metrics/favor_events";
    /// Completion time of each finished job, simulated seconds.
    pub const COMPLETION_S: &str = "metrics/completion_s";
    /// The bridge's own diagnostics.
    pub const BRIDGE: &str = "bridge";

    /// `teams/<agent>/robot_layer`.
    pub fn robot_layer(agent: &str) -> EntityPath {
        rerun::entity_path!("teams", agent, "robot_layer")
    }

    /// `teams/<agent>/job_layer`.
    pub fn job_layer(agent: &str) -> EntityPath {
        rerun::entity_path!("teams", agent, "job_layer")
    }

    /// `teams/<agent>/cross_layer`.
    pub fn cross_layer(agent: &str) -> EntityPath {
        rerun::entity_path!("teams", agent, "cross_layer")
    }

    /// `metrics/boxes_placed/<agent>`: job progress, the boxes the team's graph has on a
    /// place.
    pub fn boxes_placed(agent: &str) -> EntityPath {
        rerun::entity_path!("metrics", "boxes_placed", agent)
    }

    /// `decisions/<agent>/<matrix>` for `matrix` in `c_job`, `c_self`, `c_req`.
    pub fn matrix(agent: &str, matrix: &str) -> EntityPath {
        rerun::entity_path!("decisions", agent, matrix)
    }
}

/// Half the footprint of a robot box along its heading, in units.
const HALF_LENGTH: f32 = 0.45;
/// Half the footprint of a robot box across its heading, in units.
const HALF_WIDTH: f32 = 0.3;
/// The height drawn for a robot known only from its status (no body reported yet).
const DEFAULT_HEIGHT: f64 = 1.0;
/// How long [`Logger::finish`] waits for the sink (a file is written long before; a viewer
/// that went away must not hang the caller).
const FLUSH_TIMEOUT: Duration = Duration::from_secs(60);
/// At most this many keys are remembered for once-per-key diagnostics.
const MAX_NOTED_KEYS: usize = 4096;

/// What the logger did, by kind.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LoggerStats {
    /// Messages logged, by [`Message::kind`] (`status`, `snapshot`, `job_record`, ...).
    pub logged: BTreeMap<String, u64>,
    /// Messages of kinds the viewer does not show (job offers, asks, ...).
    pub ignored: u64,
    /// Times the `world/robots` batch was logged.
    pub robot_batches: u64,
    /// Times the `world/objects` batch was logged.
    pub object_batches: u64,
    /// Times a team's graph was logged.
    pub graph_logs: u64,
    /// ODKG updates that did not apply (an edge whose endpoints do not fit its relation).
    pub bad_updates: u64,
}

#[derive(Debug, Default)]
struct RobotEntry {
    body: Option<Body>,
    status: Option<Status>,
}

#[derive(Debug, Default)]
struct Team {
    job: String,
    odkg: Odkg,
    had_cross_layer: bool,
    /// Boxes on a place, as last logged.
    placed: usize,
}

/// Turns capmesh messages into a rerun recording; see the module doc for what goes where.
pub struct Logger {
    rec: RecordingStream,
    sim_time: f64,
    robots: BTreeMap<String, RobotEntry>,
    robots_dirty: bool,
    objects: Option<Vec<ObjectNode>>,
    teams: BTreeMap<String, Team>,
    phase1_seen: BTreeSet<(String, String)>,
    jobs_done: u64,
    favor_events: u64,
    noted: HashSet<String>,
    stats: LoggerStats,
}

impl Logger {
    /// A logger writing to `rec`. Logs the world's coordinate frame (`y` up) once, static,
    /// at the root.
    pub fn new(rec: RecordingStream) -> Result<Self, VizError> {
        rec.log_static("/", &rerun::ViewCoordinates::RIGHT_HAND_Y_UP())?;
        Ok(Self {
            rec,
            sim_time: 0.0,
            robots: BTreeMap::new(),
            robots_dirty: false,
            objects: None,
            teams: BTreeMap::new(),
            phase1_seen: BTreeSet::new(),
            jobs_done: 0,
            favor_events: 0,
            noted: HashSet::new(),
            stats: LoggerStats::default(),
        })
    }

    /// The recording it writes to.
    pub fn recording(&self) -> &RecordingStream {
        &self.rec
    }

    /// The world's clock as last seen (simulated seconds).
    pub fn sim_time(&self) -> f64 {
        self.sim_time
    }

    /// What it did so far.
    pub fn stats(&self) -> &LoggerStats {
        &self.stats
    }

    /// The knowledge graph of `agent`'s team, as the shared updates built it.
    pub fn team(&self, agent: &str) -> Option<&Odkg> {
        self.teams.get(agent).map(|t| &t.odkg)
    }

    /// Logs one message. Status, snapshots, bodies, outcomes, Phase 1 records, events and
    /// shared ODKG updates are shown; other kinds are counted as ignored. A changed fleet
    /// is logged when the clock moves on or at [`Logger::flush_pending`].
    pub fn log(&mut self, msg: &Message) -> Result<(), VizError> {
        let shown = match msg {
            Message::Status(s) => {
                self.on_status(s);
                true
            }
            Message::Snapshot(s) => {
                self.on_snapshot(s)?;
                true
            }
            Message::Body(b) => {
                self.on_body(b);
                true
            }
            Message::Outcome(o) => {
                self.advance_time(o.sim_time_s)?;
                self.on_body(&o.body);
                true
            }
            Message::JobRecord(r) => {
                self.on_record(r)?;
                true
            }
            Message::Event(e) => {
                self.on_event(e)?;
                true
            }
            Message::Shared(s) => {
                self.on_shared(s)?;
                true
            }
            _ => false,
        };
        if shown {
            *self.stats.logged.entry(msg.kind().to_string()).or_default() += 1;
        } else {
            self.stats.ignored += 1;
        }
        Ok(())
    }

    /// Logs the fleet's batch if anything drawn changed since it was last logged. Call it
    /// when a batch of messages is over.
    pub fn flush_pending(&mut self) -> Result<(), VizError> {
        if self.robots_dirty {
            self.log_robots()?;
        }
        Ok(())
    }

    /// Logs a line about the bridge's own trouble on `bridge`, once per `key` (bytes that
    /// do not decode, say). Returns whether this was the first note for `key`.
    pub fn note_once(&mut self, key: &str, text: &str) -> Result<bool, VizError> {
        if self.noted.contains(key) {
            return Ok(false);
        }
        if self.noted.len() < MAX_NOTED_KEYS {
            self.noted.insert(key.to_string());
        }
        self.at_sim_time();
        self.rec.log(
            paths::BRIDGE,
            &TextLog::new(format!("{key}: {text}")).with_level(rerun::TextLogLevel::WARN),
        )?;
        Ok(true)
    }

    /// Logs what is pending, flushes the recording and closes file sinks (an `.rrd` is
    /// complete, footer included, when this returns). Returns what it did.
    pub fn finish(mut self) -> Result<LoggerStats, VizError> {
        self.flush_pending()?;
        self.rec
            .flush_with_timeout(FLUSH_TIMEOUT)
            .map_err(|e| VizError::Flush(e.to_string()))?;
        self.rec.finalize_deferred_sinks();
        Ok(self.stats)
    }

    // ---- time ----

    fn at_sim_time(&self) {
        let t = if self.sim_time.is_finite() {
            self.sim_time.max(0.0)
        } else {
            0.0
        };
        self.rec
            .set_time(SIM_TIME, Duration::from_secs_f64(t.min(1e12)));
    }

    /// The world's clock moved to `t`: the fleet changed at the old time is logged there
    /// first.
    fn advance_time(&mut self, t: f64) -> Result<(), VizError> {
        if t != self.sim_time {
            self.flush_pending()?;
            self.sim_time = t;
        }
        Ok(())
    }

    fn log_at(&self, path: impl Into<EntityPath>, what: &dyn AsComponents) -> Result<(), VizError> {
        self.at_sim_time();
        self.rec.log(path, what)?;
        Ok(())
    }

    // ---- the world ----

    fn on_status(&mut self, s: &Status) {
        let e = self.robots.entry(s.robot.clone()).or_default();
        let drawn_changed = match &e.status {
            None => true,
            Some(old) => old.led != s.led || (e.body.is_none() && old.pose != s.pose),
        };
        e.status = Some(s.clone());
        self.robots_dirty |= drawn_changed;
    }

    fn on_body(&mut self, b: &Body) {
        let e = self.robots.entry(b.robot.clone()).or_default();
        let drawn_changed = match &e.body {
            None => true,
            Some(old) => {
                old.pose != b.pose
                    || old.base_height_units != b.base_height_units
                    || old.height_units != b.height_units
                    || old.carried_by != b.carried_by
            }
        };
        e.body = Some(b.clone());
        self.robots_dirty |= drawn_changed;
    }

    fn on_snapshot(&mut self, s: &Snapshot) -> Result<(), VizError> {
        self.advance_time(s.sim_time_s)?;
        for b in &s.bodies {
            self.on_body(b);
        }
        if self.objects.as_ref() != Some(&s.objects) {
            self.objects = Some(s.objects.clone());
            self.log_objects()?;
        }
        Ok(())
    }

    /// The floor pose of the robot at the bottom of `id`'s tower (a carried robot stands on
    /// its carrier, so a tower is drawn as one stack).
    fn ground_pose(&self, id: &str) -> Option<[f64; 3]> {
        let mut current = self.robots.get(id)?;
        let mut pose = current.body.as_ref()?.pose;
        for _ in 0..self.robots.len() {
            let Some(below) = current.body.as_ref().and_then(|b| b.carried_by.as_ref()) else {
                break;
            };
            let Some(next) = self.robots.get(below) else {
                break;
            };
            let Some(body) = next.body.as_ref() else {
                break;
            };
            pose = body.pose;
            current = next;
        }
        Some(pose)
    }

    fn log_robots(&mut self) -> Result<(), VizError> {
        let n = self.robots.len();
        let (mut centers, mut half_sizes, mut rotations, mut colors, mut labels) = (
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        for (id, e) in &self.robots {
            let (pose, base, height) = match (&e.body, &e.status) {
                (Some(b), _) => (
                    self.ground_pose(id).unwrap_or(b.pose),
                    b.base_height_units,
                    b.height_units,
                ),
                (None, Some(s)) => (s.pose, 0.0, DEFAULT_HEIGHT),
                (None, None) => continue,
            };
            let height = if height.is_finite() && height > 0.0 {
                height
            } else {
                DEFAULT_HEIGHT
            };
            let half_h = (height / 2.0) as f32;
            centers.push([pose[0] as f32, (base + height / 2.0) as f32, pose[1] as f32]);
            half_sizes.push([HALF_LENGTH, half_h, HALF_WIDTH]);
            // Heading from +x towards +z: a rotation about -y.
            rotations.push(rerun::RotationAxisAngle::new(
                [0.0, -1.0, 0.0],
                rerun::Angle::from_radians(pose[2] as f32),
            ));
            colors.push(led_color(e.status.as_ref().map(|s| s.led)));
            labels.push(id.clone());
        }
        let boxes = Boxes3D::from_centers_and_half_sizes(centers, half_sizes)
            .with_rotation_axis_angles(rotations)
            .with_colors(colors)
            .with_labels(labels)
            .with_fill_mode(rerun::FillMode::Solid);
        self.log_at(paths::ROBOTS, &boxes)?;
        self.robots_dirty = false;
        self.stats.robot_batches += 1;
        Ok(())
    }

    fn log_objects(&mut self) -> Result<(), VizError> {
        let objects = self.objects.as_deref().unwrap_or_default();
        let shown: Vec<&ObjectNode> = objects
            .iter()
            .filter(|o| o.attributes.kind != ObjectKind::Ground)
            .collect();
        let centers = shown.iter().map(|o| {
            let (l, s) = (o.attributes.location, o.attributes.size);
            [l[0] as f32, (l[1] + s[1] / 2.0) as f32, l[2] as f32]
        });
        let half_sizes = shown.iter().map(|o| {
            let s = o.attributes.size;
            [
                (s[0] / 2.0) as f32,
                (s[1] / 2.0) as f32,
                (s[2] / 2.0) as f32,
            ]
        });
        let boxes = Boxes3D::from_centers_and_half_sizes(centers, half_sizes)
            .with_colors(
                shown
                    .iter()
                    .map(|o| object_color(&o.attributes.kind, o.attributes.hot)),
            )
            .with_labels(shown.iter().map(|o| o.id.clone()))
            .with_fill_mode(rerun::FillMode::Solid);
        self.log_at(paths::OBJECTS, &boxes)?;
        self.stats.object_batches += 1;
        Ok(())
    }

    // ---- decisions, events, metrics ----

    fn on_record(&mut self, r: &JobRecord) -> Result<(), VizError> {
        let mut line = format!("{} @ {}: {}", r.job, r.agent, r.status);
        if let Some(mode) = r.mode {
            line.push_str(&format!(", {mode:?}"));
        }
        if !r.helpers.is_empty() {
            line.push_str(&format!(", helpers [{}]", r.helpers.join(", ")));
        }
        if !r.stack.is_empty() {
            line.push_str(&format!(", stack [{}]", r.stack.join(" < ")));
        }
        line.push_str(&format!(", {:.1} ms", r.phase1_ms));
        if let Some(c) = r.completion_s {
            line.push_str(&format!(", done in {c:.1} s"));
        }
        if let Some(reason) = &r.reason {
            line.push_str(&format!(" — {reason}"));
        }
        if !r.why.is_empty() && r.reason.as_deref() != Some(r.why.as_str()) {
            line.push_str(&format!(" — {}", r.why));
        }
        let level = match r.status {
            JobStatus::Committed | JobStatus::Done => rerun::TextLogLevel::INFO,
            JobStatus::Infeasible => rerun::TextLogLevel::WARN,
            JobStatus::Failed => rerun::TextLogLevel::ERROR,
        };
        self.log_at(paths::DECISIONS, &TextLog::new(line).with_level(level))?;

        if let Some(m) = &r.matrices {
            let (job, own, req) = (rows(&m.c_job), rows(&m.c_self), rows(&m.c_req));
            let scale = shared_scale([&job[..], &own[..], &req[..]]);
            for (name, matrix) in [("c_job", &job), ("c_self", &own), ("c_req", &req)] {
                let path = paths::matrix(&r.agent, name);
                if matrix.is_empty() {
                    self.log_at(path, &rerun::Clear::flat())?;
                } else {
                    let img = capability_image(matrix, scale);
                    self.log_at(
                        path,
                        &Image::from_l8(img.luminance, [img.width as u32, img.height as u32]),
                    )?;
                }
            }
        }

        // Later records of a job (done, failed) repeat its Phase 1 time: one point per job.
        if self.phase1_seen.insert((r.agent.clone(), r.job.clone())) {
            self.log_at(paths::PHASE1_MS, &Scalars::single(r.phase1_ms))?;
        }
        if r.status == JobStatus::Done {
            self.jobs_done += 1;
            self.log_at(paths::JOBS_DONE, &Scalars::single(self.jobs_done as f64))?;
            if let Some(c) = r.completion_s {
                self.log_at(paths::COMPLETION_S, &Scalars::single(c))?;
            }
        }
        Ok(())
    }

    fn on_event(&mut self, e: &Event) -> Result<(), VizError> {
        let mut line = format!("{} [{}] {}", e.robot, e.job, event_name(e.kind));
        if let Some(peer) = &e.peer {
            line.push_str(&format!(" ({peer})"));
        }
        if !e.detail.is_empty() {
            line.push_str(&format!(": {}", e.detail));
        }
        let level = match e.kind {
            EventKind::ActionFailed => rerun::TextLogLevel::ERROR,
            EventKind::HelperLost | EventKind::HoldExpired => rerun::TextLogLevel::WARN,
            EventKind::FavorDeclined | EventKind::ActionStarted => rerun::TextLogLevel::DEBUG,
            _ => rerun::TextLogLevel::INFO,
        };
        self.log_at(paths::EVENTS, &TextLog::new(line).with_level(level))?;
        if is_favor_event(e.kind) {
            self.favor_events += 1;
            self.log_at(
                paths::FAVOR_EVENTS,
                &Scalars::single(self.favor_events as f64),
            )?;
        }
        Ok(())
    }

    // ---- team graphs ----

    fn on_shared(&mut self, s: &Shared) -> Result<(), VizError> {
        let team = self.teams.entry(s.agent.clone()).or_default();
        if team.job != s.job {
            // A new job of this agent: a new team, a new graph.
            team.job = s.job.clone();
            team.odkg = Odkg::new();
            team.placed = 0;
        }
        for u in &s.updates {
            if team.odkg.apply(u).is_err() {
                self.stats.bad_updates += 1;
            }
        }
        let placed = boxes_placed(&team.odkg);
        if placed != team.placed {
            team.placed = placed;
            self.log_at(
                paths::boxes_placed(&s.agent),
                &Scalars::single(placed as f64),
            )?;
        }
        self.log_team(&s.agent)
    }

    fn log_team(&mut self, agent: &str) -> Result<(), VizError> {
        let Some(team) = self.teams.get(agent) else {
            return Ok(());
        };
        let g = TeamGraph::of(&team.odkg);
        let log_layer = |path: EntityPath, layer: &LayerGraph| -> Result<(), VizError> {
            let nodes = GraphNodes::new(layer.nodes.iter().map(|n| n.id.clone()))
                .with_labels(layer.nodes.iter().map(|n| n.label.clone()))
                .with_colors(layer.nodes.iter().map(|n| n.color));
            let edges = GraphEdges::new(layer.edges.iter().cloned()).with_directed_edges();
            self.log_at(path, &[&nodes as &dyn AsComponents, &edges])
        };
        log_layer(paths::robot_layer(agent), &g.robot)?;
        log_layer(paths::job_layer(agent), &g.job)?;
        let has_cross = !g.cross.nodes.is_empty();
        if has_cross || team.had_cross_layer {
            log_layer(paths::cross_layer(agent), &g.cross)?;
        }
        if let Some(team) = self.teams.get_mut(agent) {
            team.had_cross_layer |= has_cross;
        }
        self.stats.graph_logs += 1;
        Ok(())
    }
}

/// One node as drawn.
#[derive(Debug, Clone, PartialEq)]
struct DrawnNode {
    id: String,
    label: String,
    color: [u8; 4],
}

/// One graph entity: nodes and directed edges between their ids.
#[derive(Debug, Default)]
struct LayerGraph {
    nodes: Vec<DrawnNode>,
    edges: Vec<(String, String)>,
}

/// A team's ODKG split into the three graph entities.
#[derive(Debug, Default)]
struct TeamGraph {
    robot: LayerGraph,
    job: LayerGraph,
    cross: LayerGraph,
}

impl TeamGraph {
    fn of(odkg: &Odkg) -> Self {
        let mut g = TeamGraph::default();
        for n in odkg.nodes() {
            let drawn = drawn_node(n);
            match n.key().layer() {
                Layer::Robot => g.robot.nodes.push(drawn),
                Layer::Job => g.job.nodes.push(drawn),
            }
        }
        let mut cross_nodes = BTreeSet::new();
        for e in odkg.edges() {
            let pair = (node_id(&e.from), node_id(&e.to));
            match (e.from.layer(), e.to.layer()) {
                (Layer::Robot, Layer::Robot) => g.robot.edges.push(pair),
                (Layer::Job, Layer::Job) => g.job.edges.push(pair),
                _ => {
                    cross_nodes.insert(e.from.clone());
                    cross_nodes.insert(e.to.clone());
                    g.cross.edges.push(pair);
                }
            }
        }
        g.cross.nodes = cross_nodes
            .iter()
            .filter_map(|k| odkg.node(k))
            .map(drawn_node)
            .collect();
        g
    }
}

/// A node's id inside its graph entity (unique there).
fn node_id(key: &NodeKey) -> String {
    match key {
        NodeKey::Robot(id) => id.clone(),
        NodeKey::Component { robot, index } => format!("{robot}#{index}"),
        NodeKey::Object(id) => id.clone(),
    }
}

fn drawn_node(n: &Node) -> DrawnNode {
    let id = node_id(&n.key());
    match n {
        Node::Robot(r) => DrawnNode {
            label: match r.tower_position {
                Some(p) => format!("{} ({}, tower {p})", r.id, r.model),
                None => format!("{} ({})", r.id, r.model),
            },
            color: [40, 90, 255, 255],
            id,
        },
        Node::Component(c) => {
            let mut label = format!(
                "{}#{} {} L{}",
                c.robot, c.index, c.component.domain, c.component.level
            );
            if c.component.count > 1 {
                label.push_str(&format!(" x{}", c.component.count));
            }
            DrawnNode {
                label,
                color: if c.usable {
                    domain_color(c.component.domain)
                } else {
                    [120, 120, 120, 255]
                },
                id,
            }
        }
        Node::Object(o) => DrawnNode {
            label: o.id.clone(),
            color: object_color(&o.attributes.kind, o.attributes.hot),
            id,
        },
    }
}

/// `CapabilityRows` as the `[s, q, x, y, z]` rows of [`capability_image`].
fn rows(c: &CapabilityRows) -> Vec<[i64; 5]> {
    c.rows
        .iter()
        .map(|r| {
            [
                r.level as i64,
                r.quantity as i64,
                r.position[0] as i64,
                r.position[1] as i64,
                r.position[2] as i64,
            ]
        })
        .collect()
}

/// The LED of Fig. 1 as a colour (unknown: sand).
fn led_color(led: Option<Led>) -> [u8; 4] {
    match led {
        Some(Led::Green) => [40, 200, 60, 255],
        Some(Led::Blue) => [40, 90, 255, 255],
        Some(Led::BlueHelp) => [170, 60, 200, 255],
        Some(Led::White) => [240, 240, 240, 255],
        Some(Led::Off) => [90, 90, 90, 255],
        None => [200, 180, 140, 255],
    }
}

fn object_color(kind: &ObjectKind, hot: bool) -> [u8; 4] {
    match kind {
        ObjectKind::Box if hot => [230, 30, 30, 255],
        ObjectKind::Box => [220, 160, 60, 255],
        ObjectKind::Table => [130, 90, 50, 255],
        ObjectKind::Place => [60, 170, 150, 160],
        ObjectKind::Ground => [100, 100, 100, 255],
        ObjectKind::Other(_) => [180, 180, 200, 255],
    }
}

fn domain_color(d: Domain) -> [u8; 4] {
    match d {
        Domain::Perception => [250, 200, 40, 255],
        Domain::Manipulation => [240, 110, 40, 255],
        Domain::Locomotion => [90, 180, 90, 255],
    }
}

fn event_name(k: EventKind) -> &'static str {
    match k {
        EventKind::FavorRequested => "favor requested",
        EventKind::FavorGranted => "favor granted",
        EventKind::FavorDeclined => "favor declined",
        EventKind::FavorForwarded => "favor forwarded",
        EventKind::Accepted => "accepted",
        EventKind::Released => "released",
        EventKind::HoldExpired => "hold expired",
        EventKind::HelperLost => "helper lost",
        EventKind::ActionStarted => "action started",
        EventKind::ActionDone => "action done",
        EventKind::ActionFailed => "action failed",
    }
}

/// The favor traffic of Phase 1 (everything but the team's actions).
fn is_favor_event(k: EventKind) -> bool {
    !matches!(
        k,
        EventKind::ActionStarted | EventKind::ActionDone | EventKind::ActionFailed
    )
}
/// Job progress in a team's graph: boxes resting on a place.
fn boxes_placed(odkg: &Odkg) -> usize {
    use capmesh_core::odkg::{Node, NodeKey, ObjectKind, Relation};
    let kind = |key: &NodeKey| match odkg.node(key) {
        Some(Node::Object(o)) => Some(o.attributes.kind.clone()),
        _ => None,
    };
    odkg.edges()
        .iter()
        .filter(|e| e.relation == Relation::On)
        .filter(|e| {
            kind(&e.from) == Some(ObjectKind::Box) && kind(&e.to) == Some(ObjectKind::Place)
        })
        .count()
}
