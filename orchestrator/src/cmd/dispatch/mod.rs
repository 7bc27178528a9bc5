//! `capmesh dispatch`: the dispatcher, a service on the mesh with a durable job queue
//! (issue 22; the queue and the scheduler are `capmesh_dispatch`'s).
//!
//! ```text
//! capmesh dispatch --store FILE [--id NAME] [--fleet NAME] [--robots ID,...]
//!                  [--offer-timeout-ms MS] [--job-timeout-ms MS]
//!                  [--retry-base-ms MS] [--retry-cap-ms MS] [--max-attempts N]
//!                  [--zenoh-config FILE] [--mode peer|client] [--listen ENDPOINT]...
//!                  [--connect ENDPOINT]... [--multicast]
//! ```
//!
//! It opens the store (a SQLite file, created when missing; a file that is not a dispatch
//! store is an error naming it, exit code 2), joins the mesh with the same flags as the
//! other commands (a peer by default; on a secure fleet `--zenoh-config` of its member in
//! the fleet directory, `DIR/dispatcher/zenoh.json5`, and `--id` is its certificate's name,
//! [`crate::cmd::own_name`]), and:
//!
//! 1. **re-attaches** to every job the store has in flight (`offered` or `running`,
//!    [`capmesh_dispatch::Store::resume`]): it follows the robot responsible for it to its
//!    final record (records carry the offer id), and when that robot is not on the mesh
//!    within a few seconds the job is lost ([`capmesh_dispatch::Store::lost`]: re-queued, or
//!    failed when out of attempts). A job in flight is never offered again on a restart;
//! 2. **offers** the next queued job ([`capmesh_dispatch::schedule::next`]: deadline passed
//!    first, then priority, then age) to one robot, chosen simply: among the robots whose
//!    liveliness token it sees (only those of `--robots`, if given), those offered this job
//!    the fewest times first, then those that answer a hello as idle, then those holding no
//!    job of this dispatcher, nearest to the job's table when it has a site, else by id. No capability check: a robot that cannot
//!    lead the job says so in its record, which re-queues or fails it. The offer is stored
//!    ([`capmesh_dispatch::Store::offer`], a fresh offer id) **before** it is sent;
//! 3. **follows** each committed job to its final record with `capmesh_client`'s rules (a
//!    take-over by a member, a re-offer under the same offer id when the agent is lost), and
//!    stores every record ([`capmesh_dispatch::Store::record`]: re-queued with back-off when
//!    another try can succeed, done, or failed saying why);
//! 4. **answers operators** on `.../dispatch/<id>/<kind>/<from>` (`capmesh submit`,
//!    `capmesh jobs list|show|cancel`, [`capmesh_protocol::messages::operator_to_dispatcher`]).
//!
//! It runs until SIGINT or SIGTERM; jobs in flight then stay in flight in the store, and
//! the next run re-attaches to them. Exit codes: **0** after a signal; **2** on bad input (a
//! store that is not one, bad names, a zenoh configuration zenoh refuses, nothing to reach
//! the mesh through); **1** when the mesh fails.

mod answer;
pub mod service;

pub use answer::{detail, summary};
pub use service::{serve, Options, Stats};

use crate::cmd::{input, mesh, own_name};
use crate::local_fleet::DISPATCHER;
use anyhow::anyhow;
use capmesh_client::{Client, FollowOptions};
use capmesh_dispatch::{RetryPolicy, Store};
use capmesh_mesh::secure::{self, Role};
use capmesh_mesh::{MeshArgs, Mode};
use capmesh_protocol::keys::{check_chunk, Keys};
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Duration;

/// Without `--mode` and `--zenoh-config`, the dispatcher is a peer.
const DEFAULT_MODE: Mode = Mode::Peer;

/// Arguments of `capmesh dispatch`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The job store (a SQLite file; created when missing).
    #[arg(long, value_name = "FILE")]
    pub store: PathBuf,
    /// The dispatcher's name: operators reach it on `.../dispatch/<NAME>/...` [default:
    /// the certificate's name on a secure fleet, which it must be; else `dispatcher`].
    #[arg(long, value_name = "NAME")]
    pub id: Option<String>,
    /// The fleet: `capmesh/<fleet>/...` in every key expression.
    #[arg(long, value_name = "NAME", default_value = "capmesh")]
    pub fleet: String,
    /// Offer jobs only to these robots, comma-separated (default: any robot on the mesh).
    #[arg(long, value_delimiter = ',', value_name = "ID,...")]
    pub robots: Option<Vec<String>>,
    /// How long a robot may take to answer an offer.
    #[arg(long, value_name = "MS", default_value_t = 30_000)]
    pub offer_timeout_ms: u64,
    /// The longest one attempt of a job may take, from its offer to its final record.
    #[arg(long, value_name = "MS", default_value_t = 300_000)]
    pub job_timeout_ms: u64,
    /// The wait before a re-queued job is offered again (doubled on each further attempt).
    #[arg(long, value_name = "MS", default_value_t = 1_000)]
    pub retry_base_ms: i64,
    /// The longest wait before a re-queued job is offered again.
    #[arg(long, value_name = "MS", default_value_t = 60_000)]
    pub retry_cap_ms: i64,
    /// Offers of one job in all before it fails.
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub max_attempts: u32,
    /// The dispatcher's session: --zenoh-config, --mode, --listen, --connect, --multicast.
    #[command(flatten)]
    pub mesh: MeshArgs,
}

