//! Getting a robot onto the mesh: zenoh configurations for the topologies capmesh uses, and
//! the one place where received bytes become messages (decoding, logging and counting drops).
//!
//! Topologies (see `../shared/notes/stack-facts.md` for why):
//! - **client of a router**: every robot is a client session of one router (embedded in the
//!   orchestrator for a simulation, or a `zenohd` on a real network). Cheap per session
//!   (0.1-0.2 MB), so a thousand robots fit in one process;
//! - **peer**: robots are peers connected directly (explicit endpoints, or multicast
//!   scouting where the network allows it). Zenoh 1.9+ peers do not route for each other, so
//!   every pair that talks needs a link: for small fleets and real networks.
//!
//! Any zenoh configuration file can be used instead (`Topology::File`).

use capmesh_protocol::wire::{self, Message, WireError};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;

/// The most client sessions an embedded router admits.
pub const ROUTER_MAX_SESSIONS: usize = 10_000;

/// How a session joins the mesh.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Topology {
    /// A router listening on `listen` (what `capmesh sim` embeds).
    Router {
        /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
        listen: Vec<String>,
    },
    /// A client of the routers at `connect`.
    Client {
        /// Router endpoints.
        connect: Vec<String>,
    },
    /// A peer, listening and connecting explicitly; `multicast` enables scouting too.
    Peer {
        /// Endpoints to listen on.
        listen: Vec<String>,
        /// Peers to connect to.
        connect: Vec<String>,
        /// Multicast scouting (often blocked on Wi-Fi: keep explicit endpoints too).
        multicast: bool,
    },
    /// A zenoh configuration file, used as it is.
    File(PathBuf),
}

/// A configuration that zenoh refused.
#[derive(Debug, thiserror::Error)]
#[error("zenoh configuration {what}: {message}")]
pub struct ConfigError {
    what: String,
    message: String,
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

impl Topology {
    /// The zenoh configuration for this topology.
    pub fn config(&self) -> Result<zenoh::Config, ConfigError> {
        let err = |what: &str| {
            let what = what.to_string();
            move |e: zenoh::Error| ConfigError {
                what: what.clone(),
                message: e.to_string(),
            }
        };
        if let Topology::File(path) = self {
            return zenoh::Config::from_file(path).map_err(err(&path.display().to_string()));
        }
        let mut c = zenoh::Config::default();
        let (mode, listen, connect, multicast) = match self {
            Topology::Router { listen } => ("router", listen.clone(), Vec::new(), false),
            Topology::Client { connect } => ("client", Vec::new(), connect.clone(), false),
            Topology::Peer {
                listen,
                connect,
                multicast,
            } => ("peer", listen.clone(), connect.clone(), *multicast),
            Topology::File(_) => unreachable!("handled above"),
        };
        c.insert_json5("mode", &format!("{mode:?}"))
            .map_err(err("mode"))?;
        c.insert_json5("listen/endpoints", &json_list(&listen))
            .map_err(err("listen/endpoints"))?;
        c.insert_json5("connect/endpoints", &json_list(&connect))
            .map_err(err("connect/endpoints"))?;
        c.insert_json5(
            "scouting/multicast/enabled",
            if multicast { "true" } else { "false" },
        )
        .map_err(err("scouting/multicast/enabled"))?;
        // Queries and their replies stay on this host in tests and simulations; the
        // adminspace is not needed by capmesh.
        c.insert_json5("adminspace/enabled", "false")
            .map_err(err("adminspace/enabled"))?;
        if mode == "router" {
            // zenoh's default admits 1000 sessions; a simulated fleet of 1000 robots plus
            // the orchestrator's own session needs more.
            c.insert_json5(
                "transport/unicast/max_sessions",
                &ROUTER_MAX_SESSIONS.to_string(),
            )
            .map_err(err("transport/unicast/max_sessions"))?;
        }
        Ok(c)
    }
}

/// Counts what a session dropped, by reason, and logs each drop once with its reason.
#[derive(Debug, Default)]
pub struct DropCounter {
    counts: Mutex<BTreeMap<String, u64>>,
}

impl DropCounter {
    /// Decodes bytes received on `key`; on failure logs why, counts it, and returns `None`.
    pub fn decode(&self, key: &str, bytes: &[u8]) -> Option<Message> {
        match wire::decode(bytes) {
            Ok(m) => Some(m),
            Err(e) => {
                self.count(&e);
                tracing::warn!(key, bytes = bytes.len(), reason = %e, "dropped a message");
                None
            }
        }
    }

    /// Counts a message that decoded but was not expected here.
    pub fn unexpected(&self, key: &str, message: &Message) {
        tracing::warn!(key, kind = message.kind(), "dropped an unexpected message");
        self.bump("unexpected");
    }

    fn count(&self, e: &WireError) {
        self.bump(e.kind());
    }

    fn bump(&self, kind: &str) {
        if let Ok(mut c) = self.counts.lock() {
            *c.entry(kind.to_string()).or_default() += 1;
        }
    }

    /// Drops so far, by reason (`malformed`, `version`, `too_large`, `not_capmesh`,
    /// `unexpected`).
    pub fn counts(&self) -> BTreeMap<String, u64> {
        self.counts.lock().map(|c| c.clone()).unwrap_or_default()
    }

    /// All drops so far.
    pub fn total(&self) -> u64 {
        self.counts().values().sum()
    }
}

/// Encodes a message for sending. Messages capmesh builds stay far below the size limit;
/// one that does not is a bug, logged, and sent as nothing.
pub fn encode(message: &Message) -> Vec<u8> {
    wire::encode(message).unwrap_or_else(|e| {
        tracing::error!(kind = message.kind(), reason = %e, "cannot encode a message");
        Vec::new()
    })
}

/// A free TCP port on loopback, for a router or peer that tests and simulations start.
pub fn free_local_port() -> std::io::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(listener.local_addr()?.port())
}
