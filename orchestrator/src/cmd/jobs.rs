//! `capmesh jobs list|show ID|cancel ID`: the dispatcher's jobs (`capmesh dispatch`), asked
//! over the mesh.
//!
//! ```text
//! capmesh jobs list [--json] [--dispatcher NAME] [--as NAME] [--fleet NAME]
//!                   [--timeout-ms MS] [--zenoh-config FILE] [--mode peer|client]
//!                   [--listen ENDPOINT]... [--connect ENDPOINT]... [--multicast]
//! capmesh jobs show ID [--json] ...
//! capmesh jobs cancel ID [--reason TEXT] [--json] ...
//! ```
//!
//! `list` prints one line per job (id, the spec's id, state, priority, attempts, the robot
//! responsible, the last reason); `show` the job, its history and its offers; `cancel` the
//! job after it was cancelled. With `--json`: the dispatcher's answer as JSON
//! ([`capmesh_protocol::messages::dispatcher_to_operator`]). Exit codes: **0** on an answer;
//! **2** on bad input and when the dispatcher refuses (no such job, a job that has ended);
//! **1** when no dispatcher answers within `--timeout-ms`.

use crate::cmd::{input, mesh, own_name, CliError};
use anyhow::anyhow;
use capmesh_client::Client;
use capmesh_mesh::{MeshArgs, Mode};
use capmesh_protocol::keys::{check_chunk, Keys};
use capmesh_protocol::messages::dispatcher_to_operator::{JobDetail, JobSummary, Reply};
use capmesh_protocol::messages::operator_to_dispatcher::Request;
use std::time::Duration;

/// Without `--mode` and `--zenoh-config`, an operator's session is a peer.
const DEFAULT_MODE: Mode = Mode::Peer;

/// Which dispatcher to ask, as whom, over which mesh (shared with `capmesh submit`).
#[derive(clap::Args, Debug, Clone)]
pub struct Target {
    /// The dispatcher's name (its `--id`).
    #[arg(long, value_name = "NAME", default_value = crate::local_fleet::DISPATCHER)]
    pub dispatcher: String,
    /// The operator's name: the last chunk of the key asked [default: the certificate's
    /// name on a secure fleet, which it must be; else `operator`].
    #[arg(long = "as", value_name = "NAME")]
    pub operator: Option<String>,
    /// The fleet: `capmesh/<fleet>/...` in every key expression.
    #[arg(long, value_name = "NAME", default_value = "capmesh")]
    pub fleet: String,
    /// How long to wait for the mesh and the dispatcher's answer, in all.
    #[arg(long, value_name = "MS", default_value_t = 10_000)]
    pub timeout_ms: u64,
    /// Print the answer as JSON.
    #[arg(long)]
    pub json: bool,
    /// The operator's session: --zenoh-config, --mode, --listen, --connect, --multicast.
    #[command(flatten)]
    pub mesh: MeshArgs,
}

/// Arguments of `capmesh jobs`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// What to do.
    #[command(subcommand)]
    pub what: What,
}

/// `capmesh jobs` subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum What {
    /// Every job, by id.
    List {
        /// Which dispatcher, as whom, over which mesh.
        #[command(flatten)]
        target: Target,
    },
    /// One job, with its history and offers.
    Show {
        /// The dispatcher's id of the job (as `submit` printed it).
        id: i64,
        /// Which dispatcher, as whom, over which mesh.
        #[command(flatten)]
        target: Target,
    },
    /// Cancel a job (queued, offered or running; a running team is not stopped).
    Cancel {
        /// The dispatcher's id of the job.
        id: i64,
        /// Why, for the job's history.
        #[arg(long, default_value = "by the operator")]
        reason: String,
        /// Which dispatcher, as whom, over which mesh.
        #[command(flatten)]
        target: Target,
    },
}

/// Runs `capmesh jobs`.
pub async fn run(args: Args) -> anyhow::Result<()> {
    let (request, target) = match &args.what {
        What::List { target } => (Request::List, target),
        What::Show { id, target } => (Request::Show { job: *id }, target),
        What::Cancel { id, reason, target } => (
            Request::Cancel {
                job: *id,
                reason: reason.clone(),
            },
            target,
        ),
    };
    let reply = ask(target, &request).await?;
    print!("{}", render(&reply, target.json)?);
    Ok(())
}

