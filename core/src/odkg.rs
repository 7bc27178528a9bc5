//! The ontological dynamic knowledge graph, ODKG (Sec. III, Fig. 4): what a team knows about
//! itself and about its job, kept the same on every member by sharing updates.
//!
//! Two layers in one petgraph [`StableDiGraph`] (indices survive deletions):
//! - the **robot layer** `G^R`: robot nodes (agent and helpers: the team's members) and their
//!   component nodes (the paper's attribute nodes); *collaboration* edges between robots
//!   (undirected meaning: stored once, endpoints sorted) and *control* edges robot ->
//!   component;
//! - the **job layer** `G^job`: the job's objects (box, table, place, ground, ...) with their
//!   attributes (size, weight, location, hot) and the *interaction* relations between them:
//!   `on`, `in` (kinematic, directed: `a on b`) and `in-contact` (undirected);
//! - **cross-layer** interactions from a component to an object: *observe* (non-physical,
//!   perception) and *in-contact* (physical, e.g. a gripper holding a box).
//!
//! Attributes are node data, not nodes of their own (the paper's `has_attribute` relation is
//! the node's weight), so the job layer's Laplacian is over objects only.
//!
//! **Updates** ([`Update`]: a [`Stamp`] and an [`Observation`]) create, update and delete nodes
//! and edges (Sec. III-B, "updated, created, and deleted based on the present
//! observation/interaction"). They are plain serde data without self-describing features, so
//! they travel in bincode. Every node key and every edge is a last-writer-wins register: an
//! update takes effect only if its stamp is higher than the one the register holds (a
//! removal leaves a tombstone with its stamp). So applying an update twice changes nothing,
//! and members that apply the same set of updates in any order end with the same graph
//! ([`Odkg::canonical`]). At equal stamps a removal beats a put, and of two puts the larger
//! value (a fixed total order) wins, so even a reused stamp cannot split the team.
//! Stamps come from a Lamport clock ([`Odkg::observe`]): one more than the highest seen.
//! An edge is in the graph while its register holds it and both of its nodes exist: removing
//! a node hides its edges, and putting the node back (with a later stamp) shows them again.
//! Edges are checked on their keys alone (kinds of endpoint), never against the graph, so
//! whether an update is accepted never depends on the order of arrival.
//!
//! **Job completion** (Sec. III-B): the job is done when the job layer is connected (the
//! second smallest eigenvalue of `L(G^job) = D - A`, eq. 1, is above
//! [`CONNECTIVITY_EPSILON`]) and its kinematic relations (`on`, `in`) are those of
//! `G^job_goal` ([`JobGraph::status`]). A box being carried has no relation to other objects
//! (only the gripper's cross-layer `in-contact`), so the job layer is disconnected while a
//! job is in progress, as the paper says.

use crate::tower::tower_components;
pub use capmesh_protocol::graph::{
    ComponentNode, Edge, Layer, Node, NodeKey, ObjectAttributes, ObjectKind, ObjectNode,
    Observation, OdkgError, Relation, RobotNode, Stamp, Update,
};
use capmesh_protocol::{Component, RobotSpec};
use nalgebra::{DMatrix, SymmetricEigen};
use petgraph::stable_graph::{NodeIndex, StableDiGraph};
use petgraph::visit::{EdgeRef, IntoEdgeReferences};
use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::collections::{BTreeMap, BTreeSet};

/// A last-writer-wins register: the stamp of the last accepted write and its value
/// (`None`: removed).
#[derive(Debug, Clone, PartialEq)]
struct Register<T> {
    stamp: Stamp,
    value: Option<T>,
}

/// Whether a write of `new` (with `stamp`) replaces `old`.
fn wins<T>(
    stamp: &Stamp,
    new: &Option<T>,
    old: Option<&Register<T>>,
    cmp: impl Fn(&T, &T) -> Ordering,
) -> bool {
    let Some(old) = old else { return true };
    match stamp.cmp(&old.stamp) {
        Ordering::Greater => true,
        Ordering::Less => false,
        // Same stamp: a removal beats a put; of two puts the larger value wins.
        Ordering::Equal => match (new, &old.value) {
            (None, old) => old.is_some(),
            (Some(_), None) => false,
            (Some(a), Some(b)) => cmp(a, b) == Ordering::Greater,
        },
    }
}

/// A total order on node data (for equal-stamp ties only).
fn cmp_nodes(a: &Node, b: &Node) -> Ordering {
    fn floats(a: &[f64], b: &[f64]) -> Ordering {
        a.iter()
            .zip(b)
            .map(|(x, y)| x.total_cmp(y))
            .find(|o| o.is_ne())
            .unwrap_or(Ordering::Equal)
    }
    fn component(c: &Component) -> (capmesh_protocol::Domain, u32, u32, [u32; 3], u32) {
        (c.domain, c.level, c.kind, c.position, c.count)
    }
    match (a, b) {
        (Node::Robot(a), Node::Robot(b)) => {
            (&a.model, a.ports, a.tower_position).cmp(&(&b.model, b.ports, b.tower_position))
        }
        (Node::Component(a), Node::Component(b)) => {
            (component(&a.component), a.usable).cmp(&(component(&b.component), b.usable))
        }
        (Node::Object(a), Node::Object(b)) => {
            let (a, b) = (&a.attributes, &b.attributes);
            a.kind
                .cmp(&b.kind)
                .then_with(|| floats(&a.size, &b.size))
                .then_with(|| a.weight.total_cmp(&b.weight))
                .then_with(|| floats(&a.location, &b.location))
                .then(a.hot.cmp(&b.hot))
        }
        // Different kinds never share a key.
        _ => Ordering::Equal,
    }
}

