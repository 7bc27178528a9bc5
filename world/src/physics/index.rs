//! The spatial index of the floor: a uniform grid of square cells that holds every robot's
//! and every table's floor point, so that the obstacle checks of a driving robot (its
//! forces, its hard limits, a detach spot, the planner's map) look at the cells around it
//! instead of at every body in the world.
//!
//! A query returns the ids whose point lies in a cell that the query's square touches: a
//! superset of the ids within the radius, sorted, so that the caller's exact distance test
//! and its sums run in the same order as a pass over every body in id order would (the
//! world stays deterministic, bit for bit, whatever the cell size).

use std::collections::HashMap;

type Key = (i64, i64);

/// Points by id in square cells of one size (see the module documentation).
#[derive(Debug, Clone)]
pub(super) struct Grid {
    cell_units: f64,
    cells: HashMap<Key, Vec<String>>,
    at: HashMap<String, ([f64; 2], Key)>,
}

impl Grid {
    /// An empty grid of cells `cell_units` wide (at least 0.1).
    pub(super) fn new(cell_units: f64) -> Grid {
        let cell_units = if cell_units.is_finite() {
            cell_units.max(0.1)
        } else {
            1.0
        };
        Grid {
            cell_units,
            cells: HashMap::new(),
            at: HashMap::new(),
        }
    }

    fn key(&self, p: [f64; 2]) -> Key {
        // Saturating casts: a point far off the floor lands in the outermost cell.
        (
            (p[0] / self.cell_units).floor() as i64,
            (p[1] / self.cell_units).floor() as i64,
        )
    }

    /// Puts `id` at `p`, moving it if it was elsewhere.
    pub(super) fn put(&mut self, id: &str, p: [f64; 2]) {
        let key = self.key(p);
        if let Some((old_p, old_key)) = self.at.get_mut(id) {
            *old_p = p;
            if *old_key == key {
                return;
            }
            let old = *old_key;
            *old_key = key;
            if let Some(ids) = self.cells.get_mut(&old) {
                ids.retain(|i| i != id);
                if ids.is_empty() {
                    self.cells.remove(&old);
                }
            }
        } else {
            self.at.insert(id.to_string(), (p, key));
        }
        let ids = self.cells.entry(key).or_default();
        // Kept sorted: a query merges a few short sorted lists.
        let at = ids.partition_point(|i| i.as_str() < id);
        ids.insert(at, id.to_string());
    }

    /// Takes `id` out; true when it was in.
    pub(super) fn remove(&mut self, id: &str) -> bool {
        let Some((_, key)) = self.at.remove(id) else {
            return false;
        };
        if let Some(ids) = self.cells.get_mut(&key) {
            ids.retain(|i| i != id);
            if ids.is_empty() {
                self.cells.remove(&key);
            }
        }
        true
    }

    /// Where `id` is.
    #[cfg(test)]
    pub(super) fn point(&self, id: &str) -> Option<[f64; 2]> {
        self.at.get(id).map(|(p, _)| *p)
    }

    /// How many ids it holds.
    #[cfg(test)]
    pub(super) fn len(&self) -> usize {
        self.at.len()
    }

    /// Every id whose point may lie within `radius` of `p` (those in the cells the square
    /// `p ± radius` touches), sorted, each once.
    pub(super) fn near(&self, p: [f64; 2], radius: f64) -> Vec<&str> {
        let radius = if radius.is_finite() {
            radius.max(0.0)
        } else {
            0.0
        };
        self.within_box(
            [p[0] - radius, p[1] - radius],
            [p[0] + radius, p[1] + radius],
        )
    }

    /// Every id whose point may lie in the box `min..max` (those in the cells it touches),
    /// sorted, each once.
    pub(super) fn within_box(&self, min: [f64; 2], max: [f64; 2]) -> Vec<&str> {
        let (lo, hi) = (self.key(min), self.key(max));
        let span =
            (hi.0.saturating_sub(lo.0) as u128 + 1) * (hi.1.saturating_sub(lo.1) as u128 + 1);
        let mut out: Vec<&str> = Vec::new();
        if span > self.cells.len() as u128 {
            // A box wider than the occupied floor: walk the occupied cells instead.
            for (key, ids) in &self.cells {
                if (lo.0..=hi.0).contains(&key.0) && (lo.1..=hi.1).contains(&key.1) {
                    out.extend(ids.iter().map(String::as_str));
                }
            }
        } else {
            for x in lo.0..=hi.0 {
                for z in lo.1..=hi.1 {
                    if let Some(ids) = self.cells.get(&(x, z)) {
                        out.extend(ids.iter().map(String::as_str));
                    }
                }
            }
        }
        out.sort_unstable();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    #[test]
    fn near_holds_every_point_within_the_radius_and_follows_moves() {
        let mut rng = StdRng::seed_from_u64(3);
        let mut g = Grid::new(2.3);
        let mut truth = std::collections::BTreeMap::new();
        for i in 0..400 {
            let p = [rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0)];
            let id = format!("R{i:03}");
            g.put(&id, p);
            truth.insert(id, p);
        }
        // Move a quarter of them, remove a few.
        for (k, (id, p)) in truth.iter_mut().enumerate() {
            if k % 4 == 0 {
                *p = [
                    p[0] + rng.random_range(-5.0..5.0),
                    p[1] + rng.random_range(-5.0..5.0),
                ];
                g.put(id, *p);
            }
        }
        let gone: Vec<String> = truth.keys().skip(1).step_by(37).cloned().collect();
        for id in &gone {
            assert!(g.remove(id));
            truth.remove(id);
        }
        assert!(!g.remove(&gone[0]));
        assert_eq!(g.len(), truth.len());
        for _ in 0..300 {
            let q = [rng.random_range(-40.0..40.0), rng.random_range(-40.0..40.0)];
            let r = rng.random_range(0.0..8.0);
            let got = g.near(q, r);
            let mut sorted = got.clone();
            sorted.dedup();
            assert_eq!(sorted, got, "sorted, each once");
            for (id, p) in &truth {
                assert_eq!(g.point(id), Some(*p));
                let d = (p[0] - q[0]).hypot(p[1] - q[1]);
                if d <= r {
                    assert!(
                        got.contains(&id.as_str()),
                        "{id} at {d} of {q:?} missing (r {r})"
                    );
                }
            }
        }
        // A box wider than the floor walks the occupied cells and finds everyone.
        assert_eq!(g.near([0.0, 0.0], 1e9).len(), truth.len());
    }
}
