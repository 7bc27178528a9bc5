//! Force-based driving (module doc of [`super`], MoveTo): the forces on a driving robot, the
//! hard limits on its steps, one step of a move (along the way [`super::nav`] plans, giving
//! way by its rule).

use super::nav::{Yield, WALLED_IN_S};
use super::vector::{add, dist, dot, norm, right_of, scale, sub};
use super::{Running, World, STALL_S};
use capmesh_protocol::messages::driver_to_robot::Seen;
use capmesh_protocol::Domain;
use rand::Rng;

impl World {
    pub(super) fn check_move(&self, id: &str, goal: [f64; 2], within: f64) -> Result<(), String> {
        let r = &self.robots[id];
        if !(goal[0].is_finite() && goal[1].is_finite() && within.is_finite() && within >= 0.0) {
            return Err(format!(
                "robot `{id}`: MoveTo goal {goal:?} within {within} is not a finite goal and distance"
            ));
        }
        if let Some(carrier) = &r.below {
            return Err(format!(
                "robot `{id}` is carried by `{carrier}`: only the bottom of a tower drives"
            ));
        }
        let has_wheels = r
            .spec
            .model
            .components
            .iter()
            .any(|c| c.domain == Domain::Locomotion);
        let speed = r.spec.model.speed_units_per_s;
        if !(has_wheels && speed.is_finite() && speed > 0.0) {
            return Err(format!(
                "robot `{id}` (model {}) cannot drive: {}",
                r.spec.model.name,
                if has_wheels {
                    format!("its speed is {speed} units/s")
                } else {
                    "it has no locomotion component".to_string()
                }
            ));
        }
        Ok(())
    }

    /// Whether an edge at boundary point `q` (of a platform) is too high to cross.
    pub(super) fn wall_at(&self, q: [f64; 2], outward: [f64; 2]) -> bool {
        let eps = 1e-6;
        let inside = self.floor_at(sub(q, scale(outward, eps)));
        let outside = self.floor_at(add(q, scale(outward, eps)));
        (inside - outside).abs() > self.cfg.max_step_units + 1e-9
    }

    /// The total force on a robot at `p` heading for `goal` (unit attraction `att`). A table
    /// whose disc holds the goal, or a robot standing on it, is where the robot is going (to
    /// grasp from it, dock with it): it does not repel, or the robot would
    /// settle outside reach (the goal-non-reachable-with-obstacle-nearby case of potential
    /// fields); the hard limit of [`World::step_allowed`] still keeps the robot off it.
    /// Without `statics` only moving robots with the right of way (a lower id) repel: the
    /// standing ones, tables and platform edges are on the planned way's map already, and
    /// the other moving robots give way to this one.
    pub(super) fn force(
        &mut self,
        id: &str,
        p: [f64; 2],
        att: [f64; 2],
        goal: [f64; 2],
        statics: bool,
    ) -> [f64; 2] {
        let range = self.cfg.repulsion_range_units.max(1e-6);
        let r = self.cfg.robot_radius_units;
        let mut f = att;
        let repel = |f: &mut [f64; 2], q: [f64; 2], surface: f64| {
            if surface >= range {
                return;
            }
            let v = sub(p, q);
            let n = norm(v);
            if n < 1e-12 {
                return;
            }
            let away = scale(v, 1.0 / n);
            let w = ((range - surface) / range).clamp(0.0, 2.0);
            let t0 = right_of(away);
            let side = dot(t0, att);
            let tangent = if side.abs() < 1e-3 {
                right_of(att)
            } else if side > 0.0 {
                t0
            } else {
                scale(t0, -1.0)
            };
            let gate = (-dot(away, att)).max(0.0);
            *f = add(*f, scale(add(away, scale(tangent, gate)), w));
        };
        // The index gives a superset of the robots and tables within reach, in id order: the
        // same sum as over every body.
        for other in self.robot_index.near(p, range + 2.0 * r) {
            let o = &self.robots[other];
            // On the way, only moving robots with the right of way repel (the others give
            // way, and the hard limit keeps them apart).
            if other == id
                || o.below.is_some()
                || !(statics || (other < id && self.is_mover(other)))
            {
                continue;
            }
            let q = [o.pose[0], o.pose[1]];
            if dist(goal, q) <= r {
                // The robot it is going to (to dock with it).
                continue;
            }
            repel(&mut f, q, dist(p, q) - 2.0 * r);
        }
        if statics {
            let tr = self.cfg.table_radius_units;
            for t in self.tables_near(p, range + tr + r) {
                if dist(goal, t) <= tr {
                    // The table it is going to (the goal, a box on it, is on its disc).
                    continue;
                }
                repel(&mut f, t, dist(p, t) - tr - r);
            }
            for pl in &self.cfg.platforms {
                let outside = !pl.contains(p);
                let q = if outside {
                    [
                        p[0].clamp(pl.min[0], pl.max[0]),
                        p[1].clamp(pl.min[1], pl.max[1]),
                    ]
                } else {
                    // The nearest edge from inside.
                    let cands = [
                        ([pl.min[0], p[1]], p[0] - pl.min[0]),
                        ([pl.max[0], p[1]], pl.max[0] - p[0]),
                        ([p[0], pl.min[1]], p[1] - pl.min[1]),
                        ([p[0], pl.max[1]], pl.max[1] - p[1]),
                    ];
                    cands
                        .iter()
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                        .map_or(p, |c| c.0)
                };
                let v = sub(p, q);
                let n = norm(v);
                if n < 1e-9 || n - r >= range {
                    continue;
                }
                let outward = if outside {
                    scale(v, 1.0 / n)
                } else {
                    scale(v, -1.0 / n)
                };
                if self.wall_at(q, outward) {
                    repel(&mut f, q, n - r);
                }
            }
        }
        let u: f64 = self.rng.random_range(-1.0..=1.0);
        add(f, scale(right_of(att), self.cfg.perturbation * u))
    }

