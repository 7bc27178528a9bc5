//! Hardware control of a team (Sec. VI-A, Fig. 10): the weighted graph `W(G^R)` built from
//! the ODKG's robot layer, and the least-cost path (Dijkstra) from the component that
//! received new sensory data to the component that should act.
//!
//! `W(G^R)` has a node per member (agent and helpers), per component and per assemblable
//! member's ports, and these undirected edges, with costs in `[1, 2m]` (`m` = the number of
//! members, the robot nodes of the robot layer):
//! - member - component, from each control edge: **1** for a *free* component, **m** for a
//!   *redundant* one (not requested by the job), **2m** for one *not available* (not usable
//!   in the team: the locomotion of a member off the ground in a tower), whether requested
//!   or not;
//! - member - member, from each collaboration edge: **1**. Handing a command to a member
//!   costs as little as using a free component, so Fig. 10's "from A's perception to B's
//!   locomotion costs 3" is P-A (1) + A-B (1) + B-L (1), and a path only leaves a robot when
//!   that saves more than the hop. Every two members of a team have a collaboration edge
//!   ([`crate::odkg::tower_observations`]), so any member is one hop away;
//! - member - ports, for a member with ports: **1** when the member stands in a tower (the
//!   team is built on its ports), **m** otherwise (nothing asked for them).
//!
//! **Requested** (the rule that makes a component free): the component meets some
//! requirement of the job, by the method the team was matched with: the same domain,
//! a position no lower on any axis (in the team's frame, so a tower's lifted gripper can
//! meet a height its base cannot), and a level no lower (Method 1, [`Method::Passive`]) or
//! the same type (Method 2, [`Method::Active`]). These are the components a verification of
//! the team could use for the job.
//!
//! **Action sets** (`A = {a_1, a_2, ...}` per capability node): perception {detect,
//! observe}, manipulation {grasp, release}, locomotion {move}; the ports of an assemblable
//! member {assemble, detach} (ports are not among a robot's components, so they get a node
//! of their own). An [`ActionRequest`] may also name the requirement the acting component
//! must meet (Job 5's heat detection needs the type-3 sensor, not any camera).
//!
//! **Choice**: the cheapest path from the source to any component with the action (and
//! meeting the request). Ties go to the component whose own edge costs less (a free
//! component before a redundant one), then to the lower member id, then to the lower part.

use crate::odkg::{Node, NodeKey, Odkg, Relation};
use crate::{odkg, Method};
use capmesh_protocol::{Component, Domain, JobSpec, RobotSpec};
use nalgebra::DMatrix;
use petgraph::algo::{astar, dijkstra};
use petgraph::stable_graph::{NodeIndex, StableUnGraph};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;

/// The cost of a collaboration edge (member to member).
pub const COLLABORATION_COST: u32 = 1;

/// What a component can be told to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Action {
    /// Perception: find something (e.g. the hot box).
    Detect,
    /// Perception: keep watching an object.
    Observe,
    /// Manipulation: take hold of an object.
    Grasp,
    /// Manipulation: let it go.
    Release,
    /// Locomotion: move (the robot, or the whole tower).
    Move,
    /// Ports: join another robot.
    Assemble,
    /// Ports: leave the tower.
    Detach,
}

impl Action {
    /// The action set of a component of `domain`.
    pub fn set_of(domain: Domain) -> &'static [Action] {
        match domain {
            Domain::Perception => &[Action::Detect, Action::Observe],
            Domain::Manipulation => &[Action::Grasp, Action::Release],
            Domain::Locomotion => &[Action::Move],
        }
    }

    /// The action set of an assemblable member's ports.
    pub const PORTS: &'static [Action] = &[Action::Assemble, Action::Detach];
}

/// A part of a member that can act.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Part {
    /// The component at this index of the member's `model.components`.
    Component(u32),
    /// The member's assembly ports.
    Ports,
}

/// A member's part: what a command goes to.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct ComponentRef {
    /// The member's robot id.
    pub member: String,
    /// Which of its parts.
    pub part: Part,
}

impl ComponentRef {
    /// Component `index` of `member`.
    pub fn component(member: &str, index: u32) -> Self {
        Self {
            member: member.into(),
            part: Part::Component(index),
        }
    }

