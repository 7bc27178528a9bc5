//! The world itself: robots' bodies, job sites and the rules of their physics, pure and
//! deterministic (no async, no zenoh, no wall clock). [`World::submit`] starts an action,
//! [`World::step`] advances the clock by [`WorldConfig::dt_s`] and returns the actions that
//! ended. The same seed and the same submissions at the same steps give the same results,
//! bit for bit: robots are kept and advanced in id order, and the only randomness is one
//! seeded [`StdRng`].
//!
//! This module holds the world itself (config, bodies, towers, submitting and stepping
//! actions); [`nav`] plans a driving robot's way and holds the yield rule, `motion` drives
//! robots along it (force-based), `index` is the spatial index of the floor, `actions`
//! checks and applies the timed actions, `site` lays out job sites, `snapshot` publishes the
//! world to observers.
//!
//! # Frame
//!
//! The world frame has `y` up; floor points are `[x, z]`; a pose is `[x, z, heading]` with
//! `heading = atan2(dz, dx)` of the last motion (rad). The floor is at height 0 except on
//! [`Platform`]s (axis-aligned rectangles; where they overlap the highest counts). A robot
//! on the floor has its base at the floor's height under its centre; a robot in a tower has
//! its base on the top of the robot below it. A component at plane `y` of a robot reaches the
//! absolute height `base_height_units + position[1]` (plane 1 is the bottom, so the gripper
//! at plane 4 of a 4-unit robot on the floor reaches 4; an M (3 units) on an L (5 units)
//! reaches 8).
//!
//! # Rules (the project's documented physics choices; constants are [`WorldConfig`]'s
//! defaults)
//!
//! The rules the planner plans by (reach, docking, ports, landing, heat) are defined once in
//! [`capmesh_core::rules`] and called from here; the config's reach and dock range default to
//! its constants.
//!
//! - **Preconditions** of every action are checked when it is submitted (a failure is an
//!   immediate [`Outcome`] whose error names the robot, the component and the object) and,
//!   for the timed actions, again when it ends (the world may have changed meanwhile: the
//!   tower moved, another robot took the box). A robot does one action at a time; a robot
//!   with an empty battery (0%) does nothing. A battery below 30% is only reported.
//! - **MoveTo** (only the bottom of a tower drives; a carried robot's MoveTo fails naming its
//!   carrier; speed is the bottom robot's `model.speed_units_per_s`, and a robot with speed 0
//!   or no locomotion component cannot drive). When the move is submitted the robot plans
//!   its *way* ([`nav`]): A* over a grid of the floor around it and its goal, around tables,
//!   towers standing on the floor (idle, or doing a timed action) and platform edges it
//!   cannot cross, string-pulled into straight segments. It drives along the way, re-plans
//!   when it stalls (with the moving robots near it on the map), and fails when there is no
//!   way for [`nav::WALLED_IN_S`] (10 s; it tries again every second, as standing robots may
//!   leave): "walled in", naming the robots, tables and edges that enclose it, or "no way"
//!   to a goal that is walled in or cut off. Moving towers give way to each other by id
//!   ([`nav`], yield rule: the lower id of the bottom robots has the right of way; the other
//!   waits while it is ahead within [`nav::YIELD_RANGE_UNITS`], or steps out of its lane when
//!   it is heading at it), so who passes first is a rule, not the perturbation's luck.
//!   Each step is force-based, after Semmani et
//!   al., "Force-based algorithm for motion planning of large agent": a unit attraction
//!   toward the next point of the way (for the last [`nav::FINAL_APPROACH_UNITS`] of the
//!   last segment, toward the goal itself) plus, for every obstacle whose surface is within
//!   `repulsion_range_units` (1.5) of the robot's, a repulsion of weight
//!   `w = (range - d) / range` (clamped to [0, 2]) directed away from the obstacle's nearest
//!   point, with a tangential part `w * max(0, -away . attraction)` that turns the robot
//!   around an obstacle in its way toward the side of the goal (a robot straight ahead: keep
//!   right, so two robots meeting head-on pass each other), plus a seeded tangential
//!   perturbation of at most `perturbation` (0.05) to escape local minima. Obstacles of the
//!   field: tables (discs of radius `table_radius_units`, 1), other towers (discs of
//!   `robot_radius_units`, 0.4; robots of the driving tower are not obstacles to it) and
//!   platform edges the robot cannot cross (a step up or down higher than `max_step_units`,
//!   0.3); along the way, where the standing obstacles are the plan's business, only moving
//!   towers with the right of way repel. On top of the forces,
//!   a hard constraint: a step that would bring a robot closer than `2 * radius` to another
//!   tower or `table radius + radius` to a table, or across an edge higher than
//!   `max_step_units`, is not taken (the robot turns the step by 30 degrees at a time, up
//!   to 120 either way, then tries straight out of what it stands too close to, else stays).
//!   The step is `speed * dt_s` (never past the goal). The whole tower moves as one: robots
//!   standing on it, and the boxes they hold, keep its x, z. It ends ok within
//!   `within_units` of the goal and fails ("stuck") when it has not arrived after
//!   `3 x the way's length / speed + 20 s` (steps spent giving way do not count). Driving
//!   drains the bottom robot's battery by
//!   `drain_pct_per_unit` (0.1) per unit, times the number of robots carried + 1; a battery
//!   that reaches 0 stops the tower (the move fails).
//! - **Obstacle checks** (the forces, the hard limits, a detach spot, the way's map) look
//!   only at the bodies near the robot, through a uniform grid of the floor (`index`, cells
//!   `repulsion_range + 2 * radius` wide) that holds every robot and table; it returns them
//!   in id order, so the results are those of a pass over every body, bit for bit.
//! - **Detect{component}** (a perception component), `detect_s` (0.5 s): a [`Seen`] for every
//!   object whose footprint is within `sense_range_units` (6) of the robot's centre, and for
//!   the supports they rest on. `hot_known` only when the sensor has level >= 3 or type 3, and
//!   then `hot` is the truth; otherwise every `hot` is reported false.
//! - **Grasp{component, object}** (a manipulation component), `grasp_s` (1 s): the object is a
//!   box nobody holds, its location is within `max(size x, z) / 2 + grasp_reach_units` (1.5)
//!   of the robot's centre horizontally, the gripper's absolute height is at least the box's
//!   height (its location `y`), and the component holds fewer than its `count` objects. The
//!   box leaves its `On` relation and moves with the robot (located at the gripper). Heat is
//!   not enforced: a hot box can be grasped (the job's goal says it should stay).
//! - **Release{component, onto}**, `release_s` (1 s): the component holds a box (the first it
//!   took is released first), `onto` is a place or a table within reach (the same rule, with
//!   `onto`'s extent), and the gripper is at least as high as `onto`'s top. The box ends `On`
//!   `onto`, on its top (the k-th box on a support takes the k-th slot of a 3 x 3 grid,
//!   0.6 apart, centre first).
//! - **Assemble{onto}**, `assemble_s` (4 s): the acting robot must stand on the floor (with
//!   whatever stands on it; a robot without locomotion may join too, the dock lifts it), and
//!   be within `dock_range_units` (1.6, centre to centre) of the tower of `onto`, a tower it
//!   is not part of. Ports follow `capmesh_core::rules::ports_needed`: the
//!   ground contact takes one port of the bottom member and every joint one port of each
//!   side, so the tower's current top, which becomes a middle (or bottom) member, needs at
//!   least 2 ports and the joining robot at least 1 (2 if something stands on it); adjacent
//!   members must share a connector standard in either model (levels or types, as
//!   `tower::compatible`). One robot at a time joins a tower. At the end the acting robot
//!   stands on the tower's top: its base height is the tower's top, its x, z the tower's.
//! - **Detach**, `detach_s` (2 s): a carried robot (with whatever stands on it) leaves to the
//!   floor `detach_offset_units` (1.2) beside its tower: the first of 8 directions (every
//!   45 degrees, starting to the tower's right) that is free of towers and tables and no
//!   step higher than `max_step_units` from the tower's floor.
//! - Every timed action that runs to its end drains the acting robot's battery by
//!   `drain_pct_per_action` (0.2).
//! - **A robot that is gone** ([`World::power_down`]; the service calls it when the robot's
//!   liveliness token goes) stops where it is, and its grippers open: each box it held lands
//!   on the floor just beyond its edge (`robot_radius_units` + the box's half extent +
//!   0.05), in the first of 8 directions from its front that is level and clear of tables,
//!   robots and the other boxes it dropped, resting on its site's ground. Its body stays.
//!
//! # Sites
//!
//! [`World::add_site`] lays out one job's objects: `<prefix>.ground` (ground),
//! `<prefix>.table` (table, size `[2, table_height, 2]`, on the floor at `table_at`),
//! `<prefix>.place` (place, a `[3, 0, 3]` floor marking at `place_at`) and the boxes
//! `<prefix>.box1..N` (size `[0.5, 0.5, 0.5]`, weight 1, at the table's centre on its top; the
//! first `hot_boxes` are hot), with `box On table`, `table On ground`, `place On ground`. The
//! [`Site`] it returns is what the agent is told: every `hot` false.
//!
//! # Snapshots
//!
//! [`World::snapshots`] gives the bodies that changed since its last call in chunks of at
//! most `max_bodies_per_msg` bodies and [`SNAPSHOT_BUDGET_BYTES`] encoded; every object and
//! `On` relation comes in the first chunk (in the following ones only if they do not fit in
//! one message). There is always at least one chunk.

