//! A team's two-layer knowledge graph as the [`crate::Logger`] draws it: the robot layer
//! (robots in tower order, each one's components below it), the job layer (a tree of what
//! rests on what) and the cross layer (components left, objects right), each node placed by
//! [`crate::layout`]; and the job's progress (boxes on a place).

use crate::layout;
use crate::style::{domain_color, object_color, short_object_name};
use capmesh_core::odkg::{Layer, Node, NodeKey, ObjectKind, Odkg, Relation};
use std::collections::{BTreeMap, BTreeSet};

/// One node as drawn.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct DrawnNode {
    pub(crate) id: String,
    pub(crate) label: String,
    pub(crate) color: [u8; 4],
    pub(crate) pos: [f32; 2],
}

/// One graph entity: nodes and directed edges between their ids.
#[derive(Debug, Default)]
pub(crate) struct DrawnLayer {
    pub(crate) nodes: Vec<DrawnNode>,
    pub(crate) edges: Vec<(String, String)>,
}

/// A team's ODKG split into the three graph entities, each node placed
/// ([`crate::layout`]).
#[derive(Debug, Default)]
pub(crate) struct DrawnGraph {
    pub(crate) robot: DrawnLayer,
    pub(crate) job: DrawnLayer,
    pub(crate) cross: DrawnLayer,
}

impl DrawnGraph {
    /// The graph of `agent`'s team (its robot node says `agent`).
    pub(crate) fn of(odkg: &Odkg, agent: &str) -> Self {
        let mut g = DrawnGraph::default();
        let edges = odkg.edges();
        let mut cross_nodes = BTreeSet::new();
        for e in &edges {
            let pair = (node_id(&e.from), node_id(&e.to));
            match (e.from.layer(), e.to.layer()) {
                (Layer::Robot, Layer::Robot) => g.robot.edges.push(pair),
                (Layer::Job, Layer::Job) => g.job.edges.push(pair),
                _ => {
                    cross_nodes.insert(e.from.clone());
                    cross_nodes.insert(e.to.clone());
                    g.cross.edges.push(pair);
                }
            }
        }

        // The robot layer: robots in tower order (bottom first), then by id; each robot's
        // components below it.
        let mut robots: Vec<&capmesh_protocol::graph::RobotNode> = odkg
            .nodes()
            .filter_map(|n| match n {
                Node::Robot(r) => Some(r),
                _ => None,
            })
            .collect();
        robots.sort_by(|a, b| {
            (a.tower_position.is_none(), a.tower_position, &a.id).cmp(&(
                b.tower_position.is_none(),
                b.tower_position,
                &b.id,
            ))
        });
        let mut components: BTreeMap<&str, Vec<&Node>> = BTreeMap::new();
        for n in odkg.nodes() {
            if let Node::Component(c) = n {
                components.entry(c.robot.as_str()).or_default().push(n);
            }
        }
        for list in components.values_mut() {
            list.sort_by_key(|n| match n {
                Node::Component(c) => c.index,
                _ => 0,
            });
        }
        // Components of a robot not in the graph get a column of their own.
        let mut columns: Vec<(Option<&Node>, Vec<&Node>)> = Vec::new();
        let robot_nodes: BTreeMap<&str, &Node> = odkg
            .nodes()
            .filter_map(|n| match n {
                Node::Robot(r) => Some((r.id.as_str(), n)),
                _ => None,
            })
            .collect();
        for r in &robots {
            columns.push((
                robot_nodes.get(r.id.as_str()).copied(),
                components.remove(r.id.as_str()).unwrap_or_default(),
            ));
        }
        for (_, comps) in components {
            columns.push((None, comps));
        }
        let robot_label = |n: &Node| {
            let mut d = drawn_node(n);
            if matches!(n, Node::Robot(r) if r.id == agent) {
                d.label = d.label.replacen(" (", " (agent, ", 1);
            }
            d
        };
        let robot_labels: Vec<String> = columns
            .iter()
            .map(|(r, _)| r.map(|n| robot_label(n).label).unwrap_or_default())
            .collect();
        let comp_labels: Vec<Vec<String>> = columns
            .iter()
            .map(|(_, cs)| cs.iter().map(|n| drawn_node(n).label).collect())
            .collect();
        let (robot_pos, comp_pos) = layout::robot_layer(&robot_labels, &comp_labels);
        for (i, (r, comps)) in columns.iter().enumerate() {
            if let Some(n) = r {
                g.robot.nodes.push(DrawnNode {
                    pos: robot_pos[i],
                    ..robot_label(n)
                });
            }
            for (k, n) in comps.iter().enumerate() {
                g.robot.nodes.push(DrawnNode {
                    pos: comp_pos[i][k],
                    ..drawn_node(n)
                });
            }
        }

        // The job layer: a tree by what rests on (or in) what.
        let objects: Vec<DrawnNode> = odkg
            .nodes()
            .filter(|n| matches!(n, Node::Object(_)))
            .map(drawn_node)
            .collect();
        let labels: BTreeMap<String, String> = objects
            .iter()
            .map(|n| (n.id.clone(), n.label.clone()))
            .collect();
        let mut rests_on = BTreeMap::new();
        for e in &edges {
            if matches!(e.relation, Relation::On | Relation::In) {
                if let (NodeKey::Object(a), NodeKey::Object(b)) = (&e.from, &e.to) {
                    rests_on.insert(a.clone(), b.clone());
                }
            }
        }
        let pos = layout::job_layer(&labels, &rests_on);
        g.job.nodes = objects
            .into_iter()
            .map(|n| DrawnNode {
                pos: pos.get(&n.id).copied().unwrap_or_default(),
                ..n
            })
            .collect();

        // The cross layer: components left, objects right.
        let (objects_x, comps_x): (Vec<&NodeKey>, Vec<&NodeKey>) = cross_nodes
            .iter()
            .partition(|k| matches!(k, NodeKey::Object(_)));
        let drawn = |keys: Vec<&NodeKey>| -> Vec<DrawnNode> {
            keys.into_iter()
                .filter_map(|k| odkg.node(k))
                .map(drawn_node)
                .collect()
        };
        let (left, right) = (drawn(comps_x), drawn(objects_x));
        let (lp, rp) = layout::two_columns(
            &left.iter().map(|n| n.label.clone()).collect::<Vec<_>>(),
            &right.iter().map(|n| n.label.clone()).collect::<Vec<_>>(),
        );
        g.cross.nodes = left
            .into_iter()
            .zip(lp)
            .chain(right.into_iter().zip(rp))
            .map(|(n, pos)| DrawnNode { pos, ..n })
            .collect();
        g
    }
}

