//! How the [`crate::Logger`] names and colours what it draws: a robot's label on the floor
//! (id and state), an object's short name, the colours of objects and capability domains,
//! and the lighter and darker shades of a colour that text reads on. (An LED's colour is
//! [`crate::led`]'s.)

use capmesh_core::odkg::ObjectKind;
use capmesh_protocol::messages::robot_to_observer::{RobotState, Status};
use capmesh_protocol::Domain;

/// What separates a robot's id from its state in its label (`M1 · idle`).
pub const LABEL_SEPARATOR: &str = " · ";

/// The label of a robot on the floor: its id and state, and whose team it helps.
pub fn robot_label(id: &str, status: Option<&Status>) -> String {
    match status {
        None => format!("{id}{LABEL_SEPARATOR}no status yet"),
        Some(s) => match (&s.state, &s.team_of) {
            (RobotState::Helper, Some(agent)) if agent != id => {
                format!("{id}{LABEL_SEPARATOR}helper of {agent}")
            }
            (state, _) => format!("{id}{LABEL_SEPARATOR}{state}"),
        },
    }
}

/// The robot id in a robot's label (the label itself if it has no state).
pub fn robot_of_label(label: &str) -> &str {
    label
        .split_once(LABEL_SEPARATOR)
        .map_or(label, |(id, _)| id)
}

/// An object's name without its site's prefix (`job2#1.box1` -> `box1`).
pub(crate) fn short_object_name(id: &str) -> &str {
    id.rsplit_once('.').map_or(id, |(_, name)| name)
}

/// The colour of a job object by its kind (a hot box red).
pub(crate) fn object_color(kind: &ObjectKind, hot: bool) -> [u8; 4] {
    match kind {
        ObjectKind::Box if hot => [230, 30, 30, 255],
        ObjectKind::Box => [220, 160, 60, 255],
        ObjectKind::Table => [130, 90, 50, 255],
        ObjectKind::Place => [60, 170, 150, 160],
        ObjectKind::Ground => [100, 100, 100, 255],
        ObjectKind::Other(_) => [180, 180, 200, 255],
    }
}

/// A colour halfway to white (a background that dark or coloured text reads on).
pub(crate) fn lighten(c: [u8; 4]) -> [u8; 4] {
    let half = |v: u8| ((v as u16 + 255) / 2) as u8;
    [half(c[0]), half(c[1]), half(c[2]), 255]
}

/// A colour at 45 % of its brightness (text that reads on its own [`lighten`]ed tint).
pub(crate) fn darken(c: [u8; 4]) -> [u8; 4] {
    let dim = |v: u8| (v as u16 * 45 / 100) as u8;
    [dim(c[0]), dim(c[1]), dim(c[2]), 255]
}

/// The colour of a capability domain (a component node, a row of the matrices).
pub(crate) fn domain_color(d: Domain) -> [u8; 4] {
    match d {
        Domain::Perception => [250, 200, 40, 255],
        Domain::Manipulation => [240, 110, 40, 255],
        Domain::Locomotion => [90, 180, 90, 255],
    }
}
