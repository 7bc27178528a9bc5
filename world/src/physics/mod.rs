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
//!   `team::compatible`). One robot at a time joins a tower. At the end the acting robot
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
mod tests {
    use super::vector::{dist, norm};
    use super::*;
    use crate::testing::paper;
    use capmesh_protocol::wire::{self, Message};
    use capmesh_protocol::TaskSpec;

    /// A robot of the paper's fleet (`like`), renamed `id`.
    fn robot(id: &str, like: &str) -> RobotSpec {
        let mut r = paper().robot(like).unwrap().clone();
        r.id = id.to_string();
        r.battery_pct = 100.0;
        r
    }

    fn world_with(robots: &[(&str, &str, [f64; 2])]) -> World {
        world_seeded(0, robots)
    }

    fn world_seeded(seed: u64, robots: &[(&str, &str, [f64; 2])]) -> World {
        let mut w = World::new(WorldConfig {
            seed,
            ..WorldConfig::default()
        });
        for (id, like, at) in robots {
            w.add_robot(&robot(id, like), [at[0], at[1], 0.0]).unwrap();
        }
        w
    }

    fn act(robot: &str, action_id: u64, command: Command) -> Act {
        Act {
            robot: robot.to_string(),
            action_id,
            command,
        }
    }

    fn move_to(robot: &str, goal: [f64; 2], within: f64) -> Act {
        act(
            robot,
            1,
            Command::MoveTo {
                goal_units: goal,
                within_units: within,
            },
        )
    }

    fn task(boxes: u32, hot: u32, height: f64) -> TaskSpec {
        TaskSpec {
            boxes,
            hot_boxes: hot,
            table_height_units: height,
        }
    }

    /// Steps until nothing acts; every step calls `each`. Returns the outcomes by robot.
    fn run_with(w: &mut World, mut each: impl FnMut(&World)) -> BTreeMap<String, Outcome> {
        let mut out = BTreeMap::new();
        for _ in 0..100_000 {
            if !w.busy() {
                return out;
            }
            for o in w.step() {
                out.insert(o.robot.clone(), o);
            }
            each(w);
        }
        panic!("the world never went idle");
    }

    fn run(w: &mut World) -> BTreeMap<String, Outcome> {
        run_with(w, |_| {})
    }

    /// Submits and runs one action to its end; `Err` for an immediate failure.
    fn one(w: &mut World, a: Act) -> Result<Outcome, String> {
        let robot = a.robot.clone();
        w.submit(a).map_err(|o| o.error.unwrap())?;
        Ok(run(w).remove(&robot).unwrap())
    }

    fn xz_of(w: &World, id: &str) -> [f64; 2] {
        let b = w.body(id).unwrap();
        [b.pose[0], b.pose[1]]
    }

    #[test]
    fn a_robot_drives_to_its_goal() {
        let mut w = world_with(&[("M1", "M1", [0.0, 0.0])]);
        let o = one(&mut w, move_to("M1", [5.0, 3.0], 0.2)).unwrap();
        assert_eq!(o.error, None);
        assert!(dist(xz_of(&w, "M1"), [5.0, 3.0]) <= 0.2 + 1e-9);
        // Speed 1: about the straight-line time.
        let straight = 34f64.sqrt() - 0.2;
        assert!(
            o.sim_time_s >= straight - 0.06 && o.sim_time_s < straight + 1.0,
            "{o:?}"
        );
        assert_eq!(o.body.base_height_units, 0.0);
    }

    #[test]
    fn a_robot_goes_around_a_table_in_its_way() {
        let mut w = world_with(&[("M1", "M1", [-5.0, 0.0])]);
        w.add_site("s", &task(1, 0, 4.0), [0.0, 0.0], [0.0, 20.0]);
        w.submit(move_to("M1", [5.0, 0.0], 0.3)).unwrap();
        let (mut closest, mut aside) = (f64::MAX, 0.0f64);
        let out = run_with(&mut w, |w| {
            let p = xz_of(w, "M1");
            closest = closest.min(norm(p));
            aside = aside.max(p[1].abs());
        });
        assert_eq!(out["M1"].error, None, "{:?}", out["M1"]);
        assert!(closest >= 1.4 - 1e-9, "touched the table: {closest}");
        assert!(aside > 1.0, "never went around: {aside}");
    }

