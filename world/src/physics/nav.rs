//! Navigation for `MoveTo` (module doc of [`super`], MoveTo): the way a driving robot plans
//! around what stands on the floor, and the rule by which moving robots give way to each
//! other.
//!
//! - **The map.** A grid of [`NAV_CELL_UNITS`] cells over the box around the robot and its
//!   goal, [`NAV_MARGINS_UNITS`] wider on every side (the first margin, then the second when
//!   the first finds no way; a long trip takes coarser cells, at most [`NAV_MAX_CELLS`]).
//!   A cell is *blocked* where the world's hard limit would keep the robot's centre out:
//!   closer than `2 * robot radius` to a tower standing on the floor (idle, or doing a timed
//!   action; moving robots are not on the map, the force field and the yield rule handle
//!   them), or than `table radius + robot radius` to a table. Cells within
//!   [`CLEARANCE_UNITS`] of a blocked one cost more, so ways keep clear of obstacles where
//!   they can. Two cells whose floors differ by more than the world's `max_step_units` are
//!   not neighbours (platform edges). An obstacle the robot already stands too close to, or
//!   within a cell of, is shrunk to leave it a cell of room (the hard limit lets a robot
//!   move away; two robots it is pressed between would otherwise wall it in).
//! - **The way.** A* (the `pathfinding` crate) over the 8-neighbour grid, without cutting
//!   corners, from the robot's cell to any free cell within `within` (plus three quarters
//!   of a cell) of the goal; its last point is pulled toward the goal to `within` - 0.05
//!   (or is the goal itself when the goal is free). The cells are then string-pulled into
//!   straight segments that cross no blocked (nor, unless they start or end there, nearly
//!   blocked) cell and no edge.
//! - **No way.** When the largest map holds no way, the robot does not move, tries again
//!   every [`REPLAN_S`] (standing robots may leave), and fails after [`WALLED_IN_S`]: with
//!   *walled in* and the obstacles that enclose it when the cells it can reach are closed
//!   (they do not touch the map's border), or with *no way* to the goal otherwise.
//! - **Re-planning.** A robot that has not got 0.05 units further along its way for
//!   [`super::STALL_S`] plans again from where it is, with the moving robots within
//!   [`REPLAN_MOVERS_UNITS`] on the map as well (they blocked it); when that leaves no way,
//!   the way among standing obstacles only.
//! - **Yield rule.** A moving tower gives way to every moving tower whose bottom's id comes
//!   before its own bottom's id (the lower id has the right of way). When such a robot is
//!   within [`YIELD_RANGE_UNITS`] (centre to centre) and ahead of it (within 60 degrees of
//!   the direction to its next waypoint), it waits; if that robot is also heading at it, within its
//!   lane (less than `2 * robot radius` + 0.2 from the line it drives along), it steps aside
//!   out of that lane instead. Steps spent giving way do not count toward the move's
//!   deadline. Waiting only ever waits for a lower id, so no robots wait for each other in a
//!   circle: the lowest id of any group always drives.

use super::vector::{add, dist, dot, norm, right_of, scale, sub};
use super::{Running, World};
use pathfinding::prelude::{astar, bfs_reach};
use std::collections::BTreeSet;

/// The side of a cell of the planner's map.
pub const NAV_CELL_UNITS: f64 = 0.25;
/// The most cells one map may have (a longer trip takes coarser cells).
pub const NAV_MAX_CELLS: usize = 160_000;
/// How much wider than the box around the robot and its goal the map is: the first try,
/// then the second.
pub const NAV_MARGINS_UNITS: [f64; 2] = [6.0, 20.0];
/// Cells this close to a blocked cell cost more.
pub const CLEARANCE_UNITS: f64 = 0.4;
/// Cells this close to a blocked cell are *nearly blocked*: a straight segment of a way
/// crosses them only when it starts or ends in one.
pub const NEAR_UNITS: f64 = 0.1;
/// A waypoint counts as passed this close.
pub const WAYPOINT_REACHED_UNITS: f64 = 0.3;
/// On the last segment of its way and this close to the goal (beyond `within`), a robot
/// drives by the force field toward the goal itself, every obstacle repelling.
pub const FINAL_APPROACH_UNITS: f64 = 2.0;
/// When re-planning after a stall, moving robots this close are put on the map.
pub const REPLAN_MOVERS_UNITS: f64 = 4.0;
/// A robot without a way tries again this often (simulated s).
pub const REPLAN_S: f64 = 1.0;
/// A robot without a way for this long (simulated s) fails.
pub const WALLED_IN_S: f64 = 10.0;
/// A moving robot gives way to a moving robot of a lower id this close, centre to centre
/// (where their surfaces come within the default repulsion range).
pub const YIELD_RANGE_UNITS: f64 = 2.3;

