//! `capmesh soak`: the fleet under faults for a bounded time, and the invariants that must
//! hold, checked from what the robots publish (issue 12's Jepsen-style check).
//!
//! ```text
//! capmesh soak [--duration-s S] [--job-every-ms MS] [--kill-every-s S] [--loss-pct 0,2,5]
//!              [--partition-s S] [--no-router-restart] [--seed N] [--json] [--out DIR]
//! ```
//!
//! What runs, all on this machine's loopback:
//! - a **router**: a zenoh session in router mode inside this process, on a free port; it
//!   is closed and opened again on the same port once (a router restart);
//! - `capmesh world` as its own process (the bodies), a client of the router;
//! - every robot of the scenario as its own `capmesh-agent` process, a client of the router,
//!   on two *hosts*: host A runs as root, host B (every third robot) as uid
//!   [`HOST_B_UID`], so that packet filters can tell their traffic apart;
//! - the **injector**: a job every `--job-every-ms`, cycling through the scenario's
//!   injections, each laid out in the world and offered to its robot when that robot is idle
//!   (or after [`QUEUE_WAIT`], whatever it is doing), then followed to its final record
//!   ([`crate::follow`]: a lost agent's job is taken over or re-offered);
//! - the **faults**: a SIGKILL every `--kill-every-s` (helpers and agents in turn, chosen
//!   from their published status; a killed robot is started again after
//!   [`RESTART_AFTER`], a new process that rejoins idle); packet loss on every link to the
//!   router, one level per equal part of the run (`iptables -m statistic` on `lo`); host B cut
//!   off for `--partition-s` (every packet its processes send dropped) and healed; the router
//!   restart. Packet filters need root and `iptables`: without them the soak runs without
//!   loss and partition and says so (`"filters": false`).
//!
//! The invariants are computed by an observer session from the robots' own `status` and
//! `decision` streams and from their logs, not from what the injector intended:
//! - **lost**: offered jobs with no final record (`done`, `failed` or `infeasible`) from any
//!   robot, nor one made by the injector's follow (which names why); must be 0;
//! - **done twice**: offers that two robots both report `done` (a subcontracting agent's
//!   relay of its helper's record is one outcome); must be 0;
//! - **double booked**: a robot whose status shows it in a team, then in another agent's
//!   team without leaving the first in between, or a robot in the `committed` teams of two
//!   unfinished jobs of different agents at once (a member whose liveliness token goes is
//!   no longer counted in its team); must be 0;
//! - **panics**: `panicked at` in any process's log; must be 0;
//! - every failed job has a reason.
//!
//! Exit code 0 when the invariants hold, 1 when one does not (the summary says which), 2 on
//! bad input. Every rule and process it made is removed on exit, also on Ctrl-C.

mod hosts;
mod observer;

use hosts::{open_client, open_router, reopen_router, set_mode, Filters, Procs};
use observer::{Observer, Seen};

use anyhow::{anyhow, bail, Context, Result};
use capmesh_agent::spec;
use capmesh_client::{AnyLiveRobot, Client, FollowOptions, Records};
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::Message;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The uid host B's robots run as.
pub const HOST_B_UID: u32 = 60_001;

/// How long the injector waits for a job's robot to be idle before offering anyway.
pub const QUEUE_WAIT: Duration = Duration::from_secs(10);

/// How long after a kill the robot is started again.
pub const RESTART_AFTER: Duration = Duration::from_secs(5);

/// How long the router stays down when it restarts.
pub const ROUTER_DOWN: Duration = Duration::from_secs(2);

