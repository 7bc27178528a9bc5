//! A fleet's certificates (`capmesh certs`): a fleet CA, one certificate per member (common
//! name = robot id, operator, viewer, `world`, router), each member's zenoh configuration
//! with mutual TLS and the fleet's access control ([`capmesh_mesh::secure`]).
//!
//! A fleet directory:
//!
//! ```text
//! DIR/ca.pem  ca.key          the fleet CA (key mode 0600; kept on re-runs unless asked)
//! DIR/members.json            who is in the fleet, in which role (re-runs add to it)
//! DIR/access_control.json5    the rules every session enforces (also inside each zenoh.json5)
//! DIR/<name>/cert.pem key.pem the member's certificate and key (mode 0600)
//! DIR/<name>/zenoh.json5      the member's zenoh configuration (TLS only, mTLS, the rules)
//! ```
//!
//! Private keys are written with mode 0600 in directories of mode 0700 and never printed.

use anyhow::{anyhow, bail, Context, Result};
use capmesh_mesh::secure::{self, Credentials, Member, Role};
use capmesh_protocol::keys::check_chunk;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use time::{Duration, OffsetDateTime};

/// What to write: the fleet, its members and where their sessions listen and connect.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The fleet's name in key expressions.
    pub fleet: String,
    /// The members to issue certificates for (added to those already in the directory).
    pub members: Vec<Member>,
    /// Days each new certificate is valid.
    pub days: i64,
    /// Make a new CA even when the directory has one (every certificate is issued again).
    pub new_ca: bool,
    /// Issue certificates again for members that have one.
    pub reissue: bool,
    /// Where the files will be on the machines that use them (paths inside each
    /// zenoh.json5); the directory itself (absolute) when `None`.
    pub installed_at: Option<PathBuf>,
    /// Endpoints robots (and the world) listen on, e.g. `quic/0.0.0.0:7447`; all of them and
    /// of `connect` use one secure link ([`secure::SecureLink`], QUIC when there are none).
    pub listen: Vec<String>,
    /// Endpoints every member connects to (peers' or a router's `quic/...` or `tls/...`).
    pub connect: Vec<String>,
}

/// What one run wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Written {
    /// True when the CA was made by this run (not kept).
    pub new_ca: bool,
    /// Members issued a certificate by this run.
    pub issued: Vec<String>,
    /// Members whose certificate was kept.
    pub kept: Vec<String>,
    /// Every member of the fleet now.
    pub members: Vec<Member>,
}

/// Writes `contents` to `path` with `mode` (a private key: 0600), replacing the file.
fn write_file(path: &Path, contents: &[u8], mode: u32) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(mode)
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    // An existing file keeps its mode on open: set it.
    f.set_permissions(std::fs::Permissions::from_mode(mode))
        .with_context(|| format!("cannot set the mode of {}", path.display()))?;
    f.write_all(contents)
        .with_context(|| format!("cannot write {}", path.display()))
}

fn private_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).with_context(|| format!("cannot create {}", path.display()))?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o700))
        .with_context(|| format!("cannot set the mode of {}", path.display()))
}

fn role_of(name: &str) -> Option<Role> {
    [
        Role::Robot,
        Role::Operator,
        Role::Viewer,
        Role::World,
        Role::Dispatcher,
        Role::Router,
    ]
    .into_iter()
    .find(|r| r.name() == name)
}

fn read_members(dir: &Path) -> Result<Vec<Member>> {
    let path = dir.join("members.json");
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let map: BTreeMap<String, String> = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a map of member to role", path.display()))?;
    map.into_iter()
        .map(|(name, role)| {
            let role = role_of(&role).ok_or_else(|| {
                anyhow!("{}: member `{name}`: unknown role `{role}`", path.display())
            })?;
            Ok(Member { name, role })
        })
        .collect()
}

/// The fleet's CA: made (and written) when there is none or when asked, else loaded.
fn ca(dir: &Path, fleet: &str, days: i64, new: bool) -> Result<(Issuer<'static, KeyPair>, bool)> {
    let (cert_path, key_path) = (dir.join("ca.pem"), dir.join("ca.key"));
    if cert_path.exists() && !new {
        let key_pem = std::fs::read_to_string(&key_path)
            .with_context(|| format!("the CA's key {} (ca.pem is there)", key_path.display()))?;
        let key = KeyPair::from_pem(&key_pem)
            .map_err(|e| anyhow!("{}: not a private key: {e}", key_path.display()))?;
        let pem = std::fs::read_to_string(&cert_path)
            .with_context(|| format!("cannot read {}", cert_path.display()))?;
        let issuer = Issuer::from_ca_cert_pem(&pem, key)
            .map_err(|e| anyhow!("{}: not a CA certificate: {e}", cert_path.display()))?;
        return Ok((issuer, false));
    }
    let mut params = CertificateParams::new(Vec::<String>::new())?;
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params
        .distinguished_name
        .push(DnType::CommonName, format!("capmesh fleet {fleet} CA"));
    params
        .distinguished_name
        .push(DnType::OrganizationName, "capmesh");
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let now = OffsetDateTime::now_utc();
    params.not_before = now - Duration::hours(1);
    // The CA outlives the certificates it signs.
    params.not_after = now + Duration::days(days.max(1) * 2);
    let key = KeyPair::generate()?;
    let cert = params.self_signed(&key)?;
    write_file(&key_path, key.serialize_pem().as_bytes(), 0o600)?;
    write_file(&cert_path, cert.pem().as_bytes(), 0o644)?;
    Ok((Issuer::new(params, key), true))
}

