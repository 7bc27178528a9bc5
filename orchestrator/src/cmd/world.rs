//! `capmesh world`: the physics stub as its own process on any mesh, so robots in other
//! processes and on other hosts (`capmesh-agent`) execute jobs with bodies.
//!
//! ```text
//! capmesh world [--scenario FILE] [--robots ID,ID,...] [--seed N] [--fleet NAME]
//!               [--time-scale X] [--zenoh-config FILE] [--mode peer|client]
//!               [--listen ENDPOINT]... [--connect ENDPOINT]... [--multicast]
//! ```
//!
//! It holds a body for every robot of the scenario (or those `--robots` names), placed as
//! `capmesh sim` places the scenario's fleet with the same `--seed`, and serves them on the
//! mesh ([`capmesh_world::WorldService`]): every robot's `act` key, `body` publications, the
//! world's snapshots for observers (`capmesh viz`), and job sites for `capmesh inject --site`
//! ([`capmesh_world::WorldService::serve_sites`]), drawn as `capmesh sim` draws them. A robot
//! process joins it by using the same `--fleet` (default `capmesh`) and an `id` the world
//! holds: the world holds the body, the robot decides what it does. The session comes from
//! the same flags as `capmesh-agent`'s ([`capmesh_mesh::MeshArgs`]; a peer by default).
//!
//! It runs until SIGINT or SIGTERM. Exit codes: **0** after a signal; **2** on bad input
//! (an unreadable or invalid scenario, an unknown robot, bad names, a zenoh configuration or
//! endpoint zenoh refuses, nothing to reach the world through); **1** when the mesh fails
//! (the session cannot open, e.g. the listen port is taken; a declaration fails).
//!
//! The injector's side of job sites (`capmesh inject --site`) is
//! [`capmesh_client::Client::lay_site`] and [`capmesh_client::Client::clear_site`].

use crate::cmd::{input, mesh, CliError};
use crate::placement::{self, Layout};
use anyhow::anyhow;
use capmesh_agent::spec::load_scenario;
use capmesh_mesh::{tidy, MeshArgs, Mode};
use capmesh_protocol::keys::{check_chunk, Keys};
use capmesh_world::physics::{World, WorldConfig};
use capmesh_world::service::{Clock, WorldService};
use capmesh_world::sites::SiteRules;
use std::path::PathBuf;
use std::time::Duration;

/// Without `--mode` and `--zenoh-config`, the world is a peer (robots connect to it, or it
/// connects to them or to a router).
const DEFAULT_MODE: Mode = Mode::Peer;

/// How long the world may take to leave the mesh after a signal.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(10);

/// Arguments of `capmesh world`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scenario file: the robots whose bodies the world holds, and the jobs' tasks.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// Only these robots' bodies, comma-separated (default: every robot of the scenario).
    #[arg(long, value_delimiter = ',', value_name = "ID,...")]
    pub robots: Option<Vec<String>>,
    /// Seed of the placement and of the job sites (as `capmesh sim --seed`).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The fleet: `capmesh/<fleet>/...` in every key expression (the robots' `--fleet`).
    #[arg(long, value_name = "NAME", default_value = "capmesh")]
    pub fleet: String,
    /// Simulated seconds per wall second; 0 runs the physics as fast as it can.
    #[arg(long, default_value_t = 0.0)]
    pub time_scale: f64,
    /// The world's session: --zenoh-config, --mode, --listen, --connect, --multicast.
    #[command(flatten)]
    pub mesh: MeshArgs,
}

/// The world and its rules, built from the arguments before anything touches the network.
struct Prepared {
    keys: Keys,
    world: World,
    rules: SiteRules,
    clock: Clock,
    config: zenoh::Config,
    ids: Vec<String>,
}

