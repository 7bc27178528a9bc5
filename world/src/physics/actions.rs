//! The timed actions (Detect, Grasp, Release, Assemble, Detach): their preconditions, checked
//! when an action is submitted and again when it ends, and their effects on the world. The
//! rules the planner shares come from [`capmesh_core::rules`].

use super::vector::{add, dist, xz};
use super::{Effect, Running, World};
use capmesh_core::rules;
use capmesh_protocol::graph::{ObjectKind, ObjectNode};
use capmesh_protocol::messages::driver_to_robot::Seen;
use capmesh_protocol::{Component, Domain, Method};
use std::collections::BTreeSet;

pub(super) fn kind_name(kind: &ObjectKind) -> String {
    match kind {
        ObjectKind::Box => "a box".into(),
        ObjectKind::Table => "a table".into(),
        ObjectKind::Place => "a place".into(),
        ObjectKind::Ground => "the ground".into(),
        ObjectKind::Other(name) => format!("a {name}"),
    }
}

impl World {
    pub(super) fn component(
        &self,
        id: &str,
        index: u32,
        domain: Domain,
    ) -> Result<&Component, String> {
        let r = &self.robots[id];
        let comps = &r.spec.model.components;
        let c = comps.get(index as usize).ok_or_else(|| {
            format!(
                "robot `{id}` has no component {index} (model {} has {} components)",
                r.spec.model.name,
                comps.len()
            )
        })?;
        if c.domain != domain {
            return Err(format!(
                "robot `{id}`'s component {index} is {}, not {domain}",
                c.domain
            ));
        }
        Ok(c)
    }

    pub(super) fn reach_height(&self, id: &str, c: &Component) -> f64 {
        self.base_height(id) + f64::from(c.position[1])
    }

    pub(super) fn check_reach(&self, id: &str, o: &ObjectNode) -> Result<(), String> {
        let r = &self.robots[id];
        let d =
            rules::floor_distance_units([r.pose[0], r.pose[1]], rules::floor_point(&o.attributes));
        let reach = rules::reach_units(&o.attributes, self.cfg.grasp_reach_units);
        if !rules::within(d, reach) {
            return Err(format!(
                "`{}` is out of reach of robot `{id}`: {d:.2} units away, reach {reach:.2}",
                o.id
            ));
        }
        Ok(())
    }

    pub(super) fn object_checked(&self, id: &str) -> Result<&ObjectNode, String> {
        self.objects
            .get(id)
            .ok_or_else(|| format!("no object `{id}` in the world"))
    }

    /// The preconditions of a timed action (`at_start`: when submitted; else when it ends).
    pub(super) fn check_effect(
        &self,
        id: &str,
        effect: &Effect,
        at_start: bool,
    ) -> Result<(), String> {
        match effect {
            Effect::Detect { component } => {
                self.component(id, *component, Domain::Perception)?;
                Ok(())
            }
            Effect::Grasp { component, object } => {
                let c = self.component(id, *component, Domain::Manipulation)?;
                let o = self.object_checked(object)?;
                if o.attributes.kind != ObjectKind::Box {
                    return Err(format!(
                        "robot `{id}` cannot grasp `{object}`: it is {}, not a box",
                        kind_name(&o.attributes.kind)
                    ));
                }
                if let Some((holder, hc)) = self.held.get(object) {
                    return Err(format!(
                        "robot `{id}` cannot grasp `{object}`: robot `{holder}`'s component {hc} holds it"
                    ));
                }
                let r = &self.robots[id];
                let holds = r.holding.iter().filter(|(i, _)| i == component).count() as u32;
                if holds >= c.count.max(1) {
                    return Err(format!(
                        "robot `{id}`'s component {component} already holds {holds} object(s), its most"
                    ));
                }
                self.check_reach(id, o)?;
                let reach = self.reach_height(id, c);
                let height = o.attributes.location[1];
                if !rules::gripper_reaches(reach, height) {
                    return Err(format!(
                        "`{object}` at height {height:.2} is too high for robot `{id}`'s component {component} (it reaches {reach:.2})"
                    ));
                }
                Ok(())
            }
            Effect::Release { component, onto } => {
                let c = self.component(id, *component, Domain::Manipulation)?;
                let r = &self.robots[id];
                if !r.holding.iter().any(|(i, _)| i == component) {
                    return Err(format!(
                        "robot `{id}`'s component {component} holds nothing to release"
                    ));
                }
                let o = self.object_checked(onto)?;
                if !rules::can_support(&o.attributes.kind) {
                    return Err(format!(
                        "robot `{id}` cannot release onto `{onto}`: it is {}, not a place or a table",
                        kind_name(&o.attributes.kind)
                    ));
                }
                self.check_reach(id, o)?;
                let reach = self.reach_height(id, c);
                let top = rules::top_units(&o.attributes);
                if !rules::gripper_reaches(reach, top) {
                    return Err(format!(
                        "the top of `{onto}` at height {top:.2} is too high for robot `{id}`'s component {component} (it reaches {reach:.2})"
                    ));
                }
                Ok(())
            }
            Effect::Assemble { onto } => self.check_assemble(id, onto, at_start),
            Effect::Detach => {
                let r = &self.robots[id];
                if r.below.is_none() {
                    return Err(format!(
                        "robot `{id}` stands on the floor: there is no tower to detach from"
                    ));
                }
                Ok(())
            }
        }
    }