/// Issues `name`'s certificate, valid from `not_before` to `not_after`, and writes it and
/// its key (0600) into `DIR/<name>/`.
pub fn issue(
    dir: &Path,
    issuer: &Issuer<'static, KeyPair>,
    name: &str,
    not_before: OffsetDateTime,
    not_after: OffsetDateTime,
) -> Result<()> {
    check_chunk(name).map_err(|e| anyhow!("member name: {e}"))?;
    let mut params = CertificateParams::new(vec![name.to_string()])?;
    params.distinguished_name.push(DnType::CommonName, name);
    params
        .distinguished_name
        .push(DnType::OrganizationName, "capmesh");
    params.use_authority_key_identifier_extension = true;
    params.key_usages = vec![
        KeyUsagePurpose::DigitalSignature,
        KeyUsagePurpose::KeyEncipherment,
    ];
    // Every session both listens and connects.
    params.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    params.not_before = not_before;
    params.not_after = not_after;
    let key = KeyPair::generate()?;
    let cert = params.signed_by(&key, issuer)?;
    let member_dir = dir.join(name);
    private_dir(&member_dir)?;
    write_file(
        &member_dir.join("key.pem"),
        key.serialize_pem().as_bytes(),
        0o600,
    )?;
    write_file(&member_dir.join("cert.pem"), cert.pem().as_bytes(), 0o644)
}

/// Loads the CA of a fleet directory written before, to issue more certificates with it
/// (tests make expired ones this way).
pub fn load_ca(dir: &Path) -> Result<Issuer<'static, KeyPair>> {
    if !dir.join("ca.pem").exists() {
        bail!("{}: no ca.pem (run `capmesh certs` first)", dir.display());
    }
    Ok(ca(dir, "", 1, false)?.0)
}

/// One member's zenoh configuration: its mode, endpoints, mutual TLS with its files and the
/// fleet's rules.
pub fn zenoh_config(
    member: &Member,
    creds: &Credentials,
    acl: &Value,
    listen: &[String],
    connect: &[String],
    link: secure::SecureLink,
) -> Value {
    let mode = if member.role == Role::Router {
        "router"
    } else {
        "peer"
    };
    // Operators and viewers come and go: they connect and do not listen.
    let listen: &[String] = match member.role {
        Role::Operator | Role::Viewer => &[],
        _ => listen,
    };
    let mut config = json!({
        "mode": mode,
        "listen": { "endpoints": listen },
        "connect": { "endpoints": connect },
        // Multicast scouting is off: peers are reached at explicit endpoints (Wi-Fi often
        // blocks multicast) and the secure link is the only link protocol anyway.
        "scouting": { "multicast": { "enabled": false } },
        "adminspace": { "enabled": false },
        "transport": { "link": { "tls": {} } },
        "access_control": acl,
    });
    for (key, value) in secure::tls_settings(creds, link) {
        let mut at = &mut config;
        let parts: Vec<&str> = key.split('/').collect();
        for part in &parts[..parts.len() - 1] {
            at = &mut at[*part];
        }
        at[parts[parts.len() - 1]] = value;
    }
    config
}

