//! Driving (`MoveTo`): a robot reaches its goal around tables, other robots and walls of
//! them, gets out from between two, fails when walled in; movers give way by id.

use super::*;

#[test]
fn a_robot_drives_to_its_goal() {
    let mut w = world_with(&[("M1", "M1", [0.0, 0.0])]);
    let o = one(&mut w, move_to("M1", [5.0, 3.0], 0.2)).unwrap();
    assert_eq!(o.error, None);
    assert!(dist(xz_of(&w, "M1"), [5.0, 3.0]) <= 0.2 + 1e-9);
    // Speed 1: about the straight-line time.
    let straight = 34f64.sqrt() - 0.2;
    assert!(
        o.sim_time_s >= straight - 0.06 && o.sim_time_s < straight + 1.0,
        "{o:?}"
    );
    assert_eq!(o.body.base_height_units, 0.0);
}

#[test]
fn a_robot_goes_around_a_table_in_its_way() {
    let mut w = world_with(&[("M1", "M1", [-5.0, 0.0])]);
    w.add_site("s", &task(1, 0, 4.0), [0.0, 0.0], [0.0, 20.0]);
    w.submit(move_to("M1", [5.0, 0.0], 0.3)).unwrap();
    let (mut closest, mut aside) = (f64::MAX, 0.0f64);
    let out = run_with(&mut w, |w| {
        let p = xz_of(w, "M1");
        closest = closest.min(norm(p));
        aside = aside.max(p[1].abs());
    });
    assert_eq!(out["M1"].error, None, "{:?}", out["M1"]);
    assert!(closest >= 1.4 - 1e-9, "touched the table: {closest}");
    assert!(aside > 1.0, "never went around: {aside}");
}

#[test]
fn robots_crossing_paths_do_not_overlap() {
    let mut w = world_with(&[
        ("A", "M1", [-5.0, 0.0]),
        ("B", "M1", [5.0, 0.0]),
        ("C", "S1", [20.0, -5.0]),
        ("D", "M1", [15.0, 0.0]),
    ]);
    w.submit(move_to("A", [5.0, 0.0], 0.3)).unwrap();
    w.submit(move_to("B", [-5.0, 0.0], 0.3)).unwrap();
    w.submit(move_to("C", [20.0, 5.0], 0.3)).unwrap();
    w.submit(move_to("D", [25.0, 0.0], 0.3)).unwrap();
    let mut closest = f64::MAX;
    let out = run_with(&mut w, |w| {
        closest = closest
            .min(dist(xz_of(w, "A"), xz_of(w, "B")))
            .min(dist(xz_of(w, "C"), xz_of(w, "D")));
    });
    for id in ["A", "B", "C", "D"] {
        assert_eq!(out[id].error, None, "{:?}", out[id]);
    }
    assert!(closest >= 0.8 - 1e-9, "robots overlapped: {closest}");
}

#[test]
fn a_robot_is_routed_around_a_wall_of_idle_robots_and_tables() {
    // A wall across the straight line: idle robots 0.7 apart (a robot needs 0.8 to
    // pass between two), closed at both ends by a table.
    let mut robots: Vec<(String, [f64; 2])> = (0..13)
        .map(|k| (format!("W{k:02}"), [0.0, -4.2 + 0.7 * f64::from(k)]))
        .collect();
    robots.push(("A".into(), [-6.0, 0.3]));
    let mut w = World::new(WorldConfig::default());
    for (id, at) in &robots {
        w.add_robot(&robot(id, "M1"), [at[0], at[1], 0.0]).unwrap();
    }
    w.add_site("n", &task(1, 0, 1.0), [0.0, 5.4], [30.0, 30.0]);
    w.add_site("s", &task(1, 0, 1.0), [0.0, -5.6], [30.0, -30.0]);
    w.submit(move_to("A", [6.0, 0.0], 0.3)).unwrap();
    let (mut to_robots, mut to_tables) = (f64::MAX, f64::MAX);
    let out = run_with(&mut w, |w| {
        let p = xz_of(w, "A");
        for (id, _) in robots.iter().filter(|(id, _)| id != "A") {
            to_robots = to_robots.min(dist(p, xz_of(w, id)));
        }
        to_tables = to_tables.min(dist(p, [0.0, 5.4])).min(dist(p, [0.0, -5.6]));
    });
    assert_eq!(out["A"].error, None, "{:?}", out["A"]);
    assert!(dist(xz_of(&w, "A"), [6.0, 0.0]) <= 0.3 + 1e-9);
    assert!(to_robots >= 0.8 - 1e-9, "touched the wall: {to_robots}");
    assert!(to_tables >= 1.4 - 1e-9, "touched a table: {to_tables}");
    // Around the end of the wall (about 2 x 7.7 units) at speed 1, not much more.
    assert!(out["A"].sim_time_s < 25.0, "{:?}", out["A"]);
    // The wall stood still.
    for (id, at) in robots.iter().filter(|(id, _)| id != "A") {
        assert_eq!(xz_of(&w, id), *at);
    }
}