/// The ODKG of one member.
#[derive(Debug, Clone, Default)]
pub struct Odkg {
    graph: StableDiGraph<Node, Relation>,
    index: BTreeMap<NodeKey, NodeIndex>,
    nodes: BTreeMap<NodeKey, Register<Node>>,
    edges: BTreeMap<Edge, Register<()>>,
    clock: u64,
}

/// What is in an ODKG, in a canonical order: two members agree when these are equal.
#[derive(Debug, Clone, PartialEq)]
pub struct Canonical {
    /// The nodes, by key.
    pub nodes: Vec<Node>,
    /// The edges in the graph, sorted.
    pub edges: Vec<Edge>,
}

impl Odkg {
    /// An empty ODKG.
    pub fn new() -> Self {
        Self::default()
    }

    /// The highest Lamport time seen so far.
    pub fn clock(&self) -> u64 {
        self.clock
    }

    /// The graph itself, for reading and for petgraph's algorithms.
    pub fn graph(&self) -> &StableDiGraph<Node, Relation> {
        &self.graph
    }

    /// The index of a node that exists.
    pub fn node_index(&self, key: &NodeKey) -> Option<NodeIndex> {
        self.index.get(key).copied()
    }

    /// A node's data, if it exists.
    pub fn node(&self, key: &NodeKey) -> Option<&Node> {
        self.node_index(key).map(|i| &self.graph[i])
    }

    /// Every node, by key.
    pub fn nodes(&self) -> impl Iterator<Item = &Node> + '_ {
        self.index.values().map(|&i| &self.graph[i])
    }

    /// The edge is in the graph.
    pub fn contains_edge(&self, edge: &Edge) -> bool {
        self.find_edge(edge).is_some()
    }

    /// Every edge in the graph, sorted.
    pub fn edges(&self) -> Vec<Edge> {
        let mut out: Vec<Edge> = self
            .graph
            .edge_references()
            .map(|e| Edge {
                relation: *e.weight(),
                from: self.graph[e.source()].key(),
                to: self.graph[e.target()].key(),
            })
            .collect();
        out.sort();
        out
    }

    /// The content in canonical form (compare two members with it).
    pub fn canonical(&self) -> Canonical {
        Canonical {
            nodes: self.nodes().cloned().collect(),
            edges: self.edges(),
        }
    }

    /// Stamps `observation` with the next Lamport time of `origin`, applies it and returns
    /// the update to share with the other members.
    pub fn observe(&mut self, origin: &str, observation: Observation) -> Result<Update, OdkgError> {
        let update = Update {
            stamp: Stamp {
                time: self.clock + 1,
                origin: origin.into(),
            },
            observation,
        };
        self.apply(&update)?;
        Ok(update)
    }

    /// [`Odkg::observe`] for each observation in turn.
    pub fn observe_all(
        &mut self,
        origin: &str,
        observations: impl IntoIterator<Item = Observation>,
    ) -> Result<Vec<Update>, OdkgError> {
        observations
            .into_iter()
            .map(|o| self.observe(origin, o))
            .collect()
    }

    /// Applies an update (one's own or a member's). Idempotent, and the result of a set of
    /// updates does not depend on their order (module doc). Returns whether it took effect.
    pub fn apply(&mut self, update: &Update) -> Result<bool, OdkgError> {
        let stamp = &update.stamp;
        self.clock = self.clock.max(stamp.time);
        match &update.observation {
            Observation::PutNode(node) => Ok(self.write_node(node.key(), stamp, Some(node))),
            Observation::RemoveNode(key) => Ok(self.write_node(key.clone(), stamp, None)),
            Observation::PutEdge(edge) => {
                Ok(self.write_edge(edge.clone().normalized()?, stamp, true))
            }
            Observation::RemoveEdge(edge) => {
                Ok(self.write_edge(edge.clone().normalized()?, stamp, false))
            }
        }
    }

    fn write_node(&mut self, key: NodeKey, stamp: &Stamp, node: Option<&Node>) -> bool {
        let value = node.cloned();
        if !wins(stamp, &value, self.nodes.get(&key), cmp_nodes) {
            return false;
        }
        self.nodes.insert(
            key.clone(),
            Register {
                stamp: stamp.clone(),
                value: value.clone(),
            },
        );
        match (value, self.index.get(&key).copied()) {
            (Some(node), Some(i)) => self.graph[i] = node,
            (Some(node), None) => {
                let i = self.graph.add_node(node);
                self.index.insert(key.clone(), i);
                // Show the edges that were waiting for this node.
                let waiting: Vec<Edge> = self
                    .edges
                    .iter()
                    .filter(|(e, r)| r.value.is_some() && (e.from == key || e.to == key))
                    .map(|(e, _)| e.clone())
                    .collect();
                for e in waiting {
                    self.sync_edge(&e);
                }
            }
            (None, Some(i)) => {
                self.graph.remove_node(i); // takes its edges out of the graph
                self.index.remove(&key);
            }
            (None, None) => {}
        }
        true
    }

    fn write_edge(&mut self, edge: Edge, stamp: &Stamp, present: bool) -> bool {
        let value = present.then_some(());
        if !wins(stamp, &value, self.edges.get(&edge), |_, _| Ordering::Equal) {
            return false;
        }
        self.edges.insert(
            edge.clone(),
            Register {
                stamp: stamp.clone(),
                value,
            },
        );
        self.sync_edge(&edge);
        true
    }

    /// Makes the graph hold `edge` exactly when its register does and both nodes exist.
    fn sync_edge(&mut self, edge: &Edge) {
        let wanted = self.edges.get(edge).is_some_and(|r| r.value.is_some());
        let found = self.find_edge(edge);
        match (wanted, found) {
            (true, None) => {
                if let (Some(a), Some(b)) = (self.node_index(&edge.from), self.node_index(&edge.to))
                {
                    self.graph.add_edge(a, b, edge.relation);
                }
            }
            (false, Some(e)) => {
                self.graph.remove_edge(e);
            }
            _ => {}
        }
    }

    fn find_edge(&self, edge: &Edge) -> Option<petgraph::stable_graph::EdgeIndex> {
        let (a, b) = (self.node_index(&edge.from)?, self.node_index(&edge.to)?);
        self.graph
            .edges_connecting(a, b)
            .find(|e| *e.weight() == edge.relation)
            .map(|e| e.id())
    }

    /// The robot nodes (the team's members), by id.
    pub fn robots(&self) -> impl Iterator<Item = &RobotNode> + '_ {
        self.nodes().filter_map(|n| match n {
            Node::Robot(r) => Some(r),
            _ => None,
        })
    }

    /// The component nodes, by robot and index.
    pub fn components(&self) -> impl Iterator<Item = &ComponentNode> + '_ {
        self.nodes().filter_map(|n| match n {
            Node::Component(c) => Some(c),
            _ => None,
        })
    }

    /// The job layer `G^job` as it stands: the objects and the relations between them
    /// (cross-layer edges left out).
    pub fn job_layer(&self) -> JobGraph {
        let mut job = JobGraph::default();
        for n in self.nodes() {
            if let Node::Object(o) = n {
                job.objects.insert(o.id.clone(), o.attributes.clone());
            }
        }
        for e in self.edges() {
            if e.from.layer() == Layer::Job && e.to.layer() == Layer::Job {
                job.relations.insert(e);
            }
        }
        job
    }

    /// Job completion against `G^job_goal` (Sec. III-B).
    pub fn completion(&self, goal: &JobGraph) -> Completion {
        self.job_layer().status(goal)
    }
}

