//! `deploy/lab.sh`: network namespaces as hosts, robots from the deploy files, zenohd; the
//! paper's jobs under loss, partitions and restarts (ignored by default: they need root),
//! and the shipped zenoh files.
use crate::support::*;
use serde_json::Value;
use std::path::Path;
use std::process::Command;

/// Runs `deploy/lab.sh --scenario NAME --json` (network namespaces as hosts, the robots from
/// the deploy files, some of them aarch64 under qemu) and returns its summary, after checking
/// it exited 0. Needs root, iproute2, iptables, tc, zenohd (router scenarios), the Pi binary
/// (`deploy/build-pi.sh`, or `CAPMESH_PI_AGENT` and `CAPMESH_PI_SYSROOT`) and qemu; the
/// script exits 2 naming what is missing, which fails the test rather than passing it.
fn lab(scenario: &str, extra: &[&str]) -> Value {
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_capmesh"))
        .parent()
        .unwrap()
        .to_path_buf();
    agent_binary();
    let mut cmd = Command::new(root().join("deploy/lab.sh"));
    cmd.args(["--scenario", scenario, "--json", "--bin-dir"])
        .arg(&bin_dir)
        .args(extra);
    if let Some(pi) = std::env::var_os("CAPMESH_PI_AGENT") {
        cmd.arg("--pi-agent").arg(pi);
    }
    if let Some(sysroot) = std::env::var_os("CAPMESH_PI_SYSROOT") {
        cmd.arg("--pi-sysroot").arg(sysroot);
    }
    if let Some(zenohd) = std::env::var_os("CAPMESH_ZENOHD") {
        cmd.arg("--zenohd").arg(zenohd);
    }
    let out = cmd.output().expect("deploy/lab.sh runs");
    assert_eq!(
        out.status.code(),
        Some(0),
        "lab.sh --scenario {scenario}: {}",
        stderr(&out)
    );
    let v: Value = serde_json::from_str(stdout(&out).trim()).unwrap_or(Value::Null);
    assert_eq!(v["scenario"], scenario, "{v}\n{}", stderr(&out));
    assert_eq!(v["ok"], true, "{v}\n{}", stderr(&out));
    assert_eq!(v["robots"], 12, "{v}");
    assert!(
        v["jobs_done"].as_u64() >= v["jobs_expected_done"].as_u64()
            && v["jobs_done"].as_u64() > Some(0),
        "{v}"
    );
    v
}

/// Checks a lab summary of the paper's jobs: every level ran the nine injections, eight
/// done (Job 1 to B1 is infeasible), with Phase 1 figures, and an aarch64 robot helped.
fn lab_ran_the_paper_jobs(v: &Value, levels: usize) {
    let got = v["levels"].as_array().cloned().unwrap_or_default();
    assert_eq!(got.len(), levels, "{v}");
    for level in &got {
        assert_eq!(level["jobs"], 9, "{level}");
        assert_eq!(level["done"], 8, "{level}");
        assert!(level["p50_ms"].as_f64().is_some_and(|p| p > 0.0), "{level}");
        assert!(
            level["p99_ms"].as_f64() >= level["p50_ms"].as_f64(),
            "{level}"
        );
    }
    assert!(
        v["aarch64_helped"]
            .as_array()
            .is_some_and(|h| h.iter().any(|s| s
                .as_str()
                .is_some_and(|s| s.starts_with("job1 to M1, helped by O1")))),
        "{v}"
    );
}

/// The lab's default with certificates (`--secure`): the fleet directory of `capmesh
/// certs`, every session a QUIC client of zenohd with mutual TLS and the fleet's access
/// control, which zenohd enforces; the aarch64 robots too. The paper's jobs at 0 and 5% loss.
#[test]
#[ignore = "needs root, netns, zenohd and the Pi binary; .ci/run runs it"]
fn lab_router_secure_mtls_and_access_control_over_quic() {
    let v = lab("router", &["--hosts", "4", "--secure", "--loss", "0,5"]);
    assert_eq!(v["secure"], true, "{v}");
    assert_eq!(v["aarch64_robots"], 2, "{v}");
    lab_ran_the_paper_jobs(&v, 2);
}

/// The lab's default: robots as clients of zenohd, 4 hosts, loss 0, 2 and 5%.
#[test]
#[ignore = "needs root, netns, zenohd and the Pi binary; .ci/run runs it"]
fn lab_router_clients_of_zenohd_at_three_loss_levels() {
    let v = lab("router", &["--hosts", "4"]);
    assert_eq!(v["hosts"], 4, "{v}");
    assert_eq!(v["aarch64_robots"], 2, "{v}");
    lab_ran_the_paper_jobs(&v, 3);
    let loss: Vec<u64> = v["levels"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|l| l["loss_pct"].as_u64())
        .collect();
    assert_eq!(loss, vec![0, 2, 5], "{v}");
}

/// Peers with the shipped seeds, multicast dropped on every host: gossip builds the mesh.
#[test]
#[ignore = "needs root, netns and the Pi binary; run by hand (deploy/README.md)"]
fn lab_peers_with_seeds_and_no_multicast() {
    let v = lab("seeds", &["--loss", "0"]);
    lab_ran_the_paper_jobs(&v, 1);
}

