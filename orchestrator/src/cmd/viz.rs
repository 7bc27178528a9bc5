//! `capmesh viz`: attaches the rerun bridge ([`capmesh_viz::Bridge`]) to a running mesh (a
//! simulation in another process, or robots on Raspberry Pis) and streams it until Ctrl-C.
//!
//! ```text
//! capmesh viz [--fleet NAME] [--rerun spawn|connect[=URL]|save=PATH]
//!             [--zenoh-config FILE] [--mode peer|client] [--listen ENDPOINT]...
//!             [--connect ENDPOINT]... [--multicast]
//! ```
//!
//! The session is built by the same flags as `capmesh-agent`'s
//! ([`capmesh_mesh::MeshArgs`]); the bridge is one more session that only listens.

use anyhow::{anyhow, bail, Context, Result};
use capmesh_mesh::{tidy, MeshArgs, Mode};
use capmesh_protocol::keys::Keys;
use capmesh_viz::{Bridge, Logger, RerunTarget};

/// Arguments of `capmesh viz`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The fleet's name in key expressions (`capmesh-agent --fleet`).
    #[arg(long, value_name = "NAME", default_value = "capmesh")]
    pub fleet: String,
    /// Where the recording goes: `spawn` a viewer, `connect[=URL]` to a running one, or
    /// `save=PATH` to a file.
    #[arg(long, default_value = "spawn")]
    pub rerun: RerunTarget,
    /// How to reach the mesh.
    #[command(flatten)]
    pub mesh: MeshArgs,
}

/// Runs `capmesh viz` until Ctrl-C.
pub async fn run(args: Args) -> Result<()> {
    let keys = Keys::new(&args.fleet).map_err(|e| anyhow!("--fleet: {e}"))?;
    if args.mesh.reaches_nothing() {
        bail!(
            "nothing to attach to: give --connect ENDPOINT (a robot's or a router's), \
             --listen ENDPOINT, --multicast or --zenoh-config FILE"
        );
    }
    let config = args.mesh.zenoh_config(Mode::Peer)?;
    let Some(rec) = args
        .rerun
        .recording("capmesh")
        .map_err(|e| anyhow!("--rerun {}: {e}", args.rerun))?
    else {
        bail!("--rerun off: the viewer bridge has nothing to do");
    };
    let logger = Logger::new(rec).context("rerun recording")?;
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow!("cannot open the zenoh session: {}", tidy(&e.to_string())))?;
    let bridge = Bridge::start(session.clone(), keys, logger)
        .await
        .context("viewer bridge")?;
    eprintln!(
        "capmesh viz: streaming fleet `{}` to {} (Ctrl-C to stop)",
        args.fleet, args.rerun
    );
    tokio::signal::ctrl_c()
        .await
        .context("waiting for Ctrl-C")?;
    let stats = bridge.stop().await;
    let _ = session.close().await;
    eprintln!(
        "capmesh viz: {} message(s) logged, {} bad",
        stats.logged_total(),
        stats.bad
    );
    Ok(())
}
