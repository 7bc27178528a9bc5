//! `capmesh match`: one Phase 1 decision offline, by the code a robot runs on the mesh: the
//! agent, its idle neighbours, the working mode and the team, as a table or as JSON.
//!
//! ```text
//! capmesh match --job ID --agent ROBOT [--scenario FILE] [--method passive|active]
//!               [--neighbours ID,...] [--battery ID=PCT]... [--max-team-size N] [--chain]
//!               [--json]
//! ```
//!
//! The module is `matching` because `match` is a Rust keyword.

use crate::{report, select_neighbours};
use anyhow::{Context, Result};
use capmesh_agent::spec;
use capmesh_core::{decide, passive, DecideOptions, Method};
use std::path::PathBuf;

/// Arguments of `capmesh match`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scenario file (fleet and jobs).
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// Job id.
    #[arg(long)]
    pub job: String,
    /// The robot that receives the job.
    #[arg(long)]
    pub agent: String,
    /// passive (Method 1, strength levels) or active (Method 2, types).
    #[arg(long, default_value = "passive")]
    pub method: Method,
    /// The agent's neighbours, comma-separated (`''` for none); default: every other robot.
    #[arg(long, value_delimiter = ',')]
    pub neighbours: Option<Vec<String>>,
    /// Override a robot's battery, `ID=PCT` (repeatable); below 30% a robot is not idle.
    #[arg(long, value_parser = parse_battery)]
    pub battery: Vec<(String, f64)>,
    /// Largest team Method 2's assembly search (and Method 1's chained favor) builds, agent
    /// included.
    #[arg(long, default_value_t = DecideOptions::default().max_team_size)]
    pub max_team_size: usize,
    /// Method 1 with capmesh's chained favor (its own extension, off by default): a
    /// neighbour that covers part of C_req grants it and asks for the rest, so teams of three
    /// or more form.
    #[arg(long)]
    pub chain: bool,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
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

/// Runs it: prints the decision.
pub fn run(args: Args) -> Result<()> {
    let scenario = spec::load_scenario(&args.scenario)?;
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
