//! `capmesh fleet` (a share of a floor in one process, a client of a router) and `capmesh
//! provision` (one robot's bundle).
use crate::support::*;
use serde_json::Value;
use std::path::Path;

/// `capmesh fleet`: bad input is exit code 2 naming the flag; a small floor split over two
/// processes, both clients of one router, is on the mesh as one fleet (every robot of the
/// floor seen through the router), prints its start-up figures (its robots' declarations
/// not counted: the router's admin space is off) and exits 0 on SIGTERM.
#[test]
fn fleet_runs_a_share_of_a_floor_as_clients_of_a_router() {
    fails_with(
        &["fleet", "--robots", "0", "--connect", "tcp/127.0.0.1:1"],
        "--robots",
    );
    fails_with(
        &[
            "fleet",
            "--robots",
            "8",
            "--hosts",
            "2",
            "--host",
            "2",
            "--connect",
            "tcp/127.0.0.1:1",
        ],
        "--host 2 of --hosts 2",
    );
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", capmesh_mesh::free_local_port().unwrap());
    let router = runtime.block_on(async {
        // The admin space stays off: it would have `capmesh fleet` count its robots'
        // declarations here, but an in-process router answering it was seen to stall the
        // other tests' sessions of this process (zenoh's runtime pools are the process's),
        // and to list fewer tokens than its clients hold. The count is tested against a
        // zenohd: `bench_router_measures_robots_beside_the_floor`.
        let config = capmesh_mesh::Topology::Router {
            listen: vec![endpoint.clone()],
        }
        .config()
        .unwrap();
        tokio::time::timeout(std::time::Duration::from_secs(10), zenoh::open(config))
            .await
            .expect("the router opens in time")
            .unwrap()
    });
    let fleet = format!("fleet{}", std::process::id());
    let mut procs = Processes::new();
    for host in ["0", "1"] {
        procs.spawn(
            &format!("fleet-{host}"),
            Path::new(env!("CARGO_BIN_EXE_capmesh")),
            &[],
            &strings_of(&[
                "fleet",
                "--robots",
                "30",
                "--hosts",
                "2",
                "--host",
                host,
                "--fleet",
                &fleet,
                "--connect",
                &endpoint,
                "--json",
            ]),
        );
    }
    // The floor's 30 robots: the paper's twelve, then M1-1, ... (placement::fill).
    let scenario =
        capmesh_agent::spec::load_scenario(&root().join("orchestrator/scenarios/paper.toml"))
            .unwrap();
    let ids: Vec<String> = capmesh_orchestrator::placement::fill(&scenario.robots, 30)
        .into_iter()
        .map(|r| r.id)
        .collect();
    let out = capmesh(&[
        "alive",
        "--robots",
        &ids.join(","),
        "--fleet",
        &fleet,
        "--mode",
        "client",
        "--connect",
        &endpoint,
        "--timeout-ms",
        "60000",
        "--json",
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}\n{}",
        stderr(&out),
        procs.logs()
    );
    let v: Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v["alive"].as_array().map(Vec::len), Some(30), "{v}");
    for (name, code) in procs.terminate() {
        assert_eq!(code, Some(0), "{name}\n{}", procs.logs());
    }
    let logs: Vec<(&str, String)> = ["0", "1"]
        .into_iter()
        .map(|host| {
            let log = procs.dir.path().join(format!("fleet-{host}.log"));
            (host, std::fs::read_to_string(log).unwrap_or_default())
        })
        .collect();
    runtime.block_on(async {
        let _ = tokio::time::timeout(std::time::Duration::from_secs(5), router.close()).await;
    });
    for (host, log) in logs {
        let figures: Value = log
            .lines()
            .find_map(|l| serde_json::from_str(l).ok())
            .unwrap_or(Value::Null);
        assert_eq!(figures["robots"], 15, "fleet-{host}: {log}");
        assert!(
            figures["sessions_open_s"].as_f64().is_some_and(|s| s > 0.0),
            "{figures}"
        );
        assert!(
            figures["rss_mb"].as_f64().is_some_and(|m| m > 0.0),
            "{figures}"
        );
        // Its router's admin space is off: the declarations are not counted, and it says so.
        assert!(figures["declarations_per_robot"].is_null(), "{figures}");
    }
}

/// `capmesh provision`: a secure robot's bundle holds its own files (never the CA's key) and
/// is private; a plain one has no certificates; bad input is exit code 2 naming the flag or
/// file. (The bundle's contents are checked in `provision`'s unit tests; under a real
/// systemd by deploy/systemd-test.sh.)
#[test]
fn provision_writes_a_robots_bundle_and_refuses_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let fleet = dir.path().join("fleet");
    let fleet_s = fleet.to_str().unwrap();
    let out = capmesh(&[
        "certs",
        "--dir",
        fleet_s,
        "--robot",
        "S1",
        "--robot",
        "S2",
        "--connect",
        "quic/192.168.1.22:7447",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let bundle = dir.path().join("S1.tar.gz");
    let bundle_s = bundle.to_str().unwrap();
    let out = capmesh(&[
        "provision",
        "--fleet-dir",
        fleet_s,
        "--robot",
        "S1",
        "--out",
        bundle_s,
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let listing = stdout(&out);
    assert!(
        listing.contains("robot S1 of fleet capmesh (secure"),
        "{listing}"
    );
    assert!(listing.contains("0600 tls/key.pem"), "{listing}");
    assert!(!listing.contains("ca.key"), "{listing}");
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(&bundle).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);

    let plain = dir.path().join("M1.tar.gz");
    let out = capmesh(&[
        "provision",
        "--zenoh-config",
        "deploy/zenoh/wifi-peer.json5",
        "--robot",
        "M1",
        "--scope",
        "hall",
        "--out",
        plain.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("plain: no certificates"),
        "{}",
        stdout(&out)
    );

    for (args, says) in [
        (
            vec!["provision", "--robot", "S1", "--out", bundle_s],
            "--fleet-dir DIR",
        ),
        (
            vec![
                "provision",
                "--fleet-dir",
                fleet_s,
                "--robot",
                "M3",
                "--out",
                bundle_s,
            ],
            "members.json: no member M3",
        ),
        (
            vec![
                "provision",
                "--zenoh-config",
                "deploy/zenoh/wifi-peer.json5",
                "--robot",
                "Z9",
                "--out",
                bundle_s,
            ],
            "paper.toml: no robot Z9",
        ),
        (
            vec![
                "provision",
                "--zenoh-config",
                "/nonexistent.json5",
                "--robot",
                "M1",
                "--out",
                bundle_s,
            ],
            "/nonexistent.json5: cannot read",
        ),
    ] {
        let out = capmesh(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(stderr(&out).contains(says), "{args:?}: {}", stderr(&out));
    }
}
