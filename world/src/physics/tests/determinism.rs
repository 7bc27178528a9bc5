//! The spatial index agrees with every pair, and the same seed gives the same bodies.

use super::*;

#[test]
fn the_spatial_index_gives_the_same_contacts_as_every_pair() {
    use rand::{Rng, SeedableRng};
    for seed in 0..2u64 {
        let mut rng = StdRng::seed_from_u64(seed);
        let cfg = WorldConfig {
            seed,
            ..WorldConfig::default()
        };
        let mut indexed = World::new(cfg.clone());
        let mut pairs = World::with_index_cell(cfg, 1e12);
        for k in 0..120 {
            let spec = robot(&format!("R{k:03}"), ["M1", "S1", "L1", "O1"][k % 4]);
            let pose = [
                rng.random_range(0.0..40.0),
                rng.random_range(0.0..40.0),
                0.0,
            ];
            indexed.add_robot(&spec, pose).unwrap();
            pairs.add_robot(&spec, pose).unwrap();
        }
        for k in 0..8 {
            let table = [rng.random_range(0.0..40.0), rng.random_range(0.0..40.0)];
            for w in [&mut indexed, &mut pairs] {
                w.add_site(&format!("s{k}"), &task(1, 0, 1.0), table, [20.0, 20.0]);
            }
        }
        // The checks themselves, at random points.
        let ids = indexed.robot_ids();
        for _ in 0..300 {
            let id = &ids[rng.random_range(0..ids.len())];
            let p = [rng.random_range(-2.0..42.0), rng.random_range(-2.0..42.0)];
            let to = [
                p[0] + rng.random_range(-0.1..0.1),
                p[1] + rng.random_range(-0.1..0.1),
            ];
            let goal = [rng.random_range(0.0..40.0), rng.random_range(0.0..40.0)];
            let att = [1.0, 0.0];
            assert_eq!(
                indexed.step_allowed(id, p, to),
                pairs.step_allowed(id, p, to),
                "seed {seed}: {id} {p:?} -> {to:?}"
            );
            assert_eq!(
                indexed.force(id, p, att, goal, true),
                pairs.force(id, p, att, goal, true),
                "seed {seed}: {id} at {p:?}"
            );
        }
        // And a whole run of many movers among them: the same bodies, bit for bit.
        // (Goals on free floor: a goal inside an obstacle only tests the walled-in rule.)
        let free = |w: &World, g: [f64; 2]| {
            w.robot_ids().iter().all(|o| dist(g, xz_of(w, o)) >= 1.5)
                && w.tables_near(g, 2.5).is_empty()
        };
        for (k, id) in ids.iter().enumerate().filter(|(k, _)| k % 4 != 3).take(8) {
            let mut goal = [rng.random_range(0.0..40.0), rng.random_range(0.0..40.0)];
            while !free(&indexed, goal) {
                goal = [rng.random_range(0.0..40.0), rng.random_range(0.0..40.0)];
            }
            for w in [&mut indexed, &mut pairs] {
                let _ = w.submit(act(
                    id,
                    k as u64,
                    Command::MoveTo {
                        goal_units: goal,
                        within_units: 0.3,
                    },
                ));
            }
        }
        for _ in 0..250 {
            assert_eq!(indexed.step(), pairs.step(), "seed {seed}");
        }
        for id in &ids {
            assert_eq!(indexed.body(id), pairs.body(id), "seed {seed}: {id}");
        }
    }
}

fn scripted(seed: u64) -> Vec<Body> {
    let mut w = world_seeded(
        seed,
        &[
            ("A", "M1", [-5.0, 0.0]),
            ("B", "M1", [5.0, 0.1]),
            ("C", "L1", [0.0, -4.0]),
        ],
    );
    w.add_site("s", &task(2, 1, 4.0), [0.0, 0.0], [0.0, 8.0]);
    w.submit(move_to("A", [5.0, 0.0], 0.2)).unwrap();
    w.submit(move_to("B", [-5.0, 0.0], 0.2)).unwrap();
    for _ in 0..40 {
        w.step();
    }
    w.submit(move_to("C", [0.0, 4.0], 0.2)).unwrap();
    run(&mut w);
    ["A", "B", "C"]
        .iter()
        .map(|id| w.body(id).unwrap())
        .collect()
}

#[test]
fn the_same_seed_gives_the_same_bodies() {
    assert_eq!(scripted(7), scripted(7));
    // Another seed is another perturbation; it must still arrive.
    for b in scripted(8) {
        assert!(b.battery_pct < 100.0);
    }
}
