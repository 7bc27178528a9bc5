//! The one error type of the crate: what can go wrong between capmesh messages and a rerun
//! recording (opening a sink, logging, flushing, subscribing on the mesh, parsing a target).

/// Why the viewer bridge could not do what was asked.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// Rerun refused to open a sink or to log (a file that cannot be created, a bad URL,
    /// no `rerun` viewer on `PATH` for `spawn`, data that does not serialize).
    #[error("rerun: {0}")]
    Recording(#[from] rerun::RecordingStreamError),
    /// The recording could not be flushed to its sink (a viewer that went away, a full
    /// disk), or not within the time allowed.
    #[error("flushing the recording failed: {0}")]
    Flush(String),
    /// A `--rerun` target that does not parse.
    #[error("bad rerun target `{input}`: {reason} (expected one of: save=PATH, connect, connect=URL, spawn, web[=[HOST:]PORT], off)")]
    Target {
        /// What was given.
        input: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An application id rerun does not take (empty, say).
    #[error("bad rerun application id `{app_id}`: {reason}")]
    AppId {
        /// What was given.
        app_id: String,
        /// Rerun's reason.
        reason: String,
    },
    /// A zenoh subscriber could not be declared.
    #[error("cannot subscribe to `{key}`: {reason}")]
    Subscribe {
        /// The key expression.
        key: String,
        /// Zenoh's error.
        reason: String,
    },
    /// The web viewer could not be served (a port taken, a build without the `web`
    /// feature).
    #[error("web viewer: {0}")]
    Web(String),
    /// The bridge's logger thread could not be started.
    #[error("cannot start the logger thread: {0}")]
    Thread(#[from] std::io::Error),
}
