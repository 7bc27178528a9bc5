//! `capmesh experiment throughput`: many jobs at once on a large floor. A fleet of
//! `--robots` (default 1000) drawn from the scenario's robots is placed from the run's seed
//! as `capmesh sim --robots N` places it, then `--jobs` (default 50) jobs are offered at
//! the same moment and run concurrently through the same simulation as `capmesh sim`.
//!
//! Job `k` is the scenario's injection `k mod I` (its job, method and mode), given to a
//! robot of the same model as that injection's agent. The agents are picked so that the
//! jobs spread over the floor: the first job goes to the injection's own agent, every next
//! one to the robot of its model farthest from the agents already picked (ties by id). A job
//! whose agent is not idle when it arrives (it was just recruited by another job) goes to the
//! next robot of its model, the nearest to the first pick first, among
//! [`MAX_REASSIGNMENTS`] of them; when none of those is idle, the job waits
//! ([`QUEUE_POLL`]) until one is, within `--job-timeout-s`.
//!
//! Per run: jobs per simulated minute (jobs done over the simulated time from the offers to
//! the last job's end), completion time per job and mode (as Fig. 16, but with every job
//! competing for the same floor and the same helpers), and the jobs that did not end done,
//! by reason. It writes `throughput.csv` (one row per job), `throughput.md` and
//! `throughput.svg` (completion time per mode, one panel per job, drawn by
//! [`super::cells::chart`]).

use super::cells::{cells, chart, write_csv};
use crate::local_fleet::FleetOptions;
use crate::placement::{self, Layout};
use crate::simulation::{JobRun, SimOptions, Simulation};
use anyhow::{Context, Result};
use capmesh_agent::spec::{load_scenario, Injection, Scenario};
use capmesh_protocol::messages::robot_to_observer::{JobStatus, RobotState};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How many other robots a job may be offered to when its agent is not idle.
pub const MAX_REASSIGNMENTS: usize = 10;
/// While none of a job's candidates is idle, it waits this long (wall time) and tries
/// them again.
pub const QUEUE_POLL: Duration = Duration::from_millis(100);

/// Arguments of `capmesh experiment throughput`.
#[derive(clap::Args)]
pub struct ThroughputArgs {
    /// Scenario file: the robots the fleet is drawn from, and the injections the jobs
    /// cycle through.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    scenario: PathBuf,
    /// Fleet size (build with --release for large fleets).
    #[arg(long, default_value_t = 1000)]
    robots: usize,
    /// Jobs offered at once.
    #[arg(long, default_value_t = 50)]
    jobs: usize,
    /// Runs, each on a fresh fleet placed from its own seed.
    #[arg(long, default_value_t = 1)]
    runs: u64,
    /// The first run's seed (run k uses seed + k).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The longest one job may take, in wall seconds.
    #[arg(long, default_value_t = 600)]
    job_timeout_s: u64,
    /// Where the CSV, the report and the chart go.
    #[arg(long, default_value = "docs/experiments")]
    out: PathBuf,
}

/// One job of one run, a row of the CSV.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Row {
    /// The run's seed.
    pub seed: u64,
    /// The job's number in its run.
    pub k: usize,
    /// The job.
    pub job: String,
    /// The robot it was finally offered to.
    pub agent: String,
    /// Robots offered it before, which were not idle.
    pub reassigned: usize,
    /// Wall ms it waited for an idle robot of its model (0: one was idle at once).
    pub queued_ms: f64,
    /// The method.
    pub method: String,
    /// The mode asked for (`any`: Fig. 3 decides).
    pub asked: String,
    /// The mode decided.
    pub mode: String,
    /// How it ended.
    pub status: String,
    /// The team (tower bottom to top, or helpers).
    pub team: String,
    /// Phase 1, wall ms.
    pub phase1_ms: f64,
    /// Simulated seconds from the offer to done (empty unless done).
    pub completion_s: Option<f64>,
    /// The simulated clock when the job's final record came.
    pub ended_s: f64,
    /// Actions the bodies executed.
    pub actions: u32,
    /// Why it did not end done.
    pub reason: String,
}