mod actions;
mod index;
mod motion;
pub mod nav;
mod site;
mod snapshot;
mod vector;
use capmesh_core::rules;
use capmesh_protocol::graph::{ObjectKind, ObjectNode};
use capmesh_protocol::messages::driver_to_robot::{Body, Outcome, Seen};
use capmesh_protocol::messages::robot_to_driver::{Act, Command};
use capmesh_protocol::RobotSpec;
use rand::rngs::StdRng;
use rand::SeedableRng;
use std::collections::{BTreeMap, BTreeSet};
use vector::{dist, xz};

/// The most bytes one encoded [`Snapshot`] message is allowed by [`World::snapshots`]: well
/// under the wire's 64 KiB limit.
pub const SNAPSHOT_BUDGET_BYTES: usize = 48 * 1024;

/// Simulated seconds without getting 0.05 units further along its way after which a driving
/// robot plans its way again (in the last metres: first follows the obstacle's boundary
/// instead of the field for as long again).
pub const STALL_S: f64 = 2.0;

/// A raised (or sunken) rectangle of the floor.
#[derive(Debug, Clone, PartialEq)]
pub struct Platform {
    /// Corner with the smallest `[x, z]`.
    pub min: [f64; 2],
    /// Corner with the largest `[x, z]`.
    pub max: [f64; 2],
    /// Height of its surface above the floor's zero.
    pub height_units: f64,
}