    #[test]
    fn robots_crossing_paths_do_not_overlap() {
        let mut w = world_with(&[
            ("A", "M1", [-5.0, 0.0]),
            ("B", "M1", [5.0, 0.0]),
            ("C", "S1", [20.0, -5.0]),
            ("D", "M1", [15.0, 0.0]),
        ]);
        w.submit(move_to("A", [5.0, 0.0], 0.3)).unwrap();
        w.submit(move_to("B", [-5.0, 0.0], 0.3)).unwrap();
        w.submit(move_to("C", [20.0, 5.0], 0.3)).unwrap();
        w.submit(move_to("D", [25.0, 0.0], 0.3)).unwrap();
        let mut closest = f64::MAX;
        let out = run_with(&mut w, |w| {
            closest = closest
                .min(dist(xz_of(w, "A"), xz_of(w, "B")))
                .min(dist(xz_of(w, "C"), xz_of(w, "D")));
        });
        for id in ["A", "B", "C", "D"] {
            assert_eq!(out[id].error, None, "{:?}", out[id]);
        }
        assert!(closest >= 0.8 - 1e-9, "robots overlapped: {closest}");
    }

    #[test]
    fn a_robot_is_routed_around_a_wall_of_idle_robots_and_tables() {
        // A wall across the straight line: idle robots 0.7 apart (a robot needs 0.8 to
        // pass between two), closed at both ends by a table.
        let mut robots: Vec<(String, [f64; 2])> = (0..13)
            .map(|k| (format!("W{k:02}"), [0.0, -4.2 + 0.7 * f64::from(k)]))
            .collect();
        robots.push(("A".into(), [-6.0, 0.3]));
        let mut w = World::new(WorldConfig::default());
        for (id, at) in &robots {
            w.add_robot(&robot(id, "M1"), [at[0], at[1], 0.0]).unwrap();
        }
        w.add_site("n", &task(1, 0, 1.0), [0.0, 5.4], [30.0, 30.0]);
        w.add_site("s", &task(1, 0, 1.0), [0.0, -5.6], [30.0, -30.0]);
        w.submit(move_to("A", [6.0, 0.0], 0.3)).unwrap();
        let (mut to_robots, mut to_tables) = (f64::MAX, f64::MAX);
        let out = run_with(&mut w, |w| {
            let p = xz_of(w, "A");
            for (id, _) in robots.iter().filter(|(id, _)| id != "A") {
                to_robots = to_robots.min(dist(p, xz_of(w, id)));
            }
            to_tables = to_tables.min(dist(p, [0.0, 5.4])).min(dist(p, [0.0, -5.6]));
        });
        assert_eq!(out["A"].error, None, "{:?}", out["A"]);
        assert!(dist(xz_of(&w, "A"), [6.0, 0.0]) <= 0.3 + 1e-9);
        assert!(to_robots >= 0.8 - 1e-9, "touched the wall: {to_robots}");
        assert!(to_tables >= 1.4 - 1e-9, "touched a table: {to_tables}");
        // Around the end of the wall (about 2 x 7.7 units) at speed 1, not much more.
        assert!(out["A"].sim_time_s < 25.0, "{:?}", out["A"]);
        // The wall stood still.
        for (id, at) in robots.iter().filter(|(id, _)| id != "A") {
            assert_eq!(xz_of(&w, id), *at);
        }
    }

    #[test]
    fn a_robot_pressed_between_two_standing_robots_gets_out() {
        // A touches two idle robots on opposite sides (centres 2 r + 0.001 away, as the
        // world's hard limit leaves robots pushed together): two discs cannot enclose it,
        // whatever the angle of the pair to the planner's grid.
        for deg in [0.0f64, 30.0, 45.0, 70.0] {
            let mut w = World::new(WorldConfig::default());
            let d = 2.0 * w.cfg.robot_radius_units + 0.001;
            let (c, s) = (deg.to_radians().cos(), deg.to_radians().sin());
            w.add_robot(&robot("W0", "M1"), [d * c, d * s, 0.0])
                .unwrap();
            w.add_robot(&robot("W1", "M1"), [-d * c, -d * s, 0.0])
                .unwrap();
            w.add_robot(&robot("A", "M1"), [0.0, 0.0, 0.0]).unwrap();
            let goal = [-8.0 * s, 8.0 * c];
            let out = one(&mut w, move_to("A", goal, 0.3)).unwrap();
            assert_eq!(out.error, None, "at {deg} degrees: {out:?}");
            assert!(dist(xz_of(&w, "A"), goal) <= 0.3 + 1e-9, "at {deg} degrees");
        }
    }

