//! Getting a robot onto the mesh: zenoh configurations for the topologies capmesh uses, the
//! zenoh flags its command-line tools share ([`MeshArgs`]), the one place where received
//! bytes become messages (decoding, logging and counting drops: [`DropCounter`]), and the
//! one place where messages are sent ([`encode`], [`reply`], [`publish`], [`put`], and the
//! request/reply [`call`]).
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
//!
//! [`MeshArgs`] is what zenoh's own examples call `CommonArgs`: `--zenoh-config FILE`,
//! `--mode peer|client`, `--listen ENDPOINT`..., `--connect ENDPOINT`... and `--multicast`,
//! flattened into `capmesh-agent` and `capmesh inject`, and turned into one
//! `zenoh::Config` by [`MeshArgs::zenoh_config`]. [`tidy`] drops the Rust source locations
//! zenoh puts in its error text.
//!
//! [`presence`] is who is on the mesh: one liveliness subscriber with history, the set of
//! live robot ids kept up to date, and waits until named robots are there or one is gone.

pub mod presence;
pub mod secure;
mod send;

pub use send::{
    call, call_all, encode, get_all, publish, put, reply, reply_on, tell, Received, Replies,
    SendError, SEND_TIMEOUT, TELL_TIMEOUT,
};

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

/// A configuration that zenoh refused, or flags that make none. The message names what was
/// refused (the configuration key, the file, or the command-line flag), with zenoh's text
/// [`tidy`]-ed.
#[derive(Debug, thiserror::Error)]
#[error("{what}: {message}")]
pub struct ConfigError {
    what: String,
    message: String,
}

/// What zenoh refused while a [`Topology`] was being turned into a configuration.
struct Refused {
    /// The configuration key, or the file's path.
    what: String,
    error: zenoh::Error,
}

impl Refused {
    fn message(&self) -> String {
        tidy(&self.error.to_string())
    }
}

impl From<Refused> for ConfigError {
    fn from(r: Refused) -> Self {
        ConfigError {
            message: r.message(),
            what: format!("zenoh configuration {}", r.what),
        }
    }
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// Zenoh ends each cause of an error with the Rust source location (` at /.../config.rs:86.`),
/// which tells a user nothing: this drops those and leaves the rest of the text alone.
pub fn tidy(message: &str) -> String {
    let mut out = String::with_capacity(message.len());
    let mut rest = message;
    while let Some(i) = rest.find(" at /") {
        out.push_str(&rest[..i]);
        let tail = &rest[i + " at ".len()..];
        match tail.find(".rs:") {
            Some(j) if !tail[..j].contains(char::is_whitespace) => {
                let after = &tail[j + ".rs:".len()..];
                let digits = after.chars().take_while(char::is_ascii_digit).count();
                let after = &after[digits..];
                rest = after.strip_prefix('.').unwrap_or(after);
            }
            _ => {
                out.push_str(" at ");
                rest = tail;
            }
        }
    }
    out.push_str(rest);
    out
}

impl Topology {
    /// The zenoh configuration for this topology.
    pub fn config(&self) -> Result<zenoh::Config, ConfigError> {
        Ok(self.build()?)
    }

    fn build(&self) -> Result<zenoh::Config, Refused> {
        fn insert(c: &mut zenoh::Config, key: &str, json: &str) -> Result<(), Refused> {
            c.insert_json5(key, json).map_err(|error| Refused {
                what: key.to_string(),
                error,
            })
        }
        if let Topology::File(path) = self {
            return zenoh::Config::from_file(path).map_err(|error| Refused {
                what: path.display().to_string(),
                error,
            });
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
        insert(&mut c, "mode", &format!("{mode:?}"))?;
        insert(&mut c, "listen/endpoints", &json_list(&listen))?;
        insert(&mut c, "connect/endpoints", &json_list(&connect))?;
        insert(
            &mut c,
            "scouting/multicast/enabled",
            if multicast { "true" } else { "false" },
        )?;
        // Queries and their replies stay on this host in tests and simulations; the
        // adminspace is not needed by capmesh.
        insert(&mut c, "adminspace/enabled", "false")?;
        if mode == "router" {
            // zenoh's default admits 1000 sessions; a simulated fleet of 1000 robots plus
            // the orchestrator's own session needs more.
            insert(
                &mut c,
                "transport/unicast/max_sessions",
                &ROUTER_MAX_SESSIONS.to_string(),
            )?;
        }
        Ok(c)
    }
}

/// Zenoh mode of a session started from the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Listens and connects directly to other peers (zenoh 1.9+ peers do not route for
    /// each other: every pair of sessions that talks needs a link).
    Peer,
    /// A client of a router (a `zenohd`) or of a peer.
    Client,
}

impl Mode {
    /// Zenoh's name for the mode.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
        }
    }
}

