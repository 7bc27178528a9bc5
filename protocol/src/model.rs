//! What a robot is and what a job asks for, as plain data.
//!
//! A robot is described by its *components* (the paper's attribute nodes): each sits in one
//! capability domain, has a strength level (Method 1) and a type (Method 2), and a position in
//! integer planes (Fig. 6: plane 1 is the lowest; 0 means "no component"). A job lists the
//! components it *requires* in the same form, so `C_job` is built by exactly the code that
//! builds `C_self` from a robot's components.
//!
//! Every type here also travels in bincode (`crate::wire`), so none may use serde features
//! that need a self-describing format (`flatten`, `skip_serializing_if`, untagged enums).
//!
//! Frames: a component's position is in the robot's own frame (`robot_from_component`), with
//! `y` the vertical axis, so `position[1]` is a height in units. When robots stack, the team
//! code shifts `y` by the heights of the robots below.

use serde::{Deserialize, Serialize};
use std::fmt;

/// The three capability domains of the paper (Sec. II-B).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Domain {
    /// Sensors: cameras, heat sensors.
    Perception,
    /// Grippers and other end effectors.
    Manipulation,
    /// Wheels, legs: what moves the robot (or a whole assembled team).
    Locomotion,
}

impl Domain {
    /// Every domain, in the row order of the capability matrices.
    pub const ALL: [Domain; 3] = [Domain::Perception, Domain::Manipulation, Domain::Locomotion];

    /// The lowercase name used in files and messages.
    pub fn name(self) -> &'static str {
        match self {
            Domain::Perception => "perception",
            Domain::Manipulation => "manipulation",
            Domain::Locomotion => "locomotion",
        }
    }
}

impl fmt::Display for Domain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A position in integer planes `[x, y, z]` (Fig. 6). Existing components have every
/// coordinate >= 1; `[0, 0, 0]` stands for "no component". In a job, plane 1 on an axis
/// means "no constraint" on that axis, as in the paper's worked example.
pub type Planes = [u32; 3];

/// One hardware component of a robot, or one component a job requires.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Component {
    /// Capability domain.
    pub domain: Domain,
    /// Strength level (Method 1), >= 1; higher levels can do the work of lower ones.
    pub level: u32,
    /// Specialty type (Method 2), >= 1; a type only does its own kind of work.
    #[serde(rename = "type")]
    pub kind: u32,
    /// How many identical components (the tables' "2, lv 1"); >= 1.
    #[serde(default = "one")]
    pub count: u32,
    /// Position in the robot's frame (for a job: the least position that is good enough).
    pub position: Planes,
}

fn one() -> u32 {
    1
}

/// A robot model from the paper's Tables II and III: everything but identity and state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotModel {
    /// Model name, e.g. `"M"` or `"S1"`.
    pub name: String,
    /// Height in units (the tables' "Size").
    pub height_units: u32,
    /// Assembly ports; 0 means non-assemblable.
    pub ports: u32,
    /// Method 1 collaborability level `lv`: the connector standards 1..=lv.
    pub collaborability_level: u32,
    /// Method 2 collaborability types: the connector standards it takes.
    pub collaborability_types: Vec<u32>,
    /// Top speed on flat floor, in units per second.
    #[serde(default = "default_speed")]
    pub speed_units_per_s: f64,
    /// The robot's hardware.
    pub components: Vec<Component>,
}

fn default_speed() -> f64 {
    1.0
}

/// One robot: its identity, its model and its current state. This is what a robot file for
/// `capmesh-agent` holds and what a robot sends when it describes itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Unique robot id in the fleet, e.g. `"M1"`.
    pub id: String,
    /// Battery state of charge in percent (0..=100). Below 30 the robot is not idle.
    pub battery_pct: f64,
    /// Model data: a row of Tables II and III (`[model]` in a robot file).
    pub model: RobotModel,
}

/// A robot is idle (may help) only with more than this much battery (Sec. II-B).
pub const IDLE_BATTERY_PCT: f64 = 30.0;

impl RobotSpec {
    /// Non-assemblable robots (no ports) can only work side by side.
    pub fn is_assemblable(&self) -> bool {
        self.model.ports > 0
    }

    /// Battery above the idle threshold. (Having no job is the state machine's business.)
    pub fn has_idle_battery(&self) -> bool {
        self.battery_pct > IDLE_BATTERY_PCT
    }

