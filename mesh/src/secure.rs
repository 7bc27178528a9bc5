//! A fleet's mutual TLS and access control: who may say what on the mesh.
//!
//! Every session of a secure fleet holds a certificate of the fleet's CA whose common name
//! is its identity (a robot's id, an operator's, a viewer's, the physics stub's `world`, a
//! dispatcher's, a router's), links only with TLS 1.3 and client certificates, over QUIC by default
//! ([`SecureLink`]; `transport/link/protocols: ["quic"]`, so scouting cannot fall back to
//! TCP) and enforces the fleet's
//! `access_control` on every link: deny by default, and per identity (by
//! `cert_common_names`) what it may send in. [`access_control`] writes those rules from the
//! fleet's members; [`secure`] puts credentials and rules into a zenoh configuration;
//! [`check_credentials`] says before a session opens why its certificate would be refused
//! (expired, not yet valid, not signed by the fleet's CA).
//!
//! What the rules let each role send in (ingress; every role may receive what it
//! subscribes to, `egress` is open to members of the fleet only, since nobody else links):
//!
//! | role | may |
//! |---|---|
//! | every member | declare subscribers and liveliness subscribers, ask liveliness, on the fleet's keys |
//! | robot `X` | publish on `robot/X/**` (its team's graph `robot/X/odkg` too, when it is an agent); serve and answer `robot/X/*/*` (its one queryable for what is addressed to it: `robot/X/rpc/<from>`, `robot/X/offer/*`, `robot/X/body/<from>`), `robot/X/act`, `scope/*/favor/X/*` (and `scope/*/raw/X`, `capmesh bench`'s echo); the token `alive/X`; ask as itself, `robot/*/rpc/X` and `scope/*/favor/*/X`, and ask `scope/*/raw/*`, its own `robot/X/act` and, as its own driver, `robot/X/body/X` |
//! | operator `O` | ask `robot/*/offer/*` (offer jobs), `robot/*/act`, `world/site`, `world/snapshot`; ask any dispatcher as itself, `dispatch/*/<kind>/O` for each kind a dispatcher serves (`submit`, `jobs`, `cancel`) |
//! | dispatcher `D` (`capmesh dispatch --id D`) | serve and answer `dispatch/D/*/*` (operators' requests); ask `robot/*/offer/*` (offer the queued jobs) and, as itself, `robot/*/rpc/D` (a hello: the robots' state and pose, to choose whom to offer to) |
//! | viewer | nothing more: it watches |
//! | world (physics stub) | serve and answer `robot/*/act`, `world/site`, `world/snapshot`; publish `world/snapshot`; tell each robot its body, `robot/*/body/world` |
//! | router | anything on the fleet's keys (it forwards everyone's traffic and enforces these rules itself) |
//!
//! In a peer mesh every peer enforces the rules on its own links (scouted peers connect
//! directly); behind a router the router enforces them, and its clients trust it.
//!
//! A robot's request names its sender as the key's last chunk, and only that robot may ask
//! there: so a message that speaks for an agent (an acceptance, a release, a step, a
//! hand-over) is believed only when the robot it names asked it
//! (`capmesh_protocol::keys::Keys::sender_of`). That holds only while each link is the
//! identity its certificate names: zenoh 1.10.2 added a new link that claimed a known zenoh
//! id to that id's transport whatever its certificate, which capmesh's patch of
//! zenoh-transport refuses (`patches/zenoh-transport/PATCH.md`, docs/security.md).

use crate::ConfigError;
use capmesh_protocol::messages::operator_to_dispatcher::Request;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// Log directives (`tracing_subscriber::EnvFilter` syntax) that silence zenoh's warnings
/// on every link of a secure fleet, which say nothing wrong about it:
/// - `verify_name_on_connect: false` (the TLS and QUIC links warn that they skip name
///   checks: a fleet authenticates by its CA and the rules by common name, not by address);
/// - "Transport returned multiple network interfaces" (the access control, for each QUIC
///   link, whose client socket is bound to every interface): the fleet's rules name no
///   interfaces, and the tests check on QUIC links that they still deny.
pub const QUIET_LINK_WARNINGS: &str = "zenoh_link_tls::utils=error,\
zenoh_link_commons::quic::utils=error,zenoh::net::routing::interceptor::access_control=error";

/// A binary's log directives: `rust_log` (the `RUST_LOG` variable) or else `default`, then
/// each of [`QUIET_LINK_WARNINGS`] whose target they do not name already (so that a
/// systemd unit's `RUST_LOG=info,zenoh=warn` stays quiet, and `RUST_LOG=zenoh_link_tls=debug`
/// still shows that crate's debug lines).
pub fn log_directives(rust_log: Option<&str>, default: &str) -> String {
    let base = rust_log.filter(|r| !r.trim().is_empty()).unwrap_or(default);
    let mut out = base.to_string();
    for quiet in QUIET_LINK_WARNINGS.split(',') {
        let target = quiet.split('=').next().unwrap_or_default();
        // The crate a target belongs to: a directive on the crate or the target itself wins.
        let krate = target.split("::").next().unwrap_or_default();
        let named = base.split(',').any(|d| {
            let t = d.split('=').next().unwrap_or_default().trim();
            t == target || (t == krate && krate != "zenoh")
        });
        if !named {
            out.push(',');
            out.push_str(quiet);
        }
    }
    out
}