    #[test]
    fn a_walled_in_robot_fails_saying_so() {
        // A ring of idle robots 0.7 apart around A.
        let mut w = World::new(WorldConfig::default());
        for k in 0..18 {
            let a = f64::from(k) * std::f64::consts::TAU / 18.0;
            w.add_robot(
                &robot(&format!("W{k:02}"), "M1"),
                [2.0 * a.cos(), 2.0 * a.sin(), 0.0],
            )
            .unwrap();
        }
        w.add_robot(&robot("A", "M1"), [0.0, 0.0, 0.0]).unwrap();
        w.submit(move_to("A", [10.0, 0.0], 0.3)).unwrap();
        let mut farthest = 0.0f64;
        let out = run_with(&mut w, |w| farthest = farthest.max(norm(xz_of(w, "A"))));
        let e = out["A"].error.clone().unwrap();
        assert!(
            e.contains("robot `A` is walled in") && e.contains("robot `W00`, robot `W01`"),
            "{e}"
        );
        assert!(farthest < 1.2 + 1e-9, "left the ring: {farthest}");
        // It waited for a way for WALLED_IN_S, then gave up.
        let t = out["A"].sim_time_s;
        assert!(
            (nav::WALLED_IN_S..nav::WALLED_IN_S + 0.5).contains(&t),
            "{t}"
        );
        // Two idle robots that leave open the ring: the next move gets there.
        assert_eq!(
            one(&mut w, move_to("W00", [5.0, 5.0], 0.3)).unwrap().error,
            None
        );
        assert_eq!(
            one(&mut w, move_to("W01", [5.0, 7.0], 0.3)).unwrap().error,
            None
        );
        let o = one(&mut w, move_to("A", [10.0, 0.0], 0.3)).unwrap();
        assert_eq!(o.error, None, "{o:?}");
    }

    #[test]
    fn two_movers_crossing_paths_both_arrive_the_lower_id_first() {
        // A and B would reach the crossing at the same moment; A's id comes first, so B
        // gives way, whatever the seed of the perturbation.
        for seed in 0..5 {
            let mut w = world_seeded(seed, &[("A", "M1", [-5.0, 0.0]), ("B", "M1", [0.0, -5.0])]);
            w.submit(move_to("A", [5.0, 0.0], 0.3)).unwrap();
            w.submit(move_to("B", [0.0, 5.0], 0.3)).unwrap();
            let mut closest = f64::MAX;
            let out = run_with(&mut w, |w| {
                closest = closest.min(dist(xz_of(w, "A"), xz_of(w, "B")))
            });
            let (a, b) = (&out["A"], &out["B"]);
            assert_eq!(
                (a.error.as_deref(), b.error.as_deref()),
                (None, None),
                "seed {seed}"
            );
            assert!(closest >= 0.8 - 1e-9, "seed {seed}: overlapped, {closest}");
            // A drives about straight through (9.7 units at speed 1); B waited for it.
            assert!(a.sim_time_s < 9.7 + 0.6, "seed {seed}: {a:?}");
            assert!(
                b.sim_time_s > a.sim_time_s + 0.5,
                "seed {seed}: {a:?} {b:?}"
            );
        }
        // Head on: A keeps its lane, B steps out of it.
        for seed in 0..5 {
            let mut w = world_seeded(seed, &[("A", "M1", [-5.0, 0.0]), ("B", "M1", [5.0, 0.0])]);
            w.submit(move_to("A", [5.0, 0.0], 0.3)).unwrap();
            w.submit(move_to("B", [-5.0, 0.0], 0.3)).unwrap();
            let (mut closest, mut a_aside) = (f64::MAX, 0.0f64);
            let out = run_with(&mut w, |w| {
                closest = closest.min(dist(xz_of(w, "A"), xz_of(w, "B")));
                a_aside = a_aside.max(xz_of(w, "A")[1].abs());
            });
            assert_eq!(out["A"].error, None, "seed {seed}");
            assert_eq!(out["B"].error, None, "seed {seed}");
            assert!(closest >= 0.8 - 1e-9, "seed {seed}: overlapped, {closest}");
            assert!(a_aside < 0.5, "seed {seed}: A left its lane by {a_aside}");
        }
    }

