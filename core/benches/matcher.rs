//! Phase 1 decision time: one Method 1 decision (with and without capmesh's chained favor)
//! and one Method 2 assembly search over 8, 24, 100 and 1000 idle neighbours, timed by criterion, then a table of µs per decision and
//! `Decision::teams_checked` for every case (the figures of `docs/benchmarks.md`).
//!
//! ```text
//! cargo bench -p capmesh-core --bench matcher             # criterion, then the table
//! cargo bench -p capmesh-core --bench matcher -- summary  # the table only (~15 s)
//! cargo bench -p capmesh-core --bench matcher -- m2/      # criterion, one group (no table)
//! MATCHER_TABLE=m2-distinct cargo bench -p capmesh-core --bench matcher -- summary
//! ```
//!
//! Every decision is the whole of [`decide`]: the agent's own verification, every
//! neighbour's answer (Method 1's favor check, Method 2's configuration reply) and the
//! agent's choice, exactly as a robot runs it; the mesh round trip is not included.
//!
//! Fleets: neighbour `i` is a robot of model `CYCLE[i % 12]`, the paper's Table II amounts
//! (B x2, M x3, one of every other model) in an order that puts L, M, S1 and O1 in every
//! fleet of 8, with id `<model>-<i>`, all idle. The agent is one more robot, `agent-<model>`.
//! Variants: `distinct` lifts neighbour `i`'s components to `z = 1 + i` (no job constrains
//! `z`, and `θ-hat` does not see positions), so no two neighbours are alike; their job views
//! (`types::JobSight`) are, so classes merge them again; `ports+1` gives every assemblable
//! robot one more port.

use capmesh_core::spec::parse_scenario;
use capmesh_core::{decide, DecideOptions, Decision, Method};
use capmesh_protocol::{Domain, JobSpec, RobotModel, RobotSpec};
use criterion::{BenchmarkId, Criterion};
use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

const SCENARIO: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../orchestrator/scenarios/paper.toml"
);

/// The models of the neighbours, in drawing order (Table II's amounts).
const CYCLE: [&str; 12] = [
    "L", "M", "S1", "O1", "B", "M", "S2", "O2", "M", "B", "O3", "O4",
];

const ALL: &[usize] = &[8, 24, 100, 1000];
const TO_100: &[usize] = &[8, 24, 100];
const SMALL: &[usize] = &[8, 24];
const AT_8: &[usize] = &[8];
const AT_24: &[usize] = &[24];

/// The paper's models and jobs, plus the benchmark's own jobs.
struct Paper {
    models: Vec<RobotModel>,
    jobs: Vec<JobSpec>,
}

impl Paper {
    fn load() -> Self {
        let text = std::fs::read_to_string(SCENARIO).expect("paper scenario");
        let scenario = parse_scenario(Path::new(SCENARIO), &text).expect("paper scenario");
        let mut models: Vec<RobotModel> = Vec::new();
        for r in &scenario.robots {
            if !models.iter().any(|m| m.name == r.model.name) {
                models.push(r.model.clone());
            }
        }
        let mut jobs = scenario.jobs.clone();
        let job3c = scenario.job("job3c").expect("job3c");
        // Job 3(c) at 30 units: out of reach of any tower of 6 (the tallest, five L and the
        // M agent, reaches 28), so the search has to prove every layer empty.
        jobs.push(variant(job3c, "job3c-h30", 1, 30));
        // Seven type-1 grippers at 14 units: infeasible, but many teams have seven grippers
        // and are tall enough, so only the tower check (the matching of grippers to
        // positions) rules them out: the worst case left after the bounds.
        jobs.push(variant(job3c, "grip7-h14", 7, 14));
        Self { models, jobs }
    }

    fn model(&self, name: &str) -> &RobotModel {
        self.models
            .iter()
            .find(|m| m.name == name)
            .unwrap_or_else(|| panic!("model {name}"))
    }

    fn job(&self, id: &str) -> &JobSpec {
        self.jobs
            .iter()
            .find(|j| j.id == id)
            .unwrap_or_else(|| panic!("job {id}"))
    }

    fn robot(&self, id: String, model: &str, fleet: Fleet) -> RobotSpec {
        let mut model = self.model(model).clone();
        if fleet == Fleet::PortsPlusOne && model.ports > 0 {
            model.ports += 1;
        }
        RobotSpec {
            id,
            battery_pct: 100.0,
            model,
        }
    }

    fn agent(&self, model: &str, fleet: Fleet) -> RobotSpec {
        self.robot(format!("agent-{model}"), model, fleet)
    }

    /// `n` idle neighbours.
    fn fleet(&self, n: usize, fleet: Fleet) -> Vec<RobotSpec> {
        (0..n)
            .map(|i| {
                let model = CYCLE[i % CYCLE.len()];
                let mut r = self.robot(format!("{model}-{i:04}"), model, fleet);
                if fleet == Fleet::Distinct {
                    for c in &mut r.model.components {
                        c.position[2] = 1 + i as u32;
                    }
                }
                r
            })
            .collect()
    }
}