/// The observations that put a tower team's robot layer into an ODKG: every member (with
/// its tower position), its components in the team's frame ([`tower_components`]: members
/// off the ground cannot use their locomotion), the control edges, and a collaboration edge
/// between every two members (they all work together; commands travel over the mesh).
pub fn tower_observations(tower: &[&RobotSpec]) -> Vec<Observation> {
    let mut next_index = vec![0u32; tower.len()];
    let components = tower_components(tower).into_iter().map(|tc| {
        let i = &mut next_index[tc.level_in_tower];
        let node = ComponentNode {
            robot: tower[tc.level_in_tower].id.clone(),
            index: *i,
            component: tc.component,
            usable: tc.usable,
        };
        *i += 1;
        node
    });
    let robots = tower.iter().enumerate().map(|(i, r)| (*r, Some(i as u32)));
    team_observations(robots.collect(), components.collect())
}

/// The observations for a team whose members stand on their own (solo, partnership,
/// subcontract): every component in its robot's own frame and usable.
pub fn side_by_side_observations(members: &[&RobotSpec]) -> Vec<Observation> {
    let mut components = Vec::new();
    for r in members {
        for (i, c) in r.model.components.iter().enumerate() {
            components.push(ComponentNode {
                robot: r.id.clone(),
                index: i as u32,
                component: c.clone(),
                usable: true,
            });
        }
    }
    team_observations(members.iter().map(|r| (*r, None)).collect(), components)
}

fn team_observations(
    robots: Vec<(&RobotSpec, Option<u32>)>,
    components: Vec<ComponentNode>,
) -> Vec<Observation> {
    let mut out = Vec::new();
    for (r, tower_position) in &robots {
        out.push(Observation::PutNode(Node::Robot(RobotNode {
            id: r.id.clone(),
            model: r.model.name.clone(),
            ports: r.model.ports,
            tower_position: *tower_position,
        })));
    }
    for c in components {
        let edge = Edge {
            relation: Relation::Control,
            from: NodeKey::Robot(c.robot.clone()),
            to: NodeKey::component(&c.robot, c.index),
        };
        out.push(Observation::PutNode(Node::Component(c)));
        out.push(Observation::PutEdge(edge));
    }
    for (i, (a, _)) in robots.iter().enumerate() {
        for (b, _) in &robots[i + 1..] {
            if let Ok(edge) = Edge::collaboration(&a.id, &b.id) {
                out.push(Observation::PutEdge(edge));
            }
        }
    }
    out
}

