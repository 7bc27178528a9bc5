//! The synchronous half of the bridge: [`Logger`] turns decoded capmesh messages into rerun
//! calls. Every rerun call of the crate goes through it, so a recording can be built (and
//! read back) without zenoh. What it draws is built beside it: a team's graph
//! ([`crate::team_graph`]), a decision's matrices ([`crate::matrices`]), the text lines of
//! decisions and events ([`crate::text_lines`]), labels and colours ([`crate::style`],
//! [`crate::led`]).
//!
//! What goes where (the entity paths, named in [`crate::paths`]); the blueprint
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
use crate::led;
use crate::matrices::log_matrices;
use crate::paths::{self, SIM_TIME};
use crate::style::{object_color, robot_label};
use crate::team_graph::{boxes_placed, DrawnGraph, DrawnLayer};
use crate::text_lines::{decision_line, event_line, is_favor_event};
use crate::VizError;
use capmesh_core::odkg::{ObjectKind, ObjectNode, Odkg};
use capmesh_protocol::messages::driver_to_robot::{Body, Snapshot};
use capmesh_protocol::messages::robot_to_observer::{
    Event, JobRecord, JobStatus, Matrices, Status,
};
use capmesh_protocol::messages::team::Shared;
use capmesh_protocol::Message;
use rerun::{
    AsComponents, Boxes3D, EntityPath, GraphEdges, GraphNodes, LineStrips3D, RecordingStream,
    Scalars, TextLog,
};
use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::time::Duration;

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

/// What the logger knows of one agent's team: the job it works on and the knowledge graph
/// its shared updates built.
#[derive(Debug, Default)]
struct SharedGraph {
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
    teams: BTreeMap<String, SharedGraph>,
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

    /// Draws one decision's matrices under `base` ([`log_matrices`]), at the simulated time.
    fn log_matrices_at(
        &self,
        base: EntityPath,
        m: &Matrices,
        job: &str,
        agent: &str,
    ) -> Result<(), VizError> {
        log_matrices(&|path, what| self.log_at(path, what), base, m, job, agent)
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
        let (line, level) = decision_line(r);
        self.log_at(paths::DECISIONS, &TextLog::new(line).with_level(level))?;

        if let Some(m) = &r.matrices {
            self.log_matrices_at(paths::matrices(&r.agent), m, &r.job, &r.agent)?;
            self.matrices
                .insert(r.agent.clone(), (r.job.clone(), m.clone()));
            let shown = self
                .selected
                .as_ref()
                .is_some_and(|s| s.agent == r.agent && s.job == r.job);
            if shown {
                // Selected before its record came (by its team's graph).
                self.log_matrices_at(paths::SELECTED_MATRICES.into(), m, &r.job, &r.agent)?;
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
                self.log_matrices_at(paths::SELECTED_MATRICES.into(), &m, job, agent)?;
            }
            _ => self.log_at(paths::SELECTED_MATRICES, &rerun::Clear::recursive())?,
        }
        match self.teams.get(agent) {
            Some(t) if t.job == job => {
                let g = DrawnGraph::of(&t.odkg, agent);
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
        let (line, level) = event_line(e);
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

    fn log_layer(&self, path: EntityPath, layer: &DrawnLayer) -> Result<(), VizError> {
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
        let g = DrawnGraph::of(&team.odkg, agent);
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
