//! A provisioning bundle (`capmesh provision`): everything one robot's Pi needs in
//! `/etc/capmesh`, and nothing it must not have, as one `.tar.gz` to unpack there.
//!
//! ```text
//! robot.toml      0644  the robot file (capmesh-agent --robot)
//! zenoh.json5     0644  its zenoh configuration (capmesh-agent --zenoh-config)
//! agent.env       0644  CAPMESH_FLEET and CAPMESH_SCOPE, read by the unit (EnvironmentFile=)
//! tls/            0700  the robot's credentials, handed to the unit by LoadCredential=
//! tls/ca.pem      0644  the fleet CA's certificate            (secure fleets only)
//! tls/cert.pem    0644  the robot's own certificate           (secure fleets only)
//! tls/key.pem     0600  the robot's own private key           (secure fleets only)
//! ```
//!
//! A secure robot's `zenoh.json5` is the one `capmesh certs` wrote for it, with its three
//! TLS paths pointing into the unit's credentials directory ([`CREDENTIALS_DIR`]): the unit
//! runs as a dynamic user that cannot read a root-owned 0600 key, so systemd (as root) copies
//! `tls/` there for the service (`LoadCredential=tls:/etc/capmesh/tls`, each file named
//! `tls_<file>`). The fleet CA's key (`ca.key`), the other members' keys and the fleet's
//! member list never go in. A plain fleet's bundle has an empty `tls/` and the zenoh file
//! given (e.g. `deploy/zenoh/wifi-peer.json5`) as it is.
//!
//! Every entry belongs to root (uid and gid 0) and has a fixed modification time, so the same
//! inputs give the same archive.

use capmesh_protocol::keys::check_chunk;
use capmesh_protocol::RobotSpec;
use serde_json::Value;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Where systemd puts `capmesh-agent.service`'s credentials (`$CREDENTIALS_DIRECTORY`, the
/// unit's `%d`), and so where a secure bundle's `zenoh.json5` reads its TLS files.
pub const CREDENTIALS_DIR: &str = "/run/credentials/capmesh-agent.service";

/// The credential id of `LoadCredential=tls:/etc/capmesh/tls`: systemd names each file of
/// that directory `tls_<file name>`.
pub const CREDENTIAL_PREFIX: &str = "tls_";

/// The key expression root every fleet's keys start with (`capmesh/<fleet>/...`).
const ROOT: &str = capmesh_protocol::keys::ROOT;

/// Why a bundle cannot be made. Each names the file or the flag.
#[derive(Debug, thiserror::Error)]
pub enum ProvisionError {
    /// A file cannot be read.
    #[error("{path}: cannot read: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A file is not what it should be.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong, and in which field.
        reason: String,
    },
    /// An argument is wrong.
    #[error("{0}")]
    Argument(String),
    /// The bundle cannot be written.
    #[error("{path}: cannot write: {source}")]
    Write {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

/// Where the robot's zenoh configuration comes from.
#[derive(Debug, Clone)]
pub enum Mesh {
    /// A secure fleet: the fleet directory `capmesh certs` wrote (its CA, the robot's
    /// certificate, key and zenoh.json5).
    Secure {
        /// The fleet directory.
        fleet_dir: PathBuf,
    },
    /// A plain fleet: this zenoh file, as it is.
    Plain {
        /// The zenoh configuration file.
        zenoh_config: PathBuf,
    },
}

/// What goes into one robot's bundle.
#[derive(Debug, Clone)]
pub struct Request {
    /// The robot's spec (from its robot file or a scenario).
    pub robot: RobotSpec,
    /// Its robot file's text when it came from a file (kept as written, comments and all);
    /// `None`: written from `robot`.
    pub robot_text: Option<String>,
    /// Where its zenoh configuration comes from.
    pub mesh: Mesh,
    /// `--fleet` of the unit; `None`: a secure fleet's own name (from its rules), or
    /// `capmesh`.
    pub fleet: Option<String>,
    /// `--scope` of the unit.
    pub scope: String,
    /// Where the unit's credentials are ([`CREDENTIALS_DIR`]).
    pub credentials_dir: String,
}

/// One file or directory of the bundle.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry {
    /// Its path under /etc/capmesh (a directory ends with `/`).
    pub path: String,
    /// Its mode.
    pub mode: u32,
    /// Its contents (empty for a directory).
    pub data: Vec<u8>,
}