/// The second smallest eigenvalue of `L(G^job)` above this means "connected". Connected
/// graphs of `n` nodes have it at least `4 / n²` (far above this for any job's size), and
/// the eigen solver's error on a disconnected graph's zeros is far below.
pub const CONNECTIVITY_EPSILON: f64 = 1e-9;

/// The object id of the ground in [`PickAndPlace`] jobs.
pub const GROUND: &str = "ground";
/// The object id of the table the boxes start on.
pub const TABLE: &str = "table";
/// The object id of the place the boxes go to.
pub const PLACE: &str = "place";

/// A job layer on its own: `G^job_initial`, `G^job_goal`, or the current one of an ODKG.
/// Plain data (it comes with the job).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JobGraph {
    /// The objects and their attributes, by id.
    pub objects: BTreeMap<String, ObjectAttributes>,
    /// The relations between objects (object-object edges only).
    pub relations: BTreeSet<Edge>,
}

/// How far a job is (Sec. III-B): the Laplacian test of the job layer against the goal.
#[derive(Debug, Clone, PartialEq)]
pub struct Completion {
    /// The second smallest eigenvalue of `L(G^job)` (`None` with fewer than two objects).
    pub algebraic_connectivity: Option<f64>,
    /// The job layer is connected.
    pub connected: bool,
    /// Kinematic relations of the goal that do not hold yet.
    pub missing: Vec<Edge>,
    /// Kinematic relations that hold but are not in the goal.
    pub extra: Vec<Edge>,
}

impl Completion {
    /// Connected, and the kinematic relations are the goal's.
    pub fn done(&self) -> bool {
        self.connected && self.missing.is_empty() && self.extra.is_empty()
    }
}

impl JobGraph {
    /// Adds (or replaces) an object.
    pub fn add_object(&mut self, id: &str, attributes: ObjectAttributes) {
        self.objects.insert(id.into(), attributes);
    }

    /// Relates two objects it has.
    pub fn relate(&mut self, relation: Relation, from: &str, to: &str) -> Result<(), OdkgError> {
        for id in [from, to] {
            if !self.objects.contains_key(id) {
                return Err(OdkgError::UnknownObject(id.into()));
            }
        }
        self.relations.insert(Edge::objects(relation, from, to)?);
        Ok(())
    }

    /// The kinematic relations (`on`, `in`).
    pub fn kinematic_relations(&self) -> BTreeSet<&Edge> {
        self.relations
            .iter()
            .filter(|e| e.relation.is_kinematic())
            .collect()
    }

    /// `L = D - A` (eq. 1) of the undirected job layer, objects in id order: `A_ij = 1` when
    /// any relation joins objects `i` and `j`.
    pub fn laplacian(&self) -> DMatrix<f64> {
        let ids: Vec<&String> = self.objects.keys().collect();
        let at = |key: &NodeKey| match key {
            NodeKey::Object(id) => ids.binary_search(&id).ok(),
            _ => None,
        };
        let n = ids.len();
        let mut a = DMatrix::<f64>::zeros(n, n);
        for e in &self.relations {
            if let (Some(i), Some(j)) = (at(&e.from), at(&e.to)) {
                if i != j {
                    a[(i, j)] = 1.0;
                    a[(j, i)] = 1.0;
                }
            }
        }
        let mut l = -a.clone();
        for i in 0..n {
            l[(i, i)] = a.row(i).sum();
        }
        l
    }

    /// The second smallest eigenvalue of [`JobGraph::laplacian`] (`None` below two objects).
    pub fn algebraic_connectivity(&self) -> Option<f64> {
        if self.objects.len() < 2 {
            return None;
        }
        let mut eigen: Vec<f64> = SymmetricEigen::new(self.laplacian())
            .eigenvalues
            .iter()
            .copied()
            .collect();
        eigen.sort_by(f64::total_cmp);
        Some(eigen[1])
    }

    /// Connected: one object is, no object is not (there is nothing to complete).
    pub fn is_connected(&self) -> bool {
        match self.algebraic_connectivity() {
            Some(l2) => l2 > CONNECTIVITY_EPSILON,
            None => self.objects.len() == 1,
        }
    }

    /// This job layer against the goal's.
    pub fn status(&self, goal: &JobGraph) -> Completion {
        let (now, want) = (self.kinematic_relations(), goal.kinematic_relations());
        let algebraic_connectivity = self.algebraic_connectivity();
        Completion {
            connected: self.is_connected(),
            algebraic_connectivity,
            missing: want.difference(&now).map(|e| (*e).clone()).collect(),
            extra: now.difference(&want).map(|e| (*e).clone()).collect(),
        }
    }

    /// Job completion (Sec. III-B): [`JobGraph::status`]`.done()`.
    pub fn completes(&self, goal: &JobGraph) -> bool {
        self.status(goal).done()
    }

    /// The observations that put this job layer into an ODKG (`G^R` and `G^job_initial`
    /// combined form the ODKG's present state).
    pub fn observations(&self) -> Vec<Observation> {
        let objects = self.objects.iter().map(|(id, a)| {
            Observation::PutNode(Node::Object(ObjectNode {
                id: id.clone(),
                attributes: a.clone(),
            }))
        });
        let relations = self.relations.iter().cloned().map(Observation::PutEdge);
        objects.chain(relations).collect()
    }