    /// The components, with `count` expanded into one entry each.
    pub fn expanded_components(&self) -> impl Iterator<Item = Component> + '_ {
        expand(&self.model.components)
    }
}

/// Expands `count` into one entry per physical component (each with `count = 1`).
pub fn expand(components: &[Component]) -> impl Iterator<Item = Component> + '_ {
    components.iter().flat_map(|c| {
        (0..c.count).map(move |_| Component {
            count: 1,
            ..c.clone()
        })
    })
}

/// A job: what it requires, in both capability models.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    /// Job id, e.g. `"job3c"`.
    pub id: String,
    /// What the job is, in words.
    #[serde(default)]
    pub description: String,
    /// The level structure `s^job` per domain (Method 1), ascending. Domains left out get
    /// [`DEFAULT_LEVELS`].
    #[serde(default)]
    pub levels: LevelStructureSpec,
    /// The components the job requires (level for Method 1, type for Method 2).
    pub requirements: Vec<Component>,
    /// What the job moves, when it is executed in a world (the physics stub or real
    /// robots). A job without one is matched and committed, and its team "works" for
    /// `Timing::work_ms` (Phase 1 studies need no world).
    #[serde(default)]
    pub task: Option<TaskSpec>,
}

/// A pick-and-place task, as a scenario writes it: boxes on a table go to a place (every job
/// of the paper is one). Where the table and the place stand is the world's business (the
/// orchestrator places them); the agent is told with the job offer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// Boxes on the table at the start.
    pub boxes: u32,
    /// How many of them are hot: they stay on the table, and only a level-3 / type-3
    /// sensor tells them from the others (Jobs 1 and 5).
    #[serde(default)]
    pub hot_boxes: u32,
    /// Height of the table top above the floor, where the boxes are picked (Job 3: 4, 8
    /// or 9 units).
    pub table_height_units: f64,
}

/// The levels every domain uses unless a job says otherwise (the paper's three levels).
pub const DEFAULT_LEVELS: [u32; 3] = [1, 2, 3];

/// Per-domain strength levels, as written in a job (`[jobs.levels] perception = [1, 2, 3]`).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LevelStructureSpec {
    /// Levels of the perception rows.
    #[serde(default)]
    pub perception: Option<Vec<u32>>,
    /// Levels of the manipulation rows.
    #[serde(default)]
    pub manipulation: Option<Vec<u32>>,
    /// Levels of the locomotion rows.
    #[serde(default)]
    pub locomotion: Option<Vec<u32>>,
}

impl LevelStructureSpec {
    /// The levels of one domain, with the default filled in.
    pub fn levels(&self, domain: Domain) -> Vec<u32> {
        let given = match domain {
            Domain::Perception => &self.perception,
            Domain::Manipulation => &self.manipulation,
            Domain::Locomotion => &self.locomotion,
        };
        given.clone().unwrap_or_else(|| DEFAULT_LEVELS.to_vec())
    }
}

/// The two capability-matching methods of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Method 1 (Sec. IV): strength levels; neighbours check themselves.
    Passive,
    /// Method 2 (Sec. V): types; the agent searches over all neighbours' configurations.
    Active,
}

impl std::str::FromStr for Method {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "passive" | "1" => Ok(Method::Passive),
            "active" | "2" => Ok(Method::Active),
            other => Err(format!(
                "unknown method `{other}` (expected passive or active)"
            )),
        }
    }
}

impl Method {
    /// The method as the paper names it: `Method 1, passive` or `Method 2, active`.
    pub fn title(self) -> &'static str {
        match self {
            Method::Passive => "Method 1, passive",
            Method::Active => "Method 2, active",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Method::Passive => "passive",
            Method::Active => "active",
        })
    }
}

/// The four working modes of Sec. II-B.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WorkingMode {
    /// The agent works alone.
    Solo,
    /// The agent and a helper that could each do the job share it equally.
    Partnership,
    /// Robots stack to add up their capabilities.
    Assembly,
    /// The job is handed to a helper that does it solo.
    Subcontract,
}

impl fmt::Display for WorkingMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            WorkingMode::Solo => "solo",
            WorkingMode::Partnership => "partnership",
            WorkingMode::Assembly => "assembly",
            WorkingMode::Subcontract => "subcontract",
        })
    }
}