impl Platform {
    fn contains(&self, p: [f64; 2]) -> bool {
        p[0] >= self.min[0] && p[0] <= self.max[0] && p[1] >= self.min[1] && p[1] <= self.max[1]
    }
}

/// The world's constants (see the module documentation for what each rule does).
#[derive(Debug, Clone, PartialEq)]
pub struct WorldConfig {
    /// Seed of the planner's perturbation.
    pub seed: u64,
    /// Simulated seconds per [`World::step`].
    pub dt_s: f64,
    /// Every robot is a disc of this radius.
    pub robot_radius_units: f64,
    /// Obstacles whose surface is closer than this to the robot's repel it.
    pub repulsion_range_units: f64,
    /// Tables are obstacles of this radius.
    pub table_radius_units: f64,
    /// Largest tangential perturbation of the planner (relative to the unit attraction).
    pub perturbation: f64,
    /// Grasp and release reach: horizontal distance from the robot's centre to an object's
    /// location, beyond the object's half extent `max(size x, z) / 2`. The planner plans with
    /// [`rules::REACH_MARGIN_UNITS`], the default.
    pub grasp_reach_units: f64,
    /// Largest centre-to-centre distance for [`Command::Assemble`]. The planner plans with
    /// [`rules::DOCK_REACH_UNITS`], the default.
    pub dock_range_units: f64,
    /// Where a detached robot lands, centre to centre from its tower.
    pub detach_offset_units: f64,
    /// How far a [`Command::Detect`] sees.
    pub sense_range_units: f64,
    /// Duration of a detection.
    pub detect_s: f64,
    /// Duration of a grasp.
    pub grasp_s: f64,
    /// Duration of a release.
    pub release_s: f64,
    /// Duration of an assembly.
    pub assemble_s: f64,
    /// Duration of a detachment.
    pub detach_s: f64,
    /// Battery used per unit driven, per robot moved (the driver and every robot it carries).
    pub drain_pct_per_unit: f64,
    /// Battery used by every other action.
    pub drain_pct_per_action: f64,
    /// The highest step up or down a robot can drive over.
    pub max_step_units: f64,
    /// The floor's heights (0 elsewhere).
    pub platforms: Vec<Platform>,
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            seed: 0,
            dt_s: 0.05,
            robot_radius_units: 0.4,
            repulsion_range_units: 1.5,
            table_radius_units: 1.0,
            perturbation: 0.05,
            grasp_reach_units: rules::REACH_MARGIN_UNITS,
            dock_range_units: rules::DOCK_REACH_UNITS,
            detach_offset_units: 1.2,
            sense_range_units: 6.0,
            detect_s: 0.5,
            grasp_s: 1.0,
            release_s: 1.0,
            assemble_s: 4.0,
            detach_s: 2.0,
            drain_pct_per_unit: 0.1,
            drain_pct_per_action: 0.2,
            max_step_units: 0.3,
            platforms: Vec::new(),
        }
    }
}

