//! Unit tests of the physics stub: the builders of worlds and actions here, the tests by
//! what they check in the modules below.

use super::vector::{dist, norm};
use super::*;
use crate::testing::paper;
use capmesh_protocol::wire::{self, Message};
use capmesh_protocol::TaskSpec;

/// A robot of the paper's fleet (`like`), renamed `id`.
fn robot(id: &str, like: &str) -> RobotSpec {
    let mut r = paper().robot(like).unwrap().clone();
    r.id = id.to_string();
    r.battery_pct = 100.0;
    r
}

fn world_with(robots: &[(&str, &str, [f64; 2])]) -> World {
    world_seeded(0, robots)
}

fn world_seeded(seed: u64, robots: &[(&str, &str, [f64; 2])]) -> World {
    let mut w = World::new(WorldConfig {
        seed,
        ..WorldConfig::default()
    });
    for (id, like, at) in robots {
        w.add_robot(&robot(id, like), [at[0], at[1], 0.0]).unwrap();
    }
    w
}

fn act(robot: &str, action_id: u64, command: Command) -> Act {
    Act {
        robot: robot.to_string(),
        action_id,
        command,
    }
}

fn move_to(robot: &str, goal: [f64; 2], within: f64) -> Act {
    act(
        robot,
        1,
        Command::MoveTo {
            goal_units: goal,
            within_units: within,
        },
    )
}

fn task(boxes: u32, hot: u32, height: f64) -> TaskSpec {
    TaskSpec {
        boxes,
        hot_boxes: hot,
        table_height_units: height,
    }
}

/// Steps until nothing acts; every step calls `each`. Returns the outcomes by robot.
fn run_with(w: &mut World, mut each: impl FnMut(&World)) -> BTreeMap<String, Outcome> {
    let mut out = BTreeMap::new();
    for _ in 0..100_000 {
        if !w.busy() {
            return out;
        }
        for o in w.step() {
            out.insert(o.robot.clone(), o);
        }
        each(w);
    }
    panic!("the world never went idle");
}

fn run(w: &mut World) -> BTreeMap<String, Outcome> {
    run_with(w, |_| {})
}

/// Submits and runs one action to its end; `Err` for an immediate failure.
fn one(w: &mut World, a: Act) -> Result<Outcome, String> {
    let robot = a.robot.clone();
    w.submit(a).map_err(|o| o.error.unwrap())?;
    Ok(run(w).remove(&robot).unwrap())
}

fn xz_of(w: &World, id: &str) -> [f64; 2] {
    let b = w.body(id).unwrap();
    [b.pose[0], b.pose[1]]
}

mod actions;
mod bodies;
mod determinism;
mod driving;