    /// `G^job_initial` of a pick-and-place job: the boxes on the table; table and place on
    /// the ground.
    pub fn initial(job: &PickAndPlace) -> Self {
        job.graph(|_| TABLE)
    }

    /// `G^job_goal` of a pick-and-place job: every box that is not hot on the place (the hot
    /// ones stay on the table, Jobs 1 and 5); table and place on the ground.
    pub fn goal(job: &PickAndPlace) -> Self {
        job.graph(|b| if b.hot { TABLE } else { PLACE })
    }
}

/// A box of a [`PickAndPlace`] job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PickBox {
    /// Object id.
    pub id: String,
    /// Extent `[x, y, z]`.
    pub size: [f64; 3],
    /// Weight.
    pub weight: f64,
    /// Too hot to handle: it stays where it is.
    pub hot: bool,
}

impl PickBox {
    /// A unit box of 1 kg.
    pub fn new(id: &str, hot: bool) -> Self {
        Self {
            id: id.into(),
            size: [1.0, 1.0, 1.0],
            weight: 1.0,
            hot,
        }
    }
}

/// A pick-and-place job (every job of the paper is one): boxes on a table at some height
/// go to a place; the ground holds table and place. The boxes stand side by side along `x`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PickAndPlace {
    /// The boxes.
    pub boxes: Vec<PickBox>,
    /// Where the table stands (base centre).
    pub table_location: [f64; 3],
    /// The table's top, the height the boxes are picked at (Job 3: 4, 8 or 9 units).
    pub table_height: f64,
    /// Where the place is (base centre).
    pub place_location: [f64; 3],
    /// The place's top (0 for a marked area on the floor).
    pub place_height: f64,
}

impl PickAndPlace {
    /// Boxes on a table `table_height` high at the origin, to a place on the floor 10 units
    /// away along `x`.
    pub fn new(table_height: f64, boxes: Vec<PickBox>) -> Self {
        Self {
            boxes,
            table_location: [0.0, 0.0, 0.0],
            table_height,
            place_location: [10.0, 0.0, 0.0],
            place_height: 0.0,
        }
    }

