//! The synchronous half of the bridge: [`Logger`] turns decoded capmesh messages into rerun
//! calls. Every rerun call of the crate lives here, so a recording can be built (and read
//! back) without zenoh.
//!
//! What goes where (the entity paths, also in [`paths`]); the blueprint
//! ([`crate::blueprint`]) lays the views out over these subtrees:
//!
//! | entity | archetype | from |
//! |---|---|---|
//! | `/` | `ViewCoordinates::RIGHT_HAND_Y_UP` (static) | — |
//! | `world` | `AnnotationContext` (static): the LED classes, so hovering a robot names its state | — |
//! | `world/robots` | one `Boxes3D` batch of every robot, class id by LED, labelled `<id> · <state>` | `Snapshot` bodies, `Status` |
//! | `world/objects` | one `Boxes3D` batch of the job sites' boxes, tables and places (hot boxes red) | `Snapshot` objects |
//! | `world/sites` | `LineStrips3D`: each job site's outline on the floor, labelled by site | `Snapshot` objects |
//! | `teams/<agent>/robot_layer` | `GraphNodes` (placed: [`crate::layout`]) + directed `GraphEdges`: robots and components, collaboration and control | `Shared` |
//! | `teams/<agent>/job_layer` | `GraphNodes` + directed `GraphEdges`: objects, `on`/`in`/`in-contact` | `Shared` |
//! | `teams/<agent>/cross_layer` | `GraphNodes` + directed `GraphEdges`: component -> object `observe`/`in-contact` | `Shared` |
//! | `selected/robot_layer`, `selected/job_layer` | the same, of the latest decision's team (cleared when it has none) | `JobRecord`, `Shared` |
//! | `matrices/<agent>/c_job`, `c_self`, `c_req` | `Image` (L8, one pixel per entry, Fig. 14, one scale per decision) with `Points2D` labels: values, column names, title; `matrices/<agent>/rows`: a strip tinted by domain with the rows' names | `JobRecord` |
//! | `selected/matrices/...` | the same, of the latest decision | `JobRecord` |
//! | `decisions` | `TextLog`, one line per Phase 1 record | `JobRecord` |
//! | `events` | `TextLog`, one line per event, level by kind | `Event` |
//! | `metrics/phase1_ms`, `metrics/jobs_done`, `metrics/favor_events`, `metrics/completion_s` | `Scalars` | records, events |
//! | `metrics/boxes_placed/<agent>` | `Scalars`: job progress | team graphs |
//! | `bridge` | `TextLog` of the bridge's own trouble (bad bytes, once per key) | the bridge |
//! | `legend` | `GraphNodes` (static): one label per LED class (its colour and meaning), in its colour, in two rows | — |
//!
//! The *latest decision* is the Phase 1 record (or the first update of a new team's graph)
//! of a job not seen before; it selects what `selected/` shows, so the layout always shows the
//! team at work when jobs run one after the other, and scrubbing the time line shows each in
//! turn.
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

use crate::layout;
use crate::{capability_image, shared_scale, VizError};
use capmesh_core::odkg::{Layer, Node, NodeKey, ObjectKind, ObjectNode, Odkg, Relation};
use capmesh_protocol::messages::driver_to_robot::{Body, Snapshot};
use capmesh_protocol::messages::robot_to_observer::{
    Event, EventKind, JobRecord, JobStatus, Matrices, RobotState, Status,
};
use capmesh_protocol::messages::team::Shared;
use capmesh_protocol::{CapabilityRows, Domain, Message};
use rerun::{
    AsComponents, Boxes3D, EntityPath, GraphEdges, GraphNodes, Image, LineStrips3D, Points2D,
    RecordingStream, Scalars, TextLog,
};
use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::time::Duration;

/// The simulated-time timeline (seconds, as a duration).
pub const SIM_TIME: &str = "sim_time";

/// Entity paths the logger writes to.
pub mod paths {
    use rerun::EntityPath;

