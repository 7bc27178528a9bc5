//! `capmesh experiment chain`: what capmesh's chained favor (its own extension of Method 1,
//! [`capmesh_core::passive`]) adds, beside the paper's Method 1 and Method 2. Every idle
//! robot of a fleet takes every job of the scenario in turn, offline, with its neighbourhood
//! (the robots that listen to its scope, as on the mesh), under the three matchings; the
//! figures are jobs made feasible, team sizes and the decision's cost. Fleets:
//! - `paper`: the scenario's robots, each the others' neighbour (as `capmesh cases`);
//! - `floor`: `--robots` robots drawn from the scenario's models and placed from a seed (as
//!   `capmesh sim --robots`);
//! - `distinct`: the same floor with every robot's hardware varied (component heights and
//!   the robot's height by -1, 0 or +1 unit, from the seed), so no two robots are alike.
//!
//! Phase 1 on the mesh with the chain is `capmesh bench phase1 --chain`.

use crate::local_fleet::Member;
use crate::placement::{self, Layout};
use anyhow::{Context, Result};
use capmesh_agent::spec::{load_scenario, Scenario};
use capmesh_core::{decide, DecideOptions, Decision, Method};
use capmesh_protocol::{JobSpec, RobotSpec};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `capmesh experiment chain`.
#[derive(clap::Args)]
pub struct ChainArgs {
    /// Scenario file: the robots (and models) and the jobs.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    scenario: PathBuf,
    /// Robots on the `floor` and `distinct` fleets.
    #[arg(long, default_value_t = 200)]
    robots: usize,
    /// Placements per random fleet (seeds `seed`, `seed + 1`, ...).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// The first seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Where `chain.csv` and `chain.md` go.
    #[arg(long, default_value = "docs/experiments")]
    out: PathBuf,
}

/// The three matchings compared.
const MATCHINGS: [(&str, Method, bool); 3] = [
    ("method1", Method::Passive, false),
    ("method1+chain", Method::Passive, true),
    ("method2", Method::Active, false),
];

/// One (fleet, job, matching) cell of the table.
#[derive(Debug, Default, Clone)]
struct Tally {
    agents: usize,
    feasible: usize,
    /// Team sizes (agent included; 1 = solo) of the feasible decisions.
    sizes: BTreeMap<usize, usize>,
    /// Feasible here and infeasible with the paper's Method 1 (for the chain row).
    beyond_method1: usize,
    decide_us: Vec<f64>,
}

impl Tally {
    fn mean_size(&self) -> f64 {
        let n: usize = self.sizes.values().sum();
        let total: usize = self.sizes.iter().map(|(s, c)| s * c).sum();
        total as f64 / n.max(1) as f64
    }

    fn percentile_us(&self, p: f64) -> f64 {
        let mut v = self.decide_us.clone();
        v.sort_by(f64::total_cmp);
        if v.is_empty() {
            return 0.0;
        }
        v[((v.len() - 1) as f64 * p).round() as usize]
    }