/// Why a robot cannot be put into the world.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetupError {
    /// Robot ids are unique in a world.
    #[error("robot `{0}` is already in the world")]
    DuplicateRobot(String),
    /// A pose must be finite.
    #[error("robot `{robot}`: pose {pose:?} is not finite")]
    BadPose {
        /// The robot.
        robot: String,
        /// The pose given.
        pose: [f64; 3],
    },
}

/// What a timed action does when it ends.
#[derive(Debug, Clone, PartialEq)]
enum Effect {
    Detect { component: u32 },
    Grasp { component: u32, object: String },
    Release { component: u32, onto: String },
    Assemble { onto: String },
    Detach,
}

#[derive(Debug, Clone, PartialEq)]
enum Running {
    Move {
        goal: [f64; 2],
        within: f64,
        deadline_step: u64,
    },
    Timed {
        ends_at_step: u64,
        effect: Effect,
    },
}

#[derive(Debug, Clone, PartialEq)]
struct RobotState {
    spec: RobotSpec,
    pose: [f64; 3],
    battery_pct: f64,
    /// The robot it stands on.
    below: Option<String>,
    /// The robot standing on it.
    above: Option<String>,
    holding: Vec<(u32, String)>,
    action: Option<(u64, Running)>,
    /// The whole percent last returned by [`World::take_battery_crossings`].
    reported_pct: i64,
}

/// The world: robots, objects, the clock. See the module documentation.
#[derive(Debug, Clone)]
pub struct World {
    cfg: WorldConfig,
    step_count: u64,
    rng: StdRng,
    /// Per driving robot: its planned way and its progress along it ([`nav`]).
    nav: BTreeMap<String, nav::Nav>,
    robots: BTreeMap<String, RobotState>,
    /// Every robot's floor point (carried ones at their tower's), for the obstacle checks.
    robot_index: index::Grid,
    /// Every table's floor point, by object id.
    table_index: index::Grid,
    objects: BTreeMap<String, ObjectNode>,
    /// Object -> what it rests on.
    on: BTreeMap<String, String>,
    /// Held box -> (robot, component).
    held: BTreeMap<String, (String, u32)>,
    /// Site prefix -> its object ids.
    sites: BTreeMap<String, Vec<String>>,
    /// Bodies changed since the last snapshot.
    dirty: BTreeSet<String>,
    objects_dirty: bool,
}