    pub(super) fn check_assemble(
        &self,
        id: &str,
        onto: &str,
        at_start: bool,
    ) -> Result<(), String> {
        if id == onto {
            return Err(format!("robot `{id}` cannot assemble onto itself"));
        }
        if !self.robots.contains_key(onto) {
            return Err(format!(
                "robot `{id}` cannot assemble onto `{onto}`: no such robot in the world"
            ));
        }
        let me = &self.robots[id];
        if let Some(carrier) = &me.below {
            return Err(format!(
                "robot `{id}` is carried by `{carrier}`: it must stand on the floor to join a tower"
            ));
        }
        let tower = self.tower_of(onto);
        if tower.iter().any(|t| t == id) {
            return Err(format!("robot `{id}` is already in the tower of `{onto}`"));
        }
        let top_id = tower.last().cloned().unwrap_or_else(|| onto.to_string());
        let top = &self.robots[&top_id];
        let carrier_needs = rules::ports_needed(true);
        if top.spec.model.ports < carrier_needs {
            return Err(format!(
                "robot `{id}` cannot join the tower of `{onto}`: its top, `{top_id}`, has {} port(s) and a robot standing on it needs {carrier_needs}",
                top.spec.model.ports
            ));
        }
        let needed = rules::ports_needed(me.above.is_some());
        if me.spec.model.ports < needed {
            return Err(format!(
                "robot `{id}` has {} port(s): joining a tower needs {needed}",
                me.spec.model.ports
            ));
        }
        let connects = capmesh_core::tower::compatible(&me.spec, &top.spec, Method::Passive)
            || capmesh_core::tower::compatible(&me.spec, &top.spec, Method::Active);
        if !connects {
            return Err(format!(
                "robot `{id}` and `{top_id}` (the top of `{onto}`'s tower) share no connector standard"
            ));
        }
        let bottom = &self.robots[&tower[0]];
        let d = dist([me.pose[0], me.pose[1]], [bottom.pose[0], bottom.pose[1]]);
        if !rules::within(d, self.cfg.dock_range_units) {
            return Err(format!(
                "robot `{id}` is {d:.2} units from the tower of `{onto}`: the dock range is {:.2}",
                self.cfg.dock_range_units
            ));
        }
        if at_start {
            let joining = self.robots.iter().find(|(other, r)| {
                other.as_str() != id
                    && matches!(&r.action, Some((_, Running::Timed { effect: Effect::Assemble { onto: o }, .. }))
                        if self.tower_of(o).first() == tower.first())
            });
            if let Some((other, _)) = joining {
                return Err(format!(
                    "robot `{id}` cannot join the tower of `{onto}`: robot `{other}` is joining it"
                ));
            }
        }
        Ok(())
    }

    /// Ends a timed action: checks its preconditions again and applies it.
    pub(super) fn finish(&mut self, id: &str, effect: &Effect) -> Result<Vec<Seen>, String> {
        self.drain(id, self.cfg.drain_pct_per_action);
        self.check_effect(id, effect, false)?;
        match effect {
            Effect::Detect { component } => Ok(self.detect(id, *component)),
            Effect::Grasp { component, object } => {
                self.on.remove(object);
                self.held
                    .insert(object.clone(), (id.to_string(), *component));
                if let Some(r) = self.robots.get_mut(id) {
                    r.holding.push((*component, object.clone()));
                }
                self.objects_dirty = true;
                self.sync_held(id);
                Ok(Vec::new())
            }
            Effect::Release { component, onto } => {
                let r = self.robots.get_mut(id).ok_or("robot vanished")?;
                let pos = r
                    .holding
                    .iter()
                    .position(|(i, _)| i == component)
                    .ok_or_else(|| format!("robot `{id}`'s component {component} holds nothing"))?;
                let (_, object) = r.holding.remove(pos);
                self.held.remove(&object);
                let k = self.on.values().filter(|s| *s == onto).count();
                let at = rules::landing_units(&self.objects[onto].attributes, k);
                if let Some(o) = self.objects.get_mut(&object) {
                    o.attributes.location = at;
                }
                self.on.insert(object, onto.clone());
                self.objects_dirty = true;
                Ok(Vec::new())
            }
            Effect::Assemble { onto } => {
                let tower = self.tower_of(onto);
                let top = tower.last().cloned().unwrap_or_else(|| onto.clone());
                let bottom_pose = self.robots[&tower[0]].pose;
                if let Some(t) = self.robots.get_mut(&top) {
                    t.above = Some(id.to_string());
                }
                if let Some(me) = self.robots.get_mut(id) {
                    me.below = Some(top);
                    me.pose = bottom_pose;
                }
                self.sync_tower(&tower[0]);
                Ok(Vec::new())
            }
            Effect::Detach => {
                let below = self.robots[id].below.clone().ok_or("not carried")?;
                let bottom = self.bottom_of(id);
                let spot = self.detach_spot(&bottom).ok_or_else(|| {
                    format!("robot `{id}` cannot detach: no room beside the tower of `{bottom}`")
                })?;
                if let Some(b) = self.robots.get_mut(&below) {
                    b.above = None;
                }
                let heading = self.robots[&bottom].pose[2];
                if let Some(me) = self.robots.get_mut(id) {
                    me.below = None;
                    me.pose = [spot[0], spot[1], heading];
                }
                self.sync_tower(id);
                self.sync_tower(&bottom);
                Ok(Vec::new())
            }
        }
    }

