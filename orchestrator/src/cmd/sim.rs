//! `capmesh sim`: a whole fleet in one process on an embedded zenoh mesh (every robot its own
//! session), the scenario's jobs injected one after the other, and a summary.

use crate::fleet::{Fleet, FleetOptions, Mesh};
use crate::placement::{self, Layout};
use anyhow::{Context, Result};
use capmesh_agent::robot::Timing;
use capmesh_agent::spec::load_scenario;
use capmesh_protocol::messages::robot_to_observer::{JobStatus, PhaseOneRecord};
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
    /// The longest an agent gathers answers in one round.
    #[arg(long, default_value_t = Timing::default().round_timeout_ms)]
    round_timeout_ms: u64,
    /// Write one JSON record per job to this file.
    #[arg(long)]
    json: Option<PathBuf>,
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
    let options = FleetOptions {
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
    eprintln!(
        "capmesh sim: {n} robot(s) on a {:.0} x {:.0} floor, comm range {} units, {}",
        placement::floor_side_units(n, &layout),
        placement::floor_side_units(n, &layout),
        layout.comm_range_units,
        if args.peers {
            "peer mesh"
        } else {
            "embedded router"
        }
    );
    let opening_bar = bar(members.len() as u64, "sessions");
    let fleet =
        Fleet::start_with_progress(members, &options, |n| opening_bar.inc(n as u64)).await?;
    opening_bar.finish_and_clear();
    let open_s = opening.elapsed().as_secs_f64();
    eprintln!(
        "{} robot session(s) open in {open_s:.2} s",
        fleet.robots().len()
    );

    let progress = bar(scenario.injections.len() as u64, "jobs");
    let mut records = Vec::new();
    for inj in &scenario.injections {
        let job = scenario
            .job(&inj.job)
            .with_context(|| format!("injection of unknown job `{}`", inj.job))?;
        let record = fleet.offer(job, &inj.agent, inj.method).await?;
        records.push(record);
        progress.inc(1);
        // Let the releases of the last round land before the next job.
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    progress.finish_and_clear();
    fleet.stop().await;

    println!("{}", summary(&records));
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&records)?;
        std::fs::write(path, text).with_context(|| format!("{}: cannot write", path.display()))?;
        eprintln!("records written to {}", path.display());
    }
    Ok(())
}

/// The summary table.
pub fn summary(records: &[PhaseOneRecord]) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<7} {:<6} {:<8} {:<12} {:<18} {:>9} {:<11} reason",
        "job", "agent", "method", "mode", "team", "phase1_ms", "status"
    );
    for r in records {
        let team = if r.stack.is_empty() {
            r.members.join("+")
        } else {
            r.stack.join("/")
        };
        let _ = writeln!(
            out,
            "{:<7} {:<6} {:<8} {:<12} {:<18} {:>9.2} {:<11} {}",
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
            format!("{:?}", r.status).to_lowercase(),
            r.reason.as_deref().unwrap_or("")
        );
    }
    let committed = records
        .iter()
        .filter(|r| r.status == JobStatus::Committed)
        .count();
    let _ = write!(
        out,
        "{} job(s): {committed} committed, {} not",
        records.len(),
        records.len() - committed
    );
    out
}