    /// A step from `from` to `to` is allowed: no closer than `2 r` to another tower or
    /// `table radius + r` to a table (unless it moves away), no edge higher than the step.
    pub(super) fn step_allowed(&self, id: &str, from: [f64; 2], to: [f64; 2]) -> bool {
        let r = self.cfg.robot_radius_units;
        if (self.floor_at(to) - self.floor_at(from)).abs() > self.cfg.max_step_units + 1e-9 {
            return false;
        }
        let blocked = |q: [f64; 2], min: f64| {
            let dn = dist(to, q);
            dn < min && dn < dist(from, q)
        };
        for other in self.robot_index.near(to, 2.0 * r) {
            let o = &self.robots[other];
            if other == id || o.below.is_some() {
                continue;
            }
            if blocked([o.pose[0], o.pose[1]], 2.0 * r) {
                return false;
            }
        }
        let tr = self.cfg.table_radius_units;
        !self
            .tables_near(to, tr + r)
            .into_iter()
            .any(|t| blocked(t, tr + r))
    }

    /// The direction straight away from the towers and tables robot `id` at `p` stands
    /// closer to than the hard limit allows (the sum of the directions away from each), if
    /// any.
    pub(super) fn way_out(&self, id: &str, p: [f64; 2]) -> Option<[f64; 2]> {
        let r = self.cfg.robot_radius_units;
        let tr = self.cfg.table_radius_units;
        let mut out = [0.0, 0.0];
        let mut away = |q: [f64; 2], limit: f64| {
            let v = sub(p, q);
            let n = norm(v);
            if n < limit && n > 1e-9 {
                out = add(out, scale(v, 1.0 / n));
            }
        };
        for other in self.robot_index.near(p, 2.0 * r) {
            let o = &self.robots[other];
            if other != id && o.below.is_none() {
                away([o.pose[0], o.pose[1]], 2.0 * r);
            }
        }
        for t in self.tables_near(p, tr + r) {
            away(t, tr + r);
        }
        let n = norm(out);
        (n > 1e-9).then(|| scale(out, 1.0 / n))
    }

