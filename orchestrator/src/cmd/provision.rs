//! `capmesh provision`: one robot's provisioning bundle, to unpack into a Pi's
//! `/etc/capmesh` beside the `capmesh-agent` package ([`crate::bundle`]).
//!
//! ```text
//! capmesh provision --robot ID (--fleet-dir DIR | --zenoh-config FILE)
//!                   [--scenario FILE | --robot-file FILE] [--fleet NAME] [--scope NAME]
//!                   [--credentials-dir PATH] --out ID.tar.gz
//! ```
//!
//! Prints what the bundle holds (never a key's contents). Exit codes: 0 written, 2 bad input
//! (naming the file or flag).

use crate::bundle::{self, Mesh, Request};
use anyhow::{bail, Result};
use std::path::PathBuf;

/// `capmesh provision` arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// The robot's id.
    #[arg(long, value_name = "ID")]
    pub robot: String,
    /// A secure fleet's directory (`capmesh certs --dir`): the robot's certificate, key and
    /// zenoh.json5 go in, with the fleet CA's certificate (never its key).
    #[arg(long, value_name = "DIR", conflicts_with = "zenoh_config")]
    pub fleet_dir: Option<PathBuf>,
    /// A plain fleet (no certificates): this zenoh configuration goes in as it is (e.g.
    /// deploy/zenoh/wifi-peer.json5 with its seeds set).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// The scenario the robot's spec is taken from (its robot of id ID).
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// The robot file to ship instead (as it is; its `id` must be ID).
    #[arg(long, value_name = "FILE")]
    pub robot_file: Option<PathBuf>,
    /// The unit's `--fleet` (default: a secure fleet's own name, else `capmesh`).
    #[arg(long, value_name = "NAME")]
    pub fleet: Option<String>,
    /// The unit's `--scope`.
    #[arg(long, value_name = "NAME", default_value = "lab")]
    pub scope: String,
    /// Where the unit's credentials are on the robot (a secure zenoh.json5's TLS paths).
    #[arg(long, value_name = "PATH", default_value = bundle::CREDENTIALS_DIR)]
    pub credentials_dir: String,
    /// The bundle to write (a .tar.gz, mode 0600).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// Runs `capmesh provision`.
pub fn run(args: Args) -> Result<()> {
    let mesh = match (&args.fleet_dir, &args.zenoh_config) {
        (Some(dir), None) => Mesh::Secure {
            fleet_dir: dir.clone(),
        },
        (None, Some(file)) => Mesh::Plain {
            zenoh_config: file.clone(),
        },
        _ => bail!("give --fleet-dir DIR (a secure fleet) or --zenoh-config FILE (a plain one)"),
    };
    let (robot, robot_text) = match &args.robot_file {
        Some(path) => {
            let spec = capmesh_agent::spec::load_robot(path)?;
            if spec.id != args.robot {
                bail!(
                    "{}: id: {} is not --robot {}",
                    path.display(),
                    spec.id,
                    args.robot
                );
            }
            let text = std::fs::read_to_string(path)?;
            (spec, Some(text))
        }
        None => {
            let scenario = capmesh_agent::spec::load_scenario(&args.scenario)?;
            let Some(spec) = scenario.robots.iter().find(|r| r.id == args.robot) else {
                bail!(
                    "{}: no robot {} (its robots: {})",
                    args.scenario.display(),
                    args.robot,
                    scenario
                        .robots
                        .iter()
                        .map(|r| r.id.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            };
            (spec.clone(), None)
        }
    };
    let bundle = bundle::bundle(&Request {
        robot,
        robot_text,
        mesh,
        fleet: args.fleet.clone(),
        scope: args.scope.clone(),
        credentials_dir: args.credentials_dir.clone(),
    })?;
    bundle::write(&bundle, &args.out)?;
    println!(
        "{}: robot {} of fleet {} ({}), for /etc/capmesh:",
        args.out.display(),
        bundle.robot,
        bundle.fleet,
        if bundle.secure {
            "secure: mutual TLS"
        } else {
            "plain: no certificates"
        }
    );
    for e in &bundle.entries {
        println!("  {:04o} {}", e.mode, e.path);
    }
    Ok(())
}