    #[test]
    fn the_spatial_index_gives_the_same_contacts_as_every_pair() {
        use rand::{Rng, SeedableRng};
        for seed in 0..2u64 {
            let mut rng = StdRng::seed_from_u64(seed);
            let cfg = WorldConfig {
                seed,
                ..WorldConfig::default()
            };
            let mut indexed = World::new(cfg.clone());
            let mut pairs = World::with_index_cell(cfg, 1e12);
            for k in 0..120 {
                let spec = robot(&format!("R{k:03}"), ["M1", "S1", "L1", "O1"][k % 4]);
                let pose = [
                    rng.random_range(0.0..40.0),
                    rng.random_range(0.0..40.0),
                    0.0,
                ];
                indexed.add_robot(&spec, pose).unwrap();
                pairs.add_robot(&spec, pose).unwrap();
            }
            for k in 0..8 {
                let table = [rng.random_range(0.0..40.0), rng.random_range(0.0..40.0)];
                for w in [&mut indexed, &mut pairs] {
                    w.add_site(&format!("s{k}"), &task(1, 0, 1.0), table, [20.0, 20.0]);
                }
            }
            // The checks themselves, at random points.
            let ids = indexed.robot_ids();
            for _ in 0..300 {
                let id = &ids[rng.random_range(0..ids.len())];
                let p = [rng.random_range(-2.0..42.0), rng.random_range(-2.0..42.0)];
                let to = [
                    p[0] + rng.random_range(-0.1..0.1),
                    p[1] + rng.random_range(-0.1..0.1),
                ];
                let goal = [rng.random_range(0.0..40.0), rng.random_range(0.0..40.0)];
                let att = [1.0, 0.0];
                assert_eq!(
                    indexed.step_allowed(id, p, to),
                    pairs.step_allowed(id, p, to),
                    "seed {seed}: {id} {p:?} -> {to:?}"
                );
                assert_eq!(
                    indexed.force(id, p, att, goal, true),
                    pairs.force(id, p, att, goal, true),
                    "seed {seed}: {id} at {p:?}"
                );
            }
            // And a whole run of many movers among them: the same bodies, bit for bit.
            // (Goals on free floor: a goal inside an obstacle only tests the walled-in rule.)
            let free = |w: &World, g: [f64; 2]| {
                w.robot_ids().iter().all(|o| dist(g, xz_of(w, o)) >= 1.5)
                    && w.tables_near(g, 2.5).is_empty()
            };
            for (k, id) in ids.iter().enumerate().filter(|(k, _)| k % 4 != 3).take(8) {
                let mut goal = [rng.random_range(0.0..40.0), rng.random_range(0.0..40.0)];
                while !free(&indexed, goal) {
                    goal = [rng.random_range(0.0..40.0), rng.random_range(0.0..40.0)];
                }
                for w in [&mut indexed, &mut pairs] {
                    let _ = w.submit(act(
                        id,
                        k as u64,
                        Command::MoveTo {
                            goal_units: goal,
                            within_units: 0.3,
                        },
                    ));
                }
            }
            for _ in 0..250 {
                assert_eq!(indexed.step(), pairs.step(), "seed {seed}");
            }
            for id in &ids {
                assert_eq!(indexed.body(id), pairs.body(id), "seed {seed}: {id}");
            }
        }
    }

    fn scripted(seed: u64) -> Vec<Body> {
        let mut w = world_seeded(
            seed,
            &[
                ("A", "M1", [-5.0, 0.0]),
                ("B", "M1", [5.0, 0.1]),
                ("C", "L1", [0.0, -4.0]),
            ],
        );
        w.add_site("s", &task(2, 1, 4.0), [0.0, 0.0], [0.0, 8.0]);
        w.submit(move_to("A", [5.0, 0.0], 0.2)).unwrap();
        w.submit(move_to("B", [-5.0, 0.0], 0.2)).unwrap();
        for _ in 0..40 {
            w.step();
        }
        w.submit(move_to("C", [0.0, 4.0], 0.2)).unwrap();
        run(&mut w);
        ["A", "B", "C"]
            .iter()
            .map(|id| w.body(id).unwrap())
            .collect()
    }

    #[test]
    fn the_same_seed_gives_the_same_bodies() {
        assert_eq!(scripted(7), scripted(7));
        // Another seed is another perturbation; it must still arrive.
        for b in scripted(8) {
            assert!(b.battery_pct < 100.0);
        }
    }