/// The zenoh flags capmesh's command-line tools share (zenoh's examples call theirs
/// `CommonArgs`); `#[command(flatten)]` them into a tool's arguments.
///
/// Without `--zenoh-config` the session is built from the flags: `--mode` (the tool's
/// default, `peer` for both capmesh tools, which is what `--mode`'s help says), `--listen`,
/// `--connect`, and multicast scouting off unless `--multicast`. With `--zenoh-config FILE`
/// the file is used as it is and each flag that is given overrides that one setting
/// (`--listen`/`--connect` replace the file's whole endpoint list, `--multicast` turns
/// scouting on, `--mode client` also empties the file's listen list: a client does not
/// listen; a flag that is not given leaves the file's setting alone).
#[derive(clap::Args, Debug, Clone, Default, PartialEq, Eq)]
// Without these, clap makes the comment above the long help of the tool that flattens this.
#[command(about = None, long_about = None)]
pub struct MeshArgs {
    /// A zenoh configuration file (JSON5 or YAML), used as it is; --mode, --listen,
    /// --connect and --multicast override the settings they name.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Zenoh mode [default without --zenoh-config: peer].
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// An endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; peers only).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// An endpoint to connect to, e.g. tcp/192.168.1.20:7447: a peer's --listen endpoint or
    /// a router (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Enable multicast scouting (often blocked on Wi-Fi: keep --connect too).
    #[arg(long)]
    pub multicast: bool,
}

fn flag_error(flag: &str, message: String) -> ConfigError {
    ConfigError {
        what: flag.to_string(),
        message,
    }
}

/// Sets one setting of a loaded file for the flag that overrides it.
fn set(config: &mut zenoh::Config, flag: &str, key: &str, json: &str) -> Result<(), ConfigError> {
    config.insert_json5(key, json).map_err(|e| {
        flag_error(
            flag,
            format!("zenoh refuses {key} = {json}: {}", tidy(&e.to_string())),
        )
    })
}

impl MeshArgs {
    /// True when nothing lets another session reach this one or this one reach another: no
    /// configuration file, no endpoint to listen on or connect to, no multicast scouting.
    pub fn reaches_nothing(&self) -> bool {
        self.zenoh_config.is_none()
            && self.listen.is_empty()
            && self.connect.is_empty()
            && !self.multicast
    }

