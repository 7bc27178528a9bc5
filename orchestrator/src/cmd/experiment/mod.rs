//! `capmesh experiment`: experiments over many simulations, one module each.
//!
//! - `capmesh experiment efficiency` ([`efficiency`]): the paper's comparison of working
//!   modes (Sec. VII-C, Fig. 16);
//! - `capmesh experiment chain` ([`chain`]): Method 1's chained favor beside Methods 1 and 2,
//!   offline;
//! - `capmesh experiment throughput` ([`throughput`]): many jobs at once on a large floor.
//!
//! [`cells`] is what efficiency and throughput share: completion times grouped by job and
//! mode, the CSV of the runs and the chart.

use anyhow::Result;

pub mod cells;
pub mod chain;
pub mod efficiency;
pub mod throughput;

/// The experiments of `capmesh experiment`.
#[derive(clap::Subcommand)]
pub enum Experiment {
    /// Completion time of each job under each working mode that can do it (Fig. 16).
    Efficiency(efficiency::EfficiencyArgs),
    /// Method 1's chained favor (capmesh's extension) beside Method 1 and Method 2: jobs
    /// made feasible, team sizes, decision cost, offline on the paper's and random fleets.
    Chain(chain::ChainArgs),
    /// Many jobs at once on a large floor: jobs per simulated minute, completion time per
    /// mode, jobs not done by reason.
    Throughput(throughput::ThroughputArgs),
}

/// Runs `capmesh experiment ...`.
pub async fn run(experiment: Experiment) -> Result<()> {
    match experiment {
        Experiment::Efficiency(args) => efficiency::run(args).await,
        Experiment::Chain(args) => chain::run(args),
        Experiment::Throughput(args) => throughput::run(args).await,
    }
}
