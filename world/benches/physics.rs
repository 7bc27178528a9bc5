//! The physics stub's cost per step on a large floor: `--robots` robots (default 1000) of
//! the paper's models, placed uniformly at random as `capmesh sim --robots N` places them
//! (25 square units of floor per robot), one job table beside each of `--movers` of them
//! (default 50), and those movers all driving at once to a goal 10 to 25 units away. The
//! world then steps until every move has ended (or `--steps`); the bench prints the wall
//! time per step while moves run, the time to submit the moves (planning their ways), and
//! how the moves ended. It uses only the world's public API, so the same file measures
//! older versions of the stub too.
//!
//! ```sh
//! cargo bench -p capmesh-world --bench physics                    # 1000 robots, 50 movers
//! cargo bench -p capmesh-world --bench physics -- --robots 200 --movers 20 --reps 5
//! ```

use capmesh_core::spec::parse_scenario;
use capmesh_protocol::messages::robot_to_driver::{Act, Command};
use capmesh_protocol::{Domain, RobotSpec, TaskSpec};
use capmesh_world::physics::{World, WorldConfig};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::time::Instant;

struct Args {
    robots: usize,
    movers: usize,
    steps: u64,
    reps: usize,
    seed: u64,
}

fn args() -> Args {
    let mut a = Args {
        robots: 1000,
        movers: 50,
        steps: 2000,
        reps: 3,
        seed: 1,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = |name: &str| -> u64 {
            it.next()
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("{name} takes a number"))
        };
        match flag.as_str() {
            "--robots" => a.robots = value("--robots") as usize,
            "--movers" => a.movers = value("--movers") as usize,
            "--steps" => a.steps = value("--steps"),
            "--reps" => a.reps = (value("--reps") as usize).max(1),
            "--seed" => a.seed = value("--seed"),
            // cargo bench passes --bench.
            _ => {}
        }
    }
    a
}

/// The scenario's robots, then copies cycling through them (as the orchestrator's fill).
fn fleet(n: usize) -> Vec<RobotSpec> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../orchestrator/scenarios/paper.toml");
    let text = std::fs::read_to_string(&path).expect("the paper's scenario");
    let robots = parse_scenario(&path, &text).expect("it parses").robots;
    let mut out: Vec<RobotSpec> = robots.iter().take(n).cloned().collect();
    let mut k = 1;
    while out.len() < n {
        for r in &robots {
            if out.len() == n {
                break;
            }
            let mut copy = r.clone();
            copy.id = format!("{}-{k}", r.id);
            out.push(copy);
        }
        k += 1;
    }
    out
}

struct Run {
    submit_ms: f64,
    steps: u64,
    step_us: f64,
    arrived: usize,
    failed: usize,
    running: usize,
    first_failure: Option<String>,
}

fn once(a: &Args, rep: usize) -> Run {
    let side = (a.robots.max(1) as f64 * 25.0).sqrt();
    let mut rng = StdRng::seed_from_u64(a.seed + rep as u64);
    let mut w = World::new(WorldConfig {
        seed: a.seed,
        ..WorldConfig::default()
    });
    let mut drivers = Vec::new();
    for spec in fleet(a.robots) {
        let x = rng.random_range(0.0..side);
        let z = rng.random_range(0.0..side);
        let heading = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        w.add_robot(&spec, [x, z, heading]).expect("a new robot");
        let drives = spec
            .model
            .components
            .iter()
            .any(|c| c.domain == Domain::Locomotion)
            && spec.model.speed_units_per_s > 0.0;
        if drives {
            drivers.push((spec.id.clone(), [x, z]));
        }
    }
    let task = TaskSpec {
        boxes: 1,
        hot_boxes: 0,
        table_height_units: 1.0,
    };
    let mut moves = Vec::new();
    for (k, (id, at)) in drivers.iter().take(a.movers).enumerate() {
        let around = |rng: &mut StdRng, near: f64, far: f64| {
            let angle = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let d = rng.random_range(near..far);
            [
                (at[0] + d * angle.cos()).clamp(2.0, side - 2.0),
                (at[1] + d * angle.sin()).clamp(2.0, side - 2.0),
            ]
        };
        let table = around(&mut rng, 2.0, 4.0);
        let place = around(&mut rng, 6.0, 12.0);
        w.add_site(&format!("job{k}"), &task, table, place);
        moves.push(Act {
            robot: id.clone(),
            action_id: k as u64 + 1,
            command: Command::MoveTo {
                goal_units: around(&mut rng, 10.0, 25.0),
                within_units: 0.3,
            },
        });
    }
    let started = Instant::now();
    let mut failed = 0;
    let mut first_failure = None;
    let mut submitted = 0;
    for m in moves {
        match w.submit(m) {
            Ok(()) => submitted += 1,
            Err(o) => {
                failed += 1;
                first_failure = first_failure.or(o.error);
            }
        }
    }
    let submit_ms = started.elapsed().as_secs_f64() * 1e3;
    let mut arrived = 0;
    let mut ended_failed = 0;
    let mut steps = 0;
    let started = Instant::now();
    while w.busy() && steps < a.steps {
        for o in w.step() {
            match o.error {
                None => arrived += 1,
                Some(e) => {
                    ended_failed += 1;
                    first_failure = first_failure.or(Some(e));
                }
            }
        }
        steps += 1;
    }
    let step_us = started.elapsed().as_secs_f64() * 1e6 / steps.max(1) as f64;
    Run {
        submit_ms,
        steps,
        step_us,
        arrived,
        failed: failed + ended_failed,
        running: submitted - arrived - ended_failed,
        first_failure,
    }
}

fn main() {
    let a = args();
    println!(
        "physics stub: {} robots, {} driving at once, up to {} steps, {} rep(s)",
        a.robots, a.movers, a.steps, a.reps
    );
    println!(
        "{:>4} {:>10} {:>7} {:>10} {:>8} {:>7} {:>8}",
        "rep", "submit_ms", "steps", "us/step", "arrived", "failed", "running"
    );
    let mut per_step = Vec::new();
    for rep in 0..a.reps {
        let r = once(&a, rep);
        println!(
            "{:>4} {:>10.2} {:>7} {:>10.1} {:>8} {:>7} {:>8}",
            rep, r.submit_ms, r.steps, r.step_us, r.arrived, r.failed, r.running
        );
        if let Some(e) = r.first_failure {
            println!("     first failure: {e}");
        }
        per_step.push(r.step_us);
    }
    per_step.sort_by(f64::total_cmp);
    println!(
        "median {:.1} us per step ({:.2} us per mover-step)",
        per_step[per_step.len() / 2],
        per_step[per_step.len() / 2] / a.movers.max(1) as f64
    );
}