    /// The floor: robots, objects, sites (and the LED annotation context).
    pub const WORLD: &str = "world";
    /// Every robot, one `Boxes3D` batch.
    pub const ROBOTS: &str = "world/robots";
    /// Every job object, one `Boxes3D` batch.
    pub const OBJECTS: &str = "world/objects";
    /// Every job site's outline, one `LineStrips3D` batch.
    pub const SITES: &str = "world/sites";
    /// The LED legend: one label per class, in its colour (static; its own graph view).
    pub const LEGEND: &str = "legend";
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
    /// Job progress of every team, `metrics/boxes_placed/<agent>`.
    pub const BOXES_PLACED: &str = "metrics/boxes_placed";
    /// The bridge's own diagnostics.
    pub const BRIDGE: &str = "bridge";
    /// The latest decision's team: its robot layer.
    pub const SELECTED_ROBOT_LAYER: &str = "selected/robot_layer";
    /// The latest decision's team: its job layer.
    pub const SELECTED_JOB_LAYER: &str = "selected/job_layer";
    /// The latest decision's matrices (`.../c_job`, `c_self`, `c_req`).
    pub const SELECTED_MATRICES: &str = "selected/matrices";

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

    /// `matrices/<agent>`: the latest decision of `agent`, its three matrices below.
    pub fn matrices(agent: &str) -> EntityPath {
        rerun::entity_path!("matrices", agent)
    }

    /// `matrices/<agent>/<matrix>` for `matrix` in `c_job`, `c_self`, `c_req`: the
    /// greyscale image; its labels (values, column names, title) are below it.
    pub fn matrix(agent: &str, matrix: &str) -> EntityPath {
        rerun::entity_path!("matrices", agent, matrix)
    }
}

/// The LED classes of the annotation context on [`paths::WORLD`]: what a robot's colour
/// means. `world/robots` carries one class id per robot.
pub mod led {
    use capmesh_protocol::messages::robot_to_observer::Led;

    /// No status seen yet.
    pub const UNKNOWN: u16 = 0;
    /// Idle (green).
    pub const IDLE: u16 = 1;
    /// A job received: agent or busy (blue).
    pub const AGENT: u16 = 2;
    /// An agent seeking a favor (blue with "Help").
    pub const SEEKING_HELP: u16 = 3;
    /// In a team as a helper (white).
    pub const HELPER: u16 = 4;
    /// Out of service, battery at or below 30% (off).
    pub const OFF: u16 = 5;

    /// Every class: id, label (what hovering a robot shows), colour.
    pub const CLASSES: [(u16, &str, [u8; 4]); 6] = [
        (UNKNOWN, "no status yet", [200, 180, 140, 255]),
        (IDLE, "idle (green LED)", [40, 200, 60, 255]),
        (AGENT, "agent or busy (blue LED)", [40, 90, 255, 255]),
        (
            SEEKING_HELP,
            "seeking help (blue LED + Help)",
            [170, 60, 200, 255],
        ),
        (HELPER, "helper in a team (white LED)", [240, 240, 240, 255]),
        (
            OFF,
            "out of service: battery <= 30% (LED off)",
            [90, 90, 90, 255],
        ),
    ];

    /// The legend's words for each class of [`CLASSES`], in order: the colour, what it
    /// means.
    pub const SHORT: [&str; 6] = [
        "sand: no status yet",
        "green: idle",
        "blue: agent / busy",
        "purple: seeking help",
        "white: helper",
        "grey: off (battery <= 30%)",
    ];

    /// A colour for text on a light label: the colour itself, darkened when it is too light
    /// to read (white, sand).
    pub fn readable(c: [u8; 4]) -> [u8; 4] {
        let luma = 0.299 * c[0] as f32 + 0.587 * c[1] as f32 + 0.114 * c[2] as f32;
        if luma > 170.0 {
            let k = 150.0 / luma;
            [
                (c[0] as f32 * k) as u8,
                (c[1] as f32 * k) as u8,
                (c[2] as f32 * k) as u8,
                c[3],
            ]
        } else {
            c
        }
    }

    /// The class of an LED (none known: [`UNKNOWN`]).
    pub fn class_of(led: Option<Led>) -> u16 {
        match led {
            None => UNKNOWN,
            Some(Led::Green) => IDLE,
            Some(Led::Blue) => AGENT,
            Some(Led::BlueHelp) => SEEKING_HELP,
            Some(Led::White) => HELPER,
            Some(Led::Off) => OFF,
        }
    }

