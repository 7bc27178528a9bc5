//! The text lines the [`crate::Logger`] writes: one on `decisions` per Phase 1 record, one on
//! `events` per event, each with its level; and which events count as favor traffic.

use capmesh_protocol::messages::robot_to_observer::{Event, EventKind, JobRecord, JobStatus};
use rerun::TextLogLevel;

/// The `decisions` line of a record (`job2 @ M1: committed, Partnership, helpers [M2], ...`)
/// and its level.
pub(crate) fn decision_line(r: &JobRecord) -> (String, TextLogLevel) {
    let mut line = format!("{} @ {}: {}", r.job, r.agent, r.status);
    if let Some(mode) = r.mode {
        line.push_str(&format!(", {mode:?}"));
    }
    if !r.helpers.is_empty() {
        line.push_str(&format!(", helpers [{}]", r.helpers.join(", ")));
    }
    if !r.stack.is_empty() {
        line.push_str(&format!(", stack [{}]", r.stack.join(" < ")));
    }
    line.push_str(&format!(", {:.1} ms", r.phase1_ms));
    if let Some(c) = r.completion_s {
        line.push_str(&format!(", done in {c:.1} s"));
    }
    if let Some(reason) = &r.reason {
        line.push_str(&format!(" — {reason}"));
    }
    if !r.why.is_empty() && r.reason.as_deref() != Some(r.why.as_str()) {
        line.push_str(&format!(" — {}", r.why));
    }
    let level = match r.status {
        JobStatus::Committed | JobStatus::Done => TextLogLevel::INFO,
        JobStatus::Infeasible => TextLogLevel::WARN,
        JobStatus::Failed => TextLogLevel::ERROR,
    };
    (line, level.into())
}

/// The `events` line of an event (`M2 [job2] favor granted (M1): ...`) and its level.
pub(crate) fn event_line(e: &Event) -> (String, TextLogLevel) {
    let mut line = format!("{} [{}] {}", e.robot, e.job, event_name(e.kind));
    if let Some(peer) = &e.peer {
        line.push_str(&format!(" ({peer})"));
    }
    if !e.detail.is_empty() {
        line.push_str(&format!(": {}", e.detail));
    }
    let level = match e.kind {
        EventKind::ActionFailed => TextLogLevel::ERROR,
        EventKind::HelperLost | EventKind::HoldExpired => TextLogLevel::WARN,
        EventKind::FavorDeclined | EventKind::ActionStarted => TextLogLevel::DEBUG,
        _ => TextLogLevel::INFO,
    };
    (line, level.into())
}

/// What an event's kind is called in its line.
fn event_name(k: EventKind) -> &'static str {
    match k {
        EventKind::FavorRequested => "favor requested",
        EventKind::FavorGranted => "favor granted",
        EventKind::FavorDeclined => "favor declined",
        EventKind::FavorForwarded => "favor forwarded",
        EventKind::Accepted => "accepted",
        EventKind::Released => "released",
        EventKind::HoldExpired => "hold expired",
        EventKind::HelperLost => "helper lost",
        EventKind::ActionStarted => "action started",
        EventKind::ActionDone => "action done",
        EventKind::ActionFailed => "action failed",
    }
}

/// The favor traffic of Phase 1 (everything but the team's actions).
pub(crate) fn is_favor_event(k: EventKind) -> bool {
    !matches!(
        k,
        EventKind::ActionStarted | EventKind::ActionDone | EventKind::ActionFailed
    )
}