impl World {
    /// An empty world at time 0.
    pub fn new(cfg: WorldConfig) -> World {
        let mut cfg = cfg;
        if !(cfg.dt_s.is_finite() && cfg.dt_s > 0.0) {
            cfg.dt_s = WorldConfig::default().dt_s;
        }
        // A cell as wide as the farthest a robot's surface feels another's.
        let obstacle_cell = cfg.repulsion_range_units + 2.0 * cfg.robot_radius_units;
        World {
            rng: StdRng::seed_from_u64(cfg.seed),
            cfg,
            step_count: 0,
            nav: BTreeMap::new(),
            robots: BTreeMap::new(),
            robot_index: index::Grid::new(obstacle_cell),
            table_index: index::Grid::new(obstacle_cell),
            objects: BTreeMap::new(),
            on: BTreeMap::new(),
            held: BTreeMap::new(),
            sites: BTreeMap::new(),
            dirty: BTreeSet::new(),
            objects_dirty: false,
        }
    }

    /// A world whose spatial index has cells `cell_units` wide: one huge cell holds every
    /// body, so every check looks at every pair (the reference the index is tested against).
    #[cfg(test)]
    fn with_index_cell(cfg: WorldConfig, cell_units: f64) -> World {
        let mut w = World::new(cfg);
        w.robot_index = index::Grid::new(cell_units);
        w.table_index = index::Grid::new(cell_units);
        w
    }

    /// The constants.
    pub fn config(&self) -> &WorldConfig {
        &self.cfg
    }

    /// The clock, in simulated seconds.
    pub fn now_s(&self) -> f64 {
        self.step_count as f64 * self.cfg.dt_s
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step_count
    }

    /// Puts a robot on the floor at `pose` (`[x, z, heading]`), with the battery its spec
    /// says (clamped to 0..=100).
    pub fn add_robot(&mut self, spec: &RobotSpec, pose: [f64; 3]) -> Result<(), SetupError> {
        if self.robots.contains_key(&spec.id) {
            return Err(SetupError::DuplicateRobot(spec.id.clone()));
        }
        if pose.iter().any(|v| !v.is_finite()) {
            return Err(SetupError::BadPose {
                robot: spec.id.clone(),
                pose,
            });
        }
        let battery = if spec.battery_pct.is_finite() {
            spec.battery_pct.clamp(0.0, 100.0)
        } else {
            0.0
        };
        self.robots.insert(
            spec.id.clone(),
            RobotState {
                spec: spec.clone(),
                pose,
                battery_pct: battery,
                below: None,
                above: None,
                holding: Vec::new(),
                action: None,
                reported_pct: battery.floor() as i64,
            },
        );
        self.robot_index.put(&spec.id, [pose[0], pose[1]]);
        self.dirty.insert(spec.id.clone());
        Ok(())
    }

    /// The robots' ids, in order.
    pub fn robot_ids(&self) -> Vec<String> {
        self.robots.keys().cloned().collect()
    }

    /// Sets a robot's battery (clamped to 0..=100); false for an unknown robot.
    pub fn set_battery(&mut self, id: &str, pct: f64) -> bool {
        let Some(r) = self.robots.get_mut(id) else {
            return false;
        };
        r.battery_pct = if pct.is_finite() {
            pct.clamp(0.0, 100.0)
        } else {
            0.0
        };
        self.dirty.insert(id.to_string());
        true
    }

    /// The floor's height at a point.
    pub fn floor_at(&self, p: [f64; 2]) -> f64 {
        self.cfg
            .platforms
            .iter()
            .filter(|pl| pl.contains(p))
            .map(|pl| pl.height_units)
            .fold(None, |m: Option<f64>, h| Some(m.map_or(h, |m| m.max(h))))
            .unwrap_or(0.0)
    }

    /// Some robot is in the middle of an action.
    pub fn busy(&self) -> bool {
        self.robots.values().any(|r| r.action.is_some())
    }

    /// The robot is in the middle of an action.
    pub fn is_acting(&self, id: &str) -> bool {
        self.robots.get(id).is_some_and(|r| r.action.is_some())
    }

