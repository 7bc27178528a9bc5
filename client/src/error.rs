//! The client's one error type: what went wrong on the mesh, for every call of
//! [`crate::Client`].

use std::time::Duration;

/// Why a call of the client did not produce its answer.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The zenoh session did not open in time.
    #[error("the zenoh session did not open within {timeout:?}")]
    OpenTimeout {
        /// How long it was given.
        timeout: Duration,
    },
    /// Zenoh refused to open the session.
    #[error("cannot open the zenoh session: {reason}")]
    Open {
        /// What zenoh said.
        reason: String,
    },
    /// The liveliness subscriber could not be declared.
    #[error(transparent)]
    Presence(#[from] capmesh_mesh::presence::PresenceError),
    /// Robots that were waited for are not on the mesh.
    #[error("not on the mesh within {} ms: {}", timeout.as_millis(), missing.join(", "))]
    NotLive {
        /// The robots not seen, by id.
        missing: Vec<String>,
        /// How long they were waited for.
        timeout: Duration,
    },
    /// A subscriber could not be declared (`what`: which one).
    #[error("{what}: {reason}")]
    Subscribe {
        /// Which subscriber (`records subscriber`, `decision subscriber`).
        what: &'static str,
        /// What zenoh said.
        reason: String,
    },
    /// A subscriber was not declared in time.
    #[error("the {what} was not declared in time")]
    SubscribeTimeout {
        /// Which subscriber.
        what: &'static str,
    },
    /// A subscriber closed while it was read.
    #[error("the {what} closed")]
    SubscriberClosed {
        /// Which subscriber.
        what: &'static str,
    },
    /// A request could not be sent.
    #[error("{what}: {reason}")]
    Call {
        /// What was asked (`offer to M1`, `cannot ask the world on <key>`).
        what: String,
        /// What the mesh said.
        reason: capmesh_mesh::SendError,
    },
    /// The robot offered a job gave no record of the offer.
    #[error("no robot `{agent}` answered within {} ms{detail}", timeout.as_millis())]
    NoAnswer {
        /// The robot asked.
        agent: String,
        /// How long it was given.
        timeout: Duration,
        /// How many times it was asked and what was skipped, as text (may be empty).
        detail: String,
    },
    /// No world serves the sites' key (or none answered).
    #[error(
        "no world {how} {key}{within} within {} ms (is `capmesh world --fleet {fleet}` on this mesh?)",
        timeout.as_millis()
    )]
    NoWorld {
        /// `serves` (no queryable) or `answered on` (no answer).
        how: &'static str,
        /// The sites' key.
        key: String,
        /// `: nothing answered` when no queryable was found, else empty.
        within: &'static str,
        /// How long it was given.
        timeout: Duration,
        /// The fleet's name.
        fleet: String,
    },
    /// A job's final record did not come in time.
    #[error("no final record for {job} within {} ms", timeout.as_millis())]
    NoFinalRecord {
        /// The job.
        job: String,
        /// How long it was waited for.
        timeout: Duration,
    },
    /// The shutdown given to a long call came first.
    /// No dispatcher answered a request ([`crate::Client::ask_dispatcher`]).
    #[error("no dispatcher `{dispatcher}` answered within {} ms{detail}", timeout.as_millis())]
    NoDispatcher {
        /// The dispatcher asked.
        dispatcher: String,
        /// How long it was waited for.
        timeout: std::time::Duration,
        /// What was skipped or how often it was asked.
        detail: String,
    },
    #[error("stopped by the shutdown")]
    Shutdown,
}