    fn graph(&self, support: impl Fn(&PickBox) -> &'static str) -> JobGraph {
        let width = |n: usize| (n.max(1) as f64) * 2.0;
        let mut g = JobGraph::default();
        let fixed = |kind, size: [f64; 3], location| ObjectAttributes {
            kind,
            size,
            weight: 0.0,
            location,
            hot: false,
        };
        let n = self.boxes.len();
        g.add_object(
            GROUND,
            fixed(ObjectKind::Ground, [100.0, 0.0, 100.0], [0.0; 3]),
        );
        g.add_object(
            TABLE,
            fixed(
                ObjectKind::Table,
                [width(n), self.table_height, 2.0],
                self.table_location,
            ),
        );
        g.add_object(
            PLACE,
            fixed(
                ObjectKind::Place,
                [width(n), self.place_height, 2.0],
                self.place_location,
            ),
        );
        let mut relations = vec![(TABLE, GROUND), (PLACE, GROUND)];
        for (i, b) in self.boxes.iter().enumerate() {
            let on = support(b);
            let (base, top) = if on == TABLE {
                (self.table_location, self.table_height)
            } else {
                (self.place_location, self.place_height)
            };
            let x = base[0] - width(n) / 2.0 + 1.0 + 2.0 * i as f64;
            g.add_object(
                &b.id,
                ObjectAttributes {
                    kind: ObjectKind::Box,
                    size: b.size,
                    weight: b.weight,
                    location: [x, base[1] + top, base[2]],
                    hot: b.hot,
                },
            );
            relations.push((b.id.as_str(), on));
        }
        for (a, b) in relations {
            g.relate(Relation::On, a, b)
                .expect("pick-and-place objects exist and differ");
        }
        g
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::tests::paper_scenario;
    use proptest::prelude::*;

    fn pick_one() -> PickAndPlace {
        PickAndPlace::new(8.0, vec![PickBox::new("box1", false)])
    }

    fn stamp(time: u64, origin: &str) -> Stamp {
        Stamp {
            time,
            origin: origin.into(),
        }
    }

    fn update(time: u64, origin: &str, observation: Observation) -> Update {
        Update {
            stamp: stamp(time, origin),
            observation,
        }
    }

    fn object(id: &str, kind: ObjectKind, location: [f64; 3], hot: bool) -> Node {
        Node::Object(ObjectNode {
            id: id.into(),
            attributes: ObjectAttributes {
                kind,
                size: [1.0; 3],
                weight: 1.0,
                location,
                hot,
            },
        })
    }

    fn on(a: &str, b: &str) -> Edge {
        Edge::objects(Relation::On, a, b).unwrap()
    }

    fn gripper_holds(robot: &str, index: u32, object: &str) -> Edge {
        Edge::new(
            Relation::InContact,
            NodeKey::component(robot, index),
            NodeKey::Object(object.into()),
        )
        .unwrap()
    }

    #[test]
    fn pick_and_place_initial_is_not_done_and_goal_is() {
        let job = pick_one();
        let (initial, goal) = (JobGraph::initial(&job), JobGraph::goal(&job));
        let status = initial.status(&goal);
        // Resting on the table, everything is connected through the ground...
        assert!(status.connected, "{status:?}");
        // ...but the box is on the table, not on the place.
        assert!(!status.done());
        assert_eq!(status.missing, [on("box1", PLACE)]);
        assert_eq!(status.extra, [on("box1", TABLE)]);

        let status = goal.status(&goal);
        assert!(status.done(), "{status:?}");
        assert!(goal.completes(&goal));
        assert!(status.algebraic_connectivity.unwrap() > CONNECTIVITY_EPSILON);
        assert_eq!(goal.objects["box1"].location, [10.0, 0.0, 0.0]);
        assert_eq!(initial.objects["box1"].location, [0.0, 8.0, 0.0]);
    }

    #[test]
    fn laplacian_is_degree_minus_adjacency() {
        let g = JobGraph::initial(&pick_one());
        // Objects in id order: box1, ground, place, table.
        let l = g.laplacian();
        #[rustfmt::skip]
        let want = DMatrix::from_row_slice(4, 4, &[
             1.0,  0.0,  0.0, -1.0,
             0.0,  2.0, -1.0, -1.0,
             0.0, -1.0,  1.0,  0.0,
            -1.0, -1.0,  0.0,  2.0,
        ]);
        assert_eq!(l, want);
        // A path of 4 nodes: λ2 = 2 - √2.
        let l2 = g.algebraic_connectivity().unwrap();
        assert!((l2 - (2.0 - 2f64.sqrt())).abs() < 1e-9, "{l2}");
    }

    #[test]
    fn a_disconnected_job_layer_is_not_done() {
        let job = pick_one();
        let goal = JobGraph::goal(&job);
        // The box in the air (carried): the goal's relations minus its support.
        let mut carried = goal.clone();
        carried.relations.remove(&on("box1", PLACE));
        let status = carried.status(&goal);
        assert!(!status.connected);
        assert!(status.algebraic_connectivity.unwrap().abs() < 1e-9);
        assert!(!status.done());

        // Connected in another way does not make relations right, and relations right but
        // an object apart does not make it done either.
        let mut apart = goal.clone();
        apart.add_object(
            "stray",
            ObjectAttributes {
                kind: ObjectKind::Other("pallet".into()),
                size: [1.0; 3],
                weight: 1.0,
                location: [50.0, 0.0, 0.0],
                hot: false,
            },
        );
        let status = apart.status(&goal);
        assert!(status.missing.is_empty() && status.extra.is_empty());
        assert!(!status.connected && !status.done());
    }

    #[test]
    fn connected_with_a_wrong_relation_is_not_done() {
        let job = pick_one();
        let goal = JobGraph::goal(&job);
        // Dropped on the floor next to the place: connected, but on the ground.
        let mut dropped = goal.clone();
        dropped.relations.remove(&on("box1", PLACE));
        dropped.relate(Relation::On, "box1", GROUND).unwrap();
        let status = dropped.status(&goal);
        assert!(status.connected);
        assert!(!status.done());
        assert_eq!(status.missing, [on("box1", PLACE)]);

        // Touching the place without resting on it is not "on" either; in-contact counts for
        // connectivity only.
        let mut touching = goal.clone();
        touching.relations.remove(&on("box1", PLACE));
        touching.relate(Relation::InContact, PLACE, "box1").unwrap();
        let status = touching.status(&goal);
        assert!(status.connected && !status.done());
    }

    #[test]
    fn hot_boxes_stay_on_the_table() {
        let job = PickAndPlace::new(
            8.0,
            vec![PickBox::new("safe", false), PickBox::new("hot", true)],
        );
        let goal = JobGraph::goal(&job);
        assert!(goal.relations.contains(&on("safe", PLACE)));
        assert!(goal.relations.contains(&on("hot", TABLE)));
        assert!(goal.objects["hot"].hot);
        assert!(!JobGraph::initial(&job).completes(&goal));
    }

    #[test]
    fn edges_are_checked_on_their_keys_and_undirected_ones_sorted() {
        let bad = Edge::new(
            Relation::Control,
            NodeKey::Robot("M1".into()),
            NodeKey::component("L1", 0),
        );
        assert!(matches!(bad, Err(OdkgError::BadEdge(_))));
        assert!(Edge::collaboration("A", "A").is_err());
        assert!(Edge::objects(Relation::Observe, "a", "b").is_err());
        assert!(Edge::new(
            Relation::On,
            NodeKey::component("L1", 0),
            NodeKey::Object("box".into())
        )
        .is_err());
        assert_eq!(
            Edge::collaboration("M1", "L1").unwrap(),
            Edge::collaboration("L1", "M1").unwrap()
        );
        assert_eq!(
            Edge::objects(Relation::InContact, "z", "a").unwrap().from,
            NodeKey::Object("a".into())
        );
        // Directed relations keep their direction.
        assert_eq!(on("z", "a").from, NodeKey::Object("z".into()));
        let mut g = Odkg::new();
        let wrong = Update {
            stamp: stamp(1, "A"),
            observation: Observation::PutEdge(Edge {
                relation: Relation::Observe,
                from: NodeKey::Robot("A".into()),
                to: NodeKey::Object("box".into()),
            }),
        };
        assert!(g.apply(&wrong).is_err());
        assert!(g.canonical().edges.is_empty());
    }

    /// A pick on the ODKG: the robot layer of a tower, the initial job layer, the gripper
    /// takes the box (job layer disconnected), and puts it on the place (done).
    #[test]
    fn a_pick_and_place_runs_to_completion_on_the_odkg() {
        let s = paper_scenario();
        let (l1, m1) = (s.robot("L1").unwrap(), s.robot("M1").unwrap());
        let job = pick_one();
        let goal = JobGraph::goal(&job);
        let mut g = Odkg::new();
        g.observe_all("L1", tower_observations(&[l1, m1])).unwrap();
        g.observe_all("L1", JobGraph::initial(&job).observations())
            .unwrap();
        assert_eq!(g.robots().count(), 2);
        assert_eq!(g.components().count(), 6);
        // M1 stands on L1 (5 units): its wheels are lifted to 6 and not usable.
        let Some(Node::Component(m1_wheels)) = g.node(&NodeKey::component("M1", 2)) else {
            panic!("no M1 wheels")
        };
        assert!(!m1_wheels.usable);
        assert_eq!(m1_wheels.component.position, [1, 6, 1]);
        assert!(g.contains_edge(&Edge::collaboration("M1", "L1").unwrap()));
        let status = g.completion(&goal);
        assert!(status.connected && !status.done());

        // M1's camera sees the box, its gripper takes it off the table.
        let seen = Edge::new(
            Relation::Observe,
            NodeKey::component("M1", 0),
            NodeKey::Object("box1".into()),
        )
        .unwrap();
        g.observe("M1", Observation::PutEdge(seen)).unwrap();
        g.observe("M1", Observation::PutEdge(gripper_holds("M1", 1, "box1")))
            .unwrap();
        g.observe("M1", Observation::RemoveEdge(on("box1", TABLE)))
            .unwrap();
        let status = g.completion(&goal);
        assert!(!status.connected, "carried: {status:?}");
        assert!(!status.done());

        // Put down on the place and let go.
        g.observe("M1", Observation::PutEdge(on("box1", PLACE)))
            .unwrap();
        g.observe(
            "M1",
            Observation::RemoveEdge(gripper_holds("M1", 1, "box1")),
        )
        .unwrap();
        assert!(g.completion(&goal).done());
        // The cross-layer edges are not part of the job layer.
        assert!(g
            .job_layer()
            .relations
            .iter()
            .all(|e| e.from.layer() == Layer::Job));
    }

    #[test]
    fn removing_a_node_hides_its_edges_until_it_returns() {
        let mut g = Odkg::new();
        let table = object(TABLE, ObjectKind::Table, [0.0; 3], false);
        let box1 = object("box1", ObjectKind::Box, [0.0, 8.0, 0.0], false);
        // The edge arrives before its nodes: it waits.
        g.apply(&update(1, "A", Observation::PutEdge(on("box1", TABLE))))
            .unwrap();
        assert!(g.edges().is_empty());
        g.apply(&update(2, "A", Observation::PutNode(table)))
            .unwrap();
        g.apply(&update(3, "A", Observation::PutNode(box1.clone())))
            .unwrap();
        assert_eq!(g.edges(), [on("box1", TABLE)]);
        g.apply(&update(4, "B", Observation::RemoveNode(box1.key())))
            .unwrap();
        assert!(g.edges().is_empty());
        assert!(g.node(&box1.key()).is_none());
        // An older put does not bring it back; a newer one does, with its edge.
        assert!(!g
            .apply(&update(3, "B", Observation::PutNode(box1.clone())))
            .unwrap());
        assert!(g
            .apply(&update(5, "A", Observation::PutNode(box1.clone())))
            .unwrap());
        assert_eq!(g.edges(), [on("box1", TABLE)]);
        assert_eq!(g.clock(), 5);
        // Applying the same update again changes nothing.
        assert!(!g
            .apply(&update(5, "A", Observation::PutNode(box1)))
            .unwrap());
    }

    /// Updates from three members with conflicts: the same box moved by two members, an
    /// edge removed by one and put back by another, a node deleted and recreated, a removal
    /// and a put with the same stamp, edges that arrive before their nodes.
    fn shared_updates() -> Vec<Update> {
        let s = paper_scenario();
        let (l1, m1, o1) = (
            s.robot("L1").unwrap(),
            s.robot("M1").unwrap(),
            s.robot("O1").unwrap(),
        );
        let job = PickAndPlace::new(
            8.0,
            vec![PickBox::new("safe", false), PickBox::new("hot", true)],
        );
        let mut l = Odkg::new();
        let mut out = l
            .observe_all("L1", tower_observations(&[l1, m1, o1]))
            .unwrap();
        out.extend(
            l.observe_all("L1", JobGraph::initial(&job).observations())
                .unwrap(),
        );
        let t = l.clock();
        out.extend([
            // O1 and M1 both see the safe box and report where it is, at the same time.
            update(
                t + 1,
                "O1",
                Observation::PutNode(object("safe", ObjectKind::Box, [1.0, 8.0, 0.0], false)),
            ),
            update(
                t + 1,
                "M1",
                Observation::PutNode(object("safe", ObjectKind::Box, [1.5, 8.0, 0.0], false)),
            ),
            update(
                t + 2,
                "O1",
                Observation::PutEdge(
                    Edge::new(
                        Relation::Observe,
                        NodeKey::component("O1", 0),
                        NodeKey::Object("hot".into()),
                    )
                    .unwrap(),
                ),
            ),
            // M1 grasps the safe box and lifts it; L1 thinks it is still on the table.
            update(
                t + 3,
                "M1",
                Observation::PutEdge(gripper_holds("M1", 1, "safe")),
            ),
            update(t + 3, "M1", Observation::RemoveEdge(on("safe", TABLE))),
            update(t + 2, "L1", Observation::PutEdge(on("safe", TABLE))),
            // Same stamp, put and removal of a stray object: the removal wins.
            update(
                t + 4,
                "L1",
                Observation::PutNode(object(
                    "stray",
                    ObjectKind::Other("cup".into()),
                    [0.0; 3],
                    false,
                )),
            ),
            update(
                t + 4,
                "L1",
                Observation::RemoveNode(NodeKey::Object("stray".into())),
            ),
            // The hot box is deleted and recreated later; an edge to it arrives before.
            update(
                t + 5,
                "O1",
                Observation::RemoveNode(NodeKey::Object("hot".into())),
            ),
            update(t + 7, "O1", Observation::PutEdge(on("hot", TABLE))),
            update(
                t + 6,
                "O1",
                Observation::PutNode(object("hot", ObjectKind::Box, [3.0, 8.0, 0.0], true)),
            ),
            // The safe box lands on the place, the gripper lets go.
            update(t + 8, "M1", Observation::PutEdge(on("safe", PLACE))),
            update(
                t + 9,
                "M1",
                Observation::RemoveEdge(gripper_holds("M1", 1, "safe")),
            ),
            // A member leaves: its collaboration edges go, its node stays (it may return).
            update(
                t + 10,
                "L1",
                Observation::RemoveEdge(Edge::collaboration("O1", "M1").unwrap()),
            ),
        ]);
        out
    }

    fn apply_all<'a>(updates: impl IntoIterator<Item = &'a Update>) -> Odkg {
        let mut g = Odkg::new();
        for u in updates {
            g.apply(u).unwrap();
        }
        g
    }