/// A way from where the robot was to its goal, and how far along it the robot is.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Route {
    /// The points to drive through, the last one within reach of the goal.
    pub(super) waypoints: Vec<[f64; 2]>,
    /// `tail[k]`: the length of the way from `waypoints[k]` to its end.
    tail: Vec<f64>,
    /// The waypoint driven to now.
    pub(super) next: usize,
    /// The least way left so far, and the step it was reached.
    best_left: f64,
    best_at: u64,
    /// The force field may take over for the last metres (off after it stalled there).
    final_ok: bool,
    /// The way's length when it was planned.
    pub(super) length_units: f64,
}

impl Route {
    fn new(waypoints: Vec<[f64; 2]>, from: [f64; 2], step: u64) -> Route {
        let mut tail = vec![0.0; waypoints.len()];
        for k in (0..waypoints.len().saturating_sub(1)).rev() {
            tail[k] = tail[k + 1] + dist(waypoints[k], waypoints[k + 1]);
        }
        let length_units = waypoints.first().map_or(0.0, |w| dist(from, *w))
            + tail.first().copied().unwrap_or(0.0);
        Route {
            waypoints,
            tail,
            next: 0,
            best_left: f64::INFINITY,
            best_at: step,
            final_ok: true,
            length_units,
        }
    }

    fn left(&self, p: [f64; 2]) -> f64 {
        dist(p, self.waypoints[self.next]) + self.tail[self.next]
    }
}

/// What a driving robot knows of its way.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Nav {
    /// A way to follow.
    Route(Route),
    /// No way since `since`; the next try at `retry_at`.
    NoWay {
        since: u64,
        retry_at: u64,
        reason: String,
    },
}

/// What the yield rule tells a driving robot to do this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Yield {
    /// Drive on.
    Go,
    /// Stand still: a robot with the right of way is ahead.
    Wait,
    /// Step this way, out of the lane of a robot with the right of way heading at it.
    Aside([f64; 2]),
}

const FREE: u8 = 0;
const SOFT: u8 = 1;
const NEAR: u8 = 2;
const HARD: u8 = 3;

type Cell = (i32, i32);

/// Why a map holds no way.
enum NoWay {
    /// The cells the robot can reach are closed, by these obstacles.
    Enclosed(Vec<String>),
    /// They reach the map's border: the goal is not reachable within this map.
    Open,
}

/// One map (see the module documentation).
struct Map {
    min: [f64; 2],
    cell: f64,
    nx: i32,
    nz: i32,
    level: Vec<u8>,
    /// For a blocked cell: the obstacle that blocks it (an index into `names`).
    owner: Vec<u32>,
    names: Vec<String>,
    /// The floor's height at each cell's centre (empty: a flat floor).
    floor: Vec<f64>,
    max_step: f64,
    start: Cell,
}

impl Map {
    fn centre(&self, c: Cell) -> [f64; 2] {
        [
            self.min[0] + (f64::from(c.0) + 0.5) * self.cell,
            self.min[1] + (f64::from(c.1) + 0.5) * self.cell,
        ]
    }

    fn cell_of(&self, p: [f64; 2]) -> Cell {
        let x = ((p[0] - self.min[0]) / self.cell).floor() as i64;
        let z = ((p[1] - self.min[1]) / self.cell).floor() as i64;
        (
            x.clamp(0, i64::from(self.nx - 1)) as i32,
            z.clamp(0, i64::from(self.nz - 1)) as i32,
        )
    }