    /// The zenoh configuration from the file and the flags (see [`MeshArgs`]); `default_mode`
    /// is the mode without `--mode` and without a file. Nothing touches the network.
    pub fn zenoh_config(&self, default_mode: Mode) -> Result<zenoh::Config, ConfigError> {
        let mut config = match &self.zenoh_config {
            Some(path) => {
                let mut config = Topology::File(path.clone()).config()?;
                if let Some(mode) = self.mode {
                    set(&mut config, "--mode", "mode", &format!("{:?}", mode.name()))?;
                    // A client does not listen (as without a file): `--mode client` makes a
                    // peer's file, e.g. one `capmesh certs` wrote, a client of `--connect`.
                    if mode == Mode::Client {
                        if !self.listen.is_empty() {
                            return Err(flag_error(
                                "--listen",
                                "a client session does not listen (use --mode peer, or drop --listen)"
                                    .to_string(),
                            ));
                        }
                        set(&mut config, "--mode", "listen/endpoints", "[]")?;
                    }
                }
                if !self.listen.is_empty() {
                    set(
                        &mut config,
                        "--listen",
                        "listen/endpoints",
                        &json_list(&self.listen),
                    )?;
                }
                if !self.connect.is_empty() {
                    set(
                        &mut config,
                        "--connect",
                        "connect/endpoints",
                        &json_list(&self.connect),
                    )?;
                }
                config
            }
            None => {
                let topology =
                    match self.mode.unwrap_or(default_mode) {
                        Mode::Peer => Topology::Peer {
                            listen: self.listen.clone(),
                            connect: self.connect.clone(),
                            multicast: self.multicast,
                        },
                        Mode::Client if !self.listen.is_empty() => return Err(flag_error(
                            "--listen",
                            "a client session does not listen (use --mode peer, or drop --listen)"
                                .to_string(),
                        )),
                        Mode::Client => Topology::Client {
                            connect: self.connect.clone(),
                        },
                    };
                // The topology's config inserts the endpoints; zenoh checks each one there.
                topology.build().map_err(|r| {
                    let flag = match r.what.as_str() {
                        "listen/endpoints" => "--listen",
                        "connect/endpoints" => "--connect",
                        "mode" => "--mode",
                        "scouting/multicast/enabled" => "--multicast",
                        _ => "--listen/--connect",
                    };
                    flag_error(flag, ConfigError::from(r).to_string())
                })?
            }
        };
        if self.multicast {
            set(
                &mut config,
                "--multicast",
                "scouting/multicast/enabled",
                "true",
            )?;
        }
        Ok(config)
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
                self.dropped(key, &e);
                None
            }
        }
    }

    /// Counts bytes received on `key` that did not decode, and logs why.
    pub fn dropped(&self, key: &str, e: &WireError) {
        self.count(e);
        tracing::warn!(key, reason = %e, "dropped a message");
    }

    /// Counts a message that decoded but was not expected here.
    pub fn unexpected(&self, key: &str, message: &Message) {
        self.unexpected_kind(key, message.kind());
    }

    /// Counts a message of `kind` that decoded but was not expected here.
    pub fn unexpected_kind(&self, key: &str, kind: &str) {
        tracing::warn!(key, kind, "dropped an unexpected message");
        self.bump("unexpected");
    }

    /// Counts a request of `kind` that speaks for another robot than the one that asked (the
    /// last chunk of its key): a forgery on a plain fleet, or a bug.
    pub fn unproven(&self, key: &str, kind: &str) {
        tracing::info!(
            key,
            kind,
            "dropped a request that speaks for another robot than its sender"
        );
        self.bump("unproven");
    }

    /// Counts a message of `kind` that decoded and was expected here, but is not believed:
    /// an acceptance, release or renewal whose token is not the one of the hold or
    /// membership it names (replayed, stale or forged), an answer on another robot's key, a
    /// job offer on `rpc` that is not its own agent's hand-over.
    pub fn refused(&self, key: &str, kind: &str) {
        tracing::info!(
            key,
            kind,
            "refused a message (stale or forged token or sender)"
        );
        self.bump("refused");
    }

    /// Counts a query on `key` refused at once because too many were handled already.
    pub fn overloaded(&self, key: &str) {
        tracing::warn!(key, "refused a query: too many in flight");
        self.bump("overloaded");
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
    /// `unexpected`, `refused`, `overloaded`).
    pub fn counts(&self) -> BTreeMap<String, u64> {
        self.counts.lock().map(|c| c.clone()).unwrap_or_default()
    }

    /// All drops so far.
    pub fn total(&self) -> u64 {
        self.counts().values().sum()
    }
}

/// A free TCP port on loopback, for a router or peer that tests and simulations start.
pub fn free_local_port() -> std::io::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(listener.local_addr()?.port())
}

