//! `capmesh bench phase1 --robots N` starts a fleet of N in this process (an embedded zenoh
//! router on loopback, one client session per robot, placed on a floor that grows with N so
//! that each robot hears the 3 x 3 cells around it), then repeats Phase 1: a job offered to
//! an agent, timed from the job received to the team committed (acceptances included, the
//! agent's own `phase1_ms`). In the same run, after each Phase 1 sample, it times a *raw*
//! round from the same agent's session over the same neighbours: one `get` on
//! `Keys::raw(scope)` per scope the agent asks, at once (all queryables, no consolidation),
//! that every robot whose own scope it is answers at once with its id, from a zenoh callback. That raw round is the floor
//! for one broadcast and one reply round on this machine; Phase 1 needs that round plus the
//! acceptances, so it cannot beat it and should not be far above it.
//!
//! Before every timed round the bench waits until every robot is idle again (helpers that
//! granted a favor are released asynchronously right after the commit, and the agent releases
//! its team once the zero-length work is done), then leaves the fleet a short gap.
//! The process's peak RSS is `VmHWM` from `/proc/self/status`.
//!
//! With `--secure` the same fleet is then started again on mutual TLS with the fleet's
//! access control (a temporary fleet directory, the embedded router enforcing the rules) and
//! the same samples are taken: what security costs, beside plain TCP in one run.
//!
//! To see where Phase 1's time goes, `--echo task` and `--echo task-put` make the raw echo
//! answer the way a robot answers a favor request (a tokio task per query; then a status-sized
//! put before the query is dropped), and `--watch-status` subscribes to every robot's status
//! as a viewer would. The figures and findings are in `docs/benchmarks.md`.

use super::agents::{agents, listeners};
use super::echo::{declare_echoes, raw_round, Echo};
use super::summary::{memory_mb, round3, summarize};
use crate::local_fleet::{Fleet, FleetOptions, Member};
use crate::placement::{self, Layout};
use anyhow::{anyhow, bail, Context, Result};
use capmesh_agent::robot::Scopes;
use capmesh_agent::spec;
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus, RobotState};
use capmesh_protocol::{wire, JobSpec, Message, Method};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::json;
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Arguments of `capmesh bench phase1`.
#[derive(clap::Args, Debug, Clone)]
pub struct Phase1Args {
    /// Scenario file: the robots the fleet is drawn from, and the job.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// Fleet size: the scenario's robots, then copies cycling through them.
    #[arg(long, default_value_t = 24)]
    pub robots: usize,
    /// passive (Method 1, strength levels) or active (Method 2, types).
    #[arg(long, default_value = "passive")]
    pub method: Method,
    /// Method 1 with capmesh's chained favor (its own extension, off by default).
    #[arg(long)]
    pub chain: bool,
    /// The job offered in every sample.
    #[arg(long, default_value = "job2")]
    pub job: String,
    /// Timed samples (each one Phase 1 and one raw round).
    #[arg(long, default_value_t = 200)]
    pub rounds: usize,
    /// Untimed samples first (routes and caches warm up).
    #[arg(long, default_value_t = 10)]
    pub warmup: usize,
    /// Seed of the placement and of the order in which agents are picked.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Pause after the fleet is idle again, before each timed round, in ms.
    #[arg(long, default_value_t = 5)]
    pub gap_ms: u64,
    /// How the raw echo answers: callback is the floor; task and task-put answer the way a
    /// robot's favor queryable does, to see where Phase 1's time goes.
    #[arg(long, value_enum, default_value = "callback")]
    pub echo: Echo,
    /// Subscribe to every robot's status on the fleet's client, as a viewer would (robots'
    /// status puts then have somewhere to go).
    #[arg(long)]
    pub watch_status: bool,
    /// Then attach the rerun bridge (one more session listening to every status,
    /// decision, event and team graph, saving to `--bridge-rrd`) and take the same samples
    /// again: Phase 1 with and without the bridge, in one run.
    #[arg(long)]
    pub bridge: bool,
    /// Where the bridge's recording goes [default: a file in the system's temp directory,
    /// removed at the end].
    #[arg(long, value_name = "PATH")]
    pub bridge_rrd: Option<PathBuf>,
    /// Then start the same fleet again on mutual TLS with the fleet's access control
    /// (certificates in a temporary fleet directory, as `capmesh sim --secure`) and take
    /// the same samples: Phase 1 on plain TCP and on mTLS + ACL, in one run.
    #[arg(long)]
    pub secure: bool,
    /// Print one JSON object instead of a table (and no progress bar).
    #[arg(long)]
    pub json: bool,
}

