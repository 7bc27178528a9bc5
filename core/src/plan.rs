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
//! ([`ControlGraph`]) and its own boxes, and asks [`Planner::next`] for one action at a time.
//! - **solo**: one lane, the agent ([`ControlGraph::side_by_side`] of the agent);
//! - **subcontract**: one lane, the helper (the agent only coordinates);
//! - **partnership**: one lane per member, each with a one-member graph (so the cheapest
//!   path never leaves the robot); the boxes are split equally in the site's order: box `i`
//!   goes to lane `i % n`, the agent's lane first;
//! - **assembly**: one lane for the tower ([`ControlGraph::tower`], bottom to top). It first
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
//! ([`crate::odkg::tower_observations`]), which is what hardware control needs. [`goal`]
//! builds `G^job_goal` from object kinds, so [`Odkg::completion`] says when the job is done.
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

use crate::control::{
    Action, ActionRequest, Availability, ComponentRef, ControlError, ControlGraph, Part, Route,
};
use crate::decision::Decision;
use crate::odkg::{
    Edge, JobGraph, Node, NodeKey, ObjectAttributes, ObjectKind, ObjectNode, Observation, Odkg,
    Relation,
};
use crate::team::tower_components;
use crate::{Method, WorkingMode};
use capmesh_protocol::messages::driver_to_robot::{Body, Outcome};
use capmesh_protocol::messages::robot_to_driver::Command;
use capmesh_protocol::messages::to_robot::Site;
use capmesh_protocol::{Component, Domain, JobSpec, RobotSpec};
use std::collections::{BTreeMap, BTreeSet, VecDeque};

use crate::rules;
pub use crate::rules::{
    is_heat_sensor, APPROACH_SLACK_UNITS, DOCK_REACH_UNITS, DOCK_WITHIN_UNITS, REACH_MARGIN_UNITS,
};