    #[test]
    fn members_applying_the_same_updates_in_other_orders_agree() {
        let updates = shared_updates();
        let forward = apply_all(&updates);
        let backward = apply_all(updates.iter().rev());
        // Interleaved, and every update twice.
        let odd_even = apply_all(
            updates
                .iter()
                .skip(1)
                .step_by(2)
                .chain(updates.iter().step_by(2))
                .chain(updates.iter().rev()),
        );
        assert_eq!(forward.canonical(), backward.canonical());
        assert_eq!(forward.canonical(), odd_even.canonical());
        assert_eq!(forward.clock(), backward.clock());

        // What the team agrees on: the later location, the hot box back on the table, the
        // stray object gone, the safe box on the place and the job done.
        let Some(Node::Object(safe)) = forward.node(&NodeKey::Object("safe".into())) else {
            panic!("no safe box")
        };
        // Both at time t + 1: the origin breaks the tie ("O1" > "M1").
        assert_eq!(safe.attributes.location, [1.0, 8.0, 0.0]);
        assert!(forward.node(&NodeKey::Object("stray".into())).is_none());
        assert!(forward.contains_edge(&on("hot", TABLE)));
        assert!(!forward.contains_edge(&on("safe", TABLE)));
        assert!(!forward.contains_edge(&Edge::collaboration("M1", "O1").unwrap()));
        let job = PickAndPlace::new(
            8.0,
            vec![PickBox::new("safe", false), PickBox::new("hot", true)],
        );
        assert!(forward.completion(&JobGraph::goal(&job)).done());
    }