/// One run's totals.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    /// The seed.
    pub seed: u64,
    /// Jobs offered.
    pub jobs: usize,
    /// Jobs done.
    pub done: usize,
    /// Simulated seconds from the offers to the last job's end.
    pub span_s: f64,
    /// Wall seconds of the jobs (sessions opened before).
    pub wall_s: f64,
}

impl RunSummary {
    /// Jobs done per simulated minute.
    pub fn per_minute(&self) -> f64 {
        if self.span_s > 0.0 {
            self.done as f64 * 60.0 / self.span_s
        } else {
            0.0
        }
    }
}

/// Runs `capmesh experiment throughput`.
pub async fn run(args: ThroughputArgs) -> Result<()> {
    let scenario = load_scenario(&args.scenario)?;
    if scenario.injections.is_empty() {
        anyhow::bail!(
            "{}: no [[injections]] to draw jobs from",
            args.scenario.display()
        );
    }
    if args.runs == 0 || args.jobs == 0 {
        anyhow::bail!("--runs and --jobs: at least one");
    }
    if args.robots < scenario.robots.len() {
        anyhow::bail!(
            "--robots {}: at least the scenario's {} robots",
            args.robots,
            scenario.robots.len()
        );
    }
    let started = Instant::now();
    let mut rows = Vec::new();
    let mut runs = Vec::new();
    for k in 0..args.runs {
        let seed = args.seed + k;
        eprintln!(
            "run {}/{}: {} robots, {} jobs at once, seed {seed}",
            k + 1,
            args.runs,
            args.robots,
            args.jobs
        );
        let (summary, mut r) = run_once(&scenario, &args, seed).await?;
        eprintln!(
            "  {} of {} done in {:.1} simulated s ({:.1} jobs per simulated minute), {:.0} s of wall time",
            summary.done,
            summary.jobs,
            summary.span_s,
            summary.per_minute(),
            summary.wall_s
        );
        runs.push(summary);
        rows.append(&mut r);
    }
    let wall_s = started.elapsed().as_secs_f64();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    let csv_path = args.out.join("throughput.csv");
    write_csv(&csv_path, &rows)?;
    let svg_path = args.out.join("throughput.svg");
    chart(&svg_path, &cells(&rows))?;
    let command = format!(
        "cargo run --release -p capmesh-orchestrator --bin capmesh -- experiment throughput --scenario {} --robots {} --jobs {} --runs {} --seed {} --out {}",
        args.scenario.display(),
        args.robots,
        args.jobs,
        args.runs,
        args.seed,
        args.out.display()
    );
    let text = report(&rows, &runs, &command, wall_s);
    let md_path = args.out.join("throughput.md");
    std::fs::write(&md_path, &text)
        .with_context(|| format!("{}: cannot write", md_path.display()))?;
    println!("{text}");
    eprintln!(
        "wrote {}, {} and {}",
        csv_path.display(),
        md_path.display(),
        svg_path.display()
    );
    Ok(())
}

