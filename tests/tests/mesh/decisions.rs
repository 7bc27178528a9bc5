//! The decisions reached by messages are the offline ones: every reference case on the mesh,
//! a peer mesh too; a late observer hears every robot's status.

use super::*;

/// Every reference case, with the case's neighbourhood as the agent's scope: the mesh
/// reaches the decision `capmesh match` reaches.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn paper_cases_decide_the_same_on_the_mesh() {
    let scenario = paper();
    let file = cases::load(&workspace_file("orchestrator/scenarios/paper-cases.toml")).unwrap();
    let mut failures = Vec::new();
    for case in &file.cases {
        let robots = cases::fleet_for(&scenario, case).unwrap();
        let neighbourhood: Vec<&str> = match &case.neighbours {
            Some(n) => n.iter().map(String::as_str).collect(),
            None => robots
                .iter()
                .map(|r| r.id.as_str())
                .filter(|id| *id != case.agent)
                .collect(),
        };
        // The agent and its neighbours share a scope; everyone else is out of range.
        let members: Vec<Member> = robots
            .iter()
            .map(|r| {
                if r.id == case.agent || neighbourhood.contains(&r.id.as_str()) {
                    member(r, &["near"], "near")
                } else {
                    member(r, &["far"], "far")
                }
            })
            .collect();
        let fleet = within("start", Fleet::start(members, &options("cases")))
            .await
            .unwrap();
        let job = scenario.job(&case.job).unwrap();
        let record = within(
            &case.id,
            fleet.offer_with(job, &case.agent, case.method, case.chain),
        )
        .await
        .unwrap();
        let offline = cases::run(&scenario, case).unwrap();
        let same = record.mode == offline.mode
            && record.helpers == offline.helpers
            && record.stack == offline.stack
            && (record.status == JobStatus::Infeasible) != offline.feasible;
        if !same {
            failures.push(format!(
                "{}: mesh {record:?}\n  offline {:?} {:?}",
                case.id, offline.mode, offline.helpers
            ));
        }
        within("stop", fleet.stop()).await;
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
/// The same exchange on a peer mesh (explicit endpoints, no router).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_mesh_decides_too() {
    let (members, mut opts) = three_ms(0, "peers");
    opts.mesh = capmesh_orchestrator::local_fleet::Mesh::Peers;
    let fleet = within("start", Fleet::start(members, &opts)).await.unwrap();
    let job = paper().job("job2").unwrap().clone();
    let record = within("job2", fleet.offer(&job, "M2", Method::Active))
        .await
        .unwrap();
    assert_eq!(
        record.mode,
        Some(capmesh_protocol::WorkingMode::Partnership),
        "{record:?}"
    );
    assert_eq!(record.helpers, vec!["M1".to_string()]);
    assert_eq!(record.responsive, 2);
    within("stop", fleet.stop()).await;
}
/// An observer that joins late says hello on every robot's `rpc` key and gets each robot's
/// current status.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_robot_answers_a_late_observer_with_its_status() {
    use capmesh_protocol::{wire, Message};
    let s = paper();
    let members = ["M1", "M2", "S1"]
        .iter()
        .map(|id| member(s.robot(id).unwrap(), &["all"], "all"))
        .collect();
    let fleet = within("start", Fleet::start(members, &options("hello")))
        .await
        .unwrap();
    let keys = fleet.keys().clone();
    let replies = within("hello", async {
        fleet
            .client()
            .get(keys.rpc("*", "*"))
            .payload(wire::encode(&Message::Hello).unwrap())
            .target(zenoh::query::QueryTarget::All)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(Duration::from_secs(5))
            .await
    })
    .await
    .unwrap();
    let mut robots = Vec::new();
    while let Ok(r) = within("answers", replies.recv_async()).await {
        if let Ok(sample) = r.result() {
            if let Ok(Message::Status(st)) = wire::decode(&sample.payload().to_bytes()) {
                robots.push(st.robot);
            }
        }
    }
    robots.sort();
    assert_eq!(robots, ["M1", "M2", "S1"]);
    within("stop", fleet.stop()).await;
}