    /// The ports of `member`.
    pub fn ports(member: &str) -> Self {
        Self {
            member: member.into(),
            part: Part::Ports,
        }
    }
}

impl fmt::Display for ComponentRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.part {
            Part::Component(i) => write!(f, "{}#{i}", self.member),
            Part::Ports => write!(f, "{}#ports", self.member),
        }
    }
}

/// How freely the team may use a part: the cost of its edge to its member.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Availability {
    /// Requested by the job and usable: cost 1.
    Free,
    /// Not requested: cost `m`.
    Redundant,
    /// Not usable in the team: cost `2m`.
    Unavailable,
}

impl Availability {
    /// The edge cost for a team of `m` members.
    pub fn cost(self, m: u32) -> u32 {
        match self {
            Availability::Free => 1,
            Availability::Redundant => m,
            Availability::Unavailable => 2 * m,
        }
    }
}

/// A node of `W(G^R)`.
#[derive(Debug, Clone, PartialEq)]
pub enum WNode {
    /// A member.
    Member(String),
    /// A member's part with what it can do.
    Part {
        /// Which part.
        at: ComponentRef,
        /// The component (`None` for ports).
        component: Option<Component>,
        /// Its action set.
        actions: &'static [Action],
        /// Its edge's cost class.
        availability: Availability,
    },
}

impl fmt::Display for WNode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WNode::Member(id) => f.write_str(id),
            WNode::Part { at, .. } => at.fmt(f),
        }
    }
}

/// An action to take, and optionally the requirement the acting component must meet.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionRequest {
    /// The action `a_i`.
    pub action: Action,
    /// The acting component must meet this (by the team's method), e.g. Job 5's type-3
    /// perception for heat detection.
    pub needs: Option<Component>,
}

impl From<Action> for ActionRequest {
    fn from(action: Action) -> Self {
        Self {
            action,
            needs: None,
        }
    }
}

/// The result of a least-cost path search.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// The part that acts.
    pub target: ComponentRef,
    /// The path's cost.
    pub cost: u32,
    /// The path, source first (members and parts, as [`WNode`]'s `Display` names them).
    pub path: Vec<String>,
}

/// Why no part can act.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ControlError {
    /// The source is not a part of the team.
    #[error("{0} is not a part of the team")]
    UnknownSource(ComponentRef),
    /// No reachable part has the action (and meets the request).
    #[error("no component of the team can {0:?} as requested")]
    NoComponent(Action),
}

/// `C` meets requirement `r` by `method` (the requested rule of the module doc).
pub fn meets(c: &Component, r: &Component, method: Method) -> bool {
    c.domain == r.domain
        && c.position.iter().zip(&r.position).all(|(a, b)| a >= b)
        && match method {
            Method::Passive => c.level >= r.level,
            Method::Active => c.kind == r.kind,
        }
}

/// `W(G^R)`: the team's robot layer with costs.
#[derive(Debug, Clone)]
pub struct ControlGraph {
    graph: StableUnGraph<WNode, u32>,
    parts: BTreeMap<ComponentRef, NodeIndex>,
    members: BTreeMap<String, NodeIndex>,
    method: Method,
    m: u32,
}

impl ControlGraph {
    /// Builds `W(G^R)` from the ODKG's robot layer for `job`, matched by `method`.
    pub fn from_odkg(odkg: &Odkg, job: &JobSpec, method: Method) -> Self {
        Self::build(odkg, |_| true, job, method)
    }

    /// `W(G^R)` of some members of the ODKG's robot layer (one lane of a team): their nodes,
    /// their parts and the collaboration edges among them; `m` counts the members the layer
    /// has. A member the layer does not have (dropped after a loss) controls nothing.
    pub fn from_odkg_members(odkg: &Odkg, members: &[&str], job: &JobSpec, method: Method) -> Self {
        Self::build(odkg, |id| members.contains(&id), job, method)
    }

