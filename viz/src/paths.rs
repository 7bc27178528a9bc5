//! The recording's names: the entity paths the [`crate::Logger`] writes to and the
//! [`SIM_TIME`] timeline. Below the logger, the blueprint ([`crate::blueprint`]) that lays
//! views out over these paths and the readers of a recording ([`crate::rrd`]), so all of
//! them share one spelling of each path.

use rerun::EntityPath;

/// The simulated-time timeline (seconds, as a duration).
pub const SIM_TIME: &str = "sim_time";

/// The floor: robots, objects, sites (and the LED annotation context).
pub const WORLD: &str = "world";
/// Every robot, one `Boxes3D` batch.
pub const ROBOTS: &str = "world/robots";
/// Every job object, one `Boxes3D` batch.
pub const OBJECTS: &str = "world/objects";
/// Every job site's outline, one `LineStrips3D` batch.
pub const SITES: &str = "world/sites";
/// The LED legend: one label per class, in its colour (static; its own graph view).
pub const LEGEND: &str = "legend";
/// One `TextLog` line per Phase 1 record.
pub const DECISIONS: &str = "decisions";
/// One `TextLog` line per event.
pub const EVENTS: &str = "events";
/// Phase 1 duration of each job, ms.
pub const PHASE1_MS: &str = "metrics/phase1_ms";
/// Jobs done so far.
pub const JOBS_DONE: &str = "metrics/jobs_done";
/// Favor traffic events so far.
pub const FAVOR_EVENTS: &str = "metrics/favor_events";
/// Completion time of each finished job, simulated seconds.
pub const COMPLETION_S: &str = "metrics/completion_s";
/// Job progress of every team, `metrics/boxes_placed/<agent>`.
pub const BOXES_PLACED: &str = "metrics/boxes_placed";
/// The bridge's own diagnostics.
pub const BRIDGE: &str = "bridge";
/// The latest decision's team: its robot layer.
pub const SELECTED_ROBOT_LAYER: &str = "selected/robot_layer";
/// The latest decision's team: its job layer.
pub const SELECTED_JOB_LAYER: &str = "selected/job_layer";
/// The latest decision's matrices (`.../c_job`, `c_self`, `c_req`).
pub const SELECTED_MATRICES: &str = "selected/matrices";

/// `teams/<agent>/robot_layer`.
pub fn robot_layer(agent: &str) -> EntityPath {
    rerun::entity_path!("teams", agent, "robot_layer")
}

/// `teams/<agent>/job_layer`.
pub fn job_layer(agent: &str) -> EntityPath {
    rerun::entity_path!("teams", agent, "job_layer")
}

/// `teams/<agent>/cross_layer`.
pub fn cross_layer(agent: &str) -> EntityPath {
    rerun::entity_path!("teams", agent, "cross_layer")
}

/// `metrics/boxes_placed/<agent>`: job progress, the boxes the team's graph has on a
/// place.
pub fn boxes_placed(agent: &str) -> EntityPath {
    rerun::entity_path!("metrics", "boxes_placed", agent)
}

/// `matrices/<agent>`: the latest decision of `agent`, its three matrices below.
pub fn matrices(agent: &str) -> EntityPath {
    rerun::entity_path!("matrices", agent)
}

/// `matrices/<agent>/<matrix>` for `matrix` in `c_job`, `c_self`, `c_req`: the
/// greyscale image; its labels (values, column names, title) are below it.
pub fn matrix(agent: &str, matrix: &str) -> EntityPath {
    rerun::entity_path!("matrices", agent, matrix)
}
