//! `capmesh` as people run it: every reference case through `capmesh match --json`, the
//! report in `docs/paper-cases.md` kept current, and bad input turned into a clear error with
//! exit code 2.

use capmesh_orchestrator::paper_cases as cases;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn capmesh(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_capmesh"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("capmesh runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .map(|a| {
            a.iter()
                .filter_map(|s| s.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn every_paper_case_through_capmesh_match() {
    let file = cases::load(&root().join("orchestrator/scenarios/paper-cases.toml")).unwrap();
    for case in &file.cases {
        let mut args: Vec<String> = [
            "match",
            "--json",
            "--job",
            &case.job,
            "--agent",
            &case.agent,
        ]
        .map(String::from)
        .to_vec();
        args.extend(["--method".into(), case.method.to_string()]);
        if case.chain {
            args.push("--chain".into());
        }
        if let Some(n) = &case.neighbours {
            args.extend(["--neighbours".into(), n.join(",")]);
        }
        for (id, pct) in &case.battery {
            args.extend(["--battery".into(), format!("{id}={pct}")]);
        }
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = capmesh(&refs);
        assert!(out.status.success(), "{}: {}", case.id, stderr(&out));
        let v: Value = serde_json::from_str(&stdout(&out)).unwrap();
        let e = &case.expect;
        assert_eq!(v["feasible"], Value::Bool(e.feasible), "{}", case.id);
        let mode = e
            .mode
            .map(|m| Value::String(m.to_string()))
            .unwrap_or(Value::Null);
        assert_eq!(v["mode"], mode, "{}", case.id);
        assert_eq!(strings(&v["helpers"]), e.helpers, "{}", case.id);
        assert_eq!(strings(&v["stack"]), e.stack, "{}", case.id);
        assert_eq!(v["agent"], Value::String(case.agent.clone()), "{}", case.id);
        assert!(v["scores"].is_object(), "{}", case.id);
        if e.feasible {
            assert!(v["reason"].is_null(), "{}", case.id);
        } else {
            let reason = v["reason"].as_str().unwrap_or_default();
            assert!(
                reason.contains("cannot do"),
                "{}: reason {reason:?}",
                case.id
            );
        }
        match case.method {
            capmesh_agent::Method::Passive => {
                let rows = v["c_req"].as_array().expect("Method 1 prints C_req");
                assert!(rows
                    .iter()
                    .all(|r| r.as_array().is_some_and(|r| r.len() == 5)));
            }
            capmesh_agent::Method::Active => assert!(v["c_req"].is_null()),
        }
    }
}

#[test]
fn c_req_and_table_for_job1_to_m1() {
    let out = capmesh(&[
        "match", "--json", "--job", "job1", "--agent", "M1", "--method", "passive",
    ]);
    let v: Value = serde_json::from_str(&stdout(&out)).unwrap();
    // Default structure: levels 1..3 per domain. M1 lacks level 2 and 3 perception (eq. 11:
    // whole rows, since r_min = 0 there); nothing else.
    let rows: Vec<Vec<i64>> = v["c_req"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_i64().unwrap())
                .collect()
        })
        .collect();
    let expected: Vec<Vec<i64>> = vec![
        vec![1, 0, 0, 0, 0],
        vec![2, 1, 1, 1, 1],
        vec![3, 1, 1, 1, 1],
        vec![1, 0, 0, 0, 0],
        vec![2, 0, 0, 0, 0],
        vec![3, 0, 0, 0, 0],
        vec![1, 0, 0, 0, 0],
        vec![2, 0, 0, 0, 0],
        vec![3, 0, 0, 0, 0],
    ];
    assert_eq!(rows, expected);

    let table = capmesh(&["match", "--job", "job1", "--agent", "M1"]);
    let text = stdout(&table);
    assert!(text.contains("decision: assembly, tower M1 / O1"), "{text}");
    assert!(text.contains("C_req = [s q P]"), "{text}");
}

#[test]
fn docs_paper_cases_is_current() {
    let out = capmesh(&["cases", "--markdown"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let committed = std::fs::read_to_string(root().join("docs/paper-cases.md")).unwrap();
    assert!(
        stdout(&out) == committed,
        "docs/paper-cases.md is stale: regenerate it with \
         `cargo run -p capmesh-orchestrator --bin capmesh -- cases --markdown > docs/paper-cases.md`"
    );
    let summary = capmesh(&["cases"]);
    assert!(summary.status.success(), "{}", stderr(&summary));
}

/// Writes the paper scenario with one edit, runs `capmesh match` on it, and returns stderr
/// after checking the exit code is 2 and the message names the file.
fn bad_scenario(edit: impl Fn(&str) -> String) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scenario.toml");
    let text = std::fs::read_to_string(root().join("orchestrator/scenarios/paper.toml")).unwrap();
    std::fs::write(&path, edit(&text)).unwrap();
    let out = capmesh(&[
        "match",
        "--scenario",
        path.to_str().unwrap(),
        "--job",
        "job1",
        "--agent",
        "M1",
    ]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(path.to_str().unwrap()),
        "names the file: {err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    err
}

#[test]
fn missing_field_is_named() {
    let err = bad_scenario(|t| t.replacen("height_units = 4\n", "", 1));
    assert!(
        err.contains("models[0]") && err.contains("missing field `height_units`"),
        "{err}"
    );
}

#[test]
fn unknown_domain_is_named() {
    let err = bad_scenario(|t| t.replacen("domain = \"perception\"", "domain = \"sight\"", 1));
    assert!(err.contains("models[0].components[0].domain"), "{err}");
    assert!(err.contains("unknown variant `sight`"), "{err}");
}

#[test]
fn negative_level_is_named() {
    let err = bad_scenario(|t| t.replacen("level = 1,", "level = -1,", 1));
    assert!(err.contains("models[0].components[0].level"), "{err}");
}

#[test]
fn zero_level_is_named() {
    let err = bad_scenario(|t| t.replacen("level = 1,", "level = 0,", 1));
    assert!(
        err.contains("models[0].components[0].level: must be >= 1"),
        "{err}"
    );
}

#[test]
fn duplicate_robot_id_is_named() {
    let err = bad_scenario(|t| t.replacen("id = \"B2\"", "id = \"B1\"", 1));
    assert!(err.contains("robots[1].id: duplicate id `B1`"), "{err}");
}

#[test]
fn unknown_model_is_named() {
    let err = bad_scenario(|t| t.replacen("model = \"O4\"", "model = \"O5\"", 1));
    assert!(
        err.contains("robots[11].model: unknown model `O5`"),
        "{err}"
    );
}

/// Numbers TOML accepts but no robot or job can be are refused before any decision code runs
/// (a requirement count of 2^32 - 1 once made `match --method active` allocate 51 GB), and
/// a huge line is quoted as a short excerpt.
#[test]
fn absurd_numbers_are_named_and_long_lines_excerpted() {
    let err = bad_scenario(|t| t.replacen("height_units = 5", "height_units = 4294967295", 1));
    assert!(err.contains(".height_units: must be at most 1024"), "{err}");
    let err = bad_scenario(|t| {
        let job1 = t.find("id = \"job1\"").unwrap();
        let count = job1 + t[job1..].find("type = 1,").unwrap() + "type = 1,".len();
        format!("{} count = 4294967295,{}", &t[..count], &t[count..])
    });
    assert!(
        err.contains("jobs[0].requirements[1].count: must be at most 64"),
        "{err}"
    );
    let err = bad_scenario(|t| format!("{t}\nbad = \"{}\" x\n", "y".repeat(10_000_000)));
    assert!(err.len() < 2_000, "{} bytes", err.len());
}

#[test]
fn not_toml_is_an_error() {
    let err = bad_scenario(|t| format!("{t}\n[[robots]\n"));
    assert!(err.contains("TOML parse error"), "{err}");
}

fn fails_with(args: &[&str], needle: &str) {
    let out = capmesh(args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(err.contains(needle), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn unknown_ids_and_unreadable_files() {
    fails_with(
        &["match", "--job", "job9", "--agent", "M1"],
        "--job: no job `job9`",
    );
    fails_with(
        &["match", "--job", "job1", "--agent", "X1"],
        "--agent: no robot `X1`",
    );
    fails_with(
        &[
            "match",
            "--job",
            "job1",
            "--agent",
            "M1",
            "--neighbours",
            "O1,Z9",
        ],
        "--neighbours: unknown robot `Z9`",
    );
    fails_with(
        &[
            "match",
            "--job",
            "job1",
            "--agent",
            "M1",
            "--battery",
            "Q1=20",
        ],
        "--battery: unknown robot `Q1`",
    );
    fails_with(
        &[
            "match", "--job", "job1", "--agent", "M1", "--method", "greedy",
        ],
        "greedy",
    );
    fails_with(
        &[
            "match",
            "--scenario",
            "no/such/file.toml",
            "--job",
            "job1",
            "--agent",
            "M1",
        ],
        "no/such/file.toml: cannot read",
    );
}

#[test]
fn sim_runs_the_paper_scenario_to_done_and_writes_records_and_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    let out = capmesh(&["sim", "--out", dir.path().to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(
        text.contains("9 job(s): 8 done"),
        "{text}\n{}",
        stderr(&out)
    );
    let summary = std::fs::read_to_string(dir.path().join("summary.txt")).unwrap();
    assert_eq!(summary.trim(), text.trim());
    let path = dir.path().join("records.json");
    let records: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let records = records.as_array().unwrap();
    assert_eq!(records.len(), 9);
    for r in records {
        for field in [
            "job",
            "agent",
            "mode",
            "helpers",
            "phase1_ms",
            "completion_s",
            "status",
            "reason",
        ] {
            assert!(r.get(field).is_some(), "{field} missing in {r}");
        }
        if r["status"] == "done" {
            assert!(r["completion_s"].as_f64().unwrap() > 0.0, "{r}");
            assert!(r["mode"].is_string(), "{r}");
        }
    }
    // Job 1 to M1 assembles with O1 (the only heat sensor is in range on this floor); Job 1
    // to B1 cannot be done.
    assert_eq!(records[0]["stack"], serde_json::json!(["M1", "O1"]));
    assert_eq!(records[0]["status"], "done");
    assert_eq!(records[1]["status"], "infeasible");
    assert!(records[1]["reason"]
        .as_str()
        .unwrap()
        .contains("non-assemblable"));
    // The recording is saved next to the summary by default.
    let rrd = std::fs::metadata(dir.path().join("sim.rrd")).unwrap();
    assert!(rrd.len() > 1000, "{} bytes", rrd.len());
}

#[test]
fn sim_rejects_bad_input() {
    fails_with(
        &["sim", "--scenario", "missing.toml"],
        "missing.toml: cannot read",
    );
    fails_with(&["sim", "--robots", "0"], "--robots");
    fails_with(&["sim", "--rerun", "bogus"], "--rerun");
    fails_with(&["sim", "--rerun", "save="], "needs a file path");
}

#[test]
fn viz_and_experiment_reject_bad_input() {
    fails_with(&["viz"], "nothing to attach to");
    fails_with(
        &["viz", "--connect", "tcp/127.0.0.1:1", "--rerun", "off"],
        "--rerun off",
    );
    fails_with(&["experiment", "efficiency", "--runs", "0"], "--runs");
    fails_with(
        &["experiment", "efficiency", "--scenario", "no/such.toml"],
        "no/such.toml: cannot read",
    );
}

#[test]
fn inject_exit_codes() {
    // Bad input: 2, naming the flag, before any session opens.
    fails_with(
        &["inject", "--job", "job9", "--to", "M1"],
        "--job: no job `job9`",
    );
    // Nothing listens on the port: the client session cannot open, which is the mesh not
    // delivering (1), not bad input. A peer session opens, but sees no robot.
    let port = capmesh_mesh::free_local_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    for (mode, needle) in [
        ("client", "cannot open the zenoh session"),
        ("peer", "no robot `M1` on fleet `capmesh`"),
    ] {
        let args = [
            "inject",
            "--job",
            "job2",
            "--to",
            "M1",
            "--mode",
            mode,
            "--connect",
            &endpoint,
            "--timeout-ms",
            "1500",
        ];
        let out = capmesh(&args);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        // zenoh's own warnings may come first.
        assert!(
            err.lines()
                .any(|l| l.starts_with("error: ") && l.contains(needle)),
            "{args:?}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn experiment_efficiency_writes_the_table_the_report_and_the_chart() {
    // The paper's scenario with two of its efficiency entries: one job, two modes.
    let paper = std::fs::read_to_string(root().join("orchestrator/scenarios/paper.toml")).unwrap();
    let fleet_and_jobs = &paper[..paper.find("[[efficiency]]").unwrap()];
    let scenario = format!(
        "{fleet_and_jobs}\
         [[efficiency]]\njob = \"job2\"\nagent = \"S2\"\nmethod = \"passive\"\nmode = \"solo\"\n\
         [[efficiency]]\njob = \"job2\"\nagent = \"S2\"\nmethod = \"passive\"\nmode = \"partnership\"\n"
    );
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("two.toml");
    std::fs::write(&file, scenario).unwrap();
    let out_dir = dir.path().join("out");
    let out = capmesh(&[
        "experiment",
        "efficiency",
        "--scenario",
        file.to_str().unwrap(),
        "--runs",
        "2",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let csv = std::fs::read_to_string(out_dir.join("efficiency.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 1 + 2 * 2, "{csv}");
    assert!(
        rows[0].starts_with("job,mode,agent,method,seed,status"),
        "{csv}"
    );
    assert!(rows[1..].iter().all(|r| r.contains(",done,")), "{csv}");
    let md = std::fs::read_to_string(out_dir.join("efficiency.md")).unwrap();
    assert!(md.contains("| job2 | partnership | 2/2 |"), "{md}");
    assert!(md.contains("job2: partnership"), "{md}");
    let svg = std::fs::read_to_string(out_dir.join("efficiency.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("partnership"));
}

/// Phase 1 on the mesh for an assembly job (issue 14): the agents are those whose
/// neighbourhood can make a tower, and every sample commits an assembly whose helpers all
/// accepted.
#[test]
fn bench_phase1_runs_an_assembly_job() {
    let out = capmesh(&[
        "bench", "phase1", "--method", "active", "--job", "job3c", "--robots", "24", "--rounds",
        "4", "--warmup", "1", "--json",
    ]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(0), "{err}");
    let text = stdout(&out);
    let v: Value = serde_json::from_str(text.lines().last().unwrap_or_default()).unwrap();
    assert_eq!(v["failures"], 0, "{v}");
    assert_eq!(v["modes"]["assembly"], 4, "{v}");
    let sizes = v["team_sizes"].as_object().unwrap();
    assert!(
        sizes.keys().all(|k| k.parse::<usize>().unwrap() >= 2),
        "{v}"
    );
}

/// Long-running processes of one test (`capmesh world`, `capmesh-agent`), each logging to a
/// file; every one still running is killed when this is dropped, so a failing test leaves
/// none behind.
struct Processes {
    dir: tempfile::TempDir,
    children: Vec<(String, std::process::Child)>,
}

impl Processes {
    fn new() -> Self {
        Self {
            dir: tempfile::tempdir().unwrap(),
            children: Vec::new(),
        }
    }

    /// Starts `program` (after `prefix`, e.g. an emulator and its flags) with `args`.
    fn spawn(&mut self, name: &str, program: &Path, prefix: &[String], args: &[String]) {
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

    fn logs(&self) -> String {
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
    fn terminate(&mut self) -> Vec<(String, Option<i32>)> {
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
fn agent_binary() -> PathBuf {
    let path = Path::new(env!("CARGO_BIN_EXE_capmesh")).with_file_name("capmesh-agent");
    assert!(
        path.exists(),
        "{} is not built: run `cargo test --workspace` (or `cargo build -p capmesh-agent` \
         before `cargo test -p capmesh-orchestrator`)",
        path.display()
    );
    path
}

fn strings_of(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

/// `capmesh world` on a fresh port for `fleet`, and its endpoint.
fn start_world(procs: &mut Processes, fleet: &str, robots: Option<&str>) -> String {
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
fn start_robot(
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
fn wait_robots_alive(procs: &Processes, fleet: &str, world: &str, ids: &[&str]) {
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
fn inject_with_site(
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
            .declare_subscriber(keys.all_events())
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

/// `capmesh fleet`: bad input is exit code 2 naming the flag; a small floor split over two
/// processes, both clients of one router, is on the mesh as one fleet (every robot of the
/// floor seen through the router), prints its start-up figures and exits 0 on SIGTERM.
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
    for host in ["0", "1"] {
        let log = std::fs::read_to_string(procs.dir.path().join(format!("fleet-{host}.log")))
            .unwrap_or_default();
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
    }
    runtime.block_on(async {
        let _ = tokio::time::timeout(std::time::Duration::from_secs(5), router.close()).await;
    });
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
