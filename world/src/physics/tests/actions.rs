//! Timed actions: sensing heat, grasping (reach, height, towers), towers that move as one,
//! a robot that is gone dropping what it holds, ports, a robot without locomotion.

use super::*;

#[test]
fn heat_is_seen_only_with_a_heat_sensor() {
    let mut w = world_with(&[("O1", "O1", [2.0, 0.0]), ("M1", "M1", [0.0, 3.0])]);
    let site = w.add_site("s", &task(2, 1, 2.0), [0.0, 0.0], [0.0, 30.0]);
    assert!(site.objects.iter().all(|o| !o.attributes.hot));
    assert_eq!(site.objects.len(), 5);
    let o = one(&mut w, act("O1", 2, Command::Detect { component: 0 })).unwrap();
    assert_eq!(o.error, None);
    let seen = |o: &Outcome, id: &str| o.seen.iter().find(|s| s.object.id == id).cloned();
    let b1 = seen(&o, "s.box1").unwrap();
    let b2 = seen(&o, "s.box2").unwrap();
    assert!(b1.hot_known && b1.object.attributes.hot);
    assert!(b2.hot_known && !b2.object.attributes.hot);
    assert_eq!(b1.on.as_deref(), Some("s.table"));
    assert!(seen(&o, "s.table").is_some() && seen(&o, "s.ground").is_some());
    // The place is 30 units away: out of range.
    assert!(seen(&o, "s.place").is_none());
    let o = one(&mut w, act("M1", 3, Command::Detect { component: 0 })).unwrap();
    let b1 = seen(&o, "s.box1").unwrap();
    assert!(!b1.hot_known && !b1.object.attributes.hot);
    // A gripper is no sensor.
    let e = one(&mut w, act("M1", 4, Command::Detect { component: 1 })).unwrap_err();
    assert!(
        e.contains("M1") && e.contains("component 1 is manipulation"),
        "{e}"
    );
}

#[test]
fn grasp_needs_reach_and_height_and_a_tower_adds_height() {
    let mut w = world_with(&[
        ("M1", "M1", [1.5, 0.0]),
        ("M2", "M1", [5.0, 0.0]),
        ("L1", "L1", [-1.5, 0.0]),
        ("M3", "M1", [-1.5, 1.2]),
    ]);
    w.add_site("s", &task(1, 0, 8.0), [0.0, 0.0], [0.0, 10.0]);
    // Robot `robot`'s action `action_id`: grasp `object` with its component `component`.
    let grasp_with = |robot: &str, action_id: u64, component: u32, object: &str| {
        act(
            robot,
            action_id,
            Command::Grasp {
                component,
                object: object.into(),
            },
        )
    };
    let grasp = |robot: &str| grasp_with(robot, 5, 1, "s.box1");
    let e = one(&mut w, grasp("M1")).unwrap_err();
    assert!(
        e.contains("too high") && e.contains("M1") && e.contains("s.box1"),
        "{e}"
    );
    let e = one(&mut w, grasp("M2")).unwrap_err();
    assert!(e.contains("out of reach") && e.contains("M2"), "{e}");
    let e = one(&mut w, grasp_with("M1", 6, 7, "s.box1")).unwrap_err();
    assert!(e.contains("no component 7"), "{e}");
    let e = one(&mut w, grasp_with("M1", 6, 1, "s.table")).unwrap_err();
    assert!(e.contains("a table, not a box"), "{e}");

    // M3 on L1: its gripper reaches 5 + 3 = 8.
    let o = one(
        &mut w,
        act("M3", 7, Command::Assemble { onto: "L1".into() }),
    )
    .unwrap();
    assert_eq!(o.error, None, "{o:?}");
    assert_eq!(o.sim_time_s, 4.0);
    assert_eq!(o.body.base_height_units, 5.0);
    assert_eq!(o.body.carried_by.as_deref(), Some("L1"));
    assert_eq!(xz_of(&w, "M3"), xz_of(&w, "L1"));
    let o = one(&mut w, grasp("M3")).unwrap();
    assert_eq!(o.error, None, "{o:?}");
    assert_eq!(o.body.holding, vec![(1, "s.box1".to_string())]);
    assert_eq!(w.holder_of("s.box1"), Some(("M3", 1)));
    assert_eq!(w.support_of("s.box1"), None);
    // Nobody else can take it.
    let e = w.submit(grasp("M1")).unwrap_err().error.unwrap();
    assert!(e.contains("holds it"), "{e}");
}