    pub(super) fn detach_spot(&self, bottom: &str) -> Option<[f64; 2]> {
        let b = &self.robots[bottom];
        let centre = [b.pose[0], b.pose[1]];
        let floor = self.floor_at(centre);
        (0..8).find_map(|k| {
            let angle = b.pose[2] - std::f64::consts::FRAC_PI_2
                + f64::from(k) * std::f64::consts::FRAC_PI_4;
            let p = add(
                centre,
                [
                    self.cfg.detach_offset_units * angle.cos(),
                    self.cfg.detach_offset_units * angle.sin(),
                ],
            );
            let level = (self.floor_at(p) - floor).abs() <= self.cfg.max_step_units + 1e-9;
            let two_r = 2.0 * self.cfg.robot_radius_units;
            let free_of_robots = self.robot_index.near(p, two_r).into_iter().all(|other| {
                let r = &self.robots[other];
                other == bottom || r.below.is_some() || dist([r.pose[0], r.pose[1]], p) >= two_r
            });
            let table_clear = self.cfg.table_radius_units + self.cfg.robot_radius_units;
            let free_of_tables = self
                .tables_near(p, table_clear)
                .into_iter()
                .all(|t| dist(t, p) >= table_clear);
            (level && free_of_robots && free_of_tables).then_some(p)
        })
    }

    /// Where an object `half_units` wide (half its extent) dropped by a robot at floor pose
    /// `at` lands: just beyond the robot's edge, in the first of eight directions (from its
    /// front) that is level with it, clear of tables and other robots and of what was
    /// dropped with it (`taken`); under the robot when none is.
    pub(super) fn drop_spot(&self, at: [f64; 3], half_units: f64, taken: &[[f64; 2]]) -> [f64; 2] {
        let centre = [at[0], at[1]];
        let r = self.cfg.robot_radius_units;
        let out = r + half_units + 0.05;
        let floor = self.floor_at(centre);
        (0..8)
            .find_map(|k| {
                let angle = at[2] + f64::from(k) * std::f64::consts::FRAC_PI_4;
                let p = add(centre, [out * angle.cos(), out * angle.sin()]);
                let level = (self.floor_at(p) - floor).abs() <= self.cfg.max_step_units + 1e-9;
                let clear = r + half_units;
                let clear_of_robots = self.robot_index.near(p, clear).into_iter().all(|o| {
                    let q = self.robots[o].pose;
                    dist([q[0], q[1]], centre) < 1e-6 || dist([q[0], q[1]], p) >= clear
                });
                let table_clear = self.cfg.table_radius_units + half_units;
                let clear_of_tables = self
                    .tables_near(p, table_clear)
                    .into_iter()
                    .all(|t| dist(t, p) >= table_clear);
                let clear_of_taken = taken.iter().all(|t| dist(*t, p) >= 2.0 * half_units);
                (level && clear_of_robots && clear_of_tables && clear_of_taken).then_some(p)
            })
            .unwrap_or(centre)
    }

    pub(super) fn detect(&self, id: &str, component: u32) -> Vec<Seen> {
        let r = &self.robots[id];
        let Some(c) = r.spec.model.components.get(component as usize) else {
            return Vec::new();
        };
        let hot_known = rules::is_heat_sensor(c);
        let me = [r.pose[0], r.pose[1]];
        let mut ids: BTreeSet<&str> = BTreeSet::new();
        for (oid, o) in &self.objects {
            if o.attributes.kind == ObjectKind::Ground {
                continue;
            }
            let loc = xz(o.attributes.location);
            let dx = ((me[0] - loc[0]).abs() - o.attributes.size[0] / 2.0).max(0.0);
            let dz = ((me[1] - loc[1]).abs() - o.attributes.size[2] / 2.0).max(0.0);
            if dx.hypot(dz) <= self.cfg.sense_range_units + 1e-9 {
                ids.insert(oid);
            }
        }
        let supports: Vec<&str> = ids
            .iter()
            .filter_map(|o| self.on.get(*o).map(String::as_str))
            .collect();
        ids.extend(supports);
        ids.into_iter()
            .filter_map(|oid| self.objects.get(oid))
            .map(|o| {
                let mut object = o.clone();
                if !hot_known {
                    object.attributes.hot = false;
                }
                Seen {
                    on: self.on.get(&o.id).cloned(),
                    object,
                    hot_known,
                }
            })
            .collect()
    }
}