/// A bundle, ready to write.
#[derive(Debug, Clone)]
pub struct Bundle {
    /// The robot's id.
    pub robot: String,
    /// The fleet (the unit's `--fleet`).
    pub fleet: String,
    /// Whether it carries certificates.
    pub secure: bool,
    /// Its entries, in archive order.
    pub entries: Vec<Entry>,
}

fn read(path: &Path) -> Result<Vec<u8>, ProvisionError> {
    std::fs::read(path).map_err(|source| ProvisionError::Read {
        path: path.display().to_string(),
        source,
    })
}

fn invalid(path: &Path, reason: impl Into<String>) -> ProvisionError {
    ProvisionError::Invalid {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

fn file(path: &str, mode: u32, data: Vec<u8>) -> Entry {
    Entry {
        path: path.to_string(),
        mode,
        data,
    }
}

/// The fleet named by a fleet's rules: the `<fleet>` of their `capmesh/<fleet>/...` keys.
fn fleet_of_rules(config: &Value) -> Option<String> {
    let prefix = format!("{ROOT}/");
    config["access_control"]["rules"]
        .as_array()?
        .iter()
        .flat_map(|rule| rule["key_exprs"].as_array().into_iter().flatten())
        .filter_map(Value::as_str)
        .find_map(|k| {
            k.strip_prefix(&prefix)?
                .split('/')
                .next()
                .map(str::to_string)
        })
}

/// Puts one robot's bundle together (reads the files; writes nothing).
pub fn bundle(request: &Request) -> Result<Bundle, ProvisionError> {
    let id = &request.robot.id;
    check_chunk(id).map_err(|e| ProvisionError::Argument(format!("--robot: {e}")))?;
    check_chunk(&request.scope).map_err(|e| ProvisionError::Argument(format!("--scope: {e}")))?;
    if let Some(fleet) = &request.fleet {
        check_chunk(fleet).map_err(|e| ProvisionError::Argument(format!("--fleet: {e}")))?;
    }
    let robot_text = match &request.robot_text {
        Some(text) => text.clone(),
        None => toml::to_string_pretty(&request.robot)
            .map_err(|e| ProvisionError::Argument(format!("robot {id}: {e}")))?,
    };
    let mut entries = vec![file("robot.toml", 0o644, robot_text.into_bytes())];
    let (zenoh, fleet, tls) = match &request.mesh {
        Mesh::Plain { zenoh_config } => {
            let data = read(zenoh_config)?;
            zenoh::Config::from_file(zenoh_config)
                .map_err(|e| invalid(zenoh_config, capmesh_mesh::tidy(&e.to_string())))?;
            let fleet = request.fleet.clone().unwrap_or_else(|| "capmesh".into());
            (data, fleet, Vec::new())
        }
        Mesh::Secure { fleet_dir } => secure(request, fleet_dir)?,
    };
    entries.push(file("zenoh.json5", 0o644, zenoh));
    let env = format!(
        "# capmesh-agent.service reads this (EnvironmentFile=): robot {id}'s fleet and scope.\n\
         # Written by `capmesh provision`; /etc/default/capmesh-agent has the host's own settings.\n\
         CAPMESH_FLEET={fleet}\nCAPMESH_SCOPE={}\n",
        request.scope
    );
    entries.push(file("agent.env", 0o644, env.into_bytes()));
    let secure = !tls.is_empty();
    entries.push(file("tls/", 0o700, Vec::new()));
    entries.extend(tls);
    Ok(Bundle {
        robot: id.clone(),
        fleet,
        secure,
        entries,
    })
}

/// A secure robot's zenoh.json5 (its TLS paths in the credentials directory), its fleet and
/// its three TLS files.
fn secure(request: &Request, dir: &Path) -> Result<(Vec<u8>, String, Vec<Entry>), ProvisionError> {
    let id = &request.robot.id;
    let members_path = dir.join("members.json");
    let members: Value = serde_json::from_slice(&read(&members_path)?)
        .map_err(|e| invalid(&members_path, format!("not JSON: {e}")))?;
    match members.get(id).and_then(Value::as_str) {
        Some("robot") => {}
        Some(role) => {
            return Err(invalid(
                &members_path,
                format!("{id} is a {role} of the fleet, not a robot"),
            ))
        }
        None => {
            return Err(invalid(
                &members_path,
                format!(
                    "no member {id} (capmesh certs --dir {} --robot {id})",
                    dir.display()
                ),
            ))
        }
    }
    let config_path = dir.join(id).join("zenoh.json5");
    let mut config: Value = serde_json::from_slice(&read(&config_path)?).map_err(|e| {
        invalid(
            &config_path,
            format!("not a zenoh.json5 of capmesh certs: {e}"),
        )
    })?;
    let rules_fleet = fleet_of_rules(&config).ok_or_else(|| {
        invalid(
            &config_path,
            format!(
                "access_control.rules: no `{ROOT}/<fleet>/...` key (not written by capmesh certs?)"
            ),
        )
    })?;
    let fleet = match &request.fleet {
        Some(f) if *f != rules_fleet => {
            return Err(ProvisionError::Argument(format!(
                "--fleet {f}: the fleet's rules ({}) are for fleet {rules_fleet}",
                config_path.display()
            )))
        }
        _ => rules_fleet,
    };
    let tls = config
        .pointer_mut("/transport/link/tls")
        .and_then(Value::as_object_mut)
        .ok_or_else(|| invalid(&config_path, "transport.link.tls: missing"))?;
    let at = |name: &str| {
        Value::String(format!(
            "{}/{CREDENTIAL_PREFIX}{name}",
            request.credentials_dir.trim_end_matches('/')
        ))
    };
    tls.insert("root_ca_certificate".into(), at("ca.pem"));
    for side in ["listen", "connect"] {
        tls.insert(format!("{side}_certificate"), at("cert.pem"));
        tls.insert(format!("{side}_private_key"), at("key.pem"));
    }
    let zenoh = serde_json::to_string_pretty(&config)
        .map_err(|e| invalid(&config_path, e.to_string()))?
        + "\n";
    let ca = dir.join("ca.pem");
    let cert = dir.join(id).join("cert.pem");
    let key = dir.join(id).join("key.pem");
    let creds = capmesh_mesh::secure::Credentials {
        ca: ca.clone(),
        cert: cert.clone(),
        key: key.clone(),
    };
    let info = capmesh_mesh::secure::check_credentials(&creds)
        .map_err(|e| ProvisionError::Argument(e.to_string()))?;
    if info.name != *id {
        return Err(invalid(
            &cert,
            format!("the certificate is {}'s, not {id}'s", info.name),
        ));
    }
    let files = vec![
        file("tls/ca.pem", 0o644, read(&ca)?),
        file("tls/cert.pem", 0o644, read(&cert)?),
        file("tls/key.pem", 0o600, read(&key)?),
    ];
    Ok((zenoh.into_bytes(), fleet, files))
}

/// The bundle as a gzipped tar archive (entries owned by root, a fixed time).
pub fn archive(bundle: &Bundle) -> std::io::Result<Vec<u8>> {
    let gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    let mut tar = tar::Builder::new(gz);
    tar.mode(tar::HeaderMode::Deterministic);
    for e in &bundle.entries {
        let mut h = tar::Header::new_gnu();
        h.set_mode(e.mode);
        h.set_uid(0);
        h.set_gid(0);
        h.set_mtime(0);
        h.set_username("root")?;
        h.set_groupname("root")?;
        if e.path.ends_with('/') {
            h.set_entry_type(tar::EntryType::Directory);
            h.set_size(0);
            tar.append_data(&mut h, &e.path, std::io::empty())?;
        } else {
            h.set_entry_type(tar::EntryType::Regular);
            h.set_size(e.data.len() as u64);
            tar.append_data(&mut h, &e.path, e.data.as_slice())?;
        }
    }
    tar.into_inner()?.finish()
}

/// Writes the bundle to `out` (mode 0600: it may hold a private key), replacing it.
pub fn write(bundle: &Bundle, out: &Path) -> Result<(), ProvisionError> {
    use std::os::unix::fs::OpenOptionsExt;
    let fail = |source| ProvisionError::Write {
        path: out.display().to_string(),
        source,
    };
    let bytes = archive(bundle).map_err(fail)?;
    let tmp = out.with_extension("partial");
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(&tmp)
        .map_err(fail)?;
    f.write_all(&bytes).map_err(fail)?;
    f.sync_all().map_err(fail)?;
    drop(f);
    std::fs::rename(&tmp, out).map_err(fail)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    fn spec(id: &str) -> RobotSpec {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/paper.toml");
        let scenario = capmesh_agent::spec::load_scenario(&path).unwrap();
        let mut r = scenario
            .robots
            .iter()
            .find(|r| r.id == "S1")
            .unwrap()
            .clone();
        r.id = id.to_string();
        r
    }

    fn request(id: &str, mesh: Mesh) -> Request {
        Request {
            robot: spec(id),
            robot_text: None,
            mesh,
            fleet: None,
            scope: "lab".into(),
            credentials_dir: CREDENTIALS_DIR.into(),
        }
    }

    fn unpack(bytes: &[u8]) -> Vec<(String, u32, u64, Vec<u8>)> {
        let mut tar = tar::Archive::new(flate2::read::GzDecoder::new(bytes));
        tar.entries()
            .unwrap()
            .map(|e| {
                let mut e = e.unwrap();
                let path = e.path().unwrap().display().to_string();
                let mode = e.header().mode().unwrap();
                let uid = e.header().uid().unwrap();
                let mut data = Vec::new();
                e.read_to_end(&mut data).unwrap();
                (path, mode, uid, data)
            })
            .collect()
    }

    #[test]
    fn a_secure_bundle_has_the_robots_own_files_and_no_other_key() {
        let fleet = tempfile::tempdir().unwrap();
        let plan = crate::credentials::Plan {
            fleet: "lab7".into(),
            members: vec![
                capmesh_mesh::secure::Member::new("S1", capmesh_mesh::secure::Role::Robot),
                capmesh_mesh::secure::Member::new("S2", capmesh_mesh::secure::Role::Robot),
                capmesh_mesh::secure::Member::new("operator", capmesh_mesh::secure::Role::Operator),
            ],
            days: 2,
            new_ca: false,
            reissue: false,
            installed_at: None,
            listen: vec!["quic/0.0.0.0:7447".into()],
            connect: vec!["quic/192.168.1.10:7447".into()],
        };
        crate::credentials::write(fleet.path(), &plan).unwrap();
        let b = bundle(&request(
            "S1",
            Mesh::Secure {
                fleet_dir: fleet.path().to_path_buf(),
            },
        ))
        .unwrap();
        assert!(b.secure);
        assert_eq!(b.fleet, "lab7");
        let entries = unpack(&archive(&b).unwrap());
        let names: Vec<(&str, u32)> = entries.iter().map(|e| (e.0.as_str(), e.1)).collect();
        assert_eq!(
            names,
            [
                ("robot.toml", 0o644),
                ("zenoh.json5", 0o644),
                ("agent.env", 0o644),
                ("tls/", 0o700),
                ("tls/ca.pem", 0o644),
                ("tls/cert.pem", 0o644),
                ("tls/key.pem", 0o600),
            ]
        );
        assert!(entries.iter().all(|e| e.2 == 0), "owned by root");
        let own_key = std::fs::read(fleet.path().join("S1/key.pem")).unwrap();
        let secrets = [
            std::fs::read(fleet.path().join("ca.key")).unwrap(),
            std::fs::read(fleet.path().join("S2/key.pem")).unwrap(),
            std::fs::read(fleet.path().join("operator/key.pem")).unwrap(),
        ];
        for (path, _, _, data) in &entries {
            for secret in &secrets {
                assert!(
                    !data.windows(secret.len()).any(|w| w == secret.as_slice()),
                    "{path} holds another member's or the CA's key"
                );
            }
        }
        assert_eq!(entries[6].3, own_key);
        let zenoh: Value = serde_json::from_slice(&entries[1].3).unwrap();
        let tls = &zenoh["transport"]["link"]["tls"];
        assert_eq!(
            tls["connect_private_key"],
            "/run/credentials/capmesh-agent.service/tls_key.pem"
        );
        assert_eq!(
            tls["root_ca_certificate"],
            "/run/credentials/capmesh-agent.service/tls_ca.pem"
        );
        let env = String::from_utf8(entries[2].3.clone()).unwrap();
        assert!(
            env.contains("CAPMESH_FLEET=lab7\nCAPMESH_SCOPE=lab\n"),
            "{env}"
        );
        let robot = capmesh_agent::spec::parse_robot(
            Path::new("robot.toml"),
            std::str::from_utf8(&entries[0].3).unwrap(),
        )
        .unwrap();
        assert_eq!(robot, spec("S1"));

        // Not a robot of the fleet, another fleet's name: refused, naming why.
        let e = bundle(&request(
            "M9",
            Mesh::Secure {
                fleet_dir: fleet.path().to_path_buf(),
            },
        ))
        .unwrap_err();
        assert!(e.to_string().contains("members.json: no member M9"), "{e}");
        let mut wrong = request(
            "S1",
            Mesh::Secure {
                fleet_dir: fleet.path().to_path_buf(),
            },
        );
        wrong.fleet = Some("capmesh".into());
        let e = bundle(&wrong).unwrap_err();
        assert!(e.to_string().contains("are for fleet lab7"), "{e}");
    }

    #[test]
    fn a_plain_bundle_has_no_certificates_and_bad_files_are_named() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let zenoh_config = root.join("deploy/zenoh/wifi-peer.json5");
        let b = bundle(&request(
            "M1",
            Mesh::Plain {
                zenoh_config: zenoh_config.clone(),
            },
        ))
        .unwrap();
        assert!(!b.secure);
        assert_eq!(b.fleet, "capmesh");
        let names: Vec<&str> = b.entries.iter().map(|e| e.path.as_str()).collect();
        assert_eq!(names, ["robot.toml", "zenoh.json5", "agent.env", "tls/"]);
        assert_eq!(b.entries[1].data, std::fs::read(&zenoh_config).unwrap());

        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("bad.json5");
        std::fs::write(&bad, "{ mode: \"sideways\" }").unwrap();
        let e = bundle(&request("M1", Mesh::Plain { zenoh_config: bad })).unwrap_err();
        assert!(e.to_string().contains("bad.json5"), "{e}");
        let e = bundle(&request(
            "M1",
            Mesh::Secure {
                fleet_dir: dir.path().to_path_buf(),
            },
        ))
        .unwrap_err();
        assert!(e.to_string().contains("members.json: cannot read"), "{e}");
        let mut r = request("M1", Mesh::Plain { zenoh_config });
        r.scope = "a/b".into();
        assert!(bundle(&r).unwrap_err().to_string().starts_with("--scope"));
    }
}