/// What a member of the fleet is, and so what the rules let it say.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// A robot: its own keys, favors on its scopes, the team rpc.
    Robot,
    /// May offer jobs (and lay job sites).
    Operator,
    /// May only watch.
    Viewer,
    /// The physics stub: serves every robot's body, the world's snapshot and sites.
    World,
    /// A dispatcher (`capmesh dispatch`): takes operators' jobs on its own keys and offers
    /// them to robots.
    Dispatcher,
    /// A zenoh router: forwards and enforces.
    Router,
}

impl Role {
    /// The role's name (in file names and the rules' ids).
    pub fn name(self) -> &'static str {
        match self {
            Role::Robot => "robot",
            Role::Operator => "operator",
            Role::Viewer => "viewer",
            Role::World => "world",
            Role::Dispatcher => "dispatcher",
            Role::Router => "router",
        }
    }
}

/// One identity of the fleet: its certificate's common name and its role.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Member {
    /// The certificate's common name (a robot's id for a robot).
    pub name: String,
    /// What it may do.
    pub role: Role,
}

impl Member {
    /// A member named `name` in `role`.
    pub fn new(name: &str, role: Role) -> Self {
        Self {
            name: name.to_string(),
            role,
        }
    }
}

/// The files a session needs for mutual TLS: the fleet CA's certificate, its own
/// certificate and its private key (PEM).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Credentials {
    /// The fleet CA's certificate.
    pub ca: PathBuf,
    /// This session's certificate (common name = its identity).
    pub cert: PathBuf,
    /// This session's private key.
    pub key: PathBuf,
}

impl Credentials {
    /// The credentials of `name` in a fleet directory written by `capmesh certs`
    /// (`DIR/ca.pem`, `DIR/<name>/cert.pem`, `DIR/<name>/key.pem`).
    pub fn in_fleet_dir(dir: &Path, name: &str) -> Self {
        Self {
            ca: dir.join("ca.pem"),
            cert: dir.join(name).join("cert.pem"),
            key: dir.join(name).join("key.pem"),
        }
    }
}

fn rule(id: String, messages: &[&str], keys: Vec<String>) -> Value {
    json!({
        "id": id,
        "messages": messages,
        "flows": ["ingress"],
        "permission": "allow",
        "key_exprs": keys,
    })
}

