//! Robots as processes: `capmesh world` holding the bodies, `capmesh-agent` robots (x86,
//! and the aarch64 binary under qemu), `capmesh inject --site` running jobs to done, and
//! `capmesh alive` seeing them.
use crate::support::*;
use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;

/// Bodies across processes: `capmesh world` holds the paper fleet's bodies, every robot is
/// its own `capmesh-agent` process, and `capmesh inject --site` runs every injection of the
/// paper scenario to its end: all done but Job 1 given to B1, which the paper finds
/// infeasible. Then SIGTERM: every process exits 0.
#[test]
fn world_and_robot_processes_run_the_paper_jobs_to_done() {
    let scenario =
        capmesh_agent::spec::load_scenario(&root().join("orchestrator/scenarios/paper.toml"))
            .unwrap();
    let agent = agent_binary();
    let fleet = format!("world{}", std::process::id());
    let mut procs = Processes::new();
    let world = start_world(&mut procs, &fleet, None);
    for r in &scenario.robots {
        start_robot(&mut procs, &agent, &[], &r.id, &fleet, &world);
    }
    let ids: Vec<&str> = scenario.robots.iter().map(|r| r.id.as_str()).collect();
    wait_robots_alive(&procs, &fleet, &world, &ids);
    for inj in &scenario.injections {
        let (code, v, err) = inject_with_site(
            &fleet,
            &world,
            &inj.job,
            &inj.agent,
            &inj.method.to_string(),
        );
        let what = format!("{} to {} ({})", inj.job, inj.agent, inj.method);
        assert_eq!(code, Some(0), "{what}: {err}\n{}", procs.logs());
        let expected = if (inj.job.as_str(), inj.agent.as_str()) == ("job1", "B1") {
            "infeasible"
        } else {
            "done"
        };
        assert_eq!(v["status"], expected, "{what}: {v}\n{}", procs.logs());
        if expected == "done" {
            assert!(
                v["completion_s"].as_f64().is_some_and(|s| s > 0.0),
                "{what}: {v}"
            );
            assert!(v["actions"].as_u64().is_some_and(|n| n > 0), "{what}: {v}");
        }
        if inj.job == "job5" {
            // The three-robot tower of Job 5 (Method 2).
            assert_eq!(v["stack"].as_array().map(Vec::len), Some(3), "{what}: {v}");
        }
    }
    for (name, code) in procs.terminate() {
        assert_eq!(
            code,
            Some(0),
            "{name} did not exit 0 on SIGTERM\n{}",
            procs.logs()
        );
    }
}

