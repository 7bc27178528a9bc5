//! The team's policy ([`Planner`]): the lanes of the team, and for each lane, on request,
//! the next action from what the team knows and where the bodies are (module doc of
//! [`super`], "The policy of a lane").

use super::knowledge::{goal, hot_boxes, site_graph};
use super::lane::{bare, lanes_for, verb, Gather, Lane, Needs, State};
use super::view::View;
use super::{LaneStep, Phase, PlanError, Roster, Step, DOCK_REACH_UNITS, DOCK_WITHIN_UNITS};
use crate::control::{
    Action, ActionRequest, Availability, ComponentRef, ControlError, ControlGraph, Part, Route,
};
use crate::odkg::{JobGraph, Node, NodeKey, ObjectAttributes, ObjectKind, ObjectNode, Odkg};
use crate::rules::{self, is_heat_sensor, REACH_MARGIN_UNITS};
use capmesh_protocol::messages::driver_to_robot::{Body, Outcome};
use capmesh_protocol::messages::robot_to_driver::Command;
use capmesh_protocol::messages::to_robot::Site;
use capmesh_protocol::{Component, Domain, JobSpec};
use std::collections::{BTreeMap, BTreeSet};

/// The team's policy for one job: lanes, each asking for one action at a time.
#[derive(Debug, Clone)]
pub struct Planner {
    job: JobSpec,
    roster: Roster,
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
    /// Plans `job` for `team` at `site` (`G^job_initial`): makes the lanes of the working
    /// mode from the team's shared robot layer in `knowledge` (module doc; a member the
    /// layer no longer has controls nothing) and checks that each can move, detect as the
    /// job asks, and grasp at the boxes' height.
    pub fn new(
        job: &JobSpec,
        roster: Roster,
        site: &Site,
        knowledge: &Odkg,
    ) -> Result<Planner, PlanError> {
        check_members(&roster)?;
        let (table, place, boxes) = site_objects(site)?;
        let site_graph = site_graph(site);
        let (perception, heat) = perception_requests(job);
        let mut lanes = lanes_for(job, &roster, knowledge, &boxes)?;
        let needs = Needs {
            job,
            method: roster.method,
            perception: &perception,
            site: &site_graph,
            place_top_units: site_graph
                .objects
                .get(&place)
                .map(rules::top_units)
                .unwrap_or(0.0),
        };
        let n = lanes.len();
        for (index, lane) in lanes.iter_mut().enumerate() {
            let who = lane.who(n, index);
            lane.check(who, &needs)?;
        }
        Ok(Planner {
            job: job.clone(),
            roster,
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
    pub fn roster(&self) -> &Roster {
        &self.roster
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
    /// knowledge should hold at least [`initial_observations`](super::initial_observations) (objects it lacks are taken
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

    /// A meeting move of the gathering, routed in the mover's own graph (the tower does not
    /// exist yet; a mover the team's robot layer no longer has gets no route).
    fn meet(&self, li: usize, mover: &str, to: &str, target: &Body) -> Step {
        let in_layer = self.lanes[li].graph.has_member(mover);
        let route = self
            .roster
            .members
            .iter()
            .find(|m| in_layer && m.id == mover)
            .and_then(|spec| {
                let graph = ControlGraph::side_by_side(&[spec], &self.job, self.roster.method);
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
        self.roster
            .members
            .iter()
            .find(|m| m.id == at.member)
            .and_then(|m| m.model.components.get(index as usize).cloned())
    }
}

/// Every member acts once: the team is not empty and names no robot twice.
fn check_members(roster: &Roster) -> Result<(), PlanError> {
    if roster.members.is_empty() {
        return Err(PlanError::NoMembers);
    }
    let mut seen = BTreeSet::new();
    for m in &roster.members {
        if !seen.insert(m.id.as_str()) {
            return Err(PlanError::DuplicateMember(m.id.clone()));
        }
    }
    Ok(())
}

/// The site's one table, one place and its boxes (in the site's order).
fn site_objects(site: &Site) -> Result<(String, String, Vec<String>), PlanError> {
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
    Ok((table, place, of_kind(ObjectKind::Box)))
}

/// The perception requests of a look, one per perception requirement of the job, plain
/// sensors first and heat sensors last (`[None]`: any sensor), and whether the job needs
/// heat sensing.
fn perception_requests(job: &JobSpec) -> (Vec<Option<Component>>, bool) {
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
    (perception, job.requirements.iter().any(is_heat_sensor))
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