/// The agents of `jobs` jobs cycling through `injections`: for each, the robots of the
/// injection agent's model it may be offered to, in order (module documentation).
pub fn pick_agents(
    injections: &[Injection],
    robots: &[(String, String, [f64; 2])],
    jobs: usize,
) -> Vec<Vec<String>> {
    let model_of = |id: &str| {
        robots
            .iter()
            .find(|(r, _, _)| r == id)
            .map(|(_, m, _)| m.clone())
    };
    let at = |id: &str| {
        robots
            .iter()
            .find(|(r, _, _)| r == id)
            .map_or([0.0, 0.0], |(_, _, p)| *p)
    };
    let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let mut picked: Vec<String> = Vec::new();
    let mut out = Vec::new();
    for k in 0..jobs {
        let inj = &injections[k % injections.len()];
        let Some(model) = model_of(&inj.agent) else {
            out.push(vec![inj.agent.clone()]);
            continue;
        };
        let free: Vec<&(String, String, [f64; 2])> = robots
            .iter()
            .filter(|(r, m, _)| *m == model && !picked.contains(r))
            .collect();
        let first = if !picked.contains(&inj.agent) {
            Some(inj.agent.clone())
        } else {
            free.iter()
                .map(|(r, _, p)| {
                    let nearest = picked
                        .iter()
                        .map(|q| d(*p, at(q)))
                        .fold(f64::INFINITY, f64::min);
                    (r, nearest)
                })
                // The farthest from every pick; ties by id (the list is in id order).
                .fold(None, |best: Option<(&String, f64)>, (r, n)| match best {
                    Some((_, bn)) if bn >= n => best,
                    _ => Some((r, n)),
                })
                .map(|(r, _)| r.clone())
        };
        let Some(first) = first else {
            out.push(vec![inj.agent.clone()]);
            continue;
        };
        let here = at(&first);
        let mut others: Vec<&(String, String, [f64; 2])> =
            free.into_iter().filter(|(r, _, _)| *r != first).collect();
        others.sort_by(|a, b| d(a.2, here).total_cmp(&d(b.2, here)).then(a.0.cmp(&b.0)));
        let mut list = vec![first.clone()];
        list.extend(
            others
                .into_iter()
                .take(MAX_REASSIGNMENTS)
                .map(|(r, _, _)| r.clone()),
        );
        picked.push(first);
        out.push(list);
    }
    out
}

