//! `capmesh bench`: benchmarks on the mesh, and of the physics stub alone, one module per
//! benchmark: `capmesh bench phase1` ([`phase1`]: Phase 1 on the mesh beside a raw zenoh
//! round), `capmesh bench physics` ([`physics`]: the physics stub's cost per step) and
//! `capmesh bench burst` ([`burst`]: bursts of offers and memory) and `capmesh bench router`
//! ([`router`]: what robots cost the zenohd they are clients of, beside bare clients). [`summary`] holds the
//! percentiles and the memory figures they share; [`echo`] the raw round phase 1 compares
//! against. The figures and findings are in `docs/benchmarks.md`.

use anyhow::Result;

pub mod agents;
pub mod burst;
pub mod echo;
pub mod phase1;
pub mod physics;
pub mod router;
pub mod summary;

/// Benchmarks on the mesh.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Phase 1 on a fleet of N in one process, beside a raw zenoh round over the same
    /// neighbours: p50/p99 in ms and the process's peak RSS.
    Phase1(phase1::Phase1Args),
    /// The physics stub alone: wall time per step with many robots driving at once on a
    /// large floor.
    Physics(physics::PhysicsArgs),
    /// Bursts of job offers on one fleet, again and again: every offer answered, no robot in
    /// two teams, and whether memory stays bounded.
    Burst(burst::BurstArgs),
    /// What N robots cost the one zenohd they are clients of (CPU s, wall s, peak RSS,
    /// declarations), beside N bare clients with one queryable and one token each.
    Router(router::RouterArgs),
}

/// Runs one benchmark.
pub async fn run(command: Command) -> Result<()> {
    match command {
        Command::Phase1(args) => phase1::run(args).await,
        Command::Physics(args) => physics::run(args),
        Command::Burst(args) => burst::run(args).await,
        Command::Router(args) => router::run(args).await,
    }
}
