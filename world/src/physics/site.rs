//! Job sites on the floor (module doc of [`super`], Sites): laying out a job's ground,
//! table, place and boxes, clearing them, and what the world says about an object.

use super::World;
use capmesh_protocol::graph::{Edge, ObjectAttributes, ObjectKind, ObjectNode, Relation};
use capmesh_protocol::messages::to_robot::Site;
use capmesh_protocol::TaskSpec;

impl World {
    /// Lays out a job's site (see the module documentation) and returns it as the agent
    /// is told (`hot` false everywhere, `issued_s` now). A prefix used before replaces that
    /// site (boxes of it that robots hold are dropped from their grippers).
    pub fn add_site(
        &mut self,
        prefix: &str,
        task: &TaskSpec,
        table_at: [f64; 2],
        place_at: [f64; 2],
    ) -> Site {
        let _ = self.remove_site(prefix);
        let table_h = if task.table_height_units.is_finite() {
            task.table_height_units.max(0.0)
        } else {
            0.0
        };
        let floor_t = self.floor_at(table_at);
        let floor_p = self.floor_at(place_at);
        let node = |id: String, kind, size, weight, location, hot| ObjectNode {
            id,
            attributes: ObjectAttributes {
                kind,
                size,
                weight,
                location,
                hot,
            },
        };
        let ground = format!("{prefix}.ground");
        let table = format!("{prefix}.table");
        let place = format!("{prefix}.place");
        let mut nodes = vec![
            node(
                ground.clone(),
                ObjectKind::Ground,
                [0.0; 3],
                0.0,
                [table_at[0], 0.0, table_at[1]],
                false,
            ),
            node(
                table.clone(),
                ObjectKind::Table,
                [2.0, table_h, 2.0],
                20.0,
                [table_at[0], floor_t, table_at[1]],
                false,
            ),
            node(
                place.clone(),
                ObjectKind::Place,
                [3.0, 0.0, 3.0],
                0.0,
                [place_at[0], floor_p, place_at[1]],
                false,
            ),
        ];
        let mut on = vec![(table.clone(), ground.clone()), (place, ground)];
        for i in 1..=task.boxes {
            let id = format!("{prefix}.box{i}");
            nodes.push(node(
                id.clone(),
                ObjectKind::Box,
                [0.5; 3],
                1.0,
                [table_at[0], floor_t + table_h, table_at[1]],
                i <= task.hot_boxes,
            ));
            on.push((id, table.clone()));
        }
        let mut relations = Vec::with_capacity(on.len());
        for (from, to) in on {
            if let Ok(e) = Edge::objects(Relation::On, &from, &to) {
                relations.push(e);
            }
            self.on.insert(from, to);
        }
        self.sites.insert(
            prefix.to_string(),
            nodes.iter().map(|n| n.id.clone()).collect(),
        );
        for n in &nodes {
            self.objects.insert(n.id.clone(), n.clone());
            if n.attributes.kind == ObjectKind::Table {
                self.table_index
                    .put(&n.id, [n.attributes.location[0], n.attributes.location[2]]);
            }
        }
        self.objects_dirty = true;
        for n in &mut nodes {
            n.attributes.hot = false;
        }
        Site {
            objects: nodes,
            relations,
            issued_s: self.now_s(),
        }
    }

    /// Clears a job's site from the floor (its table stops being an obstacle; boxes robots
    /// hold are dropped). True when there was one.
    pub fn remove_site(&mut self, prefix: &str) -> bool {
        let Some(ids) = self.sites.remove(prefix) else {
            return false;
        };
        for id in ids {
            self.objects.remove(&id);
            self.table_index.remove(&id);
            self.on.remove(&id);
            if let Some((robot, _)) = self.held.remove(&id) {
                if let Some(r) = self.robots.get_mut(&robot) {
                    r.holding.retain(|(_, o)| o != &id);
                    self.dirty.insert(robot);
                }
            }
        }
        self.objects_dirty = true;
        true
    }

    /// An object as it is now (held boxes are located at their gripper).
    pub fn object(&self, id: &str) -> Option<&ObjectNode> {
        self.objects.get(id)
    }

    /// What an object rests on (`None` while held, and for the ground).
    pub fn support_of(&self, id: &str) -> Option<&str> {
        self.on.get(id).map(String::as_str)
    }

    /// Who holds an object, with which component.
    pub fn holder_of(&self, id: &str) -> Option<(&str, u32)> {
        self.held.get(id).map(|(r, c)| (r.as_str(), *c))
    }

    /// Puts `object` on `support` at once, where a release would land it: for tests that
    /// start from a half-done job.
    #[cfg(test)]
    pub(crate) fn put_on(&mut self, object: &str, support: &str) {
        self.on.remove(object);
        let k = self.on.values().filter(|s| *s == support).count();
        let at = capmesh_core::rules::landing_units(&self.objects[support].attributes, k);
        if let Some(o) = self.objects.get_mut(object) {
            o.attributes.location = at;
        }
        self.on.insert(object.to_string(), support.to_string());
        self.objects_dirty = true;
    }
}