    fn build(odkg: &Odkg, keep: impl Fn(&str) -> bool, job: &JobSpec, method: Method) -> Self {
        let mut w = ControlGraph {
            graph: StableUnGraph::default(),
            parts: BTreeMap::new(),
            members: BTreeMap::new(),
            method,
            m: odkg.robots().filter(|r| keep(&r.id)).count() as u32,
        };
        let m = w.m;
        for r in odkg.robots().filter(|r| keep(&r.id)) {
            let i = w.graph.add_node(WNode::Member(r.id.clone()));
            w.members.insert(r.id.clone(), i);
            if r.ports > 0 {
                let availability = if r.tower_position.is_some() {
                    Availability::Free
                } else {
                    Availability::Redundant
                };
                w.add_part(
                    i,
                    WNode::Part {
                        at: ComponentRef::ports(&r.id),
                        component: None,
                        actions: Action::PORTS,
                        availability,
                    },
                    m,
                );
            }
        }
        for e in odkg.edges() {
            match (e.relation, &e.from, &e.to) {
                (Relation::Control, NodeKey::Robot(r), to) => {
                    let (Some(&member), Some(Node::Component(c))) =
                        (w.members.get(r), odkg.node(to))
                    else {
                        continue;
                    };
                    let requested = job
                        .requirements
                        .iter()
                        .any(|req| meets(&c.component, req, method));
                    let availability = match (c.usable, requested) {
                        (false, _) => Availability::Unavailable,
                        (true, true) => Availability::Free,
                        (true, false) => Availability::Redundant,
                    };
                    w.add_part(
                        member,
                        WNode::Part {
                            at: ComponentRef::component(r, c.index),
                            component: Some(c.component.clone()),
                            actions: Action::set_of(c.component.domain),
                            availability,
                        },
                        m,
                    );
                }
                (Relation::Collaboration, NodeKey::Robot(a), NodeKey::Robot(b)) => {
                    if let (Some(&a), Some(&b)) = (w.members.get(a), w.members.get(b)) {
                        w.graph.add_edge(a, b, COLLABORATION_COST);
                    }
                }
                _ => {}
            }
        }
        w
    }

    /// `W(G^R)` of a tower (bottom to top), through its ODKG robot layer.
    pub fn tower(tower: &[&RobotSpec], job: &JobSpec, method: Method) -> Self {
        Self::from_observations(odkg::tower_observations(tower), job, method)
    }

    /// `W(G^R)` of members standing on their own (solo, partnership, subcontract).
    pub fn side_by_side(members: &[&RobotSpec], job: &JobSpec, method: Method) -> Self {
        Self::from_observations(odkg::side_by_side_observations(members), job, method)
    }

    fn from_observations(
        observations: Vec<odkg::Observation>,
        job: &JobSpec,
        method: Method,
    ) -> Self {
        let mut g = Odkg::new();
        g.observe_all("team", observations)
            .expect("team observations are well formed");
        Self::from_odkg(&g, job, method)
    }

    fn add_part(&mut self, member: NodeIndex, node: WNode, m: u32) {
        let WNode::Part {
            at, availability, ..
        } = &node
        else {
            return;
        };
        let (at, cost) = (at.clone(), availability.cost(m));
        let i = self.graph.add_node(node);
        self.graph.add_edge(member, i, cost);
        self.parts.insert(at, i);
    }

    /// `m`, the number of members.
    pub fn members(&self) -> u32 {
        self.m
    }

    /// `member` is in the graph (its robot node is in the robot layer it was built from).
    pub fn has_member(&self, member: &str) -> bool {
        self.members.contains_key(member)
    }

    /// The cost of a part's edge to its member.
    pub fn part_cost(&self, part: &ComponentRef) -> Option<u32> {
        match &self.graph[*self.parts.get(part)?] {
            WNode::Part { availability, .. } => Some(availability.cost(self.m)),
            WNode::Member(_) => None,
        }
    }

    /// The cost class of a part.
    pub fn availability(&self, part: &ComponentRef) -> Option<Availability> {
        match &self.graph[*self.parts.get(part)?] {
            WNode::Part { availability, .. } => Some(*availability),
            WNode::Member(_) => None,
        }
    }

    /// `W(G^R)` as the paper's weighted adjacency matrix (0: no edge), nodes named as in
    /// [`Route::path`]: members in id order, then parts in order.
    pub fn matrix(&self) -> (Vec<String>, DMatrix<u32>) {
        let order: Vec<NodeIndex> = self
            .members
            .values()
            .chain(self.parts.values())
            .copied()
            .collect();
        let names = order.iter().map(|&i| self.graph[i].to_string()).collect();
        let at: BTreeMap<NodeIndex, usize> =
            order.iter().enumerate().map(|(k, &i)| (i, k)).collect();
        let mut w = DMatrix::zeros(order.len(), order.len());
        for e in self.graph.edge_indices() {
            let (a, b) = self.graph.edge_endpoints(e).expect("edge exists");
            let (a, b) = (at[&a], at[&b]);
            w[(a, b)] = self.graph[e];
            w[(b, a)] = self.graph[e];
        }
        (names, w)
    }

