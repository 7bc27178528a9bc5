//! Where a simulated fleet stands: robots drawn from the scenario's models, placed on a
//! square floor from a seed, each with the neighbourhood scopes of its grid cell.
//!
//! The floor grows with the fleet so that density stays the same
//! (`area_per_robot_units2`), and the communication range is the cell size of
//! [`capmesh_protocol::keys`]' scope grid: a robot listens on its own cell and asks its own
//! cell and the eight around it ([`Scopes::cell`]), so it hears, and is heard by, exactly the
//! robots of the 3 x 3 cells around it, whatever the fleet's size.

use crate::local_fleet::Member;
use capmesh_agent::robot::Scopes;
use capmesh_protocol::keys::cell_of;
use capmesh_protocol::RobotSpec;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// How a fleet is laid out.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Floor area per robot, in square units.
    pub area_per_robot_units2: f64,
    /// Communication range: the side of a scope cell, in units.
    pub comm_range_units: f64,
    /// Seed of the placement.
    pub seed: u64,
}

impl Default for Layout {
    fn default() -> Self {
        Self {
            area_per_robot_units2: 25.0,
            comm_range_units: 10.0,
            seed: 1,
        }
    }
}

/// The scenario's robots, then (up to `n`) more robots cycling through the scenario's
/// robots' models, with ids `<id>-<k>`. Fewer than the scenario's robots keeps the first `n`.
pub fn fill(robots: &[RobotSpec], n: usize) -> Vec<RobotSpec> {
    let mut out: Vec<RobotSpec> = robots.iter().take(n).cloned().collect();
    let mut k = 1;
    while out.len() < n && !robots.is_empty() {
        for r in robots {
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

/// The side of the square floor for `n` robots, in units.
pub fn floor_side_units(n: usize, layout: &Layout) -> f64 {
    (n.max(1) as f64 * layout.area_per_robot_units2).sqrt()
}

/// Places robots uniformly at random on the floor (deterministic for a seed) and gives each
/// its scopes.
pub fn place(robots: Vec<RobotSpec>, layout: &Layout) -> Vec<Member> {
    let side = floor_side_units(robots.len(), layout);
    let mut rng = StdRng::seed_from_u64(layout.seed);
    robots
        .into_iter()
        .map(|spec| {
            let x = rng.random_range(0.0..side);
            let y = rng.random_range(0.0..side);
            let heading = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let (cx, cy) = cell_of(x, y, layout.comm_range_units);
            Member {
                spec,
                scopes: Scopes::cell(cx, cy),
                pose: [x, y, heading],
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use capmesh_agent::spec::load_scenario;
    use std::path::Path;

    #[test]
    fn fill_and_place_are_deterministic() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/paper.toml");
        let s = load_scenario(&path).unwrap();
        let fleet = fill(&s.robots, 30);
        assert_eq!(fleet.len(), 30);
        assert_eq!(fleet[12].id, "B1-1");
        assert_eq!(fleet[29].id, "M3-2");
        let few = fill(&s.robots, 3);
        assert_eq!(
            few.iter().map(|r| r.id.as_str()).collect::<Vec<_>>(),
            ["B1", "B2", "L1"]
        );
        let a = place(fleet.clone(), &Layout::default());
        let b = place(fleet, &Layout::default());
        assert_eq!(
            a.iter().map(|m| m.pose).collect::<Vec<_>>(),
            b.iter().map(|m| m.pose).collect::<Vec<_>>()
        );
        let side = floor_side_units(30, &Layout::default());
        for m in &a {
            assert!((0.0..side).contains(&m.pose[0]) && (0.0..side).contains(&m.pose[1]));
            assert!(m.scopes.ask.contains(&m.scopes.own));
            assert_eq!(m.scopes.ask.len(), 9);
            assert!(m.scopes.hears(&m.scopes));
        }
    }
}