    /// The colour drawn for an LED.
    pub fn color_of(led: Option<Led>) -> [u8; 4] {
        let class = class_of(led);
        CLASSES
            .iter()
            .find(|(id, _, _)| *id == class)
            .map_or([200, 180, 140, 255], |c| c.2)
    }
}

/// What separates a robot's id from its state in its label (`M1 · idle`).
pub const LABEL_SEPARATOR: &str = " · ";

/// The label of a robot on the floor: its id and state, and whose team it helps.
pub fn robot_label(id: &str, status: Option<&Status>) -> String {
    match status {
        None => format!("{id}{LABEL_SEPARATOR}no status yet"),
        Some(s) => match (&s.state, &s.team_of) {
            (RobotState::Helper, Some(agent)) if agent != id => {
                format!("{id}{LABEL_SEPARATOR}helper of {agent}")
            }
            (state, _) => format!("{id}{LABEL_SEPARATOR}{state}"),
        },
    }
}

/// The robot id in a robot's label (the label itself if it has no state).
pub fn robot_of_label(label: &str) -> &str {
    label
        .split_once(LABEL_SEPARATOR)
        .map_or(label, |(id, _)| id)
}

/// Half the footprint of a robot box along its heading, in units.
const HALF_LENGTH: f32 = 0.45;
/// Half the footprint of a robot box across its heading, in units.
const HALF_WIDTH: f32 = 0.3;
/// The height drawn for a robot known only from its status (no body reported yet).
const DEFAULT_HEIGHT: f64 = 1.0;
/// How far a site's outline runs around its objects, in units.
const SITE_MARGIN: f64 = 1.0;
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
    /// Times the latest decision changed (what `selected/` shows).
    pub selections: u64,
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

/// The latest decision: `selected/` shows its matrices and its team.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Selected {
    agent: String,
    job: String,
}

/// Turns capmesh messages into a rerun recording; see the module doc for what goes where.
pub struct Logger {
    rec: RecordingStream,
    sim_time: f64,
    robots: BTreeMap<String, RobotEntry>,
    robots_dirty: bool,
    objects: Option<Vec<ObjectNode>>,
    teams: BTreeMap<String, Team>,
    /// Each agent's latest decision with matrices: job, matrices.
    matrices: BTreeMap<String, (String, Matrices)>,
    selected: Option<Selected>,
    phase1_seen: BTreeSet<(String, String)>,
    jobs_done: u64,
    favor_events: u64,
    noted: HashSet<String>,
    /// Agents whose `boxes_placed` series has its style.
    styled: BTreeSet<String>,
    stats: LoggerStats,
}