    fn inside(&self, c: Cell) -> bool {
        c.0 >= 0 && c.1 >= 0 && c.0 < self.nx && c.1 < self.nz
    }

    fn idx(&self, c: Cell) -> usize {
        c.1 as usize * self.nx as usize + c.0 as usize
    }

    fn level(&self, c: Cell) -> u8 {
        if c == self.start {
            return self.level[self.idx(c)].min(NEAR);
        }
        self.level[self.idx(c)]
    }

    fn floor(&self, c: Cell) -> f64 {
        if self.floor.is_empty() {
            0.0
        } else {
            self.floor[self.idx(c)]
        }
    }

    fn step_ok(&self, a: Cell, b: Cell) -> bool {
        (self.floor(a) - self.floor(b)).abs() <= self.max_step + 1e-9
    }

    fn on_border(&self, c: Cell) -> bool {
        c.0 == 0 || c.1 == 0 || c.0 == self.nx - 1 || c.1 == self.nz - 1
    }

    /// The neighbours a robot in `c` can drive to, with their cost (10 a side, 14 a
    /// diagonal, more near obstacles); no corner is cut.
    fn successors(&self, c: Cell) -> Vec<(Cell, u32)> {
        let mut out = Vec::with_capacity(8);
        let open = |n: Cell| self.inside(n) && self.level(n) < HARD && self.step_ok(c, n);
        for (dx, dz) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let n = (c.0 + dx, c.1 + dz);
            if !open(n) {
                continue;
            }
            let diagonal = dx != 0 && dz != 0;
            if diagonal && !(open((c.0 + dx, c.1)) && open((c.0, c.1 + dz))) {
                continue;
            }
            let base = if diagonal { 14 } else { 10 };
            let penalty = match self.level(n) {
                NEAR => 10,
                SOFT => 4,
                _ => 0,
            };
            out.push((n, base + penalty));
        }
        out
    }

    /// The segment `a`-`b` crosses no blocked cell, no nearly blocked one unless `a` or `b`
    /// is in one, and no edge.
    fn clear(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let allowed = SOFT
            .max(self.level(self.cell_of(a)))
            .max(self.level(self.cell_of(b)))
            .min(NEAR);
        let n = ((dist(a, b) / (self.cell / 3.0)).ceil() as usize).max(1);
        let mut prev = self.cell_of(a);
        for k in 1..=n {
            let t = k as f64 / n as f64;
            let c = self.cell_of(add(a, scale(sub(b, a), t)));
            if self.level(c) > allowed || !self.step_ok(prev, c) {
                return false;
            }
            prev = c;
        }
        true
    }

    /// The way from `p` to within `within` of `goal` (see the module documentation).
    fn search(&self, p: [f64; 2], goal: [f64; 2], within: f64) -> Result<Vec<[f64; 2]>, NoWay> {
        let goal_cell = self.cell_of(goal);
        let goal_free =
            dist(self.centre(goal_cell), goal) < self.cell && self.level(goal_cell) < HARD;
        let pull = |end: [f64; 2]| {
            if goal_free {
                return goal;
            }
            let v = sub(end, goal);
            let n = norm(v);
            let r = (within - 0.05).max(0.0);
            if n < 1e-9 || r <= 0.0 {
                goal
            } else {
                add(goal, scale(v, r.min(n) / n))
            }
        };
        // The common case: straight there.
        let direct = pull(p);
        if self.clear(p, direct) {
            return Ok(vec![direct]);
        }
        let reach = within + 0.75 * self.cell;
        let success = |c: &Cell| self.level(*c) < HARD && dist(self.centre(*c), goal) <= reach;
        let heuristic = |c: &Cell| {
            let left = (dist(self.centre(*c), goal) - reach).max(0.0);
            (10.0 * left / self.cell).floor() as u32
        };
        let Some((cells, _)) = astar(&self.start, |c| self.successors(*c), heuristic, success)
        else {
            return Err(self.why_not());
        };
        let mut points: Vec<[f64; 2]> = vec![p];
        points.extend(cells.iter().skip(1).map(|c| self.centre(*c)));
        let last = points[points.len() - 1];
        let end = pull(last);
        if dist(end, last) > 1e-9 {
            points.push(end);
        }
        // String-pulling.
        let mut out = Vec::new();
        let mut anchor = 0;
        while anchor + 1 < points.len() {
            let mut j = points.len() - 1;
            while j > anchor + 1 && !self.clear(points[anchor], points[j]) {
                j -= 1;
            }
            out.push(points[j]);
            anchor = j;
        }
        if out.is_empty() {
            out.push(end);
        }
        Ok(out)
    }

    /// Why there is no way: the obstacles around the cells the robot reaches, if those are
    /// closed.
    fn why_not(&self) -> NoWay {
        let reached: Vec<Cell> = bfs_reach(self.start, |c| {
            self.successors(*c)
                .into_iter()
                .map(|(n, _)| n)
                .collect::<Vec<_>>()
        })
        .collect();
        if reached.iter().any(|c| self.on_border(*c)) {
            return NoWay::Open;
        }
        let mut names = BTreeSet::new();
        let mut edges = false;
        for c in &reached {
            for (dx, dz) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                let n = (c.0 + dx, c.1 + dz);
                if !self.inside(n) {
                    continue;
                }
                if self.level(n) >= HARD {
                    if let Some(name) = self.names.get(self.owner[self.idx(n)] as usize) {
                        names.insert(name.clone());
                    }
                } else if !self.step_ok(*c, n) {
                    edges = true;
                }
            }
        }
        let mut names: Vec<String> = names.into_iter().collect();
        if names.len() > 8 {
            let more = names.len() - 8;
            names.truncate(8);
            names.push(format!("{more} more"));
            // (named in id order)
        }
        if edges {
            names.push(format!("platform edges higher than {:.2}", self.max_step));
        }
        NoWay::Enclosed(names)
    }
}

