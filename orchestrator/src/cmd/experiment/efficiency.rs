//! `capmesh experiment efficiency`: the paper's comparison of working modes (Sec. VII-C,
//! Fig. 16). Each `[[efficiency]]` entry of the scenario (a job given to an agent and asked
//! to work in one mode) runs `--runs` times, each on a fresh fleet placed at random from its
//! own seed (the scenario's robots, or `--robots N` drawn from them as `capmesh sim --robots
//! N` does), through the same simulation as `capmesh sim`. It writes a CSV of every run, a
//! markdown report (completion time per job and mode, and whether the paper's ordering
//! holds) and an SVG chart of completion time per mode.

use super::cells::{cells, chart, write_csv, Cell};
use crate::local_fleet::FleetOptions;
use crate::placement::{self, Layout};
use crate::simulation::{JobRun, SimOptions, Simulation};
use anyhow::{Context, Result};
use capmesh_agent::spec::{load_scenario, Injection, Scenario};
use capmesh_protocol::messages::robot_to_observer::JobRecord;
use capmesh_protocol::WorkingMode;
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

/// Arguments of `capmesh experiment efficiency`.
#[derive(clap::Args)]
pub struct EfficiencyArgs {
    /// Scenario file with `[[efficiency]]` entries.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    scenario: PathBuf,
    /// Runs per entry, each from its own seeded placement.
    #[arg(long, default_value_t = 10)]
    runs: u64,
    /// The first run's seed (run k uses seed + k).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Fill the floor with this many robots drawn from the scenario's (default: the
    /// scenario's robots); build with --release for large fleets.
    #[arg(long)]
    robots: Option<usize>,
    /// Where the CSV, the report and the chart go.
    #[arg(long, default_value = "docs/experiments")]
    out: PathBuf,
}

/// One run's outcome, a row of the CSV.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Row {
    /// The job.
    pub job: String,
    /// The mode asked for.
    pub mode: String,
    /// The agent.
    pub agent: String,
    /// The method.
    pub method: String,
    /// The run's seed.
    pub seed: u64,
    /// How it ended.
    pub status: String,
    /// The team (tower bottom to top, or helpers).
    pub team: String,
    /// Phase 1, wall ms.
    pub phase1_ms: f64,
    /// Simulated seconds from injection to done (empty unless done).
    pub completion_s: Option<f64>,
    /// Actions the bodies executed.
    pub actions: u32,
    /// Why it failed, if it did.
    pub reason: String,
}

impl Row {
    fn new(entry: &Injection, seed: u64, r: &JobRecord) -> Row {
        Row {
            job: entry.job.clone(),
            mode: mode_name(entry.mode),
            agent: entry.agent.clone(),
            method: entry.method.to_string(),
            seed,
            status: r.status.to_string(),
            team: if r.stack.is_empty() {
                r.helpers.join("+")
            } else {
                r.stack.join("/")
            },
            phase1_ms: (r.phase1_ms * 100.0).round() / 100.0,
            completion_s: r.completion_s.map(|c| (c * 100.0).round() / 100.0),
            actions: r.actions,
            reason: r.reason.clone().unwrap_or_default(),
        }
    }
}

fn mode_name(mode: Option<WorkingMode>) -> String {
    mode.map(|m| m.to_string()).unwrap_or_else(|| "any".into())
}

crate::outcome_from_fields!(Row);