    /// The least path cost from `source` to every part that has `action` and meets the
    /// request (Dijkstra).
    pub fn costs(
        &self,
        source: &ComponentRef,
        request: &ActionRequest,
    ) -> Result<BTreeMap<ComponentRef, u32>, ControlError> {
        let &start = self
            .parts
            .get(source)
            .ok_or_else(|| ControlError::UnknownSource(source.clone()))?;
        let scores = dijkstra(&self.graph, start, None, |e| *e.weight());
        Ok(self
            .parts
            .iter()
            .filter(|(_, &i)| self.can(i, request))
            .filter_map(|(p, i)| scores.get(i).map(|&c| (p.clone(), c)))
            .collect())
    }

    fn can(&self, i: NodeIndex, request: &ActionRequest) -> bool {
        let WNode::Part {
            component, actions, ..
        } = &self.graph[i]
        else {
            return false;
        };
        actions.contains(&request.action)
            && match (&request.needs, component) {
                (None, _) => true,
                (Some(need), Some(c)) => meets(c, need, self.method),
                (Some(_), None) => false,
            }
    }

    /// The part that should act on `request` when `source` received the observation: the
    /// least-cost path (module doc for ties).
    pub fn route(
        &self,
        source: &ComponentRef,
        request: impl Into<ActionRequest>,
    ) -> Result<Route, ControlError> {
        let request = request.into();
        let costs = self.costs(source, &request)?;
        let (target, cost) = costs
            .into_iter()
            .min_by_key(|(p, c)| (*c, self.part_cost(p), p.clone()))
            .ok_or(ControlError::NoComponent(request.action))?;
        let (start, goal) = (self.parts[source], self.parts[&target]);
        let (_, path) = astar(&self.graph, start, |n| n == goal, |e| *e.weight(), |_| 0)
            .expect("dijkstra reached it");
        Ok(Route {
            target,
            cost,
            path: path.iter().map(|&i| self.graph[i].to_string()).collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::tests::paper_scenario;
    use crate::WorkingMode;
    use crate::{decide, DecideOptions};
    use capmesh_protocol::RobotModel;

    fn component(domain: Domain, level: u32, y: u32) -> Component {
        Component {
            domain,
            level,
            kind: 1,
            count: 1,
            position: [1, y, 1],
        }
    }

    /// A worker of Fig. 10: one perception, one manipulation, one locomotion component
    /// (indices 0, 1, 2), 3 units tall, 2 ports.
    fn worker(id: &str, camera_level: u32) -> RobotSpec {
        RobotSpec {
            id: id.into(),
            battery_pct: 100.0,
            model: RobotModel {
                name: "worker".into(),
                height_units: 3,
                ports: 2,
                collaborability_level: 1,
                collaborability_types: vec![1],
                speed_units_per_s: 1.0,
                components: vec![
                    component(Domain::Perception, camera_level, 3),
                    component(Domain::Manipulation, 1, 3),
                    component(Domain::Locomotion, 1, 1),
                ],
            },
        }
    }

    const P: u32 = 0;
    const M: u32 = 1;
    const L: u32 = 2;

    fn c(member: &str, index: u32) -> ComponentRef {
        ComponentRef::component(member, index)
    }

    /// Hardware control is a path in the team's shared robot layer: once a member is removed
    /// from it (after a loss), no route reaches or passes its hardware.
    #[test]
    fn a_member_removed_from_the_robot_layer_controls_nothing() {
        let (a, b, cc) = (worker("A", 1), worker("B", 1), worker("C", 1));
        let job = JobSpec {
            id: "lost".into(),
            description: String::new(),
            levels: Default::default(),
            requirements: vec![
                component(Domain::Perception, 1, 1),
                component(Domain::Manipulation, 1, 1),
                component(Domain::Locomotion, 1, 1),
            ],
            task: None,
        };
        let mut odkg = Odkg::new();
        odkg.observe_all("A", odkg::side_by_side_observations(&[&a, &b, &cc]))
            .unwrap();
        let before = ControlGraph::from_odkg(&odkg, &job, Method::Passive);
        assert!(before.has_member("B"));
        // B is lost: its component nodes and its robot node leave the shared layer.
        for i in [P, M, L] {
            odkg.observe(
                "A",
                odkg::Observation::RemoveNode(NodeKey::component("B", i)),
            )
            .unwrap();
        }
        odkg.observe(
            "A",
            odkg::Observation::RemoveNode(NodeKey::Robot("B".into())),
        )
        .unwrap();
        let w = ControlGraph::from_odkg(&odkg, &job, Method::Passive);
        assert!(!w.has_member("B"));
        assert_eq!(w.members(), 2);
        assert_eq!(w.part_cost(&c("B", M)), None);
        assert!(w.route(&c("B", P), Action::Move).is_err());
        for source in [c("A", P), c("C", P)] {
            for action in [Action::Detect, Action::Grasp, Action::Release, Action::Move] {
                let route = w.route(&source, action).unwrap();
                assert_ne!(route.target.member, "B", "{route:?}");
                assert!(route.path.iter().all(|p| !p.starts_with('B')), "{route:?}");
            }
        }
        // A lane's graph of the lost member alone is empty.
        let lane = ControlGraph::from_odkg_members(&odkg, &["B"], &job, Method::Passive);
        assert_eq!(lane.members(), 0);
        assert!(lane.route(&c("B", P), Action::Move).is_err());
    }

    /// Fig. 10 as capmesh builds it: workers A, B and C in a tower, B on the ground, A on B,
    /// C on top (m = 3). The job asks for a camera (any), a gripper at 9 units (only C's,
    /// on top, reaches: 3 + 3 + 3) and wheels. So the edges are
    /// - green (1): the three cameras, C's gripper, B's wheels, the collaboration edges;
    /// - black (m = 3): A's and B's grippers (too low: redundant);
    /// - red (2m = 6): A's and C's wheels (off the ground).
    ///
    /// A's camera gets new data and a move is in request: B's wheels at 3 is the cheapest.
    #[test]
    fn fig_10_from_a_s_perception_to_b_s_locomotion_costs_3() {
        let (a, b, cc) = (worker("A", 1), worker("B", 1), worker("C", 1));
        let job = JobSpec {
            id: "fig10".into(),
            description: String::new(),
            levels: Default::default(),
            requirements: vec![
                component(Domain::Perception, 1, 1),
                component(Domain::Manipulation, 1, 9),
                component(Domain::Locomotion, 1, 1),
            ],
            task: None,
        };
        let w = ControlGraph::tower(&[&b, &a, &cc], &job, Method::Passive);
        assert_eq!(w.members(), 3);
        let cost = |r: &str, i| w.part_cost(&c(r, i)).unwrap();
        assert_eq!([cost("A", P), cost("B", P), cost("C", P)], [1, 1, 1]);
        assert_eq!([cost("A", M), cost("B", M), cost("C", M)], [3, 3, 1]);
        assert_eq!([cost("A", L), cost("B", L), cost("C", L)], [6, 1, 6]);
        assert_eq!(w.part_cost(&ComponentRef::ports("A")), Some(1));

        let route = w.route(&c("A", P), Action::Move).unwrap();
        assert_eq!(route.target, c("B", L));
        assert_eq!(route.cost, 3);
        assert_eq!(route.path, ["A#0", "A", "B", "B#2"]);
        // The cheapest of every locomotion: A's own costs 1 + 6, C's 1 + 1 + 6.
        let all = w.costs(&c("A", P), &Action::Move.into()).unwrap();
        assert_eq!(
            all,
            BTreeMap::from([(c("A", L), 7), (c("B", L), 3), (c("C", L), 8)])
        );
        // Grasping goes to the one gripper that reaches, over a collaboration edge.
        let grasp = w.route(&c("A", P), Action::Grasp).unwrap();
        assert_eq!((grasp.target, grasp.cost), (c("C", M), 3));

        // W as a matrix: symmetric, every cost in [1, 2m].
        let (names, matrix) = w.matrix();
        assert_eq!(&names[..3], ["A", "B", "C"]);
        assert_eq!(matrix, matrix.transpose());
        assert!(matrix.iter().all(|&x| x == 0 || (1..=6).contains(&x)));
        // 3 collaboration + 9 component + 3 ports edges.
        assert_eq!(matrix.iter().filter(|&&x| x > 0).count(), 2 * 15);
    }

    /// Job 2 to M2 with M1 near: a partnership (both on the ground, m = 2, everything
    /// requested). A move decided on M2's camera stays inside M2: cost 2.
    #[test]
    fn partnership_keeps_the_cheapest_path_inside_one_robot() {
        let s = paper_scenario();
        let (m2, m1) = (s.robot("M2").unwrap(), s.robot("M1").unwrap());
        let job = s.job("job2").unwrap();
        let d = decide(Method::Passive, m2, &[m1], job, &DecideOptions::default());
        assert_eq!(d.mode, Some(WorkingMode::Partnership));
        assert_eq!(d.helpers, ["M1"]);

        let w = ControlGraph::side_by_side(&[m2, m1], job, Method::Passive);
        assert_eq!(w.members(), 2);
        let route = w.route(&c("M2", 0), Action::Move).unwrap();
        assert_eq!((route.target.clone(), route.cost), (c("M2", 2), 2));
        assert_eq!(route.path, ["M2#0", "M2", "M2#2"]);
        let grasp = w.route(&c("M1", 0), Action::Grasp).unwrap();
        assert_eq!((grasp.target, grasp.cost), (c("M1", 1), 2));
        // The partner's wheels cost one hop more.
        let all = w.costs(&c("M2", 0), &Action::Move.into()).unwrap();
        assert_eq!(all[&c("M1", 2)], 3);
        // Not assembled: the ports are redundant (m).
        assert_eq!(w.part_cost(&ComponentRef::ports("M2")), Some(2));
    }

    /// Job 3(b) to L1 with M1 near (Method 1): the tower L1 + M1. The box is at 8 units:
    /// M1's gripper (lifted to 8) is requested, L1's (at 5) is redundant; M1's wheels are off
    /// the ground. Grasp uses M1's gripper, move uses L1's wheels.
    #[test]
    fn job_3b_grasps_with_m_and_moves_with_l() {
        let s = paper_scenario();
        let (l1, m1) = (s.robot("L1").unwrap(), s.robot("M1").unwrap());
        let job = s.job("job3b").unwrap();
        let d = decide(Method::Passive, l1, &[m1], job, &DecideOptions::default());
        assert_eq!(d.mode, Some(WorkingMode::Assembly));
        assert_eq!(d.stack, ["L1", "M1"]);
        let tower: Vec<&RobotSpec> = d.stack.iter().map(|id| s.robot(id).unwrap()).collect();

        let w = ControlGraph::tower(&tower, job, Method::Passive);
        assert_eq!(w.availability(&c("M1", 1)), Some(Availability::Free));
        assert_eq!(w.availability(&c("L1", 1)), Some(Availability::Redundant));
        assert_eq!(w.part_cost(&c("M1", 2)), Some(4)); // 2m
        assert_eq!(w.part_cost(&c("L1", 2)), Some(1));

        // M1's camera, at the box's height, sees it.
        let grasp = w.route(&c("M1", 0), Action::Grasp).unwrap();
        assert_eq!((grasp.target, grasp.cost), (c("M1", 1), 2));
        let go = w.route(&c("M1", 0), Action::Move).unwrap();
        assert_eq!((go.target, go.cost), (c("L1", 2), 3));
        assert_eq!(go.path, ["M1#0", "M1", "L1", "L1#2"]);
        // From L1's camera both grippers cost 3 (M1's: 1 + 1 + 1, L1's redundant: 1 + 2):
        // the tie goes to the free one.
        let grasp = w.route(&c("L1", 0), Action::Grasp).unwrap();
        assert_eq!((grasp.target, grasp.cost), (c("M1", 1), 3));
        let go = w.route(&c("L1", 0), Action::Move).unwrap();
        assert_eq!((go.target, go.cost), (c("L1", 2), 2));
    }

    /// Job 5 to L1 with M1 and O1 near (Method 2): the tower L1 + M1 + O1 (m = 3). Heat
    /// detection goes to O1's type-3 sensor, the grasp to M1's gripper (at 8), the move to
    /// L1's wheels.
    #[test]
    fn job_5_heat_from_o1_gripper_of_m1_wheels_of_l1() {
        let s = paper_scenario();
        let (l1, m1, o1) = (
            s.robot("L1").unwrap(),
            s.robot("M1").unwrap(),
            s.robot("O1").unwrap(),
        );
        let job = s.job("job5").unwrap();
        let d = decide(
            Method::Active,
            l1,
            &[m1, o1],
            job,
            &DecideOptions::default(),
        );
        assert_eq!(d.mode, Some(WorkingMode::Assembly));
        assert_eq!(d.stack, ["L1", "M1", "O1"]);
        let tower: Vec<&RobotSpec> = d.stack.iter().map(|id| s.robot(id).unwrap()).collect();

        let w = ControlGraph::tower(&tower, job, Method::Active);
        assert_eq!(w.members(), 3);
        assert_eq!(w.part_cost(&c("M1", 2)), Some(6));
        assert_eq!(w.part_cost(&c("L1", 1)), Some(3)); // L1's gripper at 5: redundant

        // L1's camera sees two boxes; which is hot needs the type-3 sensor of the job.
        let heat = job
            .requirements
            .iter()
            .find(|r| r.domain == Domain::Perception && r.kind == 3)
            .unwrap()
            .clone();
        let detect = ActionRequest {
            action: Action::Detect,
            needs: Some(heat),
        };
        let found = w.route(&c("L1", 0), detect).unwrap();
        assert_eq!((found.target, found.cost), (c("O1", 0), 3));
        assert_eq!(found.path, ["L1#0", "L1", "O1", "O1#0"]);
        // Any camera would do for a plain detection: L1's own (cost 0).
        let plain = w.route(&c("L1", 0), Action::Detect).unwrap();
        assert_eq!((plain.target, plain.cost), (c("L1", 0), 0));

        // O1 found the safe box: grasp with M1's gripper, move with L1's wheels.
        let grasp = w.route(&c("O1", 0), Action::Grasp).unwrap();
        assert_eq!((grasp.target, grasp.cost), (c("M1", 1), 3));
        let go = w.route(&c("O1", 0), Action::Move).unwrap();
        assert_eq!((go.target, go.cost), (c("L1", 2), 3));
    }

    #[test]
    fn ports_assemble_and_missing_actions_are_errors() {
        let s = paper_scenario();
        let job = s.job("job2").unwrap();
        let (b1, o1) = (s.robot("B1").unwrap(), s.robot("O1").unwrap());
        // A non-assemblable robot has no ports to assemble with.
        let w = ControlGraph::side_by_side(&[b1], job, Method::Passive);
        assert_eq!(
            w.route(&c("B1", 0), Action::Assemble),
            Err(ControlError::NoComponent(Action::Assemble))
        );
        // O1 alone can detach itself, but nothing can move it.
        let w = ControlGraph::tower(&[o1], job, Method::Passive);
        let detach = w.route(&c("O1", 0), Action::Detach).unwrap();
        assert_eq!((detach.target, detach.cost), (ComponentRef::ports("O1"), 2));
        assert_eq!(
            w.route(&c("O1", 0), Action::Move),
            Err(ControlError::NoComponent(Action::Move))
        );
        assert_eq!(
            w.route(&c("O1", 7), Action::Move),
            Err(ControlError::UnknownSource(c("O1", 7)))
        );
    }

    #[test]
    fn requested_follows_the_method() {
        let need = Component {
            domain: Domain::Perception,
            level: 1,
            kind: 1,
            count: 1,
            position: [1, 1, 1],
        };
        let heat = Component {
            level: 3,
            kind: 3,
            ..need.clone()
        };
        // A level-3 heat sensor does a level-1 job (Method 1) but is not a type-1 camera.
        assert!(meets(&heat, &need, Method::Passive));
        assert!(!meets(&heat, &need, Method::Active));
        assert!(!meets(&need, &heat, Method::Passive));
        let low = Component {
            position: [1, 5, 1],
            ..need.clone()
        };
        let high = Component {
            position: [1, 8, 1],
            ..need.clone()
        };
        assert!(!meets(&low, &high, Method::Active));
        assert!(meets(&high, &low, Method::Active));
    }
}