impl Logger {
    /// A logger writing to `rec`. Sends the layout ([`crate::blueprint::blueprint`]) and
    /// logs, static, the world's coordinate frame (`y` up) at the root and the LED classes
    /// on `world`.
    pub fn new(rec: RecordingStream) -> Result<Self, VizError> {
        crate::blueprint::send(&rec, crate::blueprint::Tab::Fleet)?;
        rec.log_static("/", &rerun::ViewCoordinates::RIGHT_HAND_Y_UP())?;
        let classes = || {
            rerun::AnnotationContext::new(led::CLASSES.map(|(id, label, [r, g, b, a])| {
                (id, label, rerun::Rgba32::from_unmultiplied_rgba(r, g, b, a))
            }))
        };
        rec.log_static(paths::WORLD, &classes())?;
        rec.log_static(
            paths::LEGEND,
            &GraphNodes::new(led::SHORT)
                .with_labels(led::SHORT)
                .with_colors(led::CLASSES.map(|c| led::readable(c.2)))
                .with_positions(layout::legend_positions(&led::SHORT))
                .with_show_labels(true),
        )?;
        // How the metrics are drawn: Phase 1 time and completion as one marker per job, the
        // counters as lines.
        rec.log_static(
            paths::PHASE1_MS,
            &rerun::SeriesPoints::new()
                .with_names(["Phase 1 (ms)"])
                .with_marker_sizes([4.0]),
        )?;
        rec.log_static(
            paths::COMPLETION_S,
            &rerun::SeriesPoints::new()
                .with_names(["completion (sim s)"])
                .with_marker_sizes([4.0]),
        )?;
        rec.log_static(
            paths::JOBS_DONE,
            &rerun::SeriesLines::new().with_names(["jobs done"]),
        )?;
        rec.log_static(
            paths::FAVOR_EVENTS,
            &rerun::SeriesLines::new().with_names(["favor events"]),
        )?;
        Ok(Self {
            rec,
            sim_time: 0.0,
            robots: BTreeMap::new(),
            robots_dirty: false,
            objects: None,
            teams: BTreeMap::new(),
            matrices: BTreeMap::new(),
            selected: None,
            phase1_seen: BTreeSet::new(),
            jobs_done: 0,
            favor_events: 0,
            noted: HashSet::new(),
            styled: BTreeSet::new(),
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

    /// The latest decision (`selected/` shows it): agent and job.
    pub fn selected(&self) -> Option<(&str, &str)> {
        self.selected
            .as_ref()
            .map(|s| (s.agent.as_str(), s.job.as_str()))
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
            Some(old) => {
                old.led != s.led
                    || old.state != s.state
                    || old.team_of != s.team_of
                    || (e.body.is_none() && old.pose != s.pose)
            }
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
        let (mut centers, mut half_sizes, mut rotations, mut classes, mut labels) = (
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
            classes.push(led::class_of(e.status.as_ref().map(|s| s.led)));
            labels.push(robot_label(id, e.status.as_ref()));
        }
        // No colours: the annotation context on `world` colours each class (and names it
        // when hovered).
        let boxes = Boxes3D::from_centers_and_half_sizes(centers, half_sizes)
            .with_rotation_axis_angles(rotations)
            .with_class_ids(classes)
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
        let sites = site_outlines(objects);
        let outlines = LineStrips3D::new(sites.iter().map(|(_, strip)| strip.clone()))
            .with_labels(sites.iter().map(|(site, _)| format!("site of {site}")))
            .with_colors(vec![[60, 170, 150, 255]; sites.len()])
            .with_radii(vec![rerun::Radius::new_ui_points(2.0); sites.len()]);
        self.log_at(paths::SITES, &outlines)?;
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
            self.log_matrices(paths::matrices(&r.agent), m, &r.job, &r.agent)?;
            self.matrices
                .insert(r.agent.clone(), (r.job.clone(), m.clone()));
            let shown = self
                .selected
                .as_ref()
                .is_some_and(|s| s.agent == r.agent && s.job == r.job);
            if shown {
                // Selected before its record came (by its team's graph).
                self.log_matrices(paths::SELECTED_MATRICES.into(), m, &r.job, &r.agent)?;
            }
        }

        // Later records of a job (done, failed) repeat its Phase 1 time: one point per job.
        if self.phase1_seen.insert((r.agent.clone(), r.job.clone())) {
            self.log_at(paths::PHASE1_MS, &Scalars::single(r.phase1_ms))?;
            self.select(&r.agent, &r.job)?;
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

    /// Draws one decision's `C_job`, `C_self` and `C_req` under `base` side by side (Fig. 14):
    /// each an L8 image (one pixel per entry, one scale for the three), its values as
    /// labels on the cells, the column names above it and a title; the rows' domain and
    /// level left of `C_job`. An empty matrix is cleared.
    fn log_matrices(
        &self,
        base: EntityPath,
        m: &Matrices,
        job: &str,
        agent: &str,
    ) -> Result<(), VizError> {
        use layout::matrices::{
            cell_centre, origin_x, COLUMNS, HEADER_Y, ROW_STRIP_WIDTH, ROW_STRIP_X, TITLE_Y,
        };
        let (c_job, c_self, c_req) = (rows(&m.c_job), rows(&m.c_self), rows(&m.c_req));
        let scale = shared_scale([&c_job[..], &c_self[..], &c_req[..]]);
        let titles = [
            format!("C_job: what {job} needs"),
            format!("C_self: what {agent} has"),
            format!("C_req: what {agent} lacks"),
        ];
        for (i, (name, matrix)) in [("c_job", &c_job), ("c_self", &c_self), ("c_req", &c_req)]
            .into_iter()
            .enumerate()
        {
            let path = base.join(&EntityPath::from_single_string(name));
            if matrix.is_empty() {
                self.log_at(path, &rerun::Clear::recursive())?;
                continue;
            }
            let img = capability_image(matrix, scale);
            self.log_at(
                path.clone(),
                &[
                    &rerun::Transform3D::from_translation([origin_x(i), 0.0, 0.0])
                        as &dyn AsComponents,
                    &Image::from_l8(img.luminance.clone(), [img.width as u32, img.height as u32]),
                ],
            )?;
            // The values, each on its cell (dark text on the label's light box reads on
            // any grey).
            let mut centres = Vec::new();
            let mut values = Vec::new();
            for (r, row) in matrix.iter().enumerate() {
                for (c, v) in row.iter().enumerate() {
                    centres.push(cell_centre(r, c));
                    values.push(v.to_string());
                }
            }
            let n = values.len();
            self.log_at(
                path.join(&EntityPath::from_single_string("values")),
                &Points2D::new(centres)
                    .with_labels(values)
                    .with_colors(vec![[20, 20, 20, 255]; n])
                    .with_radii([0.02])
                    .with_show_labels(true),
            )?;
            let mut header: Vec<[f32; 2]> = (0..COLUMNS.len())
                .map(|c| [c as f32 + 0.5, HEADER_Y])
                .collect();
            let mut header_labels: Vec<String> = COLUMNS.iter().map(|c| c.to_string()).collect();
            header.push([COLUMNS.len() as f32 / 2.0, TITLE_Y]);
            header_labels.push(titles[i].clone());
            self.log_at(
                path.join(&EntityPath::from_single_string("columns")),
                &Points2D::new(header)
                    .with_labels(header_labels)
                    .with_colors(vec![[30, 30, 30, 255]; COLUMNS.len() + 1])
                    .with_radii([0.02])
                    .with_show_labels(true),
            )?;
        }
        let row_names: Vec<String> = m
            .c_job
            .rows
            .iter()
            .map(|r| format!("{}, s={}", r.domain, r.level))
            .collect();
        // The row names on a strip left of C_job, each row tinted by its domain, the names
        // in a dark shade of it.
        let tints: Vec<[u8; 4]> = m
            .c_job
            .rows
            .iter()
            .map(|r| lighten(domain_color(r.domain)))
            .collect();
        let width = ROW_STRIP_WIDTH as usize;
        let strip: Vec<u8> = tints
            .iter()
            .flat_map(|t| std::iter::repeat_n([t[0], t[1], t[2]], width).flatten())
            .collect();
        let rows_path = base.join(&EntityPath::from_single_string("rows"));
        if row_names.is_empty() {
            self.log_at(rows_path, &rerun::Clear::recursive())?;
        } else {
            self.log_at(
                rows_path.clone(),
                &[
                    &rerun::Transform3D::from_translation([ROW_STRIP_X, 0.0, 0.0])
                        as &dyn AsComponents,
                    &Image::from_rgb24(strip, [width as u32, row_names.len() as u32]),
                ],
            )?;
            self.log_at(
                rows_path.join(&EntityPath::from_single_string("names")),
                &Points2D::new(
                    (0..row_names.len()).map(|r| [ROW_STRIP_WIDTH / 2.0, r as f32 + 0.5]),
                )
                .with_labels(row_names)
                .with_colors(
                    m.c_job
                        .rows
                        .iter()
                        .map(|r| darken(domain_color(r.domain)))
                        .collect::<Vec<_>>(),
                )
                .with_radii([0.02])
                .with_show_labels(true),
            )?;
        }
        Ok(())
    }

    /// `agent`'s decision of `job` is the latest: `selected/` shows its matrices and team.
    fn select(&mut self, agent: &str, job: &str) -> Result<(), VizError> {
        let next = Selected {
            agent: agent.to_string(),
            job: job.to_string(),
        };
        if self.selected.as_ref() == Some(&next) {
            return Ok(());
        }
        self.selected = Some(next);
        self.stats.selections += 1;
        match self.matrices.get(agent) {
            Some((j, m)) if j == job => {
                let m = m.clone();
                self.log_matrices(paths::SELECTED_MATRICES.into(), &m, job, agent)?;
            }
            _ => self.log_at(paths::SELECTED_MATRICES, &rerun::Clear::recursive())?,
        }
        match self.teams.get(agent) {
            Some(t) if t.job == job => {
                let g = TeamGraph::of(&t.odkg, agent);
                self.log_layer(paths::SELECTED_ROBOT_LAYER.into(), &g.robot)?;
                self.log_layer(paths::SELECTED_JOB_LAYER.into(), &g.job)?;
            }
            _ => {
                self.log_at(paths::SELECTED_ROBOT_LAYER, &rerun::Clear::recursive())?;
                self.log_at(paths::SELECTED_JOB_LAYER, &rerun::Clear::recursive())?;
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
        let new_job = team.job != s.job;
        if new_job {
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
        if new_job && !self.styled.contains(&s.agent) {
            // Each team's progress as markers: a line would join one job's last count to
            // the next job's first.
            self.styled.insert(s.agent.clone());
            self.rec.log_static(
                paths::boxes_placed(&s.agent),
                &rerun::SeriesPoints::new()
                    .with_names([s.agent.as_str()])
                    .with_marker_sizes([3.0]),
            )?;
        }
        if placed != team.placed {
            team.placed = placed;
            self.log_at(
                paths::boxes_placed(&s.agent),
                &Scalars::single(placed as f64),
            )?;
        }
        self.log_team(&s.agent)?;
        if new_job && !self.phase1_seen.contains(&(s.agent.clone(), s.job.clone())) {
            // The team's graph came before its Phase 1 record: it is the latest decision.
            self.phase1_seen.insert((s.agent.clone(), s.job.clone()));
            self.select(&s.agent, &s.job)?;
        }
        Ok(())
    }

    fn log_layer(&self, path: EntityPath, layer: &LayerGraph) -> Result<(), VizError> {
        let nodes = GraphNodes::new(layer.nodes.iter().map(|n| n.id.clone()))
            .with_labels(layer.nodes.iter().map(|n| n.label.clone()))
            .with_colors(layer.nodes.iter().map(|n| n.color))
            .with_positions(layer.nodes.iter().map(|n| n.pos))
            .with_show_labels(true);
        let edges = GraphEdges::new(layer.edges.iter().cloned()).with_directed_edges();
        self.log_at(path, &[&nodes as &dyn AsComponents, &edges])
    }

    fn log_team(&mut self, agent: &str) -> Result<(), VizError> {
        let Some(team) = self.teams.get(agent) else {
            return Ok(());
        };
        let g = TeamGraph::of(&team.odkg, agent);
        self.log_layer(paths::robot_layer(agent), &g.robot)?;
        self.log_layer(paths::job_layer(agent), &g.job)?;
        let has_cross = !g.cross.nodes.is_empty();
        if has_cross || team.had_cross_layer {
            self.log_layer(paths::cross_layer(agent), &g.cross)?;
        }
        let selected = self
            .selected
            .as_ref()
            .is_some_and(|s| s.agent == agent && s.job == team.job);
        if selected {
            self.log_layer(paths::SELECTED_ROBOT_LAYER.into(), &g.robot)?;
            self.log_layer(paths::SELECTED_JOB_LAYER.into(), &g.job)?;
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
    pos: [f32; 2],
}

/// One graph entity: nodes and directed edges between their ids.
#[derive(Debug, Default)]
struct LayerGraph {
    nodes: Vec<DrawnNode>,
    edges: Vec<(String, String)>,
}

/// A team's ODKG split into the three graph entities, each node placed
/// ([`crate::layout`]).
#[derive(Debug, Default)]
struct TeamGraph {
    robot: LayerGraph,
    job: LayerGraph,
    cross: LayerGraph,
}

impl TeamGraph {
    /// The graph of `agent`'s team (its robot node says `agent`).
    fn of(odkg: &Odkg, agent: &str) -> Self {
        let mut g = TeamGraph::default();
        let edges = odkg.edges();
        let mut cross_nodes = BTreeSet::new();
        for e in &edges {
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

        // The robot layer: robots in tower order (bottom first), then by id; each robot's
        // components below it.
        let mut robots: Vec<&capmesh_protocol::graph::RobotNode> = odkg
            .nodes()
            .filter_map(|n| match n {
                Node::Robot(r) => Some(r),
                _ => None,
            })
            .collect();
        robots.sort_by(|a, b| {
            (a.tower_position.is_none(), a.tower_position, &a.id).cmp(&(
                b.tower_position.is_none(),
                b.tower_position,
                &b.id,
            ))
        });
        let mut components: BTreeMap<&str, Vec<&Node>> = BTreeMap::new();
        for n in odkg.nodes() {
            if let Node::Component(c) = n {
                components.entry(c.robot.as_str()).or_default().push(n);
            }
        }
        for list in components.values_mut() {
            list.sort_by_key(|n| match n {
                Node::Component(c) => c.index,
                _ => 0,
            });
        }
        // Components of a robot not in the graph get a column of their own.
        let mut columns: Vec<(Option<&Node>, Vec<&Node>)> = Vec::new();
        let robot_nodes: BTreeMap<&str, &Node> = odkg
            .nodes()
            .filter_map(|n| match n {
                Node::Robot(r) => Some((r.id.as_str(), n)),
                _ => None,
            })
            .collect();
        for r in &robots {
            columns.push((
                robot_nodes.get(r.id.as_str()).copied(),
                components.remove(r.id.as_str()).unwrap_or_default(),
            ));
        }
        for (_, comps) in components {
            columns.push((None, comps));
        }
        let robot_label = |n: &Node| {
            let mut d = drawn_node(n);
            if matches!(n, Node::Robot(r) if r.id == agent) {
                d.label = d.label.replacen(" (", " (agent, ", 1);
            }
            d
        };
        let robot_labels: Vec<String> = columns
            .iter()
            .map(|(r, _)| r.map(|n| robot_label(n).label).unwrap_or_default())
            .collect();
        let comp_labels: Vec<Vec<String>> = columns
            .iter()
            .map(|(_, cs)| cs.iter().map(|n| drawn_node(n).label).collect())
            .collect();
        let (robot_pos, comp_pos) = layout::robot_layer(&robot_labels, &comp_labels);
        for (i, (r, comps)) in columns.iter().enumerate() {
            if let Some(n) = r {
                g.robot.nodes.push(DrawnNode {
                    pos: robot_pos[i],
                    ..robot_label(n)
                });
            }
            for (k, n) in comps.iter().enumerate() {
                g.robot.nodes.push(DrawnNode {
                    pos: comp_pos[i][k],
                    ..drawn_node(n)
                });
            }
        }

        // The job layer: a tree by what rests on (or in) what.
        let objects: Vec<DrawnNode> = odkg
            .nodes()
            .filter(|n| matches!(n, Node::Object(_)))
            .map(drawn_node)
            .collect();
        let labels: BTreeMap<String, String> = objects
            .iter()
            .map(|n| (n.id.clone(), n.label.clone()))
            .collect();
        let mut rests_on = BTreeMap::new();
        for e in &edges {
            if matches!(e.relation, Relation::On | Relation::In) {
                if let (NodeKey::Object(a), NodeKey::Object(b)) = (&e.from, &e.to) {
                    rests_on.insert(a.clone(), b.clone());
                }
            }
        }
        let pos = layout::job_layer(&labels, &rests_on);
        g.job.nodes = objects
            .into_iter()
            .map(|n| DrawnNode {
                pos: pos.get(&n.id).copied().unwrap_or_default(),
                ..n
            })
            .collect();

        // The cross layer: components left, objects right.
        let (objects_x, comps_x): (Vec<&NodeKey>, Vec<&NodeKey>) = cross_nodes
            .iter()
            .partition(|k| matches!(k, NodeKey::Object(_)));
        let drawn = |keys: Vec<&NodeKey>| -> Vec<DrawnNode> {
            keys.into_iter()
                .filter_map(|k| odkg.node(k))
                .map(drawn_node)
                .collect()
        };
        let (left, right) = (drawn(comps_x), drawn(objects_x));
        let (lp, rp) = layout::two_columns(
            &left.iter().map(|n| n.label.clone()).collect::<Vec<_>>(),
            &right.iter().map(|n| n.label.clone()).collect::<Vec<_>>(),
        );
        g.cross.nodes = left
            .into_iter()
            .zip(lp)
            .chain(right.into_iter().zip(rp))
            .map(|(n, pos)| DrawnNode { pos, ..n })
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

/// An object's name without its site's prefix (`job2#1.box1` -> `box1`).
fn short_object_name(id: &str) -> &str {
    id.rsplit_once('.').map_or(id, |(_, name)| name)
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
            pos: [0.0; 2],
        },
        Node::Component(c) => {
            // Under its robot in the graph: no need to repeat the robot's id.
            let mut label = format!(
                "{} lv{} t{}",
                c.component.domain, c.component.level, c.component.kind
            );
            if c.component.count > 1 {
                label.push_str(&format!(" x{}", c.component.count));
            }
            if !c.usable {
                label.push_str(" (unusable)");
            }
            DrawnNode {
                label,
                color: if c.usable {
                    domain_color(c.component.domain)
                } else {
                    [120, 120, 120, 255]
                },
                id,
                pos: [0.0; 2],
            }
        }
        Node::Object(o) => DrawnNode {
            label: if o.attributes.hot {
                format!("{} (hot)", short_object_name(&o.id))
            } else {
                short_object_name(&o.id).to_string()
            },
            color: object_color(&o.attributes.kind, o.attributes.hot),
            id,
            pos: [0.0; 2],
        },
    }
}

/// Each site's outline on the floor: the rectangle around its objects (by the prefix of
/// their ids, `job2#1.table` -> `job2#1`), a little wider, just above the floor; by site.
fn site_outlines(objects: &[ObjectNode]) -> Vec<(String, Vec<[f32; 3]>)> {
    let mut bounds: BTreeMap<&str, [f64; 4]> = BTreeMap::new();
    for o in objects {
        if o.attributes.kind == ObjectKind::Ground {
            continue;
        }
        let Some((site, _)) = o.id.rsplit_once('.') else {
            continue;
        };
        let (l, s) = (o.attributes.location, o.attributes.size);
        if !(l[0].is_finite() && l[2].is_finite() && s[0].is_finite() && s[2].is_finite()) {
            continue;
        }
        let b = bounds.entry(site).or_insert([
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ]);
        b[0] = b[0].min(l[0] - s[0] / 2.0);
        b[1] = b[1].min(l[2] - s[2] / 2.0);
        b[2] = b[2].max(l[0] + s[0] / 2.0);
        b[3] = b[3].max(l[2] + s[2] / 2.0);
    }
    bounds
        .into_iter()
        .map(|(site, [x0, z0, x1, z1])| {
            let (x0, z0, x1, z1) = (
                (x0 - SITE_MARGIN) as f32,
                (z0 - SITE_MARGIN) as f32,
                (x1 + SITE_MARGIN) as f32,
                (z1 + SITE_MARGIN) as f32,
            );
            let y = 0.02;
            (
                site.to_string(),
                vec![
                    [x0, y, z0],
                    [x1, y, z0],
                    [x1, y, z1],
                    [x0, y, z1],
                    [x0, y, z0],
                ],
            )
        })
        .collect()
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

/// A colour halfway to white (a background that dark or coloured text reads on).
fn lighten(c: [u8; 4]) -> [u8; 4] {
    let half = |v: u8| ((v as u16 + 255) / 2) as u8;
    [half(c[0]), half(c[1]), half(c[2]), 255]
}

/// A colour at 45 % of its brightness (text that reads on its own [`lighten`]ed tint).
fn darken(c: [u8; 4]) -> [u8; 4] {
    let dim = |v: u8| (v as u16 * 45 / 100) as u8;
    [dim(c[0]), dim(c[1]), dim(c[2]), 255]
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
