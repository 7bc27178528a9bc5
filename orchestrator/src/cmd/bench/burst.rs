//! `capmesh bench burst`: bursts of job offers, again and again, on one in-process fleet:
//! every offer answered (accepted or declined with a reason) and how fast, no robot in two
//! teams, and whether the process's memory stays bounded from one burst to the next.
//!
//! The fleet is the scenario's robots and copies of them (`--robots`), all in one
//! neighbourhood, on an embedded router, with `max_in_flight` as the robots run it. Each of
//! `--bursts` bursts offers `--offers` jobs at once, cycling through the scenario's
//! injections, half to one robot and half across the fleet; teams work `--work-ms` and are
//! released; then the bench waits until every robot is idle again and reads the process's
//! resident set (`VmRSS`). A bound on memory shows as an RSS that stops growing: the figure
//! is the growth from the end of the second burst to the end of the last.

use super::summary::memory_mb;
use crate::local_fleet::{Fleet, FleetOptions, Member};
use anyhow::{anyhow, bail, Result};
use capmesh_agent::robot::Scopes;
use capmesh_agent::spec;
use capmesh_protocol::messages::robot_to_observer::{JobStatus, RobotState};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Arguments of `capmesh bench burst`.
#[derive(clap::Args, Debug, Clone)]
pub struct BurstArgs {
    /// Scenario file: the robots the fleet is drawn from, and the injections offered.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// Fleet size: the scenario's robots, then copies cycling through them.
    #[arg(long, default_value_t = 24)]
    pub robots: usize,
    /// Offers per burst, all at once.
    #[arg(long, default_value_t = 200)]
    pub offers: usize,
    /// Bursts, one after the other.
    #[arg(long, default_value_t = 20)]
    pub bursts: usize,
    /// How long a committed team works (a wait: no world); longer than a burst takes to
    /// be answered, so that a robot in two teams of one burst is a double booking.
    #[arg(long, value_name = "MS", default_value_t = 5000)]
    pub work_ms: u64,
    /// At most this many queries per key a robot handles at once; the rest are declined.
    #[arg(long, default_value_t = 16)]
    pub max_in_flight: usize,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs the bench.
pub async fn run(args: BurstArgs) -> Result<()> {
    if args.robots == 0 || args.offers == 0 || args.bursts < 2 {
        bail!("--robots and --offers must be more than 0, --bursts at least 2");
    }
    let scenario = spec::load_scenario(&args.scenario)
        .map_err(|e| anyhow!("{}: {e}", args.scenario.display()))?;
    if scenario.robots.is_empty() || scenario.injections.is_empty() {
        bail!("{}: no robots or no injections", args.scenario.display());
    }
    let members: Vec<Member> = (0..args.robots)
        .map(|i| {
            let base = &scenario.robots[i % scenario.robots.len()];
            let mut spec = base.clone();
            if i >= scenario.robots.len() {
                spec.id = format!("{}-{}", base.id, i / scenario.robots.len());
            }
            Member {
                spec,
                scopes: Scopes::single("all"),
                pose: [0.0; 3],
            }
        })
        .collect();
    let ids: Vec<String> = members.iter().map(|m| m.spec.id.clone()).collect();
    let mut opts = FleetOptions {
        name: format!("burst{}", std::process::id()),
        ..FleetOptions::default()
    };
    opts.timing.work_ms = args.work_ms;
    opts.timing.max_in_flight = args.max_in_flight;
    let fleet = Arc::new(Fleet::start(members, &opts).await?);
    let (_, rss_open) = memory_mb();
    let mut rows = Vec::new();
    for burst in 0..args.bursts {
        let started = Instant::now();
        let mut offers = tokio::task::JoinSet::new();
        for i in 0..args.offers {
            let inj = &scenario.injections[i % scenario.injections.len()];
            let job = scenario
                .jobs
                .iter()
                .find(|j| j.id == inj.job)
                .cloned()
                .ok_or_else(|| anyhow!("injection of unknown job `{}`", inj.job))?;
            // Half to one robot, half across the fleet.
            let agent = if i % 2 == 0 {
                ids[burst % ids.len()].clone()
            } else {
                ids[i % ids.len()].clone()
            };
            let (fleet, method) = (fleet.clone(), inj.method);
            offers.spawn(async move { fleet.offer(&job, &agent, method).await });
        }
        let mut by: BTreeMap<String, usize> = BTreeMap::new();
        let mut teams: Vec<BTreeSet<String>> = Vec::new();
        let mut unanswered = 0;
        while let Some(done) = offers.join_next().await {
            match done {
                Ok(Ok(r)) => {
                    let what = match (&r.status, r.reason.as_deref()) {
                        (JobStatus::Failed, Some(why)) if why.contains("overloaded") => {
                            "declined: overloaded"
                        }
                        (JobStatus::Failed, Some(why)) if why.contains("not idle") => {
                            "declined: not idle"
                        }
                        (JobStatus::Committed, _) => "committed",
                        (JobStatus::Infeasible, _) => "infeasible",
                        _ => "other",
                    };
                    *by.entry(what.to_string()).or_default() += 1;
                    if r.status == JobStatus::Committed {
                        teams.push(r.helpers.iter().chain([&r.agent]).cloned().collect());
                    }
                }
                _ => unanswered += 1,
            }
        }
        let answered_s = started.elapsed().as_secs_f64();
        let mut seen = BTreeSet::new();
        let double_booked = teams
            .iter()
            .flatten()
            .filter(|id| !seen.insert((*id).clone()))
            .count();
        // Every robot idle again before the next burst (bounded).
        let idle_by = Instant::now() + Duration::from_secs(120);
        while Instant::now() < idle_by
            && !ids.iter().all(|id| {
                fleet
                    .robot(id)
                    .is_some_and(|r| r.state() == RobotState::Idle)
            })
        {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let (_, rss) = memory_mb();
        // What could grow with the offers: tasks that never end, and the robots' duplicate
        // filters (bounded, but they fill over a long run).
        let alive_tasks = tokio::runtime::Handle::current()
            .metrics()
            .num_alive_tasks();
        let remembered: usize = ids
            .iter()
            .filter_map(|id| fleet.robot(id).map(|r| r.remembered_requests()))
            .sum();
        rows.push(serde_json::json!({
            "burst": burst + 1,
            "answered_s": (answered_s * 1000.0).round() / 1000.0,
            "unanswered": unanswered,
            "outcomes": by,
            "double_booked": double_booked,
            "rss_mb": rss.map(|m| (m * 10.0).round() / 10.0),
            "alive_tasks": alive_tasks,
            "remembered_requests": remembered,
        }));
        if !args.json {
            println!("{}", rows.last().expect("just pushed"));
        }
    }
    let rss_at = |k: usize| rows[k]["rss_mb"].as_f64();
    let growth = match (rss_at(1), rss_at(rows.len() - 1)) {
        (Some(a), Some(b)) => Some(((b - a) * 10.0).round() / 10.0),
        _ => None,
    };
    let summary = serde_json::json!({
        "robots": args.robots,
        "offers_per_burst": args.offers,
        "bursts": args.bursts,
        "max_in_flight": args.max_in_flight,
        "rss_after_open_mb": rss_open.map(|m| (m * 10.0).round() / 10.0),
        "rss_growth_from_burst_2_mb": growth,
        "unanswered": rows.iter().filter_map(|r| r["unanswered"].as_u64()).sum::<u64>(),
        "double_booked": rows.iter().filter_map(|r| r["double_booked"].as_u64()).sum::<u64>(),
        "per_burst": rows,
    });
    if args.json {
        println!("{summary}");
    } else {
        println!(
            "{} bursts of {} offers on {} robots: {} unanswered, {} double booked; RSS {:.1?} MB after the fleet opened, {:?} MB more at the end than after burst 2",
            args.bursts,
            args.offers,
            args.robots,
            summary["unanswered"],
            summary["double_booked"],
            rss_open,
            growth
        );
    }
    if let Ok(fleet) = Arc::try_unwrap(fleet) {
        fleet.stop().await;
    }
    Ok(())
}
