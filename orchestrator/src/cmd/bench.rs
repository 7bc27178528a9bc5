//! `capmesh bench` (being written).
use anyhow::Result;
/// Benchmarks.
#[derive(clap::Subcommand)]
pub enum Command {}
/// Runs one.
pub async fn run(command: Command) -> Result<()> {
    match command {}
}