#[test]
fn world_and_inject_site_reject_bad_input() {
    fails_with(
        &["world", "--listen", "tcp/127.0.0.1:1", "--robots", "Z9"],
        "--robots: no robot `Z9`",
    );
    fails_with(&["world"], "nothing can reach the world");
    fails_with(&["soak", "--loss-pct", "90"], "--loss-pct: 90");
    fails_with(&["soak", "--duration-s", "0"], "--duration-s");
    fails_with(
        &["world", "--listen", "tcp/127.0.0.1:1", "--time-scale=-1"],
        "--time-scale",
    );
    // A world that is not there: exit 1 (the mesh did not deliver), after the robot is seen;
    // here no robot either, so the liveliness wait fails first, also with 1.
    let port = capmesh_mesh::free_local_port().unwrap();
    let out = capmesh(&[
        "inject",
        "--job",
        "job2",
        "--to",
        "S2",
        "--site",
        "--connect",
        &format!("tcp/127.0.0.1:{port}"),
        "--timeout-ms",
        "1000",
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    // A job without a task has no site to lay out: 2, before any session opens.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no-task.toml");
    let text = std::fs::read_to_string(root().join("orchestrator/scenarios/paper.toml")).unwrap();
    let edited = text.replacen("task = { boxes = 4, table_height_units = 1.0 }\n", "", 1);
    assert_ne!(edited, text);
    std::fs::write(&path, edited).unwrap();
    let scenario = path.to_str().unwrap();
    let no_task = capmesh_agent::spec::load_scenario(&path).unwrap();
    let job = no_task
        .jobs
        .iter()
        .find(|j| j.task.is_none())
        .unwrap()
        .id
        .clone();
    fails_with(
        &[
            "inject",
            "--scenario",
            scenario,
            "--job",
            &job,
            "--to",
            "S2",
            "--site",
            "--connect",
            "tcp/127.0.0.1:1",
        ],
        "has no task",
    );
}

/// The aarch64 `capmesh-agent` (deploy/build-pi.sh) and how to run it here: under
/// `qemu-aarch64-static` with the build root's aarch64 libraries. Panics, saying what is
/// missing, rather than passing without it.
fn pi_agent() -> (PathBuf, Vec<String>) {
    let binary = std::env::var_os("CAPMESH_PI_AGENT")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target/aarch64-unknown-linux-gnu/release/capmesh-agent"));
    let bytes = std::fs::read(&binary).unwrap_or_else(|e| {
        panic!(
            "{}: {e}: build it with deploy/build-pi.sh (or set CAPMESH_PI_AGENT)",
            binary.display()
        )
    });
    // ELF, 64-bit, e_machine 183 (EM_AARCH64) at offset 18.
    assert!(
        bytes.len() > 20 && bytes[..4] == *b"\x7fELF" && bytes[4] == 2,
        "{} is not a 64-bit ELF binary",
        binary.display()
    );
    assert_eq!(
        u16::from_le_bytes([bytes[18], bytes[19]]),
        183,
        "{} is not an aarch64 binary",
        binary.display()
    );
    let sysroot = std::env::var_os("CAPMESH_PI_SYSROOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            let home = std::env::var_os("HOME")
                .map(PathBuf::from)
                .unwrap_or_default();
            home.join(".cache/capmesh/pi-root/usr/aarch64-linux-gnu")
        });
    assert!(
        sysroot.join("lib/ld-linux-aarch64.so.1").exists(),
        "{}: no aarch64 libc (deploy/build-pi.sh makes it; or set CAPMESH_PI_SYSROOT)",
        sysroot.display()
    );
    let qemu = Command::new("qemu-aarch64-static")
        .arg("--version")
        .output();
    assert!(
        qemu.is_ok_and(|o| o.status.success()),
        "qemu-aarch64-static does not run (Debian: apt-get install qemu-user-static)"
    );
    let prefix = vec![
        "qemu-aarch64-static".to_string(),
        "-L".to_string(),
        sysroot.display().to_string(),
    ];
    (binary, prefix)
}

/// The Raspberry Pi binary, emulated, in a mesh with x86 robots: `capmesh world` (x86)
/// holds the bodies; M1 and S2 run the x86 `capmesh-agent`, O1 and S1 the aarch64 one under
/// qemu. Job 1 to M1 needs O1's heat sensor (an assembly), Job 2 to S2 takes S1 as its
/// partner: both are done, with the aarch64 robots as the helpers, and each of them
/// performed actions with its body (its `event` key says so). Then SIGTERM: all exit 0.
///
/// Ignored by default: it needs `deploy/build-pi.sh`'s output (a 7+ minute cross build) and
/// qemu. CI runs it after the cross build:
/// `cargo test -p capmesh-orchestrator --test cli -- --ignored pi_binary`.
#[test]
#[ignore = "needs deploy/build-pi.sh and qemu-user-static; .ci/run runs it"]
fn pi_binary_under_qemu_helps_x86_robots_with_a_body() {
    let (pi, qemu) = pi_agent();
    let x86 = agent_binary();
    let fleet = format!("pi{}", std::process::id());
    let mut procs = Processes::new();
    let world = start_world(&mut procs, &fleet, Some("M1,O1,S1,S2"));
    start_robot(&mut procs, &pi, &qemu, "O1", &fleet, &world);
    start_robot(&mut procs, &pi, &qemu, "S1", &fleet, &world);
    start_robot(&mut procs, &x86, &[], "M1", &fleet, &world);
    start_robot(&mut procs, &x86, &[], "S2", &fleet, &world);
    wait_robots_alive(&procs, &fleet, &world, &["O1", "S1", "M1", "S2"]);

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let keys = capmesh_protocol::keys::Keys::new(&fleet).unwrap();
    // Watch the robots' events: the actions their bodies performed, counted per robot.
    let done_by = std::sync::Arc::new(std::sync::Mutex::new(std::collections::BTreeMap::<
        String,
        usize,
    >::new()));
    let (session, _events) = runtime.block_on(async {
        let config = capmesh_mesh::Topology::Peer {
            listen: Vec::new(),
            connect: vec![world.clone()],
            multicast: false,
        }
        .config()
        .unwrap();
        let session = tokio::time::timeout(std::time::Duration::from_secs(10), zenoh::open(config))
            .await
            .expect("the watching session opens in time")
            .unwrap();
        let counts = done_by.clone();
        let events = session
            .declare_subscriber(keys.all_telemetry())
            .callback(move |sample| {
                if let Ok(capmesh_protocol::Message::Event(e)) =
                    capmesh_protocol::decode(&sample.payload().to_bytes())
                {
                    if e.kind
                        == capmesh_protocol::messages::robot_to_observer::EventKind::ActionDone
                    {
                        *counts.lock().unwrap().entry(e.robot).or_insert(0) += 1;
                    }
                }
            })
            .await
            .unwrap();
        (session, events)
    });

    for (job, to, helper) in [("job1", "M1", "O1"), ("job2", "S2", "S1")] {
        let (code, v, err) = inject_with_site(&fleet, &world, job, to, "passive");
        assert_eq!(code, Some(0), "{job}: {err}\n{}", procs.logs());
        assert_eq!(v["status"], "done", "{job}: {v}\n{}", procs.logs());
        assert_eq!(
            strings(&v["helpers"]),
            vec![helper.to_string()],
            "{job}: {v}"
        );
    }
    runtime.block_on(async {
        let _ = tokio::time::timeout(std::time::Duration::from_secs(5), session.close()).await;
    });
    let done_by = done_by.lock().unwrap().clone();
    for pi_robot in ["O1", "S1"] {
        assert!(
            done_by.get(pi_robot).is_some_and(|&n| n > 0),
            "{pi_robot} (aarch64) performed no action: {done_by:?}\n{}",
            procs.logs()
        );
    }
    for (name, code) in procs.terminate() {
        assert_eq!(
            code,
            Some(0),
            "{name} did not exit 0 on SIGTERM\n{}",
            procs.logs()
        );
    }
}

/// `capmesh alive`: bad input is exit code 2 naming the flag; robots that are not there are
/// exit code 1 naming them; a robot on the mesh is listed (and `--robots` waits for it).
#[test]
fn alive_lists_the_robots_on_the_mesh() {
    fails_with(
        &["alive", "--robots", "a/b", "--connect", "tcp/127.0.0.1:1"],
        "--robots",
    );
    fails_with(&["alive"], "nothing to reach the fleet through");
    let port = capmesh_mesh::free_local_port().unwrap();
    let nobody = format!("tcp/127.0.0.1:{port}");
    let out = capmesh(&[
        "alive",
        "--robots",
        "M1",
        "--connect",
        &nobody,
        "--timeout-ms",
        "1500",
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("M1"), "{}", stderr(&out));

    let agent = agent_binary();
    let fleet = format!("alive{}", std::process::id());
    let mut procs = Processes::new();
    let world = start_world(&mut procs, &fleet, Some("M1"));
    start_robot(&mut procs, &agent, &[], "M1", &fleet, &world);
    let out = capmesh(&[
        "alive",
        "--robots",
        "M1",
        "--fleet",
        &fleet,
        "--connect",
        &world,
        "--timeout-ms",
        "30000",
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
    assert_eq!(strings(&v["alive"]), vec!["M1".to_string()], "{v}");
    assert_eq!(v["missing"].as_array().map(Vec::len), Some(0), "{v}");
    for (name, code) in procs.terminate() {
        assert_eq!(code, Some(0), "{name}\n{}", procs.logs());
    }
}
