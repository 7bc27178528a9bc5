//! Where a job's site stands on the floor: [`SiteRules::draw`] places job `n`'s table near
//! the agent it is given to (a job arrives at the robot where the work is, so helpers come to
//! it) and its place [`MIN_TABLE_TO_PLACE_UNITS`] to twice that from the table, both drawn
//! from a seed and `n`, so the same seed lays out the same sites in `capmesh sim` and in
//! `capmesh world`.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// The nearest a job's place is to its table.
pub const MIN_TABLE_TO_PLACE_UNITS: f64 = 6.0;

/// How sites are drawn on a square floor.
#[derive(Debug, Clone, PartialEq)]
pub struct SiteRules {
    /// The side of the square floor, in units (at least twice [`MIN_TABLE_TO_PLACE_UNITS`]
    /// is used).
    pub floor_side_units: f64,
    /// The seed of every draw.
    pub seed: u64,
    /// A job's table stands this near its agent (`None`: anywhere on the floor).
    pub from_agent_units: Option<f64>,
}

impl Default for SiteRules {
    fn default() -> Self {
        Self {
            floor_side_units: 20.0,
            seed: 1,
            from_agent_units: Some(4.0),
        }
    }
}

impl SiteRules {
    /// Where job `n`'s table and place stand: the table 2 units (so it does not stand on the
    /// agent) to [`SiteRules::from_agent_units`] from the agent at `agent_at`, the place
    /// [`MIN_TABLE_TO_PLACE_UNITS`] to twice that from the table, both on the floor with a
    /// margin of 2 units; anywhere on the floor when there is no agent to be near.
    pub fn draw(&self, n: u64, agent_at: Option<[f64; 2]>) -> ([f64; 2], [f64; 2]) {
        let mut rng = StdRng::seed_from_u64(self.seed ^ n.wrapping_mul(0x9e37_79b9));
        let side = if self.floor_side_units.is_finite() {
            self.floor_side_units.max(MIN_TABLE_TO_PLACE_UNITS * 2.0)
        } else {
            MIN_TABLE_TO_PLACE_UNITS * 2.0
        };
        let margin = 2.0;
        let clamp = |v: f64| v.clamp(margin, side - margin);
        let mut around = |at: [f64; 2], near: f64, far: f64| {
            let angle = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let d = rng.random_range(near..far);
            [at[0] + d * angle.cos(), at[1] + d * angle.sin()]
        };
        let on_floor = |c: [f64; 2]| c == [clamp(c[0]), clamp(c[1])];
        let centre = [side / 2.0, side / 2.0];
        let agent_at = agent_at.filter(|a| a.iter().all(|v| v.is_finite()));
        let (at, near, far) = match (agent_at, self.from_agent_units) {
            (Some(at), Some(r)) if r.is_finite() => (at, 2.0, r.max(2.5)),
            _ => (centre, 0.0, side / 2.0 - margin),
        };
        let mut table = [clamp(at[0]), clamp(at[1])];
        for _ in 0..256 {
            let c = around(at, near, far);
            if on_floor(c) {
                table = c;
                break;
            }
        }
        let mut place = [clamp(table[0] + MIN_TABLE_TO_PLACE_UNITS), clamp(table[1])];
        for _ in 0..256 {
            let c = around(
                table,
                MIN_TABLE_TO_PLACE_UNITS,
                2.0 * MIN_TABLE_TO_PLACE_UNITS,
            );
            if on_floor(c) {
                place = c;
                break;
            }
        }
        (table, place)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sites_stand_near_the_agent_on_the_floor_and_repeat_with_the_seed() {
        let rules = SiteRules::default();
        let agent = [10.0, 10.0];
        for n in 1..50 {
            let (table, place) = rules.draw(n, Some(agent));
            assert_eq!((table, place), rules.draw(n, Some(agent)), "job {n}");
            let d = (table[0] - agent[0]).hypot(table[1] - agent[1]);
            let tp = (table[0] - place[0]).hypot(table[1] - place[1]);
            assert!(
                (2.0..=4.0).contains(&d),
                "job {n}: table {d} from the agent"
            );
            assert!(
                (6.0..=12.0).contains(&tp),
                "job {n}: place {tp} from the table"
            );
            for v in table.iter().chain(&place) {
                assert!((2.0..=18.0).contains(v), "job {n}: {table:?} {place:?}");
            }
        }
        // An agent in a corner: the site stays on the floor.
        let (table, place) = rules.draw(3, Some([0.5, 0.5]));
        for v in table.iter().chain(&place) {
            assert!((2.0..=18.0).contains(v), "{table:?} {place:?}");
        }
        let (anywhere, _) = rules.draw(1, None);
        assert!(anywhere.iter().all(|v| (2.0..=18.0).contains(v)));
        let other = SiteRules {
            seed: 2,
            ..SiteRules::default()
        };
        assert_ne!(other.draw(1, Some(agent)), rules.draw(1, Some(agent)));
    }
}
