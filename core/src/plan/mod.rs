//! Phase 2 (Sec. III-B, VI-B): the team's action policy `π = {a_1, a_2, ...}` for a
//! pick-and-place job, partitioned across the members, with every action bound to a
//! component by hardware control ([`crate::control`]).
//!
//! The paper plans with TAMP and task partition from `G^job_initial` and `G^job_goal`; all of
//! its jobs are pick-and-place, so capmesh's planner is a small symbolic policy over that
//! one task family. It is *reactive*: it keeps no precomputed plan of the work, but looks at
//! what the team knows (its [`Odkg`]: objects, `on` relations, who observed what, which
//! gripper is in contact with which box) and at the members' bodies each time a lane asks
//! for its next action. So a member's observation shared over the mesh changes the next
//! action of every lane at once, and a lane picks up where the world is, not where a plan
//! thought it would be.
//!
//! # Lanes (task partition)
//!
//! A *lane* is one mobile unit that works on its own: it has its own control graph `W(G^R)`
//! ([`ControlGraph`]) and its own boxes, and asks [`Planner::next`] for one action at a
//! time. Hardware control is a path in the team's robot layer (Sec. VI-A): every lane's
//! graph and parts are read from the team's shared [`Odkg`]
//! ([`ControlGraph::from_odkg_members`]), so a member dropped from the robot layer after a
//! loss controls nothing.
//! - **solo**: one lane, the agent;
//! - **subcontract**: one lane, the helper (the agent only coordinates);
//! - **partnership**: one lane per member, each with a one-member graph (so the cheapest
//!   path never leaves the robot); the boxes are split equally in the site's order: box `i`
//!   goes to lane `i % n`, the agent's lane first;
//! - **assembly**: one lane for the tower (bottom to top). It first
//!   runs the *gathering* steps, building the tower top-down: the upper sub-tower and the
//!   next lower member meet (the lower member drives to the sub-tower's bottom if it has
//!   locomotion, otherwise the sub-tower's bottom drives to it, carrying what stands on it;
//!   two members without locomotion cannot meet: [`PlanError::CannotMeet`]), then the
//!   sub-tower's bottom `Assemble`s onto the lower member. After its boxes are done it
//!   `Detach`es the members top-down. The job is complete when its boxes are (the job
//!   layer's Laplacian does not wait for the tower to come apart).
//!
//! # The policy of a lane, in words
//!
//! 1. Gathering steps left (assembly) → the next one (a meeting move is skipped when the two
//!    are within docking distance already, an assembly when the body says it is done).
//! 2. Holding a box → `MoveTo` the place unless it is in reach, then `Release` onto it (with
//!    the gripper that holds it).
//! 3. Some of the lane's open boxes (not on the place, not known hot, not held) are not
//!    located yet (no component has observed them), or the job needs heat sensing (a
//!    perception requirement of level >= 3 or type 3) and a box's heat is unknown (no heat
//!    sensor has observed it) → `MoveTo` the table unless in reach, then `Detect` with every
//!    perception component the job requests: one `Detect` per perception requirement,
//!    routed with `ActionRequest { Detect, needs: Some(requirement) }`, plain sensors first
//!    and the heat sensor last. If every sensor has looked from there and something is still
//!    unknown, the lane goes to each such box once for a closer look; after that it fails
//!    (it never looks forever).
//! 4. The next open box (located, heat known when needed, not hot) → `MoveTo` it unless it
//!    is in reach, then `Grasp` it, routed with `ActionRequest { Grasp, needs }`: the job's
//!    manipulation requirement with its height raised to the height of the box, so the
//!    gripper that reaches is chosen.
//! 5. None left → assembly: the `Detach` steps; then [`LaneStep::Finished`].
//!
//! Routes start from the perception component that last observed the object in question
//! (Sec. VI-A: "from the component that received the observation"), or the lane's first
//! perception component. `MoveTo`s go to the locomotion the route chooses (a route to a
//! locomotion that is not usable, off the ground in a tower, is refused). A meeting move of
//! the gathering is routed in the mover's own one-member graph (the tower does not exist
//! yet); `Assemble`, `Detach` and `Release` are bound to the part that must act (its ports,
//! the gripper in contact) and carry the trivial route from that part.
//!
//! Distances follow the world's rules ([`crate::rules`]): an object is *in reach* when the
//! robot's centre is within its half-extent (`max(size x, z) / 2`) + [`REACH_MARGIN_UNITS`]
//! on the floor, and a `MoveTo` asks for half-extent + [`REACH_MARGIN_UNITS`] -
//! [`APPROACH_SLACK_UNITS`]; a robot approaching another for docking asks for
//! [`DOCK_WITHIN_UNITS`], docking needs [`DOCK_REACH_UNITS`]. A lane's position is its
//! bottom robot's (the one that drives; carried robots go where it goes).
//!
//! [`Planner::record`] tells the planner how an action ended: a failure fails the lane with
//! the body's reason (no retries), a `Detect` remembers which sensor saw what, a `MoveTo`
//! starts a new look. What the team learns goes into the ODKG through [`observations`],
//! which the caller applies (and shares) itself: the planner reads the ODKG, never writes it.
//!
//! # Knowledge
//!
//! [`initial_observations`] put the site (`G^job_initial`) into the ODKG; [`observations`]
//! turn an action's outcome into job-layer changes: a `Detect` puts every seen object (its
//! `hot` only when the sensor can tell; a box known hot stays hot) with an *observe* edge
//! from the sensor and its `on` support (and drops the box's `on` to the other supports it
//! saw); a `Grasp` removes the box's `on` and puts the gripper's *in-contact*; a `Release`
//! removes the contact and puts the box `on` the place where it landed. `MoveTo`, `Assemble`
//! and `Detach` change nothing in the job layer, and the robot layer is not changed either:
//! the team's robot layer is put in once for the finished tower
//! ([`crate::odkg::tower_observations`]) by the caller, which is what hardware control
//! reads. [`goal`] builds `G^job_goal` from object kinds, so [`Odkg::completion`] says when
//! the job is done.
//!
//! # What it can and cannot plan
//!
//! It can plan:
//! - pick-and-place of any number of boxes from one table to one place, at any height a
//!   gripper of the team reaches;
//! - heat-filtered boxes (Jobs 1 and 5): boxes a heat sensor finds hot stay on the table;
//! - solo, subcontract, partnership (any number of members, boxes split `i % n`) and
//!   assembly towers of any height, with members without locomotion (`O1`, `O2`, `O3`) as
//!   long as one of each meeting pair can drive;
//! - reacting to what any member observed, and to boxes that are already on the place.
//!
//! It cannot plan:
//! - several tables or places in one job ([`PlanError::SeveralObjects`]), boxes that go into
//!   other boxes, stacking boxes, or any goal other than "on the place";
//! - around failures: a failed action fails its lane with the body's reason; a helper
//!   replaced mid-job means a new [`Planner`] for the new team (the ODKG keeps what was
//!   already done, so the new plan resumes from there);
//! - weight: a box heavier than a gripper can lift is grasped anyway (components have no
//!   payload), and a box the world refuses fails the lane;
//! - collisions and sensor range: members of a partnership may crowd the same table, and a
//!   `Detect` is assumed to see the table's boxes from the table's approach distance (if it
//!   does not, the closer looks above are the only fallback);
//! - rebalancing: a partnership lane that fails leaves its boxes undone, the other lanes do
//!   not take them over;
//! - a job without a manipulation requirement whose cheapest gripper does not reach (the
//!   height is added to the job's requirement; with none, the cheapest gripper is checked).
//!
//! [`ControlGraph`]: crate::control::ControlGraph
//! [`ControlGraph::from_odkg_members`]: crate::control::ControlGraph::from_odkg_members
//! [`Odkg`]: crate::odkg::Odkg
//! [`Odkg::completion`]: crate::odkg::Odkg::completion

