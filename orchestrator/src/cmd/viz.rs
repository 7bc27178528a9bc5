//! `capmesh viz`: attaches the rerun bridge ([`capmesh_viz::Bridge`]) to a running mesh (a
//! simulation in another process, or robots on Raspberry Pis) and streams it until Ctrl-C;
//! or, with `--open FILE`, sends a saved recording to a viewer (the browser, with
//! `--rerun web`).
//!
//! ```text
//! capmesh viz [--fleet NAME] [--rerun spawn|connect[=URL]|save=PATH|web[=[HOST:]PORT]]
//!             [--zenoh-config FILE] [--mode peer|client] [--listen ENDPOINT]...
//!             [--connect ENDPOINT]... [--multicast]
//! capmesh viz --open FILE.rrd [--rerun web[=[HOST:]PORT]|spawn|connect[=URL]]
//! ```
//!
//! The session is built by the same flags as `capmesh-agent`'s
//! ([`capmesh_mesh::MeshArgs`]); the bridge is one more session that only listens. With
//! `web`, the web viewer and the recording are served from this process and the URL to open
//! is printed.

use anyhow::{anyhow, bail, Context, Result};
use capmesh_client::Client;
use capmesh_mesh::{MeshArgs, Mode};
use capmesh_protocol::keys::Keys;
use capmesh_viz::blueprint::{self, Tab};
use capmesh_viz::{rrd, Bridge, Logger, RerunTarget};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `capmesh viz`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The fleet's name in key expressions (`capmesh-agent --fleet`).
    #[arg(long, value_name = "NAME", default_value = "capmesh")]
    pub fleet: String,
    /// Where the recording goes: `spawn` a viewer, `connect[=URL]` to a running one,
    /// `save=PATH` to a file, or `web[=[HOST:]PORT]`: serve the web viewer from this process
    /// (on 127.0.0.1:9090 by default, the recording on the next port) and print its URL.
    #[arg(long, default_value = "spawn")]
    pub rerun: RerunTarget,
    /// Send this saved recording (`capmesh sim`'s `sim.rrd`) to the viewer instead of
    /// attaching to a mesh; then wait for Ctrl-C.
    #[arg(long, value_name = "FILE.rrd", conflicts_with_all = ["connect", "listen", "multicast", "zenoh_config"])]
    pub open: Option<PathBuf>,
    /// The tab the viewer opens on: fleet, matrices or metrics.
    #[arg(long, default_value = "fleet")]
    pub tab: Tab,
    /// With --open: send the file's chunks as they were recorded, without merging each
    /// entity's (for comparing how fast the viewer takes them in).
    #[arg(long, requires = "open")]
    pub as_recorded: bool,
    /// How to reach the mesh.
    #[command(flatten)]
    pub mesh: MeshArgs,
}

/// How long the session may take to open, and to close.
const OPEN_TIMEOUT: Duration = Duration::from_secs(30);

/// Runs `capmesh viz` until Ctrl-C (or SIGTERM).
pub async fn run(args: Args) -> Result<()> {
    let mut stop = capmesh_agent::shutdown::Signals::new().context("registering Ctrl-C")?;
    if let Some(file) = &args.open {
        return open_saved(file, &args.rerun, args.tab, args.as_recorded, &mut stop).await;
    }
    let keys = Keys::new(&args.fleet).map_err(|e| anyhow!("--fleet: {e}"))?;
    if args.mesh.reaches_nothing() {
        bail!(
            "nothing to attach to: give --connect ENDPOINT (a robot's or a router's), \
             --listen ENDPOINT, --multicast or --zenoh-config FILE (or --open FILE.rrd)"
        );
    }
    let config = args.mesh.zenoh_config(Mode::Peer)?;
    let Some(sink) = args
        .rerun
        .open("capmesh")
        .map_err(|e| anyhow!("--rerun {}: {e}", args.rerun))?
    else {
        bail!("--rerun off: the viewer bridge has nothing to do");
    };
    let logger = Logger::new(sink.stream.clone()).context("rerun recording")?;
    send_tab(&sink.stream, args.tab)?;
    let client = Client::open(config, keys.clone(), OPEN_TIMEOUT).await?;
    let bridge = Bridge::start(client.session().clone(), keys, logger)
        .await
        .context("viewer bridge")?;
    match &sink.web {
        Some(web) => eprintln!(
            "capmesh viz: streaming fleet `{}` to the web viewer at {} (Ctrl-C to stop)",
            args.fleet,
            web.url()
        ),
        None => eprintln!(
            "capmesh viz: streaming fleet `{}` to {} (Ctrl-C to stop)",
            args.fleet, args.rerun
        ),
    }
    stop.recv().await;
    let stats = bridge.stop().await;
    client.close(OPEN_TIMEOUT).await;
    drop(sink.web);
    eprintln!(
        "capmesh viz: {} message(s) logged, {} bad",
        stats.logged_total(),
        stats.bad
    );
    Ok(())
}

/// Sends the layout again, opening on `tab`, unless that is the default one (the
/// recording's own layout opens on the fleet).
fn send_tab(stream: &capmesh_viz::RecordingStream, tab: Tab) -> Result<()> {
    if tab != Tab::Fleet {
        blueprint::send(stream, tab).context("--tab: sending the layout")?;
    }
    Ok(())
}

/// `--open FILE`: the saved recording, as it was (its recording id, its blueprint), to the
/// viewer of `--rerun`; then serve it until Ctrl-C.
async fn open_saved(
    file: &std::path::Path,
    target: &RerunTarget,
    tab: Tab,
    as_recorded: bool,
    stop: &mut capmesh_agent::shutdown::Signals,
) -> Result<()> {
    if matches!(target, RerunTarget::Off | RerunTarget::Save(_)) {
        bail!("--open needs a viewer: --rerun web[=[HOST:]PORT], spawn or connect[=URL]");
    }
    let (app, recording) = rrd::first_store(file).map_err(|e| anyhow!("--open {e}"))?;
    let Some(sink) = target
        .open_recording(&app, Some(&recording), None)
        .map_err(|e| anyhow!("--rerun {target}: {e}"))?
    else {
        bail!("--rerun off: nothing to send the recording to");
    };
    let started = std::time::Instant::now();
    let path = file.to_path_buf();
    let stream = sink.stream.clone();
    let sent = tokio::task::spawn_blocking(move || rrd::replay(&path, &stream, !as_recorded))
        .await
        .context("replaying the recording")?
        .map_err(|e| anyhow!("--open {e}"))?;
    send_tab(&sink.stream, tab)?;
    let flushed = {
        let stream = sink.stream.clone();
        tokio::task::spawn_blocking(move || stream.flush_with_timeout(Duration::from_secs(120)))
            .await
            .context("sending the recording")?
    };
    if let Err(e) = flushed {
        bail!("--rerun {target}: the recording could not be sent: {e}");
    }
    let where_to = match &sink.web {
        Some(web) => format!("the web viewer at {}", web.url()),
        None => target.to_string(),
    };
    eprintln!(
        "capmesh viz: {} ({} message(s), {:.1} MB) sent as {} message(s){} to {where_to} in \
         {:.2} s; Ctrl-C to stop",
        file.display(),
        sent.read,
        std::fs::metadata(file).map(|m| m.len()).unwrap_or(0) as f64 / 1e6,
        sent.sent,
        if as_recorded {
            ""
        } else {
            " (each entity's chunks merged)"
        },
        started.elapsed().as_secs_f64()
    );
    stop.recv().await;
    drop(sink);
    Ok(())
}
