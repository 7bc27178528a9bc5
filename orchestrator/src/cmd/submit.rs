//! `capmesh submit`: queue a job with the dispatcher (`capmesh dispatch`).
//!
//! ```text
//! capmesh submit (--job ID [--scenario FILE] | --job-file FILE) [--method passive|active]
//!                [--site [--near ROBOT]] [--priority N] [--deadline-s S]
//!                [--dispatcher NAME] [--as NAME] [--fleet NAME] [--timeout-ms MS] [--json]
//!                [--zenoh-config FILE] [--mode peer|client] [--listen ENDPOINT]...
//!                [--connect ENDPOINT]... [--multicast]
//! ```
//!
//! The job is one of the scenario's (`--job ID`, default scenario
//! `orchestrator/scenarios/paper.toml`) or a job file (`--job-file`, one job spec as JSON, as
//! `capmesh jobs show --json` does not print it but `serde` reads it). With `--site`, the
//! world on the mesh (`capmesh world`) lays out the job's site first (near `--near`, or
//! anywhere on the floor), and the job carries it: the dispatcher then offers it to the
//! robot nearest its table, and the team executes it. It prints the job's id and state
//! (`job 1 (job2): queued, attempt 0: submitted`), or with `--json` the dispatcher's
//! summary. Exit codes: **0** when queued; **2** on bad input, a refused job, or a world
//! that refuses the site; **1** when no dispatcher or world answers.

use crate::cmd::jobs::{ask, render, Target};
use crate::cmd::{input, mesh, CliError};
use anyhow::anyhow;
use capmesh_agent::spec;
use capmesh_client::Client;
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::operator_to_dispatcher::{Request, Submit};
use capmesh_protocol::messages::to_robot::Site;
use capmesh_protocol::{JobSpec, Method};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `capmesh submit`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A job of the scenario, by id.
    #[arg(
        long,
        conflicts_with = "job_file",
        required_unless_present = "job_file"
    )]
    pub job: Option<String>,
    /// The scenario file `--job` names a job of.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// A job file: one job spec as JSON.
    #[arg(long, value_name = "FILE")]
    pub job_file: Option<PathBuf>,
    /// passive (Method 1, strength levels) or active (Method 2, types).
    #[arg(long, default_value = "passive")]
    pub method: Method,
    /// Have the world on the mesh lay out the job's site, and submit the job with it.
    #[arg(long)]
    pub site: bool,
    /// With --site: the robot the site is laid out near (default: anywhere on the floor).
    #[arg(long, value_name = "ROBOT", requires = "site")]
    pub near: Option<String>,
    /// Higher goes first.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    pub priority: i32,
    /// The job fails if it has not been offered within this many seconds of being queued.
    #[arg(long, value_name = "S")]
    pub deadline_s: Option<f64>,
    /// Which dispatcher, as whom, over which mesh.
    #[command(flatten)]
    pub target: Target,
}

/// Runs `capmesh submit`.
pub async fn run(args: Args) -> anyhow::Result<()> {
    let job = load_job(&args)?;
    let deadline_in_ms = match args.deadline_s {
        None => None,
        Some(s) if s.is_finite() && s > 0.0 && s < 1e9 => Some((s * 1e3).round() as u64),
        Some(s) => {
            return Err(input(anyhow!(
                "--deadline-s: must be a number of seconds above 0 (got {s})"
            ))
            .into())
        }
    };
    let site = if args.site {
        Some(lay_site(&args, &job).await?)
    } else {
        None
    };
    let request = Request::Submit(Box::new(Submit {
        job,
        method: args.method,
        site,
        priority: args.priority,
        deadline_in_ms,
    }));
    let reply = ask(&args.target, &request).await?;
    print!("{}", render(&reply, args.target.json)?);
    Ok(())
}

fn load_job(args: &Args) -> Result<JobSpec, CliError> {
    let job = match (&args.job, &args.job_file) {
        (_, Some(path)) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| input(anyhow!("{}: cannot read: {e}", path.display())))?;
            let job: JobSpec = serde_json::from_str(&text)
                .map_err(|e| input(anyhow!("{}: not a job spec: {e}", path.display())))?;
            job.validate()
                .map_err(|e| input(anyhow!("{}: {e}", path.display())))?;
            job
        }
        (Some(id), None) => {
            let scenario = spec::load_scenario(&args.scenario).map_err(input)?;
            scenario
                .require_job(id, &args.scenario)
                .map_err(|e| input(anyhow!("--job: {e}")))?
                .clone()
        }
        (None, None) => return Err(input(anyhow!("give --job ID or --job-file FILE"))),
    };
    if args.site && job.task.is_none() {
        return Err(input(anyhow!(
            "--site: job `{}` has no task (boxes, table height) to lay out",
            job.id
        )));
    }
    Ok(job)
}

/// Has the world lay out `job`'s site (near `--near`, or anywhere: a name the world holds no
/// body of).
async fn lay_site(args: &Args, job: &JobSpec) -> Result<Site, CliError> {
    let t = &args.target;
    let keys = Keys::new(&t.fleet).map_err(|e| input(anyhow!("--fleet: {e}")))?;
    if t.mesh.reaches_nothing() {
        return Err(input(anyhow!(
            "nothing to reach the world through: give --connect ENDPOINT, --zenoh-config \
             FILE or --multicast"
        )));
    }
    let config = t
        .mesh
        .zenoh_config(capmesh_mesh::Mode::Peer)
        .map_err(input)?;
    let timeout = Duration::from_millis(t.timeout_ms.max(1));
    let client = Client::open(config, keys, timeout).await.map_err(mesh)?;
    let near = args.near.as_deref().unwrap_or("anywhere");
    let laid = client.lay_site(job, near, timeout).await.map_err(mesh);
    client.close(Duration::from_secs(2)).await;
    let laid = laid?;
    match (laid.site, laid.error) {
        (Some(site), _) => Ok(site),
        (None, error) => Err(input(anyhow!(
            "the world refused the site of `{}`: {}",
            job.id,
            error.unwrap_or_default()
        ))),
    }
}