    /// One step of a MoveTo for the bottom robot `id`; `Some` when the move ended. The
    /// robot follows its planned way (module doc of [`super::nav`]), by the force field
    /// toward the goal itself for the last metres, gives way by the yield rule, and plans
    /// again when it stalls.
    pub(super) fn drive(
        &mut self,
        id: &str,
        goal: [f64; 2],
        within: f64,
        deadline_step: u64,
    ) -> Option<Result<Vec<Seen>, String>> {
        let (pose, speed) = {
            let r = &self.robots[id];
            (r.pose, r.spec.model.speed_units_per_s)
        };
        let p = [pose[0], pose[1]];
        let to_goal = sub(goal, p);
        let d = norm(to_goal);
        if d <= within + 1e-9 {
            self.nav.remove(id);
            return Some(Ok(Vec::new()));
        }
        if self.robots[id].battery_pct <= 0.0 {
            self.nav.remove(id);
            return Some(Err(format!(
                "robot `{id}`'s battery is empty: it stopped {d:.2} units from the goal"
            )));
        }
        let step = self.step_count;
        if let Err((since, reason)) = self.way(id, goal, within) {
            // No way (yet): stand still, try again, give up after a while.
            if step.saturating_sub(since) >= self.steps_for(WALLED_IN_S) || step >= deadline_step {
                self.nav.remove(id);
                return Some(Err(reason));
            }
            return None;
        }
        let (carrot, final_mode, left) = self.carrot(id, p, goal, within)?;
        let toward = if final_mode { goal } else { carrot };
        let v = sub(toward, p);
        let att = if norm(v) > 1e-9 {
            scale(v, 1.0 / norm(v))
        } else {
            scale(to_goal, 1.0 / d)
        };
        let mut f = self.force(id, p, att, goal, final_mode);
        if norm(f) < 1e-9 {
            f = right_of(att);
        }
        let rule = self.yield_rule(id, p, att);
        let giving_way = rule != Yield::Go;
        // Stalled (no 0.05 further along the way for STALL_S): on the way, plan again; in the
        // last metres (a local minimum of the field), first follow the obstacle's boundary,
        // keeping it on the left (the "bug" escape), then plan again.
        let stall_steps = self.steps_for(STALL_S);
        let stuck_for = self.steps_without_progress(id, left, giving_way);
        if stuck_for > stall_steps {
            if final_mode && stuck_for <= 2 * stall_steps {
                f = add(scale(right_of(att), 1.0), scale(att, 0.2));
            } else {
                self.replan(id, goal, within, final_mode);
            }
        }
        if giving_way {
            // Giving way costs no time of the move's deadline.
            if let Some(Running::Move { deadline_step, .. }) = self
                .robots
                .get_mut(id)
                .and_then(|r| r.action.as_mut())
                .map(|a| &mut a.1)
            {
                *deadline_step += 1;
            }
        }
        let dir = scale(f, 1.0 / norm(f));
        let len = (speed * self.cfg.dt_s).min(d);
        let rotate = |v: [f64; 2], a: f64| {
            let (s, c) = a.sin_cos();
            [v[0] * c - v[1] * s, v[0] * s + v[1] * c]
        };
        // The force's direction first; if a hard limit refuses it, turn it right, then left,
        // in 30 degree steps: sliding along what blocks the way. Stepping aside tries only
        // that direction and 30 degrees either side of it; waiting takes no step.
        let (from, turns): ([f64; 2], &[f64]) = match rule {
            Yield::Go => (
                dir,
                &[0.0, -30.0, 30.0, -60.0, 60.0, -90.0, 90.0, -120.0, 120.0],
            ),
            Yield::Aside(aside) => (aside, &[0.0, -30.0, 30.0]),
            Yield::Wait => (dir, &[]),
        };
        let mut candidates: Vec<[f64; 2]> = turns
            .iter()
            .map(|deg| add(p, scale(rotate(from, deg.to_radians()), len)))
            .collect();
        if rule != Yield::Wait {
            // Last, straight out of whatever it already stands too close to (a robot wedged
            // between two may leave only within a narrow angle).
            if let Some(out) = self.way_out(id, p) {
                candidates.push(add(p, scale(out, len)));
            }
        }
        let next = candidates
            .into_iter()
            .find(|c| dist(*c, p) > 1e-12 && self.step_allowed(id, p, *c));
        if let Some(next) = next {
            let moved = dist(next, p);
            let carried = self.stack_from(id).len() as f64;
            let heading = (next[1] - p[1]).atan2(next[0] - p[0]);
            if let Some(r) = self.robots.get_mut(id) {
                r.pose = [next[0], next[1], heading];
            }
            self.drain(id, moved * self.cfg.drain_pct_per_unit * carried);
            self.sync_tower(id);
            if dist(next, goal) <= within + 1e-9 {
                self.nav.remove(id);
                return Some(Ok(Vec::new()));
            }
            if self.robots[id].battery_pct <= 0.0 {
                self.nav.remove(id);
                return Some(Err(format!(
                    "robot `{id}`'s battery is empty: it stopped {:.2} units from the goal",
                    dist(next, goal)
                )));
            }
        }
        let deadline_step = match self.robots[id].action {
            Some((_, Running::Move { deadline_step, .. })) => deadline_step,
            _ => deadline_step,
        };
        if self.step_count >= deadline_step {
            self.nav.remove(id);
            let r = &self.robots[id];
            return Some(Err(format!(
                "robot `{id}` is stuck at [{:.2}, {:.2}], {:.2} units from the goal [{:.2}, {:.2}]",
                r.pose[0],
                r.pose[1],
                dist([r.pose[0], r.pose[1]], goal),
                goal[0],
                goal[1]
            )));
        }
        None
    }
}
