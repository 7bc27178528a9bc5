//! `capmesh`: the fleet's command line. This file only parses it and dispatches to
//! [`capmesh_orchestrator::cmd`], one module per subcommand:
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
//! - `capmesh dispatch`: the dispatcher, a durable job queue on the mesh that offers jobs
//!   to robots and follows them; `capmesh submit` and `capmesh jobs list|show|cancel` ask it;
//! - `capmesh fleet`: many robots in one process, clients of a router elsewhere;
//! - `capmesh viz`: a running mesh streamed to rerun;
//! - `capmesh experiment efficiency`: completion time per working mode (Fig. 16);
//! - `capmesh experiment throughput`: many jobs at once on a large floor;
//! - `capmesh bench phase1`: Phase 1 on the mesh against a raw zenoh round;
//! - `capmesh bench physics`: the physics stub's cost per step with many robots driving;
//! - `capmesh bench router`: what N robots cost the zenohd they are clients of, beside N
//!   bare clients (router CPU, wall time, RSS, declarations per robot);
//! - `capmesh certs`: a fleet's CA, certificates and zenoh configurations (mTLS, ACL);
//! - `capmesh provision`: one robot's bundle for its Pi's `/etc/capmesh` (robot file, zenoh
//!   file, its certificate and key).
//!
//! Exit codes, each error printed to stderr as `error: ...`:
//! - **0** on success (an infeasible job is a decision, not an error; so is a robot's
//!   `infeasible` or `failed` outcome in `capmesh inject`);
//! - **1** when `capmesh inject` gets no outcome from the mesh: the session cannot open, the
//!   robot is not seen within `--timeout-ms`, or it does not answer the offer
//!   ([`CliError::Mesh`]); when `capmesh alive` does not see every robot named; and when
//!   `capmesh world`'s or `capmesh fleet`'s mesh fails;
//! - **2** on bad input (unreadable or invalid files, unknown ids, bad arguments, a zenoh
//!   configuration or endpoint zenoh refuses), with a message naming the file or flag and the
//!   field, and on every other error.

use anyhow::{Context, Result};
use capmesh_orchestrator::cmd::{
    self, alive, bench, cases, certs, dispatch, experiment, fleet, inject, jobs, matching,
    provision, sim, soak, submit, viz, world, CliError,
};
use clap::{Parser, Subcommand};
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
    Match(matching::Args),
    /// Run the paper's reference cases and compare with the paper's outcomes.
    Cases(cases::Args),
    /// Simulate a fleet on an embedded zenoh mesh and inject the scenario's jobs.
    Sim(sim::Args),
    /// Run the physics stub as its own process: the bodies of robots that run elsewhere.
    World(world::Args),
    /// Send a job into a running mesh and report its outcome.
    Inject(inject::Args),
    /// List the robots on a mesh, or wait until the ones named are all there.
    Alive(alive::Args),
    /// Run the dispatcher: a durable job queue on the mesh, offering jobs to robots.
    Dispatch(dispatch::Args),
    /// Queue a job with the dispatcher.
    Submit(submit::Args),
    /// The dispatcher's jobs: list, show one, cancel one.
    Jobs(jobs::Args),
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
        Command::Match(args) => matching::run(args),
        Command::Cases(args) => cases::run(args),
        Command::Sim(args) => on_runtime(sim::run(args)),
        Command::World(args) => on_runtime(world::run(args)),
        Command::Inject(args) => on_runtime(inject::run(args)),
        Command::Alive(args) => on_runtime(alive::run(args)),
        Command::Dispatch(args) => on_runtime(dispatch::run(args)),
        Command::Submit(args) => on_runtime(submit::run(args)),
        Command::Jobs(args) => on_runtime(jobs::run(args)),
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
            let code = e
                .downcast_ref::<CliError>()
                .map_or(cmd::EXIT_BAD_INPUT, CliError::exit_code);
            ExitCode::from(code)
        }
    }
}
