//! A `jobs` row (joined with its current offer) as SQLite gives it, and its decoding into a
//! [`Job`]: a row that does not decode is an error naming the store's file.

use crate::error::{DispatchError, Result};
use crate::job::{CurrentOffer, Job, JobId, JobState};
use capmesh_protocol::Method;
use std::path::Path;

/// The columns [`RawJob::read`] reads, in its order (`j`: jobs, `o`: the current offer).
pub(super) const JOB_COLUMNS: &str =
    "j.id, j.spec, j.method, j.site, j.priority, j.deadline_ms, j.state, \
     j.attempts, j.next_try_at_ms, j.offer_id, o.robot, o.responsible, j.reason, j.created_ms, \
     j.updated_ms";

/// A `jobs` row as SQLite gives it, before its JSON and names are decoded.
pub(super) struct RawJob {
    id: JobId,
    spec: String,
    method: String,
    site: Option<String>,
    priority: i32,
    deadline_ms: Option<i64>,
    state: String,
    attempts: i64,
    next_try_at_ms: i64,
    offer_id: Option<i64>,
    robot: Option<String>,
    responsible: Option<String>,
    reason: Option<String>,
    created_ms: i64,
    updated_ms: i64,
}

impl RawJob {
    pub(super) fn read(r: &rusqlite::Row<'_>) -> rusqlite::Result<RawJob> {
        Ok(RawJob {
            id: r.get(0)?,
            spec: r.get(1)?,
            method: r.get(2)?,
            site: r.get(3)?,
            priority: r.get(4)?,
            deadline_ms: r.get(5)?,
            state: r.get(6)?,
            attempts: r.get(7)?,
            next_try_at_ms: r.get(8)?,
            offer_id: r.get(9)?,
            robot: r.get(10)?,
            responsible: r.get(11)?,
            reason: r.get(12)?,
            created_ms: r.get(13)?,
            updated_ms: r.get(14)?,
        })
    }

    pub(super) fn decode(self, path: &Path) -> Result<Job> {
        let corrupt = |field, why: String| DispatchError::Corrupt {
            path: path.to_path_buf(),
            job: self.id,
            field,
            why,
        };
        let spec = serde_json::from_str(&self.spec).map_err(|e| corrupt("spec", e.to_string()))?;
        let site = self
            .site
            .as_deref()
            .map(serde_json::from_str)
            .transpose()
            .map_err(|e| corrupt("site", e.to_string()))?;
        let method: Method = self.method.parse().map_err(|e| corrupt("method", e))?;
        let state = JobState::from_name(&self.state)
            .ok_or_else(|| corrupt("state", format!("unknown state `{}`", self.state)))?;
        let offer = match (self.offer_id, self.robot, self.responsible) {
            (Some(id), Some(robot), Some(responsible)) => Some(CurrentOffer {
                offer_id: id.unsigned_abs(),
                robot,
                responsible,
            }),
            (None, _, _) => None,
            _ => return Err(corrupt("offer_id", "names no offer".into())),
        };
        if state.is_in_flight() && offer.is_none() {
            return Err(corrupt("offer_id", format!("{state} without an offer")));
        }
        Ok(Job {
            id: self.id,
            spec,
            method,
            site,
            priority: self.priority,
            deadline_ms: self.deadline_ms,
            state,
            attempts: u32::try_from(self.attempts)
                .map_err(|e| corrupt("attempts", e.to_string()))?,
            next_try_at_ms: self.next_try_at_ms,
            offer,
            reason: self.reason,
            created_ms: self.created_ms,
            updated_ms: self.updated_ms,
        })
    }
}
