//! Every reference case of `paper-outcomes.md` (as listed in
//! `orchestrator/scenarios/paper-cases.toml`) through the library: the decision each agent
//! reaches with its neighbourhood is the one the case file states.

use capmesh_agent::spec::load_scenario;
use capmesh_orchestrator::paper_cases as cases;
use capmesh_tests::workspace_file;
use std::collections::BTreeSet;

#[test]
fn every_paper_case_decides_as_stated() {
    let scenario = load_scenario(&workspace_file("orchestrator/scenarios/paper.toml")).unwrap();
    let file = cases::load(&workspace_file("orchestrator/scenarios/paper-cases.toml")).unwrap();
    assert!(file.cases.len() >= 20, "the case file lost cases");
    let mut ids = BTreeSet::new();
    let mut failures = Vec::new();
    for case in &file.cases {
        assert!(
            ids.insert(case.id.as_str()),
            "duplicate case id {}",
            case.id
        );
        let decision = cases::run(&scenario, case).unwrap();
        if let Err(e) = case.expect.check(&decision) {
            failures.push(format!("{}: {e}", case.id));
        }
    }
    assert!(
        failures.is_empty(),
        "cases decide differently:\n{}",
        failures.join("\n")
    );
}

/// Both methods are exercised on every job the paper names for both.
#[test]
fn cases_cover_every_job_and_both_methods() {
    let file = cases::load(&workspace_file("orchestrator/scenarios/paper-cases.toml")).unwrap();
    let covered: BTreeSet<(String, String)> = file
        .cases
        .iter()
        .map(|c| (c.job.clone(), c.method.to_string()))
        .collect();
    for job in ["job1", "job2", "job3a", "job3b", "job3c", "job4", "job5"] {
        for method in ["passive", "active"] {
            assert!(
                covered.contains(&(job.to_string(), method.to_string())),
                "no case runs {job} with {method}"
            );
        }
    }
}
