//! The team's view of the job (module doc of [`super`], "Knowledge"): what the ODKG says of
//! the objects, what rests on what, who observed what and which gripper holds what, read
//! once per decision of a lane.

use crate::control::ComponentRef;
use crate::odkg::{JobGraph, Node, NodeKey, ObjectAttributes, ObjectNode, Odkg, Relation};
use std::collections::{BTreeMap, BTreeSet};

/// What the team knows of the job, read once per decision.
pub(super) struct View<'a> {
    pub(super) knowledge: &'a Odkg,
    pub(super) objects: BTreeMap<String, ObjectAttributes>,
    /// `a on b`.
    pub(super) support: BTreeMap<String, String>,
    /// The components that observed each object.
    pub(super) observers: BTreeMap<String, Vec<ComponentRef>>,
    /// What each component is in contact with.
    pub(super) contact: BTreeMap<ComponentRef, Vec<String>>,
    /// Objects some component is in contact with.
    pub(super) held: BTreeSet<String>,
}

impl<'a> View<'a> {
    pub(super) fn new(knowledge: &'a Odkg, site: &JobGraph) -> Self {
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

    pub(super) fn object(&self, id: &str) -> Result<ObjectNode, String> {
        self.objects
            .get(id)
            .map(|a| ObjectNode {
                id: id.into(),
                attributes: a.clone(),
            })
            .ok_or_else(|| format!("the team knows of no object {id}"))
    }

    pub(super) fn is_hot(&self, id: &str) -> bool {
        self.objects.get(id).is_some_and(|a| a.hot)
    }

    pub(super) fn located(&self, id: &str) -> bool {
        self.observers.get(id).is_some_and(|o| !o.is_empty())
    }

    pub(super) fn hot_set(&self) -> BTreeSet<String> {
        self.objects
            .iter()
            .filter(|(_, a)| a.hot)
            .map(|(id, _)| id.clone())
            .collect()
    }
}