/// Writes (or completes) a fleet directory: the CA if there is none (or `new_ca`), a
/// certificate for each member that has none (or every one with `reissue` or a new CA),
/// `members.json`, `access_control.json5` and every member's `zenoh.json5`.
pub fn write(dir: &Path, plan: &Plan) -> Result<Written> {
    check_chunk(&plan.fleet).map_err(|e| anyhow!("--fleet: {e}"))?;
    let link = secure::SecureLink::of_endpoints(plan.listen.iter().chain(&plan.connect))
        .map_err(|e| anyhow!(e))?;
    if plan.days < 1 {
        bail!("--days must be at least 1");
    }
    private_dir(dir)?;
    let dir = dir
        .canonicalize()
        .with_context(|| format!("cannot resolve {}", dir.display()))?;
    let mut members: BTreeMap<String, Role> = read_members(&dir)?
        .into_iter()
        .map(|m| (m.name, m.role))
        .collect();
    for m in &plan.members {
        check_chunk(&m.name).map_err(|e| anyhow!("member name: {e}"))?;
        if let Some(role) = members.get(&m.name) {
            if *role != m.role {
                bail!(
                    "`{}` is already in the fleet as a {}, not a {}",
                    m.name,
                    role.name(),
                    m.role.name()
                );
            }
        }
        members.insert(m.name.clone(), m.role);
    }
    if members.is_empty() {
        bail!("no members: name robots (--robot or --scenario), operators, viewers");
    }
    let (issuer, new_ca) = ca(&dir, &plan.fleet, plan.days, plan.new_ca)?;
    let mut written = Written {
        new_ca,
        ..Written::default()
    };
    let now = OffsetDateTime::now_utc();
    for name in members.keys() {
        let has = dir.join(name).join("cert.pem").exists();
        if has && !new_ca && !plan.reissue {
            written.kept.push(name.clone());
            continue;
        }
        issue(
            &dir,
            &issuer,
            name,
            now - Duration::hours(1),
            now + Duration::days(plan.days),
        )?;
        written.issued.push(name.clone());
    }
    let list: Vec<Member> = members
        .iter()
        .map(|(name, role)| Member {
            name: name.clone(),
            role: *role,
        })
        .collect();
    let roles: BTreeMap<&str, &str> = list
        .iter()
        .map(|m| (m.name.as_str(), m.role.name()))
        .collect();
    write_file(
        &dir.join("members.json"),
        serde_json::to_string_pretty(&roles)?.as_bytes(),
        0o644,
    )?;
    let acl = secure::access_control(&plan.fleet, &list);
    write_file(
        &dir.join("access_control.json5"),
        serde_json::to_string_pretty(&acl)?.as_bytes(),
        0o644,
    )?;
    let installed = plan.installed_at.clone().unwrap_or_else(|| dir.clone());
    for m in &list {
        let creds = Credentials::in_fleet_dir(&installed, &m.name);
        let config = zenoh_config(m, &creds, &acl, &plan.listen, &plan.connect, link);
        write_file(
            &dir.join(&m.name).join("zenoh.json5"),
            serde_json::to_string_pretty(&config)?.as_bytes(),
            0o644,
        )?;
    }
    written.members = list;
    Ok(written)
}

