//! `capmesh-agent` as a Raspberry Pi runs it, one robot per process: two robot processes on
//! loopback (peers, multicast off, one scope) form the paper's job-2 partnership when a job is
//! offered over plain zenoh, leave the mesh cleanly on SIGTERM, and bad input exits with code
//! 2 and an error that names the file and the field. Every wait has a deadline; the robot
//! processes are killed when the test ends, pass or fail.

use capmesh_agent::spec::load_scenario;
use capmesh_mesh::{free_local_port, Topology};
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::wire::{self, Message};
use capmesh_protocol::{Method, WorkingMode};
use std::collections::BTreeSet;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::Session;

/// The longest any one step may take.
const DEADLINE: Duration = Duration::from_secs(30);

fn workspace(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// Robot processes, each logging to a file; all are killed when this is dropped, so a failing
/// test leaves none behind.
struct Agents {
    dir: PathBuf,
    children: Vec<(String, Child)>,
}

impl Agents {
    fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
            children: Vec::new(),
        }
    }

    fn spawn(&mut self, id: &str, robot: &Path, args: &[&str]) {
        let log = File::create(self.dir.join(format!("{id}.log"))).expect("log file");
        let child = Command::new(env!("CARGO_BIN_EXE_capmesh-agent"))
            .arg("--robot")
            .arg(robot)
            .args(args)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("capmesh-agent starts");
        self.children.push((id.to_string(), child));
    }

    /// Every robot's log, for failure messages.
    fn logs(&self) -> String {
        self.children
            .iter()
            .map(|(id, _)| {
                let text = std::fs::read_to_string(self.dir.join(format!("{id}.log")))
                    .unwrap_or_else(|e| format!("(no log: {e})"));
                format!("--- {id} ---\n{text}")
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// Sends SIGTERM to every robot and waits (within the deadline) for each to exit. `None`
    /// when there is no `kill` command to send the signal with.
    fn terminate(&mut self) -> Option<Vec<(String, Option<ExitStatus>)>> {
        for (_, child) in &self.children {
            let sent = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            if sent.is_err() {
                return None;
            }
        }
        let deadline = Instant::now() + DEADLINE;
        let mut out = Vec::new();
        for (id, child) in &mut self.children {
            let status = loop {
                match child.try_wait() {
                    Ok(Some(status)) => break Some(status),
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    _ => break None,
                }
            };
            out.push((id.clone(), status));
        }
        Some(out)
    }
}

impl Drop for Agents {
    fn drop(&mut self) {
        for (_, child) in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The test's own zenoh peer: listening on `listen`, connecting to `connect`, no scouting.
async fn open_peer(listen: Vec<String>, connect: Vec<String>) -> Session {
    let config = Topology::Peer {
        listen,
        connect,
        multicast: false,
    }
    .config()
    .unwrap();
    tokio::time::timeout(DEADLINE, zenoh::open(config))
        .await
        .expect("session opens in time")
        .expect("session opens")
}

/// The robots whose liveliness tokens this session sees now.
async fn alive(session: &Session, keys: &Keys) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let Ok(replies) = session
        .liveliness()
        .get(keys.all_alive())
        .timeout(Duration::from_secs(1))
        .await
    else {
        return out;
    };
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            if let Some(id) = keys.robot_of(sample.key_expr().as_str()) {
                out.insert(id.to_string());
            }
        }
    }
    out
}

/// Waits until every robot of `ids` is seen, or panics with the robots' logs.
async fn wait_alive(session: &Session, keys: &Keys, ids: &[&str], agents: &Agents) {
    let want: BTreeSet<String> = ids.iter().map(|s| s.to_string()).collect();
    let deadline = Instant::now() + DEADLINE;
    loop {
        let seen = tokio::time::timeout(Duration::from_secs(2), alive(session, keys))
            .await
            .unwrap_or_default();
        if want.is_subset(&seen) {
            return;
        }
        if Instant::now() > deadline {
            panic!(
                "robots {want:?} not all alive within {DEADLINE:?} (seen {seen:?})\n{}",
                agents.logs()
            );
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Offers a job on the robot's `offer` key and decodes the Phase 1 reply.
async fn offer(
    session: &Session,
    keys: &Keys,
    robot: &str,
    offer: JobOffer,
) -> Result<JobRecord, String> {
    let bytes = wire::encode(&Message::JobOffer(offer)).map_err(|e| e.to_string())?;
    let replies = session
        .get(keys.offer(robot))
        .payload(bytes)
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(DEADLINE)
        .await
        .map_err(|e| format!("get: {e}"))?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|_| format!("no reply from {robot}"))?;
    let sample = reply
        .result()
        .map_err(|e| format!("error reply: {:?}", e.payload().to_bytes()))?;
    match wire::decode(&sample.payload().to_bytes()) {
        Ok(Message::JobRecord(record)) => Ok(record),
        Ok(other) => Err(format!("unexpected reply {}", other.kind())),
        Err(e) => Err(format!("reply does not decode: {e}")),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_robot_processes_form_the_job2_partnership() {
    let dir = tempfile::tempdir().unwrap();
    let m1_text = std::fs::read_to_string(workspace("deploy/robots/M1.toml")).unwrap();
    let m2_text = m1_text.replacen("id = \"M1\"", "id = \"M2\"", 1);
    assert_ne!(
        m1_text, m2_text,
        "deploy/robots/M1.toml has no `id = \"M1\"` line"
    );
    let m1 = dir.path().join("M1.toml");
    let m2 = dir.path().join("M2.toml");
    std::fs::write(&m1, &m1_text).unwrap();
    std::fs::write(&m2, &m2_text).unwrap();

    let fleet = format!("agentbin{}", std::process::id());
    let keys = Keys::new(&fleet).unwrap();
    let [p1, p2, pt] = [(); 3].map(|()| free_local_port().unwrap());
    let common = ["--fleet", &fleet, "--scope", "lab", "--mode", "peer"];

    let mut agents = Agents::new(dir.path());
    let listen1 = endpoint(p1);
    agents.spawn("M1", &m1, &[&common[..], &["--listen", &listen1]].concat());

    // The test's own peer, linked to both robots (zenoh peers do not route for each other):
    // it connects to M1, and M2 connects to it.
    let session = open_peer(vec![endpoint(pt)], vec![endpoint(p1)]).await;
    wait_alive(&session, &keys, &["M1"], &agents).await;

    // M2 starts once M1 listens, so its session links to M1 (and to the test) before it
    // declares itself.
    let (listen2, test) = (endpoint(p2), endpoint(pt));
    let m2_args = ["--listen", &listen2, "--connect", &listen1];
    let m2_args = [&m2_args[..], &["--connect", &test]].concat();
    agents.spawn("M2", &m2, &[&common[..], &m2_args].concat());
    wait_alive(&session, &keys, &["M1", "M2"], &agents).await;

    let scenario = load_scenario(&workspace("orchestrator/scenarios/paper.toml")).unwrap();
    let job = scenario.job("job2").unwrap().clone();
    let job_offer = JobOffer::new(1, job, Method::Passive);
    let record = tokio::time::timeout(DEADLINE, offer(&session, &keys, "M2", job_offer))
        .await
        .unwrap_or_else(|_| Err(format!("no outcome within {DEADLINE:?}")));
    let record = match record {
        Ok(r) => r,
        Err(e) => panic!("offer to M2: {e}\n{}", agents.logs()),
    };
    assert!(
        record.status == JobStatus::Committed
            && record.mode == Some(WorkingMode::Partnership)
            && record.helpers == ["M1"]
            && record.agent == "M2",
        "job2 -> M2 (passive) with M1 near should be a partnership with M1: {record:?}\n{}",
        agents.logs()
    );

    let _ = tokio::time::timeout(Duration::from_secs(5), session.close()).await;

    // SIGTERM is the shutdown signal: both robots leave the mesh and exit 0.
    match agents.terminate() {
        Some(statuses) => {
            for (id, status) in statuses {
                assert!(
                    status.is_some_and(|s| s.success()),
                    "{id} after SIGTERM: {status:?}\n{}",
                    agents.logs()
                );
            }
            let logs = agents.logs();
            assert_eq!(logs.matches("left the mesh").count(), 2, "{logs}");
        }
        None => eprintln!("no `kill` command: SIGTERM not checked (the processes are killed)"),
    }
}

/// `capmesh-agent --driver dry-run`: the robot serves its own body with the example driver,
/// so its `act` key answers in the process (a report, a move that changes the pose), and
/// the robot leaves the mesh cleanly on SIGTERM.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_with_the_dry_run_driver_serves_its_own_body() {
    let dir = tempfile::tempdir().unwrap();
    let fleet = format!("dryrun{}", std::process::id());
    let keys = Keys::new(&fleet).unwrap();
    let port = free_local_port().unwrap();
    let robot = workspace("deploy/robots/S1.toml");
    let mut agents = Agents::new(dir.path());
    let listen = endpoint(port);
    agents.spawn(
        "S1",
        &robot,
        &[
            "--fleet", &fleet, "--listen", &listen, "--driver", "dry-run",
        ],
    );
    let session = open_peer(Vec::new(), vec![listen.clone()]).await;
    wait_alive(&session, &keys, &["S1"], &agents).await;
    let act = |action_id, command| {
        Message::Act(capmesh_protocol::messages::robot_to_driver::Act {
            robot: "S1".into(),
            action_id,
            command,
        })
    };
    use capmesh_protocol::messages::robot_to_driver::Command as Do;
    let mut outcomes = Vec::new();
    for (id, command) in [
        (1, Do::Report),
        (
            2,
            Do::MoveTo {
                goal_units: [1.2, 0.0],
                within_units: 0.2,
            },
        ),
    ] {
        let mut replies =
            capmesh_mesh::call(&session, &keys.act("S1"), &act(id, command), DEADLINE)
                .await
                .unwrap();
        let drops = capmesh_mesh::DropCounter::default();
        let outcome = replies
            .first(&drops, |m| match m {
                Message::Outcome(o) => Some(o),
                _ => None,
            })
            .await
            .unwrap_or_else(|| panic!("no outcome for action {id}\n{}", agents.logs()));
        outcomes.push(outcome);
    }
    assert_eq!(outcomes[0].error, None, "{:?}", outcomes[0]);
    assert_eq!(outcomes[0].body.pose, [0.0, 0.0, 0.0]);
    assert_eq!(outcomes[1].error, None, "{:?}", outcomes[1]);
    assert!(
        (outcomes[1].body.pose[0] - 1.0).abs() < 1e-9,
        "{:?}",
        outcomes[1]
    );
    // One unit at S1's 1.2 units/s, in real time.
    assert!(outcomes[1].sim_time_s >= 0.8, "{:?}", outcomes[1]);
    let _ = tokio::time::timeout(Duration::from_secs(5), session.close()).await;
    if let Some(statuses) = agents.terminate() {
        for (id, status) in statuses {
            assert!(
                status.is_some_and(|s| s.success()),
                "{id}: {status:?}\n{}",
                agents.logs()
            );
        }
    }
    let (code, err) = run_agent(
        dir.path(),
        &["--robot", robot.to_str().unwrap(), "--driver", "motors"],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--driver"), "{err}");
}

/// Runs `capmesh-agent` with `args` to completion (killed after the deadline): exit code and
/// stderr.
fn run_agent(dir: &Path, args: &[&str]) -> (Option<i32>, String) {
    let err_path = dir.join("stderr.txt");
    let mut child = Command::new(env!("CARGO_BIN_EXE_capmesh-agent"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(File::create(&err_path).unwrap())
        .spawn()
        .expect("capmesh-agent starts");
    let deadline = Instant::now() + DEADLINE;
    let status = loop {
        match child.try_wait().unwrap() {
            Some(status) => break status,
            None if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
            None => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("capmesh-agent {args:?} still running after {DEADLINE:?}");
            }
        }
    };
    (status.code(), std::fs::read_to_string(&err_path).unwrap())
}

#[test]
fn bad_input_exits_2_naming_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let m1_text = std::fs::read_to_string(workspace("deploy/robots/M1.toml")).unwrap();
    let bad = m1_text.replacen("domain = \"perception\"", "domain = \"sight\"", 1);
    assert_ne!(bad, m1_text);
    let bad_path = dir.path().join("bad-robot.toml");
    std::fs::write(&bad_path, bad).unwrap();
    let bad_file = bad_path.to_str().unwrap();

    let (code, stderr) = run_agent(dir.path(), &["--robot", bad_file]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.starts_with("error: "), "{stderr}");
    assert!(stderr.contains(bad_file), "names the file: {stderr}");
    assert!(
        stderr.contains("model.components[0].domain"),
        "names the field: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");

    // A value out of range, caught by validation rather than the parser.
    let flat = m1_text.replacen("battery_pct = 100.0", "battery_pct = 150.0", 1);
    let flat_path = dir.path().join("flat.toml");
    std::fs::write(&flat_path, flat).unwrap();
    let (code, stderr) = run_agent(dir.path(), &["--robot", flat_path.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("flat.toml: battery_pct"), "{stderr}");

    // Names that cannot be a key expression chunk, a missing robot file, a broken zenoh
    // configuration file: all refused before touching the network.
    let good = dir.path().join("M1.toml");
    std::fs::write(&good, &m1_text).unwrap();
    let good = good.to_str().unwrap();
    let zenoh_path = dir.path().join("zenoh.json5");
    std::fs::write(&zenoh_path, "{ mode: \"pier\" }").unwrap();
    let zenoh_file = zenoh_path.to_str().unwrap();
    let cases: [(&[&str], &str); 5] = [
        (&["--robot", good, "--fleet", "a/b"], "--fleet"),
        (&["--robot", good, "--scope", "lab/*"], "--scope"),
        (&["--robot", good, "--connect", "nowhere"], "--connect"),
        (&["--robot", "no-such-robot.toml"], "no-such-robot.toml"),
        (
            &["--robot", good, "--zenoh-config", zenoh_file],
            "zenoh.json5",
        ),
    ];
    for (args, named) in cases {
        let (code, stderr) = run_agent(dir.path(), args);
        assert_eq!(code, Some(2), "{args:?}: {stderr}");
        assert!(
            stderr.starts_with("error: ") && stderr.contains(named),
            "{args:?}: should name {named}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}