/// `job` with its manipulation requirement changed to `count` grippers at height `y`.
fn variant(job: &JobSpec, id: &str, count: u32, y: u32) -> JobSpec {
    let mut job = job.clone();
    job.id = id.into();
    for r in &mut job.requirements {
        if r.domain == Domain::Manipulation {
            r.count = count;
            r.position[1] = y;
        }
    }
    job
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fleet {
    /// The paper's models.
    Paper,
    /// No two neighbours alike.
    Distinct,
    /// One more port on every assemblable robot (agent included).
    PortsPlusOne,
}

/// One decision to time, over several fleet sizes.
struct Case {
    /// Criterion group and table label.
    group: String,
    method: Method,
    job: &'static str,
    agent: &'static str,
    options: DecideOptions,
    fleet: Fleet,
    sizes: &'static [usize],
    /// Also a criterion benchmark (slow cases are only in the table).
    criterion: bool,
}

impl Case {
    fn new(
        group: impl Into<String>,
        method: Method,
        job: &'static str,
        agent: &'static str,
        sizes: &'static [usize],
    ) -> Self {
        Self {
            group: group.into(),
            method,
            job,
            agent,
            options: DecideOptions::default(),
            fleet: Fleet::Paper,
            sizes,
            criterion: true,
        }
    }

    /// `collapse_equivalent: false`: no classes and none of the bounds that come with them.
    fn unpruned(mut self) -> Self {
        self.options.collapse_equivalent = false;
        self
    }

    /// Method 1 with capmesh's chained favor.
    fn chained(mut self) -> Self {
        self.options.chain = true;
        self
    }

    fn max_team(mut self, size: usize) -> Self {
        self.options.max_team_size = size;
        self
    }

    fn fleet(mut self, fleet: Fleet) -> Self {
        self.fleet = fleet;
        self
    }

    fn table_only(mut self) -> Self {
        self.criterion = false;
        self
    }
}

/// A case's inputs for one fleet size.
struct Input {
    agent: RobotSpec,
    neighbours: Vec<RobotSpec>,
    job: JobSpec,
}

impl Input {
    fn new(paper: &Paper, case: &Case, n: usize) -> Self {
        Self {
            agent: paper.agent(case.agent, case.fleet),
            neighbours: paper.fleet(n, case.fleet),
            job: paper.job(case.job).clone(),
        }
    }

    fn decide(&self, case: &Case) -> Decision {
        let neighbours: Vec<&RobotSpec> = self.neighbours.iter().collect();
        decide(
            case.method,
            &self.agent,
            &neighbours,
            &self.job,
            &case.options,
        )
    }
}

/// Every timed decision, in table order.
fn cases() -> Vec<Case> {
    use Method::{Active, Passive};
    let mut cases = vec![
        // Method 1: an assembly (L + M) and a partnership.
        Case::new("m1/job3b-L", Passive, "job3b", "L", ALL),
        Case::new("m1/job2-M", Passive, "job2", "M", ALL),
        // Method 2: a 3-robot tower, the paper's Job 5, a job out of reach, and the worst
        // case the bounds leave.
        Case::new("m2/job3c-M", Active, "job3c", "M", ALL),
        Case::new("m2/job5-L", Active, "job5", "L", ALL),
        Case::new("m2/job3c-h30-M", Active, "job3c-h30", "M", ALL),
        Case::new("m2/grip7-h14-M", Active, "grip7-h14", "M", ALL),
        // Method 2 without pruning: every subset of robots.
        Case::new("m2-unpruned/job3c-M", Active, "job3c", "M", TO_100).unpruned(),
        Case::new("m2-unpruned/job3c-M", Active, "job3c", "M", &[1000])
            .unpruned()
            .table_only(),
        Case::new("m2-unpruned/job5-L", Active, "job5", "L", TO_100).unpruned(),
        Case::new("m2-unpruned/job3c-h30-M", Active, "job3c-h30", "M", SMALL).unpruned(),
        Case::new("m2-unpruned/grip7-h14-M", Active, "grip7-h14", "M", SMALL).unpruned(),
        // Method 2 over neighbours that are all different (as real fleets are): identical
        // hardware merges nothing, the job's view of them merges them again.
        Case::new("m2-distinct/job3c-M", Active, "job3c", "M", ALL).fleet(Fleet::Distinct),
        Case::new("m2-distinct/grip7-h14-M", Active, "grip7-h14", "M", ALL).fleet(Fleet::Distinct),
        // Method 1 with capmesh's chained favor: the three-robot towers of Job 3(c) and Job 5
        // that the paper's Method 1 cannot form (Method 2's rows above for comparison).
        Case::new("m1-chain/job3c-M", Passive, "job3c", "M", ALL).chained(),
        Case::new("m1-chain/job5-L", Passive, "job5", "L", ALL).chained(),
        Case::new("m1-chain-distinct/job5-L", Passive, "job5", "L", ALL)
            .chained()
            .fleet(Fleet::Distinct),
    ];
    // Growth with the largest team (agent included), pruned and not.
    for size in 2..=7 {
        cases.push(
            Case::new(
                format!("m2-team/grip7-h14-M/max{size}"),
                Active,
                "grip7-h14",
                "M",
                AT_24,
            )
            .max_team(size),
        );
    }
    for size in 2..=7 {
        let case = Case::new(
            format!("m2-unpruned-team/job3c-h30-M/max{size}"),
            Active,
            "job3c-h30",
            "M",
            AT_24,
        )
        .max_team(size)
        .unpruned();
        cases.push(if size == 7 { case.table_only() } else { case });
    }
    // Growth with ports: one more port on every assemblable robot lets one-port robots
    // stand in the middle of a tower.
    cases.push(
        Case::new("m2-ports+1/grip7-h14-M", Active, "grip7-h14", "M", SMALL)
            .fleet(Fleet::PortsPlusOne),
    );
    cases.push(
        Case::new(
            "m2-unpruned-ports+1/job3c-h30-M",
            Active,
            "job3c-h30",
            "M",
            AT_8,
        )
        .fleet(Fleet::PortsPlusOne)
        .unpruned(),
    );
    cases.push(
        Case::new(
            "m2-unpruned-ports+1/job3c-h30-M",
            Active,
            "job3c-h30",
            "M",
            AT_24,
        )
        .fleet(Fleet::PortsPlusOne)
        .unpruned()
        .table_only(),
    );
    cases
}

fn criterion_benches(c: &mut Criterion, paper: &Paper) {
    for case in cases().into_iter().filter(|c| c.criterion) {
        let mut group = c.benchmark_group(case.group.clone());
        group
            .sample_size(10)
            .warm_up_time(Duration::from_millis(300))
            .measurement_time(Duration::from_secs(1));
        for &n in case.sizes {
            let input = Input::new(paper, &case, n);
            group.bench_with_input(BenchmarkId::from_parameter(n), &input, |b, input| {
                b.iter(|| black_box(input.decide(&case)))
            });
        }
        group.finish();
    }
}

/// Median time of one decision over five batches of at least 20 ms (a single run when one
/// decision takes over a second).
fn time_one(mut run: impl FnMut() -> Decision) -> (Duration, Decision) {
    let start = Instant::now();
    let decision = run();
    let first = start.elapsed();
    if first > Duration::from_secs(1) {
        return (first, decision);
    }
    let reps = (0.02 / first.as_secs_f64().max(1e-9))
        .ceil()
        .clamp(1.0, 1e6) as u32;
    let mut samples: Vec<Duration> = (0..5)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..reps {
                black_box(run());
            }
            start.elapsed() / reps
        })
        .collect();
    samples.sort();
    (samples[2], decision)
}

