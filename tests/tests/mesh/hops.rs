//! Favors that travel two hops: a neighbour that cannot help forwards the request (Method 1
//! and Method 2), and a chained favor forms a tower of three across scopes.

use super::*;
use capmesh_tests::two_scope_members;

/// The fleet of [`two_scope_members`] `ids` (agent, relay, far), named `name`, started.
async fn two_scope_fleet(ids: [&str; 3], name: &str) -> Fleet {
    within(
        "start",
        Fleet::start(two_scope_members(ids), &options(name)),
    )
    .await
    .unwrap()
}

/// A neighbour that cannot help forwards the request; the helper two hops away is found
/// and accepted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_helper_two_hops_away_is_found() {
    let s = paper();
    // S1: cannot do job1 and cannot lift a heat sensor
    // O1: the only heat sensor, out of M1's range
    let fleet = two_scope_fleet(["M1", "S1", "O1"], "hops").await;
    let job = s.job("job1").unwrap();
    let record = within("job1", fleet.offer(job, "M1", Method::Passive))
        .await
        .unwrap();
    assert_eq!(record.status, JobStatus::Committed, "{record:?}");
    assert_eq!(record.helpers, vec!["O1".to_string()]);
    assert_eq!(record.stack, vec!["M1".to_string(), "O1".to_string()]);
    assert_eq!(fleet.robot("S1").unwrap().stats().forwarded, 1);
    assert_eq!(fleet.robot("O1").unwrap().team_of().as_deref(), Some("M1"));
    within("stop", fleet.stop()).await;
}

/// capmesh's chained favor on the mesh: L1's neighbourhood holds M1 (the gripper part of
/// Job 5's `C_req`) but no level-3 sensor; M1 grants its part, asks its own scope for the
/// rest and relays O1's grant; L1 forms the tower L1 / M1 / O1 and both join. Without the
/// chain the same fleet finds no team (the paper's Method 1).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_chained_favor_forms_a_tower_of_three_across_scopes() {
    let s = paper();
    // O1: the level-3 sensor, out of L1's range
    let fleet = two_scope_fleet(["L1", "M1", "O1"], "chain").await;
    let job = s.job("job5").unwrap();
    let plain = within("job5", fleet.offer(job, "L1", Method::Passive))
        .await
        .unwrap();
    assert_eq!(plain.status, JobStatus::Infeasible, "{plain:?}");
    let record = within(
        "job5 chained",
        fleet.offer_with(job, "L1", Method::Passive, true),
    )
    .await
    .unwrap();
    assert_eq!(record.status, JobStatus::Committed, "{record:?}");
    assert_eq!(record.stack, ["L1", "M1", "O1"], "{record:?}");
    assert_eq!(record.helpers, ["M1", "O1"], "{record:?}");
    assert!(fleet.robot("M1").unwrap().stats().forwarded >= 1);
    for helper in ["M1", "O1"] {
        assert_eq!(
            fleet.robot(helper).unwrap().team_of().as_deref(),
            Some("L1"),
            "{helper}"
        );
    }
    within("stop", fleet.stop()).await;
}

/// Method 2 widens its ring too: when the agent's neighbourhood cannot make a team, its
/// neighbours pass the capability request on to their own scopes and relay the
/// configurations; the helper two hops away is chosen and accepted, the relay released.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn method_2_finds_a_helper_two_hops_away() {
    let s = paper();
    // S1: no heat sensor: M1 and S1 cannot do job1
    // O1: the only heat sensor, out of M1's range
    let fleet = two_scope_fleet(["M1", "S1", "O1"], "hops-active").await;
    let job = s.job("job1").unwrap();
    let record = within("job1", fleet.offer(job, "M1", Method::Active))
        .await
        .unwrap();
    assert_eq!(record.status, JobStatus::Committed, "{record:?}");
    assert_eq!(record.helpers, vec!["O1".to_string()], "{record:?}");
    assert_eq!(
        record.rounds, 2,
        "a first round, then the wider ring: {record:?}"
    );
    assert_eq!(fleet.robot("S1").unwrap().stats().forwarded, 1);
    assert_eq!(fleet.robot("O1").unwrap().team_of().as_deref(), Some("M1"));
    within("stop", fleet.stop()).await;
}