// Modules: `lane` (lanes and their checks), `view` (the team's view of the job),
// `knowledge` (steps and outcomes as ODKG observations), `planner` (the policy).
mod knowledge;
mod lane;
mod planner;
mod view;

pub use crate::rules::{
    is_heat_sensor, APPROACH_SLACK_UNITS, DOCK_REACH_UNITS, DOCK_WITHIN_UNITS, REACH_MARGIN_UNITS,
};
pub use knowledge::{goal, hot_boxes, initial_observations, observations, site_graph};
pub use planner::Planner;

use crate::control::{Action, Route};
use crate::decision::Decision;
use crate::odkg::ObjectNode;
use crate::{Method, WorkingMode};
use capmesh_protocol::messages::robot_to_driver::Command;
use capmesh_protocol::RobotSpec;
use std::collections::{BTreeMap, BTreeSet};

/// The roster of a job: the robots that act on it, from a Phase 1 decision (the team of
/// the paper as the planner sees it: a tower bottom to top, or the agent and its helpers).
#[derive(Debug, Clone, PartialEq)]
pub struct Roster {
    /// The agent (responsible for the job; in a subcontract it only coordinates).
    pub agent: String,
    /// The working mode.
    pub mode: WorkingMode,
    /// The method the team was matched with (decides which components are "requested").
    pub method: Method,
    /// Every robot that acts: solo `[agent]`; partnership `[agent, helper, ...]`;
    /// subcontract `[helper]`; assembly the stack bottom to top.
    pub members: Vec<RobotSpec>,
    /// For an assembly the tower bottom to top (the ids of `members`); else empty.
    pub stack: Vec<String>,
}