impl World {
    pub(super) fn is_mover(&self, id: &str) -> bool {
        self.robots.get(id).is_some_and(|r| {
            r.below.is_none() && matches!(r.action, Some((_, Running::Move { .. })))
        })
    }

    /// Plans a way for robot `id` from where it stands to within `within` of `goal`; with
    /// `movers_near`, the moving robots within [`REPLAN_MOVERS_UNITS`] are obstacles too
    /// (and when that leaves no way, the way among standing obstacles is taken).
    pub(super) fn plan_way(
        &self,
        id: &str,
        goal: [f64; 2],
        within: f64,
        movers_near: bool,
    ) -> Result<Route, String> {
        if movers_near {
            if let Ok(route) = self.plan_way_with(id, goal, within, true) {
                return Ok(route);
            }
        }
        self.plan_way_with(id, goal, within, false)
    }

    fn plan_way_with(
        &self,
        id: &str,
        goal: [f64; 2],
        within: f64,
        movers_near: bool,
    ) -> Result<Route, String> {
        let me = &self.robots[id];
        let p = [me.pose[0], me.pose[1]];
        let mut open = false;
        for margin in NAV_MARGINS_UNITS {
            let map = self.map(id, p, goal, margin, movers_near);
            match map.search(p, goal, within) {
                Ok(waypoints) => return Ok(Route::new(waypoints, p, self.step_count)),
                Err(NoWay::Enclosed(names)) => {
                    let by = if names.is_empty() {
                        "obstacles".to_string()
                    } else {
                        names.join(", ")
                    };
                    return Err(format!(
                        "robot `{id}` is walled in at [{:.2}, {:.2}] by {by}: no way to within {within:.2} of the goal [{:.2}, {:.2}]",
                        p[0], p[1], goal[0], goal[1]
                    ));
                }
                Err(NoWay::Open) => open = true,
            }
        }
        debug_assert!(open);
        let last = NAV_MARGINS_UNITS[NAV_MARGINS_UNITS.len() - 1];
        Err(format!(
            "robot `{id}` at [{:.2}, {:.2}] finds no way to within {within:.2} of the goal [{:.2}, {:.2}] within {last} units around both: the goal is walled in or cut off (by robots standing still, tables or platform edges)",
            p[0], p[1], goal[0], goal[1]
        ))
    }