async fn run_once(
    scenario: &Scenario,
    args: &ThroughputArgs,
    seed: u64,
) -> Result<(RunSummary, Vec<Row>)> {
    let layout = Layout {
        seed,
        ..Layout::default()
    };
    let members = placement::place(placement::fill(&scenario.robots, args.robots), &layout);
    let robots: Vec<(String, String, [f64; 2])> = {
        let mut v: Vec<_> = members
            .iter()
            .map(|m| {
                (
                    m.spec.id.clone(),
                    m.spec.model.name.clone(),
                    [m.pose[0], m.pose[1]],
                )
            })
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    };
    let agents = pick_agents(&scenario.injections, &robots, args.jobs);
    let opts = SimOptions {
        fleet: FleetOptions {
            name: format!("{}-t{seed}", scenario.name),
            ..FleetOptions::default()
        },
        floor_side_units: placement::floor_side_units(args.robots, &layout),
        seed,
        job_timeout: Duration::from_secs(args.job_timeout_s.max(1)),
        ..SimOptions::default()
    };
    let sim = Arc::new(Simulation::start(members, opts).await?);
    let start_s = sim.world().now_s();
    let wall = Instant::now();
    let mut tasks = Vec::new();
    for (k, candidates) in agents.into_iter().enumerate() {
        let inj = scenario.injections[k % scenario.injections.len()].clone();
        let job = scenario
            .job(&inj.job)
            .with_context(|| format!("injection of unknown job `{}`", inj.job))?
            .clone();
        let sim = sim.clone();
        let patience = Duration::from_secs(args.job_timeout_s.max(1));
        tasks.push(tokio::spawn(async move {
            let mut reassigned = 0;
            let mut last = None;
            let offered = Instant::now();
            let give_up = offered + patience;
            let mut pass = 0;
            // Offer it to the first idle candidate; while none is, wait (the job queues).
            'offer: while Instant::now() < give_up {
                for agent in &candidates {
                    let idle = sim
                        .fleet()
                        .robot(agent)
                        .is_some_and(|r| r.state() == RobotState::Idle);
                    if !idle {
                        reassigned += usize::from(pass == 0);
                        continue;
                    }
                    let record = sim
                        .run_job(JobRun {
                            job: &job,
                            agent,
                            method: inj.method,
                            chain: inj.chain,
                            mode: inj.mode,
                        })
                        .await;
                    let busy = matches!(&record, Ok(r) if r.status == JobStatus::Failed
                        && r.reason.as_deref().is_some_and(|e| e.contains("is not idle")));
                    last = Some((agent.clone(), record));
                    if !busy {
                        break 'offer;
                    }
                    reassigned += 1;
                }
                pass += 1;
                tokio::time::sleep(QUEUE_POLL).await;
            }
            let queued_ms = if pass > 0 {
                offered.elapsed().as_secs_f64() * 1e3
            } else {
                0.0
            };
            let ended_s = sim.world().now_s();
            (k, inj, reassigned, queued_ms, last, ended_s)
        }));
    }
    let mut rows = Vec::new();
    for t in tasks {
        let (k, inj, reassigned, queued_ms, last, ended_s) = t.await.context("a job's task")?;
        let mut row = Row {
            seed,
            k,
            job: inj.job.clone(),
            agent: String::new(),
            reassigned,
            queued_ms: queued_ms.round(),
            method: inj.method.to_string(),
            asked: inj
                .mode
                .map(|m| m.to_string())
                .unwrap_or_else(|| "any".into()),
            mode: "-".into(),
            status: "failed".into(),
            team: String::new(),
            phase1_ms: 0.0,
            completion_s: None,
            ended_s: ((ended_s - start_s) * 100.0).round() / 100.0,
            actions: 0,
            reason: String::new(),
        };
        match last {
            None => {
                row.reason = format!(
                    "no robot of the agent's model was idle within {} s",
                    args.job_timeout_s
                )
            }
            Some((agent, Err(e))) => {
                row.agent = agent;
                row.reason = format!("{e:#}");
            }
            Some((agent, Ok(r))) => {
                row.agent = agent;
                row.mode = r.mode.map(|m| m.to_string()).unwrap_or_else(|| "-".into());
                row.status = r.status.to_string();
                row.team = if r.stack.is_empty() {
                    r.helpers.join("+")
                } else {
                    r.stack.join("/")
                };
                row.phase1_ms = (r.phase1_ms * 100.0).round() / 100.0;
                row.completion_s = r.completion_s.map(|c| (c * 100.0).round() / 100.0);
                row.actions = r.actions;
                row.reason = r.reason.unwrap_or_default();
            }
        }
        rows.push(row);
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let span_s = rows.iter().map(|r| r.ended_s).fold(0.0, f64::max);
    if let Ok(sim) = Arc::try_unwrap(sim) {
        sim.stop().await;
    }
    let done = rows.iter().filter(|r| r.status == "done").count();
    Ok((
        RunSummary {
            seed,
            jobs: rows.len(),
            done,
            span_s,
            wall_s,
        },
        rows,
    ))
}

crate::outcome_from_fields!(Row);

/// A reason with the robots, objects and numbers in it taken out, so that jobs that did
/// not end done for the same reason count together.
pub fn reason_kind(reason: &str) -> String {
    let mut out = String::new();
    let mut in_quote = false;
    let mut in_number = false;
    for ch in reason.chars() {
        if ch == '`' {
            if !in_quote {
                out.push_str("`_`");
            }
            in_quote = !in_quote;
            continue;
        }
        if in_quote {
            continue;
        }
        if ch.is_ascii_digit() || (in_number && ch == '.') {
            if !in_number {
                out.push('N');
            }
            in_number = true;
            continue;
        }
        in_number = false;
        out.push(ch);
    }
    // A copy's id (`B1-18`) reads as its model's (`B1`).
    out.replace("N-N", "N")
}