    /// [`shared_updates`] and the graph they make in file order, built once.
    fn shared() -> &'static (Vec<Update>, Canonical) {
        static SHARED: std::sync::OnceLock<(Vec<Update>, Canonical)> = std::sync::OnceLock::new();
        SHARED.get_or_init(|| {
            let updates = shared_updates();
            let reference = apply_all(&updates).canonical();
            (updates, reference)
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            failure_persistence: None,
            ..ProptestConfig::default()
        })]
        #[test]
        fn any_order_and_repetition_converges(
            order in Just((0..shared().0.len()).collect::<Vec<_>>()).prop_shuffle(),
            repeat in proptest::collection::vec(0..shared().0.len(), 0..10),
        ) {
            let (updates, reference) = shared();
            let shuffled = apply_all(order.iter().chain(&repeat).map(|&i| &updates[i]));
            prop_assert_eq!(&shuffled.canonical(), reference);
        }
    }

    #[test]
    fn updates_and_job_graphs_travel_in_bincode() {
        let config = bincode::config::standard();
        let updates = shared_updates();
        let bytes = bincode::serde::encode_to_vec(&updates, config).unwrap();
        let (back, _): (Vec<Update>, usize) =
            bincode::serde::decode_from_slice(&bytes, config).unwrap();
        assert_eq!(back, updates);
        let goal = JobGraph::goal(&pick_one());
        let bytes = bincode::serde::encode_to_vec(&goal, config).unwrap();
        let (back, _): (JobGraph, usize) =
            bincode::serde::decode_from_slice(&bytes, config).unwrap();
        assert_eq!(back, goal);
    }
}