    #[test]
    fn heat_is_seen_only_with_a_heat_sensor() {
        let mut w = world_with(&[("O1", "O1", [2.0, 0.0]), ("M1", "M1", [0.0, 3.0])]);
        let site = w.add_site("s", &task(2, 1, 2.0), [0.0, 0.0], [0.0, 30.0]);
        assert!(site.objects.iter().all(|o| !o.attributes.hot));
        assert_eq!(site.objects.len(), 5);
        let o = one(&mut w, act("O1", 2, Command::Detect { component: 0 })).unwrap();
        assert_eq!(o.error, None);
        let seen = |o: &Outcome, id: &str| o.seen.iter().find(|s| s.object.id == id).cloned();
        let b1 = seen(&o, "s.box1").unwrap();
        let b2 = seen(&o, "s.box2").unwrap();
        assert!(b1.hot_known && b1.object.attributes.hot);
        assert!(b2.hot_known && !b2.object.attributes.hot);
        assert_eq!(b1.on.as_deref(), Some("s.table"));
        assert!(seen(&o, "s.table").is_some() && seen(&o, "s.ground").is_some());
        // The place is 30 units away: out of range.
        assert!(seen(&o, "s.place").is_none());
        let o = one(&mut w, act("M1", 3, Command::Detect { component: 0 })).unwrap();
        let b1 = seen(&o, "s.box1").unwrap();
        assert!(!b1.hot_known && !b1.object.attributes.hot);
        // A gripper is no sensor.
        let e = one(&mut w, act("M1", 4, Command::Detect { component: 1 })).unwrap_err();
        assert!(
            e.contains("M1") && e.contains("component 1 is manipulation"),
            "{e}"
        );
    }

    #[test]
    fn grasp_needs_reach_and_height_and_a_tower_adds_height() {
        let mut w = world_with(&[
            ("M1", "M1", [1.5, 0.0]),
            ("M2", "M1", [5.0, 0.0]),
            ("L1", "L1", [-1.5, 0.0]),
            ("M3", "M1", [-1.5, 1.2]),
        ]);
        w.add_site("s", &task(1, 0, 8.0), [0.0, 0.0], [0.0, 10.0]);
        // Robot `robot`'s action `action_id`: grasp `object` with its component `component`.
        let grasp_with = |robot: &str, action_id: u64, component: u32, object: &str| {
            act(
                robot,
                action_id,
                Command::Grasp {
                    component,
                    object: object.into(),
                },
            )
        };
        let grasp = |robot: &str| grasp_with(robot, 5, 1, "s.box1");
        let e = one(&mut w, grasp("M1")).unwrap_err();
        assert!(
            e.contains("too high") && e.contains("M1") && e.contains("s.box1"),
            "{e}"
        );
        let e = one(&mut w, grasp("M2")).unwrap_err();
        assert!(e.contains("out of reach") && e.contains("M2"), "{e}");
        let e = one(&mut w, grasp_with("M1", 6, 7, "s.box1")).unwrap_err();
        assert!(e.contains("no component 7"), "{e}");
        let e = one(&mut w, grasp_with("M1", 6, 1, "s.table")).unwrap_err();
        assert!(e.contains("a table, not a box"), "{e}");

        // M3 on L1: its gripper reaches 5 + 3 = 8.
        let o = one(
            &mut w,
            act("M3", 7, Command::Assemble { onto: "L1".into() }),
        )
        .unwrap();
        assert_eq!(o.error, None, "{o:?}");
        assert_eq!(o.sim_time_s, 4.0);
        assert_eq!(o.body.base_height_units, 5.0);
        assert_eq!(o.body.carried_by.as_deref(), Some("L1"));
        assert_eq!(xz_of(&w, "M3"), xz_of(&w, "L1"));
        let o = one(&mut w, grasp("M3")).unwrap();
        assert_eq!(o.error, None, "{o:?}");
        assert_eq!(o.body.holding, vec![(1, "s.box1".to_string())]);
        assert_eq!(w.holder_of("s.box1"), Some(("M3", 1)));
        assert_eq!(w.support_of("s.box1"), None);
        // Nobody else can take it.
        let e = w.submit(grasp("M1")).unwrap_err().error.unwrap();
        assert!(e.contains("holds it"), "{e}");
    }

