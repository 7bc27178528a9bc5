//! `capmesh cases`: every reference case of the paper ([`crate::paper_cases`]) through the
//! robots' decision code, the paper's outcome beside capmesh's; with `--markdown`, the report
//! `docs/paper-cases.md`. A case that no longer decides as its file expects is an error.
//!
//! ```text
//! capmesh cases [--scenario FILE] [--cases FILE] [--markdown]
//! ```

use crate::paper_cases as cases;
use anyhow::Result;
use capmesh_agent::spec;
use std::path::PathBuf;

/// Arguments of `capmesh cases`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scenario file (fleet and jobs).
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// Reference cases.
    #[arg(long, default_value = "orchestrator/scenarios/paper-cases.toml")]
    pub cases: PathBuf,
    /// Print the markdown report (docs/paper-cases.md).
    #[arg(long)]
    pub markdown: bool,
}

/// Runs it: prints every case, or the markdown report.
pub fn run(args: Args) -> Result<()> {
    let scenario = spec::load_scenario(&args.scenario)?;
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
