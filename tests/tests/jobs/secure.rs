//! The paper's scenario over mutual TLS and access control decides the same as on plain TCP.

use super::*;

/// One record of the paper's scenario, as the secure-vs-plain test compares them.
type Row = (
    String,
    String,
    Method,
    JobStatus,
    Option<WorkingMode>,
    Vec<String>,
    Vec<String>,
);

/// Every injection of the paper's scenario run once to its final record, on a fleet with
/// the certificates of `secure`, with each record's reason (for the failure message).
async fn scenario_outcomes(secure: Option<std::path::PathBuf>) -> Vec<(Row, Option<String>)> {
    let (s, sim) = paper_sim_secure("paper-secure", secure.clone()).await;
    assert_eq!(sim.fleet().secure().is_some(), secure.is_some());
    let proto = if secure.is_some() { "quic/" } else { "tcp/" };
    assert!(
        sim.fleet().endpoints().iter().all(|e| e.starts_with(proto)),
        "{:?}",
        sim.fleet().endpoints()
    );
    let mut records = Vec::new();
    for inj in &s.injections {
        let spec = s.job(&inj.job).unwrap();
        let outcome = within(
            &inj.job,
            sim.run_job(first_run(spec, &inj.agent, inj.method)),
        )
        .await;
        // A job that got no record at all is a difference like any other (and says why).
        records.push(match outcome {
            Ok(r) => (
                (
                    r.job.clone(),
                    r.agent.clone(),
                    r.method,
                    r.status,
                    r.mode,
                    r.helpers.clone(),
                    r.stack.clone(),
                ),
                r.reason.clone(),
            ),
            Err(e) => (
                (
                    inj.job.clone(),
                    format!("{}: {e:#}", inj.agent),
                    inj.method,
                    JobStatus::Failed,
                    None,
                    Vec::new(),
                    Vec::new(),
                ),
                None,
            ),
        });
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    within("stop", sim.stop()).await;
    records
}

/// The records that differ, each with the secure one's reason.
fn differences(plain: &[(Row, Option<String>)], secure: &[(Row, Option<String>)]) -> Vec<String> {
    plain
        .iter()
        .zip(secure)
        .filter(|((a, _), (b, _))| a != b)
        .map(|((a, _), (b, why))| {
            let why = why.as_deref().unwrap_or("no reason given");
            format!("plain {a:?}\n  secure {b:?} ({why})")
        })
        .collect()
}

/// The paper's scenario (every injection run to its final record) on mutual TLS with the
/// fleet's access control (`capmesh sim --secure`: a temporary fleet directory, QUIC links,
/// the embedded router enforcing the rules on every robot's, the operator's and the physics
/// stub's session) reaches the same decisions and outcomes as on plain TCP, each job run
/// once. (On zenoh 1.10.2's TLS links it did not: a link now and then failed a write and was
/// closed, losing what was in flight; `docs/security.md`, "QUIC, not TLS over TCP".)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_paper_scenario_decides_the_same_over_mtls_and_access_control() {
    let s = paper();
    let ids: Vec<String> = s.robots.iter().map(|r| r.id.clone()).collect();
    let dir = capmesh_orchestrator::credentials::temporary("paper-secure", &ids).unwrap();
    let plain = scenario_outcomes(None).await;
    assert_eq!(plain.len(), s.injections.len());
    assert!(
        plain.iter().filter(|(r, _)| r.3 == JobStatus::Done).count() >= 8,
        "{plain:?}"
    );
    let secure = scenario_outcomes(Some(dir.path().to_path_buf())).await;
    let differ = differences(&plain, &secure);
    assert!(
        differ.is_empty(),
        "plain TCP vs mTLS + ACL:\n{}",
        differ.join("\n")
    );
}

/// [`paper_sim`] with the certificates of `secure` (mutual TLS and access control).
async fn paper_sim_secure(
    name: &str,
    secure: Option<std::path::PathBuf>,
) -> (Scenario, Simulation) {
    paper_sim_with(name, Clock::default(), secure).await
}