    #[test]
    fn a_tower_moves_as_one_and_delivers() {
        let mut w = world_with(&[("L1", "L1", [-1.5, 0.0]), ("M1", "M1", [-1.5, 1.2])]);
        w.add_site("s", &task(1, 0, 8.0), [0.0, 0.0], [8.0, 0.0]);
        one(
            &mut w,
            act("M1", 1, Command::Assemble { onto: "L1".into() }),
        )
        .unwrap();
        one(
            &mut w,
            act(
                "M1",
                2,
                Command::Grasp {
                    component: 1,
                    object: "s.box1".into(),
                },
            ),
        )
        .unwrap();
        let e = w
            .submit(move_to("M1", [3.0, 3.0], 0.2))
            .unwrap_err()
            .error
            .unwrap();
        assert!(e.contains("carried by `L1`"), "{e}");
        let start = xz_of(&w, "L1");
        w.submit(move_to("L1", [8.0, 1.5], 0.3)).unwrap();
        let mut together = true;
        let mut box_follows = true;
        let out = run_with(&mut w, |w| {
            together &= xz_of(w, "M1") == xz_of(w, "L1");
            let b = w.object("s.box1").unwrap().attributes.location;
            box_follows &= [b[0], b[2]] == xz_of(w, "M1") && b[1] == 8.0;
        });
        assert_eq!(out["L1"].error, None, "{:?}", out["L1"]);
        assert!(together && box_follows);
        // L1 carried M1: twice the drain per unit.
        let driven = dist(start, xz_of(&w, "L1"));
        let used = 100.0 - w.body("L1").unwrap().battery_pct;
        assert!(
            used >= 2.0 * 0.1 * driven - 1e-9 && used < 2.0 * 0.1 * driven * 1.5,
            "{used}"
        );
        let o = one(
            &mut w,
            act(
                "M1",
                3,
                Command::Release {
                    component: 1,
                    onto: "s.place".into(),
                },
            ),
        )
        .unwrap();
        assert_eq!(o.error, None, "{o:?}");
        assert_eq!(w.support_of("s.box1"), Some("s.place"));
        assert_eq!(w.object("s.box1").unwrap().attributes.location[1], 0.0);
        // Off the tower: beside it, on the floor.
        let o = one(&mut w, act("M1", 4, Command::Detach)).unwrap();
        assert_eq!(o.error, None, "{o:?}");
        assert_eq!(o.body.carried_by, None);
        assert_eq!(o.body.base_height_units, 0.0);
        assert!((dist(xz_of(&w, "M1"), xz_of(&w, "L1")) - 1.2).abs() < 1e-9);
        assert_eq!(w.tower_of("L1"), vec!["L1".to_string()]);
    }

    #[test]
    fn a_robot_that_is_gone_stops_and_drops_what_it_holds_within_reach() {
        let mut w = world_with(&[("M1", "M1", [-1.5, 0.0]), ("M2", "M1", [-1.5, 3.0])]);
        w.add_site("s", &task(1, 0, 1.0), [0.0, 0.0], [8.0, 0.0]);
        let grasp = |robot: &str, id| {
            act(
                robot,
                id,
                Command::Grasp {
                    component: 1,
                    object: "s.box1".into(),
                },
            )
        };
        let o = one(&mut w, grasp("M1", 1)).unwrap();
        assert_eq!(o.error, None, "{o:?}");
        // On its way to the place with the box, M1 is gone.
        w.submit(move_to("M1", [8.0, 1.5], 0.3)).unwrap();
        for _ in 0..40 {
            w.step();
        }
        assert!(w.is_acting("M1"));
        let (stopped, dropped) = w.power_down("M1", "it left the mesh");
        let stopped = stopped.expect("the move was running");
        assert!(
            stopped
                .error
                .as_deref()
                .unwrap()
                .contains("it left the mesh"),
            "{stopped:?}"
        );
        assert_eq!(dropped, vec!["s.box1".to_string()]);
        assert!(!w.is_acting("M1") && !w.busy());
        assert_eq!(w.body("M1").unwrap().holding, Vec::new());
        assert_eq!(w.holder_of("s.box1"), None);
        assert_eq!(w.support_of("s.box1"), Some("s.ground"));
        let at = w.object("s.box1").unwrap().attributes.clone();
        assert_eq!(at.location[1], 0.0, "on the floor");
        let from_m1 = dist([at.location[0], at.location[2]], xz_of(&w, "M1"));
        assert!((from_m1 - (0.4 + 0.25 + 0.05)).abs() < 1e-9, "{from_m1}");
        // M2 drives there and picks it up, M1 still standing beside it.
        let o = one(
            &mut w,
            move_to(
                "M2",
                [at.location[0], at.location[2]],
                rules::approach_within_units(&at),
            ),
        )
        .unwrap();
        assert_eq!(o.error, None, "{o:?}");
        let o = one(&mut w, grasp("M2", 3)).unwrap();
        assert_eq!(o.error, None, "{o:?}");
        assert_eq!(w.holder_of("s.box1"), Some(("M2", 1)));
        // Gone twice, or holding nothing: nothing more happens.
        assert_eq!(w.power_down("M1", "again"), (None, Vec::new()));
        assert_eq!(w.power_down("nobody", "never here"), (None, Vec::new()));
    }

