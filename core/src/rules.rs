//! The world's rules, once: what the physics stub (`capmesh-world`) enforces and what the
//! Phase 2 planner ([`crate::plan`]) plans by. Both call these functions, so a plan that
//! the rules allow is an action the world accepts.
//!
//! Units: distances and heights are world units (`_units`); floor points are `[x, z]`;
//! heights are along `y`. An object's *half extent* is `max(size x, z) / 2`; its *top* is
//! its location's `y` plus its size's `y`.
//!
//! - **Reach** (grasp, release): the robot's centre within the object's half extent +
//!   [`REACH_MARGIN_UNITS`] on the floor, and the gripper at least as high as the box (its
//!   location `y`) or as the support's top.
//! - **Approach**: a `MoveTo` toward an object asks for [`approach_within_units`], a little
//!   inside the reach ([`APPROACH_SLACK_UNITS`]); toward a robot to dock, for
//!   [`DOCK_WITHIN_UNITS`]; docking needs [`DOCK_REACH_UNITS`] centre to centre.
//! - **Ports** (who may stand on whom): a member of a tower uses one port for what it stands
//!   on (the ground or the member below) and one for the member it carries
//!   ([`ports_needed`]); adjacent members share a connector standard ([`crate::tower`]).
//! - **Landing**: a released box lands on its support's top, the k-th box on a support in
//!   the k-th slot of a 3 x 3 grid ([`landing_units`]).
//! - **Heat**: a perception component of level >= 3 or type 3 tells heat
//!   ([`is_heat_sensor`]).
//! - **Goal**: a box is placed when it is `on` the place; a hot box belongs on its table
//!   ([`goal_support_kind`]); boxes are released onto places and tables only
//!   ([`can_support`]).

use capmesh_protocol::graph::{ObjectAttributes, ObjectKind};
use capmesh_protocol::{Component, Domain};

/// A grasp or release needs the robot's centre within the object's half extent plus this
/// (horizontal distance). The world's `grasp_reach_units` defaults to it.
pub const REACH_MARGIN_UNITS: f64 = 1.5;
/// How much closer than the reach a `MoveTo` toward an object asks to get: the robot stops
/// within half extent + [`REACH_MARGIN_UNITS`] - this, so the grasp or release that follows
/// has room to spare, yet a box at the centre of a table (radius 1, robot radius 0.4: no
/// closer than 1.4) is still reachable (0.25 + 1.5 - 0.2 = 1.55).
pub const APPROACH_SLACK_UNITS: f64 = 0.2;
/// Docking for `Assemble` needs the robots' centres this close. The world's
/// `dock_range_units` defaults to it.
pub const DOCK_REACH_UNITS: f64 = 1.6;
/// A `MoveTo` toward a robot to dock asks to end this close.
pub const DOCK_WITHIN_UNITS: f64 = 1.2;
// A docking approach ends inside the dock range.
const _: () = assert!(DOCK_WITHIN_UNITS < DOCK_REACH_UNITS);

/// Slack for floating-point distance and height comparisons.
pub const EPSILON_UNITS: f64 = 1e-9;
/// The distance between the slots of the landing grid ([`landing_units`]).
pub const SLOT_SPACING_UNITS: f64 = 0.6;

/// The 3 x 3 grid of slots on a support, centre first (in [`SLOT_SPACING_UNITS`]).
const SLOTS: [[f64; 2]; 9] = [
    [0.0, 0.0],
    [1.0, 0.0],
    [-1.0, 0.0],
    [0.0, 1.0],
    [0.0, -1.0],
    [1.0, 1.0],
    [-1.0, -1.0],
    [1.0, -1.0],
    [-1.0, 1.0],
];

/// Half the larger horizontal extent of an object: `max(size x, z) / 2`.
pub fn half_extent_units(a: &ObjectAttributes) -> f64 {
    a.size[0].max(a.size[2]) / 2.0
}

/// The height of an object's top: location `y` + size `y`.
pub fn top_units(a: &ObjectAttributes) -> f64 {
    a.location[1] + a.size[1]
}

/// An object's location on the floor, `[x, z]`.
pub fn floor_point(a: &ObjectAttributes) -> [f64; 2] {
    [a.location[0], a.location[2]]
}

/// The distance of two floor points.
pub fn floor_distance_units(p: [f64; 2], q: [f64; 2]) -> f64 {
    (p[0] - q[0]).hypot(p[1] - q[1])
}