/// How long, after the last job was offered, the soak waits for final records.
pub const DRAIN: Duration = Duration::from_secs(120);

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scenario file: the robots (each `deploy/robots/<id>.toml` is written from it) and the
    /// injections cycled through.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// How long jobs are offered and faults made; then the soak waits up to 120 s for
    /// the last final records.
    #[arg(long, value_name = "S", default_value_t = 150)]
    pub duration_s: u64,
    /// A job is offered this often.
    #[arg(long, value_name = "MS", default_value_t = 5000)]
    pub job_every_ms: u64,
    /// A robot is killed (SIGKILL) this often; 0: never.
    #[arg(long, value_name = "S", default_value_t = 20)]
    pub kill_every_s: u64,
    /// Packet loss levels on every link to the router, in percent, one per equal part of
    /// the run.
    #[arg(
        long,
        value_name = "PCT,...",
        value_delimiter = ',',
        default_value = "0,2,5"
    )]
    pub loss_pct: Vec<f64>,
    /// Host B is cut off this long, from 40% of the run; 0: no partition.
    #[arg(long, value_name = "S", default_value_t = 20)]
    pub partition_s: u64,
    /// Do not restart the router (at 70% of the run).
    #[arg(long)]
    pub no_router_restart: bool,
    /// Simulated seconds per wall second in the world (jobs must last long enough to be hit
    /// by faults).
    #[arg(long, default_value_t = 4.0)]
    pub time_scale: f64,
    /// Seed of the placement, of the kills and of the loss.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The robot binary (default: `capmesh-agent` beside this program).
    #[arg(long, value_name = "FILE")]
    pub agent_bin: Option<PathBuf>,
    /// Where the processes' logs go (default: a temporary directory, removed at the end).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// What the soak found.
#[derive(Debug, Default, Serialize)]
pub struct Summary {
    /// Robots (processes) in the fleet.
    pub robots: usize,
    /// Seconds the soak ran, in all.
    pub wall_s: f64,
    /// Jobs offered.
    pub jobs_injected: usize,
    /// Jobs with exactly one final record (from a robot, or the injector's follow).
    pub jobs_final: usize,
    /// Final records by status.
    pub done: usize,
    /// Jobs failed, by reason (shortened).
    pub failed_by_reason: BTreeMap<String, usize>,
    /// Jobs found infeasible.
    pub infeasible: usize,
    /// Jobs whose final record the injector made (no robot gave one: the agent was lost and
    /// nobody took the job over, or no record came in time).
    pub final_by_injector: usize,
    /// Jobs with no final record at all.
    pub lost: usize,
    /// Jobs done by two robots (each says `done`).
    pub done_twice: usize,
    /// Double bookings seen, and what they were.
    pub double_booked: usize,
    /// The first few double bookings.
    pub double_booked_examples: Vec<String>,
    /// Failed jobs without a reason.
    pub failed_without_reason: usize,
    /// `panicked at` lines in the processes' logs.
    pub panics: usize,
    /// SIGKILLs sent.
    pub kills: usize,
    /// Robots killed while they were a helper, and while they were an agent.
    pub kills_of_helpers: usize,
    /// Robots killed while they were an agent.
    pub kills_of_agents: usize,
    /// The loss levels applied, percent.
    pub loss_pct: Vec<f64>,
    /// Host cut off and healed.
    pub partitions: usize,
    /// Router restarts.
    pub router_restarts: usize,
    /// Whether packet filters could be used (root and iptables).
    pub filters: bool,
    /// Seconds from an offer to its final record: median.
    pub p50_final_s: Option<f64>,
    /// ... and 99th percentile.
    pub p99_final_s: Option<f64>,
    /// Jobs done per loss level.
    pub done_by_loss_pct: BTreeMap<String, usize>,
}

impl Summary {
    /// Whether every invariant holds.
    pub fn holds(&self) -> bool {
        self.lost == 0
            && self.done_twice == 0
            && self.double_booked == 0
            && self.panics == 0
            && self.failed_without_reason == 0
            && self.jobs_final == self.jobs_injected
    }
}

