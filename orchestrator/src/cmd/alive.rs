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
//! Without `--robots` it asks once (for up to `--timeout-ms`) and prints every robot seen.
//! With it, it asks again every 500 ms until every robot named is seen or `--timeout-ms`
//! (default 10000) has passed. It prints the robots seen (one a line, or with `--json` one
//! object: `alive`, `missing`, `waited_ms`).
//!
//! Exit codes: **0** every robot named was seen (or, without `--robots`, the question was
//! asked); **1** some were not seen in time, or the session did not open; **2** bad input (a
//! bad fleet or robot name, a zenoh configuration zenoh refuses, nothing to connect to).

use crate::cmd::inject::InjectError;
use anyhow::anyhow;
use capmesh_mesh::{tidy, MeshArgs, Mode};
use capmesh_protocol::keys::{check_chunk, Keys};
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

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
        Err(InjectError::Mesh(anyhow!(
            "not on the mesh within {} ms: {}",
            args.timeout_ms,
            seen.missing.join(", ")
        ))
        .into())
    }
}

/// Asks for the fleet's liveliness tokens until every robot of `--robots` is seen or the
/// timeout passes.
pub async fn alive(args: &Args) -> Result<Seen, InjectError> {
    let keys = Keys::new(&args.fleet).map_err(|e| InjectError::Input(anyhow!("--fleet: {e}")))?;
    for id in &args.robots {
        check_chunk(id).map_err(|e| InjectError::Input(anyhow!("--robots: {e}")))?;
    }
    if args.timeout_ms == 0 {
        return Err(InjectError::Input(anyhow!(
            "--timeout-ms: must be at least 1"
        )));
    }
    if args.mesh.reaches_nothing() {
        return Err(InjectError::Input(anyhow!(
            "nothing to reach the fleet through: give --connect ENDPOINT, --zenoh-config FILE \
             or --multicast"
        )));
    }
    let config = args
        .mesh
        .zenoh_config(Mode::Peer)
        .map_err(|e| InjectError::Input(e.into()))?;
    let started = Instant::now();
    let timeout = Duration::from_millis(args.timeout_ms);
    let deadline = started + timeout;
    let session = tokio::time::timeout(timeout, zenoh::open(config))
        .await
        .map_err(|_| {
            InjectError::Mesh(anyhow!("the zenoh session did not open within {timeout:?}"))
        })?
        .map_err(|e| {
            InjectError::Mesh(anyhow!(
                "cannot open the zenoh session: {}",
                tidy(&e.to_string())
            ))
        })?;
    let want: BTreeSet<String> = args.robots.iter().cloned().collect();
    let mut seen = BTreeSet::new();
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            break;
        }
        let step = left.min(Duration::from_secs(2));
        seen = ask(&session, &keys, step).await;
        if want.is_empty() || want.is_subset(&seen) {
            break;
        }
        tokio::time::sleep(left.min(Duration::from_millis(500))).await;
    }
    let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
    Ok(Seen {
        missing: want.difference(&seen).cloned().collect(),
        alive: seen.into_iter().collect(),
        waited_ms: started.elapsed().as_millis() as u64,
    })
}

/// One liveliness query: the robots that answered within `step`.
async fn ask(session: &zenoh::Session, keys: &Keys, step: Duration) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    let Ok(Ok(replies)) = tokio::time::timeout(
        step,
        session.liveliness().get(keys.all_alive()).timeout(step),
    )
    .await
    else {
        return seen;
    };
    let until = Instant::now() + step;
    loop {
        let left = until.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, replies.recv_async()).await {
            Ok(Ok(reply)) => {
                if let Ok(sample) = reply.result() {
                    if let Some(id) = keys.robot_of(sample.key_expr().as_str()) {
                        seen.insert(id.to_string());
                    }
                }
            }
            _ => break,
        }
    }
    seen
}
