//! The crate's one error type: what went wrong with the store or a state change.

use crate::job::{JobId, JobState};
use std::path::PathBuf;

/// Why a call of the dispatcher's store or state machine did not do what it was asked.
#[derive(Debug, thiserror::Error)]
pub enum DispatchError {
    /// The file could not be opened as a dispatch store: not SQLite, corrupt, unreadable.
    #[error("{}: cannot open the dispatch store: {source}", path.display())]
    Open {
        /// The store's file.
        path: PathBuf,
        /// What SQLite said.
        source: rusqlite::Error,
    },
    /// The file is an SQLite database, but not a capmesh dispatch store (another
    /// application's, or tables the store did not create).
    #[error("{}: not a capmesh dispatch store ({why})", path.display())]
    NotAStore {
        /// The file.
        path: PathBuf,
        /// What gives it away.
        why: String,
    },
    /// The store was written by a newer (or unknown) version of its schema.
    #[error(
        "{}: dispatch store schema version {found}, this build knows only {supported} \
         (written by a newer capmesh?)",
        path.display()
    )]
    SchemaVersion {
        /// The file.
        path: PathBuf,
        /// The version the file says.
        found: i64,
        /// The version this build writes and reads.
        supported: i64,
    },
    /// SQLite failed on a store that opened (disk full, I/O error, a lock held too long).
    #[error("{}: {what}: {source}", path.display())]
    Sql {
        /// The file.
        path: PathBuf,
        /// What the store was doing.
        what: &'static str,
        /// What SQLite said.
        source: rusqlite::Error,
    },
    /// A row that does not decode: a job spec or site that is not its JSON, an unknown state.
    #[error("{}: job {job}: bad {field} in the store: {why}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The job whose row it is.
        job: JobId,
        /// The column.
        field: &'static str,
        /// What is wrong with it.
        why: String,
    },
    /// A job spec or site that does not encode as JSON (a non-finite number, say).
    #[error("job {job}: cannot encode its {field}: {source}")]
    Encode {
        /// The job's spec id.
        job: String,
        /// What was encoded.
        field: &'static str,
        /// What serde_json said.
        source: serde_json::Error,
    },
    /// No job with this id in the store.
    #[error("no job {0} in the store")]
    NoSuchJob(JobId),
    /// A state change the state machine does not allow (`done` back to `queued`, say).
    #[error("job {job}: {from} -> {to} is not a legal transition")]
    IllegalTransition {
        /// The job.
        job: JobId,
        /// Its state.
        from: JobState,
        /// The state asked for.
        to: JobState,
    },
    /// A record or resumption for an offer that is not the job's current one (an earlier
    /// attempt's late record, or a job that was re-queued meanwhile).
    #[error("job {job}: offer {offer_id} is not its current offer ({current})", current = match current { Some(c) => c.to_string(), None => "none".into() })]
    StaleOffer {
        /// The job.
        job: JobId,
        /// The offer id given.
        offer_id: u64,
        /// The job's current offer, if any.
        current: Option<u64>,
    },
}

/// Results of this crate.
pub type Result<T, E = DispatchError> = std::result::Result<T, E>;
