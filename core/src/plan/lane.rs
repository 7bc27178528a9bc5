//! Lanes (module doc of [`super`], "Lanes"): the mobile units of a team, one per working
//! mode's partition, each with its control graph `W(G^R)` read from the team's shared robot
//! layer, its boxes, the gathering and detaching of a tower; and the checks that a lane can
//! move, detect as the job asks and grasp at the boxes' height.

use super::{PlanError, Roster, Step};
use crate::control::{Action, ActionRequest, Availability, ComponentRef, ControlGraph, Route};
use crate::odkg::{JobGraph, Odkg};
use crate::rules;
use crate::{Method, WorkingMode};
use capmesh_protocol::messages::robot_to_driver::Command;
use capmesh_protocol::{Component, Domain, JobSpec, RobotSpec};
use std::collections::{BTreeMap, BTreeSet, VecDeque};

/// One step of building a tower.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Gather {
    /// `mover` drives to `to`.
    Meet { mover: String, to: String },
    /// `robot` (with what stands on it) climbs onto `onto`.
    Assemble { robot: String, onto: String },
}

impl Gather {
    /// `step` is this gathering step.
    pub(super) fn is(&self, step: &Step) -> bool {
        match (self, &step.command) {
            (Gather::Meet { mover, .. }, Command::MoveTo { .. }) => *mover == step.robot,
            (Gather::Assemble { robot, onto }, Command::Assemble { onto: o }) => {
                *robot == step.robot && onto == o
            }
            _ => false,
        }
    }
}

/// Where a lane is in its work.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum State {
    Working,
    Finished,
    Failed(String),
}

/// One mobile unit of the team and what it has done so far.
#[derive(Debug, Clone)]
pub(super) struct Lane {
    /// Its robots, bottom to top; `members[0]` drives.
    pub(super) members: Vec<RobotSpec>,
    pub(super) graph: ControlGraph,
    /// Its components in the lane's frame (lifted in a tower) and whether usable, as the
    /// team's robot layer has them.
    pub(super) parts: BTreeMap<ComponentRef, (Component, bool)>,
    pub(super) boxes: Vec<String>,
    /// Where routes start when nothing observed the object yet.
    pub(super) source: ComponentRef,
    /// The grasp request (the job's manipulation requirement at the boxes' height).
    pub(super) grasp: Option<Component>,
    pub(super) gather: VecDeque<Gather>,
    pub(super) detach: VecDeque<String>,
    pub(super) state: State,
    /// Sensors that have detected since the lane last moved.
    pub(super) looked: BTreeSet<ComponentRef>,
    /// Where the current look is from (`None`: the table).
    pub(super) spot: Option<String>,
    /// Boxes the lane went to for a closer look.
    pub(super) sought: BTreeSet<String>,
    /// The lane's sensor that last saw each object.
    pub(super) last_observer: BTreeMap<String, ComponentRef>,
    pub(super) executed: usize,
    pub(super) budget: usize,
}

/// The lanes of each working mode (module doc of [`super`]): one tower lane for an
/// assembly, one lane per member otherwise. Graphs and parts are read from `knowledge`'s
/// robot layer, so a member it no longer has controls nothing.
pub(super) fn lanes_for(
    job: &JobSpec,
    roster: &Roster,
    knowledge: &Odkg,
    boxes: &[String],
) -> Result<Vec<Lane>, PlanError> {
    Ok(match roster.mode {
        WorkingMode::Assembly => vec![tower_lane(job, roster, knowledge, boxes)?],
        WorkingMode::Solo | WorkingMode::Partnership | WorkingMode::Subcontract => {
            member_lanes(job, roster, knowledge, boxes)
        }
    })
}

/// The one lane of an assembly: the whole tower, gathered top-down, taken apart top first.
fn tower_lane(
    job: &JobSpec,
    roster: &Roster,
    knowledge: &Odkg,
    boxes: &[String],
) -> Result<Lane, PlanError> {
    let ids: Vec<&str> = roster.members.iter().map(|m| m.id.as_str()).collect();
    Ok(Lane::new(
        roster.members.clone(),
        ControlGraph::from_odkg_members(knowledge, &ids, job, roster.method),
        parts_of(knowledge, &ids),
        boxes.to_vec(),
        gathering(&roster.members)?,
        detach_order(&roster.members),
    ))
}

/// One lane per member (solo, partnership, subcontract), each with a one-member graph (so
/// the cheapest path never leaves the robot) and its share of the boxes.
fn member_lanes(job: &JobSpec, roster: &Roster, knowledge: &Odkg, boxes: &[String]) -> Vec<Lane> {
    let n = roster.members.len();
    roster
        .members
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let ids = [m.id.as_str()];
            Lane::new(
                vec![m.clone()],
                ControlGraph::from_odkg_members(knowledge, &ids, job, roster.method),
                parts_of(knowledge, &ids),
                lane_boxes(boxes, i, n),
                VecDeque::new(),
                VecDeque::new(),
            )
        })
        .collect()
}

/// Box assignment of side-by-side lanes: split equally in the site's order, box `i` to lane
/// `i % n` (the agent's lane first).
fn lane_boxes(boxes: &[String], lane: usize, lanes: usize) -> Vec<String> {
    boxes.iter().skip(lane).step_by(lanes).cloned().collect()
}

/// The components of `members` in the team's robot layer, with whether each is usable.
fn parts_of(knowledge: &Odkg, members: &[&str]) -> BTreeMap<ComponentRef, (Component, bool)> {
    knowledge
        .components()
        .filter(|c| members.contains(&c.robot.as_str()))
        .map(|c| {
            (
                ComponentRef::component(&c.robot, c.index),
                (c.component.clone(), c.usable),
            )
        })
        .collect()
}

