//! `capmesh inject`: one job into a running mesh (robots started with `capmesh-agent`, or any
//! other capmesh session), and its Phase 1 outcome.
//!
//! ```text
//! capmesh inject --job ID --to ROBOT [--scenario FILE] [--method passive|active] [--fleet NAME]
//!                [--zenoh-config FILE] [--mode peer|client] [--listen ENDPOINT]...
//!                [--connect ENDPOINT]... [--multicast] [--timeout-ms MS] [--json]
//!                [--follow [--job-timeout-ms MS]]
//!                [--site [--done-timeout-ms MS]]
//! ```
//!
//! The job's definition comes from the scenario file (default
//! `orchestrator/scenarios/paper.toml`). The session is built by the same flags as
//! `capmesh-agent`'s ([`capmesh_mesh::MeshArgs`]): without `--zenoh-config`, from the
//! flags (mode `peer` by default, no listening unless `--listen`, multicast scouting off
//! unless `--multicast`); with it, the file is used as it is and each flag given overrides
//! that one setting. It only needs a link to the robot it offers to (or to a router): the
//! robot runs the favor round over its own session.
//!
//! It waits (within `--timeout-ms`) until the robot's liveliness token is visible, offers the
//! job on the robot's `offer` key ([`capmesh_client::Client::offer`]) with the time that is
//! left, and
//! prints the outcome: `mode`, `members`, `stack`, `phase1_ms`, `status` and `reason`, or with
//! `--json` the whole `JobRecord` as one JSON object. A reply that does not decode, of another
//! kind, or that is not the robot's record of this offer is skipped, not taken for the answer.
//!
//! With `--follow` it then follows a committed job to its final record
//! ([`capmesh_client::follow`]), within `--job-timeout-ms`: when the agent is lost and no member of
//! its team takes the job over, it re-offers the job (same offer id) to another live robot,
//! lowest id first, and prints the final record (its `history` says what happened).
//!
//! With `--site`, the job is executed in the world on this mesh (`capmesh world`,
//! [`crate::cmd::world`]; [`capmesh_client::Client::lay_site`]): the world lays out the job's site near the robot (a
//! [`capmesh_protocol::messages::to_world::LaySite`] on its `site` key), the offer carries it,
//! and once the team is committed `inject` waits (`--done-timeout-ms`, default 300000) for
//! the job's final record on the robot's `decision` key (`done` or `failed`, with
//! `completion_s` and `actions`), prints that, and has the world clear the site. No world
//! answering, or no final record in time, is exit code 1; a job without a task is 2.
//!
//! Exit codes: **0** when the robot answered with an outcome, whatever its `status`
//! (`committed`, `infeasible`, or `failed` when it refused the job, e.g. not idle); **2** on
//! bad input (unreadable or invalid scenario, unknown job, bad fleet or robot name, a zenoh
//! configuration or endpoint zenoh refuses, nothing to connect to); **1** when the mesh does
//! not deliver: the session cannot open, the robot is not seen within the timeout, or it does
//! not answer the offer. [`run`] returns a [`CliError`] for either; `capmesh` turns it into
//! the exit code with [`CliError::exit_code`].

use crate::cmd::{input, mesh, CliError};
use anyhow::{anyhow, Result};
use capmesh_agent::spec;
use capmesh_client::{AnyLiveRobot, Client, FollowOptions};
use capmesh_mesh::{MeshArgs, Mode};
use capmesh_protocol::keys::{check_chunk, Keys};
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::{JobSpec, Method};
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Without `--mode` and `--zenoh-config`, the injecting session is a peer (it connects to the
/// robot directly).
const DEFAULT_MODE: Mode = Mode::Peer;

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Job id (defined in the scenario file).
    #[arg(long)]
    pub job: String,
    /// The robot that receives the job (its agent).
    #[arg(long, value_name = "ROBOT")]
    pub to: String,
    /// Scenario file the job's definition comes from.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// passive (Method 1, strength levels) or active (Method 2, types).
    #[arg(long, default_value = "passive")]
    pub method: Method,
    /// Method 1 with capmesh's chained favor (its own extension, off by default): a
    /// neighbour that covers part of C_req grants it and asks for the rest, so teams of three
    /// or more form.
    #[arg(long)]
    pub chain: bool,
    /// The fleet: `capmesh/<fleet>/...` in every key expression.
    #[arg(long, value_name = "NAME", default_value = "capmesh")]
    pub fleet: String,
    /// The injecting session: --zenoh-config, --mode, --listen, --connect, --multicast.
    #[command(flatten)]
    pub mesh: MeshArgs,
    /// How long to wait for the robot to appear and then for its Phase 1 outcome, in all.
    #[arg(long, value_name = "MS", default_value_t = 10_000)]
    pub timeout_ms: u64,
    /// Print the JobRecord as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Follow a committed job to its final record, re-offering it to another live robot
    /// when its agent is lost with no successor.
    #[arg(long)]
    pub follow: bool,
    /// With --follow: the longest the job may take to its final record.
    #[arg(long, value_name = "MS", default_value_t = 300_000)]
    pub job_timeout_ms: u64,
    /// Lay out the job's site in the world on this mesh (`capmesh world`), near the robot,
    /// offer the job with it, wait until the job is done or failed and clear the site; the
    /// outcome printed is then the job's final record.
    #[arg(long)]
    pub site: bool,
    /// With --site: how long to wait for the job to end once its team is committed.
    #[arg(long, value_name = "MS", default_value_t = 300_000)]
    pub done_timeout_ms: u64,
}