/// The longest the bench waits for the fleet to be idle again before a round.
const SETTLE_LIMIT: Duration = Duration::from_secs(5);

/// Waits until no robot is held, seeking help, an agent or busy; false if that took longer
/// than [`SETTLE_LIMIT`]. Then pauses `gap`.
async fn settle(fleet: &Fleet, gap: Duration) -> bool {
    let started = Instant::now();
    let settled = loop {
        let idle = fleet
            .robots()
            .values()
            .all(|r| matches!(r.state(), RobotState::Idle | RobotState::LowBattery));
        if idle {
            break true;
        }
        if started.elapsed() > SETTLE_LIMIT {
            break false;
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    };
    tokio::time::sleep(gap).await;
    settled
}

/// What every sample of a run shares.
struct RoundPlan<'a> {
    agents: &'a [String],
    neighbours: &'a BTreeMap<String, usize>,
    job: &'a JobSpec,
    args: &'a Phase1Args,
}

/// `args.warmup` untimed samples (then `warmed()`), then `args.rounds` timed ones: each a
/// Phase 1 and a raw round from the same agent.
async fn rounds(
    fleet: &Fleet,
    plan: &RoundPlan<'_>,
    bar: &ProgressBar,
    mut warmed: impl FnMut(),
) -> Result<Samples> {
    let RoundPlan {
        agents,
        neighbours,
        job,
        args,
    } = *plan;
    let gap = Duration::from_millis(args.gap_ms);
    let mut s = Samples::default();
    for i in 0..args.warmup + args.rounds {
        let timed = i >= args.warmup;
        if i == args.warmup {
            warmed();
            bar.set_message("");
        }
        let agent = &agents[i % agents.len()];
        let expected = neighbours[agent];

        s.unsettled += usize::from(!settle(fleet, gap).await);
        let sent = Instant::now();
        let outcome = fleet.offer_with(job, agent, args.method, args.chain).await;
        let offer_ms = sent.elapsed().as_secs_f64() * 1e3;

        s.unsettled += usize::from(!settle(fleet, gap).await);
        let robot = fleet
            .robot(agent)
            .with_context(|| format!("robot {agent} is not running"))?;
        let keys: Vec<String> = (robot.scopes().ask.iter())
            .map(|scope| fleet.keys().raw(scope))
            .collect();
        let raw = raw_round(robot.session(), &keys, agent).await;

        if !timed {
            bar.inc(1);
            continue;
        }
        match outcome {
            Ok(JobRecord {
                status: JobStatus::Committed,
                phase1_ms,
                mode,
                responsive,
                rounds,
                helpers,
                ..
            }) => {
                s.phase1.push(phase1_ms);
                s.offer.push(offer_ms);
                s.responsive.push(responsive);
                s.retried += usize::from(rounds > 1);
                let mode = mode.map_or_else(|| "none".to_string(), |m| m.to_string());
                *s.modes.entry(mode).or_default() += 1;
                *s.team_sizes.entry(helpers.len() + 1).or_default() += 1;
            }
            Ok(record) => s.failures.push(format!(
                "{agent}: {:?} after {:.1} ms: {}",
                record.status,
                record.phase1_ms,
                record.reason.unwrap_or_default()
            )),
            Err(e) => s.failures.push(format!("{agent}: {e:#}")),
        }
        match raw {
            Ok((ms, answered)) => {
                s.raw.push(ms);
                s.raw_answered.push(answered);
                s.raw_short += usize::from(answered < expected);
            }
            Err(e) => s.failures.push(format!("{agent} raw: {e:#}")),
        }
        s.neighbours.push(expected);
        if s.phase1.len() % 10 == 1 {
            let p = summarize(&s.phase1);
            let r = summarize(&s.raw);
            bar.set_message(format!(
                "phase1 p50 {:.2} ms, raw p50 {:.2} ms",
                p.p50, r.p50
            ));
        }
        bar.inc(1);
    }
    Ok(s)
}

/// The samples taken with the rerun bridge attached.
struct Bridged {
    samples: Samples,
    logged: u64,
    rrd_bytes: Option<u64>,
}

impl Bridged {
    fn json(&self) -> serde_json::Value {
        json!({
            "phase1": summarize(&self.samples.phase1).json(),
            "raw": summarize(&self.samples.raw).json(),
            "samples": self.samples.phase1.len(),
            "failures": self.samples.failures.len(),
            "logged": self.logged,
            "rrd_bytes": self.rrd_bytes,
        })
    }
}