fn prepare(args: &Args) -> Result<Prepared, CliError> {
    let scenario = load_scenario(&args.scenario).map_err(input)?;
    let keys = Keys::new(&args.fleet).map_err(|e| input(anyhow!("--fleet: {e}")))?;
    if !(args.time_scale.is_finite() && args.time_scale >= 0.0) {
        return Err(input(anyhow!(
            "--time-scale: must be a finite number >= 0 (0: as fast as possible)"
        )));
    }
    if args.mesh.reaches_nothing() {
        return Err(input(anyhow!(
            "nothing can reach the world: give --listen ENDPOINT (robots --connect to it), \
             --connect ENDPOINT (a robot or a router), --zenoh-config FILE or --multicast"
        )));
    }
    let config = args.mesh.zenoh_config(DEFAULT_MODE).map_err(input)?;
    // Placed as `capmesh sim` places the scenario's fleet with this seed, then filtered.
    let layout = Layout {
        seed: args.seed,
        ..Layout::default()
    };
    let members = placement::place(scenario.robots.clone(), &layout);
    let wanted: Option<Vec<String>> = args.robots.clone().map(|ids| {
        ids.into_iter()
            .map(|id| id.trim().to_string())
            .filter(|id| !id.is_empty())
            .collect()
    });
    if let Some(ids) = &wanted {
        if ids.is_empty() {
            return Err(input(anyhow!("--robots: name at least one robot")));
        }
        for id in ids {
            check_chunk(id).map_err(|e| input(anyhow!("--robots: {e}")))?;
            if !members.iter().any(|m| &m.spec.id == id) {
                return Err(input(anyhow!(
                    "--robots: no robot `{id}` in {}",
                    args.scenario.display()
                )));
            }
        }
    }
    let mut world = World::new(WorldConfig::default());
    let mut ids = Vec::new();
    for m in &members {
        if wanted.as_ref().is_some_and(|w| !w.contains(&m.spec.id)) {
            continue;
        }
        world.add_robot(&m.spec, m.pose).map_err(|e| {
            input(anyhow!(
                "{}: robot {}: {e}",
                args.scenario.display(),
                m.spec.id
            ))
        })?;
        ids.push(m.spec.id.clone());
    }
    Ok(Prepared {
        keys,
        world,
        rules: SiteRules {
            floor_side_units: placement::floor_side_units(members.len(), &layout),
            seed: args.seed,
            from_agent_units: Some(4.0),
        },
        clock: Clock {
            time_scale: args.time_scale,
            ..Clock::default()
        },
        config,
        ids,
    })
}

/// Runs `capmesh world` until SIGINT or SIGTERM.
pub async fn run(args: Args) -> anyhow::Result<()> {
    let prepared = prepare(&args)?;
    let mut signals = capmesh_agent::shutdown::Signals::new()
        .map_err(|e| mesh(anyhow!("cannot install signal handlers: {e}")))?;
    let session = tokio::select! {
        opened = zenoh::open(prepared.config) => opened.map_err(|e| {
            mesh(anyhow!("cannot open the zenoh session: {}", tidy(&e.to_string())))
        })?,
        _ = signals.recv() => return Ok(()),
    };
    let mut service = WorldService::start(
        session.clone(),
        prepared.keys.clone(),
        prepared.world,
        prepared.clock,
    )
    .await
    .map_err(mesh)?;
    if let Err(e) = service.serve_sites(prepared.rules).await {
        service.stop().await;
        return Err(mesh(e).into());
    }
    println!(
        "capmesh world: {} robot bod{} ({}) on fleet `{}`, zenoh id {}; serving {} and {} \
         until Ctrl-C",
        prepared.ids.len(),
        if prepared.ids.len() == 1 { "y" } else { "ies" },
        prepared.ids.join(", "),
        prepared.keys.fleet(),
        session.zid(),
        prepared.keys.all_act(),
        prepared.keys.world_site(),
    );
    let signal = signals.recv().await;
    tracing::info!(signal, "capmesh world: leaving the mesh");
    let stats = service.stats();
    tokio::time::timeout(SHUTDOWN_GRACE, service.stop())
        .await
        .map_err(|_| {
            mesh(anyhow!(
                "the world did not leave the mesh within {SHUTDOWN_GRACE:?}"
            ))
        })?;
    eprintln!(
        "capmesh world: {signal}: stopped after {} action(s) served, {} site(s) laid out",
        stats.served, stats.sites_laid
    );
    Ok(())
}
