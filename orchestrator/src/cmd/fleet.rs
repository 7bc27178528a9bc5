//! `capmesh fleet`: many robots in one process, every one a client of a router elsewhere
//! (`zenohd`), for a fleet larger than one robot per process allows, spread over hosts.
//!
//! ```text
//! capmesh fleet --robots N --connect ENDPOINT... [--hosts H --host I] [--scenario FILE]
//!               [--seed N] [--fleet NAME] [--open-concurrency K] [--json]
//! ```
//!
//! The floor of N robots is the one `capmesh experiment throughput` and `capmesh sim
//! --robots N` make (the scenario's robots, then more of the same models, `<id>-<k>`, placed
//! at random from `--seed`, each with its neighbourhood scope); this process runs the robots
//! whose index is I modulo H (`--hosts H --host I`, default 1 and 0: all of them), so H
//! processes on H hosts, each with the same N, seed and scenario, run one floor between them,
//! with neighbourhoods that cross hosts. No bodies: a job with a task is matched and
//! committed (Phase 1), then fails at its first action (nothing serves `act`).
//!
//! Once every robot is on the mesh it prints one line (with `--json`, one object): `robots`,
//! `sessions_open_s` (from the first session opening to the last robot declared),
//! `rss_mb` (this process's resident memory then) and `declarations_per_robot`: the zenoh
//! entities each of its robots declared, as the router counts them in its admin space
//! ([`crate::declarations`]; the robots its client sees within 10 s; `null` when the
//! router's admin space is off; `declarations` has them by kind). It runs until SIGINT or SIGTERM, then
//! stops every robot. Exit codes: 0 after a signal; 2 bad input; 1 the mesh failed.

use crate::cmd::{input, mesh};
use crate::declarations::{self, Declarations};
use crate::local_fleet::{Fleet, FleetOptions, Member, Mesh};
use crate::placement::{self, Layout};
use anyhow::anyhow;
use capmesh_agent::shutdown::Signals;
use capmesh_agent::spec::load_scenario;
use capmesh_protocol::keys::Keys;
use capmesh_protocol::RobotSpec;
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Arguments of `capmesh fleet`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Robots on the whole floor (all hosts together).
    #[arg(long, value_name = "N")]
    pub robots: usize,
    /// The router (repeatable): every robot is its client.
    #[arg(long, value_name = "ENDPOINT", required = true)]
    pub connect: Vec<String>,
    /// How many processes share the floor.
    #[arg(long, value_name = "H", default_value_t = 1)]
    pub hosts: usize,
    /// Which of them this is (0 to H-1): it runs the robots whose index is I modulo H.
    #[arg(long, value_name = "I", default_value_t = 0)]
    pub host: usize,
    /// Scenario file: the robots' models.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// Seed of the placement (the same on every host).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The fleet: `capmesh/<fleet>/...` in every key expression.
    #[arg(long, value_name = "NAME", default_value = "capmesh")]
    pub fleet: String,
    /// How many sessions open at once.
    #[arg(long, value_name = "K", default_value_t = 32)]
    pub open_concurrency: usize,
    /// Print the start-up figures as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// This process's resident set size in MB (Linux; 0 elsewhere).
pub fn rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// The floor of `robots` robots: `models`, then more of the same (`<id>-<k>`), placed at
/// random from `seed`, each with its neighbourhood scope.
pub fn floor(models: &[RobotSpec], robots: usize, seed: u64) -> Vec<Member> {
    let layout = Layout {
        seed,
        ..Layout::default()
    };
    placement::place(placement::fill(models, robots), &layout)
}

/// How long `capmesh fleet` waits for its client to see its robots' liveliness tokens before
/// it counts their declarations (a robot declares its token last, so a robot seen is one
/// whose every declaration the router has).
const COUNT_WAIT: Duration = Duration::from_secs(10);

/// The declarations of `fleet`'s robots that its client sees, as their router's admin space
/// counts them ([`crate::declarations`]); `None` when no admin space answers.
pub async fn declarations(fleet: &Fleet, wait: Duration) -> Option<Declarations> {
    let ids: BTreeSet<String> = fleet.robots().keys().cloned().collect();
    let _ = fleet.operator().wait_until_live(&ids, wait).await;
    let live = fleet.operator().live_robot_ids();
    let zids: Vec<String> = fleet
        .robots()
        .values()
        .filter(|r| live.contains(r.id()))
        .map(|r| r.session().zid().to_string())
        .collect();
    let tally = declarations::ask_routers(fleet.client(), Duration::from_secs(10)).await;
    declarations::of_robots(&tally, zids.iter().map(String::as_str))
}

/// Runs it until a signal.
pub async fn run(args: Args) -> anyhow::Result<()> {
    if args.robots == 0 {
        return Err(input(anyhow!("--robots: must be at least 1")).into());
    }
    if args.hosts == 0 || args.host >= args.hosts {
        return Err(input(anyhow!(
            "--host {} of --hosts {}: expected 0 <= host < hosts",
            args.host,
            args.hosts
        ))
        .into());
    }
    Keys::new(&args.fleet).map_err(|e| input(anyhow!("--fleet: {e}")))?;
    let scenario = load_scenario(&args.scenario).map_err(input)?;
    let members: Vec<_> = floor(&scenario.robots, args.robots, args.seed)
        .into_iter()
        .enumerate()
        .filter(|(i, _)| i % args.hosts == args.host)
        .map(|(_, m)| m)
        .collect();
    let count = members.len();
    let opts = FleetOptions {
        name: args.fleet.clone(),
        mesh: Mesh::Router(args.connect.clone()),
        open_concurrency: args.open_concurrency.max(1),
        wait_until_visible: false,
        ..FleetOptions::default()
    };
    let mut signals = Signals::new().map_err(|e| anyhow!("cannot install signal handlers: {e}"))?;
    let started = Instant::now();
    let fleet = tokio::select! {
        fleet = Fleet::start(members, &opts) => fleet
            .map_err(mesh)?,
        signal = signals.recv() => {
            eprintln!("capmesh fleet: {signal} before every robot was on the mesh");
            return Ok(());
        }
    };
    let open_s = started.elapsed().as_secs_f64();
    let rss = rss_mb();
    let counted = declarations(&fleet, COUNT_WAIT).await;
    if counted.is_none() {
        eprintln!(
            "capmesh fleet: declarations_per_robot: no router's admin space answered \
             (zenohd --cfg adminspace/enabled:true --adminspace-permissions r)"
        );
    }
    let per_robot = counted.as_ref().map(|d| d.per_robot);
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "robots": count,
                "sessions_open_s": (open_s * 100.0).round() / 100.0,
                "rss_mb": rss.round(),
                "host": args.host,
                "hosts": args.hosts,
                "declarations_per_robot": per_robot,
                "declarations": counted,
            })
        );
    } else {
        let declared = per_robot.map_or_else(
            || "declarations not counted".to_string(),
            |d| format!("{d} declarations per robot"),
        );
        println!(
            "capmesh fleet: {count} robots on the mesh in {open_s:.2} s, {rss:.0} MB \
             resident, {declared}"
        );
    }
    let signal = signals.recv().await;
    eprintln!("capmesh fleet: {signal}: stopping {count} robots");
    fleet.stop().await;
    Ok(())
}
