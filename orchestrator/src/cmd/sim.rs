//! `capmesh sim`: a whole fleet in one process on an embedded zenoh mesh (every robot its own
//! session), the physics stub on one more session, the scenario's jobs injected one after
//! the other and run to done (or failed), and a summary.

use crate::local_fleet::{FleetOptions, Mesh};
use crate::placement::{self, Layout};
use crate::simulation::{JobRun, SimOptions, Simulation};
use anyhow::{Context, Result};
use capmesh_agent::robot::Timing;
use capmesh_agent::spec::load_scenario;
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus};
use capmesh_viz::RerunTarget;
use capmesh_world::service::Clock;
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Arguments of `capmesh sim`.
#[derive(clap::Args)]
pub struct Args {
    /// Scenario file (fleet, jobs and injections).
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    scenario: PathBuf,
    /// Fill the floor with this many robots drawn from the scenario's (default: the
    /// scenario's robots).
    #[arg(long)]
    robots: Option<usize>,
    /// Seed of the placement.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Communication range: robots hear requests from the 3 x 3 cells of this size around
    /// them.
    #[arg(long, default_value_t = Layout::default().comm_range_units)]
    comm_range_units: f64,
    /// Peers connected directly instead of clients of an embedded router (small fleets).
    #[arg(long)]
    peers: bool,
    /// Every Method 1 job with capmesh's chained favor (its own extension, off by default;
    /// an injection can also say `chain = true`).
    #[arg(long)]
    chain: bool,
    /// The longest an agent gathers answers in one round.
    #[arg(long, default_value_t = Timing::default().round_timeout_ms)]
    round_timeout_ms: u64,
    /// Simulated seconds per wall second; 0 runs the physics as fast as it can.
    #[arg(long, default_value_t = 0.0)]
    time_scale: f64,
    /// Write the job records as JSON to this file (default: `records.json` in `--out`).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Where the summary, the records and the recording go.
    #[arg(long, default_value = "capmesh-out")]
    out: PathBuf,
    /// The rerun recording: `save=PATH`, `connect[=URL]` (a running viewer), `spawn` (start
    /// one), `web[=[HOST:]PORT]` (serve the web viewer from this process, print its URL, keep
    /// serving after the run until Ctrl-C, and save a copy to <--out>/sim.rrd) or `off`
    /// [default: save=<--out>/sim.rrd].
    #[arg(long)]
    rerun: Option<RerunTarget>,
    /// Mutual TLS and access control: a fleet CA and a certificate for every robot, the
    /// operator, the viewer, the world and the router in a temporary fleet directory
    /// (`capmesh certs`), every link `quic/`, every session enforcing the fleet's rules.
    #[arg(long)]
    secure: bool,
}

