//! `capmesh bench physics`: the physics stub's cost per step on a large floor, with no mesh.
//! `--robots` robots (default 1000) drawn from the scenario's are placed as `capmesh sim
//! --robots N` places them (`placement::place`, 25 square units of floor per robot); a job
//! site (its table and place) is laid out beside each of `--movers` robots that can drive
//! (default 50), the first in id order, and those movers are all sent at once to a goal 10
//! to 25 units away on free floor. The world then steps until every move has ended (or `--steps`); the
//! bench prints, per repetition (each placed from its own seed), the wall time of
//! submitting the moves (planning their ways), the wall time per step while moves run, and
//! how the moves ended. It uses only the world's public API (`World::add_robot`,
//! `add_site`, `submit`, `step`), so the same file measures older versions of the stub.

use crate::placement::{self, Layout};
use anyhow::{Context, Result};
use capmesh_agent::spec::load_scenario;
use capmesh_protocol::messages::robot_to_driver::{Act, Command};
use capmesh_protocol::{Domain, TaskSpec};
use capmesh_world::physics::{World, WorldConfig};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `capmesh bench physics`.
#[derive(clap::Args, Debug, Clone)]
pub struct PhysicsArgs {
    /// Scenario file: the robots the floor is filled with.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// Robots on the floor.
    #[arg(long, default_value_t = 1000)]
    pub robots: usize,
    /// Robots driving at once.
    #[arg(long, default_value_t = 50)]
    pub movers: usize,
    /// The most steps per repetition.
    #[arg(long, default_value_t = 2000)]
    pub steps: u64,
    /// Repetitions, each on a floor placed from its own seed (seed, seed + 1, ...).
    #[arg(long, default_value_t = 3)]
    pub reps: u64,
    /// The first repetition's seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// One repetition's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Rep {
    /// Wall ms to submit every move.
    pub submit_ms: f64,
    /// Steps taken.
    pub steps: u64,
    /// Wall µs per step.
    pub step_us: f64,
    /// Moves that ended at their goal.
    pub arrived: usize,
    /// Moves refused or failed.
    pub failed: usize,
    /// Moves still running after `--steps`.
    pub running: usize,
    /// The first failure's reason.
    pub first_failure: Option<String>,
}

/// Runs `capmesh bench physics`.
pub fn run(args: PhysicsArgs) -> Result<()> {
    let scenario = load_scenario(&args.scenario)?;
    if args.robots == 0 {
        anyhow::bail!("--robots: at least one robot");
    }
    println!(
        "physics stub: {} robots, {} driving at once, up to {} steps of {} s, {} rep(s)",
        args.robots,
        args.movers,
        args.steps,
        WorldConfig::default().dt_s,
        args.reps
    );
    println!(
        "{:>4} {:>10} {:>7} {:>10} {:>8} {:>7} {:>8}",
        "seed", "submit_ms", "steps", "us/step", "arrived", "failed", "running"
    );
    let mut per_step = Vec::new();
    for k in 0..args.reps.max(1) {
        let seed = args.seed + k;
        let r = once(&scenario.robots, &args, seed).context("a repetition")?;
        println!(
            "{:>4} {:>10.2} {:>7} {:>10.1} {:>8} {:>7} {:>8}",
            seed, r.submit_ms, r.steps, r.step_us, r.arrived, r.failed, r.running
        );
        if let Some(e) = &r.first_failure {
            println!("     first failure: {e}");
        }
        per_step.push(r.step_us);
    }
    per_step.sort_by(f64::total_cmp);
    let median = per_step[per_step.len() / 2];
    println!(
        "median {median:.1} us per step ({:.2} us per mover and step)",
        median / args.movers.max(1) as f64
    );
    Ok(())
}

/// One repetition on a floor placed from `seed`.
pub fn once(robots: &[capmesh_protocol::RobotSpec], args: &PhysicsArgs, seed: u64) -> Result<Rep> {
    let layout = Layout {
        seed,
        ..Layout::default()
    };
    let side = placement::floor_side_units(args.robots, &layout);
    let members = placement::place(placement::fill(robots, args.robots), &layout);
    let mut w = World::new(WorldConfig {
        seed,
        ..WorldConfig::default()
    });
    let mut drivers = Vec::new();
    for m in &members {
        w.add_robot(&m.spec, m.pose)
            .map_err(|e| anyhow::anyhow!("robot {}: {e}", m.spec.id))?;
        let drives = m
            .spec
            .model
            .components
            .iter()
            .any(|c| c.domain == Domain::Locomotion)
            && m.spec.model.speed_units_per_s > 0.0;
        if drives {
            drivers.push((m.spec.id.clone(), [m.pose[0], m.pose[1]]));
        }
    }
    drivers.sort_by(|a, b| a.0.cmp(&b.0));
    let task = TaskSpec {
        boxes: 1,
        hot_boxes: 0,
        table_height_units: 1.0,
    };
    let mut rng = StdRng::seed_from_u64(seed);
    let around = |rng: &mut StdRng, at: [f64; 2], near: f64, far: f64| {
        let angle = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let d = rng.random_range(near..far);
        [
            (at[0] + d * angle.cos()).clamp(2.0, side - 2.0),
            (at[1] + d * angle.sin()).clamp(2.0, side - 2.0),
        ]
    };
    let movers: Vec<(String, [f64; 2])> = drivers.into_iter().take(args.movers).collect();
    let mut tables = Vec::new();
    for (k, (_, at)) in movers.iter().enumerate() {
        let table = around(&mut rng, *at, 2.0, 4.0);
        let place = around(&mut rng, *at, 6.0, 12.0);
        w.add_site(&format!("job{k}"), &task, table, place);
        tables.push(table);
    }
    // Goals on free floor: no robot within 1.5, no table within 2.5 (a goal on an obstacle
    // would be a test of the walled-in rule, not of driving).
    let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let free = |g: [f64; 2]| {
        members.iter().all(|m| d(g, [m.pose[0], m.pose[1]]) >= 1.5)
            && tables.iter().all(|t| d(g, *t) >= 2.5)
    };
    let mut moves = Vec::new();
    for (k, (id, at)) in movers.iter().enumerate() {
        let mut goal = around(&mut rng, *at, 10.0, 25.0);
        for _ in 0..100 {
            if free(goal) {
                break;
            }
            goal = around(&mut rng, *at, 10.0, 25.0);
        }
        moves.push(Act {
            robot: id.clone(),
            action_id: k as u64 + 1,
            command: Command::MoveTo {
                goal_units: goal,
                within_units: 0.3,
            },
        });
    }
    let mut failed = 0;
    let mut first_failure = None;
    let mut submitted = 0;
    let started = Instant::now();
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
    let (mut arrived, mut ended_failed, mut steps) = (0, 0, 0);
    let started = Instant::now();
    while w.busy() && steps < args.steps {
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
    Ok(Rep {
        submit_ms,
        steps,
        step_us,
        arrived,
        failed: failed + ended_failed,
        running: submitted - arrived - ended_failed,
        first_failure,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn movers_on_a_small_floor_arrive() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/paper.toml");
        let scenario = load_scenario(&path).unwrap();
        let args = PhysicsArgs {
            scenario: path,
            robots: 60,
            movers: 6,
            steps: 4000,
            reps: 1,
            seed: 3,
        };
        let r = once(&scenario.robots, &args, 3).unwrap();
        assert_eq!(
            (r.arrived, r.failed, r.running),
            (6, 0, 0),
            "{:?}",
            r.first_failure
        );
        assert!(r.steps > 0 && r.step_us > 0.0);
    }
}
