//! `capmesh`: the fleet's command line.
//!
//! - `capmesh match`: one Phase 1 decision offline, by the code a robot runs on the mesh;
//! - `capmesh cases`: every reference case of the paper, the paper's outcome beside capmesh's;
//! - `capmesh sim`: a whole fleet on an embedded zenoh mesh and the physics stub, the
//!   scenario's jobs run to done, recorded for rerun;
//! - `capmesh world`: the physics stub as its own process, holding the bodies of robots that
//!   run elsewhere (`capmesh-agent` processes, on this host or others);
//! - `capmesh inject`: one job into a running mesh (with `--site`, laid out in that world and
//!   run to done);
//! - `capmesh alive`: which robots are on a mesh, waiting until the ones named are;
//! - `capmesh fleet`: many robots in one process, clients of a router elsewhere;
//! - `capmesh viz`: a running mesh streamed to rerun;
//! - `capmesh experiment efficiency`: completion time per working mode (Fig. 16);
//! - `capmesh experiment throughput`: many jobs at once on a large floor;
//! - `capmesh bench phase1`: Phase 1 on the mesh against a raw zenoh round;
//! - `capmesh bench physics`: the physics stub's cost per step with many robots driving;
//! - `capmesh certs`: a fleet's CA, certificates and zenoh configurations (mTLS, ACL);
//! - `capmesh provision`: one robot's bundle for its Pi's `/etc/capmesh` (robot file, zenoh
//!   file, its certificate and key).
//!
//! Exit codes, each error printed to stderr as `error: ...`:
//! - **0** on success (an infeasible job is a decision, not an error; so is a robot's
//!   `infeasible` or `failed` outcome in `capmesh inject`);
//! - **1** when `capmesh inject` gets no outcome from the mesh: the session cannot open, the
//!   robot is not seen within `--timeout-ms`, or it does not answer the offer
//!   ([`inject::InjectError::Mesh`]); when `capmesh alive` does not see every robot named;
//!   and when `capmesh world`'s mesh fails ([`world::WorldCmdError::Mesh`]);
//! - **2** on bad input (unreadable or invalid files, unknown ids, bad arguments, a zenoh
//!   configuration or endpoint zenoh refuses), with a message naming the file or flag and the
//!   field, and on every other error.

use anyhow::{Context, Result};
use capmesh_agent::spec::{self, Scenario};
use capmesh_core::{decide, passive, DecideOptions, Method};
use capmesh_orchestrator::cmd::{
    alive, bench, certs, experiment, fleet, inject, provision, sim, soak, viz, world,
};
use capmesh_orchestrator::{cases, report, select_neighbours};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "capmesh",
    version,
    about = "Capability matching for heterogeneous robot fleets"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Decide one job offline: the agent, its idle neighbours, the working mode and team.
    Match(MatchArgs),
    /// Run the paper's reference cases and compare with the paper's outcomes.
    Cases(CasesArgs),
    /// Simulate a fleet on an embedded zenoh mesh and inject the scenario's jobs.
    Sim(sim::Args),
    /// Run the physics stub as its own process: the bodies of robots that run elsewhere.
    World(world::Args),
    /// Send a job into a running mesh and report its outcome.
    Inject(inject::Args),
    /// List the robots on a mesh, or wait until the ones named are all there.
    Alive(alive::Args),
    /// Run many robots in this process as clients of a router (zenohd) elsewhere.
    Fleet(fleet::Args),
    /// The fleet under faults (kills, packet loss, a partition, a router restart) for a
    /// bounded time, and the invariants checked from what the robots publish.
    Soak(soak::Args),
    /// Stream a running mesh (a simulation elsewhere, or robots on Pis) to rerun.
    Viz(viz::Args),
    /// Experiments over many simulations.
    #[command(subcommand)]
    Experiment(experiment::Experiment),
    /// Benchmarks on the mesh.
    #[command(subcommand)]
    Bench(bench::Command),
    /// Write a fleet's CA, certificates and zenoh configurations (mutual TLS, access control).
    Certs(certs::Args),
    /// One robot's provisioning bundle: what its Pi needs in /etc/capmesh, as a .tar.gz.
    Provision(provision::Args),
}

