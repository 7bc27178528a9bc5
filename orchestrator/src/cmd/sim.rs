//! `capmesh sim` (being written).
use anyhow::Result;
/// Arguments.
#[derive(clap::Args)]
pub struct Args {}
/// Runs it.
pub async fn run(_args: Args) -> Result<()> {
    anyhow::bail!("not written yet")
}