/// How far from an object's location a robot's centre may be to grasp it or release onto
/// it: its half extent + `margin_units` (the world's reach; [`REACH_MARGIN_UNITS`] by
/// default).
pub fn reach_units(a: &ObjectAttributes, margin_units: f64) -> f64 {
    half_extent_units(a) + margin_units
}

/// `distance_units` is within `limit_units` (with [`EPSILON_UNITS`] to spare).
pub fn within(distance_units: f64, limit_units: f64) -> bool {
    distance_units <= limit_units + EPSILON_UNITS
}

/// A robot whose centre is at `robot` on the floor is within `margin_units` reach of the
/// object ([`reach_units`]).
pub fn in_reach(robot: [f64; 2], a: &ObjectAttributes, margin_units: f64) -> bool {
    within(
        floor_distance_units(robot, floor_point(a)),
        reach_units(a, margin_units),
    )
}

/// How close a `MoveTo` toward an object asks to get: a little inside the reach.
pub fn approach_within_units(a: &ObjectAttributes) -> f64 {
    reach_units(a, REACH_MARGIN_UNITS) - APPROACH_SLACK_UNITS
}

/// A gripper whose absolute height is `gripper_height_units` reaches `height_units` (a
/// box's location `y` to grasp it, a support's top to release onto it).
pub fn gripper_reaches(gripper_height_units: f64, height_units: f64) -> bool {
    gripper_height_units + EPSILON_UNITS >= height_units
}

/// The ports a member of a tower uses: one for what it stands on (the ground, or the member
/// below) and one more when it carries another member. A tower's bottom and middle members
/// use 2, its top 1 (the ground contact is the `g` term of eq. 19).
pub fn ports_needed(carries_a_member: bool) -> u32 {
    1 + u32::from(carries_a_member)
}

/// Where a released box lands: on its support's top, in the slot of the 3 x 3 grid (centre
/// first) taken by the `boxes_on_support`-th box resting there.
pub fn landing_units(support: &ObjectAttributes, boxes_on_support: usize) -> [f64; 3] {
    let slot = SLOTS[boxes_on_support % SLOTS.len()];
    [
        support.location[0] + slot[0] * SLOT_SPACING_UNITS,
        top_units(support),
        support.location[2] + slot[1] * SLOT_SPACING_UNITS,
    ]
}

/// A sensor (or requirement) that tells heat: perception of level >= 3 or type 3.
pub fn is_heat_sensor(c: &Component) -> bool {
    c.domain == Domain::Perception && (c.level >= 3 || c.kind == 3)
}

/// Objects of this kind take released boxes: places and tables.
pub fn can_support(kind: &ObjectKind) -> bool {
    matches!(kind, ObjectKind::Place | ObjectKind::Table)
}

/// Where a box belongs when the job is done: a hot box on its table, every other box on
/// the place ("placed").
pub fn goal_support_kind(hot: bool) -> ObjectKind {
    if hot {
        ObjectKind::Table
    } else {
        ObjectKind::Place
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn object(size: [f64; 3], location: [f64; 3]) -> ObjectAttributes {
        ObjectAttributes {
            kind: ObjectKind::Table,
            size,
            weight: 0.0,
            location,
            hot: false,
        }
    }

    #[test]
    fn a_box_at_a_tables_centre_is_reachable_from_the_tables_edge() {
        let b = object([0.5; 3], [0.0, 2.0, 0.0]);
        // Robot radius 0.4, table radius 1: no closer than 1.4.
        assert!(approach_within_units(&b) >= 1.4);
        assert!(in_reach([1.55, 0.0], &b, REACH_MARGIN_UNITS));
        assert!(!in_reach([1.8, 0.0], &b, REACH_MARGIN_UNITS));
    }

    #[test]
    fn boxes_land_in_slots_on_the_top() {
        let place = object([3.0, 0.0, 3.0], [10.0, 0.0, 0.0]);
        assert_eq!(landing_units(&place, 0), [10.0, 0.0, 0.0]);
        assert_eq!(landing_units(&place, 1), [10.6, 0.0, 0.0]);
        assert_eq!(landing_units(&place, 9), landing_units(&place, 0));
        assert_eq!((ports_needed(false), ports_needed(true)), (1, 2));
        assert!(gripper_reaches(8.0, 8.0) && !gripper_reaches(3.0, 8.0));
    }
}