    #[test]
    fn ports_decide_who_stands_on_whom() {
        let mut w = world_with(&[
            ("S1", "S1", [0.0, 0.0]),
            ("M1", "M1", [1.2, 0.0]),
            ("O1", "O1", [1.2, 1.2]),
            ("M2", "M1", [10.0, 0.0]),
        ]);
        let e = one(
            &mut w,
            act("M1", 1, Command::Assemble { onto: "S1".into() }),
        )
        .unwrap_err();
        assert!(e.contains("`S1`, has 1 port"), "{e}");
        let e = one(
            &mut w,
            act("M2", 1, Command::Assemble { onto: "M1".into() }),
        )
        .unwrap_err();
        assert!(e.contains("dock range"), "{e}");
        let o = one(
            &mut w,
            act("O1", 2, Command::Assemble { onto: "M1".into() }),
        )
        .unwrap();
        assert_eq!(o.error, None, "{o:?}");
        assert_eq!(o.body.base_height_units, 3.0);
        assert_eq!(w.tower_of("O1"), vec!["M1".to_string(), "O1".to_string()]);
        let e = one(&mut w, act("S1", 3, Command::Detach)).unwrap_err();
        assert!(e.contains("stands on the floor"), "{e}");
    }

    #[test]
    fn a_robot_without_locomotion_cannot_drive() {
        let mut w = world_with(&[("O1", "O1", [0.0, 0.0])]);
        let e = one(&mut w, move_to("O1", [3.0, 0.0], 0.1)).unwrap_err();
        assert!(e.contains("O1") && e.contains("cannot drive"), "{e}");
        let e = one(&mut w, move_to("X9", [3.0, 0.0], 0.1)).unwrap_err();
        assert!(e.contains("no robot `X9`"), "{e}");
    }

    #[test]
    fn platform_edges_stop_robots_and_lift_them() {
        let wall = |h: f64| Platform {
            min: [-1.0, -100.0],
            max: [1.0, 100.0],
            height_units: h,
        };
        let mut w = World::new(WorldConfig {
            platforms: vec![wall(1.0)],
            ..WorldConfig::default()
        });
        w.add_robot(&robot("M1", "M1"), [-5.0, 0.0, 0.0]).unwrap();
        w.submit(move_to("M1", [5.0, 0.0], 0.3)).unwrap();
        let mut highest = 0.0f64;
        let out = run_with(&mut w, |w| {
            highest = highest.max(w.body("M1").unwrap().base_height_units)
        });
        // A wall 200 units long: no way around it on the planner's map.
        let e = out["M1"].error.clone().unwrap();
        assert!(e.contains("finds no way") && e.contains("M1"), "{e}");
        assert_eq!(highest, 0.0);
        assert!(xz_of(&w, "M1")[0] < -1.0);

        // A low step is no obstacle.
        let mut w = World::new(WorldConfig {
            platforms: vec![wall(0.2)],
            ..WorldConfig::default()
        });
        w.add_robot(&robot("M1", "M1"), [-5.0, 0.0, 0.0]).unwrap();
        w.submit(move_to("M1", [5.0, 0.0], 0.3)).unwrap();
        let mut highest = 0.0f64;
        let out = run_with(&mut w, |w| {
            highest = highest.max(w.body("M1").unwrap().base_height_units)
        });
        assert_eq!(out["M1"].error, None, "{:?}", out["M1"]);
        assert_eq!(highest, 0.2);

        // On a platform of height 1, M reaches 1 + 3 = 4.
        let mut w = World::new(WorldConfig {
            platforms: vec![Platform {
                min: [-10.0, -10.0],
                max: [-1.0, 10.0],
                height_units: 1.0,
            }],
            ..WorldConfig::default()
        });
        w.add_robot(&robot("M1", "M1"), [-1.5, 0.0, 0.0]).unwrap();
        w.add_robot(&robot("M2", "M1"), [1.5, 0.0, 0.0]).unwrap();
        w.add_site("s", &task(2, 0, 4.0), [0.0, 0.0], [0.0, 10.0]);
        assert_eq!(w.body("M1").unwrap().base_height_units, 1.0);
        let grasp = |r: &str, b: &str| {
            act(
                r,
                1,
                Command::Grasp {
                    component: 1,
                    object: b.into(),
                },
            )
        };
        let e = one(&mut w, grasp("M2", "s.box2")).unwrap_err();
        assert!(e.contains("too high"), "{e}");
        assert_eq!(one(&mut w, grasp("M1", "s.box1")).unwrap().error, None);
    }

