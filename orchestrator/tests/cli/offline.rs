//! `capmesh match` and `capmesh cases` offline: every reference case through `capmesh match
//! --json`, the report in `docs/paper-cases.md` kept current, and bad input (scenario files,
//! ids, files that cannot be read) turned into a clear error with exit code 2.

use crate::support::*;
use capmesh_orchestrator::paper_cases as cases;
use serde_json::Value;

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

/// `capmesh dispatch` on a file that is not a dispatch store (text; another application's
/// SQLite database) or cannot be created: exit code 2, the error naming the file, before it
/// touches the mesh; `capmesh submit` and `capmesh jobs` refuse bad input the same way.
#[test]
fn dispatch_refuses_a_bad_store_and_operators_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("notes.txt");
    std::fs::write(&text, "not a database, just words\n").unwrap();
    let text = text.to_str().unwrap();
    fails_with(
        &["dispatch", "--store", text, "--connect", "tcp/127.0.0.1:1"],
        &format!("{text}: cannot open the dispatch store"),
    );
    let other = dir.path().join("other.sqlite");
    another_applications_database(&other);
    let other = other.to_str().unwrap();
    fails_with(
        &["dispatch", "--store", other, "--connect", "tcp/127.0.0.1:1"],
        other,
    );
    fails_with(
        &[
            "dispatch",
            "--store",
            "/nonexistent/dir/jobs.sqlite",
            "--connect",
            "tcp/127.0.0.1:1",
        ],
        "/nonexistent/dir/jobs.sqlite",
    );
    fails_with(
        &["dispatch", "--store", text, "--id", "a/b", "--connect", "x"],
        "--id",
    );
    fails_with(
        &["submit", "--job", "job9", "--connect", "tcp/127.0.0.1:1"],
        "no job `job9`",
    );
    fails_with(
        &[
            "submit",
            "--job",
            "job2",
            "--deadline-s",
            "0",
            "--connect",
            "tcp/127.0.0.1:1",
        ],
        "--deadline-s",
    );
    fails_with(
        &["jobs", "list", "--fleet", "a/b", "--connect", "x"],
        "--fleet",
    );
}

/// On a secure fleet `capmesh dispatch` goes by its certificate's name and `capmesh jobs`
/// by the operator's: another `--id` or `--as` is exit code 2 naming both, and so is a
/// dispatcher the rules do not name, before anything touches the mesh (the rules would let
/// the session serve or ask nothing). `capmesh certs` gives a new fleet a `dispatcher`.
#[test]
fn on_a_secure_fleet_the_dispatcher_and_operators_go_by_their_certificates() {
    let dir = tempfile::tempdir().unwrap();
    let fleet = dir.path().join("fleet");
    let fleet_s = fleet.to_str().unwrap();
    let out = capmesh(&["certs", "--dir", fleet_s, "--robot", "M1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("dispatcher (dispatcher): cert.pem issued"),
        "{}",
        stdout(&out)
    );
    let config = |name: &str| fleet.join(name).join("zenoh.json5");
    let store = dir.path().join("jobs.sqlite");
    let (dispatcher, operator) = (config("dispatcher"), config("operator"));
    fails_with(
        &[
            "dispatch",
            "--store",
            store.to_str().unwrap(),
            "--id",
            "dispatcher",
            "--zenoh-config",
            operator.to_str().unwrap(),
        ],
        "--id dispatcher: the session's certificate is `operator`'s",
    );
    fails_with(
        &[
            "dispatch",
            "--store",
            store.to_str().unwrap(),
            "--id",
            "main",
            "--zenoh-config",
            dispatcher.to_str().unwrap(),
        ],
        "--id main: the session's certificate is `dispatcher`'s",
    );
    // Another member's configuration, by its own name: no dispatcher in the rules.
    fails_with(
        &[
            "dispatch",
            "--store",
            store.to_str().unwrap(),
            "--zenoh-config",
            operator.to_str().unwrap(),
        ],
        "`operator` is no dispatcher in the fleet's rules",
    );
    fails_with(
        &[
            "jobs",
            "list",
            "--as",
            "operator",
            "--zenoh-config",
            dispatcher.to_str().unwrap(),
        ],
        "--as operator: the session's certificate is `dispatcher`'s",
    );
    assert!(!store.exists(), "no store was made before the refusal");
}

/// A SQLite file of another application at `path`: a dispatch store made, closed, and its
/// header's application id (offset 68, big endian) changed.
fn another_applications_database(path: &std::path::Path) {
    drop(capmesh_dispatch::Store::open(path).unwrap());
    let mut bytes = std::fs::read(path).unwrap();
    bytes[68..72].copy_from_slice(&0x1234_5678u32.to_be_bytes());
    std::fs::write(path, bytes).unwrap();
}
