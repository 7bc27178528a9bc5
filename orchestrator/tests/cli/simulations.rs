//! The commands that run a fleet in this process: `capmesh sim`, `capmesh experiment
//! efficiency`, `capmesh bench phase1`, `capmesh bench router` (with a zenohd), and the exit codes of `capmesh inject`, `viz` and
//! `experiment` on bad input.
use crate::support::*;
use serde_json::Value;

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

/// `capmesh bench router` without a zenohd it can start fails, naming it.
#[test]
fn bench_router_needs_a_zenohd() {
    let out = capmesh(&[
        "bench",
        "router",
        "--robots",
        "2",
        "--zenohd",
        "/nonexistent/zenohd",
        "--json",
    ]);
    assert_ne!(out.status.code(), Some(0));
    assert!(
        stderr(&out).contains("/nonexistent/zenohd"),
        "{}",
        stderr(&out)
    );
}

/// `capmesh bench router --robots 20` against a real zenohd: both sides measured, every
/// robot answering, the floor's clients declaring exactly their queryable and token as the
/// router counts them, a capmesh robot its four (issue 20), and their ratio.
#[test]
#[ignore = "needs zenohd: CAPMESH_ZENOHD=\"$(deploy/zenohd.sh --debug)\""]
fn bench_router_measures_robots_beside_the_floor() {
    let zenohd = std::env::var("CAPMESH_ZENOHD").expect("CAPMESH_ZENOHD: a zenohd 1.10.2");
    let out = capmesh(&[
        "bench",
        "router",
        "--robots",
        "20",
        "--zenohd",
        &zenohd,
        "--timeout-s",
        "120",
        "--json",
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v: Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    assert_eq!(v["robots"], 20, "{v}");
    for side in ["capmesh", "floor"] {
        let f = &v[side];
        assert!(f["router_cpu_s"].as_f64().is_some_and(|s| s >= 0.0), "{v}");
        assert!(f["wall_s"].as_f64().is_some_and(|s| s > 0.0), "{v}");
        assert!(f["cpu_ms_per_robot"].as_f64().is_some(), "{v}");
        assert!(
            f["router_peak_rss_mb"].as_f64().is_some_and(|m| m > 0.0),
            "{v}"
        );
        assert_eq!(f["declarations"]["robots"], 20, "{v}");
    }
    assert_eq!(v["floor"]["declarations_per_robot"], 2.0, "{v}");
    assert_eq!(
        v["floor"]["declarations"]["by_kind"]["queryable"], 1.0,
        "{v}"
    );
    assert_eq!(v["floor"]["declarations"]["by_kind"]["token"], 1.0, "{v}");
    // A lean robot (issue 20): its two queryables, its telemetry publisher, its token.
    assert_eq!(v["capmesh"]["declarations_per_robot"], 4.0, "{v}");
    let robot = |k: &str| v["capmesh"]["declarations"]["by_kind"][k].as_f64();
    assert_eq!(
        (robot("queryable"), robot("publisher"), robot("token")),
        (Some(2.0), Some(1.0), Some(1.0)),
        "{v}"
    );
    assert!(v["capmesh"]["router_cpu_s"].as_f64().unwrap() > 0.0, "{v}");
    assert!(
        v["ratio"].is_null() || v["ratio"].as_f64().is_some_and(|r| r > 0.0),
        "{v}"
    );
}