/// The markdown report.
pub fn report(rows: &[Row], runs: &[RunSummary], command: &str, wall_s: f64) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Many jobs at once on a large floor\n");
    let robots_jobs = runs
        .first()
        .map(|r| format!("{} jobs at once", r.jobs))
        .unwrap_or_default();
    let _ = writeln!(
        out,
        "Generated by `capmesh experiment throughput` ({robots_jobs}, {} run(s), each on a \
         fresh fleet placed from its own seed; {wall_s:.0} s of wall time). The jobs cycle \
         through the scenario's injections, each given to a robot of the injection agent's \
         model, spread over the floor, all offered at the same moment; they compete for \
         the same helpers and the same floor. Completion time is simulated seconds from \
         a job's offer to its last box placed. Regenerate with:\n\n```\n{command}\n```\n",
        runs.len()
    );
    let _ = writeln!(
        out,
        "| seed | jobs | done | infeasible | failed | simulated span (s) | jobs per simulated minute | wall (s) |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|");
    for r in runs {
        let count = |status: &str| {
            rows.iter()
                .filter(|x| x.seed == r.seed && x.status == status)
                .count()
        };
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.0} |",
            r.seed,
            r.jobs,
            r.done,
            count("infeasible"),
            r.jobs - r.done - count("infeasible"),
            r.span_s,
            r.per_minute(),
            r.wall_s
        );
    }
    let _ = writeln!(out, "\n## Completion time per mode\n");
    let _ = writeln!(out, "| mode | done | mean (s) | min (s) | max (s) |");
    let _ = writeln!(out, "|---|---|---|---|---|");
    let mut by_mode: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for r in rows {
        if let (true, Some(c)) = (r.status == "done", r.completion_s) {
            by_mode.entry(r.mode.as_str()).or_default().push(c);
        }
    }
    for (mode, v) in &by_mode {
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(0.0, f64::max);
        let _ = writeln!(
            out,
            "| {mode} | {} | {mean:.1} | {lo:.1} | {hi:.1} |",
            v.len()
        );
    }
    let _ = writeln!(out, "\n## Per job and mode\n");
    let _ = writeln!(
        out,
        "| job | mode | done | mean (s) | min (s) | max (s) | not done (first reason) |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|");
    let f = |v: Option<f64>| v.map(|v| format!("{v:.1}")).unwrap_or_else(|| "-".into());
    for (job, modes) in cells(rows) {
        for (mode, c) in &modes {
            let lo = c.done_s.iter().copied().reduce(f64::min);
            let hi = c.done_s.iter().copied().reduce(f64::max);
            let _ = writeln!(
                out,
                "| {job} | {mode} | {}/{} | {} | {} | {} | {} |",
                c.done_s.len(),
                c.done_s.len() + c.not_done,
                f(c.mean()),
                f(lo),
                f(hi),
                c.first_reason.as_deref().unwrap_or("")
            );
        }
    }
    let _ = writeln!(out, "\n## Jobs not done, by reason\n");
    let mut by_reason: BTreeMap<(String, String), (usize, String)> = BTreeMap::new();
    for r in rows.iter().filter(|r| r.status != "done") {
        let e = by_reason
            .entry((r.status.clone(), reason_kind(&r.reason)))
            .or_insert((0, r.reason.clone()));
        e.0 += 1;
    }
    if by_reason.is_empty() {
        let _ = writeln!(out, "Every job ended done.");
    } else {
        let _ = writeln!(out, "| status | jobs | reason (one of them) |");
        let _ = writeln!(out, "|---|---|---|");
        let mut list: Vec<_> = by_reason.into_iter().collect();
        list.sort_by(|a, b| b.1 .0.cmp(&a.1 .0).then(a.0.cmp(&b.0)));
        for ((status, _), (n, example)) in list {
            let _ = writeln!(out, "| {status} | {n} | {example} |");
        }
    }
    let reassigned: usize = rows.iter().map(|r| r.reassigned).sum();
    let queued = rows.iter().filter(|r| r.queued_ms > 0.0).count();
    let _ = writeln!(
        out,
        "\n{reassigned} time(s) a job's robot was not idle when the job came to it (another \
         job had recruited it) and the job went to the next robot of the same model; \
         {queued} job(s) found none of theirs idle and waited for one (`queued_ms`)."
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use capmesh_protocol::Method;

    fn inj(job: &str, agent: &str) -> Injection {
        Injection {
            job: job.into(),
            agent: agent.into(),
            method: Method::Passive,
            chain: false,
            mode: None,
        }
    }

    #[test]
    fn agents_spread_over_the_floor_and_keep_their_model() {
        let robots: Vec<(String, String, [f64; 2])> = vec![
            ("M1".into(), "M".into(), [0.0, 0.0]),
            ("M1-1".into(), "M".into(), [1.0, 0.0]),
            ("M1-2".into(), "M".into(), [50.0, 50.0]),
            ("M1-3".into(), "M".into(), [25.0, 0.0]),
            ("S2".into(), "S2".into(), [10.0, 10.0]),
        ];
        let picks = pick_agents(&[inj("job2", "M1"), inj("job4", "S2")], &robots, 5);
        let first: Vec<&str> = picks.iter().map(|c| c[0].as_str()).collect();
        // M1 itself, S2 itself, then the M farthest from both; the only S2 again (it will
        // be busy); the next farthest M.
        assert_eq!(first, ["M1", "S2", "M1-2", "S2", "M1-3"]);
        // The fallbacks are of the same model, nearest first, never a pick before them.
        assert_eq!(picks[0][1..], ["M1-1", "M1-3", "M1-2"]);
        assert_eq!(picks[2][1..], ["M1-3", "M1-1"]);
        assert_eq!(picks[1].len(), 1);
    }

    #[test]
    fn reasons_count_together_without_ids_and_numbers() {
        assert_eq!(
            reason_kind("robot `S2-4` is stuck at [132.12, 135.39], 6.05 units from the goal"),
            reason_kind("robot `M1` is stuck at [1.0, 2.5], 0.5 units from the goal")
        );
        assert_eq!(
            reason_kind("B1-18 cannot do job1 alone (perception level >= 2: needs 1)"),
            reason_kind("B1 cannot do job1 alone (perception level >= 2: needs 1)")
        );
        let row = |status: &str, c: Option<f64>, reason: &str| Row {
            seed: 1,
            k: 0,
            job: "job2".into(),
            agent: "S2".into(),
            reassigned: 0,
            queued_ms: 0.0,
            method: "passive".into(),
            asked: "any".into(),
            mode: "partnership".into(),
            status: status.into(),
            team: String::new(),
            phase1_ms: 1.0,
            completion_s: c,
            ended_s: 30.0,
            actions: 3,
            reason: reason.into(),
        };
        let rows = vec![
            row("done", Some(20.0), ""),
            row("done", Some(30.0), ""),
            row("failed", None, "robot `A` is stuck at [1.00, 2.00]"),
            row("failed", None, "robot `B` is stuck at [3.00, 4.00]"),
        ];
        let runs = vec![RunSummary {
            seed: 1,
            jobs: 4,
            done: 2,
            span_s: 30.0,
            wall_s: 1.0,
        }];
        assert_eq!(runs[0].per_minute(), 4.0);
        let md = report(&rows, &runs, "capmesh experiment throughput", 1.0);
        assert!(
            md.contains("| 1 | 4 | 2 | 0 | 2 | 30.0 | 4.0 | 1 |"),
            "{md}"
        );
        assert!(
            md.contains("| partnership | 2 | 25.0 | 20.0 | 30.0 |"),
            "{md}"
        );
        assert!(md.contains("| failed | 2 | robot `A` is stuck"), "{md}");
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("t.svg");
        chart(&svg, &cells(&rows)).unwrap();
        assert!(std::fs::read_to_string(&svg).unwrap().contains("job2"));
    }
}