/// How long the session may take to open.
const OPEN_TIMEOUT: Duration = Duration::from_secs(10);

/// Runs `capmesh dispatch` until SIGINT or SIGTERM.
pub async fn run(args: Args) -> anyhow::Result<()> {
    let keys = Keys::new(&args.fleet).map_err(|e| input(anyhow!("--fleet: {e}")))?;
    if let Some(id) = &args.id {
        check_chunk(id).map_err(|e| input(anyhow!("--id: {e}")))?;
    }
    let robots = match &args.robots {
        None => None,
        Some(ids) => {
            let ids: BTreeSet<String> = ids
                .iter()
                .map(|id| id.trim().to_string())
                .filter(|id| !id.is_empty())
                .collect();
            if ids.is_empty() {
                return Err(input(anyhow!("--robots: name at least one robot")).into());
            }
            for id in &ids {
                check_chunk(id).map_err(|e| input(anyhow!("--robots: {e}")))?;
            }
            Some(ids)
        }
    };
    for (flag, v) in [
        ("--offer-timeout-ms", args.offer_timeout_ms),
        ("--job-timeout-ms", args.job_timeout_ms),
    ] {
        if v == 0 {
            return Err(input(anyhow!("{flag}: must be at least 1")).into());
        }
    }
    if args.retry_base_ms < 0 || args.retry_cap_ms < args.retry_base_ms {
        return Err(input(anyhow!(
            "--retry-base-ms, --retry-cap-ms: need 0 <= base <= cap (got {} and {})",
            args.retry_base_ms,
            args.retry_cap_ms
        ))
        .into());
    }
    if args.max_attempts == 0 {
        return Err(input(anyhow!("--max-attempts: must be at least 1")).into());
    }
    if args.mesh.reaches_nothing() {
        return Err(input(anyhow!(
            "nothing to reach the robots through: give --connect ENDPOINT (a robot or a \
             router), --listen ENDPOINT, --zenoh-config FILE or --multicast"
        ))
        .into());
    }
    let config = args.mesh.zenoh_config(DEFAULT_MODE).map_err(input)?;
    let id = own_name(&config, "--id", args.id.as_deref(), DISPATCHER)?;
    // The rules drop a queryable they do not allow without a word: say it now.
    let rules = secure::acl_of(&config).filter(|_| secure::credentials_of(&config).is_some());
    if rules.is_some_and(|acl| !secure::names_member(&acl, &id, Role::Dispatcher)) {
        return Err(input(anyhow!(
            "`{id}` is no dispatcher in the fleet's rules (its zenoh configuration's \
             access_control): nobody could reach it. Add it with `capmesh certs --dir DIR \
             --dispatcher {id}` and give the new rules to every member"
        ))
        .into());
    }
    let store = Store::open(&args.store).map_err(input)?;
    let opts = Options {
        id: id.clone(),
        policy: RetryPolicy {
            base_ms: args.retry_base_ms,
            cap_ms: args.retry_cap_ms,
            max_attempts: args.max_attempts,
        },
        offer_timeout: Duration::from_millis(args.offer_timeout_ms),
        follow: FollowOptions {
            job_timeout: Duration::from_millis(args.job_timeout_ms),
            ..FollowOptions::default()
        },
        robots,
        ..Options::default()
    };
    let mut signals = capmesh_agent::shutdown::Signals::new()
        .map_err(|e| mesh(anyhow!("cannot install signal handlers: {e}")))?;
    let client = tokio::select! {
        c = Client::open(config, keys.clone(), OPEN_TIMEOUT) => c.map_err(mesh)?,
        _ = signals.recv() => return Ok(()),
    };
    let in_flight = store.resume().map_err(input)?.len();
    let queued = store
        .jobs_in(capmesh_dispatch::JobState::Queued)
        .map_err(input)?
        .len();
    println!(
        "capmesh dispatch: store {} ({queued} queued, {in_flight} in flight), fleet `{}`, \
         zenoh id {}; serving {} until Ctrl-C",
        args.store.display(),
        keys.fleet(),
        client.session().zid(),
        keys.dispatcher(&id),
    );
    let (tx, rx) = tokio::sync::oneshot::channel::<&'static str>();
    let shutdown = async move {
        let _ = rx.await;
    };
    let waiter = tokio::spawn(async move {
        let signal = signals.recv().await;
        let _ = tx.send(signal);
    });
    let stats = serve(client.clone(), store, opts, shutdown)
        .await
        .map_err(mesh);
    waiter.abort();
    client.close(Duration::from_secs(2)).await;
    let stats = stats?;
    eprintln!(
        "capmesh dispatch: stopped after {} offer(s), {} re-attached, {} request(s) answered",
        stats.offers, stats.resumed, stats.requests
    );
    Ok(())
}
