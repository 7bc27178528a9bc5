//! Bodies on the floor: platform edges, batteries, one action at a time, snapshots.

use super::*;

#[test]
fn platform_edges_stop_robots_and_lift_them() {
    let wall = |h: f64| Platform {
        min: [-1.0, -100.0],
        max: [1.0, 100.0],
        height_units: h,
    };
    // M1 driven from x = -5 to x = 5 across a wall `h` high: the world, the outcomes and the
    // highest M1's base got on the way.
    let across_a_wall = |h: f64| {
        let mut w = World::new(WorldConfig {
            platforms: vec![wall(h)],
            ..WorldConfig::default()
        });
        w.add_robot(&robot("M1", "M1"), [-5.0, 0.0, 0.0]).unwrap();
        w.submit(move_to("M1", [5.0, 0.0], 0.3)).unwrap();
        let mut highest = 0.0f64;
        let out = run_with(&mut w, |w| {
            highest = highest.max(w.body("M1").unwrap().base_height_units)
        });
        (w, out, highest)
    };
    let (w, out, highest) = across_a_wall(1.0);
    // A wall 200 units long: no way around it on the planner's map.
    let e = out["M1"].error.clone().unwrap();
    assert!(e.contains("finds no way") && e.contains("M1"), "{e}");
    assert_eq!(highest, 0.0);
    assert!(xz_of(&w, "M1")[0] < -1.0);

    // A low step is no obstacle.
    let (_, out, highest) = across_a_wall(0.2);
    assert_eq!(out["M1"].error, None, "{:?}", out["M1"]);
    assert_eq!(highest, 0.2);

    // On a platform of height 1, M reaches 1 + 3 = 4.
    let mut w = World::new(WorldConfig {
        platforms: vec![Platform {
            min: [-10.0, -10.0],
            max: [-1.0, 10.0],
            height_units: 1.0,
        }],
        ..WorldConfig::default()
    });
    w.add_robot(&robot("M1", "M1"), [-1.5, 0.0, 0.0]).unwrap();
    w.add_robot(&robot("M2", "M1"), [1.5, 0.0, 0.0]).unwrap();
    w.add_site("s", &task(2, 0, 4.0), [0.0, 0.0], [0.0, 10.0]);
    assert_eq!(w.body("M1").unwrap().base_height_units, 1.0);
    let grasp = |r: &str, b: &str| {
        act(
            r,
            1,
            Command::Grasp {
                component: 1,
                object: b.into(),
            },
        )
    };
    let e = one(&mut w, grasp("M2", "s.box2")).unwrap_err();
    assert!(e.contains("too high"), "{e}");
    assert_eq!(one(&mut w, grasp("M1", "s.box1")).unwrap().error, None);
}

#[test]
fn batteries_drain_with_driving_and_acting() {
    let mut w = world_with(&[("M1", "M1", [0.0, 0.0])]);
    one(&mut w, move_to("M1", [10.0, 0.0], 0.0)).unwrap();
    let used = 100.0 - w.body("M1").unwrap().battery_pct;
    assert!((1.0 - 1e-9..1.05).contains(&used), "{used}");
    assert_eq!(w.take_battery_crossings(), vec!["M1".to_string()]);
    assert!(w.take_battery_crossings().is_empty());
    one(&mut w, act("M1", 2, Command::Detect { component: 0 })).unwrap();
    let after = w.body("M1").unwrap().battery_pct;
    assert!((100.0 - used - 0.2 - after).abs() < 1e-9);
    assert!(w.set_battery("M1", 0.0));
    let e = one(&mut w, move_to("M1", [0.0, 0.0], 0.1)).unwrap_err();
    assert!(e.contains("battery is empty"), "{e}");
    // A battery that runs out stops the robot.
    w.set_battery("M1", 0.05);
    let o = one(&mut w, move_to("M1", [0.0, 0.0], 0.1)).unwrap();
    assert!(o.error.unwrap().contains("battery is empty"));
    assert_eq!(o.body.battery_pct, 0.0);
}

#[test]
fn one_action_at_a_time() {
    let mut w = world_with(&[("M1", "M1", [0.0, 0.0])]);
    w.submit(move_to("M1", [10.0, 0.0], 0.1)).unwrap();
    let e = w
        .submit(act("M1", 9, Command::Detect { component: 0 }))
        .unwrap_err();
    assert_eq!(e.action_id, 9);
    assert!(e.error.unwrap().contains("already acting (action 1)"));
    assert!(w.busy());
}

#[test]
fn snapshots_are_chunked_and_carry_changes_only() {
    let mut w = World::new(WorldConfig::default());
    for i in 0..25 {
        w.add_robot(
            &robot(&format!("R{i:02}"), "M1"),
            [2.0 * f64::from(i), 5.0, 0.0],
        )
        .unwrap();
    }
    w.add_site("s", &task(3, 1, 4.0), [0.0, 0.0], [5.0, 0.0]);
    let chunks = w.snapshots(10);
    assert_eq!(chunks.len(), 3);
    assert_eq!(chunks.iter().map(|c| c.bodies.len()).sum::<usize>(), 25);
    assert_eq!(chunks[0].objects.len(), 6);
    assert_eq!(chunks[0].relations.len(), 5);
    assert!(chunks[1..].iter().all(|c| c.objects.is_empty()));
    for c in &chunks {
        let bytes = wire::encode(&Message::Snapshot(c.clone())).unwrap();
        assert!(bytes.len() <= SNAPSHOT_BUDGET_BYTES);
    }
    assert!(!w.has_changes());
    let again = w.snapshots(10);
    assert_eq!(again.len(), 1);
    assert!(again[0].bodies.is_empty() && again[0].objects.len() == 6);
    w.submit(move_to("R03", [6.0, 9.0], 0.1)).unwrap();
    w.step();
    let moved = w.snapshots(10);
    let ids: Vec<&str> = moved[0].bodies.iter().map(|b| b.robot.as_str()).collect();
    assert_eq!(ids, vec!["R03"]);
    // Many bodies stay under the byte budget whatever the count per message.
    for i in 0..1500 {
        w.add_robot(
            &robot(&format!("Q{i:04}"), "M1"),
            [f64::from(i), -50.0, 0.0],
        )
        .unwrap();
    }
    let chunks = w.snapshots(10_000);
    assert!(chunks.len() > 1);
    for c in &chunks {
        assert!(
            wire::encode(&Message::Snapshot(c.clone())).unwrap().len() <= SNAPSHOT_BUDGET_BYTES
        );
    }
}