fn outcome(d: &Decision) -> String {
    match d.mode {
        None => "infeasible".into(),
        Some(mode) if d.stack.is_empty() => format!("{mode} {}", d.helpers.join("+")),
        Some(mode) => format!("{mode} {}", d.stack.join("+")),
    }
}

fn summary(paper: &Paper) {
    let threads = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!();
    println!("Phase 1 decisions, one thread (available parallelism: {threads})");
    println!();
    println!("| case | neighbours | µs per decision | teams checked | decision |");
    println!("|---|---:|---:|---:|---|");
    // `MATCHER_TABLE=<text>`: only the rows whose case name contains it.
    let only = std::env::var("MATCHER_TABLE").unwrap_or_default();
    for case in cases().into_iter().filter(|c| c.group.contains(&only)) {
        for &n in case.sizes {
            let input = Input::new(paper, &case, n);
            let (t, d) = time_one(|| input.decide(&case));
            println!(
                "| {} | {} | {:.1} | {} | {} |",
                case.group,
                n,
                t.as_secs_f64() * 1e6,
                d.teams_checked,
                outcome(&d)
            );
        }
    }
}

fn main() {
    let paper = Paper::load();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flag = |f: &str| args.iter().any(|a| a == f);
    // As criterion decides: without `--bench` (`cargo test --benches`) it only runs every
    // benchmark once as a test, and so the table is left out too.
    let benchmarking = flag("--bench") && !flag("--test") && !flag("--list");
    let filter = args.iter().find(|a| !a.starts_with('-'));

    let mut c = Criterion::default().configure_from_args();
    criterion_benches(&mut c, &paper);
    c.final_summary();

    if benchmarking && filter.is_none_or(|f| f == "summary") {
        summary(&paper);
    }
}
