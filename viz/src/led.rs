//! The LED classes of the annotation context on [`crate::paths::WORLD`]: what a robot's
//! colour means. `world/robots` carries one class id per robot; the legend shows each
//! class's words ([`SHORT`]) in its colour.

use capmesh_protocol::messages::robot_to_observer::Led;

/// No status seen yet.
pub const UNKNOWN: u16 = 0;
/// Idle (green).
pub const IDLE: u16 = 1;
/// A job received: agent or busy (blue).
pub const AGENT: u16 = 2;
/// An agent seeking a favor (blue with "Help").
pub const SEEKING_HELP: u16 = 3;
/// In a team as a helper (white).
pub const HELPER: u16 = 4;
/// Out of service, battery at or below 30% (off).
pub const OFF: u16 = 5;

/// Every class: id, label (what hovering a robot shows), colour.
pub const CLASSES: [(u16, &str, [u8; 4]); 6] = [
    (UNKNOWN, "no status yet", [200, 180, 140, 255]),
    (IDLE, "idle (green LED)", [40, 200, 60, 255]),
    (AGENT, "agent or busy (blue LED)", [40, 90, 255, 255]),
    (
        SEEKING_HELP,
        "seeking help (blue LED + Help)",
        [170, 60, 200, 255],
    ),
    (HELPER, "helper in a team (white LED)", [240, 240, 240, 255]),
    (
        OFF,
        "out of service: battery <= 30% (LED off)",
        [90, 90, 90, 255],
    ),
];

/// The legend's words for each class of [`CLASSES`], in order: the colour, what it
/// means.
pub const SHORT: [&str; 6] = [
    "sand: no status yet",
    "green: idle",
    "blue: agent / busy",
    "purple: seeking help",
    "white: helper",
    "grey: off (battery <= 30%)",
];

/// A colour for text on a light label: the colour itself, darkened when it is too light
/// to read (white, sand).
pub fn readable(c: [u8; 4]) -> [u8; 4] {
    let luma = 0.299 * c[0] as f32 + 0.587 * c[1] as f32 + 0.114 * c[2] as f32;
    if luma > 170.0 {
        let k = 150.0 / luma;
        [
            (c[0] as f32 * k) as u8,
            (c[1] as f32 * k) as u8,
            (c[2] as f32 * k) as u8,
            c[3],
        ]
    } else {
        c
    }
}

/// The class of an LED (none known: [`UNKNOWN`]).
pub fn class_of(led: Option<Led>) -> u16 {
    match led {
        None => UNKNOWN,
        Some(Led::Green) => IDLE,
        Some(Led::Blue) => AGENT,
        Some(Led::BlueHelp) => SEEKING_HELP,
        Some(Led::White) => HELPER,
        Some(Led::Off) => OFF,
    }
}

/// The colour drawn for an LED.
pub fn color_of(led: Option<Led>) -> [u8; 4] {
    let class = class_of(led);
    CLASSES
        .iter()
        .find(|(id, _, _)| *id == class)
        .map_or([200, 180, 140, 255], |c| c.2)
}
