//! A dispatcher of one job, as a user's own Rust program would be: open a [`Client`] on the
//! fleet's mesh, wait until the robot is alive, offer it a job (the paper's Job 2, "move a
//! box", defined here in code), print its Phase 1 record and, with `--follow`, follow it to
//! its final record.
//!
//! ```text
//! cargo run -p capmesh-client --example offer_job -- --to M1 --connect tcp/127.0.0.1:7447
//! ```
//!
//! `docs/client.md` shows it run against a robot started with `capmesh-agent`.

use anyhow::Context;
use capmesh_client::{AnyLiveRobot, Client, FollowOptions};
use capmesh_mesh::{MeshArgs, Mode};
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::robot_to_observer::JobStatus;
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::{Component, Domain, JobSpec, Method};
use clap::Parser;
use std::collections::BTreeSet;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Offer one job to a running robot and print its record.
#[derive(Parser)]
struct Args {
    /// The robot that receives the job (its agent).
    #[arg(long, value_name = "ROBOT")]
    to: String,
    /// The fleet: `capmesh/<fleet>/...` in every key expression.
    #[arg(long, value_name = "NAME", default_value = "capmesh")]
    fleet: String,
    /// The session: --zenoh-config, --mode, --listen, --connect, --multicast.
    #[command(flatten)]
    mesh: MeshArgs,
    /// How long to wait for the robot, and then for its Phase 1 record.
    #[arg(long, value_name = "MS", default_value_t = 10_000)]
    timeout_ms: u64,
    /// Follow a committed job to its final record.
    #[arg(long)]
    follow: bool,
}

/// The paper's Job 2: a level-1 / type-1 component in every domain.
fn move_a_box() -> JobSpec {
    let component = |domain| Component {
        domain,
        level: 1,
        kind: 1,
        count: 1,
        position: [1, 1, 1],
    };
    JobSpec {
        id: "job2".to_string(),
        description: "Move a box".to_string(),
        levels: Default::default(),
        requirements: vec![
            component(Domain::Perception),
            component(Domain::Manipulation),
            component(Domain::Locomotion),
        ],
        task: None,
    }
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let keys = Keys::new(&args.fleet).context("--fleet")?;
    let config = args.mesh.zenoh_config(Mode::Peer)?;
    let timeout = Duration::from_millis(args.timeout_ms);

    let client = Client::open(config, keys, timeout).await?;
    client
        .wait_until_live(&BTreeSet::from([args.to.clone()]), timeout)
        .await?;
    let alive: Vec<String> = client.live_robot_ids().into_iter().collect();
    println!("alive:   {}", alive.join(", "));

    // Every record of this job carries its offer id: any number unique to this dispatcher.
    let offer_id = SystemTime::now().duration_since(UNIX_EPOCH)?.as_nanos() as u64;
    let offer = JobOffer::new(offer_id, move_a_box(), Method::Passive);
    // The records subscriber is declared before the offer, so that none slips by.
    let records = client.subscribe_records().await?;
    let record = client.offer(&args.to, &offer, timeout).await?;
    let mode = record.mode.map_or("-".to_string(), |m| m.to_string());
    println!(
        "phase 1: {} -> {}: {}, mode {mode}, helpers [{}], {:.1} ms",
        record.job,
        record.agent,
        record.status,
        record.helpers.join(", "),
        record.phase1_ms
    );

    if args.follow && record.status == JobStatus::Committed {
        let options = FollowOptions::default();
        let shutdown = async {
            let _ = tokio::signal::ctrl_c().await;
        };
        let followed = client
            .follow(&records, &offer, record, &options, &AnyLiveRobot, shutdown)
            .await?;
        let last = followed.record;
        let reason = last.reason.as_deref().unwrap_or("-");
        println!(
            "final:   {} -> {}: {} (reason: {reason}, re-offered {} time(s))",
            last.job, last.agent, last.status, followed.reoffers
        );
    }
    client.close(Duration::from_secs(2)).await;
    Ok(())
}
