//! `capmesh alive`: which robots of a fleet are on the mesh (their liveliness tokens), waiting
//! until the ones named are all there. For scripts that start robots and must not offer a job
//! before its helpers are up (`deploy/lab.sh`), and for an operator checking a fleet.
//!
//! ```text
//! capmesh alive [--robots ID,ID,...] [--fleet NAME] [--timeout-ms MS] [--json]
//!               [--zenoh-config FILE] [--mode peer|client] [--listen ENDPOINT]...
//!               [--connect ENDPOINT]... [--multicast]
//! ```
//!
//! It subscribes once to the fleet's liveliness tokens, with history
//! ([`capmesh_client::Client::live_robot_ids`]). Without `--robots` it prints every robot
//! seen once the tokens stop arriving (for up to `--timeout-ms`). With it, it waits until
//! every robot named is seen or `--timeout-ms` (default 10000) has passed. It prints the robots seen (one a line, or with `--json` one
//! object: `alive`, `missing`, `waited_ms`).
//!
//! Exit codes: **0** every robot named was seen (or, without `--robots`, the question was
//! asked); **1** some were not seen in time, or the session did not open; **2** bad input (a
//! bad fleet or robot name, a zenoh configuration zenoh refuses, nothing to connect to).

use crate::cmd::{input, mesh, CliError};
use anyhow::anyhow;
use capmesh_client::Client;
use capmesh_mesh::{MeshArgs, Mode};
use capmesh_protocol::keys::{check_chunk, Keys};
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

/// Without `--robots`: the tokens are taken to have all arrived once none came for this
/// long.
const QUIET: Duration = Duration::from_millis(300);

/// Arguments of `capmesh alive`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Wait until these robots are all on the mesh, comma-separated.
    #[arg(long, value_delimiter = ',', value_name = "ID,...")]
    pub robots: Vec<String>,
    /// The fleet: `capmesh/<fleet>/...` in every key expression.
    #[arg(long, value_name = "NAME", default_value = "capmesh")]
    pub fleet: String,
    /// The session: --zenoh-config, --mode, --listen, --connect, --multicast.
    #[command(flatten)]
    pub mesh: MeshArgs,
    /// The longest to wait, session opening included.
    #[arg(long, value_name = "MS", default_value_t = 10_000)]
    pub timeout_ms: u64,
    /// Print one JSON object: alive, missing, waited_ms.
    #[arg(long)]
    pub json: bool,
}

/// What was seen.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Seen {
    /// Robots whose liveliness token was seen (in the last answer), by id.
    pub alive: Vec<String>,
    /// Robots of `--robots` not seen.
    pub missing: Vec<String>,
    /// How long it took, in milliseconds.
    pub waited_ms: u64,
}

/// Runs it: prints what was seen; an error when robots are missing (exit code 1).
pub async fn run(args: Args) -> anyhow::Result<()> {
    let seen = alive(&args).await?;
    if args.json {
        println!("{}", serde_json::to_string(&seen)?);
    } else {
        for id in &seen.alive {
            println!("{id}");
        }
    }
    if seen.missing.is_empty() {
        Ok(())
    } else {
        Err(mesh(anyhow!(
            "not on the mesh within {} ms: {}",
            args.timeout_ms,
            seen.missing.join(", ")
        ))
        .into())
    }
}

/// Watches the fleet's liveliness tokens until every robot of `--robots` is seen or the
/// timeout passes.
pub async fn alive(args: &Args) -> Result<Seen, CliError> {
    let keys = Keys::new(&args.fleet).map_err(|e| input(anyhow!("--fleet: {e}")))?;
    for id in &args.robots {
        check_chunk(id).map_err(|e| input(anyhow!("--robots: {e}")))?;
    }
    if args.timeout_ms == 0 {
        return Err(input(anyhow!("--timeout-ms: must be at least 1")));
    }
    if args.mesh.reaches_nothing() {
        return Err(input(anyhow!(
            "nothing to reach the fleet through: give --connect ENDPOINT, --zenoh-config FILE \
             or --multicast"
        )));
    }
    let config = args.mesh.zenoh_config(Mode::Peer).map_err(input)?;
    let started = Instant::now();
    let timeout = Duration::from_millis(args.timeout_ms);
    let client = Client::open(config, keys, timeout).await.map_err(mesh)?;
    let left = timeout.saturating_sub(started.elapsed());
    let want: BTreeSet<String> = args.robots.iter().cloned().collect();
    let seen = if want.is_empty() {
        client.presence().wait_until_settled(QUIET, left).await
    } else {
        let _ = client.wait_until_live(&want, left).await;
        client.live_robot_ids()
    };
    client.close(Duration::from_secs(2)).await;
    Ok(Seen {
        missing: want.difference(&seen).cloned().collect(),
        alive: seen.into_iter().collect(),
        waited_ms: started.elapsed().as_millis() as u64,
    })
}
