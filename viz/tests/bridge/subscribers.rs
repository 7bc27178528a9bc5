//! The bridge's zenoh subscribers on one loopback session: what the mesh publishes is
//! logged, bytes that do not decode are counted.

use super::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bridge_logs_what_the_mesh_publishes_and_counts_bad_bytes() {
    let mut config = zenoh::Config::default();
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    config
        .insert_json5("listen/endpoints", r#"["tcp/127.0.0.1:0"]"#)
        .unwrap();
    let session = tokio::time::timeout(Duration::from_secs(10), zenoh::open(config))
        .await
        .expect("zenoh opens in time")
        .unwrap();
    let keys = Keys::new("viztest").unwrap();
    let (_dir, path, rec) = saved_recording("mesh.rrd", "capmesh_viz_mesh_test");
    let bridge = Bridge::start(session.clone(), keys.clone(), Logger::new(rec).unwrap())
        .await
        .unwrap();
    assert_eq!(bridge.subscribed().len(), 4);
    let put = |key: String, bytes: Vec<u8>| {
        let session = session.clone();
        async move {
            tokio::time::timeout(Duration::from_secs(5), session.put(key, bytes))
                .await
                .expect("put in time")
                .unwrap();
        }
    };
    let enc = |m: &Message| capmesh_protocol::encode(m).unwrap();
    put(
        keys.telemetry("L1"),
        enc(&status("L1", RobotState::Idle, [0.0, 0.0, 0.0])),
    )
    .await;
    put(
        keys.world_snapshot(),
        enc(&snapshot(
            1.0,
            vec![body("L1", 1.0, 2.0, 0.0, 4.0, None)],
            &job(),
        )),
    )
    .await;
    put(keys.decision("L1"), enc(&record(JobStatus::Committed))).await;
    put(
        keys.telemetry("L1"),
        enc(&event(EventKind::FavorRequested, None)),
    )
    .await;
    put(keys.team_odkg("L1"), enc(&shared(shared_updates().0))).await;
    // Bytes that are not capmesh, twice on one key, once on another.
    put(keys.telemetry("X9"), b"hello".to_vec()).await;
    put(keys.telemetry("X9"), b"hello again".to_vec()).await;
    put(keys.decision("X9"), vec![b'C', b'M', 99, 0, 1, 2]).await;
    // Give the subscribers a moment; stop logs whatever they already received anyway.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let stats = tokio::time::timeout(Duration::from_secs(30), bridge.stop())
        .await
        .expect("stop in time");
    assert_eq!(stats.finish_error, None);
    assert_eq!(stats.log_errors, 0);
    assert_eq!(stats.bad, 3, "{stats:?}");
    assert_eq!(stats.bad_by_reason.get("not_capmesh"), Some(&2));
    assert_eq!(stats.bad_by_reason.get("version"), Some(&1));
    let logged: BTreeMap<&str, u64> = stats
        .logger
        .logged
        .iter()
        .map(|(k, v)| (k.as_str(), *v))
        .collect();
    assert_eq!(
        logged,
        BTreeMap::from([
            ("event", 1),
            ("job_record", 1),
            ("shared", 1),
            ("snapshot", 1),
            ("status", 1)
        ])
    );
    assert_eq!(stats.logged_total(), 5);
    tokio::time::timeout(Duration::from_secs(10), session.close())
        .await
        .expect("close in time")
        .unwrap();

    // The file is complete when stop returns: bad bytes noted once per key.
    let rec = rrd::read(&path).expect("the .rrd reads back");
    assert_eq!(rec.rows_with(paths::BRIDGE, component::text()), 2);
    assert_eq!(
        rec.latest_len(paths::robot_layer("L1"), component::graph_nodes()),
        Some(6)
    );
    // Status and snapshot come through different subscribers, in either order: one batch
    // or two.
    let batches = rec.rows_with(paths::ROBOTS, component::box_centers());
    assert!((1..=2).contains(&batches), "{batches}");
    assert_eq!(rec.robot_rows("L1"), batches);
    assert_eq!(batches as u64, stats.logger.robot_batches);
}