fn bar(len: u64, what: &str) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// Runs `capmesh sim`.
pub async fn run(args: Args) -> Result<()> {
    let scenario = load_scenario(&args.scenario)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("--out {}: cannot create", args.out.display()))?;
    let n = args.robots.unwrap_or(scenario.robots.len());
    if n == 0 {
        anyhow::bail!("--robots: a fleet needs at least one robot");
    }
    for inj in &scenario.injections {
        if n < scenario.robots.len()
            && !placement::fill(&scenario.robots, n)
                .iter()
                .any(|r| r.id == inj.agent)
        {
            anyhow::bail!(
                "--robots {n}: the injection target `{}` is not in a fleet that small",
                inj.agent
            );
        }
    }
    let layout = Layout {
        comm_range_units: args.comm_range_units,
        seed: args.seed,
        ..Layout::default()
    };
    let members = placement::place(placement::fill(&scenario.robots, n), &layout);
    let fleet_dir = if args.secure {
        let ids: Vec<String> = members.iter().map(|m| m.spec.id.clone()).collect();
        Some(crate::credentials::temporary(&scenario.name, &ids)?)
    } else {
        None
    };
    let options = FleetOptions {
        secure: fleet_dir.as_ref().map(|d| d.path().to_path_buf()),
        name: scenario.name.clone(),
        mesh: if args.peers {
            Mesh::Peers
        } else {
            Mesh::EmbeddedRouter
        },
        timing: Timing {
            round_timeout_ms: args.round_timeout_ms,
            ..Timing::default()
        },
        ..FleetOptions::default()
    };
    let opening = Instant::now();
    let side = placement::floor_side_units(n, &layout);
    eprintln!(
        "capmesh sim: {n} robot(s) on a {side:.0} x {side:.0} floor, comm range {} units, {}{}",
        layout.comm_range_units,
        if args.peers {
            "peer mesh"
        } else {
            "embedded router"
        },
        match &fleet_dir {
            Some(d) => format!(
                ", mTLS + access control (certificates in {})",
                d.path().display()
            ),
            None => String::new(),
        }
    );
    let opening_bar = bar(members.len() as u64, "sessions");
    let sim_opts = SimOptions {
        fleet: options,
        clock: Clock {
            time_scale: args.time_scale,
            ..Clock::default()
        },
        floor_side_units: side,
        seed: args.seed,
        ..SimOptions::default()
    };
    let sim =
        Simulation::start_with_progress(members, sim_opts, |n| opening_bar.inc(n as u64)).await?;
    opening_bar.finish_and_clear();
    let open_s = opening.elapsed().as_secs_f64();
    eprintln!(
        "{} robot session(s) open in {open_s:.2} s; another process attaches with \
         `capmesh viz --fleet {} --mode client{}`",
        sim.fleet().robots().len(),
        sim.fleet().keys().fleet(),
        sim.fleet()
            .endpoints()
            .iter()
            .map(|e| format!(" --connect {e}"))
            .collect::<String>()
    );
    let rerun = args
        .rerun
        .clone()
        .unwrap_or_else(|| RerunTarget::Save(args.out.join("sim.rrd")));
    // Served to the web viewer, the run is saved as well, where it is saved by default.
    let web_copy = args.out.join("sim.rrd");
    let sink = match rerun.open_recording("capmesh", None, Some(&web_copy)) {
        Ok(sink) => sink,
        Err(e) => {
            sim.stop().await;
            return Err(anyhow::anyhow!("--rerun {rerun}: {e}"));
        }
    };
    let (bridge, web) = match sink {
        None => (None, None),
        Some(sink) => match sim.attach_recording(sink.stream).await {
            Ok(b) => (Some(b), sink.web),
            Err(e) => {
                sim.stop().await;
                return Err(e);
            }
        },
    };
    if let Some(web) = &web {
        eprintln!(
            "rerun: web viewer at {} (a copy goes to {})",
            web.url(),
            web_copy.display()
        );
    }

    let progress = bar(scenario.injections.len() as u64, "jobs");
    let mut records = Vec::new();
    let mut failure = None;
    for inj in &scenario.injections {
        let job = scenario
            .job(&inj.job)
            .with_context(|| format!("injection of unknown job `{}`", inj.job))?;
        progress.set_message(format!("{} to {}", inj.job, inj.agent));
        let run = JobRun {
            job,
            agent: &inj.agent,
            method: inj.method,
            chain: inj.chain || args.chain,
            mode: inj.mode,
        };
        match sim.run_job(run).await {
            Ok(record) => records.push(record),
            Err(e) => {
                failure = Some(e);
                break;
            }
        }
        progress.inc(1);
        // Let the releases of the last job land before the next one.
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    progress.finish_and_clear();
    if let Some(bridge) = bridge {
        // Let the last publications reach the bridge before it closes the recording.
        tokio::time::sleep(Duration::from_millis(200)).await;
        let stats = bridge.stop().await;
        match &stats.finish_error {
            None => eprintln!(
                "rerun: {} message(s) logged to {rerun}",
                stats.logged_total()
            ),
            Some(e) => eprintln!("rerun: the recording did not finish cleanly: {e}"),
        }
    }
    sim.stop().await;
    if let Some(e) = failure {
        return Err(e);
    }
    write_outputs(&args, &records)?;
    if let Some(web) = web {
        // Registered before saying so, so that a signal sent on reading it is not missed.
        let mut stop = capmesh_agent::shutdown::Signals::new().context("registering Ctrl-C")?;
        eprintln!(
            "rerun: the run is over; its recording stays served at {} until Ctrl-C",
            web.url()
        );
        stop.recv().await;
    }
    Ok(())
}

/// Prints the summary and writes it, and the records, to `--out`.
fn write_outputs(args: &Args, records: &[JobRecord]) -> Result<()> {
    let table = summary(records);
    println!("{table}");
    let summary_path = args.out.join("summary.txt");
    std::fs::write(&summary_path, format!("{table}\n"))
        .with_context(|| format!("{}: cannot write", summary_path.display()))?;
    let json_path = args
        .json
        .clone()
        .unwrap_or_else(|| args.out.join("records.json"));
    let text = serde_json::to_string_pretty(records)?;
    std::fs::write(&json_path, text)
        .with_context(|| format!("{}: cannot write", json_path.display()))?;
    eprintln!(
        "summary in {}, records in {}",
        summary_path.display(),
        json_path.display()
    );
    Ok(())
}

/// The summary table.
pub fn summary(records: &[JobRecord]) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<7} {:<6} {:<8} {:<12} {:<18} {:>9} {:>12} {:<11} reason",
        "job", "agent", "method", "mode", "team", "phase1_ms", "completion_s", "status"
    );
    for r in records {
        let team = if r.stack.is_empty() {
            r.helpers.join("+")
        } else {
            r.stack.join("/")
        };
        let _ = writeln!(
            out,
            "{:<7} {:<6} {:<8} {:<12} {:<18} {:>9.2} {:>12} {:<11} {}",
            r.job,
            r.agent,
            r.method.to_string(),
            r.mode.map(|m| m.to_string()).unwrap_or_else(|| "-".into()),
            if team.is_empty() {
                "-".to_string()
            } else {
                team
            },
            r.phase1_ms,
            r.completion_s
                .map(|c| format!("{c:.1}"))
                .unwrap_or_else(|| "-".into()),
            r.status.to_string(),
            r.reason
                .iter()
                .chain(&r.history)
                .cloned()
                .collect::<Vec<_>>()
                .join("; ")
        );
    }
    let count = |status| records.iter().filter(|r| r.status == status).count();
    let _ = write!(
        out,
        "{} job(s): {} done, {} committed (no task), {} infeasible, {} failed",
        records.len(),
        count(JobStatus::Done),
        count(JobStatus::Committed),
        count(JobStatus::Infeasible),
        count(JobStatus::Failed)
    );
    out
}