/// Why no plan can be made; each names what is missing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The decision found no team.
    #[error("job {job} has no team: {reason}")]
    Infeasible {
        /// The job.
        job: String,
        /// The decision's reason.
        reason: String,
    },
    /// A robot of the team has no description.
    #[error("no description of robot {0}, which the team names")]
    UnknownRobot(String),
    /// The team is empty.
    #[error("the team has no member that acts")]
    NoMembers,
    /// A robot is in the team twice.
    #[error("robot {0} is in the team twice")]
    DuplicateMember(String),
    /// The site lacks an object the job needs.
    #[error("the site has no {0}")]
    MissingObject(&'static str),
    /// The site has more of a kind than a plan handles.
    #[error("the site has {count} {kind}s ({ids}); a plan handles one table and one place")]
    SeveralObjects {
        /// `"table"` or `"place"`.
        kind: &'static str,
        /// How many.
        count: usize,
        /// Their ids.
        ids: String,
    },
    /// No gripper reaches the height of the boxes (or of the place).
    #[error("no member of {who} can reach height {height} (its highest gripper reaches {reach})")]
    Unreachable {
        /// `"the team"`, or the lane (partnership).
        who: String,
        /// The height needed.
        height: f64,
        /// The highest a gripper of theirs reaches (0: no gripper).
        reach: f64,
    },
    /// Two members of a tower cannot get to each other.
    #[error(
        "two members without locomotion cannot meet: {upper} cannot drive to {lower} to \
         stand on it, nor {lower} to {upper}"
    )]
    CannotMeet {
        /// The bottom of the upper sub-tower.
        upper: String,
        /// The member it should stand on.
        lower: String,
    },
    /// Nothing in a lane can move it.
    #[error("no usable locomotion in {who}: it cannot get to the table")]
    CannotMove {
        /// The lane.
        who: String,
    },
    /// No component of a lane can do an action the job needs.
    #[error("no component of {who} can {action} as the job requires ({need})")]
    NoComponent {
        /// The lane.
        who: String,
        /// The action, in words.
        action: &'static str,
        /// The requirement, in words.
        need: String,
    },
}

/// Which part of a lane's work a step belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Phase {
    /// Building the tower (assembly only).
    Gather,
    /// The pick-and-place itself.
    Work,
    /// Taking the tower apart after its boxes are done (the job is complete already).
    Detach,
}

/// One action of the policy, for one body.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The lane it belongs to.
    pub lane: usize,
    /// The robot whose body executes it.
    pub robot: String,
    /// What the body does.
    pub command: Command,
    /// The action `a_i` of the command.
    pub action: Action,
    /// The control path that chose the component (`None` when no graph has the part).
    pub route: Option<Route>,
    /// Why, in words.
    pub why: String,
    /// Gathering, work or detaching.
    pub phase: Phase,
    /// The job object acted on or approached, as the team knew it when planning (for
    /// [`observations`]: a `Release` names no object of its own).
    pub object: Option<ObjectNode>,
    /// `Grasp`: what the box rested on; `Release`: what it goes onto.
    pub support: Option<ObjectNode>,
    /// `Detect`: the boxes the team knew to be hot when planning (a sensor that cannot tell
    /// heat keeps them hot).
    pub known_hot: BTreeSet<String>,
    /// `Release`: how many boxes the team knew to rest on the support when planning, which
    /// decides where the box lands ([`crate::rules::landing_units`]).
    pub support_load: usize,
}

/// What a lane does next.
// A step is handed out once per action; boxing it would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum LaneStep {
    /// Execute this.
    Act(Step),
    /// The lane's work is done (and, for a tower, taken apart).
    Finished,
    /// The lane cannot go on, and why.
    Failed(String),
}

impl Roster {
    /// The team of a feasible decision; `specs` must describe every robot it names.
    pub fn from_decision<'a>(
        decision: &Decision,
        specs: impl IntoIterator<Item = &'a RobotSpec>,
    ) -> Result<Self, PlanError> {
        let mode = match decision.mode {
            Some(mode) if decision.feasible => mode,
            _ => {
                return Err(PlanError::Infeasible {
                    job: decision.job.clone(),
                    reason: decision
                        .reason
                        .clone()
                        .unwrap_or_else(|| "the decision chose no team".into()),
                })
            }
        };
        let specs: BTreeMap<&str, &RobotSpec> =
            specs.into_iter().map(|r| (r.id.as_str(), r)).collect();
        let ids: Vec<String> = match mode {
            WorkingMode::Solo => vec![decision.agent.clone()],
            WorkingMode::Partnership => std::iter::once(decision.agent.clone())
                .chain(decision.helpers.iter().cloned())
                .collect(),
            WorkingMode::Subcontract => decision.helpers.clone(),
            WorkingMode::Assembly => decision.stack.clone(),
        };
        let members = ids
            .iter()
            .map(|id| {
                specs
                    .get(id.as_str())
                    .map(|r| (*r).clone())
                    .ok_or_else(|| PlanError::UnknownRobot(id.clone()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Roster {
            agent: decision.agent.clone(),
            mode,
            method: decision.method,
            members,
            stack: if mode == WorkingMode::Assembly {
                ids
            } else {
                Vec::new()
            },
        })
    }

    /// The agent working alone.
    pub fn solo(agent: &RobotSpec, method: Method) -> Self {
        Roster {
            agent: agent.id.clone(),
            mode: WorkingMode::Solo,
            method,
            members: vec![agent.clone()],
            stack: Vec::new(),
        }
    }
}