    /// Stops what robot `id` is doing (a drive stops where it is; a timed action ends
    /// without its effect) and returns the stopped action's failed outcome: a new command
    /// supersedes the one in progress, as on a real robot.
    pub fn preempt(&mut self, id: &str, by: u64) -> Option<Outcome> {
        let (running, _) = self.robots.get_mut(id)?.action.take()?;
        self.nav.remove(id);
        self.dirty.insert(id.to_string());
        Some(self.outcome(
            id,
            running,
            Some(format!(
                "robot `{id}`: action {running} was superseded by action {by}"
            )),
            Vec::new(),
        ))
    }

    /// Robot `id` is gone (in a simulation: its session left the mesh, so nothing drives
    /// its body any more). It stops where it is (its action ends, failed, with `why`), and
    /// its grippers open: each box it holds drops to the floor beside it (see
    /// `drop_spot`), resting on its site's ground, where another robot can reach it.
    /// The body stays, an obstacle like any standing robot. Returns the stopped action's
    /// outcome, if one was running, and the boxes dropped.
    pub fn power_down(&mut self, id: &str, why: &str) -> (Option<Outcome>, Vec<String>) {
        let Some(r) = self.robots.get_mut(id) else {
            return (None, Vec::new());
        };
        let stopped = r.action.take();
        let holding = std::mem::take(&mut r.holding);
        let floor_pose = self.robots[&self.bottom_of(id)].pose;
        self.nav.remove(id);
        self.dirty.insert(id.to_string());
        let stopped = stopped.map(|(action_id, _)| {
            self.outcome(
                id,
                action_id,
                Some(format!(
                    "robot `{id}` stopped during action {action_id}: {why}"
                )),
                Vec::new(),
            )
        });
        let mut dropped = Vec::new();
        let mut taken: Vec<[f64; 2]> = Vec::new();
        for (_, object) in holding {
            self.held.remove(&object);
            let half = self
                .objects
                .get(&object)
                .map_or(0.0, |o| rules::half_extent_units(&o.attributes));
            let spot = self.drop_spot(floor_pose, half, &taken);
            taken.push(spot);
            let ground = self
                .sites
                .iter()
                .find(|(_, ids)| ids.contains(&object))
                .map(|(prefix, _)| format!("{prefix}.ground"))
                .filter(|g| self.objects.contains_key(g));
            let floor = self.floor_at(spot);
            if let Some(o) = self.objects.get_mut(&object) {
                o.attributes.location = [spot[0], floor, spot[1]];
            }
            match ground {
                Some(g) => {
                    self.on.insert(object.clone(), g);
                }
                None => {
                    self.on.remove(&object);
                }
            }
            self.objects_dirty = true;
            dropped.push(object);
        }
        (stopped, dropped)
    }

    /// A body as its robot knows it.
    pub fn body(&self, id: &str) -> Option<Body> {
        let r = self.robots.get(id)?;
        Some(Body {
            robot: id.to_string(),
            pose: r.pose,
            base_height_units: self.base_height(id),
            height_units: f64::from(r.spec.model.height_units),
            battery_pct: r.battery_pct,
            carried_by: r.below.clone(),
            holding: r.holding.clone(),
        })
    }

    /// The robots of `id`'s tower, bottom to top (just `id` for a robot on its own).
    pub fn tower_of(&self, id: &str) -> Vec<String> {
        self.stack_from(&self.bottom_of(id))
    }

    fn bottom_of(&self, id: &str) -> String {
        let mut cur = id.to_string();
        let mut guard = 0;
        while let Some(below) = self.robots.get(&cur).and_then(|r| r.below.clone()) {
            cur = below;
            guard += 1;
            if guard > self.robots.len() {
                break;
            }
        }
        cur
    }

    /// `id` and every robot standing on it, bottom to top.
    fn stack_from(&self, id: &str) -> Vec<String> {
        let mut out = Vec::new();
        let mut cur = Some(id.to_string());
        while let Some(c) = cur {
            if out.contains(&c) || !self.robots.contains_key(&c) {
                break;
            }
            cur = self.robots[&c].above.clone();
            out.push(c);
        }
        out
    }