/// A node's id inside its graph entity (unique there).
fn node_id(key: &NodeKey) -> String {
    match key {
        NodeKey::Robot(id) => id.clone(),
        NodeKey::Component { robot, index } => format!("{robot}#{index}"),
        NodeKey::Object(id) => id.clone(),
    }
}

fn drawn_node(n: &Node) -> DrawnNode {
    let id = node_id(&n.key());
    match n {
        Node::Robot(r) => DrawnNode {
            label: match r.tower_position {
                Some(p) => format!("{} ({}, tower {p})", r.id, r.model),
                None => format!("{} ({})", r.id, r.model),
            },
            color: [40, 90, 255, 255],
            id,
            pos: [0.0; 2],
        },
        Node::Component(c) => {
            // Under its robot in the graph: no need to repeat the robot's id.
            let mut label = format!(
                "{} lv{} t{}",
                c.component.domain, c.component.level, c.component.kind
            );
            if c.component.count > 1 {
                label.push_str(&format!(" x{}", c.component.count));
            }
            if !c.usable {
                label.push_str(" (unusable)");
            }
            DrawnNode {
                label,
                color: if c.usable {
                    domain_color(c.component.domain)
                } else {
                    [120, 120, 120, 255]
                },
                id,
                pos: [0.0; 2],
            }
        }
        Node::Object(o) => DrawnNode {
            label: if o.attributes.hot {
                format!("{} (hot)", short_object_name(&o.id))
            } else {
                short_object_name(&o.id).to_string()
            },
            color: object_color(&o.attributes.kind, o.attributes.hot),
            id,
            pos: [0.0; 2],
        },
    }
}

/// Job progress in a team's graph: boxes resting on a place.
pub(crate) fn boxes_placed(odkg: &Odkg) -> usize {
    let kind = |key: &NodeKey| match odkg.node(key) {
        Some(Node::Object(o)) => Some(o.attributes.kind.clone()),
        _ => None,
    };
    odkg.edges()
        .iter()
        .filter(|e| e.relation == Relation::On)
        .filter(|e| {
            kind(&e.from) == Some(ObjectKind::Box) && kind(&e.to) == Some(ObjectKind::Place)
        })
        .count()
}