/// The robots that act on a job, from a Phase 1 decision.
#[derive(Debug, Clone, PartialEq)]
pub struct Team {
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

impl Team {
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
        Ok(Team {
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
        Team {
            agent: agent.id.clone(),
            mode: WorkingMode::Solo,
            method,
            members: vec![agent.clone()],
            stack: Vec::new(),
        }
    }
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
    /// decides where the box lands ([`rules::landing_units`]).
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

#[derive(Debug, Clone, PartialEq)]
enum Gather {
    /// `mover` drives to `to`.
    Meet { mover: String, to: String },
    /// `robot` (with what stands on it) climbs onto `onto`.
    Assemble { robot: String, onto: String },
}

impl Gather {
    fn is(&self, step: &Step) -> bool {
        match (self, &step.command) {
            (Gather::Meet { mover, .. }, Command::MoveTo { .. }) => *mover == step.robot,
            (Gather::Assemble { robot, onto }, Command::Assemble { onto: o }) => {
                *robot == step.robot && onto == o
            }
            _ => false,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum State {
    Working,
    Finished,
    Failed(String),
}

#[derive(Debug, Clone)]
struct Lane {
    /// Its robots, bottom to top; `members[0]` drives.
    members: Vec<RobotSpec>,
    graph: ControlGraph,
    /// Its components in the lane's frame (lifted in a tower) and whether usable.
    parts: BTreeMap<ComponentRef, (Component, bool)>,
    boxes: Vec<String>,
    /// Where routes start when nothing observed the object yet.
    source: ComponentRef,
    /// The grasp request (the job's manipulation requirement at the boxes' height).
    grasp: Option<Component>,
    gather: VecDeque<Gather>,
    detach: VecDeque<String>,
    state: State,
    /// Sensors that have detected since the lane last moved.
    looked: BTreeSet<ComponentRef>,
    /// Where the current look is from (`None`: the table).
    spot: Option<String>,
    /// Boxes the lane went to for a closer look.
    sought: BTreeSet<String>,
    /// The lane's sensor that last saw each object.
    last_observer: BTreeMap<String, ComponentRef>,
    executed: usize,
    budget: usize,
}

impl Lane {
    fn who(&self, lanes: usize, index: usize) -> String {
        if lanes == 1 {
            "the team".into()
        } else {
            format!("lane {index} ({})", self.ids())
        }
    }

    fn ids(&self) -> String {
        let ids: Vec<&str> = self.members.iter().map(|m| m.id.as_str()).collect();
        ids.join("+")
    }
}

/// The team's policy for one job: lanes, each asking for one action at a time.
#[derive(Debug, Clone)]
pub struct Planner {
    job: JobSpec,
    team: Team,
    table: String,
    place: String,
    boxes: Vec<String>,
    site: JobGraph,
    /// The perception requests of a look: plain sensors first, heat sensors last.
    perception: Vec<Option<Component>>,
    /// The job needs heat sensing.
    heat: bool,
    lanes: Vec<Lane>,
}

impl Planner {
    /// Plans `job` for `team` at `site` (`G^job_initial`): makes the lanes (module doc) and
    /// checks that each can move, detect as the job asks, and grasp at the boxes' height.
    pub fn new(job: &JobSpec, team: Team, site: &Site) -> Result<Planner, PlanError> {
        if team.members.is_empty() {
            return Err(PlanError::NoMembers);
        }
        let mut seen = BTreeSet::new();
        for m in &team.members {
            if !seen.insert(m.id.as_str()) {
                return Err(PlanError::DuplicateMember(m.id.clone()));
            }
        }
        let of_kind = |kind: ObjectKind| -> Vec<String> {
            site.objects
                .iter()
                .filter(|o| o.attributes.kind == kind)
                .map(|o| o.id.clone())
                .collect()
        };
        let one = |ids: Vec<String>, kind: &'static str| match ids.len() {
            0 => Err(PlanError::MissingObject(kind)),
            1 => Ok(ids[0].clone()),
            count => Err(PlanError::SeveralObjects {
                kind,
                count,
                ids: ids.join(", "),
            }),
        };
        let table = one(of_kind(ObjectKind::Table), "table")?;
        let place = one(of_kind(ObjectKind::Place), "place")?;
        let boxes = of_kind(ObjectKind::Box);
        let site_graph = site_graph(site);

        let is_perception = |r: &&Component| r.domain == Domain::Perception;
        let mut perception: Vec<Option<Component>> = job
            .requirements
            .iter()
            .filter(is_perception)
            .filter(|r| !is_heat_sensor(r))
            .chain(
                job.requirements
                    .iter()
                    .filter(is_perception)
                    .filter(|r| is_heat_sensor(r)),
            )
            .cloned()
            .map(Some)
            .collect();
        if perception.is_empty() {
            perception.push(None);
        }
        let heat = job.requirements.iter().any(is_heat_sensor);

        let mut lanes = match team.mode {
            WorkingMode::Assembly => {
                let tower: Vec<&RobotSpec> = team.members.iter().collect();
                let mut next = vec![0u32; tower.len()];
                let parts = tower_components(&tower)
                    .into_iter()
                    .map(|tc| {
                        let id = &tower[tc.level_in_tower].id;
                        let i = &mut next[tc.level_in_tower];
                        *i += 1;
                        (
                            ComponentRef::component(id, *i - 1),
                            (tc.component, tc.usable),
                        )
                    })
                    .collect();
                let graph = ControlGraph::tower(&tower, job, team.method);
                let gather = gathering(&team.members)?;
                let detach = team.members.iter().skip(1).rev().map(|m| m.id.clone());
                vec![Lane::new(
                    team.members.clone(),
                    graph,
                    parts,
                    boxes.clone(),
                    gather,
                    detach.collect(),
                )]
            }
            _ => {
                let n = team.members.len();
                team.members
                    .iter()
                    .enumerate()
                    .map(|(i, m)| {
                        let parts = m
                            .model
                            .components
                            .iter()
                            .enumerate()
                            .map(|(k, c)| {
                                (ComponentRef::component(&m.id, k as u32), (c.clone(), true))
                            })
                            .collect();
                        let graph = ControlGraph::side_by_side(&[m], job, team.method);
                        let mine = boxes.iter().skip(i).step_by(n).cloned().collect();
                        Lane::new(
                            vec![m.clone()],
                            graph,
                            parts,
                            mine,
                            VecDeque::new(),
                            VecDeque::new(),
                        )
                    })
                    .collect::<Vec<_>>()
            }
        };

        let n = lanes.len();
        let place_top = site_graph
            .objects
            .get(&place)
            .map(rules::top_units)
            .unwrap_or(0.0);
        for (index, lane) in lanes.iter_mut().enumerate() {
            if lane.boxes.is_empty() && lane.gather.is_empty() {
                continue; // nothing to do: finishes at once
            }
            let who = lane.who(n, index);
            let fail = |action: Action, need: &Option<Component>| PlanError::NoComponent {
                who: who.clone(),
                action: verb(action),
                need: need
                    .as_ref()
                    .map(|c| describe(c, team.method))
                    .unwrap_or_else(|| "any".into()),
            };
            // Moving.
            let usable_move = lane
                .graph
                .route(&lane.source, Action::Move)
                .ok()
                .filter(|r| lane.graph.availability(&r.target) != Some(Availability::Unavailable));
            if usable_move.is_none() {
                return Err(PlanError::CannotMove { who });
            }
            // Looking.
            for need in &perception {
                let request = ActionRequest {
                    action: Action::Detect,
                    needs: need.clone(),
                };
                if lane.graph.route(&lane.source, request).is_err() {
                    return Err(fail(Action::Detect, need));
                }
            }
            if lane.boxes.is_empty() {
                continue;
            }
            // Reaching and grasping.
            let height = lane
                .boxes
                .iter()
                .filter_map(|b| site_graph.objects.get(b))
                .map(|a| a.location[1])
                .fold(place_top, f64::max);
            let reach_of = |r: &ComponentRef| {
                lane.parts
                    .get(r)
                    .map(|(c, _)| f64::from(c.position[1]))
                    .unwrap_or(0.0)
            };
            let reach = lane
                .parts
                .iter()
                .filter(|(_, (c, usable))| *usable && c.domain == Domain::Manipulation)
                .map(|(r, _)| reach_of(r))
                .fold(0.0, f64::max);
            if !rules::gripper_reaches(reach, height) {
                return Err(PlanError::Unreachable { who, height, reach });
            }
            let grasp = job
                .requirements
                .iter()
                .filter(|r| r.domain == Domain::Manipulation)
                .fold(None::<&Component>, |best, r| match best {
                    Some(b) if b.position[1] >= r.position[1] => Some(b),
                    _ => Some(r),
                })
                .map(|r| {
                    let mut need = r.clone();
                    need.position[1] = need.position[1].max(height.ceil().max(0.0) as u32);
                    need
                });
            let request = ActionRequest {
                action: Action::Grasp,
                needs: grasp.clone(),
            };
            match lane.graph.route(&lane.source, request) {
                Err(_) => return Err(fail(Action::Grasp, &grasp)),
                Ok(r)
                    if grasp.is_none() && !rules::gripper_reaches(reach_of(&r.target), height) =>
                {
                    return Err(PlanError::Unreachable {
                        who,
                        height,
                        reach: reach_of(&r.target),
                    })
                }
                Ok(_) => {}
            }
            lane.grasp = grasp;
        }

        Ok(Planner {
            job: job.clone(),
            team,
            table,
            place,
            boxes,
            site: site_graph,
            perception,
            heat,
            lanes,
        })
    }

    /// How many lanes there are.
    pub fn lanes(&self) -> usize {
        self.lanes.len()
    }

    /// The boxes of a lane, in the order it takes them.
    pub fn lane_boxes(&self, lane: usize) -> &[String] {
        self.lanes.get(lane).map_or(&[], |l| &l.boxes)
    }

    /// The robots of a lane, bottom to top (the first one drives).
    pub fn lane_members(&self, lane: usize) -> Vec<&str> {
        self.lanes.get(lane).map_or(Vec::new(), |l| {
            l.members.iter().map(|m| m.id.as_str()).collect()
        })
    }

    /// The control graph `W(G^R)` of a lane.
    pub fn lane_graph(&self, lane: usize) -> Option<&ControlGraph> {
        self.lanes.get(lane).map(|l| &l.graph)
    }

    /// The team.
    pub fn team(&self) -> &Team {
        &self.team
    }

    /// The table's object id.
    pub fn table(&self) -> &str {
        &self.table
    }

    /// The place's object id.
    pub fn place(&self) -> &str {
        &self.place
    }

    /// Every box, in the site's order.
    pub fn boxes(&self) -> &[String] {
        &self.boxes
    }

    /// `G^job_goal` as the team knows it now: the site's objects, with the boxes `knowledge`
    /// says are hot left on the table ([`goal`]).
    pub fn goal(&self, knowledge: &Odkg) -> JobGraph {
        goal(&self.site, &hot_boxes(knowledge))
    }

    /// The job is complete by the ODKG (Sec. III-B).
    pub fn done(&self, knowledge: &Odkg) -> bool {
        knowledge.completion(&self.goal(knowledge)).done()
    }

    /// The next action of `lane`, from what the team knows and where the bodies are
    /// (module doc for the policy). `bodies` should hold every member's last reported body;
    /// knowledge should hold at least [`initial_observations`] (objects it lacks are taken
    /// from the site).
    pub fn next(
        &mut self,
        lane: usize,
        knowledge: &Odkg,
        bodies: &BTreeMap<String, Body>,
    ) -> LaneStep {
        let Some(l) = self.lanes.get_mut(lane) else {
            return LaneStep::Failed(format!("there is no lane {lane}"));
        };
        match &l.state {
            State::Finished => return LaneStep::Finished,
            State::Failed(reason) => return LaneStep::Failed(reason.clone()),
            State::Working => {}
        }
        if l.executed >= l.budget {
            let reason = format!(
                "gave up after {} actions without finishing {}",
                l.executed,
                l.ids()
            );
            l.state = State::Failed(reason.clone());
            return LaneStep::Failed(reason);
        }
        let view = View::new(knowledge, &self.site);
        match self.plan(lane, &view, bodies) {
            Ok(Some(step)) => LaneStep::Act(step),
            Ok(None) => {
                self.lanes[lane].state = State::Finished;
                LaneStep::Finished
            }
            Err(reason) => {
                self.lanes[lane].state = State::Failed(reason.clone());
                LaneStep::Failed(reason)
            }
        }
    }

    /// Learns how `step` ended: a failure fails its lane with the reason (no retries);
    /// otherwise the gathering and detaching advance, a `Detect` remembers its sensor as the
    /// last observer of what it saw, a `MoveTo` starts a new look.
    pub fn record(&mut self, step: &Step, outcome: &Outcome) {
        let Some(lane) = self.lanes.get_mut(step.lane) else {
            return;
        };
        if lane.state != State::Working {
            return;
        }
        lane.executed += 1;
        if let Some(error) = &outcome.error {
            lane.state = State::Failed(format!(
                "{} could not {} ({}): {error}",
                step.robot,
                verb(step.action),
                step.why
            ));
            return;
        }
        match step.phase {
            Phase::Gather => {
                if lane.gather.front().is_some_and(|g| g.is(step)) {
                    lane.gather.pop_front();
                }
            }
            Phase::Detach => {
                if lane.detach.front() == Some(&step.robot) {
                    lane.detach.pop_front();
                }
            }
            Phase::Work => match &step.command {
                Command::MoveTo { .. } => lane.looked.clear(),
                Command::Detect { component } => {
                    let sensor = ComponentRef::component(&step.robot, *component);
                    if lane.parts.contains_key(&sensor) {
                        for seen in &outcome.seen {
                            lane.last_observer
                                .insert(seen.object.id.clone(), sensor.clone());
                        }
                    }
                    lane.looked.insert(sensor);
                }
                _ => {}
            },
        }
    }

    fn plan(
        &mut self,
        li: usize,
        view: &View<'_>,
        bodies: &BTreeMap<String, Body>,
    ) -> Result<Option<Step>, String> {
        // 1. Gathering.
        while let Some(g) = self.lanes[li].gather.front().cloned() {
            match &g {
                Gather::Meet { mover, to } => {
                    let (a, b) = (body_of(bodies, mover)?, body_of(bodies, to)?);
                    if rules::within(
                        rules::floor_distance_units(floor_of(a), floor_of(b)),
                        DOCK_REACH_UNITS,
                    ) {
                        self.lanes[li].gather.pop_front();
                        continue;
                    }
                    return Ok(Some(self.meet(li, mover, to, b)));
                }
                Gather::Assemble { robot, onto } => {
                    let done = bodies
                        .get(robot)
                        .is_some_and(|b| b.carried_by.as_deref() == Some(onto.as_str()));
                    if done {
                        self.lanes[li].gather.pop_front();
                        continue;
                    }
                    let route = self.lanes[li]
                        .graph
                        .route(&ComponentRef::ports(robot), Action::Assemble)
                        .ok();
                    let why = format!(
                        "{robot} climbs onto {onto} with what stands on it: the tower is built \
                         top-down"
                    );
                    let command = Command::Assemble { onto: onto.clone() };
                    let step = bare(li, robot, command, Action::Assemble, route, why);
                    return Ok(Some(Step {
                        phase: Phase::Gather,
                        ..step
                    }));
                }
            }
        }
        // 2. Holding a box: to the place.
        if let Some((gripper, object)) = self.held(li, view, bodies) {
            return self.deliver(li, view, bodies, &gripper, &object).map(Some);
        }
        // 3. Look while something is unknown.
        let lane = &self.lanes[li];
        let open: Vec<String> = lane
            .boxes
            .iter()
            .filter(|b| {
                view.support.get(*b) != Some(&self.place)
                    && !view.is_hot(b)
                    && !view.held.contains(*b)
            })
            .cloned()
            .collect();
        let unlocated: Vec<String> = open.iter().filter(|b| !view.located(b)).cloned().collect();
        let heat_unknown: Vec<String> = open
            .iter()
            .filter(|b| self.heat && view.located(b) && !self.heat_known(view, b))
            .cloned()
            .collect();
        if !unlocated.is_empty() || !heat_unknown.is_empty() {
            let mut reasons = Vec::new();
            if !unlocated.is_empty() {
                reasons.push(format!("{} not located", unlocated.join(", ")));
            }
            if !heat_unknown.is_empty() {
                reasons.push(format!("heat of {} unknown", heat_unknown.join(", ")));
            }
            let missing: Vec<String> = unlocated.into_iter().chain(heat_unknown).collect();
            return self
                .look(li, view, bodies, &missing, &reasons.join("; "))
                .map(Some);
        }
        self.lanes[li].spot = None;
        // 4. The next box.
        if let Some(b) = open.first() {
            return self.fetch(li, view, bodies, b).map(Some);
        }
        // 5. Done: take the tower apart, top first.
        while let Some(robot) = self.lanes[li].detach.front().cloned() {
            if bodies.get(&robot).is_some_and(|b| b.carried_by.is_none()) {
                self.lanes[li].detach.pop_front();
                continue;
            }
            let route = self.lanes[li]
                .graph
                .route(&ComponentRef::ports(&robot), Action::Detach)
                .ok();
            let why = format!("the boxes are done: {robot} leaves the tower (top first)");
            let step = bare(li, &robot, Command::Detach, Action::Detach, route, why);
            return Ok(Some(Step {
                phase: Phase::Detach,
                ..step
            }));
        }
        Ok(None)
    }

    /// A meeting move of the gathering, routed in the mover's own graph.
    fn meet(&self, li: usize, mover: &str, to: &str, target: &Body) -> Step {
        let route = self
            .team
            .members
            .iter()
            .find(|m| m.id == mover)
            .and_then(|spec| {
                let graph = ControlGraph::side_by_side(&[spec], &self.job, self.team.method);
                graph
                    .route(&ComponentRef::component(mover, 0), Action::Move)
                    .ok()
            });
        let command = Command::MoveTo {
            goal_units: floor_of(target),
            within_units: DOCK_WITHIN_UNITS,
        };
        let why = format!("{mover} drives to {to} so that the two can assemble");
        Step {
            phase: Phase::Gather,
            ..bare(li, mover, command, Action::Move, route, why)
        }
    }

    /// Look (module doc, step 3): move to the spot, then detect with each requested sensor.
    fn look(
        &mut self,
        li: usize,
        view: &View<'_>,
        bodies: &BTreeMap<String, Body>,
        missing: &[String],
        reason: &str,
    ) -> Result<Step, String> {
        let spot = self.lanes[li]
            .spot
            .clone()
            .unwrap_or_else(|| self.table.clone());
        let source = self.source(li, &spot);
        let lane = &self.lanes[li];
        let mut sensors: Vec<Route> = Vec::new();
        for need in &self.perception {
            let request = ActionRequest {
                action: Action::Detect,
                needs: need.clone(),
            };
            let route = lane
                .graph
                .route(&source, request)
                .map_err(|e| self.control_failure(li, e))?;
            if !sensors.iter().any(|r| r.target == route.target) {
                sensors.push(route);
            }
        }
        if let Some(route) = sensors
            .into_iter()
            .find(|r| !lane.looked.contains(&r.target))
        {
            let at = view.object(&spot)?;
            if !in_reach(self.position(li, bodies), &at.attributes) {
                let why = format!("{reason}: to {spot} to look");
                return self.move_to(li, at, &source, why);
            }
            let Part::Component(component) = route.target.part else {
                return Err(format!("{} is not a sensor", route.target));
            };
            let why = format!("{reason}: detect with {} from {spot}", route.target);
            let step = bare(
                li,
                &route.target.member.clone(),
                Command::Detect { component },
                Action::Detect,
                Some(route),
                why,
            );
            return Ok(Step {
                object: Some(at),
                known_hot: view.hot_set(),
                ..step
            });
        }
        // Every sensor has looked from here: a closer look at each box once.
        if let Some(b) = missing
            .iter()
            .find(|b| !lane.sought.contains(*b) && view.object(b).is_ok())
        {
            let lane = &mut self.lanes[li];
            lane.sought.insert(b.clone());
            lane.spot = Some(b.clone());
            lane.looked.clear();
            return self.look(li, view, bodies, missing, reason);
        }
        let sensors: Vec<String> = lane.looked.iter().map(|r| r.to_string()).collect();
        Err(format!(
            "{reason} after looking with {} from {spot} and from up close",
            sensors.join(", ")
        ))
    }

    /// Get the next box (module doc, step 4).
    fn fetch(
        &self,
        li: usize,
        view: &View<'_>,
        bodies: &BTreeMap<String, Body>,
        b: &str,
    ) -> Result<Step, String> {
        let object = view.object(b)?;
        let source = self.source(li, b);
        let lane = &self.lanes[li];
        if !in_reach(self.position(li, bodies), &object.attributes) {
            return self.move_to(li, object, &source, format!("to {b} to grasp it"));
        }
        let request = ActionRequest {
            action: Action::Grasp,
            needs: lane.grasp.clone(),
        };
        let route = lane
            .graph
            .route(&source, request)
            .map_err(|e| self.control_failure(li, e))?;
        let Part::Component(component) = route.target.part else {
            return Err(format!("{} is not a gripper", route.target));
        };
        let why = format!(
            "grasp {b} with {}, the gripper that reaches {}",
            route.target, object.attributes.location[1]
        );
        let command = Command::Grasp {
            component,
            object: b.into(),
        };
        let robot = route.target.member.clone();
        let support = view.support.get(b).and_then(|s| view.object(s).ok());
        Ok(Step {
            object: Some(object),
            support,
            ..bare(li, &robot, command, Action::Grasp, Some(route), why)
        })
    }

    /// Take the held box to the place (module doc, step 2).
    fn deliver(
        &self,
        li: usize,
        view: &View<'_>,
        bodies: &BTreeMap<String, Body>,
        gripper: &ComponentRef,
        b: &str,
    ) -> Result<Step, String> {
        let place = view.object(&self.place)?;
        if !in_reach(self.position(li, bodies), &place.attributes) {
            let source = self.source(li, b);
            let why = format!("carry {b} to {}", self.place);
            return self.move_to(li, place, &source, why);
        }
        let Part::Component(component) = gripper.part else {
            return Err(format!("{gripper} is not a gripper"));
        };
        let route = self.lanes[li].graph.route(gripper, Action::Release).ok();
        let why = format!(
            "release {b} onto {} with {gripper}, which holds it",
            self.place
        );
        let command = Command::Release {
            component,
            onto: self.place.clone(),
        };
        let support_load = view.support.values().filter(|s| **s == self.place).count();
        Ok(Step {
            object: view.object(b).ok(),
            support: Some(place),
            support_load,
            ..bare(li, &gripper.member, command, Action::Release, route, why)
        })
    }

    fn move_to(
        &self,
        li: usize,
        target: ObjectNode,
        source: &ComponentRef,
        why: String,
    ) -> Result<Step, String> {
        let lane = &self.lanes[li];
        let route = lane
            .graph
            .route(source, Action::Move)
            .map_err(|e| self.control_failure(li, e))?;
        if lane.graph.availability(&route.target) == Some(Availability::Unavailable) {
            return Err(format!(
                "no usable locomotion in {}: the cheapest, {}, is off the ground",
                lane.ids(),
                route.target
            ));
        }
        let a = &target.attributes;
        let command = Command::MoveTo {
            goal_units: [a.location[0], a.location[2]],
            within_units: rules::approach_within_units(a),
        };
        let robot = route.target.member.clone();
        Ok(Step {
            object: Some(target),
            ..bare(li, &robot, command, Action::Move, Some(route), why)
        })
    }

    fn control_failure(&self, li: usize, e: ControlError) -> String {
        format!("{}: {e}", self.lanes[li].ids())
    }

    /// Where a route for `object` starts: the lane's sensor that last observed it, or the
    /// lane's first perception component.
    fn source(&self, li: usize, object: &str) -> ComponentRef {
        let lane = &self.lanes[li];
        lane.last_observer
            .get(object)
            .filter(|c| lane.parts.contains_key(*c))
            .cloned()
            .unwrap_or_else(|| lane.source.clone())
    }

    /// The lane's position on the floor: its bottom robot's.
    fn position(&self, li: usize, bodies: &BTreeMap<String, Body>) -> Option<[f64; 2]> {
        bodies.get(&self.lanes[li].members[0].id).map(floor_of)
    }

    /// What a gripper of the lane holds: by the bodies, or by the ODKG's in-contact edges for
    /// a member without a body report.
    fn held(
        &self,
        li: usize,
        view: &View<'_>,
        bodies: &BTreeMap<String, Body>,
    ) -> Option<(ComponentRef, String)> {
        for m in &self.lanes[li].members {
            match bodies.get(&m.id) {
                Some(body) => {
                    if let Some((c, o)) = body.holding.first() {
                        return Some((ComponentRef::component(&m.id, *c), o.clone()));
                    }
                }
                None => {
                    let found = view
                        .contact
                        .iter()
                        .find(|(g, objects)| g.member == m.id && !objects.is_empty());
                    if let Some((g, objects)) = found {
                        return Some((g.clone(), objects[0].clone()));
                    }
                }
            }
        }
        None
    }

    /// A heat sensor has observed `b`.
    fn heat_known(&self, view: &View<'_>, b: &str) -> bool {
        view.observers.get(b).is_some_and(|sensors| {
            sensors
                .iter()
                .any(|s| self.component(view, s).is_some_and(|c| is_heat_sensor(&c)))
        })
    }

    /// A component's data: the ODKG's, or the team member's description.
    fn component(&self, view: &View<'_>, at: &ComponentRef) -> Option<Component> {
        let Part::Component(index) = at.part else {
            return None;
        };
        if let Some(Node::Component(c)) =
            view.knowledge.node(&NodeKey::component(&at.member, index))
        {
            return Some(c.component.clone());
        }
        self.team
            .members
            .iter()
            .find(|m| m.id == at.member)
            .and_then(|m| m.model.components.get(index as usize).cloned())
    }
}

impl Lane {
    fn new(
        members: Vec<RobotSpec>,
        graph: ControlGraph,
        parts: BTreeMap<ComponentRef, (Component, bool)>,
        boxes: Vec<String>,
        gather: VecDeque<Gather>,
        detach: VecDeque<String>,
    ) -> Lane {
        // The first perception component, bottom robot first; else any part.
        let first = |domain: Option<Domain>| {
            members.iter().find_map(|m| {
                m.model
                    .components
                    .iter()
                    .position(|c| domain.is_none_or(|d| c.domain == d))
                    .map(|i| ComponentRef::component(&m.id, i as u32))
            })
        };
        let source = first(Some(Domain::Perception))
            .or_else(|| first(None))
            .unwrap_or_else(|| ComponentRef::ports(&members[0].id));
        let budget = 16 + 16 * boxes.len() + 4 * (gather.len() + detach.len());
        Lane {
            members,
            graph,
            parts,
            boxes,
            source,
            grasp: None,
            gather,
            detach,
            state: State::Working,
            looked: BTreeSet::new(),
            spot: None,
            sought: BTreeSet::new(),
            last_observer: BTreeMap::new(),
            executed: 0,
            budget,
        }
    }
}

/// The gathering steps of a tower (bottom to top), built top-down (module doc).
fn gathering(stack: &[RobotSpec]) -> Result<VecDeque<Gather>, PlanError> {
    let mobile = |r: &RobotSpec| {
        r.model
            .components
            .iter()
            .any(|c| c.domain == Domain::Locomotion)
    };
    let mut out = VecDeque::new();
    for i in (0..stack.len().saturating_sub(1)).rev() {
        let (lower, upper) = (&stack[i], &stack[i + 1]);
        let (mover, to) = if mobile(lower) {
            (lower, upper)
        } else if mobile(upper) {
            (upper, lower)
        } else {
            return Err(PlanError::CannotMeet {
                upper: upper.id.clone(),
                lower: lower.id.clone(),
            });
        };
        out.push_back(Gather::Meet {
            mover: mover.id.clone(),
            to: to.id.clone(),
        });
        out.push_back(Gather::Assemble {
            robot: upper.id.clone(),
            onto: lower.id.clone(),
        });
    }
    Ok(out)
}

/// A step with no object context.
fn bare(
    lane: usize,
    robot: &str,
    command: Command,
    action: Action,
    route: Option<Route>,
    why: String,
) -> Step {
    Step {
        lane,
        robot: robot.into(),
        command,
        action,
        route,
        why,
        phase: Phase::Work,
        object: None,
        support: None,
        known_hot: BTreeSet::new(),
        support_load: 0,
    }
}

/// What the team knows of the job, read once per decision.
struct View<'a> {
    knowledge: &'a Odkg,
    objects: BTreeMap<String, ObjectAttributes>,
    /// `a on b`.
    support: BTreeMap<String, String>,
    /// The components that observed each object.
    observers: BTreeMap<String, Vec<ComponentRef>>,
    /// What each component is in contact with.
    contact: BTreeMap<ComponentRef, Vec<String>>,
    /// Objects some component is in contact with.
    held: BTreeSet<String>,
}

impl<'a> View<'a> {
    fn new(knowledge: &'a Odkg, site: &JobGraph) -> Self {
        let mut objects = site.objects.clone();
        let mut known = BTreeSet::new();
        for n in knowledge.nodes() {
            if let Node::Object(o) = n {
                known.insert(o.id.clone());
                objects.insert(o.id.clone(), o.attributes.clone());
            }
        }
        let mut view = View {
            knowledge,
            objects,
            support: BTreeMap::new(),
            observers: BTreeMap::new(),
            contact: BTreeMap::new(),
            held: BTreeSet::new(),
        };
        // Objects the ODKG lacks rest where the site says.
        for e in &site.relations {
            if let (Relation::On, NodeKey::Object(a), NodeKey::Object(b)) =
                (e.relation, &e.from, &e.to)
            {
                if !known.contains(a) {
                    view.support.entry(a.clone()).or_insert_with(|| b.clone());
                }
            }
        }
        for e in knowledge.edges() {
            match (e.relation, e.from, e.to) {
                (Relation::On, NodeKey::Object(a), NodeKey::Object(b)) => {
                    view.support.entry(a).or_insert(b);
                }
                (Relation::Observe, NodeKey::Component { robot, index }, NodeKey::Object(o)) => {
                    view.observers
                        .entry(o)
                        .or_default()
                        .push(ComponentRef::component(&robot, index));
                }
                (Relation::InContact, NodeKey::Component { robot, index }, NodeKey::Object(o)) => {
                    view.held.insert(o.clone());
                    view.contact
                        .entry(ComponentRef::component(&robot, index))
                        .or_default()
                        .push(o);
                }
                _ => {}
            }
        }
        view
    }

    fn object(&self, id: &str) -> Result<ObjectNode, String> {
        self.objects
            .get(id)
            .map(|a| ObjectNode {
                id: id.into(),
                attributes: a.clone(),
            })
            .ok_or_else(|| format!("the team knows of no object {id}"))
    }

    fn is_hot(&self, id: &str) -> bool {
        self.objects.get(id).is_some_and(|a| a.hot)
    }

    fn located(&self, id: &str) -> bool {
        self.observers.get(id).is_some_and(|o| !o.is_empty())
    }

    fn hot_set(&self) -> BTreeSet<String> {
        self.objects
            .iter()
            .filter(|(_, a)| a.hot)
            .map(|(id, _)| id.clone())
            .collect()
    }
}

fn verb(action: Action) -> &'static str {
    match action {
        Action::Detect => "detect",
        Action::Observe => "observe",
        Action::Grasp => "grasp",
        Action::Release => "release",
        Action::Move => "move",
        Action::Assemble => "assemble",
        Action::Detach => "detach",
    }
}

fn describe(c: &Component, method: Method) -> String {
    let strength = match method {
        Method::Passive => format!("level {}", c.level),
        Method::Active => format!("type {}", c.kind),
    };
    let height = if c.position[1] > 1 {
        format!(" at height {}", c.position[1])
    } else {
        String::new()
    };
    format!("{} {strength}{height}", c.domain)
}

fn body_of<'b>(bodies: &'b BTreeMap<String, Body>, id: &str) -> Result<&'b Body, String> {
    bodies
        .get(id)
        .ok_or_else(|| format!("where {id} is is unknown: no body reported"))
}

fn floor_of(b: &Body) -> [f64; 2] {
    [b.pose[0], b.pose[1]]
}

/// Within grasp/release distance of the object (an unknown position is not).
fn in_reach(position: Option<[f64; 2]>, a: &ObjectAttributes) -> bool {
    position.is_some_and(|p| rules::in_reach(p, a, REACH_MARGIN_UNITS))
}

/// The ODKG observations of an action's outcome (module doc, "Knowledge"). A failed action
/// changes nothing.
pub fn observations(step: &Step, outcome: &Outcome) -> Vec<Observation> {
    let mut out = Vec::new();
    if outcome.error.is_some() {
        return out;
    }
    let object_edge = |relation, a: &str, b: &str| Edge::objects(relation, a, b).ok();
    match &step.command {
        Command::Detect { component } => {
            let sensor = NodeKey::component(&step.robot, *component);
            let supports: Vec<&str> = outcome
                .seen
                .iter()
                .filter(|s| {
                    matches!(
                        s.object.attributes.kind,
                        ObjectKind::Table | ObjectKind::Place
                    )
                })
                .map(|s| s.object.id.as_str())
                .collect();
            for seen in &outcome.seen {
                let mut object = seen.object.clone();
                let id = object.id.clone();
                if !seen.hot_known {
                    object.attributes.hot = step.known_hot.contains(&id);
                }
                let is_box = object.attributes.kind == ObjectKind::Box;
                out.push(Observation::PutNode(Node::Object(object)));
                if let Ok(e) = Edge::new(
                    Relation::Observe,
                    sensor.clone(),
                    NodeKey::Object(id.clone()),
                ) {
                    out.push(Observation::PutEdge(e));
                }
                if let Some(e) = seen
                    .on
                    .as_deref()
                    .and_then(|s| object_edge(Relation::On, &id, s))
                {
                    out.push(Observation::PutEdge(e));
                }
                if is_box {
                    for s in supports.iter().filter(|s| seen.on.as_deref() != Some(**s)) {
                        if let Some(e) = object_edge(Relation::On, &id, s) {
                            out.push(Observation::RemoveEdge(e));
                        }
                    }
                }
            }
        }
        Command::Grasp { component, object } => {
            if let Some(e) = step
                .support
                .as_ref()
                .and_then(|s| object_edge(Relation::On, object, &s.id))
            {
                out.push(Observation::RemoveEdge(e));
            }
            if let Ok(e) = Edge::new(
                Relation::InContact,
                NodeKey::component(&step.robot, *component),
                NodeKey::Object(object.clone()),
            ) {
                out.push(Observation::PutEdge(e));
            }
        }
        Command::Release { component, onto } => {
            let Some(object) = &step.object else {
                return out;
            };
            if let Ok(e) = Edge::new(
                Relation::InContact,
                NodeKey::component(&step.robot, *component),
                NodeKey::Object(object.id.clone()),
            ) {
                out.push(Observation::RemoveEdge(e));
            }
            if let Some(e) = object_edge(Relation::On, &object.id, onto) {
                out.push(Observation::PutEdge(e));
            }
            let mut landed = object.clone();
            if let Some(s) = &step.support {
                landed.attributes.location = rules::landing_units(&s.attributes, step.support_load);
            }
            out.push(Observation::PutNode(Node::Object(landed)));
        }
        Command::MoveTo { .. } | Command::Assemble { .. } | Command::Detach | Command::Report => {}
    }
    out
}

/// `G^job` of a site: its objects and relations (relations that are not well formed are
/// left out).
pub fn site_graph(site: &Site) -> JobGraph {
    JobGraph {
        objects: site
            .objects
            .iter()
            .map(|o| (o.id.clone(), o.attributes.clone()))
            .collect(),
        relations: site
            .relations
            .iter()
            .filter_map(|e| e.clone().normalized().ok())
            .collect(),
    }
}

/// The observations that put a site (`G^job_initial`) into an ODKG.
pub fn initial_observations(site: &Site) -> Vec<Observation> {
    site_graph(site).observations()
}

/// The boxes the ODKG knows to be hot.
pub fn hot_boxes(knowledge: &Odkg) -> BTreeSet<String> {
    knowledge
        .nodes()
        .filter_map(|n| match n {
            Node::Object(o) if o.attributes.kind == ObjectKind::Box && o.attributes.hot => {
                Some(o.id.clone())
            }
            _ => None,
        })
        .collect()
}

/// `G^job_goal` from a job layer (the site's, [`site_graph`], or an ODKG's,
/// [`Odkg::job_layer`]) by object kinds: every box not in `hot` on the place, the hot ones on
/// their table (where they rest in `job`, else the first table), tables and places on their
/// ground (likewise), other objects' kinematic relations as they are. With several places,
/// boxes go to the first (by id).
pub fn goal(job: &JobGraph, hot: &BTreeSet<String>) -> JobGraph {
    let first = |kind: ObjectKind| {
        job.objects
            .iter()
            .find(|(_, a)| a.kind == kind)
            .map(|(id, _)| id.clone())
    };
    let (place, table, ground) = (
        first(ObjectKind::Place),
        first(ObjectKind::Table),
        first(ObjectKind::Ground),
    );
    // Where an object rests in `job`, if on an object of `kind`.
    let rests_on = |id: &str, kind: ObjectKind| {
        job.relations
            .iter()
            .find_map(|e| match (&e.relation, &e.from, &e.to) {
                (Relation::On, NodeKey::Object(a), NodeKey::Object(b))
                    if a == id && job.objects.get(b).is_some_and(|o| o.kind == kind) =>
                {
                    Some(b.clone())
                }
                _ => None,
            })
    };
    let mut out = JobGraph::default();
    for (id, a) in &job.objects {
        let mut a = a.clone();
        if a.kind == ObjectKind::Box {
            a.hot = hot.contains(id);
        }
        out.add_object(id, a);
    }
    for (id, a) in &job.objects {
        let support =
            match a.kind {
                ObjectKind::Box if hot.contains(id) => {
                    rests_on(id, ObjectKind::Table).or_else(|| table.clone())
                }
                ObjectKind::Box => place.clone(),
                ObjectKind::Table | ObjectKind::Place => {
                    rests_on(id, ObjectKind::Ground).or_else(|| ground.clone())
                }
                ObjectKind::Ground => None,
                ObjectKind::Other(_) => {
                    for e in job.relations.iter().filter(|e| {
                        e.relation.is_kinematic() && e.from == NodeKey::Object(id.clone())
                    }) {
                        out.relations.insert(e.clone());
                    }
                    None
                }
            };
        if let Some(s) = support {
            // Objects exist and differ (a support is never the object itself).
            let _ = out.relate(Relation::On, id, &s);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::odkg::{side_by_side_observations, tower_observations};
    use crate::spec::tests::paper_scenario;
    use crate::{decide, DecideOptions};
    use capmesh_protocol::messages::driver_to_robot::Seen;

    fn on(a: &str, b: &str) -> Edge {
        Edge::objects(Relation::On, a, b).unwrap()
    }

    /// A site of job `job`: `n` unit boxes side by side on a table `height` high at [0, 0],
    /// a place on the floor at [10, 0], both on the ground. Ids as the world makes them.
    fn site(job: &str, n: usize, height: f64) -> Site {
        let id = |name: &str| format!("{job}#1.{name}");
        let fixed = |kind, size, location| ObjectAttributes {
            kind,
            size,
            weight: 0.0,
            location,
            hot: false,
        };
        let width = 2.0 * n.max(1) as f64;
        let mut objects = vec![
            ObjectNode {
                id: id("ground"),
                attributes: fixed(ObjectKind::Ground, [100.0, 0.0, 100.0], [0.0; 3]),
            },
            ObjectNode {
                id: id("table"),
                attributes: fixed(ObjectKind::Table, [width, height, 2.0], [0.0; 3]),
            },
            ObjectNode {
                id: id("place"),
                attributes: fixed(ObjectKind::Place, [width, 0.0, 2.0], [10.0, 0.0, 0.0]),
            },
        ];
        let mut relations = vec![
            on(&id("table"), &id("ground")),
            on(&id("place"), &id("ground")),
        ];
        for i in 0..n {
            let b = id(&format!("box{}", i + 1));
            objects.push(ObjectNode {
                id: b.clone(),
                attributes: ObjectAttributes {
                    kind: ObjectKind::Box,
                    size: [1.0; 3],
                    weight: 1.0,
                    location: [-width / 2.0 + 1.0 + 2.0 * i as f64, height, 0.0],
                    hot: false,
                },
            });
            relations.push(on(&b, &id("table")));
        }
        Site {
            objects,
            relations,
            issued_s: 0.0,
        }
    }

    /// A tiny world that executes steps by the world's rules: moves jump to the goal (to
    /// `within` of it), grasps need the gripper's height and the reach, detect tells heat
    /// only with a heat sensor, towers carry what stands on them.
    struct World {
        specs: BTreeMap<String, RobotSpec>,
        bodies: BTreeMap<String, Body>,
        objects: BTreeMap<String, ObjectAttributes>,
        on: BTreeMap<String, Option<String>>,
        fail_grasp: Option<String>,
        clock: f64,
    }

    impl World {
        /// The boxes whose id ends in one of `hot` are hot.
        fn new(site: &Site, hot: &[&str], robots: &[(&RobotSpec, [f64; 2])]) -> World {
            let mut objects = BTreeMap::new();
            for o in &site.objects {
                let mut a = o.attributes.clone();
                a.hot = hot.iter().any(|h| o.id.ends_with(&format!(".{h}")));
                objects.insert(o.id.clone(), a);
            }
            let mut on: BTreeMap<String, Option<String>> =
                objects.keys().map(|id| (id.clone(), None)).collect();
            for e in &site.relations {
                if let (NodeKey::Object(a), NodeKey::Object(b)) = (&e.from, &e.to) {
                    on.insert(a.clone(), Some(b.clone()));
                }
            }
            let bodies = robots
                .iter()
                .map(|(r, [x, z])| {
                    let body = Body {
                        robot: r.id.clone(),
                        pose: [*x, *z, 0.0],
                        base_height_units: 0.0,
                        height_units: f64::from(r.model.height_units),
                        battery_pct: 100.0,
                        carried_by: None,
                        holding: Vec::new(),
                    };
                    (r.id.clone(), body)
                })
                .collect();
            World {
                specs: robots
                    .iter()
                    .map(|(r, _)| (r.id.clone(), (*r).clone()))
                    .collect(),
                bodies,
                objects,
                on,
                fail_grasp: None,
                clock: 0.0,
            }
        }

        fn act(&mut self, step: &Step) -> Outcome {
            self.clock += 1.0;
            let (error, seen) = match self.apply(step) {
                Ok(seen) => (None, seen),
                Err(e) => (Some(e), Vec::new()),
            };
            Outcome {
                robot: step.robot.clone(),
                action_id: self.clock as u64,
                error,
                sim_time_s: self.clock,
                seen,
                body: self.bodies[&step.robot].clone(),
            }
        }

        fn apply(&mut self, step: &Step) -> Result<Vec<Seen>, String> {
            let robot = step.robot.clone();
            let spec = self.specs.get(&robot).ok_or("no such robot")?.clone();
            let body = self.bodies[&robot].clone();
            let component = |i: u32| {
                spec.model
                    .components
                    .get(i as usize)
                    .cloned()
                    .ok_or(format!("{robot} has no component {i}"))
            };
            let at = floor_of(&body);
            match &step.command {
                Command::MoveTo {
                    goal_units,
                    within_units,
                } => {
                    if body.carried_by.is_some() {
                        return Err(format!("{robot} is carried"));
                    }
                    if !spec
                        .model
                        .components
                        .iter()
                        .any(|c| c.domain == Domain::Locomotion)
                    {
                        return Err(format!("{robot} has no locomotion"));
                    }
                    let d = rules::floor_distance_units(at, *goal_units);
                    if d > *within_units {
                        let t = within_units / d;
                        let b = self.bodies.get_mut(&robot).unwrap();
                        b.pose[0] = goal_units[0] + (at[0] - goal_units[0]) * t;
                        b.pose[1] = goal_units[1] + (at[1] - goal_units[1]) * t;
                    }
                    self.restack();
                    Ok(Vec::new())
                }
                Command::Detect { component: i } => {
                    let c = component(*i)?;
                    if c.domain != Domain::Perception {
                        return Err(format!("{robot}#{i} is no sensor"));
                    }
                    let heat = is_heat_sensor(&c);
                    Ok(self
                        .objects
                        .iter()
                        .filter(|(_, a)| {
                            rules::floor_distance_units(at, rules::floor_point(a)) <= 15.0
                        })
                        .map(|(id, a)| Seen {
                            object: ObjectNode {
                                id: id.clone(),
                                attributes: ObjectAttributes {
                                    hot: heat && a.hot,
                                    ..a.clone()
                                },
                            },
                            hot_known: heat,
                            on: self.on[id].clone(),
                        })
                        .collect())
                }
                Command::Grasp {
                    component: i,
                    object,
                } => {
                    if let Some(e) = self.fail_grasp.take() {
                        return Err(e);
                    }
                    let c = component(*i)?;
                    if c.domain != Domain::Manipulation {
                        return Err(format!("{robot}#{i} is no gripper"));
                    }
                    let a = self.objects.get(object).ok_or("no such object")?;
                    let reach = body.base_height_units + f64::from(c.position[1]);
                    if !rules::gripper_reaches(reach, a.location[1]) {
                        return Err(format!("{robot}#{i} reaches {reach}, {object} is higher"));
                    }
                    if !in_reach(Some(at), a) {
                        return Err(format!("{object} is out of reach"));
                    }
                    if !body.holding.is_empty() {
                        return Err(format!("{robot} holds something already"));
                    }
                    let b = self.bodies.get_mut(&robot).unwrap();
                    b.holding.push((*i, object.clone()));
                    self.on.insert(object.clone(), None);
                    Ok(Vec::new())
                }
                Command::Release { component: i, onto } => {
                    let b = self.bodies.get_mut(&robot).unwrap();
                    let k = b
                        .holding
                        .iter()
                        .position(|(c, _)| c == i)
                        .ok_or(format!("{robot}#{i} holds nothing"))?;
                    let support = self.objects[onto].clone();
                    if !in_reach(Some(at), &support) {
                        return Err(format!("{onto} is out of reach"));
                    }
                    let (_, object) = b.holding.remove(k);
                    let load = self
                        .on
                        .values()
                        .filter(|s| s.as_ref() == Some(onto))
                        .count();
                    let location = rules::landing_units(&support, load);
                    self.objects.get_mut(&object).unwrap().location = location;
                    self.on.insert(object, Some(onto.clone()));
                    Ok(Vec::new())
                }
                Command::Assemble { onto } => {
                    if body.carried_by.is_some() {
                        return Err(format!("{robot} is in a tower already"));
                    }
                    let mut top = onto.clone();
                    while let Some(up) = self
                        .bodies
                        .values()
                        .find(|b| b.carried_by.as_ref() == Some(&top))
                    {
                        top = up.robot.clone();
                    }
                    if top == robot {
                        return Err(format!("{robot} cannot stand on itself"));
                    }
                    if !rules::within(
                        rules::floor_distance_units(at, floor_of(&self.bodies[&top])),
                        DOCK_REACH_UNITS,
                    ) {
                        return Err(format!("{robot} is too far from {onto} to dock"));
                    }
                    self.bodies.get_mut(&robot).unwrap().carried_by = Some(top);
                    self.restack();
                    Ok(Vec::new())
                }
                Command::Detach => {
                    let b = self.bodies.get_mut(&robot).unwrap();
                    if b.carried_by.take().is_none() {
                        return Err(format!("{robot} is in no tower"));
                    }
                    b.pose[0] += 1.5;
                    self.restack();
                    Ok(Vec::new())
                }
                Command::Report => Ok(Vec::new()),
            }
        }

        /// Carried robots stand on their carriers.
        fn restack(&mut self) {
            for _ in 0..self.bodies.len() {
                let snapshot = self.bodies.clone();
                for b in self.bodies.values_mut() {
                    match &b.carried_by {
                        Some(c) => {
                            let c = &snapshot[c];
                            b.base_height_units = c.base_height_units + c.height_units;
                            b.pose = c.pose;
                        }
                        None => b.base_height_units = 0.0,
                    }
                }
            }
        }
    }

    /// What a run did.
    struct Run {
        steps: Vec<Step>,
        ends: Vec<LaneStep>,
        /// The index of the step after which the ODKG said "done".
        done_at: Option<usize>,
        knowledge: Odkg,
    }

    /// The team's ODKG at the start: its robot layer and the site.
    fn knowledge(team: &Team, site: &Site) -> Odkg {
        let members: Vec<&RobotSpec> = team.members.iter().collect();
        let robots = if team.mode == WorkingMode::Assembly {
            tower_observations(&members)
        } else {
            side_by_side_observations(&members)
        };
        let mut g = Odkg::new();
        g.observe_all(
            &team.agent,
            robots.into_iter().chain(initial_observations(site)),
        )
        .unwrap();
        g
    }

    /// Asks every lane in turn for a step, executes it in the world, records it and applies
    /// its observations, until every lane has finished or failed.
    fn run(planner: &mut Planner, world: &mut World, mut knowledge: Odkg) -> Run {
        let n = planner.lanes();
        let mut ends: Vec<Option<LaneStep>> = vec![None; n];
        let (mut steps, mut done_at) = (Vec::new(), None);
        for _ in 0..500 {
            if ends.iter().all(Option::is_some) {
                break;
            }
            for (lane, end) in ends.iter_mut().enumerate() {
                if end.is_some() {
                    continue;
                }
                match planner.next(lane, &knowledge, &world.bodies) {
                    LaneStep::Act(step) => {
                        assert_eq!(step.lane, lane);
                        let outcome = world.act(&step);
                        planner.record(&step, &outcome);
                        knowledge
                            .observe_all(&step.robot, observations(&step, &outcome))
                            .unwrap();
                        steps.push(step);
                        if done_at.is_none() && planner.done(&knowledge) {
                            done_at = Some(steps.len() - 1);
                        }
                    }
                    other => *end = Some(other),
                }
            }
        }
        Run {
            steps,
            ends: ends
                .into_iter()
                .map(|e| e.expect("every lane ends"))
                .collect(),
            done_at,
            knowledge,
        }
    }

    fn target(step: &Step) -> String {
        step.route
            .as_ref()
            .map(|r| r.target.to_string())
            .unwrap_or_default()
    }

    fn of(steps: &[Step], action: Action) -> Vec<&Step> {
        steps.iter().filter(|s| s.action == action).collect()
    }

    fn object_id(step: &Step) -> &str {
        step.object.as_ref().map_or("", |o| o.id.as_str())
    }

    #[test]
    fn solo_job_2_moves_detects_grasps_and_releases_each_box() {
        let s = paper_scenario();
        let (m2, job) = (s.robot("M2").unwrap(), s.job("job2").unwrap());
        let site = site("job2", 2, 2.0);
        let team = Team::solo(m2, Method::Passive);
        let mut planner = Planner::new(job, team.clone(), &site).unwrap();
        assert_eq!(planner.lanes(), 1);
        assert_eq!(planner.table(), "job2#1.table");
        assert_eq!(planner.place(), "job2#1.place");
        assert_eq!(planner.lane_boxes(0), ["job2#1.box1", "job2#1.box2"]);
        let mut world = World::new(&site, &[], &[(m2, [-6.0, 6.0])]);
        let start = knowledge(&team, &site);
        assert!(!planner.done(&start));
        let run = run(&mut planner, &mut world, start);
        assert_eq!(run.ends, [LaneStep::Finished]);

        // move, detect, then per box: move?, grasp, move, release.
        let actions: Vec<Action> = run.steps.iter().map(|s| s.action).collect();
        assert_eq!(actions[..2], [Action::Move, Action::Detect]);
        assert_eq!(object_id(&run.steps[0]), "job2#1.table");
        let skeleton: Vec<Action> = actions
            .iter()
            .copied()
            .filter(|a| *a != Action::Move)
            .collect();
        use Action::{Detect, Grasp, Release};
        assert_eq!(skeleton, [Detect, Grasp, Release, Grasp, Release]);
        for (i, step) in run.steps.iter().enumerate() {
            match step.action {
                Action::Release => {
                    let before = &run.steps[i - 1];
                    assert_eq!(
                        (before.action, object_id(before)),
                        (Action::Move, "job2#1.place")
                    );
                }
                Action::Grasp => assert!(matches!(
                    run.steps[i - 1].action,
                    Action::Move | Action::Detect | Action::Release
                )),
                _ => {}
            }
        }
        assert!(run.steps.len() <= 2 + 2 * 4, "{actions:?}");

        // Everything by M2: its camera, its gripper, its wheels.
        assert!(run.steps.iter().all(|s| s.robot == "M2"));
        assert!(of(&run.steps, Action::Grasp)
            .iter()
            .all(|s| target(s) == "M2#1"));
        assert!(of(&run.steps, Action::Move)
            .iter()
            .all(|s| target(s) == "M2#2"));
        assert_eq!(target(&run.steps[1]), "M2#0");
        let grasped: Vec<&Command> = of(&run.steps, Action::Grasp)
            .iter()
            .map(|s| &s.command)
            .collect();
        assert_eq!(
            grasped,
            [
                &Command::Grasp {
                    component: 1,
                    object: "job2#1.box1".into()
                },
                &Command::Grasp {
                    component: 1,
                    object: "job2#1.box2".into()
                }
            ]
        );

        // The ODKG says the job is done, with the last release.
        assert_eq!(run.done_at, Some(run.steps.len() - 1));
        let goal = planner.goal(&run.knowledge);
        assert!(run.knowledge.completion(&goal).done());
        for b in planner.boxes() {
            assert!(run.knowledge.contains_edge(&on(b, "job2#1.place")));
        }
        // Asking again: still finished.
        assert_eq!(
            planner.next(0, &run.knowledge, &world.bodies),
            LaneStep::Finished
        );
    }

    #[test]
    fn partnership_splits_the_boxes_and_each_lane_keeps_to_its_robot() {
        let s = paper_scenario();
        let (m2, m1, job) = (
            s.robot("M2").unwrap(),
            s.robot("M1").unwrap(),
            s.job("job2").unwrap(),
        );
        let d = decide(Method::Passive, m2, &[m1], job, &DecideOptions::default());
        assert_eq!(d.mode, Some(WorkingMode::Partnership));
        let team = Team::from_decision(&d, &s.robots).unwrap();
        let ids: Vec<&str> = team.members.iter().map(|m| m.id.as_str()).collect();
        assert_eq!(ids, ["M2", "M1"]);
        let site = site("job2", 4, 2.0);
        let mut planner = Planner::new(job, team.clone(), &site).unwrap();
        assert_eq!(planner.lanes(), 2);
        assert_eq!(planner.lane_members(0), ["M2"]);
        assert_eq!(planner.lane_boxes(0), ["job2#1.box1", "job2#1.box3"]);
        assert_eq!(planner.lane_boxes(1), ["job2#1.box2", "job2#1.box4"]);
        let mut world = World::new(&site, &[], &[(m2, [-6.0, 6.0]), (m1, [6.0, -6.0])]);
        let run = run(&mut planner, &mut world, knowledge(&team, &site));
        assert_eq!(run.ends, [LaneStep::Finished, LaneStep::Finished]);

        for (lane, robot) in [(0, "M2"), (1, "M1")] {
            let steps: Vec<&Step> = run.steps.iter().filter(|s| s.lane == lane).collect();
            for step in &steps {
                assert_eq!(step.robot, robot);
                let route = step.route.as_ref().unwrap();
                assert_eq!(route.target.member, robot);
                assert!(route.path.iter().all(|p| p.starts_with(robot)), "{route:?}");
            }
            let grasped: BTreeSet<&str> = steps
                .iter()
                .filter_map(|s| match &s.command {
                    Command::Grasp { object, .. } => Some(object.as_str()),
                    _ => None,
                })
                .collect();
            let mine: BTreeSet<&str> = planner
                .lane_boxes(lane)
                .iter()
                .map(|b| b.as_str())
                .collect();
            assert_eq!(grasped, mine);
            assert_eq!(
                steps.iter().filter(|s| s.action == Action::Release).count(),
                2
            );
        }
        assert!(planner.done(&run.knowledge));
    }

    #[test]
    fn subcontract_works_with_the_helper_alone() {
        let s = paper_scenario();
        let (s2, s1, job) = (
            s.robot("S2").unwrap(),
            s.robot("S1").unwrap(),
            s.job("job2").unwrap(),
        );
        let d = decide(Method::Active, s2, &[s1], job, &DecideOptions::default());
        assert_eq!(d.mode, Some(WorkingMode::Subcontract));
        let team = Team::from_decision(&d, &s.robots).unwrap();
        assert_eq!(team.agent, "S2");
        let site = site("job2", 2, 2.0);
        let mut planner = Planner::new(job, team.clone(), &site).unwrap();
        assert_eq!((planner.lanes(), planner.lane_members(0)), (1, vec!["S1"]));
        let mut world = World::new(&site, &[], &[(s1, [-3.0, 5.0])]);
        let run = run(&mut planner, &mut world, knowledge(&team, &site));
        assert_eq!(run.ends, [LaneStep::Finished]);
        assert!(run.steps.iter().all(|s| s.robot == "S1"));
        assert!(planner.done(&run.knowledge));
    }

    #[test]
    fn job_3b_l_and_m_gather_then_m_grasps_l_drives_then_detach() {
        let s = paper_scenario();
        let (l1, m1, job) = (
            s.robot("L1").unwrap(),
            s.robot("M1").unwrap(),
            s.job("job3b").unwrap(),
        );
        let d = decide(Method::Passive, l1, &[m1], job, &DecideOptions::default());
        assert_eq!(d.stack, ["L1", "M1"]);
        let team = Team::from_decision(&d, &s.robots).unwrap();
        let site = site("job3b", 2, 8.0);
        let mut planner = Planner::new(job, team.clone(), &site).unwrap();
        assert_eq!(planner.lanes(), 1);
        assert_eq!(planner.lane_members(0), ["L1", "M1"]);
        let mut world = World::new(&site, &[], &[(l1, [-8.0, 5.0]), (m1, [-3.0, 8.0])]);
        let run = run(&mut planner, &mut world, knowledge(&team, &site));
        assert_eq!(run.ends, [LaneStep::Finished]);
        let steps = &run.steps;

        // Gathering first: L1 (the lower, mobile) drives to M1, M1 climbs onto L1.
        assert_eq!(
            (steps[0].phase, steps[0].robot.as_str(), steps[0].action),
            (Phase::Gather, "L1", Action::Move)
        );
        assert_eq!(
            steps[0].command,
            Command::MoveTo {
                goal_units: [-3.0, 8.0],
                within_units: DOCK_WITHIN_UNITS
            }
        );
        assert_eq!(
            (steps[1].phase, steps[1].robot.as_str()),
            (Phase::Gather, "M1")
        );
        assert_eq!(steps[1].command, Command::Assemble { onto: "L1".into() });
        assert!(steps[2..].iter().all(|s| s.phase != Phase::Gather));

        // The work: L1's camera looks, M1's gripper (lifted to 8) grasps and releases, L1's
        // wheels drive the tower.
        let work: Vec<&Step> = steps.iter().filter(|s| s.phase == Phase::Work).collect();
        assert_eq!(work[0].action, Action::Move);
        for step in &work {
            match step.action {
                Action::Move => {
                    assert_eq!((step.robot.as_str(), target(step)), ("L1", "L1#2".into()))
                }
                Action::Grasp | Action::Release => {
                    assert_eq!((step.robot.as_str(), target(step)), ("M1", "M1#1".into()))
                }
                Action::Detect => assert_eq!(target(step), "L1#0"),
                other => panic!("{other:?} in the work"),
            }
        }
        assert_eq!(of(steps, Action::Grasp).len(), 2);

        // Detach at the end, after the ODKG says the job is done.
        let last = steps.last().unwrap();
        assert_eq!(
            (last.phase, last.robot.as_str(), &last.command),
            (Phase::Detach, "M1", &Command::Detach)
        );
        assert_eq!(of(steps, Action::Detach).len(), 1);
        assert!(run.done_at.unwrap() < steps.len() - 1);
        assert_eq!(world.bodies["M1"].carried_by, None);
        assert!(planner.done(&run.knowledge));
    }

    #[test]
    fn job_5_heat_from_o1_grasp_by_m1_wheels_of_l1_hot_box_stays() {
        let s = paper_scenario();
        let (l1, m1, o1, job) = (
            s.robot("L1").unwrap(),
            s.robot("M1").unwrap(),
            s.robot("O1").unwrap(),
            s.job("job5").unwrap(),
        );
        let d = decide(
            Method::Active,
            l1,
            &[m1, o1],
            job,
            &DecideOptions::default(),
        );
        assert_eq!(d.stack, ["L1", "M1", "O1"]);
        let team = Team::from_decision(&d, &s.robots).unwrap();
        let site = site("job5", 2, 8.0);
        let mut planner = Planner::new(job, team.clone(), &site).unwrap();
        let mut world = World::new(
            &site,
            &["box2"],
            &[(l1, [-8.0, 6.0]), (m1, [-4.0, 8.0]), (o1, [-2.0, 4.0])],
        );
        let run = run(&mut planner, &mut world, knowledge(&team, &site));
        assert_eq!(run.ends, [LaneStep::Finished]);
        let steps = &run.steps;

        // Top-down: M1 drives to O1 (immobile), O1 climbs onto M1; L1 drives to M1, M1
        // (carrying O1) climbs onto L1.
        let gather: Vec<(&str, &Command)> = steps
            .iter()
            .filter(|s| s.phase == Phase::Gather)
            .map(|s| (s.robot.as_str(), &s.command))
            .collect();
        assert_eq!(gather.len(), 4);
        assert_eq!(
            gather[0],
            (
                "M1",
                &Command::MoveTo {
                    goal_units: [-2.0, 4.0],
                    within_units: DOCK_WITHIN_UNITS
                }
            )
        );
        assert_eq!(gather[1], ("O1", &Command::Assemble { onto: "M1".into() }));
        assert_eq!(gather[2].0, "L1");
        assert_eq!(gather[3], ("M1", &Command::Assemble { onto: "L1".into() }));

        // Detection: a type-1 camera and O1's heat sensor (last).
        let detects: Vec<String> = of(steps, Action::Detect)
            .iter()
            .map(|s| target(s))
            .collect();
        assert_eq!(detects, ["L1#0", "O1#0"]);
        // The safe box only, with M1's gripper; L1's wheels.
        let grasps = of(steps, Action::Grasp);
        assert_eq!(grasps.len(), 1);
        assert_eq!(
            grasps[0].command,
            Command::Grasp {
                component: 1,
                object: "job5#1.box1".into()
            }
        );
        assert_eq!(target(grasps[0]), "M1#1");
        // Routed from the sensor that last saw the box: O1#0 -> O1 -> M1 -> M1#1.
        assert_eq!(
            grasps[0].route.as_ref().unwrap().path,
            ["O1#0", "O1", "M1", "M1#1"]
        );
        for step in steps
            .iter()
            .filter(|s| s.phase == Phase::Work && s.action == Action::Move)
        {
            assert_eq!((step.robot.as_str(), target(step)), ("L1", "L1#2".into()));
        }

        // The hot box stays on the table, known hot; the job is done; the tower comes apart
        // top first.
        let k = &run.knowledge;
        assert!(k.contains_edge(&on("job5#1.box2", "job5#1.table")));
        assert!(k.contains_edge(&on("job5#1.box1", "job5#1.place")));
        assert_eq!(hot_boxes(k), BTreeSet::from(["job5#1.box2".to_string()]));
        assert!(planner.done(k));
        let detach: Vec<&str> = of(steps, Action::Detach)
            .iter()
            .map(|s| s.robot.as_str())
            .collect();
        assert_eq!(detach, ["O1", "M1"]);
        assert!(run.done_at.unwrap() < steps.len() - 2);
    }

    #[test]
    fn job_1_m_drives_to_immobile_o1_and_its_heat_sensor_finds_the_safe_box() {
        let s = paper_scenario();
        let (m1, o1, job) = (
            s.robot("M1").unwrap(),
            s.robot("O1").unwrap(),
            s.job("job1").unwrap(),
        );
        let d = decide(Method::Passive, m1, &[o1], job, &DecideOptions::default());
        assert_eq!(d.mode, Some(WorkingMode::Assembly));
        assert_eq!(d.stack, ["M1", "O1"]);
        let team = Team::from_decision(&d, &s.robots).unwrap();
        let site = site("job1", 2, 2.0);
        let mut planner = Planner::new(job, team.clone(), &site).unwrap();
        let mut world = World::new(&site, &["box1"], &[(m1, [-6.0, 4.0]), (o1, [-2.0, 3.0])]);
        let run = run(&mut planner, &mut world, knowledge(&team, &site));
        assert_eq!(run.ends, [LaneStep::Finished]);
        let steps = &run.steps;
        assert_eq!(
            (steps[0].robot.as_str(), &steps[0].command),
            (
                "M1",
                &Command::MoveTo {
                    goal_units: [-2.0, 3.0],
                    within_units: DOCK_WITHIN_UNITS
                }
            )
        );
        assert_eq!(steps[1].command, Command::Assemble { onto: "M1".into() });
        assert_eq!(steps[1].robot, "O1");
        // Only the level-3 sensor can do the job's detection.
        assert!(of(steps, Action::Detect)
            .iter()
            .all(|s| target(s) == "O1#0"));
        let grasps = of(steps, Action::Grasp);
        assert_eq!(grasps.len(), 1);
        assert_eq!(object_id(grasps[0]), "job1#1.box2");
        assert_eq!(target(grasps[0]), "M1#1");
        assert!(run
            .knowledge
            .contains_edge(&on("job1#1.box1", "job1#1.table")));
        assert!(planner.done(&run.knowledge));
    }

    #[test]
    fn teams_that_cannot_do_the_site_are_plan_errors() {
        let s = paper_scenario();
        let (m1, job3b) = (s.robot("M1").unwrap(), s.job("job3b").unwrap());
        // M alone reaches 3.
        let e = Planner::new(
            job3b,
            Team::solo(m1, Method::Passive),
            &site("job3b", 1, 8.0),
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "no member of the team can reach height 8 (its highest gripper reaches 3)"
        );
        // Nobody drives: O3 below, O1 above.
        let immobile = Team {
            agent: "O3".into(),
            mode: WorkingMode::Assembly,
            method: Method::Passive,
            members: vec![
                s.robot("O3").unwrap().clone(),
                s.robot("O1").unwrap().clone(),
            ],
            stack: vec!["O3".into(), "O1".into()],
        };
        let e = Planner::new(s.job("job1").unwrap(), immobile, &site("job1", 1, 1.0)).unwrap_err();
        assert_eq!(
            e,
            PlanError::CannotMeet {
                upper: "O1".into(),
                lower: "O3".into()
            }
        );
        assert!(e
            .to_string()
            .starts_with("two members without locomotion cannot meet"));
        // No heat sensor for Job 1.
        let e = Planner::new(
            s.job("job1").unwrap(),
            Team::solo(m1, Method::Passive),
            &site("job1", 1, 1.0),
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "no component of the team can detect as the job requires (perception level 3)"
        );
        // Two tables.
        let mut two = site("job2", 1, 1.0);
        let mut table = two.objects[1].clone();
        table.id = "job2#1.table2".into();
        two.objects.push(table);
        let e = Planner::new(
            s.job("job2").unwrap(),
            Team::solo(m1, Method::Passive),
            &two,
        )
        .unwrap_err();
        assert!(matches!(
            e,
            PlanError::SeveralObjects {
                kind: "table",
                count: 2,
                ..
            }
        ));
        // An infeasible decision has no team.
        let d = decide(Method::Passive, m1, &[], job3b, &DecideOptions::default());
        assert!(matches!(
            Team::from_decision(&d, &s.robots),
            Err(PlanError::Infeasible { .. })
        ));
    }

    #[test]
    fn a_failed_outcome_fails_the_lane_with_its_reason() {
        let s = paper_scenario();
        let (m2, job) = (s.robot("M2").unwrap(), s.job("job2").unwrap());
        let site = site("job2", 2, 2.0);
        let team = Team::solo(m2, Method::Passive);
        let mut planner = Planner::new(job, team.clone(), &site).unwrap();
        let mut world = World::new(&site, &[], &[(m2, [-6.0, 6.0])]);
        world.fail_grasp = Some("the box slipped".into());
        let run = run(&mut planner, &mut world, knowledge(&team, &site));
        let [LaneStep::Failed(reason)] = &run.ends[..] else {
            panic!("{:?}", run.ends)
        };
        assert!(reason.starts_with("M2 could not grasp"), "{reason}");
        assert!(reason.ends_with("the box slipped"), "{reason}");
        // The grasp was the last step; asking again gives the same failure.
        assert_eq!(run.steps.last().unwrap().action, Action::Grasp);
        assert_eq!(
            planner.next(0, &run.knowledge, &world.bodies),
            LaneStep::Failed(reason.clone())
        );
        assert!(!planner.done(&run.knowledge));
    }

    #[test]
    fn the_planner_reacts_to_what_the_team_already_knows() {
        let s = paper_scenario();
        let (m2, job) = (s.robot("M2").unwrap(), s.job("job2").unwrap());
        let site = site("job2", 2, 2.0);
        let team = Team::solo(m2, Method::Passive);
        let mut planner = Planner::new(job, team.clone(), &site).unwrap();
        let mut world = World::new(&site, &[], &[(m2, [-6.0, 6.0])]);
        // A member saw both boxes, and box1 is on the place already (the world agrees).
        let mut k = knowledge(&team, &site);
        world
            .on
            .insert("job2#1.box1".into(), Some("job2#1.place".into()));
        for b in ["job2#1.box1", "job2#1.box2"] {
            let seen = Edge::new(
                Relation::Observe,
                NodeKey::component("M2", 0),
                NodeKey::Object(b.into()),
            )
            .unwrap();
            k.observe("M2", Observation::PutEdge(seen)).unwrap();
        }
        k.observe(
            "M2",
            Observation::RemoveEdge(on("job2#1.box1", "job2#1.table")),
        )
        .unwrap();
        k.observe(
            "M2",
            Observation::PutEdge(on("job2#1.box1", "job2#1.place")),
        )
        .unwrap();
        let run = run(&mut planner, &mut world, k);
        assert_eq!(run.ends, [LaneStep::Finished]);
        // No look, one box.
        assert!(of(&run.steps, Action::Detect).is_empty());
        let grasps = of(&run.steps, Action::Grasp);
        assert_eq!(grasps.len(), 1);
        assert_eq!(object_id(grasps[0]), "job2#1.box2");
        assert!(planner.done(&run.knowledge));
    }

    #[test]
    fn observations_keep_heat_and_goal_follows_kinds() {
        let site = site("job5", 2, 8.0);
        let (b1, b2, table, place) = ("job5#1.box1", "job5#1.box2", "job5#1.table", "job5#1.place");
        let objects: BTreeMap<&str, &ObjectNode> =
            site.objects.iter().map(|o| (o.id.as_str(), o)).collect();
        let body = Body {
            robot: "L1".into(),
            pose: [0.0, 3.0, 0.0],
            base_height_units: 0.0,
            height_units: 5.0,
            battery_pct: 100.0,
            carried_by: None,
            holding: Vec::new(),
        };
        let seen = |id: &str, hot_known: bool, hot: bool| Seen {
            object: ObjectNode {
                id: id.into(),
                attributes: ObjectAttributes {
                    hot,
                    ..objects[id].attributes.clone()
                },
            },
            hot_known,
            on: Some(table.into()),
        };
        // A camera that cannot tell heat sees box2, which the team knows is hot: it stays hot.
        let step = Step {
            known_hot: BTreeSet::from([b2.to_string()]),
            ..bare(
                0,
                "L1",
                Command::Detect { component: 0 },
                Action::Detect,
                None,
                String::new(),
            )
        };
        let outcome = Outcome {
            robot: "L1".into(),
            action_id: 1,
            error: None,
            sim_time_s: 1.0,
            seen: vec![
                seen(b1, false, false),
                seen(b2, false, false),
                seen(table, false, false),
            ],
            body: body.clone(),
        };
        let obs = observations(&step, &outcome);
        let hot_of = |obs: &[Observation], id: &str| {
            obs.iter().find_map(|o| match o {
                Observation::PutNode(Node::Object(n)) if n.id == id => Some(n.attributes.hot),
                _ => None,
            })
        };
        assert_eq!(hot_of(&obs, b2), Some(true));
        assert_eq!(hot_of(&obs, b1), Some(false));
        let observe = Edge::new(
            Relation::Observe,
            NodeKey::component("L1", 0),
            NodeKey::Object(b1.into()),
        )
        .unwrap();
        assert!(obs.contains(&Observation::PutEdge(observe)));
        assert!(obs.contains(&Observation::PutEdge(on(b1, table))));
        // A heat sensor says box1 is not hot, box2 is.
        let outcome = Outcome {
            seen: vec![seen(b1, true, false), seen(b2, true, true)],
            ..outcome
        };
        let obs = observations(
            &Step {
                known_hot: BTreeSet::new(),
                ..step
            },
            &outcome,
        );
        assert_eq!(
            (hot_of(&obs, b1), hot_of(&obs, b2)),
            (Some(false), Some(true))
        );
        // A failed action changes nothing.
        let failed = Outcome {
            error: Some("dark".into()),
            ..outcome
        };
        assert!(observations(
            &bare(
                0,
                "L1",
                Command::Detect { component: 0 },
                Action::Detect,
                None,
                String::new()
            ),
            &failed
        )
        .is_empty());

        // G_goal by kinds: box2 hot stays on the table.
        let g = goal(&site_graph(&site), &BTreeSet::from([b2.to_string()]));
        let want: BTreeSet<Edge> = [
            on(b1, place),
            on(b2, table),
            on(table, "job5#1.ground"),
            on(place, "job5#1.ground"),
        ]
        .into();
        assert_eq!(g.relations, want);
        assert!(g.objects[b2].hot && !g.objects[b1].hot);
        let initial = site_graph(&site);
        assert!(!initial.completes(&g));
        assert_eq!(
            initial_observations(&site).len(),
            site.objects.len() + site.relations.len()
        );
    }
}
