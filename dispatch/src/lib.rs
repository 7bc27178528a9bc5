//! # capmesh-dispatch
//!
//! The core of capmesh's dispatcher (issue 22): jobs submitted by operators wait in a
//! durable queue until a robot takes them, and none is lost when the dispatcher is killed.
//! No mesh code lives here: the service that offers jobs on the mesh (`capmesh dispatch`)
//! is the next step and calls this crate.
//!
//! - [`store`]: the queue on disk (SQLite, WAL, `synchronous = FULL`): jobs, offers (ids
//!   never reused), an append-only history; every state change one transaction;
//! - [`job`]: a job's six states (queued, offered, running, done, failed, cancelled) and
//!   the legal transitions;
//! - [`schedule`]: the decisions, as pure functions: which job next, what a robot's record
//!   means (retry with backoff or final; transient or permanent infeasible), which jobs to
//!   re-attach to after a restart;
//! - [`error`]: the one error type, [`DispatchError`].

pub mod error;
pub mod job;
pub mod schedule;
pub mod store;

pub use error::{DispatchError, Result};
pub use job::{CurrentOffer, HistoryEntry, Job, JobId, JobState, NewJob, OfferRow};
pub use schedule::{
    after_asking, after_record, classify, next, resume, Disposition, Final, Infeasible, Learned,
    Next, Permanent, Resume, RetryPolicy, Sight, Transient, Verdict,
};
pub use store::{Durability, Store};

/// Now, as Unix time in ms (what the store's `now_ms` arguments take). 0 if the system
/// clock is before 1970.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_millis()).unwrap_or(i64::MAX))
}