    fn base_height(&self, id: &str) -> f64 {
        let mut h = 0.0;
        let mut cur = id.to_string();
        let mut guard = 0;
        loop {
            let Some(r) = self.robots.get(&cur) else {
                return h;
            };
            match &r.below {
                Some(b) => {
                    h += self
                        .robots
                        .get(b)
                        .map_or(0.0, |rb| f64::from(rb.spec.model.height_units));
                    cur = b.clone();
                }
                None => return h + self.floor_at([r.pose[0], r.pose[1]]),
            }
            guard += 1;
            if guard > self.robots.len() {
                return h;
            }
        }
    }

    /// The whole percents that robots' batteries crossed since the last call: the robots
    /// whose `floor(battery)` changed.
    pub fn take_battery_crossings(&mut self) -> Vec<String> {
        let mut out = Vec::new();
        for (id, r) in &mut self.robots {
            let whole = r.battery_pct.floor() as i64;
            if whole != r.reported_pct {
                r.reported_pct = whole;
                out.push(id.clone());
            }
        }
        out
    }

    fn outcome(
        &self,
        robot: &str,
        action_id: u64,
        error: Option<String>,
        seen: Vec<Seen>,
    ) -> Outcome {
        Outcome {
            robot: robot.to_string(),
            action_id,
            error,
            sim_time_s: self.now_s(),
            seen,
            body: self.body(robot).unwrap_or_else(|| Body::unknown(robot)),
        }
    }

    fn steps_for(&self, seconds: f64) -> u64 {
        let s = (seconds.max(0.0) / self.cfg.dt_s - 1e-9).ceil();
        (s as u64).max(1)
    }

    /// Starts an action. `Err` is the outcome of an action answered at once: one that failed
    /// at once (unknown robot, already acting, a precondition not met; the error names the
    /// robot, the component and the object), or a `Report`, which takes no time and has no
    /// error.
    // The failure is the outcome the robot is answered with, as the protocol has it; it is
    // built once per refused action, so its size does not matter.
    #[allow(clippy::result_large_err)]
    pub fn submit(&mut self, act: Act) -> Result<(), Outcome> {
        let fail =
            |w: &World, e: String| Err(w.outcome(&act.robot, act.action_id, Some(e), Vec::new()));
        let Some(r) = self.robots.get(&act.robot) else {
            return fail(self, format!("no robot `{}` in the world", act.robot));
        };
        if act.command == Command::Report {
            return Err(self.outcome(&act.robot, act.action_id, None, Vec::new()));
        }
        if let Some((running, _)) = &r.action {
            return fail(
                self,
                format!("robot `{}` is already acting (action {running})", act.robot),
            );
        }
        if r.battery_pct <= 0.0 {
            return fail(self, format!("robot `{}`: the battery is empty", act.robot));
        }
        let running = match &act.command {
            Command::MoveTo {
                goal_units,
                within_units,
            } => {
                if let Err(e) = self.check_move(&act.robot, *goal_units, *within_units) {
                    return fail(self, e);
                }
                // The way is planned now; the deadline allows three times its length.
                let way = self.plan_way(&act.robot, *goal_units, *within_units, false);
                let r = &self.robots[&act.robot];
                let d = dist([r.pose[0], r.pose[1]], *goal_units);
                let length = way.as_ref().map_or(d, |w| w.length_units.max(d));
                let limit = 3.0 * length / r.spec.model.speed_units_per_s + 20.0;
                let step = self.step_count;
                let nav = match way {
                    Ok(route) => nav::Nav::Route(route),
                    Err(reason) => nav::Nav::NoWay {
                        since: step,
                        retry_at: step + self.steps_for(nav::REPLAN_S),
                        reason,
                    },
                };
                self.nav.insert(act.robot.clone(), nav);
                Running::Move {
                    goal: *goal_units,
                    within: *within_units,
                    deadline_step: self.step_count + self.steps_for(limit),
                }
            }
            command => {
                let (effect, seconds) = match command {
                    Command::Detect { component } => (
                        Effect::Detect {
                            component: *component,
                        },
                        self.cfg.detect_s,
                    ),
                    Command::Grasp { component, object } => (
                        Effect::Grasp {
                            component: *component,
                            object: object.clone(),
                        },
                        self.cfg.grasp_s,
                    ),
                    Command::Release { component, onto } => (
                        Effect::Release {
                            component: *component,
                            onto: onto.clone(),
                        },
                        self.cfg.release_s,
                    ),
                    Command::Assemble { onto } => {
                        (Effect::Assemble { onto: onto.clone() }, self.cfg.assemble_s)
                    }
                    Command::Detach => (Effect::Detach, self.cfg.detach_s),
                    Command::MoveTo { .. } | Command::Report => unreachable!("handled above"),
                };
                if let Err(e) = self.check_effect(&act.robot, &effect, true) {
                    return fail(self, e);
                }
                Running::Timed {
                    ends_at_step: self.step_count + self.steps_for(seconds),
                    effect,
                }
            }
        };
        if let Some(r) = self.robots.get_mut(&act.robot) {
            r.action = Some((act.action_id, running));
        }
        Ok(())
    }