/// Peers whose seeds are all down: multicast scouting over the bridge builds the mesh. All
/// robots x86: under qemu-user the emulated robots answer no multicast scout (seen here; a
/// real Pi is not affected by qemu), so they would never be found.
#[test]
#[ignore = "needs root and netns; run by hand (deploy/README.md)"]
fn lab_peers_by_multicast_scouting() {
    let v = lab("multicast", &["--loss", "0", "--aarch64", "none"]);
    let level = &v["levels"][0];
    assert_eq!(level["jobs"], 9, "{v}");
    assert_eq!(level["done"], 8, "{v}");
}

/// The Pi with the aarch64 robots boots after the others are on the mesh.
#[test]
#[ignore = "needs root, netns and the Pi binary; run by hand (deploy/README.md)"]
fn lab_a_pi_that_boots_last() {
    let v = lab("boot-last", &["--loss", "0"]);
    lab_ran_the_paper_jobs(&v, 1);
    assert!(v["checks"].to_string().contains("booted last"), "{v}");
}

/// A Pi's link goes down for 20 s mid-job: its robot is replaced by another (a second favor
/// round), the job ends (done; or failed when the robot was cut off holding a box, which
/// the new team cannot move: deploy/README.md), and the robot, back, is idle (it does a job
/// of its own).
#[test]
#[ignore = "needs root, netns, zenohd and the Pi binary; run by hand (deploy/README.md)"]
fn lab_a_pi_link_down_for_20_s_mid_job() {
    let v = lab("link-down", &[]);
    let checks = v["checks"].to_string();
    assert!(checks.contains("S1 lost and replaced"), "{v}");
    // Done, or failed with a box left in S1's gripper (lab.sh fails on anything else).
    assert_eq!(v["levels"][0]["jobs"], 1, "{v}");
    assert!(checks.contains("S1 rejoined idle"), "{v}");
}

/// zenohd stops and starts again: its clients reconnect, and the paper's jobs run again.
#[test]
#[ignore = "needs root, netns, zenohd and the Pi binary; run by hand (deploy/README.md)"]
fn lab_a_router_restart() {
    let v = lab("router-restart", &[]);
    lab_ran_the_paper_jobs(&v, 2);
}

/// The shipped zenoh files (deploy/zenoh) load as capmesh-agent and zenohd load them, and
/// agree on what must match on both sides of a link: the lease and the keep-alive count
/// (ros2/rmw_zenoh#734), and the open timeout below capmesh-agent's 10 s close limit. Each
/// binds its listeners to the Wi-Fi interface, not to every interface.
#[test]
fn the_shipped_zenoh_files_agree_on_lease_and_keep_alive() {
    let mut leases = Vec::new();
    for (file, mode) in [
        ("wifi-peer.json5", "peer"),
        ("wifi-client.json5", "client"),
        ("router.json5", "router"),
    ] {
        let path = root().join("deploy/zenoh").join(file);
        let args = capmesh_mesh::MeshArgs {
            zenoh_config: Some(path.clone()),
            ..Default::default()
        };
        let config = args
            .zenoh_config(capmesh_mesh::Mode::Peer)
            .unwrap_or_else(|e| panic!("{file}: {e}"));
        let get = |key: &str| {
            config
                .get_json(key)
                .unwrap_or_else(|e| panic!("{file}: {key}: {e}"))
        };
        assert_eq!(get("mode"), format!("\"{mode}\""), "{file}");
        leases.push((
            get("transport/link/tx/lease"),
            get("transport/link/tx/keep_alive"),
        ));
        let open_ms: u64 = get("transport/unicast/open_timeout").parse().unwrap();
        assert!(open_ms < 10_000, "{file}: open_timeout {open_ms} ms");
        let listen = get("listen/endpoints");
        if mode != "client" {
            assert!(listen.contains("#iface=wlan0"), "{file}: {listen}");
            assert!(
                !listen.contains("0.0.0.0:7447\""),
                "{file}: a listener on every interface: {listen}"
            );
        }
    }
    assert!(
        leases.windows(2).all(|w| w[0] == w[1]),
        "lease and keep_alive differ between the files: {leases:?}"
    );
    assert_eq!(leases[0], ("10000".to_string(), "4".to_string()));
}

/// `lab.sh --scenario fleet`: four hosts, one zenohd each, linked; a floor of 2000 robots
/// shared by four `capmesh fleet` processes; the paper's injections answered across hosts.
#[test]
#[ignore = "needs root, netns and zenohd; run by hand (docs/benchmarks.md)"]
fn lab_fleet_over_four_linked_routers() {
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_capmesh"))
        .parent()
        .unwrap()
        .to_path_buf();
    let mut cmd = Command::new(root().join("deploy/lab.sh"));
    cmd.args([
        "--scenario",
        "fleet",
        "--hosts",
        "4",
        "--robots",
        "2000",
        "--fleet-rounds",
        "1",
        "--json",
        "--bin-dir",
    ])
    .arg(&bin_dir);
    if let Some(zenohd) = std::env::var_os("CAPMESH_ZENOHD") {
        cmd.arg("--zenohd").arg(zenohd);
    }
    let out = cmd.output().expect("deploy/lab.sh runs");
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v: Value = serde_json::from_str(stdout(&out).trim()).unwrap_or(Value::Null);
    assert_eq!(v["robots"], 2000, "{v}");
    assert_eq!(v["per_host"].as_array().map(Vec::len), Some(4), "{v}");
    for host in v["per_host"].as_array().unwrap() {
        assert_eq!(host["fleet"]["robots"], 500, "{v}");
    }
    assert_eq!(v["statuses"]["committed"], 8, "{v}");
    assert_eq!(v["statuses"]["infeasible"], 1, "{v}");
}