#[test]
fn a_robot_pressed_between_two_standing_robots_gets_out() {
    // A touches two idle robots on opposite sides (centres 2 r + 0.001 away, as the
    // world's hard limit leaves robots pushed together): two discs cannot enclose it,
    // whatever the angle of the pair to the planner's grid.
    for deg in [0.0f64, 30.0, 45.0, 70.0] {
        let mut w = World::new(WorldConfig::default());
        let d = 2.0 * w.cfg.robot_radius_units + 0.001;
        let (c, s) = (deg.to_radians().cos(), deg.to_radians().sin());
        w.add_robot(&robot("W0", "M1"), [d * c, d * s, 0.0])
            .unwrap();
        w.add_robot(&robot("W1", "M1"), [-d * c, -d * s, 0.0])
            .unwrap();
        w.add_robot(&robot("A", "M1"), [0.0, 0.0, 0.0]).unwrap();
        let goal = [-8.0 * s, 8.0 * c];
        let out = one(&mut w, move_to("A", goal, 0.3)).unwrap();
        assert_eq!(out.error, None, "at {deg} degrees: {out:?}");
        assert!(dist(xz_of(&w, "A"), goal) <= 0.3 + 1e-9, "at {deg} degrees");
    }
}

#[test]
fn a_walled_in_robot_fails_saying_so() {
    // A ring of idle robots 0.7 apart around A.
    let mut w = World::new(WorldConfig::default());
    for k in 0..18 {
        let a = f64::from(k) * std::f64::consts::TAU / 18.0;
        w.add_robot(
            &robot(&format!("W{k:02}"), "M1"),
            [2.0 * a.cos(), 2.0 * a.sin(), 0.0],
        )
        .unwrap();
    }
    w.add_robot(&robot("A", "M1"), [0.0, 0.0, 0.0]).unwrap();
    w.submit(move_to("A", [10.0, 0.0], 0.3)).unwrap();
    let mut farthest = 0.0f64;
    let out = run_with(&mut w, |w| farthest = farthest.max(norm(xz_of(w, "A"))));
    let e = out["A"].error.clone().unwrap();
    assert!(
        e.contains("robot `A` is walled in") && e.contains("robot `W00`, robot `W01`"),
        "{e}"
    );
    assert!(farthest < 1.2 + 1e-9, "left the ring: {farthest}");
    // It waited for a way for WALLED_IN_S, then gave up.
    let t = out["A"].sim_time_s;
    assert!(
        (nav::WALLED_IN_S..nav::WALLED_IN_S + 0.5).contains(&t),
        "{t}"
    );
    // Two idle robots that leave open the ring: the next move gets there.
    assert_eq!(
        one(&mut w, move_to("W00", [5.0, 5.0], 0.3)).unwrap().error,
        None
    );
    assert_eq!(
        one(&mut w, move_to("W01", [5.0, 7.0], 0.3)).unwrap().error,
        None
    );
    let o = one(&mut w, move_to("A", [10.0, 0.0], 0.3)).unwrap();
    assert_eq!(o.error, None, "{o:?}");
}

#[test]
fn two_movers_crossing_paths_both_arrive_the_lower_id_first() {
    // A and B would reach the crossing at the same moment; A's id comes first, so B
    // gives way, whatever the seed of the perturbation.
    for seed in 0..5 {
        let mut w = world_seeded(seed, &[("A", "M1", [-5.0, 0.0]), ("B", "M1", [0.0, -5.0])]);
        w.submit(move_to("A", [5.0, 0.0], 0.3)).unwrap();
        w.submit(move_to("B", [0.0, 5.0], 0.3)).unwrap();
        let mut closest = f64::MAX;
        let out = run_with(&mut w, |w| {
            closest = closest.min(dist(xz_of(w, "A"), xz_of(w, "B")))
        });
        let (a, b) = (&out["A"], &out["B"]);
        assert_eq!(
            (a.error.as_deref(), b.error.as_deref()),
            (None, None),
            "seed {seed}"
        );
        assert!(closest >= 0.8 - 1e-9, "seed {seed}: overlapped, {closest}");
        // A drives about straight through (9.7 units at speed 1); B waited for it.
        assert!(a.sim_time_s < 9.7 + 0.6, "seed {seed}: {a:?}");
        assert!(
            b.sim_time_s > a.sim_time_s + 0.5,
            "seed {seed}: {a:?} {b:?}"
        );
    }
    // Head on: A keeps its lane, B steps out of it.
    for seed in 0..5 {
        let mut w = world_seeded(seed, &[("A", "M1", [-5.0, 0.0]), ("B", "M1", [5.0, 0.0])]);
        w.submit(move_to("A", [5.0, 0.0], 0.3)).unwrap();
        w.submit(move_to("B", [-5.0, 0.0], 0.3)).unwrap();
        let (mut closest, mut a_aside) = (f64::MAX, 0.0f64);
        let out = run_with(&mut w, |w| {
            closest = closest.min(dist(xz_of(w, "A"), xz_of(w, "B")));
            a_aside = a_aside.max(xz_of(w, "A")[1].abs());
        });
        assert_eq!(out["A"].error, None, "seed {seed}");
        assert_eq!(out["B"].error, None, "seed {seed}");
        assert!(closest >= 0.8 - 1e-9, "seed {seed}: overlapped, {closest}");
        assert!(a_aside < 0.5, "seed {seed}: A left its lane by {a_aside}");
    }
}