/// The fleet's `access_control` section (zenoh 1.10): deny by default; what each member may
/// send in, by its certificate's common name (the table of this module). `fleet` is the
/// fleet's name in key expressions; names are key expression chunks (checked by the caller:
/// `keys::check_chunk`).
pub fn access_control(fleet: &str, members: &[Member]) -> Value {
    let p = format!("{}/{fleet}", capmesh_protocol::keys::ROOT);
    let all = format!("{p}/**");
    let mut rules = vec![
        json!({
            "id": "egress",
            "messages": ["put", "delete", "declare_subscriber", "query", "reply",
                         "declare_queryable", "liveliness_token",
                         "declare_liveliness_subscriber", "liveliness_query"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [all.clone()],
        }),
        rule(
            "watch".into(),
            &[
                "declare_subscriber",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            vec![all.clone()],
        ),
    ];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    let mut shared = vec![
        ("robots", Role::Robot),
        ("operators", Role::Operator),
        ("world", Role::World),
        ("routers", Role::Router),
    ];
    shared.retain(|(_, role)| members.iter().any(|m| m.role == *role));
    for (id, role) in &shared {
        let r = match role {
            // Robots ask one another on their own chunk of the key (`robot-X-ask`, below);
            // what they share here is the benchmark's raw echo.
            Role::Robot => vec![rule(
                "robots-ask".into(),
                &["query"],
                vec![format!("{p}/scope/*/raw/*")],
            )],
            Role::Operator => vec![rule(
                "operators-ask".into(),
                &["query"],
                vec![
                    format!("{p}/robot/*/offer/*"),
                    format!("{p}/robot/*/act"),
                    format!("{p}/world/site"),
                    format!("{p}/world/snapshot"),
                ],
            )],
            Role::World => vec![
                rule(
                    "world-serve".into(),
                    &["declare_queryable", "reply"],
                    vec![
                        format!("{p}/robot/*/act"),
                        format!("{p}/world/site"),
                        format!("{p}/world/snapshot"),
                    ],
                ),
                rule(
                    "world-publish".into(),
                    &["put"],
                    vec![format!("{p}/world/snapshot")],
                ),
                // Each robot's body, told to the robot's addressed queryable as `world`.
                rule(
                    "world-tell".into(),
                    &["query"],
                    vec![format!("{p}/robot/*/body/world")],
                ),
            ],
            Role::Router => vec![rule(
                "routers-all".into(),
                &[
                    "put",
                    "delete",
                    "query",
                    "reply",
                    "declare_queryable",
                    "liveliness_token",
                ],
                vec![all.clone()],
            )],
            // Their rules name each one's own keys (below).
            Role::Viewer | Role::Dispatcher => Vec::new(),
        };
        let ids: Vec<Value> = r.iter().map(|r| r["id"].clone()).collect();
        rules.extend(r);
        let names: Vec<&str> = members
            .iter()
            .filter(|m| m.role == *role)
            .map(|m| m.name.as_str())
            .collect();
        subjects.push(json!({ "id": format!("{id}"), "cert_common_names": names }));
        policies.push(json!({ "id": format!("{id}"), "rules": ids, "subjects": [id] }));
    }
    for m in members.iter().filter(|m| m.role == Role::Robot) {
        let x = &m.name;
        let own = vec![
            rule(
                format!("robot-{x}-publish"),
                &["put", "delete"],
                vec![format!("{p}/robot/{x}/**")],
            ),
            rule(
                format!("robot-{x}-serve"),
                &["declare_queryable", "reply"],
                // One queryable for what is addressed to X (`Keys::addressed`): robots' rpc
                // on `robot/X/rpc/<from>`, operators' offers on `robot/X/offer/*`, its
                // body's reports on `robot/X/body/<from>`. Who may ask which kind is said by
                // the asking rules (robots: `rpc/<self>` only; operators: `offer/*`; the
                // world: `body/world`; X's own driver: `body/X`), and the robot dispatches
                // by the kind chunk.
                vec![
                    format!("{p}/robot/{x}/*/*"),
                    format!("{p}/robot/{x}/act"),
                    format!("{p}/scope/*/favor/{x}/*"),
                    format!("{p}/scope/*/raw/{x}"),
                ],
            ),
            // What robot X asks of other robots names X as its last chunk (`Keys::rpc`,
            // `Keys::favor`): so the receiver knows who asked (`Keys::sender_of`).
            rule(
                format!("robot-{x}-ask"),
                &["query"],
                vec![
                    format!("{p}/robot/*/rpc/{x}"),
                    format!("{p}/scope/*/favor/*/{x}"),
                ],
            ),
            rule(
                format!("robot-{x}-alive"),
                &["liveliness_token"],
                vec![format!("{p}/alive/{x}")],
            ),
            rule(
                format!("robot-{x}-body"),
                &["query"],
                vec![
                    format!("{p}/robot/{x}/act"),
                    format!("{p}/robot/{x}/body/{x}"),
                ],
            ),
        ];
        push_own(&mut rules, &mut subjects, &mut policies, "robot", x, own);
    }
    for m in members.iter().filter(|m| m.role == Role::Operator) {
        let x = &m.name;
        // What an operator asks a dispatcher names it as the key's last chunk
        // (`Keys::dispatch`), so the dispatcher's keys say which operator asked.
        let own = vec![rule(
            format!("operator-{x}-ask"),
            &["query"],
            Request::KINDS
                .iter()
                .map(|kind| format!("{p}/dispatch/*/{kind}/{x}"))
                .collect(),
        )];
        push_own(&mut rules, &mut subjects, &mut policies, "operator", x, own);
    }
    for m in members.iter().filter(|m| m.role == Role::Dispatcher) {
        let x = &m.name;
        let own = vec![
            // Its one queryable (`Keys::dispatcher`); it answers on the key asked.
            rule(
                format!("dispatcher-{x}-serve"),
                &["declare_queryable", "reply"],
                vec![format!("{p}/dispatch/{x}/*/*")],
            ),
            // Job offers, as operators make them, and a hello to every robot as itself
            // (robots answer a hello whoever asks; what else a robot takes on `rpc` needs
            // a hold's or a membership's token, which only favor rounds give).
            rule(
                format!("dispatcher-{x}-ask"),
                &["query"],
                vec![
                    format!("{p}/robot/*/offer/*"),
                    format!("{p}/robot/*/rpc/{x}"),
                ],
            ),
        ];
        push_own(
            &mut rules,
            &mut subjects,
            &mut policies,
            "dispatcher",
            x,
            own,
        );
    }
    let everyone: Vec<&str> = members.iter().map(|m| m.name.as_str()).collect();
    if !everyone.is_empty() {
        subjects.push(json!({ "id": "members", "cert_common_names": everyone }));
        policies.push(
            json!({ "id": "members", "rules": ["egress", "watch"], "subjects": ["members"] }),
        );
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// Whether the fleet's rules `acl` ([`access_control`]) hold rules of `name`'s own in
/// `role`: true for each robot, operator and dispatcher of the fleet (whose rules name
/// them), false for any other name or role (a fleet directory written before the role had
/// rules of its own, say).
pub fn names_member(acl: &Value, name: &str, role: Role) -> bool {
    let subject = format!("{}-{name}", role.name());
    acl["subjects"].as_array().is_some_and(|subjects| {
        subjects
            .iter()
            .any(|s| s["id"] == subject.as_str() && s["cert_common_names"] == json!([name]))
    })
}

/// The `access_control` section of a zenoh configuration, if it has one.
pub fn acl_of(config: &zenoh::Config) -> Option<Value> {
    let json = config.get_json("access_control").ok()?;
    serde_json::from_str(&json).ok()
}

/// Adds `own`, the rules of member `name` alone, under a subject and a policy of its own,
/// `<role>-<name>`.
fn push_own(
    rules: &mut Vec<Value>,
    subjects: &mut Vec<Value>,
    policies: &mut Vec<Value>,
    role: &str,
    name: &str,
    own: Vec<Value>,
) {
    let ids: Vec<Value> = own.iter().map(|r| r["id"].clone()).collect();
    rules.extend(own);
    let subject = format!("{role}-{name}");
    subjects.push(json!({ "id": subject, "cert_common_names": [name] }));
    policies.push(json!({ "id": subject, "rules": ids, "subjects": [subject] }));
}

/// The link protocol a secure fleet uses. Both carry TLS 1.3 with client certificates of
/// the fleet's CA, read from the same `transport/link/tls` settings, and both give the
/// access control the peer certificate's common name.
///
/// QUIC is the default because zenoh 1.10.2's TLS link is unsound under concurrent traffic:
/// it reads and writes one rustls stream from two tasks at once (upstream
/// eclipse-zenoh/zenoh#2557, open). A write that meets a read mid-record fails with
/// "handshake not complete", the link is closed and what was in flight is lost (about one
/// job offer in 100-200 on a loaded machine, docs/security.md). QUIC's streams have their
/// own send and receive halves. TLS stays for networks that block UDP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SecureLink {
    /// `quic/HOST:PORT` (UDP).
    #[default]
    Quic,
    /// `tls/HOST:PORT` (TCP).
    Tls,
}

impl SecureLink {
    /// The endpoint scheme (`quic`, `tls`), also the `transport/link/protocols` entry.
    pub fn scheme(self) -> &'static str {
        match self {
            SecureLink::Quic => "quic",
            SecureLink::Tls => "tls",
        }
    }

    /// The one secure link all of `endpoints` use (the default when there are none), or
    /// why there is none: an endpoint that is neither `quic/` nor `tls/`, or a mix.
    pub fn of_endpoints<'a>(
        endpoints: impl IntoIterator<Item = &'a String>,
    ) -> Result<SecureLink, String> {
        let mut link: Option<SecureLink> = None;
        for e in endpoints {
            let this = if e.starts_with("quic/") {
                SecureLink::Quic
            } else if e.starts_with("tls/") {
                SecureLink::Tls
            } else {
                return Err(format!(
                    "`{e}`: a secure fleet links over QUIC or TLS only (quic/HOST:PORT or tls/HOST:PORT)"
                ));
            };
            match link {
                Some(l) if l != this => {
                    return Err(format!(
                    "`{e}`: every endpoint of a secure fleet uses one link, and another one is {}/",
                    l.scheme()
                ))
                }
                _ => link = Some(this),
            }
        }
        Ok(link.unwrap_or_default())
    }
}

/// The `transport/link` settings of mutual TLS with `creds` over `link`: that protocol
/// only, client certificates required, links closed when a certificate expires. Names are
/// not checked against addresses (robots are reached by IP; the fleet's CA and the rules by
/// common name are what authenticate).
pub fn tls_settings(creds: &Credentials, link: SecureLink) -> Vec<(&'static str, Value)> {
    let path = |p: &Path| Value::String(p.display().to_string());
    vec![
        ("transport/link/protocols", json!([link.scheme()])),
        ("transport/link/tls/root_ca_certificate", path(&creds.ca)),
        ("transport/link/tls/listen_certificate", path(&creds.cert)),
        ("transport/link/tls/listen_private_key", path(&creds.key)),
        ("transport/link/tls/connect_certificate", path(&creds.cert)),
        ("transport/link/tls/connect_private_key", path(&creds.key)),
        ("transport/link/tls/enable_mtls", json!(true)),
        ("transport/link/tls/verify_name_on_connect", json!(false)),
        ("transport/link/tls/close_link_on_expiration", json!(true)),
    ]
}

/// Makes `config` a secure session of the fleet: mutual TLS with `creds` over `link` and
/// the fleet's `acl` ([`access_control`]). Endpoints stay as they are (they must be of
/// `link`'s scheme).
pub fn secure(
    config: &mut zenoh::Config,
    creds: &Credentials,
    acl: &Value,
    link: SecureLink,
) -> Result<(), ConfigError> {
    let mut insert = |key: &str, value: &Value| {
        config
            .insert_json5(key, &value.to_string())
            .map_err(|e| ConfigError {
                what: format!("zenoh configuration {key}"),
                message: crate::tidy(&e.to_string()),
            })
    };
    for (key, value) in tls_settings(creds, link) {
        insert(key, &value)?;
    }
    insert("access_control", acl)
}

/// A fleet directory written by `capmesh certs`: opens any member's session securely.
#[derive(Debug, Clone)]
pub struct FleetDir {
    dir: PathBuf,
    acl: Value,
}

impl FleetDir {
    /// Reads the fleet's rules (`DIR/access_control.json5`).
    pub fn open(dir: &Path) -> Result<FleetDir, CredentialError> {
        let path = dir.join("access_control.json5");
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(&path).map_err(|source| CredentialError::Read {
            path: shown.clone(),
            source,
        })?;
        let acl = serde_json::from_str(&text).map_err(|e| CredentialError::BadRules {
            path: shown,
            reason: e.to_string(),
        })?;
        Ok(FleetDir {
            dir: dir.to_path_buf(),
            acl,
        })
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The fleet's `access_control`.
    pub fn acl(&self) -> &Value {
        &self.acl
    }

    /// `name`'s files.
    pub fn credentials(&self, name: &str) -> Credentials {
        Credentials::in_fleet_dir(&self.dir, name)
    }

    /// Makes `config` a secure session of `name` over `link` ([`secure`]).
    pub fn apply(
        &self,
        config: &mut zenoh::Config,
        name: &str,
        link: SecureLink,
    ) -> Result<(), ConfigError> {
        secure(config, &self.credentials(name), &self.acl, link)
    }
}

/// The credentials a zenoh configuration uses to connect over TLS, if it names a client
/// certificate (`transport/link/tls/{root_ca_certificate, connect_certificate,
/// connect_private_key}`).
pub fn credentials_of(config: &zenoh::Config) -> Option<Credentials> {
    let path = |key: &str| {
        let json = config.get_json(&format!("transport/link/tls/{key}")).ok()?;
        match serde_json::from_str::<Value>(&json).ok()? {
            Value::String(p) => Some(PathBuf::from(p)),
            _ => None,
        }
    };
    Some(Credentials {
        ca: path("root_ca_certificate")?,
        cert: path("connect_certificate")?,
        key: path("connect_private_key")?,
    })
}

/// Who a session of `config` is on its secure fleet: its certificate, checked
/// ([`check_credentials`]: a certificate peers would refuse is an error saying why); `None`
/// for a session of a plain fleet (no client certificate in `config`).
pub fn identity_of(config: &zenoh::Config) -> Result<Option<CertInfo>, CredentialError> {
    credentials_of(config)
        .map(|creds| check_credentials(&creds))
        .transpose()
}

/// Why a session's certificate would be refused by the fleet.
#[derive(Debug, thiserror::Error)]
pub enum CredentialError {
    /// A file cannot be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A file is not a PEM certificate.
    #[error("{path}: not a PEM certificate: {reason}")]
    NotACertificate {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// The fleet's rules do not parse.
    #[error("{path}: not the fleet's access control (JSON): {reason}")]
    BadRules {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// The certificate's validity is over, or has not begun.
    #[error("{path}: certificate of `{name}` is valid from {not_before} to {not_after}, not now ({now}): peers will refuse it")]
    OutOfDate {
        /// The file.
        path: String,
        /// Its common name.
        name: String,
        /// Start of validity.
        not_before: String,
        /// End of validity.
        not_after: String,
        /// Now.
        now: String,
    },
    /// The certificate is not signed by the fleet's CA.
    #[error("{path}: certificate of `{name}` is not signed by the fleet's CA {ca}: peers will refuse it")]
    OtherCa {
        /// The file.
        path: String,
        /// Its common name.
        name: String,
        /// The CA file.
        ca: String,
    },
}

/// What [`check_credentials`] found: the certificate's common name and the end of its
/// validity.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CertInfo {
    /// The common name (the session's identity).
    pub name: String,
    /// When it expires (RFC 2822 text).
    pub not_after: String,
    /// Seconds until then.
    pub seconds_left: i64,
}

fn read_pem(path: &Path) -> Result<x509_parser::pem::Pem, CredentialError> {
    let shown = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| CredentialError::Read {
        path: shown.clone(),
        source,
    })?;
    let (_, pem) =
        x509_parser::pem::parse_x509_pem(&bytes).map_err(|e| CredentialError::NotACertificate {
            path: shown,
            reason: e.to_string(),
        })?;
    Ok(pem)
}

/// Checks a session's certificate before it joins: readable, valid now, signed by the
/// fleet's CA. Peers check the same at the handshake and refuse the link; this says why in
/// words (a refused handshake is a TLS alert on the other side).
pub fn check_credentials(creds: &Credentials) -> Result<CertInfo, CredentialError> {
    let shown = creds.cert.display().to_string();
    let not_cert = |reason: String| CredentialError::NotACertificate {
        path: shown.clone(),
        reason,
    };
    let ca_pem = read_pem(&creds.ca)?;
    let cert_pem = read_pem(&creds.cert)?;
    let ca = ca_pem
        .parse_x509()
        .map_err(|e| CredentialError::NotACertificate {
            path: creds.ca.display().to_string(),
            reason: e.to_string(),
        })?;
    let cert = cert_pem.parse_x509().map_err(|e| not_cert(e.to_string()))?;
    let name = cert
        .subject()
        .iter_common_name()
        .next()
        .and_then(|cn| cn.as_str().ok())
        .unwrap_or("")
        .to_string();
    let validity = cert.validity();
    let now = x509_parser::time::ASN1Time::now();
    let text = |t: &x509_parser::time::ASN1Time| t.to_rfc2822().unwrap_or_else(|e| e);
    if !validity.is_valid_at(now) {
        return Err(CredentialError::OutOfDate {
            path: shown,
            name,
            not_before: text(&validity.not_before),
            not_after: text(&validity.not_after),
            now: text(&now),
        });
    }
    if cert.issuer() != ca.subject() || cert.verify_signature(Some(ca.public_key())).is_err() {
        return Err(CredentialError::OtherCa {
            path: shown,
            name,
            ca: creds.ca.display().to_string(),
        });
    }
    Ok(CertInfo {
        name,
        not_after: text(&validity.not_after),
        seconds_left: validity
            .time_to_expiration()
            .map_or(0, |d| d.whole_seconds()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_deny_by_default_and_name_each_robot() {
        let members = [
            Member::new("M1", Role::Robot),
            Member::new("S1", Role::Robot),
            Member::new("operator", Role::Operator),
            Member::new("viewer", Role::Viewer),
        ];
        let acl = access_control("lab", &members);
        assert_eq!(acl["default_permission"], "deny");
        assert_eq!(acl["enabled"], true);
        let rule = |id: &str| {
            acl["rules"]
                .as_array()
                .unwrap()
                .iter()
                .find(|r| r["id"] == id)
                .cloned()
                .unwrap_or_else(|| panic!("no rule {id}"))
        };
        assert_eq!(
            rule("robot-M1-alive")["key_exprs"],
            json!(["capmesh/lab/alive/M1"])
        );
        assert!(rule("robot-S1-serve")["key_exprs"]
            .as_array()
            .unwrap()
            .contains(&json!("capmesh/lab/scope/*/favor/S1/*")));
        // A robot asks other robots only on its own chunk, so the receiver knows who asked.
        assert_eq!(
            rule("robot-S1-ask")["key_exprs"],
            json!([
                "capmesh/lab/robot/*/rpc/S1",
                "capmesh/lab/scope/*/favor/*/S1"
            ])
        );
        assert_eq!(
            rule("robots-ask")["key_exprs"],
            json!(["capmesh/lab/scope/*/raw/*"])
        );
        // Nobody but a robot's own rules writes on its keys: no shared team graph key.
        assert!(!acl.to_string().contains("team/"), "{acl}");
        assert_eq!(
            rule("operators-ask")["key_exprs"][0],
            "capmesh/lab/robot/*/offer/*"
        );
        // One queryable serves what is addressed to a robot; only the asking rules tell an
        // operator's offer from a robot's rpc.
        assert_eq!(
            rule("robot-M1-serve")["key_exprs"][0],
            "capmesh/lab/robot/M1/*/*"
        );
        // No robot rule lets a robot ask an offer key; the viewer has only the shared ones.
        for r in acl["rules"].as_array().unwrap() {
            if r["id"].as_str().unwrap().starts_with("robot") {
                assert!(
                    !r["key_exprs"].to_string().contains("offer")
                        || r["messages"] != json!(["query"]),
                    "{r}"
                );
            }
        }
        let viewer_policies: Vec<&Value> = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| {
                let subject = p["subjects"][0].as_str().unwrap();
                acl["subjects"].as_array().unwrap().iter().any(|s| {
                    s["id"] == subject
                        && s["cert_common_names"]
                            .as_array()
                            .unwrap()
                            .contains(&json!("viewer"))
                })
            })
            .collect();
        assert_eq!(viewer_policies.len(), 1);
        assert_eq!(viewer_policies[0]["rules"], json!(["egress", "watch"]));
        // zenoh takes it, and the credentials can be read back from it.
        let creds = Credentials::in_fleet_dir(Path::new("/nonexistent"), "M1");
        let mut config = zenoh::Config::default();
        assert_eq!(credentials_of(&config), None);
        secure(&mut config, &creds, &acl, SecureLink::default()).unwrap();
        assert_eq!(credentials_of(&config), Some(creds.clone()));
        assert_eq!(
            config.get_json("transport/link/protocols").unwrap(),
            "[\"quic\"]"
        );
        secure(&mut config, &creds, &acl, SecureLink::Tls).unwrap();
        assert_eq!(
            config.get_json("transport/link/protocols").unwrap(),
            "[\"tls\"]"
        );
    }

    /// Whether `acl` lets the member with common name `name` send `message` on `key`: a
    /// policy of a subject naming it holds a rule for that message and flow `ingress` whose
    /// key expressions include `key` (as zenoh's access control decides, deny by default).
    fn allows(acl: &Value, name: &str, message: &str, key: &str) -> bool {
        let key = zenoh::key_expr::KeyExpr::new(key).unwrap();
        let subjects: Vec<&Value> = acl["subjects"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|s| {
                s["cert_common_names"]
                    .as_array()
                    .unwrap()
                    .contains(&json!(name))
            })
            .map(|s| &s["id"])
            .collect();
        let rule_ids: Vec<&Value> = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| subjects.contains(&&p["subjects"][0]))
            .flat_map(|p| p["rules"].as_array().unwrap())
            .collect();
        acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| rule_ids.contains(&&r["id"]))
            .filter(|r| r["flows"] == json!(["ingress"]) && r["permission"] == "allow")
            .filter(|r| r["messages"].as_array().unwrap().contains(&json!(message)))
            .flat_map(|r| r["key_exprs"].as_array().unwrap())
            .any(|k| {
                zenoh::key_expr::KeyExpr::new(k.as_str().unwrap())
                    .unwrap()
                    .includes(&key)
            })
    }

    #[test]
    fn a_dispatcher_serves_its_own_keys_and_only_operators_ask_it() {
        let members = [
            Member::new("M1", Role::Robot),
            Member::new("operator", Role::Operator),
            Member::new("ops2", Role::Operator),
            Member::new("viewer", Role::Viewer),
            Member::new("world", Role::World),
            Member::new("main", Role::Dispatcher),
            Member::new("backup", Role::Dispatcher),
        ];
        let acl = access_control("lab", &members);
        let rule = |id: &str| {
            acl["rules"]
                .as_array()
                .unwrap()
                .iter()
                .find(|r| r["id"] == id)
                .cloned()
                .unwrap_or_else(|| panic!("no rule {id}"))
        };
        // A dispatcher's rules name its own id.
        assert_eq!(
            rule("dispatcher-main-serve")["key_exprs"],
            json!(["capmesh/lab/dispatch/main/*/*"])
        );
        assert_eq!(
            rule("dispatcher-main-serve")["messages"],
            json!(["declare_queryable", "reply"])
        );
        assert_eq!(
            rule("dispatcher-main-ask")["key_exprs"],
            json!([
                "capmesh/lab/robot/*/offer/*",
                "capmesh/lab/robot/*/rpc/main"
            ])
        );
        assert_eq!(rule("dispatcher-main-ask")["messages"], json!(["query"]));
        // An operator asks every dispatcher as itself, each kind a dispatcher serves.
        assert_eq!(
            rule("operator-ops2-ask")["key_exprs"],
            json!([
                "capmesh/lab/dispatch/*/submit/ops2",
                "capmesh/lab/dispatch/*/jobs/ops2",
                "capmesh/lab/dispatch/*/cancel/ops2"
            ])
        );
        // No robot rule names a dispatcher key.
        for r in acl["rules"].as_array().unwrap() {
            if r["id"].as_str().unwrap().starts_with("robot") {
                assert!(!r["key_exprs"].to_string().contains("dispatch"), "{r}");
            }
        }
        let submit = |d: &str, from: &str| format!("capmesh/lab/dispatch/{d}/submit/{from}");
        let yes = [
            ("operator", "query", submit("main", "operator")),
            (
                "operator",
                "query",
                "capmesh/lab/dispatch/backup/jobs/operator".into(),
            ),
            (
                "ops2",
                "query",
                "capmesh/lab/dispatch/main/cancel/ops2".into(),
            ),
            // Operators still offer directly.
            ("operator", "query", "capmesh/lab/robot/M1/offer/*".into()),
            (
                "main",
                "declare_queryable",
                "capmesh/lab/dispatch/main/*/*".into(),
            ),
            ("main", "reply", submit("main", "operator")),
            ("main", "query", "capmesh/lab/robot/M1/offer/*".into()),
            ("main", "query", "capmesh/lab/robot/*/rpc/main".into()),
            (
                "main",
                "declare_subscriber",
                "capmesh/lab/robot/*/decision".into(),
            ),
            (
                "main",
                "declare_liveliness_subscriber",
                "capmesh/lab/alive/*".into(),
            ),
            ("main", "liveliness_query", "capmesh/lab/alive/*".into()),
            // What robots answer the dispatcher on: their own keys.
            ("M1", "reply", "capmesh/lab/robot/M1/offer/*".into()),
            ("M1", "reply", "capmesh/lab/robot/M1/rpc/main".into()),
        ];
        let no = [
            // An operator asks only as itself, and a robot, the world or a viewer not at all.
            ("operator", "query", submit("main", "ops2")),
            (
                "operator",
                "query",
                "capmesh/lab/dispatch/main/*/operator".into(),
            ),
            ("M1", "query", submit("main", "M1")),
            ("M1", "query", "capmesh/lab/dispatch/main/cancel/M1".into()),
            ("world", "query", submit("main", "world")),
            (
                "viewer",
                "query",
                "capmesh/lab/dispatch/main/jobs/viewer".into(),
            ),
            ("main", "query", submit("backup", "main")),
            // Nobody but the dispatcher serves its keys.
            (
                "M1",
                "declare_queryable",
                "capmesh/lab/dispatch/main/*/*".into(),
            ),
            (
                "M1",
                "declare_queryable",
                "capmesh/lab/dispatch/M1/*/*".into(),
            ),
            (
                "operator",
                "declare_queryable",
                "capmesh/lab/dispatch/main/*/*".into(),
            ),
            (
                "backup",
                "declare_queryable",
                "capmesh/lab/dispatch/main/*/*".into(),
            ),
            ("M1", "reply", submit("main", "operator")),
            ("backup", "reply", submit("main", "operator")),
            // Nothing of a robot's own: its rpc in another's name, favors, keys, token.
            ("main", "query", "capmesh/lab/robot/M1/rpc/M2".into()),
            ("main", "query", "capmesh/lab/robot/*/rpc/*".into()),
            ("main", "query", "capmesh/lab/scope/all/favor/*/main".into()),
            (
                "main",
                "reply",
                "capmesh/lab/scope/all/favor/main/M1".into(),
            ),
            (
                "main",
                "declare_queryable",
                "capmesh/lab/robot/M1/*/*".into(),
            ),
            ("main", "put", "capmesh/lab/robot/M1/decision".into()),
            ("main", "liveliness_token", "capmesh/lab/alive/main".into()),
            ("main", "query", "capmesh/lab/robot/M1/act".into()),
            ("main", "query", "capmesh/lab/world/site".into()),
            ("main", "query", "capmesh/lab/robot/M1/body/main".into()),
        ];
        for (who, message, key) in &yes {
            assert!(allows(&acl, who, message, key), "{who} may {message} {key}");
        }
        for (who, message, key) in &no {
            assert!(
                !allows(&acl, who, message, key),
                "{who} may not {message} {key}"
            );
        }
        assert!(names_member(&acl, "main", Role::Dispatcher));
        assert!(names_member(&acl, "ops2", Role::Operator));
        assert!(!names_member(&acl, "operator", Role::Dispatcher));
        assert!(!names_member(&acl, "world", Role::Dispatcher));
        // What a member's zenoh configuration holds is read back.
        let creds = Credentials::in_fleet_dir(Path::new("/nonexistent"), "main");
        let mut config = zenoh::Config::default();
        assert!(!acl_of(&config).is_some_and(|a| names_member(&a, "main", Role::Dispatcher)));
        secure(&mut config, &creds, &acl, SecureLink::default()).unwrap();
        assert!(names_member(
            &acl_of(&config).unwrap(),
            "main",
            Role::Dispatcher
        ));
    }

    #[test]
    fn link_warnings_are_quiet_unless_rust_log_names_them() {
        let d = log_directives(None, "warn");
        assert_eq!(d, format!("warn,{QUIET_LINK_WARNINGS}"));
        // The systemd unit's: zenoh=warn names zenoh's crate only, the links stay quiet.
        let d = log_directives(Some("info,zenoh=warn"), "warn");
        assert!(
            d.starts_with("info,zenoh=warn,") && d.contains("quic::utils=error"),
            "{d}"
        );
        assert!(d.contains("access_control=error"), "{d}");
        // Asked for by name: left alone.
        let d = log_directives(Some("zenoh_link_tls=debug"), "warn");
        assert!(!d.contains("zenoh_link_tls::utils=error"), "{d}");
        assert!(d.contains("zenoh_link_commons::quic::utils=error"), "{d}");
        assert_eq!(
            log_directives(Some(" "), "warn"),
            log_directives(None, "warn")
        );
    }

    #[test]
    fn a_fleet_uses_one_secure_link() {
        let e = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(SecureLink::of_endpoints(&e(&[])), Ok(SecureLink::Quic));
        assert_eq!(
            SecureLink::of_endpoints(&e(&["quic/0.0.0.0:7447", "quic/10.0.0.2:7447"])),
            Ok(SecureLink::Quic)
        );
        assert_eq!(
            SecureLink::of_endpoints(&e(&["tls/0.0.0.0:7447"])),
            Ok(SecureLink::Tls)
        );
        let plain = SecureLink::of_endpoints(&e(&["tcp/0.0.0.0:7447"])).unwrap_err();
        assert!(plain.contains("`tcp/0.0.0.0:7447`"), "{plain}");
        let mixed =
            SecureLink::of_endpoints(&e(&["quic/0.0.0.0:7447", "tls/10.0.0.2:7447"])).unwrap_err();
        assert!(
            mixed.contains("`tls/10.0.0.2:7447`") && mixed.contains("quic/"),
            "{mixed}"
        );
    }
}