/// Runs it: prints the outcome, or returns the error. A [`CliError`] stays one inside the
/// `anyhow::Error` (downcast it for [`CliError::exit_code`]).
pub async fn run(args: Args) -> Result<()> {
    let record = inject(&args).await?;
    if args.json {
        println!("{}", serde_json::to_string(&record)?);
    } else {
        print!("{}", outcome(&record));
    }
    Ok(())
}

/// Sends the job and returns the robot's Phase 1 outcome (for callers that handle the
/// errors themselves).
pub async fn inject(args: &Args) -> Result<JobRecord, CliError> {
    let scenario = spec::load_scenario(&args.scenario).map_err(input)?;
    let job = scenario
        .require_job(&args.job, &args.scenario)
        .map_err(|e| input(anyhow!("--job: {e}")))?;
    let keys = Keys::new(&args.fleet).map_err(|e| input(anyhow!("--fleet: {e}")))?;
    check_chunk(&args.to).map_err(|e| input(anyhow!("--to: {e}")))?;
    if args.timeout_ms == 0 {
        return Err(input(anyhow!("--timeout-ms: must be at least 1")));
    }
    if args.site && job.task.is_none() {
        return Err(input(anyhow!(
            "--site: job `{}` in {} has no task (boxes, table height) to lay out",
            job.id,
            args.scenario.display()
        )));
    }
    if args.mesh.reaches_nothing() {
        return Err(input(anyhow!(
            "nothing to reach the robot through: give --connect ENDPOINT (the robot's \
             --listen endpoint, or a router), --zenoh-config FILE or --multicast"
        )));
    }
    let config = args.mesh.zenoh_config(DEFAULT_MODE).map_err(input)?;

    let timeout = Duration::from_millis(args.timeout_ms);
    let deadline = Instant::now() + timeout;
    let client = Client::open(config, keys, timeout).await.map_err(mesh)?;
    let result = offer(&client, args, job, deadline).await;
    client.close(Duration::from_secs(2)).await;
    result
}

async fn offer(
    client: &Client,
    args: &Args,
    job: &JobSpec,
    deadline: Instant,
) -> Result<JobRecord, CliError> {
    let keys = client.keys();
    let alive = keys.alive(&args.to);
    let left = deadline.saturating_duration_since(Instant::now());
    let robot = BTreeSet::from([args.to.clone()]);
    if client.wait_until_live(&robot, left).await.is_err() {
        return Err(mesh(anyhow!(
            "no robot `{}` on fleet `{}`: its liveliness token ({alive}) was not seen within {} ms \
             (is capmesh-agent running with --fleet {}, and can this session reach it?)",
            args.to,
            keys.fleet(),
            args.timeout_ms,
            keys.fleet()
        )));
    }
    // --site: the world lays the site out near the robot; the job's final record comes on
    // the robot's `decision` key (subscribed before the offer, so it cannot slip by).
    let site = if args.site {
        let left = deadline.saturating_duration_since(Instant::now());
        let laid = client.lay_site(job, &args.to, left).await.map_err(mesh)?;
        match (laid.site, laid.error) {
            (Some(site), _) => Some((laid.prefix, site)),
            (None, error) => {
                return Err(input(anyhow!(
                    "the world refused the site of `{}`: {}",
                    job.id,
                    error.unwrap_or_default()
                )))
            }
        }
    } else {
        None
    };
    let finals = match &site {
        Some(_) => Some(client.subscribe_decisions(&args.to).await.map_err(mesh)?),
        None => None,
    };
    let record = offer_job(
        client,
        args,
        job,
        site.as_ref().map(|s| s.1.clone()),
        deadline,
    )
    .await;
    let (Some((prefix, _)), Some(finals)) = (&site, &finals) else {
        return record;
    };
    let record = match record {
        Ok(r) if r.status == JobStatus::Committed => {
            let timeout = Duration::from_millis(args.done_timeout_ms);
            capmesh_client::final_record(finals, &job.id, timeout)
                .await
                .map_err(|e| {
                    mesh(anyhow::Error::from(e).context(format!(
                        "robot `{}` committed a team for `{}` but did not finish it",
                        args.to, job.id
                    )))
                })
        }
        other => other,
    };
    client.clear_site(prefix, Duration::from_secs(2)).await;
    record
}

