//! The knowledge graph's data as it travels between team members (Sec. III): node keys,
//! nodes, relations, edges and stamped updates. The graph itself, its merge rules and the
//! job-completion test live in the agent (`capmesh_core::odkg`); members share
//! [`Update`]s inside [`crate::Message::Shared`].

use crate::model::Component;
use serde::{Deserialize, Serialize};
/// A node's identity, the same on every member (a petgraph index is local to one graph).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum NodeKey {
    /// A robot of the team, by id.
    Robot(String),
    /// A robot's component: its index in the robot's `model.components`.
    Component {
        /// The robot's id.
        robot: String,
        /// Index into the robot's component list (one node per entry; `count` is data).
        index: u32,
    },
    /// A job object, by id (`"box1"`, `"table"`, `"job2#3.place"`, ...).
    Object(String),
}

impl NodeKey {
    /// The component `index` of robot `robot`.
    pub fn component(robot: &str, index: u32) -> Self {
        NodeKey::Component {
            robot: robot.into(),
            index,
        }
    }

    /// The layer the node belongs to.
    pub fn layer(&self) -> Layer {
        match self {
            NodeKey::Robot(_) | NodeKey::Component { .. } => Layer::Robot,
            NodeKey::Object(_) => Layer::Job,
        }
    }
}

/// The two layers of the ODKG.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layer {
    /// `G^R`: robots and their components.
    Robot,
    /// `G^job`: the job's objects.
    Job,
}

/// A robot node: a member of the team.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotNode {
    /// Robot id.
    pub id: String,
    /// Model name (`"M"`, `"O1"`, ...).
    pub model: String,
    /// Assembly ports; 0 for a non-assemblable robot.
    pub ports: u32,
    /// Position in the team's tower (0 = on the ground), or `None` when the robot stands on
    /// its own (solo, partnership, subcontract).
    pub tower_position: Option<u32>,
}

/// A component node (an attribute of a robot), in the team's frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComponentNode {
    /// The robot that has it.
    pub robot: String,
    /// Index in the robot's component list.
    pub index: u32,
    /// The component, its position in the team's frame (lifted in a tower).
    pub component: Component,
    /// False when the team cannot use it freely (the locomotion of a member off the ground).
    pub usable: bool,
}

/// What kind of thing a job object is.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum ObjectKind {
    /// Something to manipulate.
    Box,
    /// Where boxes start.
    Table,
    /// Where boxes go.
    Place,
    /// The floor everything stands on.
    Ground,
    /// Anything else, by name.
    Other(String),
}

/// A job object's attributes (the paper's `has_attribute` nodes, kept as node data).
/// Units: `size` and `location` in the scenario's length units (`location[1]` is the height
/// of the object's base; `y` up, as everywhere in capmesh), `weight` in kilograms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectAttributes {
    /// What the object is.
    pub kind: ObjectKind,
    /// Extent `[x, y, z]`.
    pub size: [f64; 3],
    /// Weight.
    pub weight: f64,
    /// Location of the base centre `[x, y, z]`.
    pub location: [f64; 3],
    /// Too hot to handle (Jobs 1 and 5 look for it with a heat sensor).
    pub hot: bool,
}

/// A job object node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectNode {
    /// Object id.
    pub id: String,
    /// Its attributes.
    pub attributes: ObjectAttributes,
}

/// A node with its data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Node {
    /// A robot of the robot layer.
    Robot(RobotNode),
    /// A component of the robot layer.
    Component(ComponentNode),
    /// An object of the job layer.
    Object(ObjectNode),
}

impl Node {
    /// The node's identity.
    pub fn key(&self) -> NodeKey {
        match self {
            Node::Robot(r) => NodeKey::Robot(r.id.clone()),
            Node::Component(c) => NodeKey::component(&c.robot, c.index),
            Node::Object(o) => NodeKey::Object(o.id.clone()),
        }
    }
}