    fn sizes_label(&self) -> String {
        self.sizes
            .iter()
            .map(|(s, c)| format!("{s}:{c}"))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// A fleet to decide on: each agent with its neighbourhood.
struct Fleet {
    name: String,
    robots: Vec<RobotSpec>,
    /// For each robot (index), its neighbours' indices.
    hoods: Vec<Vec<usize>>,
}

fn paper_fleet(scenario: &Scenario) -> Fleet {
    let n = scenario.robots.len();
    Fleet {
        name: "paper".into(),
        robots: scenario.robots.clone(),
        hoods: (0..n)
            .map(|i| (0..n).filter(|&j| j != i).collect())
            .collect(),
    }
}

fn floor_fleet(name: &str, members: Vec<Member>) -> Fleet {
    let hoods = members
        .iter()
        .enumerate()
        .map(|(i, m)| {
            members
                .iter()
                .enumerate()
                .filter(|&(j, n)| j != i && n.scopes.hears(&m.scopes))
                .map(|(j, _)| j)
                .collect()
        })
        .collect();
    Fleet {
        name: name.into(),
        robots: members.into_iter().map(|m| m.spec).collect(),
        hoods,
    }
}

/// Every robot's hardware varied by -1, 0 or +1 unit (heights of components and robot; at
/// least 1), from `seed`.
fn vary(robots: &mut [RobotSpec], seed: u64) {
    let mut rng = StdRng::seed_from_u64(seed ^ 0x0d15_71c7);
    let mut step = |v: u32| (i64::from(v) + rng.random_range(-1i64..=1)).max(1) as u32;
    for r in robots {
        r.model.height_units = step(r.model.height_units);
        for c in &mut r.model.components {
            c.position[1] = step(c.position[1]);
        }
    }
}

fn run_fleet(
    fleet: &Fleet,
    jobs: &[JobSpec],
    table: &mut BTreeMap<(String, String, &'static str), Tally>,
) {
    for job in jobs {
        for (i, agent) in fleet.robots.iter().enumerate() {
            if !agent.has_idle_battery() {
                continue;
            }
            let hood: Vec<&RobotSpec> = fleet.hoods[i].iter().map(|&j| &fleet.robots[j]).collect();
            let mut method1_feasible = false;
            for (name, method, chain) in MATCHINGS {
                let options = DecideOptions {
                    chain,
                    ..DecideOptions::default()
                };
                let started = Instant::now();
                let d: Decision = decide(method, agent, &hood, job, &options);
                let us = started.elapsed().as_secs_f64() * 1e6;
                let t = table
                    .entry((fleet.name.clone(), job.id.clone(), name))
                    .or_default();
                t.agents += 1;
                t.decide_us.push(us);
                if name == "method1" {
                    method1_feasible = d.feasible;
                }
                if d.feasible {
                    t.feasible += 1;
                    *t.sizes.entry(1 + d.helpers.len()).or_default() += 1;
                    if !method1_feasible {
                        t.beyond_method1 += 1;
                    }
                }
            }
        }
    }
}

/// Runs `capmesh experiment chain`.
pub fn run(args: ChainArgs) -> Result<()> {
    let scenario = load_scenario(&args.scenario)?;
    if args.robots == 0 {
        anyhow::bail!("--robots: a fleet needs at least one robot");
    }
    let mut table = BTreeMap::new();
    run_fleet(&paper_fleet(&scenario), &scenario.jobs, &mut table);
    for k in 0..args.seeds {
        let seed = args.seed + k;
        let layout = Layout {
            seed,
            ..Layout::default()
        };
        let robots = placement::fill(&scenario.robots, args.robots);
        let floor = placement::place(robots.clone(), &layout);
        run_fleet(&floor_fleet("floor", floor), &scenario.jobs, &mut table);
        let mut distinct = robots;
        vary(&mut distinct, seed);
        let distinct = placement::place(distinct, &layout);
        run_fleet(
            &floor_fleet("distinct", distinct),
            &scenario.jobs,
            &mut table,
        );
    }

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("--out {}: cannot create", args.out.display()))?;
    let mut csv = String::from(
        "fleet,job,matching,agents,feasible,beyond_method1,mean_team,team_sizes,decide_p50_us,decide_p99_us\n",
    );
    let mut md = String::new();
    let command = format!(
        "capmesh experiment chain --scenario {} --robots {} --seeds {} --seed {}",
        args.scenario.display(),
        args.robots,
        args.seeds,
        args.seed
    );
    let _ = writeln!(
        md,
        "# Method 1's chained favor beside Method 1 and Method 2\n\nGenerated by `{command}` \
         (debug or release build: the decision times are those of the build that ran). \
         Every idle robot takes every job, offline, with its neighbourhood. `feasible`: \
         decisions with a team; `beyond M1`: feasible where the paper's Method 1 is not; team \
         sizes `members:count` (agent included).\n"
    );
    let _ = writeln!(
        md,
        "| fleet | job | matching | agents | feasible | beyond M1 | mean team | team sizes | decide p50 µs | p99 µs |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    // Paper fleet first, then the floors, in job order.
    let order = |f: &str| match f {
        "paper" => 0,
        "floor" => 1,
        _ => 2,
    };
    let job_index = |j: &str| scenario.jobs.iter().position(|x| x.id == j);
    let mut rows: Vec<_> = table.iter().collect();
    rows.sort_by_key(|((f, j, m), _)| {
        (
            order(f),
            job_index(j),
            MATCHINGS.iter().position(|x| x.0 == *m),
        )
    });
    println!(
        "{:<9} {:<10} {:<14} {:>6} {:>8} {:>9} {:>9} {:>12} {:>9}",
        "fleet",
        "job",
        "matching",
        "agents",
        "feasible",
        "beyond_m1",
        "mean_team",
        "decide_p50",
        "p99_us"
    );
    for ((fleet, job, matching), t) in rows {
        let (p50, p99) = (t.percentile_us(0.5), t.percentile_us(0.99));
        let _ = writeln!(
            csv,
            "{fleet},{job},{matching},{},{},{},{:.2},{},{p50:.1},{p99:.1}",
            t.agents,
            t.feasible,
            t.beyond_method1,
            t.mean_size(),
            t.sizes_label()
        );
        let _ = writeln!(
            md,
            "| {fleet} | {job} | {matching} | {} | {} | {} | {:.2} | {} | {p50:.1} | {p99:.1} |",
            t.agents,
            t.feasible,
            t.beyond_method1,
            t.mean_size(),
            t.sizes_label()
        );
        println!(
            "{fleet:<9} {job:<10} {matching:<14} {:>6} {:>8} {:>9} {:>9.2} {:>12.1} {:>9.1}",
            t.agents,
            t.feasible,
            t.beyond_method1,
            t.mean_size(),
            p50,
            p99
        );
    }
    let csv_path = args.out.join("chain.csv");
    let md_path = args.out.join("chain.md");
    std::fs::write(&csv_path, csv).with_context(|| format!("{}", csv_path.display()))?;
    std::fs::write(&md_path, md).with_context(|| format!("{}", md_path.display()))?;
    eprintln!("wrote {} and {}", csv_path.display(), md_path.display());
    Ok(())
}