/// Offers the job (with its site, if any) and waits for the Phase 1 outcome.
async fn offer_job(
    client: &Client,
    args: &Args,
    job: &JobSpec,
    site: Option<capmesh_protocol::messages::to_robot::Site>,
    deadline: Instant,
) -> Result<JobRecord, CliError> {
    let left = deadline.saturating_duration_since(Instant::now());
    let offer_id = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(1);
    let mut job_offer = JobOffer::new(offer_id, job.clone(), args.method);
    job_offer.chain = args.chain;
    job_offer.site = site;
    // Declared before the offer, so that no record of it slips by.
    let records = if args.follow {
        Some(client.subscribe_records().await.map_err(mesh)?)
    } else {
        None
    };
    // `Client::offer` is bounded by its own timeout; the outer one is a backstop.
    let answer = tokio::time::timeout(
        left + Duration::from_millis(500),
        client.offer(&args.to, &job_offer, left),
    )
    .await;
    match answer {
        Ok(Ok(record)) if record.status == JobStatus::Committed && records.is_some() => {
            let opts = FollowOptions {
                job_timeout: Duration::from_millis(args.job_timeout_ms),
                ..FollowOptions::default()
            };
            let records = records.as_ref().expect("declared with --follow");
            client
                .follow(
                    records,
                    &job_offer,
                    record,
                    &opts,
                    &AnyLiveRobot,
                    std::future::pending(),
                )
                .await
                .map(|f| f.record)
                .map_err(mesh)
        }
        Ok(Ok(record)) => Ok(record),
        Ok(Err(e)) => Err(mesh(anyhow::Error::from(e).context(format!(
            "robot `{}` is on the mesh but gave no Phase 1 outcome within {} ms",
            args.to, args.timeout_ms
        )))),
        Err(_) => Err(mesh(anyhow!(
            "robot `{}` gave no Phase 1 outcome within {} ms",
            args.to,
            args.timeout_ms
        ))),
    }
}

fn list(ids: &[String]) -> String {
    if ids.is_empty() {
        "-".to_string()
    } else {
        ids.join(", ")
    }
}

/// The outcome for people, one field a line.
pub fn outcome(r: &JobRecord) -> String {
    let method = r.method.title();
    let mode = r.mode.map_or("-".to_string(), |m| m.to_string());
    let reason = r.reason.as_deref().unwrap_or("-");
    let status = r.status;
    let mut out = format!(
        "{} -> {} ({method}): {status}, {} round(s), {} idle neighbour(s) answered with help\n",
        r.job, r.agent, r.rounds, r.responsive
    );
    out.push_str(&format!("mode:      {mode}\n"));
    out.push_str(&format!("helpers:   {}\n", list(&r.helpers)));
    out.push_str(&format!("stack:     {}\n", list(&r.stack)));
    out.push_str(&format!("phase1_ms: {:.1}\n", r.phase1_ms));
    out.push_str(&format!("status:    {status}\n"));
    out.push_str(&format!("reason:    {reason}\n"));
    for line in &r.history {
        out.push_str(&format!("history:   {line}\n"));
    }
    if let Some(completion_s) = r.completion_s {
        out.push_str(&format!(
            "completion_s: {completion_s:.1} (simulated), {} action(s)\n",
            r.actions
        ));
    }
    out
}