    /// The map for robot `id` at `p` going to `goal` (module documentation, The map).
    fn map(&self, id: &str, p: [f64; 2], goal: [f64; 2], margin: f64, movers_near: bool) -> Map {
        let r = self.cfg.robot_radius_units;
        let min = [p[0].min(goal[0]) - margin, p[1].min(goal[1]) - margin];
        let max = [p[0].max(goal[0]) + margin, p[1].max(goal[1]) + margin];
        let (w, h) = (max[0] - min[0], max[1] - min[1]);
        let cell = NAV_CELL_UNITS.max((w * h / NAV_MAX_CELLS as f64).sqrt());
        let nx = ((w / cell).ceil() as i32).max(1);
        let nz = ((h / cell).ceil() as i32).max(1);
        let n = nx as usize * nz as usize;
        let mut map = Map {
            min,
            cell,
            nx,
            nz,
            level: vec![FREE; n],
            owner: vec![u32::MAX; n],
            names: Vec::new(),
            floor: Vec::new(),
            max_step: self.cfg.max_step_units,
            start: (0, 0),
        };
        map.start = map.cell_of(p);
        if !self.cfg.platforms.is_empty() {
            map.floor = (0..n)
                .map(|i| {
                    let c = ((i % nx as usize) as i32, (i / nx as usize) as i32);
                    self.floor_at(map.centre(c))
                })
                .collect();
        }
        let reach = 2.0 * r.max(self.cfg.table_radius_units) + CLEARANCE_UNITS;
        let (lo, hi) = (
            [min[0] - reach, min[1] - reach],
            [max[0] + reach, max[1] + reach],
        );
        let mut obstacles: Vec<([f64; 2], f64, String)> = Vec::new();
        for other in self.robot_index.within_box(lo, hi) {
            let o = &self.robots[other];
            if other == id || o.below.is_some() {
                continue;
            }
            let q = [o.pose[0], o.pose[1]];
            if self.is_mover(other) && !(movers_near && dist(p, q) <= REPLAN_MOVERS_UNITS) {
                continue;
            }
            obstacles.push((q, 2.0 * r, format!("robot `{other}`")));
        }
        for t in self.table_index.within_box(lo, hi) {
            if let Some(o) = self.objects.get(t) {
                let q = [o.attributes.location[0], o.attributes.location[2]];
                obstacles.push((q, self.cfg.table_radius_units + r, format!("table `{t}`")));
            }
        }
        for (q, hard, name) in obstacles {
            // One the robot already stands too close to, or touches (the world's hard limit
            // leaves robots pushed together exactly `hard` apart), leaves it a cell of room:
            // two discs that touch where the robot stands would leave it no free cell.
            let here = dist(p, q);
            let hard = if here < hard + cell {
                (here - cell).max(0.0)
            } else {
                hard
            };
            let owner = map.names.len() as u32;
            map.names.push(name);
            let outer = hard + CLEARANCE_UNITS;
            let c0 = map.cell_of([q[0] - outer, q[1] - outer]);
            let c1 = map.cell_of([q[0] + outer, q[1] + outer]);
            for x in c0.0..=c1.0 {
                for z in c0.1..=c1.1 {
                    let c = (x, z);
                    let d = dist(map.centre(c), q);
                    let level = if d < hard {
                        HARD
                    } else if d < hard + NEAR_UNITS {
                        NEAR
                    } else if d < outer {
                        SOFT
                    } else {
                        FREE
                    };
                    let i = map.idx(c);
                    if level > map.level[i] {
                        map.level[i] = level;
                        if level == HARD {
                            map.owner[i] = owner;
                        }
                    }
                }
            }
        }
        map
    }