    /// Advances the clock by `dt_s` and returns the outcomes of the actions that ended, in
    /// robot id order.
    pub fn step(&mut self) -> Vec<Outcome> {
        self.step_count += 1;
        let acting: Vec<String> = self
            .robots
            .iter()
            .filter(|(_, r)| r.action.is_some())
            .map(|(id, _)| id.clone())
            .collect();
        let mut out = Vec::new();
        for id in acting {
            let Some((action_id, running)) = self.robots[&id].action.clone() else {
                continue;
            };
            let ended = match running {
                Running::Move {
                    goal,
                    within,
                    deadline_step,
                } => self.drive(&id, goal, within, deadline_step),
                Running::Timed {
                    ends_at_step,
                    effect,
                } => {
                    if self.step_count >= ends_at_step {
                        Some(self.finish(&id, &effect))
                    } else {
                        None
                    }
                }
            };
            if let Some(result) = ended {
                if let Some(r) = self.robots.get_mut(&id) {
                    r.action = None;
                }
                self.dirty.insert(id.clone());
                let (error, seen) = match result {
                    Ok(seen) => (None, seen),
                    Err(e) => (Some(e), Vec::new()),
                };
                out.push(self.outcome(&id, action_id, error, seen));
            }
        }
        out
    }

    fn drain(&mut self, id: &str, pct: f64) {
        if let Some(r) = self.robots.get_mut(id) {
            r.battery_pct = (r.battery_pct - pct).max(0.0);
            self.dirty.insert(id.to_string());
        }
    }

    /// The floor points of the tables that may be within `radius` of `p` (a superset, from
    /// the index), in object id order.
    fn tables_near(&self, p: [f64; 2], radius: f64) -> Vec<[f64; 2]> {
        self.table_index
            .near(p, radius)
            .into_iter()
            .filter_map(|t| self.objects.get(t))
            .filter(|o| o.attributes.kind == ObjectKind::Table)
            .map(|o| xz(o.attributes.location))
            .collect()
    }

    /// Puts every robot standing on `bottom` at its x, z and heading, and the boxes they hold
    /// at their grippers.
    fn sync_tower(&mut self, bottom: &str) {
        let Some(pose) = self.robots.get(bottom).map(|r| r.pose) else {
            return;
        };
        for id in self.stack_from(bottom) {
            if let Some(r) = self.robots.get_mut(&id) {
                r.pose = pose;
            }
            self.robot_index.put(&id, [pose[0], pose[1]]);
            self.dirty.insert(id.clone());
            self.sync_held(&id);
        }
    }

    fn sync_held(&mut self, id: &str) {
        let Some(r) = self.robots.get(id) else {
            return;
        };
        if r.holding.is_empty() {
            return;
        }
        let base = self.base_height(id);
        let moves: Vec<(String, [f64; 3])> = r
            .holding
            .iter()
            .map(|(c, o)| {
                let y = r
                    .spec
                    .model
                    .components
                    .get(*c as usize)
                    .map_or(0.0, |c| f64::from(c.position[1]));
                (o.clone(), [r.pose[0], base + y, r.pose[1]])
            })
            .collect();
        for (o, at) in moves {
            if let Some(node) = self.objects.get_mut(&o) {
                node.attributes.location = at;
            }
        }
        self.objects_dirty = true;
    }
}

#[cfg(test)]
mod tests;