/// A temporary fleet directory for an in-process fleet (`capmesh sim --secure`, benches,
/// tests): `robots`, and [`crate::local_fleet`]'s `operator`, `viewer`, `world`, `dispatcher`
/// and `router`, valid for a day. Removed when the returned directory is dropped.
pub fn temporary(fleet: &str, robots: &[String]) -> Result<tempfile::TempDir> {
    let tmp = tempfile::Builder::new()
        .prefix("capmesh-fleet-")
        .tempdir()
        .context("cannot make a temporary fleet directory")?;
    let mut members: Vec<Member> = robots.iter().map(|r| Member::new(r, Role::Robot)).collect();
    members.push(Member::new(crate::local_fleet::OPERATOR, Role::Operator));
    members.push(Member::new(crate::local_fleet::VIEWER, Role::Viewer));
    members.push(Member::new(crate::local_fleet::WORLD, Role::World));
    members.push(Member::new(
        crate::local_fleet::DISPATCHER,
        Role::Dispatcher,
    ));
    members.push(Member::new(crate::local_fleet::ROUTER, Role::Router));
    write(
        tmp.path(),
        &Plan {
            fleet: fleet.to_string(),
            members,
            days: 1,
            new_ca: false,
            reissue: false,
            installed_at: None,
            listen: Vec::new(),
            connect: Vec::new(),
        },
    )?;
    Ok(tmp)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(members: &[(&str, Role)]) -> Plan {
        Plan {
            fleet: "lab".into(),
            members: members.iter().map(|(n, r)| Member::new(n, *r)).collect(),
            days: 30,
            new_ca: false,
            reissue: false,
            installed_at: None,
            listen: vec!["quic/0.0.0.0:7447".into()],
            connect: vec!["quic/192.168.1.20:7447".into()],
        }
    }

    fn mode(path: &Path) -> u32 {
        std::fs::metadata(path).unwrap().permissions().mode() & 0o777
    }

    #[test]
    fn a_fleet_directory_has_private_keys_and_configs_zenoh_takes() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("fleet");
        let w = write(
            &dir,
            &plan(&[
                ("M1", Role::Robot),
                ("S1", Role::Robot),
                ("operator", Role::Operator),
                ("viewer", Role::Viewer),
                ("world", Role::World),
                ("dispatcher", Role::Dispatcher),
            ]),
        )
        .unwrap();
        assert!(w.new_ca);
        assert_eq!(w.issued.len(), 6);
        assert_eq!(mode(&dir.join("ca.key")), 0o600);
        assert_eq!(mode(&dir), 0o700);
        for name in ["M1", "S1", "operator", "viewer", "world", "dispatcher"] {
            assert_eq!(mode(&dir.join(name).join("key.pem")), 0o600, "{name}");
            let creds = Credentials::in_fleet_dir(&dir, name);
            let info = secure::check_credentials(&creds).unwrap();
            assert_eq!(info.name, name);
            assert!(info.seconds_left > 29 * 86_400, "{info:?}");
            let config = zenoh::Config::from_file(dir.join(name).join("zenoh.json5")).unwrap();
            assert_eq!(
                config.get_json("transport/link/protocols").unwrap(),
                "[\"quic\"]"
            );
            assert_eq!(
                config
                    .get_json("access_control/default_permission")
                    .unwrap(),
                "\"deny\""
            );
            assert_eq!(
                config.get_json("transport/link/tls/enable_mtls").unwrap(),
                "true"
            );
        }
        let viewer = zenoh::Config::from_file(dir.join("viewer").join("zenoh.json5")).unwrap();
        assert_eq!(viewer.get_json("listen/endpoints").unwrap(), "[]");
        // A dispatcher is a service, as the world is: it listens.
        let dispatcher =
            zenoh::Config::from_file(dir.join("dispatcher").join("zenoh.json5")).unwrap();
        assert_eq!(
            dispatcher.get_json("listen/endpoints").unwrap(),
            "[\"quic/0.0.0.0:7447\"]"
        );
        let members = std::fs::read_to_string(dir.join("members.json")).unwrap();
        assert!(
            members.contains("\"dispatcher\": \"dispatcher\""),
            "{members}"
        );
        // Nothing secret is in a configuration: keys are referred to by path.
        let text = std::fs::read_to_string(dir.join("M1").join("zenoh.json5")).unwrap();
        assert!(!text.contains("PRIVATE KEY") && text.contains("key.pem"));
    }

    #[test]
    fn a_re_run_keeps_the_ca_and_certificates_unless_asked() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        write(dir, &plan(&[("M1", Role::Robot)])).unwrap();
        let ca = std::fs::read(dir.join("ca.pem")).unwrap();
        let m1 = std::fs::read(dir.join("M1/cert.pem")).unwrap();
        let w = write(dir, &plan(&[("S1", Role::Robot)])).unwrap();
        assert!(!w.new_ca);
        assert_eq!(
            (w.issued, w.kept),
            (vec!["S1".to_string()], vec!["M1".to_string()])
        );
        assert_eq!(std::fs::read(dir.join("ca.pem")).unwrap(), ca);
        assert_eq!(std::fs::read(dir.join("M1/cert.pem")).unwrap(), m1);
        // Both robots are in the rules now.
        let acl = std::fs::read_to_string(dir.join("access_control.json5")).unwrap();
        assert!(acl.contains("robot-M1-serve") && acl.contains("robot-S1-serve"));
        // The kept certificate is still signed by the kept CA.
        secure::check_credentials(&Credentials::in_fleet_dir(dir, "M1")).unwrap();
        let mut again = plan(&[]);
        again.new_ca = true;
        let w = write(dir, &again).unwrap();
        assert!(w.new_ca && w.kept.is_empty() && w.issued.len() == 2);
        assert_ne!(std::fs::read(dir.join("ca.pem")).unwrap(), ca);
        assert_eq!(mode(&dir.join("ca.key")), 0o600);
        secure::check_credentials(&Credentials::in_fleet_dir(dir, "S1")).unwrap();
        // A role cannot change under the same name; names must be key chunks.
        assert!(write(dir, &plan(&[("M1", Role::Viewer)])).is_err());
        assert!(write(dir, &plan(&[("a/b", Role::Robot)])).is_err());
    }

    #[test]
    fn expired_and_foreign_certificates_are_named_as_such() {
        let tmp = tempfile::tempdir().unwrap();
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        write(&a, &plan(&[("M1", Role::Robot)])).unwrap();
        write(&b, &plan(&[("M1", Role::Robot)])).unwrap();
        let issuer = load_ca(&a).unwrap();
        let now = OffsetDateTime::now_utc();
        issue(
            &a,
            &issuer,
            "old",
            now - Duration::days(10),
            now - Duration::days(1),
        )
        .unwrap();
        let e = secure::check_credentials(&Credentials::in_fleet_dir(&a, "old"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`old` is valid from") && e.contains("not now"),
            "{e}"
        );
        let foreign = Credentials {
            ca: a.join("ca.pem"),
            ..Credentials::in_fleet_dir(&b, "M1")
        };
        let e = secure::check_credentials(&foreign).unwrap_err().to_string();
        assert!(e.contains("not signed by the fleet's CA"), "{e}");
    }
}
