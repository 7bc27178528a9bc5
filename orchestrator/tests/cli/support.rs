//! What the CLI tests share: running `capmesh`, reading its output, and the long-running
//! processes of one test (`capmesh world`, `capmesh-agent` robots) started, waited for and
//! stopped.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

pub fn capmesh(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_capmesh"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("capmesh runs")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .map(|a| {
            a.iter()
                .filter_map(|s| s.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default()
}

pub fn fails_with(args: &[&str], needle: &str) {
    let out = capmesh(args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(err.contains(needle), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

/// Long-running processes of one test (`capmesh world`, `capmesh-agent`), each logging to a
/// file; every one still running is killed when this is dropped, so a failing test leaves
/// none behind.
pub struct Processes {
    pub dir: tempfile::TempDir,
    children: Vec<(String, std::process::Child)>,
}

impl Processes {
    pub fn new() -> Self {
        Self {
            dir: tempfile::tempdir().unwrap(),
            children: Vec::new(),
        }
    }

    /// Starts `program` (after `prefix`, e.g. an emulator and its flags) with `args`.
    pub fn spawn(&mut self, name: &str, program: &Path, prefix: &[String], args: &[String]) {
        let log = std::fs::File::create(self.dir.path().join(format!("{name}.log"))).unwrap();
        let mut command = match prefix.split_first() {
            Some((first, rest)) => {
                let mut c = Command::new(first);
                c.args(rest).arg(program);
                c
            }
            None => Command::new(program),
        };
        let child = command
            .args(args)
            .current_dir(root())
            .env("RUST_LOG", "info,zenoh=warn")
            .stdin(std::process::Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("{name}: {} does not start: {e}", program.display()));
        self.children.push((name.to_string(), child));
    }

    pub fn logs(&self) -> String {
        self.children
            .iter()
            .map(|(name, _)| {
                let text = std::fs::read_to_string(self.dir.path().join(format!("{name}.log")))
                    .unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(15).collect();
                let tail: Vec<&str> = tail.into_iter().rev().collect();
                format!("--- {name} ---\n{}", tail.join("\n"))
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// SIGTERM to every process, then each one's exit code (`None`: still running after
    /// 30 s, or killed by a signal).
    pub fn terminate(&mut self) -> Vec<(String, Option<i32>)> {
        for (_, child) in &self.children {
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
        }
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        self.children
            .iter_mut()
            .map(|(name, child)| {
                let code = loop {
                    match child.try_wait() {
                        Ok(Some(status)) => break status.code(),
                        Ok(None) if std::time::Instant::now() < deadline => {
                            std::thread::sleep(std::time::Duration::from_millis(20))
                        }
                        _ => break None,
                    }
                };
                (name.clone(), code)
            })
            .collect()
    }
}

impl Drop for Processes {
    fn drop(&mut self) {
        for (_, child) in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The `capmesh-agent` binary of this build: cargo builds it beside `capmesh` for
/// `cargo test --workspace` (README's and CI's test command).
pub fn agent_binary() -> PathBuf {
    let path = Path::new(env!("CARGO_BIN_EXE_capmesh")).with_file_name("capmesh-agent");
    assert!(
        path.exists(),
        "{} is not built: run `cargo test --workspace` (or `cargo build -p capmesh-agent` \
         before `cargo test -p capmesh-orchestrator`)",
        path.display()
    );
    path
}

pub fn strings_of(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

/// `capmesh world` on a fresh port for `fleet`, and its endpoint.
pub fn start_world(procs: &mut Processes, fleet: &str, robots: Option<&str>) -> String {
    let endpoint = format!("tcp/127.0.0.1:{}", capmesh_mesh::free_local_port().unwrap());
    let mut args = strings_of(&["world", "--fleet", fleet, "--listen", &endpoint]);
    if let Some(ids) = robots {
        args.extend(strings_of(&["--robots", ids]));
    }
    procs.spawn(
        "world",
        Path::new(env!("CARGO_BIN_EXE_capmesh")),
        &[],
        &args,
    );
    endpoint
}

/// A robot process of deploy/robots/<id>.toml, a peer that listens on a port of its own
/// and connects to the world (gossip links the robots to each other).
pub fn start_robot(
    procs: &mut Processes,
    program: &Path,
    prefix: &[String],
    id: &str,
    fleet: &str,
    world: &str,
) {
    let listen = format!("tcp/127.0.0.1:{}", capmesh_mesh::free_local_port().unwrap());
    let robot = format!("deploy/robots/{id}.toml");
    procs.spawn(
        id,
        program,
        prefix,
        &strings_of(&[
            "--robot",
            &robot,
            "--fleet",
            fleet,
            "--listen",
            &listen,
            "--connect",
            world,
        ]),
    );
}

/// Waits (up to 90 s: robots under qemu start slowly) until every robot of `ids` has its
/// liveliness token on the mesh, seen from a session linked to the world; panics with the
/// processes' logs otherwise. A job offered before its helpers are up is infeasible.
pub fn wait_robots_alive(procs: &Processes, fleet: &str, world: &str, ids: &[&str]) {
    let keys = capmesh_protocol::keys::Keys::new(fleet).unwrap();
    let want: std::collections::BTreeSet<String> = ids.iter().map(|s| s.to_string()).collect();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let seen = runtime.block_on(async {
        let config = capmesh_mesh::Topology::Peer {
            listen: Vec::new(),
            connect: vec![world.to_string()],
            multicast: false,
        }
        .config()
        .unwrap();
        let step = std::time::Duration::from_secs(2);
        let session = tokio::time::timeout(std::time::Duration::from_secs(10), zenoh::open(config))
            .await
            .expect("the watching session opens in time")
            .unwrap();
        let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs(90);
        let mut seen = std::collections::BTreeSet::new();
        while tokio::time::Instant::now() < deadline && !want.is_subset(&seen) {
            seen.clear();
            if let Ok(replies) = session
                .liveliness()
                .get(keys.all_alive())
                .timeout(step)
                .await
            {
                while let Ok(Ok(reply)) = tokio::time::timeout(step, replies.recv_async()).await {
                    if let Ok(sample) = reply.result() {
                        if let Some(id) = keys.robot_of(sample.key_expr().as_str()) {
                            seen.insert(id.to_string());
                        }
                    }
                }
            }
            tokio::time::sleep(std::time::Duration::from_millis(200)).await;
        }
        let _ = tokio::time::timeout(step, session.close()).await;
        seen
    });
    assert!(
        want.is_subset(&seen),
        "robots {want:?} not all on the mesh within 90 s (seen {seen:?})\n{}",
        procs.logs()
    );
}

/// `capmesh inject --site --json` of one job: the final record.
pub fn inject_with_site(
    fleet: &str,
    world: &str,
    job: &str,
    to: &str,
    method: &str,
) -> (Option<i32>, Value, String) {
    let out = capmesh(&[
        "inject",
        "--job",
        job,
        "--to",
        to,
        "--method",
        method,
        "--fleet",
        fleet,
        "--connect",
        world,
        "--site",
        "--json",
        "--timeout-ms",
        "60000",
        "--done-timeout-ms",
        "240000",
    ]);
    let v = serde_json::from_str(&stdout(&out)).unwrap_or(Value::Null);
    (out.status.code(), v, stderr(&out))
}
