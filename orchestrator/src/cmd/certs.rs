//! `capmesh certs`: a fleet's CA, certificates and zenoh configurations with mutual TLS and
//! access control, written into a fleet directory ([`crate::credentials`]).
//!
//! ```text
//! capmesh certs --dir DIR [--fleet NAME] [--scenario FILE | --robot ID...]
//!               [--operator NAME]... [--viewer NAME]... [--world NAME]
//!               [--dispatcher NAME]... [--router NAME]...
//!               [--listen ENDPOINT]... [--connect ENDPOINT]... [--installed-at PATH]
//!               [--days N] [--new-ca] [--reissue]
//! ```
//!
//! Prints which files it wrote (never a key). A re-run keeps the CA and every certificate
//! already there (unless `--new-ca` or `--reissue`) and adds the members it names.

use crate::credentials::{self, Plan};
use anyhow::Result;
use capmesh_mesh::secure::{Member, Role};
use std::path::PathBuf;

/// `capmesh certs` arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// The fleet directory (created with mode 0700).
    #[arg(long)]
    pub dir: PathBuf,
    /// The fleet's name in key expressions (as `capmesh-agent --fleet`).
    #[arg(long, default_value = "capmesh")]
    pub fleet: String,
    /// Every robot of this scenario gets a certificate (unless --robot names them).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// A robot's id (repeatable).
    #[arg(long = "robot", value_name = "ID")]
    pub robots: Vec<String>,
    /// An operator, who may offer jobs (repeatable; default `operator` on a new fleet).
    #[arg(long = "operator", value_name = "NAME")]
    pub operators: Vec<String>,
    /// A viewer, who may only watch (repeatable; default `viewer` on a new fleet).
    #[arg(long = "viewer", value_name = "NAME")]
    pub viewers: Vec<String>,
    /// The physics stub's name (`capmesh world`).
    #[arg(long, default_value = "world")]
    pub world: String,
    /// A dispatcher (`capmesh dispatch --id NAME`), which takes operators' jobs and offers
    /// them to robots (repeatable; default `dispatcher` on a new fleet, which `capmesh
    /// dispatch`, `submit` and `jobs` use without --id and --dispatcher).
    #[arg(long = "dispatcher", value_name = "NAME")]
    pub dispatchers: Vec<String>,
    /// A zenoh router (zenohd) of the fleet (repeatable).
    #[arg(long = "router", value_name = "NAME")]
    pub routers: Vec<String>,
    /// Where robots, the world and routers listen (repeatable).
    ///
    /// QUIC (`quic/`, UDP) by default; `tls/` (TCP) where UDP is blocked, but zenoh 1.10.2's
    /// TLS link now and then drops a link under load (docs/security.md). Every endpoint of
    /// a fleet uses the same one.
    #[arg(long, value_name = "ENDPOINT", default_value = "quic/0.0.0.0:7447")]
    pub listen: Vec<String>,
    /// Where every member connects (a router's or peers' quic/ or tls/ endpoints;
    /// repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Where the fleet directory will be on the machines (paths inside each zenoh.json5),
    /// e.g. /etc/capmesh/fleet; default: DIR itself.
    #[arg(long, value_name = "PATH")]
    pub installed_at: Option<PathBuf>,
    /// Days a new certificate is valid.
    #[arg(long, default_value_t = 365)]
    pub days: i64,
    /// Make a new CA even if DIR has one (every certificate is issued again).
    #[arg(long)]
    pub new_ca: bool,
    /// Issue certificates again for members that have one.
    #[arg(long)]
    pub reissue: bool,
}

/// Runs `capmesh certs`.
pub fn run(args: Args) -> Result<()> {
    let mut robots = args.robots.clone();
    if robots.is_empty() {
        if let Some(path) = &args.scenario {
            let scenario = capmesh_agent::spec::load_scenario(path)?;
            robots = scenario.robots.iter().map(|r| r.id.clone()).collect();
        }
    }
    let fresh = !args.dir.join("members.json").exists();
    let or_default = |names: &[String], default: &str| {
        if names.is_empty() && fresh {
            vec![default.to_string()]
        } else {
            names.to_vec()
        }
    };
    let mut members: Vec<Member> = robots.iter().map(|r| Member::new(r, Role::Robot)).collect();
    members.extend(
        or_default(&args.operators, "operator")
            .iter()
            .map(|n| Member::new(n, Role::Operator)),
    );
    members.extend(
        or_default(&args.viewers, "viewer")
            .iter()
            .map(|n| Member::new(n, Role::Viewer)),
    );
    members.push(Member::new(&args.world, Role::World));
    members.extend(
        or_default(&args.dispatchers, crate::local_fleet::DISPATCHER)
            .iter()
            .map(|n| Member::new(n, Role::Dispatcher)),
    );
    members.extend(args.routers.iter().map(|n| Member::new(n, Role::Router)));
    let plan = Plan {
        fleet: args.fleet.clone(),
        members,
        days: args.days,
        new_ca: args.new_ca,
        reissue: args.reissue,
        installed_at: args.installed_at.clone(),
        listen: args.listen.clone(),
        connect: args.connect.clone(),
    };
    let w = credentials::write(&args.dir, &plan)?;
    let dir = args.dir.display();
    println!(
        "{dir}/ca.pem: {}",
        if w.new_ca {
            "a new fleet CA (key in ca.key, mode 0600)"
        } else {
            "kept"
        }
    );
    for m in &w.members {
        let what = if w.issued.contains(&m.name) {
            "issued"
        } else {
            "kept"
        };
        println!(
            "{dir}/{}/: {} ({}): cert.pem {what}, key.pem (0600), zenoh.json5",
            m.name,
            m.name,
            m.role.name()
        );
    }
    println!(
        "{dir}/access_control.json5: default deny, {} members",
        w.members.len()
    );
    Ok(())
}