    /// The yield rule (module documentation) for robot `id` at `p` wanting to go `dir`.
    pub(super) fn yield_rule(&self, id: &str, p: [f64; 2], dir: [f64; 2]) -> Yield {
        let lane = 2.0 * self.cfg.robot_radius_units + 0.2;
        let mut wait = false;
        for other in self.robot_index.near(p, YIELD_RANGE_UNITS) {
            if other >= id || !self.is_mover(other) {
                continue;
            }
            let o = &self.robots[other];
            let v = sub([o.pose[0], o.pose[1]], p);
            let d = norm(v);
            if !(1e-9..=YIELD_RANGE_UNITS).contains(&d) || dot(v, dir) <= 0.5 * d {
                continue;
            }
            let h = [o.pose[2].cos(), o.pose[2].sin()];
            let w = scale(v, -1.0);
            let coming = dot(h, w) > 0.5 * d;
            let lateral = h[0] * w[1] - h[1] * w[0];
            if coming && lateral.abs() < lane {
                // Out of its lane, on the side of it the robot is on (its right when
                // straight ahead).
                let aside = if lateral > 1e-3 {
                    scale(right_of(h), -1.0)
                } else {
                    right_of(h)
                };
                return Yield::Aside(aside);
            }
            wait = true;
        }
        if wait {
            Yield::Wait
        } else {
            Yield::Go
        }
    }

    /// Robot `id`'s way toward `goal`, planned when it has none and tried again when it had
    /// none; `Err` while there is none.
    pub(super) fn way(
        &mut self,
        id: &str,
        goal: [f64; 2],
        within: f64,
    ) -> Result<(), (u64, String)> {
        let step = self.step_count;
        match self.nav.get(id) {
            Some(Nav::Route(_)) => return Ok(()),
            Some(Nav::NoWay {
                since,
                retry_at,
                reason,
            }) if step < *retry_at => return Err((*since, reason.clone())),
            _ => {}
        }
        let since = match self.nav.get(id) {
            Some(Nav::NoWay { since, .. }) => *since,
            _ => step,
        };
        match self.plan_way(id, goal, within, true) {
            Ok(route) => {
                self.nav.insert(id.to_string(), Nav::Route(route));
                Ok(())
            }
            Err(reason) => {
                let retry_at = step + self.steps_for(REPLAN_S);
                self.nav.insert(
                    id.to_string(),
                    Nav::NoWay {
                        since,
                        retry_at,
                        reason: reason.clone(),
                    },
                );
                Err((since, reason))
            }
        }
    }

    /// Where robot `id` at `p` drives to now: the waypoint (passing those it reached) or,
    /// for the last metres, the goal itself by the force field (`true`); and how much of
    /// its way is left.
    pub(super) fn carrot(
        &mut self,
        id: &str,
        p: [f64; 2],
        goal: [f64; 2],
        within: f64,
    ) -> Option<([f64; 2], bool, f64)> {
        let Some(Nav::Route(route)) = self.nav.get_mut(id) else {
            return None;
        };
        while route.next + 1 < route.waypoints.len()
            && dist(p, route.waypoints[route.next]) < WAYPOINT_REACHED_UNITS
        {
            route.next += 1;
        }
        let last = route.next + 1 == route.waypoints.len();
        let final_mode = route.final_ok && last && dist(p, goal) <= within + FINAL_APPROACH_UNITS;
        Some((route.waypoints[route.next], final_mode, route.left(p)))
    }

    /// Keeps track of robot `id`'s progress along its way (`left` of it now) and returns
    /// for how many steps it has not got 0.05 units further. `waiting`: it gave way this
    /// step, which does not count.
    pub(super) fn steps_without_progress(&mut self, id: &str, left: f64, waiting: bool) -> u64 {
        let step = self.step_count;
        let Some(Nav::Route(route)) = self.nav.get_mut(id) else {
            return 0;
        };
        if left < route.best_left - 0.05 || waiting {
            route.best_left = route.best_left.min(left);
            route.best_at = step;
        }
        step.saturating_sub(route.best_at)
    }

    /// Plans again after a stall (with the moving robots near on the map); the force field
    /// no longer takes over the last metres when it stalled there.
    pub(super) fn replan(&mut self, id: &str, goal: [f64; 2], within: f64, stalled_in_final: bool) {
        let step = self.step_count;
        match self.plan_way(id, goal, within, true) {
            Ok(mut route) => {
                route.final_ok = !stalled_in_final;
                self.nav.insert(id.to_string(), Nav::Route(route));
            }
            Err(reason) => {
                let retry_at = step + self.steps_for(REPLAN_S);
                self.nav.insert(
                    id.to_string(),
                    Nav::NoWay {
                        since: step,
                        retry_at,
                        reason,
                    },
                );
            }
        }
    }
}