/// The gathering order of a tower (bottom to top), built top-down: for each joint from the
/// top, the upper sub-tower and the next lower member meet (the lower one drives if it can,
/// else the sub-tower's bottom), then the sub-tower's bottom climbs onto the lower member.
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

/// The detaching order of a tower: every member but the bottom, top first.
fn detach_order(stack: &[RobotSpec]) -> VecDeque<String> {
    stack.iter().skip(1).rev().map(|m| m.id.clone()).collect()
}

/// What a lane is checked against when the plan is made.
pub(super) struct Needs<'a> {
    pub(super) job: &'a JobSpec,
    pub(super) method: Method,
    /// The perception requests of a look.
    pub(super) perception: &'a [Option<Component>],
    pub(super) site: &'a JobGraph,
    /// The height of the place's top.
    pub(super) place_top_units: f64,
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
                parts
                    .iter()
                    .find(|(r, (c, _))| r.member == m.id && domain.is_none_or(|d| c.domain == d))
                    .map(|(r, _)| r.clone())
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

    /// The lane in words for errors: "the team" when it is the only one.
    pub(super) fn who(&self, lanes: usize, index: usize) -> String {
        if lanes == 1 {
            "the team".into()
        } else {
            format!("lane {index} ({})", self.ids())
        }
    }

    /// Its robots' ids, `+`-joined.
    pub(super) fn ids(&self) -> String {
        let ids: Vec<&str> = self.members.iter().map(|m| m.id.as_str()).collect();
        ids.join("+")
    }

    /// Checks that the lane can do its part (it can move, detect as the job asks, and a
    /// gripper reaches the boxes' height) and sets its grasp request.
    pub(super) fn check(&mut self, who: String, needs: &Needs<'_>) -> Result<(), PlanError> {
        if self.boxes.is_empty() && self.gather.is_empty() {
            return Ok(()); // nothing to do: finishes at once
        }
        self.check_moving(&who)?;
        self.check_looking(&who, needs)?;
        if self.boxes.is_empty() {
            return Ok(());
        }
        let height = self.work_height_units(needs);
        self.check_reach(&who, height)?;
        self.grasp = self.grasp_request(&who, needs, height)?;
        Ok(())
    }

    fn no_component(who: &str, action: Action, need: &Option<Component>, m: Method) -> PlanError {
        PlanError::NoComponent {
            who: who.to_string(),
            action: verb(action),
            need: need
                .as_ref()
                .map(|c| describe(c, m))
                .unwrap_or_else(|| "any".into()),
        }
    }

    /// A usable locomotion is routed to.
    fn check_moving(&self, who: &str) -> Result<(), PlanError> {
        let usable_move = self
            .graph
            .route(&self.source, Action::Move)
            .ok()
            .filter(|r| self.graph.availability(&r.target) != Some(Availability::Unavailable));
        match usable_move {
            Some(_) => Ok(()),
            None => Err(PlanError::CannotMove { who: who.into() }),
        }
    }

    /// Every perception request of a look is routed to.
    fn check_looking(&self, who: &str, needs: &Needs<'_>) -> Result<(), PlanError> {
        for need in needs.perception {
            let request = ActionRequest {
                action: Action::Detect,
                needs: need.clone(),
            };
            if self.graph.route(&self.source, request).is_err() {
                return Err(Self::no_component(who, Action::Detect, need, needs.method));
            }
        }
        Ok(())
    }

    /// The highest a gripper must reach for the lane's boxes: their heights and the place's
    /// top.
    fn work_height_units(&self, needs: &Needs<'_>) -> f64 {
        self.boxes
            .iter()
            .filter_map(|b| needs.site.objects.get(b))
            .map(|a| a.location[1])
            .fold(needs.place_top_units, f64::max)
    }

    /// How high a part of the lane reaches (0: no such part).
    fn reach_of(&self, r: &ComponentRef) -> f64 {
        self.parts
            .get(r)
            .map(|(c, _)| f64::from(c.position[1]))
            .unwrap_or(0.0)
    }

    /// Some usable gripper of the lane reaches `height`.
    fn check_reach(&self, who: &str, height: f64) -> Result<(), PlanError> {
        let reach = self
            .parts
            .iter()
            .filter(|(_, (c, usable))| *usable && c.domain == Domain::Manipulation)
            .map(|(r, _)| self.reach_of(r))
            .fold(0.0, f64::max);
        if !rules::gripper_reaches(reach, height) {
            return Err(PlanError::Unreachable {
                who: who.into(),
                height,
                reach,
            });
        }
        Ok(())
    }

    /// The grasp request: the job's highest manipulation requirement with its height raised
    /// to `height`, so the gripper that reaches is chosen; checked to be routed to (and,
    /// with no requirement, the cheapest gripper to reach).
    fn grasp_request(
        &self,
        who: &str,
        needs: &Needs<'_>,
        height: f64,
    ) -> Result<Option<Component>, PlanError> {
        let grasp = needs
            .job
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
        match self.graph.route(&self.source, request) {
            Err(_) => Err(Self::no_component(who, Action::Grasp, &grasp, needs.method)),
            Ok(r)
                if grasp.is_none() && !rules::gripper_reaches(self.reach_of(&r.target), height) =>
            {
                Err(PlanError::Unreachable {
                    who: who.into(),
                    height,
                    reach: self.reach_of(&r.target),
                })
            }
            Ok(_) => Ok(grasp),
        }
    }
}

/// A step with no object context.
pub(super) fn bare(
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
        phase: super::Phase::Work,
        object: None,
        support: None,
        known_hot: BTreeSet::new(),
        support_load: 0,
    }
}

/// An action in words.
pub(super) fn verb(action: Action) -> &'static str {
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

/// A requirement in words, by the method's strength (level or type).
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
