//! The translation between the planner's steps and the ODKG (module doc of [`super`],
//! "Knowledge"): a site as observations (`G^job_initial`), an action's outcome as job-layer
//! changes, and `G^job_goal` from object kinds.

use super::Step;
use crate::odkg::{Edge, JobGraph, Node, NodeKey, ObjectKind, Observation, Odkg, Relation};
use crate::rules;
use capmesh_protocol::messages::driver_to_robot::Outcome;
use capmesh_protocol::messages::robot_to_driver::Command;
use capmesh_protocol::messages::to_robot::Site;
use std::collections::BTreeSet;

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
                ObjectKind::Box => match rules::goal_support_kind(hot.contains(id)) {
                    ObjectKind::Table => rests_on(id, ObjectKind::Table).or_else(|| table.clone()),
                    _ => place.clone(),
                },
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