/// The relations (edge kinds) of the ODKG.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Relation {
    /// Robot - robot, undirected: the two work in the same team.
    Collaboration,
    /// Robot -> its own component.
    Control,
    /// Object -> object: `from` rests on `to` (kinematic).
    On,
    /// Object -> object: `from` is inside `to` (kinematic).
    In,
    /// Object - object (undirected), or component -> object: physical contact.
    InContact,
    /// Component -> object: the component perceives the object.
    Observe,
}

impl Relation {
    /// `on` and `in`: the relations job completion compares with the goal.
    pub fn is_kinematic(self) -> bool {
        matches!(self, Relation::On | Relation::In)
    }
}

/// An edge: a relation between two nodes. Build it with [`Edge::new`], which checks the
/// endpoints and stores undirected relations with their endpoints sorted.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Edge {
    /// The relation.
    pub relation: Relation,
    /// Source (the smaller key for an undirected relation).
    pub from: NodeKey,
    /// Target.
    pub to: NodeKey,
}

impl Edge {
    /// A checked, normalised edge.
    pub fn new(relation: Relation, from: NodeKey, to: NodeKey) -> Result<Self, OdkgError> {
        Edge { relation, from, to }.normalized()
    }

    /// `from` collaborates with `to` (robots).
    pub fn collaboration(a: &str, b: &str) -> Result<Self, OdkgError> {
        Edge::new(
            Relation::Collaboration,
            NodeKey::Robot(a.into()),
            NodeKey::Robot(b.into()),
        )
    }

    /// A relation between two objects (`on`, `in`, `in-contact`).
    pub fn objects(relation: Relation, from: &str, to: &str) -> Result<Self, OdkgError> {
        Edge::new(
            relation,
            NodeKey::Object(from.into()),
            NodeKey::Object(to.into()),
        )
    }

    /// Checks the endpoint kinds of the relation (on the keys alone) and sorts the
    /// endpoints of undirected relations.
    pub fn normalized(self) -> Result<Self, OdkgError> {
        use NodeKey::{Component as C, Object as O, Robot as R};
        let ok = match (&self.relation, &self.from, &self.to) {
            (Relation::Collaboration, R(a), R(b)) => a != b,
            (Relation::Control, R(r), C { robot, .. }) => r == robot,
            (Relation::On | Relation::In | Relation::InContact, O(a), O(b)) => a != b,
            (Relation::InContact | Relation::Observe, C { .. }, O(_)) => true,
            _ => false,
        };
        if !ok {
            return Err(OdkgError::BadEdge(self));
        }
        let undirected = match self.relation {
            Relation::Collaboration => true,
            Relation::InContact => matches!(self.from, O(_)),
            _ => false,
        };
        Ok(if undirected && self.to < self.from {
            Edge {
                relation: self.relation,
                from: self.to,
                to: self.from,
            }
        } else {
            self
        })
    }
}

/// When an update was made and by whom: a Lamport time, ties broken by the origin's id.
/// Stamps are totally ordered, time first.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Stamp {
    /// Lamport time.
    pub time: u64,
    /// The member that made the update.
    pub origin: String,
}

/// One change to the ODKG, from an observation or an interaction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Observation {
    /// Create the node, or update its data.
    PutNode(Node),
    /// Delete the node (its edges are hidden while it is gone).
    RemoveNode(NodeKey),
    /// Create the edge.
    PutEdge(Edge),
    /// Delete the edge.
    RemoveEdge(Edge),
}

/// An [`Observation`] with its [`Stamp`]: what members share.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Update {
    /// When and by whom.
    pub stamp: Stamp,
    /// What changed.
    pub observation: Observation,
}

/// Why an update was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OdkgError {
    /// The relation does not join nodes of these kinds (or joins a node to itself).
    #[error("{0:?} does not join nodes of the kinds its relation needs")]
    BadEdge(Edge),
    /// An object relation names an object the job graph does not have.
    #[error("job graph has no object `{0}`")]
    UnknownObject(String),
}