/// Attaches the rerun bridge to the fleet and takes the samples again.
async fn with_bridge(
    fleet: &Fleet,
    agents: &[String],
    neighbours: &BTreeMap<String, usize>,
    job: &JobSpec,
    args: &Phase1Args,
    bar: &ProgressBar,
) -> Result<Bridged> {
    let temporary = args.bridge_rrd.is_none();
    let path = args.bridge_rrd.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("capmesh-bench-bridge-{}.rrd", std::process::id()))
    });
    let rec = capmesh_viz::RerunTarget::Save(path.clone())
        .recording("capmesh_bench")
        .map_err(|e| anyhow!("bridge recording {}: {e}", path.display()))?
        .context("a save target opens a recording")?;
    let logger = capmesh_viz::Logger::new(rec).context("bridge recording")?;
    let session = fleet.open_session().await.context("bridge session")?;
    let bridge = capmesh_viz::Bridge::start(session, fleet.keys().clone(), logger)
        .await
        .context("viewer bridge")?;
    // Let the bridge's subscriptions reach the router before the first sample.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let plan = RoundPlan {
        agents,
        neighbours,
        job,
        args,
    };
    let samples = rounds(fleet, &plan, bar, || {}).await;
    let stats = bridge.stop().await;
    let rrd_bytes = std::fs::metadata(&path).ok().map(|m| m.len());
    if temporary {
        let _ = std::fs::remove_file(&path);
    }
    Ok(Bridged {
        samples: samples?,
        logged: stats.logged_total(),
        rrd_bytes,
    })
}

/// The samples taken on a fleet with mutual TLS and access control.
struct Secured {
    samples: Samples,
    open_s: f64,
}

impl Secured {
    fn json(&self) -> serde_json::Value {
        json!({
            "phase1": summarize(&self.samples.phase1).json(),
            "offer": summarize(&self.samples.offer).json(),
            "raw": summarize(&self.samples.raw).json(),
            "samples": self.samples.phase1.len(),
            "failures": self.samples.failures.len(),
            "failure_examples": self.samples.failures.iter().take(5).collect::<Vec<_>>(),
            "raw_short_rounds": self.samples.raw_short,
            "open_s": round3(self.open_s),
        })
    }
}

/// Starts `members` again on mTLS + ACL (a temporary fleet directory) and takes the samples
/// (warm-up included) on it.
async fn with_security(
    members: &[Member],
    agents: &[String],
    neighbours: &BTreeMap<String, usize>,
    job: &JobSpec,
    args: &Phase1Args,
    bar: &ProgressBar,
) -> Result<Secured> {
    let ids: Vec<String> = members.iter().map(|m| m.spec.id.clone()).collect();
    let name = FleetOptions::default().name;
    let dir = crate::credentials::temporary(&name, &ids)?;
    let opened = Instant::now();
    let fleet = Fleet::start(
        members.to_vec(),
        &FleetOptions {
            secure: Some(dir.path().to_path_buf()),
            ..FleetOptions::default()
        },
    )
    .await
    .context("the secure fleet")?;
    let open_s = opened.elapsed().as_secs_f64();
    let echoes = declare_echoes(&fleet, args.echo).await?;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let plan = RoundPlan {
        agents,
        neighbours,
        job,
        args,
    };
    let samples = rounds(&fleet, &plan, bar, || {}).await;
    drop(echoes);
    fleet.stop().await;
    Ok(Secured {
        samples: samples?,
        open_s,
    })
}

/// Counters summed over the fleet.
fn fleet_counters(fleet: &Fleet) -> (u64, u64, u64, u64) {
    fleet.robots().values().fold((0, 0, 0, 0), |acc, r| {
        let s = r.stats();
        let dropped: u64 = s.dropped.values().sum();
        (
            acc.0 + s.helped,
            acc.1 + s.declined,
            acc.2 + s.forwarded,
            acc.3 + dropped,
        )
    })
}

#[derive(Default)]
struct Samples {
    phase1: Vec<f64>,
    offer: Vec<f64>,
    raw: Vec<f64>,
    raw_answered: Vec<usize>,
    neighbours: Vec<usize>,
    responsive: Vec<u32>,
    modes: BTreeMap<String, usize>,
    /// Committed teams by size (the agent and its helpers, every one accepted).
    team_sizes: BTreeMap<usize, usize>,
    failures: Vec<String>,
    retried: usize,
    raw_short: usize,
    unsettled: usize,
}