/// Runs the soak.
pub async fn run(args: Args) -> Result<u8> {
    if args.duration_s == 0 || args.job_every_ms == 0 {
        bail!("--duration-s and --job-every-ms must be more than 0");
    }
    if let Some(p) = args.loss_pct.iter().find(|p| !(0.0..=50.0).contains(*p)) {
        bail!("--loss-pct: {p} is not a percentage between 0 and 50");
    }
    if args.loss_pct.is_empty() {
        bail!("--loss-pct: at least one level");
    }
    if !(args.time_scale > 0.0 && args.time_scale <= 1000.0) {
        bail!("--time-scale: {} is not in (0, 1000]", args.time_scale);
    }
    let scenario = spec::load_scenario(&args.scenario)
        .map_err(|e| anyhow!("{}: {e}", args.scenario.display()))?;
    let agent_bin = match &args.agent_bin {
        Some(p) => p.clone(),
        None => std::env::current_exe()
            .context("finding this program")?
            .with_file_name("capmesh-agent"),
    };
    if !agent_bin.exists() {
        bail!(
            "{}: no robot binary (build it: cargo build -p capmesh-agent; or --agent-bin)",
            agent_bin.display()
        );
    }
    let started = Instant::now();
    let work = tempfile::Builder::new()
        .prefix("capmesh-soak-")
        .tempdir()
        .context("a temporary directory")?;
    let dir = match &args.out {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("{}", d.display()))?;
            d.clone()
        }
        None => work.path().to_path_buf(),
    };
    // Host B's processes run as another uid: they need a binary and files they may read.
    let share = work.path().join("share");
    std::fs::create_dir_all(&share)?;
    let bin = share.join("capmesh-agent");
    std::fs::copy(&agent_bin, &bin).with_context(|| format!("copying {}", agent_bin.display()))?;
    for (path, mode) in [
        (work.path(), 0o755),
        (share.as_path(), 0o755),
        (&bin, 0o755),
    ] {
        set_mode(path, mode)?;
    }
    let fleet = format!("soak{}", std::process::id());
    let keys = Keys::new(&fleet).map_err(|e| anyhow!("{e}"))?;
    let port = capmesh_mesh::free_local_port().context("a free port")?;
    let router_at = format!("tcp/127.0.0.1:{port}");
    let filters = Filters::new(port, &dir);
    let mut router = Some(open_router(&router_at).await?);
    let mut procs = Procs::new(dir.clone());
    procs.spawn_world(&args, &fleet, &router_at)?;
    let mut robot_files = BTreeMap::new();
    for (k, r) in scenario.robots.iter().enumerate() {
        let file = share.join(format!("{}.toml", r.id));
        let text = robot_toml(&args.scenario, &r.id)?;
        std::fs::write(&file, text)?;
        set_mode(&file, 0o644)?;
        let host_b = k % 3 == 2;
        robot_files.insert(r.id.clone(), (file, host_b));
    }
    for (id, (file, host_b)) in &robot_files {
        procs.spawn_robot(&bin, id, file, *host_b, &fleet, &router_at)?;
    }
    let client = Client::new(open_client(&router_at).await?, keys.clone()).await?;
    let observer = Observer::start(client.session(), &keys).await?;
    let ids: BTreeSet<String> = robot_files.keys().cloned().collect();
    client
        .wait_until_live(&ids, Duration::from_secs(60))
        .await?;
    tracing::info!(robots = ids.len(), "soak: every robot is on the mesh");

    let mut summary = Summary {
        robots: ids.len(),
        filters: filters.usable,
        ..Summary::default()
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(args.seed);
    let duration = Duration::from_secs(args.duration_s);
    let t0 = Instant::now();
    let phase = duration / args.loss_pct.len() as u32;
    let partition_at = duration.mul_f64(0.4);
    let restart_at = duration.mul_f64(0.7);
    let mut partition: Option<Instant> = None;
    let mut restarted = args.no_router_restart;
    let mut level = usize::MAX;
    let mut next_job = t0;
    let mut next_kill = t0 + Duration::from_secs(args.kill_every_s.max(1));
    let mut kill_helper = true;
    let mut restarts: Vec<(Instant, String)> = Vec::new();
    let mut jobs = tokio::task::JoinSet::new();
    let mut offered: Vec<Offered> = Vec::new();
    let injections = scenario.injections.clone();
    let mut next_injection = 0usize;
    let mut offer_seq: u64 = 1;
    let mut stop = capmesh_agent::shutdown::Signals::new().context("registering Ctrl-C")?;
    loop {
        let now = Instant::now();
        let elapsed = now - t0;
        if elapsed >= duration {
            break;
        }
        // Loss level of this part of the run.
        let want =
            ((elapsed.as_secs_f64() / phase.as_secs_f64()) as usize).min(args.loss_pct.len() - 1);
        if want != level {
            level = want;
            let pct = args.loss_pct[level];
            if filters.usable {
                filters.set_loss(pct)?;
                summary.loss_pct.push(pct);
            } else if pct == 0.0 {
                summary.loss_pct.push(0.0);
            }
            tracing::info!(loss_pct = pct, "soak: loss level");
        }
        // The partition of host B.
        if args.partition_s > 0 && filters.usable {
            match partition {
                None if elapsed >= partition_at => {
                    filters.cut_uid(HOST_B_UID, true)?;
                    partition = Some(now);
                    tracing::info!("soak: host B cut off");
                }
                Some(at) if at.elapsed() >= Duration::from_secs(args.partition_s) => {
                    filters.cut_uid(HOST_B_UID, false)?;
                    summary.partitions += 1;
                    partition = Some(now + Duration::from_secs(u64::MAX / 4));
                    tracing::info!("soak: host B healed");
                }
                _ => {}
            }
        }
        // The router restart.
        if !restarted && elapsed >= restart_at {
            restarted = true;
            if let Some(r) = router.take() {
                let _ = tokio::time::timeout(Duration::from_secs(5), r.close()).await;
            }
            tokio::time::sleep(ROUTER_DOWN).await;
            router = Some(reopen_router(&router_at).await?);
            summary.router_restarts += 1;
            tracing::info!("soak: router restarted");
        }
        // Kills, and restarts of the killed.
        if args.kill_every_s > 0 && now >= next_kill {
            next_kill = now + Duration::from_secs(args.kill_every_s);
            let statuses = observer.statuses();
            let pick = pick_victim(&statuses, kill_helper, &procs, &mut rng);
            if let Some((id, was_agent)) = pick {
                if procs.kill_robot(&id) {
                    summary.kills += 1;
                    if was_agent {
                        summary.kills_of_agents += 1;
                    } else {
                        summary.kills_of_helpers += 1;
                    }
                    observer.killed(&id);
                    restarts.push((now + RESTART_AFTER, id));
                    tracing::info!(robot = %restarts.last().map(|r| r.1.as_str()).unwrap_or(""), agent = was_agent, "soak: killed");
                }
                kill_helper = !kill_helper;
            }
        }
        restarts.retain(|(at, id)| {
            if now >= *at {
                let (file, host_b) = &robot_files[id];
                if let Err(e) = procs.spawn_robot(&bin, id, file, *host_b, &fleet, &router_at) {
                    tracing::warn!(robot = %id, "soak: restart failed: {e:#}");
                }
                false
            } else {
                true
            }
        });
        // The next job.
        if now >= next_job && !injections.is_empty() {
            next_job = now + Duration::from_millis(args.job_every_ms);
            let inj = injections[next_injection % injections.len()].clone();
            next_injection += 1;
            let Some(job) = scenario.jobs.iter().find(|j| j.id == inj.job).cloned() else {
                bail!(
                    "{}: injection of unknown job `{}`",
                    args.scenario.display(),
                    inj.job
                );
            };
            let offer_id = (u64::from(std::process::id()) << 32) | offer_seq;
            offer_seq += 1;
            offered.push(Offered {
                offer_id,
                job: job.id.clone(),
                level,
            });
            let (client, observer) = (client.clone(), observer.clone());
            jobs.spawn(async move {
                let t = Instant::now();
                let r = one_job(&client, &observer, job, inj, offer_id).await;
                (offer_id, t.elapsed(), r)
            });
        }
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_millis(200)) => {}
            Some(done) = jobs.join_next(), if !jobs.is_empty() => {
                if let Ok(done) = done {
                    observer.injector_final(done);
                }
            }
            s = stop.recv() => {
                tracing::warn!("soak: {s}: stopping");
                break;
            }
        }
    }
    // Heal, then wait for the last final records.
    if filters.usable {
        let _ = filters.cut_uid(HOST_B_UID, false);
        let _ = filters.set_loss(0.0);
    }
    for (_, id) in std::mem::take(&mut restarts) {
        let (file, host_b) = &robot_files[&id];
        let _ = procs.spawn_robot(&bin, &id, file, *host_b, &fleet, &router_at);
    }
    let drain_until = tokio::time::Instant::now() + DRAIN;
    while !jobs.is_empty() {
        match tokio::time::timeout_at(drain_until, jobs.join_next()).await {
            Ok(Some(Ok(done))) => observer.injector_final(done),
            Ok(Some(Err(_))) => {}
            Ok(None) => break,
            Err(_) => {
                jobs.abort_all();
                break;
            }
        }
    }
    // Records still in flight.
    tokio::time::sleep(Duration::from_secs(2)).await;
    procs.terminate_all();
    client.close(Duration::from_secs(5)).await;
    if let Some(r) = router.take() {
        let _ = tokio::time::timeout(Duration::from_secs(5), r.close()).await;
    }
    drop(filters);
    observer.summarise(&offered, &args.loss_pct, &mut summary);
    if let Err(e) = observer.write_records(&dir.join("records.json")) {
        tracing::warn!("soak: records.json: {e:#}");
    }
    summary.panics = procs.panics();
    summary.wall_s = (started.elapsed().as_secs_f64() * 10.0).round() / 10.0;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_summary(&summary);
    }
    if args.out.is_none() && !summary.holds() {
        // Keep the logs of a failed soak.
        let kept = work.keep();
        eprintln!("soak: the logs are kept in {}", kept.display());
    }
    Ok(if summary.holds() { 0 } else { 1 })
}