    #[test]
    fn batteries_drain_with_driving_and_acting() {
        let mut w = world_with(&[("M1", "M1", [0.0, 0.0])]);
        one(&mut w, move_to("M1", [10.0, 0.0], 0.0)).unwrap();
        let used = 100.0 - w.body("M1").unwrap().battery_pct;
        assert!((1.0 - 1e-9..1.05).contains(&used), "{used}");
        assert_eq!(w.take_battery_crossings(), vec!["M1".to_string()]);
        assert!(w.take_battery_crossings().is_empty());
        one(&mut w, act("M1", 2, Command::Detect { component: 0 })).unwrap();
        let after = w.body("M1").unwrap().battery_pct;
        assert!((100.0 - used - 0.2 - after).abs() < 1e-9);
        assert!(w.set_battery("M1", 0.0));
        let e = one(&mut w, move_to("M1", [0.0, 0.0], 0.1)).unwrap_err();
        assert!(e.contains("battery is empty"), "{e}");
        // A battery that runs out stops the robot.
        w.set_battery("M1", 0.05);
        let o = one(&mut w, move_to("M1", [0.0, 0.0], 0.1)).unwrap();
        assert!(o.error.unwrap().contains("battery is empty"));
        assert_eq!(o.body.battery_pct, 0.0);
    }

    #[test]
    fn one_action_at_a_time() {
        let mut w = world_with(&[("M1", "M1", [0.0, 0.0])]);
        w.submit(move_to("M1", [10.0, 0.0], 0.1)).unwrap();
        let e = w
            .submit(act("M1", 9, Command::Detect { component: 0 }))
            .unwrap_err();
        assert_eq!(e.action_id, 9);
        assert!(e.error.unwrap().contains("already acting (action 1)"));
        assert!(w.busy());
    }

    #[test]
    fn snapshots_are_chunked_and_carry_changes_only() {
        let mut w = World::new(WorldConfig::default());
        for i in 0..25 {
            w.add_robot(
                &robot(&format!("R{i:02}"), "M1"),
                [2.0 * f64::from(i), 5.0, 0.0],
            )
            .unwrap();
        }
        w.add_site("s", &task(3, 1, 4.0), [0.0, 0.0], [5.0, 0.0]);
        let chunks = w.snapshots(10);
        assert_eq!(chunks.len(), 3);
        assert_eq!(chunks.iter().map(|c| c.bodies.len()).sum::<usize>(), 25);
        assert_eq!(chunks[0].objects.len(), 6);
        assert_eq!(chunks[0].relations.len(), 5);
        assert!(chunks[1..].iter().all(|c| c.objects.is_empty()));
        for c in &chunks {
            let bytes = wire::encode(&Message::Snapshot(c.clone())).unwrap();
            assert!(bytes.len() <= SNAPSHOT_BUDGET_BYTES);
        }
        assert!(!w.has_changes());
        let again = w.snapshots(10);
        assert_eq!(again.len(), 1);
        assert!(again[0].bodies.is_empty() && again[0].objects.len() == 6);
        w.submit(move_to("R03", [6.0, 9.0], 0.1)).unwrap();
        w.step();
        let moved = w.snapshots(10);
        let ids: Vec<&str> = moved[0].bodies.iter().map(|b| b.robot.as_str()).collect();
        assert_eq!(ids, vec!["R03"]);
        // Many bodies stay under the byte budget whatever the count per message.
        for i in 0..1500 {
            w.add_robot(
                &robot(&format!("Q{i:04}"), "M1"),
                [f64::from(i), -50.0, 0.0],
            )
            .unwrap();
        }
        let chunks = w.snapshots(10_000);
        assert!(chunks.len() > 1);
        for c in &chunks {
            assert!(
                wire::encode(&Message::Snapshot(c.clone())).unwrap().len() <= SNAPSHOT_BUDGET_BYTES
            );
        }
    }
}