fn load(path: &Path) -> Result<spec::Scenario> {
    Ok(spec::load_scenario(path)?)
}

fn progress(len: u64, hidden: bool) -> ProgressBar {
    if hidden || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    if let Ok(style) =
        ProgressStyle::with_template("{prefix} [{bar:32}] {pos}/{len} {msg} ({elapsed})")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// Runs `capmesh bench phase1`.
pub async fn run(args: Phase1Args) -> Result<()> {
    if args.robots == 0 {
        bail!("--robots: a fleet needs at least one robot");
    }
    if args.rounds == 0 {
        bail!("--rounds: at least one sample");
    }
    let scenario = load(&args.scenario)?;
    let job = scenario.job(&args.job).cloned().with_context(|| {
        format!(
            "--job: no job `{}` in {} (jobs: {})",
            args.job,
            args.scenario.display(),
            scenario
                .jobs
                .iter()
                .map(|j| j.id.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )
    })?;
    let robots = placement::fill(&scenario.robots, args.robots);
    if robots.len() < args.robots {
        bail!(
            "{}: no robots to fill a fleet with",
            args.scenario.display()
        );
    }
    let layout = Layout {
        seed: args.seed,
        ..Layout::default()
    };
    let members = placement::place(robots, &layout);
    let agents = agents(&members, &job, args.method, args.chain, args.seed);
    if agents.is_empty() {
        bail!(
            "no robot of the fleet can take {}, alone or with its neighbourhood; pick another \
             --job or --method",
            job.id
        );
    }
    let scopes: BTreeMap<String, Scopes> = members
        .iter()
        .map(|m| (m.spec.id.clone(), m.scopes.clone()))
        .collect();
    let neighbours: BTreeMap<String, usize> = agents
        .iter()
        .map(|a| (a.clone(), listeners(&members, &scopes[a], a)))
        .collect();

    let bar = progress((args.warmup + args.rounds) as u64, args.json);
    bar.set_prefix(format!("phase1 {} robots", args.robots));
    bar.set_message("opening the fleet");
    let opened = Instant::now();
    let fleet = Fleet::start(members.clone(), &FleetOptions::default()).await?;
    let open_s = opened.elapsed().as_secs_f64();
    let echoes = declare_echoes(&fleet, args.echo).await?;
    // Let the echoes' declarations reach the router before the first raw round.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let (rss_open, _) = memory_mb();
    // Jobs whose record comes back `Done` with more rounds than it was committed with ran a
    // helper-replacement round after the commit (outside `phase1_ms`, but on the fleet).
    let statuses = Arc::new(AtomicUsize::new(0));
    let _statuses = if args.watch_status {
        let statuses = statuses.clone();
        Some(
            fleet
                .client()
                .declare_subscriber(fleet.keys().all_telemetry())
                .callback(move |sample| {
                    if let Ok(Message::Status(_)) = wire::decode(&sample.payload().to_bytes()) {
                        statuses.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .await
                .map_err(|e| anyhow!("cannot watch the statuses: {e}"))?,
        )
    } else {
        None
    };
    let replaced = Arc::new(AtomicUsize::new(0));
    let _done = {
        let replaced = replaced.clone();
        fleet
            .client()
            .declare_subscriber(fleet.keys().all_decisions())
            .callback(move |sample| {
                if let Ok(Message::JobRecord(r)) = wire::decode(&sample.payload().to_bytes()) {
                    if r.status != JobStatus::Committed && r.rounds > 1 {
                        replaced.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
            .await
            .map_err(|e| anyhow!("cannot watch the decisions: {e}"))?
    };

    let mut counters_start = fleet_counters(&fleet);
    let bench_started = Instant::now();
    let s = rounds(
        &fleet,
        &RoundPlan {
            agents: &agents,
            neighbours: &neighbours,
            job: &job,
            args: &args,
        },
        &bar,
        || {
            counters_start = fleet_counters(&fleet);
            replaced.store(0, Ordering::Relaxed);
            statuses.store(0, Ordering::Relaxed);
        },
    )
    .await?;
    let bench_s = bench_started.elapsed().as_secs_f64();
    // The counters and the replacement rounds are those of the samples without the bridge.
    let counters_end = fleet_counters(&fleet);
    let replaced = replaced.load(Ordering::Relaxed);
    let bridged = if args.bridge {
        bar.set_position(0);
        bar.set_prefix(format!("phase1 {} robots, with the bridge", args.robots));
        Some(with_bridge(&fleet, &agents, &neighbours, &job, &args, &bar).await?)
    } else {
        None
    };
    let statuses = statuses.load(Ordering::Relaxed) as f64 / args.rounds as f64;
    bar.finish_and_clear();
    let (peak_rss, rss_end) = memory_mb();
    drop(echoes);
    let stopping = Instant::now();
    fleet.stop().await;
    let stop_s = stopping.elapsed().as_secs_f64();
    let secured = if args.secure {
        bar.set_position(0);
        bar.set_prefix(format!("phase1 {} robots, mTLS + ACL", args.robots));
        let s = with_security(&members, &agents, &neighbours, &job, &args, &bar).await?;
        bar.finish_and_clear();
        Some(s)
    } else {
        None
    };

    let phase1 = summarize(&s.phase1);
    let offer = summarize(&s.offer);
    let raw = summarize(&s.raw);
    let mean = |v: &[usize]| v.iter().sum::<usize>() as f64 / v.len().max(1) as f64;
    let nb_mean = mean(&s.neighbours);
    let nb_min = s.neighbours.iter().copied().min().unwrap_or(0);
    let nb_max = s.neighbours.iter().copied().max().unwrap_or(0);
    let answered_mean = mean(&s.raw_answered);
    let responsive_mean =
        s.responsive.iter().map(|&r| r as f64).sum::<f64>() / s.responsive.len().max(1) as f64;
    let per_round = |a: u64, b: u64| (b - a) as f64 / args.rounds as f64;
    let helped = per_round(counters_start.0, counters_end.0);
    let declined = per_round(counters_start.1, counters_end.1);
    let forwarded = per_round(counters_start.2, counters_end.2);
    let dropped = counters_end.3 - counters_start.3;
    let ratio = if raw.p50 > 0.0 {
        phase1.p50 / raw.p50
    } else {
        f64::NAN
    };

    if args.json {
        let out = json!({
            "robots": args.robots,
            "method": args.method.to_string(),
            "chain": args.chain,
            "job": job.id,
            "scenario": args.scenario.display().to_string(),
            "seed": args.seed,
            "samples": s.phase1.len(),
            "warmup": args.warmup,
            "gap_ms": args.gap_ms,
            "echo": args.echo.name(),
            "watch_status": args.watch_status,
            "statuses_per_round": args.watch_status.then_some(round3(statuses)),
            "agents": agents.len(),
            "phase1": phase1.json(),
            "offer": offer.json(),
            "raw": raw.json(),
            "phase1_over_raw_p50": round3(ratio),
            "neighbours": { "mean": round3(nb_mean), "min": nb_min, "max": nb_max },
            "raw_answered_mean": round3(answered_mean),
            "raw_short_rounds": s.raw_short,
            "responsive_mean": round3(responsive_mean),
            "per_round": {
                "helped": round3(helped),
                "declined": round3(declined),
                "forwarded": round3(forwarded),
            },
            "modes": s.modes,
            "team_sizes": s.team_sizes.iter().map(|(k, v)| (k.to_string(), *v)).collect::<BTreeMap<_, _>>(),
            "failures": s.failures.len(),
            "failure_examples": s.failures.iter().take(5).collect::<Vec<_>>(),
            "retried": s.retried,
            "replacement_rounds_after_commit": replaced,
            "unsettled": s.unsettled,
            "dropped": dropped,
            "open_s": round3(open_s),
            "bench_s": round3(bench_s),
            "stop_s": round3(stop_s),
            "rss_open_mb": rss_open.map(round3),
            "rss_end_mb": rss_end.map(round3),
            "peak_rss_mb": peak_rss.map(round3),
            "bridge": bridged.as_ref().map(Bridged::json),
            "secure": secured.as_ref().map(Secured::json),
        });
        println!("{out}");
        return Ok(());
    }

    println!(
        "phase1 on {} robots: {} ({}), {} samples after {} warm-up, {}, seed {}",
        args.robots,
        job.id,
        args.method,
        args.rounds,
        args.warmup,
        args.scenario.display(),
        args.seed
    );
    println!(
        "fleet open in {open_s:.2} s; {} agent(s) that can do {} alone, taken in turn; \
         {nb_mean:.1} neighbours per round (min {nb_min}, max {nb_max})",
        agents.len(),
        job.id
    );
    println!();
    println!(
        "{:<8} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "ms", "p50", "p99", "mean", "min", "max"
    );
    for (name, sm, what) in [
        (
            "phase1",
            phase1,
            "job received to team committed (the agent's clock)",
        ),
        (
            "offer",
            offer,
            "offer sent to record received (the client's clock)",
        ),
        (
            "raw",
            raw,
            match args.echo {
                Echo::Callback => "one get on the agent's scope, every echo in (callback)",
                Echo::Task => "one get on the agent's scope, every echo in (task)",
                Echo::TaskPut => "one get on the agent's scope, every echo in (task-put)",
            },
        ),
    ] {
        println!(
            "{name:<8} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2}  {what}",
            sm.p50, sm.p99, sm.mean, sm.min, sm.max
        );
    }
    println!();
    println!("phase1 / raw at p50: {ratio:.2}x");
    if let Some(b) = &bridged {
        let p = summarize(&b.samples.phase1);
        let r = summarize(&b.samples.raw);
        println!();
        println!(
            "with the rerun bridge attached ({} samples, {} message(s) logged, {} of recording):",
            b.samples.phase1.len(),
            b.logged,
            b.rrd_bytes.map_or_else(
                || "n/a".to_string(),
                |n| format!("{:.1} kB", n as f64 / 1e3)
            )
        );
        println!(
            "{:<8} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "ms", "p50", "p99", "mean", "min", "max"
        );
        for (name, sm) in [("phase1", p), ("raw", r)] {
            println!(
                "{name:<8} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2}",
                sm.p50, sm.p99, sm.mean, sm.min, sm.max
            );
        }
        println!(
            "phase1 p50 with / without the bridge: {:.2}x; p99: {:.2}x; failures {}",
            p.p50 / phase1.p50,
            p.p99 / phase1.p99,
            b.samples.failures.len()
        );
    }
    if let Some(sec) = &secured {
        let p = summarize(&sec.samples.phase1);
        let o = summarize(&sec.samples.offer);
        let r = summarize(&sec.samples.raw);
        println!();
        println!(
            "the same fleet on mTLS + access control (opened in {:.2} s; {} samples):",
            sec.open_s,
            sec.samples.phase1.len()
        );
        println!(
            "{:<8} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "ms", "p50", "p99", "mean", "min", "max"
        );
        for (name, sm) in [("phase1", p), ("offer", o), ("raw", r)] {
            println!(
                "{name:<8} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2}",
                sm.p50, sm.p99, sm.mean, sm.min, sm.max
            );
        }
        println!(
            "phase1 p50 secure / plain: {:.2}x; p99: {:.2}x; raw p50: {:.2}x; failures {}; \
             raw rounds short of a neighbour {}",
            p.p50 / phase1.p50,
            p.p99 / phase1.p99,
            r.p50 / raw.p50,
            sec.samples.failures.len(),
            sec.samples.raw_short
        );
        for f in sec.samples.failures.iter().take(5) {
            println!("  {f}");
        }
    }
    let modes: Vec<String> = s
        .modes
        .iter()
        .map(|(m, n)| format!("{m} {n}"))
        .chain(
            s.team_sizes
                .iter()
                .map(|(k, n)| format!("teams of {k}: {n}")),
        )
        .collect();
    println!(
        "committed: {} ({}); failures {}; more than one round {}; replacement rounds after \
         the commit {replaced}; raw rounds short of a neighbour {}; fleet not idle in time {}",
        s.phase1.len(),
        modes.join(", "),
        s.failures.len(),
        s.retried,
        s.raw_short,
        s.unsettled
    );
    for f in s.failures.iter().take(5) {
        println!("  {f}");
    }
    println!(
        "per round: {responsive_mean:.1} helpers answered with help (raw echoes: \
         {answered_mean:.1}); fleet-wide {helped:.1} helped, {declined:.1} declined, \
         {forwarded:.1} forwarded; {dropped} message(s) dropped"
    );
    if args.watch_status {
        println!("status publications received by the watching client: {statuses:.1} per sample");
    }
    let mb = |v: Option<f64>| v.map_or_else(|| "n/a".to_string(), |v| format!("{v:.1} MB"));
    println!(
        "peak RSS {} (VmHWM; {} after the fleet opened, {} at the end); \
         {bench_s:.1} s of rounds, fleet stopped in {stop_s:.2} s",
        mb(peak_rss),
        mb(rss_open),
        mb(rss_end)
    );
    Ok(())
}