/// Opens a session as `target` says, asks the dispatcher `request`, and returns its
/// answer; a refusal is bad input ([`CliError::Input`]).
pub async fn ask(target: &Target, request: &Request) -> Result<Reply, CliError> {
    let keys = Keys::new(&target.fleet).map_err(|e| input(anyhow!("--fleet: {e}")))?;
    check_chunk(&target.dispatcher).map_err(|e| input(anyhow!("--dispatcher: {e}")))?;
    if let Some(operator) = &target.operator {
        check_chunk(operator).map_err(|e| input(anyhow!("--as: {e}")))?;
    }
    if target.timeout_ms == 0 {
        return Err(input(anyhow!("--timeout-ms: must be at least 1")));
    }
    if target.mesh.reaches_nothing() {
        return Err(input(anyhow!(
            "nothing to reach the dispatcher through: give --connect ENDPOINT (the \
             dispatcher's --listen endpoint, a robot's or a router's), --zenoh-config FILE \
             or --multicast"
        )));
    }
    let config = target.mesh.zenoh_config(DEFAULT_MODE).map_err(input)?;
    let operator = own_name(
        &config,
        "--as",
        target.operator.as_deref(),
        crate::local_fleet::OPERATOR,
    )?;
    let timeout = Duration::from_millis(target.timeout_ms);
    let started = tokio::time::Instant::now();
    let client = Client::open(config, keys, timeout).await.map_err(mesh)?;
    let left = timeout.saturating_sub(started.elapsed());
    let reply = client
        .ask_dispatcher(&target.dispatcher, &operator, request, left)
        .await
        .map_err(mesh);
    client.close(Duration::from_secs(2)).await;
    match reply? {
        Reply::Refused(why) => Err(input(anyhow!("the dispatcher refused: {why}"))),
        other => Ok(other),
    }
}

/// The answer for people, or as JSON.
pub fn render(reply: &Reply, json: bool) -> anyhow::Result<String> {
    if json {
        let text = match reply {
            Reply::Job(j) => serde_json::to_string(j)?,
            Reply::Jobs(js) => serde_json::to_string(js)?,
            Reply::Detail(d) => serde_json::to_string(d)?,
            Reply::Refused(why) => serde_json::to_string(&serde_json::json!({ "refused": why }))?,
        };
        return Ok(format!("{text}\n"));
    }
    Ok(match reply {
        Reply::Job(j) => format!("{}\n", line(j)),
        Reply::Jobs(js) if js.is_empty() => "no jobs\n".to_string(),
        Reply::Jobs(js) => {
            let mut out = format!(
                "{:>4}  {:<10} {:<9} {:>4} {:>8}  {:<6} reason\n",
                "id", "job", "state", "pri", "attempts", "robot"
            );
            for j in js {
                out.push_str(&format!(
                    "{:>4}  {:<10} {:<9} {:>4} {:>8}  {:<6} {}\n",
                    j.job,
                    j.spec_id,
                    j.state,
                    j.priority,
                    j.attempts,
                    j.robot.as_deref().unwrap_or("-"),
                    j.reason.as_deref().unwrap_or("-"),
                ));
            }
            out
        }
        Reply::Detail(d) => show(d),
        Reply::Refused(why) => format!("refused: {why}\n"),
    })
}

/// One job on one line: `job 3 (job2): running, attempt 1, S2 responsible (offer 5): why`.
pub fn line(j: &JobSummary) -> String {
    let mut out = format!(
        "job {} ({}): {}, attempt {}",
        j.job, j.spec_id, j.state, j.attempts
    );
    if let (Some(robot), Some(offer)) = (&j.robot, j.offer_id) {
        out.push_str(&format!(", {robot} responsible (offer {offer})"));
    }
    if let Some(reason) = &j.reason {
        out.push_str(&format!(": {reason}"));
    }
    out
}

fn show(d: &JobDetail) -> String {
    let j = &d.summary;
    let mut out = format!("{}\n", line(j));
    out.push_str(&format!("priority:  {}\n", j.priority));
    if let Some(deadline) = j.deadline_ms {
        out.push_str(&format!(
            "deadline:  {:+.1} s after submission\n",
            (deadline - j.created_ms) as f64 / 1e3
        ));
    }
    for h in &d.history {
        out.push_str(&format!(
            "history:   {:>+8.3} s  {} -> {}: {}\n",
            (h.at_ms - j.created_ms) as f64 / 1e3,
            h.from.as_deref().unwrap_or("-"),
            h.to,
            h.reason
        ));
    }
    for o in &d.offers {
        let ended = o.ended_ms.map_or("open".to_string(), |e| {
            format!("ended {:+.3} s", (e - j.created_ms) as f64 / 1e3)
        });
        out.push_str(&format!(
            "offer:     {} to {} at {:+.3} s, {ended}\n",
            o.offer_id,
            o.robot,
            (o.offered_ms - j.created_ms) as f64 / 1e3
        ));
    }
    out
}