#[derive(clap::Args)]
struct MatchArgs {
    /// Scenario file (fleet and jobs).
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    scenario: PathBuf,
    /// Job id.
    #[arg(long)]
    job: String,
    /// The robot that receives the job.
    #[arg(long)]
    agent: String,
    /// passive (Method 1, strength levels) or active (Method 2, types).
    #[arg(long, default_value = "passive")]
    method: Method,
    /// The agent's neighbours, comma-separated (`''` for none); default: every other robot.
    #[arg(long, value_delimiter = ',')]
    neighbours: Option<Vec<String>>,
    /// Override a robot's battery, `ID=PCT` (repeatable); below 30% a robot is not idle.
    #[arg(long, value_parser = parse_battery)]
    battery: Vec<(String, f64)>,
    /// Largest team Method 2's assembly search (and Method 1's chained favor) builds, agent
    /// included.
    #[arg(long, default_value_t = DecideOptions::default().max_team_size)]
    max_team_size: usize,
    /// Method 1 with capmesh's chained favor (its own extension, off by default): a
    /// neighbour that covers part of C_req grants it and asks for the rest, so teams of three
    /// or more form.
    #[arg(long)]
    chain: bool,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct CasesArgs {
    /// Scenario file (fleet and jobs).
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    scenario: PathBuf,
    /// Reference cases.
    #[arg(long, default_value = "orchestrator/scenarios/paper-cases.toml")]
    cases: PathBuf,
    /// Print the markdown report (docs/paper-cases.md).
    #[arg(long)]
    markdown: bool,
}

fn parse_battery(s: &str) -> Result<(String, f64), String> {
    let (id, pct) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected ID=PCT"))?;
    let pct: f64 = pct
        .parse()
        .map_err(|_| format!("`{s}`: battery `{pct}` is not a number"))?;
    if !(0.0..=100.0).contains(&pct) {
        return Err(format!("`{s}`: battery must be within 0..=100"));
    }
    Ok((id.to_string(), pct))
}

fn load(path: &std::path::Path) -> Result<Scenario> {
    Ok(spec::load_scenario(path)?)
}

fn run_match(args: MatchArgs) -> Result<()> {
    let scenario = load(&args.scenario)?;
    let mut robots = scenario.robots.clone();
    for (id, pct) in &args.battery {
        let robot = robots
            .iter_mut()
            .find(|r| &r.id == id)
            .with_context(|| format!("--battery: unknown robot `{id}`"))?;
        robot.battery_pct = *pct;
    }
    let job = scenario
        .require_job(&args.job, &args.scenario)
        .map_err(|e| anyhow::anyhow!("--job: {e}"))?;
    let agent = robots
        .iter()
        .find(|r| r.id == args.agent)
        .with_context(|| {
            format!(
                "--agent: no robot `{}` in {}",
                args.agent,
                args.scenario.display()
            )
        })?;
    let named: Option<Vec<String>> = args
        .neighbours
        .map(|ids| ids.into_iter().filter(|id| !id.is_empty()).collect());
    let neighbours = select_neighbours(&robots, agent, named.as_deref())
        .map_err(|e| anyhow::anyhow!("--{e}"))?;
    let options = DecideOptions {
        max_team_size: args.max_team_size.max(1),
        chain: args.chain,
        ..DecideOptions::default()
    };
    let decision = decide(args.method, agent, &neighbours, job, &options);
    if args.json {
        println!("{}", report::json(&decision));
    } else {
        let domains: Vec<_> = passive::job_matrix(job)
            .structure()
            .rows()
            .iter()
            .map(|&(d, _)| d)
            .collect();
        print!("{}", report::table(&decision, &domains));
    }
    Ok(())
}

fn run_cases(args: CasesArgs) -> Result<()> {
    let scenario = load(&args.scenario)?;
    let file = cases::load(&args.cases)?;
    let mut rows = Vec::new();
    for case in file.cases {
        let d = cases::run(&scenario, &case)?;
        rows.push((case, d));
    }
    if args.markdown {
        print!(
            "{}",
            cases::markdown(
                &args.scenario.display().to_string(),
                &args.cases.display().to_string(),
                &rows
            )
        );
        return Ok(());
    }
    let mut disagree = 0;
    for (case, d) in &rows {
        let status = match (case.expect.check(d), case.agrees) {
            (Err(_), _) => "CHANGED",
            (Ok(()), Some(true)) => "agrees",
            (Ok(()), None) => "n/a",
            (Ok(()), Some(false)) => {
                disagree += 1;
                "differs"
            }
        };
        println!(
            "{:<8} {:<22} {:<7} paper: {}\n{:<39} capmesh: {}",
            status,
            case.id,
            if case.chain {
                format!("{}+chain", case.method)
            } else {
                case.method.to_string()
            },
            case.paper,
            "",
            cases::summary(d)
        );
    }
    let agree = rows.iter().filter(|(c, _)| c.agrees == Some(true)).count();
    let changed = rows
        .iter()
        .filter(|(c, d)| c.expect.check(d).is_err())
        .count();
    println!(
        "\n{} case(s): {agree} agree with the paper, {disagree} differ (see docs/paper-cases.md), \
         {changed} no longer decide as the case file expects",
        rows.len()
    );
    if changed > 0 {
        anyhow::bail!("{changed} case(s) changed outcome: update the case file or fix the code");
    }
    Ok(())
}

/// The mesh commands run on a multi-threaded tokio runtime.
fn on_runtime<T, F: std::future::Future<Output = Result<T>>>(f: F) -> Result<T> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?
        .block_on(f)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Zenoh warns on every link of a secure fleet of what is meant (see the constant).
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(
            capmesh_mesh::secure::log_directives(std::env::var("RUST_LOG").ok().as_deref(), "warn"),
        ))
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Match(args) => run_match(args),
        Command::Cases(args) => run_cases(args),
        Command::Sim(args) => on_runtime(sim::run(args)),
        Command::World(args) => on_runtime(world::run(args)),
        Command::Inject(args) => on_runtime(inject::run(args)),
        Command::Alive(args) => on_runtime(alive::run(args)),
        Command::Fleet(args) => on_runtime(fleet::run(args)),
        Command::Viz(args) => on_runtime(viz::run(args)),
        Command::Soak(args) => match on_runtime(soak::run(args)) {
            Ok(0) => Ok(()),
            Ok(code) => return ExitCode::from(code),
            Err(e) => Err(e),
        },
        Command::Experiment(e) => on_runtime(experiment::run(e)),
        Command::Bench(command) => on_runtime(bench::run(command)),
        Command::Certs(args) => certs::run(args),
        Command::Provision(args) => provision::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            let code = match (
                e.downcast_ref::<inject::InjectError>(),
                e.downcast_ref::<world::WorldCmdError>(),
            ) {
                (Some(e), _) => e.exit_code(),
                (None, Some(e)) => e.exit_code(),
                (None, None) => inject::EXIT_BAD_INPUT,
            };
            ExitCode::from(code)
        }
    }
}