#[test]
fn a_tower_moves_as_one_and_delivers() {
    let mut w = world_with(&[("L1", "L1", [-1.5, 0.0]), ("M1", "M1", [-1.5, 1.2])]);
    w.add_site("s", &task(1, 0, 8.0), [0.0, 0.0], [8.0, 0.0]);
    one(
        &mut w,
        act("M1", 1, Command::Assemble { onto: "L1".into() }),
    )
    .unwrap();
    one(
        &mut w,
        act(
            "M1",
            2,
            Command::Grasp {
                component: 1,
                object: "s.box1".into(),
            },
        ),
    )
    .unwrap();
    let e = w
        .submit(move_to("M1", [3.0, 3.0], 0.2))
        .unwrap_err()
        .error
        .unwrap();
    assert!(e.contains("carried by `L1`"), "{e}");
    let start = xz_of(&w, "L1");
    w.submit(move_to("L1", [8.0, 1.5], 0.3)).unwrap();
    let mut together = true;
    let mut box_follows = true;
    let out = run_with(&mut w, |w| {
        together &= xz_of(w, "M1") == xz_of(w, "L1");
        let b = w.object("s.box1").unwrap().attributes.location;
        box_follows &= [b[0], b[2]] == xz_of(w, "M1") && b[1] == 8.0;
    });
    assert_eq!(out["L1"].error, None, "{:?}", out["L1"]);
    assert!(together && box_follows);
    // L1 carried M1: twice the drain per unit.
    let driven = dist(start, xz_of(&w, "L1"));
    let used = 100.0 - w.body("L1").unwrap().battery_pct;
    assert!(
        used >= 2.0 * 0.1 * driven - 1e-9 && used < 2.0 * 0.1 * driven * 1.5,
        "{used}"
    );
    let o = one(
        &mut w,
        act(
            "M1",
            3,
            Command::Release {
                component: 1,
                onto: "s.place".into(),
            },
        ),
    )
    .unwrap();
    assert_eq!(o.error, None, "{o:?}");
    assert_eq!(w.support_of("s.box1"), Some("s.place"));
    assert_eq!(w.object("s.box1").unwrap().attributes.location[1], 0.0);
    // Off the tower: beside it, on the floor.
    let o = one(&mut w, act("M1", 4, Command::Detach)).unwrap();
    assert_eq!(o.error, None, "{o:?}");
    assert_eq!(o.body.carried_by, None);
    assert_eq!(o.body.base_height_units, 0.0);
    assert!((dist(xz_of(&w, "M1"), xz_of(&w, "L1")) - 1.2).abs() < 1e-9);
    assert_eq!(w.tower_of("L1"), vec!["L1".to_string()]);
}

#[test]
fn a_robot_that_is_gone_stops_and_drops_what_it_holds_within_reach() {
    let mut w = world_with(&[("M1", "M1", [-1.5, 0.0]), ("M2", "M1", [-1.5, 3.0])]);
    w.add_site("s", &task(1, 0, 1.0), [0.0, 0.0], [8.0, 0.0]);
    let grasp = |robot: &str, id| {
        act(
            robot,
            id,
            Command::Grasp {
                component: 1,
                object: "s.box1".into(),
            },
        )
    };
    let o = one(&mut w, grasp("M1", 1)).unwrap();
    assert_eq!(o.error, None, "{o:?}");
    // On its way to the place with the box, M1 is gone.
    w.submit(move_to("M1", [8.0, 1.5], 0.3)).unwrap();
    for _ in 0..40 {
        w.step();
    }
    assert!(w.is_acting("M1"));
    let (stopped, dropped) = w.power_down("M1", "it left the mesh");
    let stopped = stopped.expect("the move was running");
    assert!(
        stopped
            .error
            .as_deref()
            .unwrap()
            .contains("it left the mesh"),
        "{stopped:?}"
    );
    assert_eq!(dropped, vec!["s.box1".to_string()]);
    assert!(!w.is_acting("M1") && !w.busy());
    assert_eq!(w.body("M1").unwrap().holding, Vec::new());
    assert_eq!(w.holder_of("s.box1"), None);
    assert_eq!(w.support_of("s.box1"), Some("s.ground"));
    let at = w.object("s.box1").unwrap().attributes.clone();
    assert_eq!(at.location[1], 0.0, "on the floor");
    let from_m1 = dist([at.location[0], at.location[2]], xz_of(&w, "M1"));
    assert!((from_m1 - (0.4 + 0.25 + 0.05)).abs() < 1e-9, "{from_m1}");
    // M2 drives there and picks it up, M1 still standing beside it.
    let o = one(
        &mut w,
        move_to(
            "M2",
            [at.location[0], at.location[2]],
            rules::approach_within_units(&at),
        ),
    )
    .unwrap();
    assert_eq!(o.error, None, "{o:?}");
    let o = one(&mut w, grasp("M2", 3)).unwrap();
    assert_eq!(o.error, None, "{o:?}");
    assert_eq!(w.holder_of("s.box1"), Some(("M2", 1)));
    // Gone twice, or holding nothing: nothing more happens.
    assert_eq!(w.power_down("M1", "again"), (None, Vec::new()));
    assert_eq!(w.power_down("nobody", "never here"), (None, Vec::new()));
}

#[test]
fn ports_decide_who_stands_on_whom() {
    let mut w = world_with(&[
        ("S1", "S1", [0.0, 0.0]),
        ("M1", "M1", [1.2, 0.0]),
        ("O1", "O1", [1.2, 1.2]),
        ("M2", "M1", [10.0, 0.0]),
    ]);
    let e = one(
        &mut w,
        act("M1", 1, Command::Assemble { onto: "S1".into() }),
    )
    .unwrap_err();
    assert!(e.contains("`S1`, has 1 port"), "{e}");
    let e = one(
        &mut w,
        act("M2", 1, Command::Assemble { onto: "M1".into() }),
    )
    .unwrap_err();
    assert!(e.contains("dock range"), "{e}");
    let o = one(
        &mut w,
        act("O1", 2, Command::Assemble { onto: "M1".into() }),
    )
    .unwrap();
    assert_eq!(o.error, None, "{o:?}");
    assert_eq!(o.body.base_height_units, 3.0);
    assert_eq!(w.tower_of("O1"), vec!["M1".to_string(), "O1".to_string()]);
    let e = one(&mut w, act("S1", 3, Command::Detach)).unwrap_err();
    assert!(e.contains("stands on the floor"), "{e}");
}

#[test]
fn a_robot_without_locomotion_cannot_drive() {
    let mut w = world_with(&[("O1", "O1", [0.0, 0.0])]);
    let e = one(&mut w, move_to("O1", [3.0, 0.0], 0.1)).unwrap_err();
    assert!(e.contains("O1") && e.contains("cannot drive"), "{e}");
    let e = one(&mut w, move_to("X9", [3.0, 0.0], 0.1)).unwrap_err();
    assert!(e.contains("no robot `X9`"), "{e}");
}
