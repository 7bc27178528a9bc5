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
//! job on the robot's `offer` key ([`crate::fleet::offer`]) with the time that is left, and
//! prints the outcome: `mode`, `members`, `stack`, `phase1_ms`, `status` and `reason`, or with
//! `--json` the whole `JobRecord` as one JSON object. A reply that does not decode, of another
//! kind, or that is not the robot's record of this offer is skipped, not taken for the answer.
//!
//! With `--follow` it then follows a committed job to its final record
//! ([`crate::follow`]), within `--job-timeout-ms`: when the agent is lost and no member of
//! its team takes the job over, it re-offers the job (same offer id) to another live robot,
//! lowest id first, and prints the final record (its `history` says what happened).
//!
//! With `--site`, the job is executed in the world on this mesh (`capmesh world`,
//! [`crate::cmd::world`]): the world lays out the job's site near the robot (a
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
//! not answer the offer. [`run`] returns an [`InjectError`] for either; `capmesh` turns it
//! into the exit code with [`InjectError::exit_code`].

use crate::fleet;
use crate::follow::{self, FollowOptions};
use anyhow::{anyhow, Result};
use capmesh_agent::spec;
use capmesh_mesh::{tidy, MeshArgs, Mode};
use capmesh_protocol::keys::{check_chunk, Keys};
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::{JobSpec, Method};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use zenoh::Session;

/// The exit code when the robot is not reached or does not answer.
pub const EXIT_NO_ANSWER: u8 = 1;

/// The exit code on bad input.
pub const EXIT_BAD_INPUT: u8 = 2;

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

/// Why an injection did not produce an outcome.
#[derive(Debug)]
pub enum InjectError {
    /// Bad arguments or files (exit code [`EXIT_BAD_INPUT`]).
    Input(anyhow::Error),
    /// The mesh did not deliver (exit code [`EXIT_NO_ANSWER`]).
    Mesh(anyhow::Error),
}

impl std::fmt::Display for InjectError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            InjectError::Input(e) | InjectError::Mesh(e) => write!(f, "{e:#}"),
        }
    }
}

impl std::error::Error for InjectError {}

impl InjectError {
    /// The exit code for this error: [`EXIT_BAD_INPUT`] or [`EXIT_NO_ANSWER`].
    pub fn exit_code(&self) -> u8 {
        match self {
            InjectError::Input(_) => EXIT_BAD_INPUT,
            InjectError::Mesh(_) => EXIT_NO_ANSWER,
        }
    }
}

fn input(e: impl Into<anyhow::Error>) -> InjectError {
    InjectError::Input(e.into())
}

fn mesh(e: impl Into<anyhow::Error>) -> InjectError {
    InjectError::Mesh(e.into())
}

/// Runs it: prints the outcome, or returns the error. An [`InjectError`] stays one inside the
/// `anyhow::Error` (downcast it for [`InjectError::exit_code`]).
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
pub async fn inject(args: &Args) -> Result<JobRecord, InjectError> {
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
    let session = tokio::time::timeout(timeout, zenoh::open(config))
        .await
        .map_err(|_| mesh(anyhow!("the zenoh session did not open within {timeout:?}")))?
        .map_err(|e| {
            mesh(anyhow!(
                "cannot open the zenoh session: {}",
                tidy(&e.to_string())
            ))
        })?;
    let result = offer(&session, &keys, args, job, deadline).await;
    let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
    result
}

async fn offer(
    session: &Session,
    keys: &Keys,
    args: &Args,
    job: &JobSpec,
    deadline: Instant,
) -> Result<JobRecord, InjectError> {
    let alive = keys.alive(&args.to);
    if !wait_alive(session, &alive, deadline).await {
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
        let laid = crate::cmd::world::lay_site(session, keys, job, &args.to, left)
            .await
            .map_err(mesh)?;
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
        Some(_) => Some(
            session
                .declare_subscriber(keys.decision(&args.to))
                .await
                .map_err(|e| mesh(anyhow!("decision subscriber: {e}")))?,
        ),
        None => None,
    };
    let record = offer_job(
        session,
        keys,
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
            crate::cmd::world::final_record(finals, &job.id, timeout)
                .await
                .map_err(|e| {
                    mesh(e.context(format!(
                        "robot `{}` committed a team for `{}` but did not finish it",
                        args.to, job.id
                    )))
                })
        }
        other => other,
    };
    crate::cmd::world::clear_site(session, keys, prefix, Duration::from_secs(2)).await;
    record
}

/// Offers the job (with its site, if any) and waits for the Phase 1 outcome.
async fn offer_job(
    session: &Session,
    keys: &Keys,
    args: &Args,
    job: &JobSpec,
    site: Option<capmesh_protocol::messages::to_robot::Site>,
    deadline: Instant,
) -> Result<JobRecord, InjectError> {
    let left = deadline.saturating_duration_since(Instant::now());
    let offer_id = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(1);
    let job_offer = JobOffer {
        offer_id,
        job: job.clone(),
        method: args.method,
        chain: args.chain,
        mode: None,
        site,
        handed_over_by: None,
        history: Vec::new(),
    };
    // Declared before the offer, so that no record of it slips by.
    let records = if args.follow {
        let sub = tokio::time::timeout(
            Duration::from_secs(5),
            session
                .declare_subscriber(keys.all_decisions())
                .with(flume::unbounded()),
        )
        .await
        .map_err(|_| mesh(anyhow!("the records subscriber was not declared in time")))?
        .map_err(|e| mesh(anyhow!("records subscriber: {}", tidy(&e.to_string()))))?;
        Some(sub)
    } else {
        None
    };
    // `fleet::offer` is bounded by its own timeout; the outer one is a backstop.
    let answer = tokio::time::timeout(
        left + Duration::from_millis(500),
        fleet::offer(session, keys, &args.to, &job_offer, left),
    )
    .await;
    match answer {
        Ok(Ok(record)) if record.status == JobStatus::Committed && records.is_some() => {
            let opts = FollowOptions {
                job_timeout: Duration::from_millis(args.job_timeout_ms),
                ..FollowOptions::default()
            };
            let records = records.as_ref().expect("declared with --follow");
            follow::follow(
                session,
                keys,
                records,
                &job_offer,
                record,
                &opts,
                &follow::AnyLiveRobot,
            )
            .await
            .map(|f| f.record)
            .map_err(mesh)
        }
        Ok(Ok(record)) => Ok(record),
        Ok(Err(e)) => Err(mesh(e.context(format!(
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

/// Polls the robot's liveliness token until it is seen or the deadline passes.
async fn wait_alive(session: &Session, key: &str, deadline: Instant) -> bool {
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return false;
        }
        let step = left.min(Duration::from_secs(1));
        let seen = tokio::time::timeout(step, async {
            let Ok(replies) = session.liveliness().get(key).timeout(step).await else {
                return false;
            };
            while let Ok(reply) = replies.recv_async().await {
                if reply.result().is_ok() {
                    return true;
                }
            }
            false
        })
        .await;
        if matches!(seen, Ok(true)) {
            return true;
        }
        tokio::time::sleep(left.min(Duration::from_millis(100))).await;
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