/// A UDP port on 127.0.0.1 that was free a moment ago (for `quic/` endpoints).
pub fn free_local_udp_port() -> std::io::Result<u16> {
    let socket = std::net::UdpSocket::bind("127.0.0.1:0")?;
    Ok(socket.local_addr()?.port())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_source_locations_are_dropped() {
        assert_eq!(
            tidy("bad endpoint: foo at /root/.cargo/x/endpoint.rs:615. at /root/y/config.rs:86."),
            "bad endpoint: foo"
        );
        assert_eq!(tidy("look at /etc/hosts"), "look at /etc/hosts");
    }

    fn args(mode: Option<Mode>, listen: &[&str], connect: &[&str]) -> MeshArgs {
        MeshArgs {
            mode,
            listen: listen.iter().map(|s| s.to_string()).collect(),
            connect: connect.iter().map(|s| s.to_string()).collect(),
            ..MeshArgs::default()
        }
    }

    #[test]
    fn mesh_args_errors_name_the_flag() {
        let err = |a: MeshArgs| a.zenoh_config(Mode::Peer).unwrap_err().to_string();
        let e = err(args(None, &[], &["nowhere"]));
        assert!(
            e.starts_with("--connect: zenoh configuration connect/endpoints: "),
            "{e}"
        );
        let e = err(args(None, &["nowhere"], &[]));
        assert!(e.starts_with("--listen: "), "{e}");
        let e = err(args(None, &["tcp/127.0.0.1:7447"], &["nowhere"]));
        assert!(e.starts_with("--connect: "), "{e}");
        let e = err(args(Some(Mode::Client), &["tcp/127.0.0.1:7447"], &[]));
        assert!(
            e.starts_with("--listen: a client session does not listen"),
            "{e}"
        );
        let e = err(MeshArgs {
            zenoh_config: Some(PathBuf::from("no/such/zenoh.json5")),
            ..MeshArgs::default()
        });
        assert!(
            e.starts_with("zenoh configuration no/such/zenoh.json5: "),
            "{e}"
        );
    }

    #[test]
    fn mesh_args_default_mode_applies_without_mode() {
        let a = args(None, &[], &["tcp/127.0.0.1:7447"]);
        let mode = |c: zenoh::Config| c.get_json("mode").unwrap();
        assert_eq!(mode(a.zenoh_config(Mode::Client).unwrap()), "\"client\"");
        assert_eq!(mode(a.zenoh_config(Mode::Peer).unwrap()), "\"peer\"");
        let a = args(Some(Mode::Client), &[], &["tcp/127.0.0.1:7447"]);
        assert_eq!(mode(a.zenoh_config(Mode::Peer).unwrap()), "\"client\"");
        assert!(!a.reaches_nothing() && MeshArgs::default().reaches_nothing());
    }

    #[test]
    fn mode_client_makes_a_peers_file_a_client_that_does_not_listen() {
        let dir = std::env::temp_dir().join(format!("capmesh-mesh-args-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("peer.json5");
        std::fs::write(
            &file,
            r#"{ mode: "peer", listen: { endpoints: ["tcp/0.0.0.0:7447"] },
                 connect: { endpoints: ["tcp/192.168.1.21:7447"] } }"#,
        )
        .unwrap();
        let with_file = |mode, listen: &[&str], connect: &[&str]| MeshArgs {
            zenoh_config: Some(file.clone()),
            ..args(mode, listen, connect)
        };
        let c = with_file(Some(Mode::Client), &[], &["tcp/192.168.1.10:7447"])
            .zenoh_config(Mode::Peer)
            .unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"client\"");
        assert_eq!(c.get_json("listen/endpoints").unwrap(), "[]");
        assert_eq!(
            c.get_json("connect/endpoints").unwrap(),
            "[\"tcp/192.168.1.10:7447\"]"
        );
        // Without --mode the file's peer listens as it says.
        let c = with_file(None, &[], &[]).zenoh_config(Mode::Peer).unwrap();
        assert_eq!(
            c.get_json("listen/endpoints").unwrap(),
            "[\"tcp/0.0.0.0:7447\"]"
        );
        let e = with_file(Some(Mode::Client), &["tcp/0.0.0.0:7448"], &[])
            .zenoh_config(Mode::Peer)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("--listen: a client session does not listen"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