/// One offered job, as the injector knows it.
pub(super) struct Offered {
    offer_id: u64,
    job: String,
    /// Index of the loss level it was offered at.
    level: usize,
}

/// What the injector's follow ended with.
pub(super) type InjectorFinal = (u64, Duration, Result<JobRecord>);

/// Lays out the job's site, waits (bounded) for its robot to be idle, offers it and follows
/// it to its final record; clears the site.
async fn one_job(
    client: &Client,
    observer: &Observer,
    job: capmesh_protocol::JobSpec,
    inj: spec::Injection,
    offer_id: u64,
) -> Result<JobRecord> {
    let queued_until = Instant::now() + QUEUE_WAIT;
    while Instant::now() < queued_until && !observer.is_idle(&inj.agent) {
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    let laid = client
        .lay_site(&job, &inj.agent, Duration::from_secs(20))
        .await?;
    let site = laid.site.ok_or_else(|| {
        anyhow!(
            "the world refused the site: {}",
            laid.error.unwrap_or_default()
        )
    })?;
    let records = client.subscribe_records().await?;
    let mut offer = JobOffer::new(offer_id, job.clone(), inj.method);
    offer.chain = inj.chain;
    offer.mode = inj.mode;
    offer.site = Some(site);
    observer.offered(offer_id);
    let first = match client
        .offer(&inj.agent, &offer, Duration::from_secs(30))
        .await
    {
        Ok(r) => Ok(r),
        // The reply may be what was lost: a record of the offer says the robot has it.
        Err(e) => match next_record(&records, offer_id, UNANSWERED_GRACE).await {
            Some(r) => Ok(r),
            None => Ok(unanswered(&offer, &inj.agent, &e.to_string())),
        },
    };
    let result = match first {
        Ok(r) if r.status == JobStatus::Committed => {
            let opts = FollowOptions {
                job_timeout: Duration::from_secs(240),
                ..FollowOptions::default()
            };
            client
                .follow(
                    &records,
                    &offer,
                    r,
                    &opts,
                    &AnyLiveRobot,
                    std::future::pending(),
                )
                .await
                .map(|f| f.record)
                .map_err(anyhow::Error::from)
        }
        other => other,
    };
    client
        .clear_site(&laid.prefix, Duration::from_secs(2))
        .await;
    result
}

/// How long after an unanswered offer the injector still waits for a record of it.
pub const UNANSWERED_GRACE: Duration = Duration::from_secs(10);

/// The next record of `offer_id` on `records`, within `within`.
async fn next_record(records: &Records, offer_id: u64, within: Duration) -> Option<JobRecord> {
    let deadline = tokio::time::Instant::now() + within;
    loop {
        let sample = tokio::time::timeout_at(deadline, records.recv_async())
            .await
            .ok()?
            .ok()?;
        if let Ok(Message::JobRecord(r)) =
            capmesh_protocol::wire::decode(&sample.payload().to_bytes())
        {
            if r.offer_id == offer_id {
                return Some(r);
            }
        }
    }
}

/// The injector's final record of an offer no robot answered: failed, with why.
fn unanswered(offer: &JobOffer, agent: &str, why: &str) -> JobRecord {
    let reason = format!("the offer to {agent} was not answered: {why}");
    let mut r = JobRecord::failed_offer(offer, agent);
    r.reason = Some(reason.clone());
    r.history.push(reason);
    r
}

/// A helper (or an agent) to kill, from the published statuses, among the running robots.
fn pick_victim(
    statuses: &BTreeMap<String, Seen>,
    helper: bool,
    procs: &Procs,
    rng: &mut rand::rngs::StdRng,
) -> Option<(String, bool)> {
    let running = |id: &String| procs.robot_running(id);
    let agents: Vec<&String> = statuses
        .iter()
        .filter(|(id, s)| running(id) && s.team_of.as_deref() == Some(id.as_str()))
        .map(|(id, _)| id)
        .collect();
    let helpers: Vec<&String> = statuses
        .iter()
        .filter(|(id, s)| running(id) && s.team_of.as_ref().is_some_and(|a| a != *id))
        .map(|(id, _)| id)
        .collect();
    let (first, second) = if helper {
        ((&helpers, false), (&agents, true))
    } else {
        ((&agents, true), (&helpers, false))
    };
    for (pool, is_agent) in [first, second] {
        if !pool.is_empty() {
            let id = pool[rng.random_range(0..pool.len())].clone();
            return Some((id, is_agent));
        }
    }
    None
}

/// The robot's TOML as `capmesh-agent --robot` loads it: `deploy/robots/<id>.toml` beside the
/// scenario's repository when there is one, else an error naming it.
fn robot_toml(scenario: &Path, id: &str) -> Result<String> {
    let root = scenario
        .ancestors()
        .find(|p| p.join("deploy/robots").is_dir())
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let file = root.join(format!("deploy/robots/{id}.toml"));
    std::fs::read_to_string(&file).with_context(|| {
        format!(
            "{}: the robot file of `{id}` (one per robot of the scenario)",
            file.display()
        )
    })
}

fn print_summary(s: &Summary) {
    println!(
        "soak: {} robots, {:.0} s: {} jobs offered, {} with one final record ({} done, {} infeasible, {} failed; {} made by the injector), {} lost, {} done twice, {} double booked, {} panics",
        s.robots,
        s.wall_s,
        s.jobs_injected,
        s.jobs_final,
        s.done,
        s.infeasible,
        s.failed_by_reason.values().sum::<usize>(),
        s.final_by_injector,
        s.lost,
        s.done_twice,
        s.double_booked,
        s.panics
    );
    println!(
        "faults: {} kills ({} helpers, {} agents), loss {:?} %, {} partition(s), {} router restart(s){}",
        s.kills,
        s.kills_of_helpers,
        s.kills_of_agents,
        s.loss_pct,
        s.partitions,
        s.router_restarts,
        if s.filters { "" } else { " (no packet filters: not root or no iptables)" }
    );
    for (why, n) in &s.failed_by_reason {
        println!("  failed x{n}: {why}");
    }
    for d in &s.double_booked_examples {
        println!("  double booked: {d}");
    }
    println!(
        "time to a final record: p50 {:?} s, p99 {:?} s; {}",
        s.p50_final_s,
        s.p99_final_s,
        if s.holds() {
            "the invariants hold"
        } else {
            "AN INVARIANT DOES NOT HOLD"
        }
    );
}