/// The paper's orderings (Sec. VII-C), checked on the means: a line per claim that could be
/// checked, saying whether it holds.
pub fn orderings(cells: &[(String, BTreeMap<String, Cell>)]) -> Vec<(String, bool)> {
    let mean = |job: &str, mode: &str| {
        cells
            .iter()
            .find(|(j, _)| j == job)
            .and_then(|(_, m)| m.get(mode))
            .and_then(Cell::mean)
    };
    let mut out = Vec::new();
    for job in ["job2", "job3a"] {
        if let (Some(p), Some(s)) = (mean(job, "partnership"), mean(job, "solo")) {
            out.push((
                format!("{job}: partnership ({p:.1} s) is faster than solo ({s:.1} s)"),
                p < s,
            ));
        }
        if let Some(s) = mean(job, "solo") {
            let others: Vec<(&str, f64)> = ["assembly", "subcontract"]
                .iter()
                .filter_map(|m| mean(job, m).map(|v| (*m, v)))
                .collect();
            if !others.is_empty() {
                let list = others
                    .iter()
                    .map(|(m, v)| format!("{m} {v:.1} s"))
                    .collect::<Vec<_>>()
                    .join(", ");
                out.push((
                    format!("{job}: solo ({s:.1} s) is second, faster than {list}"),
                    others.iter().all(|(_, v)| s < *v),
                ));
            }
        }
    }
    if let Some(sub) = mean("job2", "subcontract") {
        let faster: Vec<(String, f64)> = ["solo", "partnership"]
            .iter()
            .filter_map(|m| mean("job2", m).map(|v| (m.to_string(), v)))
            .collect();
        if !faster.is_empty() {
            out.push((
                format!(
                    "job2: subcontract ({sub:.1} s) is slower than solo and partnership ({})",
                    faster
                        .iter()
                        .map(|(m, v)| format!("{m} {v:.1} s"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                faster.iter().all(|(_, v)| sub > *v),
            ));
        }
    }
    let job4: Vec<(String, f64)> = ["solo", "assembly", "subcontract"]
        .iter()
        .filter_map(|m| mean("job4", m).map(|v| (m.to_string(), v)))
        .collect();
    if job4.len() > 1 {
        let lo = job4.iter().map(|(_, v)| *v).fold(f64::INFINITY, f64::min);
        let hi = job4.iter().map(|(_, v)| *v).fold(0.0, f64::max);
        out.push((
            format!(
                "job4: solo, assembly and subcontract are similar, within 25% ({})",
                job4.iter()
                    .map(|(m, v)| format!("{m} {v:.1} s"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            hi <= lo * 1.25,
        ));
    }
    if let Some(a) = mean("job3a", "assembly") {
        let others: Vec<(String, f64)> = ["solo", "partnership", "subcontract"]
            .iter()
            .filter_map(|m| mean("job3a", m).map(|v| (m.to_string(), v)))
            .collect();
        if !others.is_empty() {
            out.push((
                format!(
                    "job3a: assembly ({a:.1} s) is the slowest ({})",
                    others
                        .iter()
                        .map(|(m, v)| format!("{m} {v:.1} s"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                others.iter().all(|(_, v)| a > *v),
            ));
        }
    }
    out
}

/// Runs `capmesh experiment efficiency`.
pub async fn run(args: EfficiencyArgs) -> Result<()> {
    let scenario = load_scenario(&args.scenario)?;
    if scenario.efficiency.is_empty() {
        anyhow::bail!(
            "{}: no [[efficiency]] entries to run",
            args.scenario.display()
        );
    }
    if args.runs == 0 {
        anyhow::bail!("--runs: at least one run");
    }
    let robots = args.robots.unwrap_or(scenario.robots.len());
    if robots == 0 {
        anyhow::bail!("--robots: a fleet needs at least one robot");
    }
    let fleet = placement::fill(&scenario.robots, robots);
    for entry in &scenario.efficiency {
        if !fleet.iter().any(|r| r.id == entry.agent) {
            anyhow::bail!(
                "--robots {robots}: the agent `{}` of {} is not in a fleet that small",
                entry.agent,
                entry.job
            );
        }
    }
    let total = scenario.efficiency.len() as u64 * args.runs;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{msg:>24} [{bar:40}] {pos}/{len} {elapsed} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let started = std::time::Instant::now();
    let mut rows = Vec::new();
    for entry in &scenario.efficiency {
        for k in 0..args.runs {
            let seed = args.seed + k;
            bar.set_message(format!("{} {} #{k}", entry.job, mode_name(entry.mode)));
            let record = run_once(&scenario, entry, seed, robots).await?;
            rows.push(Row::new(entry, seed, &record));
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    let wall_s = started.elapsed().as_secs_f64();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    let csv_path = args.out.join("efficiency.csv");
    write_csv(&csv_path, &rows)?;
    let grouped = cells(&rows);
    let svg_path = args.out.join("efficiency.svg");
    chart(&svg_path, &grouped)?;
    let md_path = args.out.join("efficiency.md");
    let command = format!(
        "cargo run --release -p capmesh-orchestrator --bin capmesh -- experiment efficiency --scenario {} --runs {} --seed {}{} --out {}",
        args.scenario.display(),
        args.runs,
        args.seed,
        args.robots
            .map(|n| format!(" --robots {n}"))
            .unwrap_or_default(),
        args.out.display()
    );
    let report = report(&grouped, &command, args.runs, wall_s);
    std::fs::write(&md_path, &report)
        .with_context(|| format!("{}: cannot write", md_path.display()))?;
    println!("{report}");
    eprintln!(
        "wrote {}, {} and {} ({} runs in {wall_s:.0} s)",
        csv_path.display(),
        md_path.display(),
        svg_path.display(),
        rows.len()
    );
    Ok(())
}

/// One run of one entry on a fresh fleet of `robots` (the scenario's, then copies cycling
/// through them) placed from `seed`.
pub async fn run_once(
    scenario: &Scenario,
    entry: &Injection,
    seed: u64,
    robots: usize,
) -> Result<JobRecord> {
    let layout = Layout {
        seed,
        ..Layout::default()
    };
    let members = placement::place(placement::fill(&scenario.robots, robots), &layout);
    let opts = SimOptions {
        fleet: FleetOptions {
            name: format!("{}-e{seed}", scenario.name),
            ..FleetOptions::default()
        },
        floor_side_units: placement::floor_side_units(robots, &layout),
        seed,
        ..SimOptions::default()
    };
    let sim = Simulation::start(members, opts).await?;
    let job = scenario
        .job(&entry.job)
        .with_context(|| format!("unknown job `{}`", entry.job))?;
    let record = sim
        .run_job(JobRun {
            job,
            agent: &entry.agent,
            method: entry.method,
            chain: entry.chain,
            mode: entry.mode,
        })
        .await;
    sim.stop().await;
    record
}

/// The markdown report.
pub fn report(
    cells: &[(String, BTreeMap<String, Cell>)],
    command: &str,
    runs: u64,
    wall_s: f64,
) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Task efficiency per working mode (Fig. 16)\n");
    let _ = writeln!(
        out,
        "Generated by `capmesh experiment efficiency` ({runs} run(s) per row, each on a fresh \
         fleet placed from its own seed; {wall_s:.0} s of wall time). Completion time is \
         simulated seconds from the job's injection to its last box placed, so Phase 1 \
         (milliseconds of wall time) does not count. Regenerate with:\n\n```\n{command}\n```\n"
    );
    let _ = writeln!(
        out,
        "| job | mode | done | mean (s) | min (s) | max (s) | not done (first reason) |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|");
    let f = |v: Option<f64>| v.map(|v| format!("{v:.1}")).unwrap_or_else(|| "-".into());
    for (job, modes) in cells {
        for (mode, c) in modes {
            let _ = writeln!(
                out,
                "| {job} | {mode} | {}/{} | {} | {} | {} | {} |",
                c.done_s.len(),
                c.done_s.len() + c.not_done,
                f(c.mean()),
                f(c.min()),
                f(c.max()),
                c.first_reason.as_deref().unwrap_or("")
            );
        }
    }
    let _ = writeln!(out, "\n## The paper's ordering\n");
    let checks = orderings(cells);
    if checks.is_empty() {
        let _ = writeln!(out, "Not enough modes ran to check it.");
    }
    for (claim, holds) in &checks {
        let _ = writeln!(
            out,
            "- {} {claim}",
            if *holds { "holds:" } else { "does not hold:" }
        );
    }
    let _ = writeln!(out, "\n## Why the modes differ\n");
    let _ = writeln!(
        out,
        "A job's table stands near the robot the job is given to, so each mode's cost is what \
         it adds to the same boxes: a partnership splits them between two robots working at \
         once; a subcontractor first drives from wherever it is to the site; an assembly first \
         builds its tower (the mobile member drives to the other, 4 s to assemble per joint) \
         and then carries at the speed of its bottom robot. The spread within a row comes from \
         the placement (how far the place is, who stands in the way). In Job 4 the assembly \
         (M2 carrying O2's level-2 gripper, O2 cannot move) pays for the gathering and the \
         assembly, which the paper's simulation seems to count as small: there the three \
         modes are similar, here the assembly is slower. Runs that did not end done are \
         listed with their first reason; a robot that finds no way to its goal around \
         the standing robots and tables (walled in), or does not arrive within three \
         times its planned way's time (stuck), fails its job."
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(job: &str, mode: &str, status: &str, c: Option<f64>) -> Row {
        Row {
            job: job.into(),
            mode: mode.into(),
            agent: "A".into(),
            method: "passive".into(),
            seed: 1,
            status: status.into(),
            team: String::new(),
            phase1_ms: 1.0,
            completion_s: c,
            actions: 0,
            reason: if status == "done" {
                String::new()
            } else {
                "lost".into()
            },
        }
    }

    #[test]
    fn cells_orderings_report_and_chart() {
        let rows = vec![
            row("job2", "solo", "done", Some(40.0)),
            row("job2", "solo", "done", Some(44.0)),
            row("job2", "partnership", "done", Some(25.0)),
            row("job2", "subcontract", "done", Some(50.0)),
            row("job2", "subcontract", "failed", None),
            row("job3a", "assembly", "done", Some(30.0)),
            row("job3a", "solo", "done", Some(35.0)),
        ];
        let grouped = cells(&rows);
        assert_eq!(grouped.len(), 2);
        let solo = &grouped[0].1["solo"];
        assert_eq!(solo.mean(), Some(42.0));
        assert_eq!(grouped[0].1["subcontract"].not_done, 1);
        let checks = orderings(&grouped);
        let holds = |needle: &str| {
            checks
                .iter()
                .find(|(c, _)| c.contains(needle))
                .map(|(_, h)| *h)
        };
        assert_eq!(holds("job2: partnership"), Some(true));
        assert_eq!(holds("job2: subcontract"), Some(true));
        assert_eq!(holds("job3a: assembly"), Some(false));
        let md = report(&grouped, "capmesh experiment efficiency", 2, 1.0);
        assert!(
            md.contains("| job2 | solo | 2/2 | 42.0 | 40.0 | 44.0 |"),
            "{md}"
        );
        assert!(md.contains("does not hold: job3a: assembly"), "{md}");
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("e.svg");
        chart(&svg, &grouped).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(
            text.starts_with("<svg") && text.contains("job3a"),
            "{}",
            &text[..200]
        );
    }
}
