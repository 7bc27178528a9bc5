//! Many robots on a real zenoh mesh on loopback (an embedded router, one session per
//! robot): the decisions reached by messages are the offline ones, favors travel two hops,
//! no robot joins two teams, and bad messages are dropped without harm. Every await that
//! could hang is under a timeout.

use capmesh_agent::robot::Timing;

use capmesh_orchestrator::local_fleet::{Fleet, FleetOptions, Member};
use capmesh_orchestrator::paper_cases as cases;
use capmesh_protocol::messages::robot_to_observer::JobStatus;
use capmesh_protocol::Method;
use capmesh_tests::{ask_raw, forged_accept, forged_ask, grants, member, paper, workspace_file};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

const DEADLINE: Duration = Duration::from_secs(60);

use capmesh_tests::within_a_minute as within;

fn options(name: &str) -> FleetOptions {
    FleetOptions {
        name: name.to_string(),
        timing: Timing {
            round_timeout_ms: 2_000,
            ..Timing::default()
        },
        ..FleetOptions::default()
    }
}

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
                    member(r, "near", &["near"])
                } else {
                    member(r, "far", &["far"])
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

/// A neighbour that cannot help forwards the request; the helper two hops away is found
/// and accepted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_helper_two_hops_away_is_found() {
    let s = paper();
    let m1 = s.robot("M1").unwrap();
    let s1 = s.robot("S1").unwrap(); // cannot do job1 and cannot lift a heat sensor
    let o1 = s.robot("O1").unwrap(); // the only heat sensor, out of M1's range
    let members = vec![
        member(m1, "a", &["a"]),
        member(s1, "b", &["a", "b"]),
        member(o1, "b", &["b"]),
    ];
    let fleet = within("start", Fleet::start(members, &options("hops")))
        .await
        .unwrap();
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
    let l1 = s.robot("L1").unwrap();
    let m1 = s.robot("M1").unwrap();
    let o1 = s.robot("O1").unwrap(); // the level-3 sensor, out of L1's range
    let members = vec![
        member(l1, "a", &["a"]),
        member(m1, "b", &["a", "b"]),
        member(o1, "b", &["b"]),
    ];
    let fleet = within("start", Fleet::start(members, &options("chain")))
        .await
        .unwrap();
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
    let m1 = s.robot("M1").unwrap();
    let s1 = s.robot("S1").unwrap(); // no heat sensor: M1 and S1 cannot do job1
    let o1 = s.robot("O1").unwrap(); // the only heat sensor, out of M1's range
    let members = vec![
        member(m1, "a", &["a"]),
        member(s1, "b", &["a", "b"]),
        member(o1, "b", &["b"]),
    ];
    let fleet = within("start", Fleet::start(members, &options("hops-active")))
        .await
        .unwrap();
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

/// Many agents ask at once in one neighbourhood: every robot ends in at most one team.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_robot_joins_two_teams() {
    let s = paper();
    // Four copies of the paper fleet, all in range of each other.
    let mut members = Vec::new();
    for copy in 0..4 {
        for r in &s.robots {
            let mut spec = r.clone();
            spec.id = format!("{}-{copy}", r.id);
            members.push(member(&spec, "all", &["all"]));
        }
    }
    let mut opts = options("crowd");
    opts.timing.work_ms = 5_000; // teams stay together while the others decide
    let fleet = Arc::new(within("start", Fleet::start(members, &opts)).await.unwrap());
    let jobs = [
        "job1", "job2", "job3b", "job5", "job2", "job1", "job3a", "job4",
    ];
    let agents = [
        "M1-0", "M2-0", "L1-0", "L1-1", "M1-1", "M1-2", "M2-3", "M3-3",
    ];
    let methods = [Method::Passive, Method::Active];
    let mut offers = tokio::task::JoinSet::new();
    for (i, (job, agent)) in jobs.iter().zip(agents).enumerate() {
        let job = s.job(job).unwrap().clone();
        let fleet = fleet.clone();
        offers.spawn(async move { fleet.offer(&job, agent, methods[i % 2]).await });
    }
    let mut records = Vec::new();
    while let Some(done) = within("offers", offers.join_next()).await {
        records.push(done.unwrap().unwrap());
    }
    let mut member_of: BTreeMap<String, String> = BTreeMap::new();
    let mut committed = 0;
    for record in records {
        if record.status != JobStatus::Committed {
            continue;
        }
        committed += 1;
        for m in record.helpers.iter().chain(std::iter::once(&record.agent)) {
            if let Some(other) = member_of.insert(m.clone(), record.agent.clone()) {
                panic!("{m} is in the teams of {other} and {}", record.agent);
            }
        }
        for m in &record.helpers {
            assert_eq!(
                fleet.robot(m).unwrap().team_of().as_deref(),
                Some(record.agent.as_str())
            );
        }
    }
    assert!(committed >= 4, "only {committed} team(s) formed");
    let Ok(fleet) = Arc::try_unwrap(fleet) else {
        panic!("fleet still shared")
    };
    within("stop", fleet.stop()).await;
}

/// Malformed, oversized and wrong-version messages are dropped, counted and logged; the
/// robot that received them keeps working.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_messages_are_dropped_and_counted() {
    let s = paper();
    let members = vec![
        member(s.robot("M2").unwrap(), "all", &["all"]),
        member(s.robot("M1").unwrap(), "all", &["all"]),
    ];
    let fleet = within("start", Fleet::start(members, &options("bad")))
        .await
        .unwrap();
    let keys = fleet.keys().clone();
    let mut wrong_version =
        capmesh_protocol::wire::encode(&capmesh_protocol::Message::Ack).unwrap();
    wrong_version[2] = 99;
    let oversized = vec![b'C'; capmesh_protocol::wire::MAX_MESSAGE_BYTES + 10];
    let mut garbage = b"CM".to_vec();
    garbage.extend_from_slice(&capmesh_protocol::wire::PROTOCOL_VERSION.to_le_bytes());
    garbage.extend_from_slice(&[0xff; 4]);
    for bytes in [wrong_version, oversized, garbage, b"hello".to_vec()] {
        let replies = fleet
            .client()
            .get(keys.favor("all", "tester"))
            .payload(bytes)
            .timeout(Duration::from_secs(5))
            .await
            .unwrap();
        while within("drain", replies.recv_async()).await.is_ok() {}
    }
    let dropped = fleet.robot("M1").unwrap().stats().dropped;
    assert_eq!(dropped.get("version"), Some(&1), "{dropped:?}");
    assert_eq!(dropped.get("too_large"), Some(&1), "{dropped:?}");
    assert_eq!(dropped.get("malformed"), Some(&1), "{dropped:?}");
    assert_eq!(dropped.get("not_capmesh"), Some(&1), "{dropped:?}");
    // Still working: job2 to M2 is a partnership with M1.
    let job = s.job("job2").unwrap();
    let record = within("job2", fleet.offer(job, "M2", Method::Passive))
        .await
        .unwrap();
    assert_eq!(record.helpers, vec!["M1".to_string()], "{record:?}");
    within("stop", fleet.stop()).await;
}

/// Waits for the agent's record with `status` on the fleet's decision key.
async fn record_with(
    sub: &Decisions,
    agent: &str,
    status: JobStatus,
) -> capmesh_protocol::messages::robot_to_observer::JobRecord {
    loop {
        let sample = within("decision record", sub.recv_async()).await.unwrap();
        if let Ok(capmesh_protocol::Message::JobRecord(r)) =
            capmesh_protocol::wire::decode(&sample.payload().to_bytes())
        {
            if r.agent == agent && matches!(r.status, JobStatus::Done | JobStatus::Failed) {
                assert_eq!(r.status, status, "{r:?}");
                return r;
            }
        }
    }
}

fn three_ms(work_ms: u64, name: &str) -> (Vec<Member>, FleetOptions) {
    let s = paper();
    let members = ["M2", "M1", "M3"]
        .iter()
        .map(|id| member(s.robot(id).unwrap(), "all", &["all"]))
        .collect();
    let mut opts = options(name);
    opts.timing.work_ms = work_ms;
    (members, opts)
}

type Decisions =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// M2, M1 and M3 in one neighbourhood; job2 to M2 is a partnership with M1 (the lowest id
/// of two identical helpers), which then works for `work_ms`. Returns the fleet and a
/// subscription to its decision records, declared before the offer.
async fn m2_partners_with_m1(work_ms: u64, name: &str) -> (Fleet, Decisions) {
    let (members, opts) = three_ms(work_ms, name);
    let fleet = within("start", Fleet::start(members, &opts)).await.unwrap();
    let sub = fleet
        .client()
        .declare_subscriber(fleet.keys().all_decisions())
        .await
        .unwrap();
    let job = paper().job("job2").unwrap().clone();
    let record = within("job2", fleet.offer(&job, "M2", Method::Passive))
        .await
        .unwrap();
    assert_eq!(record.helpers, vec!["M1".to_string()], "{record:?}");
    (fleet, sub)
}

/// A helper killed mid-job (its session closes, its liveliness token vanishes) is replaced
/// by a new favor round, and the job still ends.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_helper_is_replaced_and_the_job_ends() {
    let (mut fleet, sub) = m2_partners_with_m1(3_000, "kill").await;
    assert!(within("kill", fleet.kill("M1")).await);
    let done = record_with(&sub, "M2", JobStatus::Done).await;
    assert_eq!(done.helpers, vec!["M3".to_string()], "{done:?}");
    assert!(done.rounds >= 2, "{done:?}");
    assert_eq!(
        fleet.robot("M3").unwrap().team_of(),
        None,
        "released after the job"
    );
    within("stop", fleet.stop()).await;
}

/// A helper whose battery falls to 30% leaves the team; the agent recruits another.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_helper_low_on_battery_is_replaced() {
    let (fleet, sub) = m2_partners_with_m1(3_000, "battery").await;
    within("battery", fleet.robot("M1").unwrap().set_battery(25.0)).await;
    let done = record_with(&sub, "M2", JobStatus::Done).await;
    assert_eq!(done.helpers, vec!["M3".to_string()], "{done:?}");
    within("stop", fleet.stop()).await;
}

/// A helper whose agent vanishes frees itself.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_helper_whose_agent_vanished_is_free_again() {
    let (mut fleet, _decisions) = m2_partners_with_m1(60_000, "orphan").await;
    assert_eq!(fleet.robot("M1").unwrap().team_of().as_deref(), Some("M2"));
    assert!(within("kill", fleet.kill("M2")).await);
    within("free again", async {
        while fleet.robot("M1").unwrap().team_of().is_some() {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await;
    assert_eq!(
        fleet.robot("M1").unwrap().state(),
        capmesh_protocol::messages::robot_to_observer::RobotState::Idle
    );
    within("stop", fleet.stop()).await;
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

/// A favor granted and never accepted times out: the helper is free again after its hold
/// and publishes a `hold_expired` event (timeout means rejection, Sec. IV-D).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unanswered_grant_times_out_and_the_helper_is_free() {
    use capmesh_protocol::messages::agent_to_neighbour::{Ask, Routed};
    use capmesh_protocol::messages::robot_to_observer::{EventKind, RobotState};
    use capmesh_protocol::{wire, Message};
    let s = paper();
    let mut opts = options("holds");
    opts.timing.hold_ms = 300;
    let fleet = within(
        "start",
        Fleet::start(vec![member(s.robot("M1").unwrap(), "all", &["all"])], &opts),
    )
    .await
    .unwrap();
    let keys = fleet.keys().clone();
    let events = within("events", async {
        fleet.client().declare_subscriber(keys.event("M1")).await
    })
    .await
    .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    // A would-be agent that asks and then never accepts nor releases.
    let m2 = s.robot("M2").unwrap();
    let job = s.job("job2").unwrap();
    let request = capmesh_core::passive::PassiveAgent::new(m2, job).favor_request(7);
    let ask = Message::Ask(Routed {
        ask: Ask::Favor(request),
        hops_left: 0,
        budget_ms: 1_000,
        path: vec!["M2".into()],
        asked: vec!["all".into()],
    });
    let replies = within("ask", async {
        fleet
            .client()
            .get(keys.favor("all", "M2"))
            .payload(wire::encode(&ask).unwrap())
            .timeout(Duration::from_secs(2))
            .await
    })
    .await
    .unwrap();
    let mut granted = false;
    while let Ok(r) = within("answer", replies.recv_async()).await {
        if let Ok(sample) = r.result() {
            granted |= matches!(
                wire::decode(&sample.payload().to_bytes()),
                Ok(Message::Answer(
                    capmesh_protocol::messages::neighbour_to_agent::Response {
                        answer: capmesh_protocol::messages::neighbour_to_agent::Answer::Grant(_),
                        ..
                    }
                ))
            );
        }
    }
    assert!(granted, "M1 can do job2 and grants the favor");
    assert_eq!(fleet.robot("M1").unwrap().state(), RobotState::Helper);
    let expired = within("hold expired", async {
        loop {
            let sample = events.recv_async().await.unwrap();
            if let Ok(Message::Event(e)) = wire::decode(&sample.payload().to_bytes()) {
                if e.kind == EventKind::HoldExpired {
                    return e;
                }
            }
        }
    })
    .await;
    assert_eq!(expired.peer.as_deref(), Some("M2"), "{expired:?}");
    assert_eq!(fleet.robot("M1").unwrap().state(), RobotState::Idle);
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
        .map(|id| member(s.robot(id).unwrap(), "all", &["all"]))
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

// ---- forged messages (issue 12, item 3): a real zenoh session plays the forger ----

use capmesh_protocol::messages::agent_to_neighbour::Release;
use capmesh_protocol::messages::neighbour_to_agent::Response;
use capmesh_protocol::messages::robot_to_observer::RobotState;
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::{wire, Message};

async fn until(what: &str, mut cond: impl FnMut() -> bool) {
    within(what, async {
        while !cond() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
}

/// An Ask from an agent that does not exist, claiming a budget of u32::MAX ms (50 days),
/// holds a robot no longer than the robot's own round budget plus `hold_ms`; a robot that
/// cannot help and forwards it bounds its forward's query the same way, so the forger's
/// `get` ends within that budget too.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forged_budget_cannot_pin_a_robot() {
    let s = paper();
    let mut opts = options("forged-budget");
    opts.timing.round_timeout_ms = 1_000;
    opts.timing.hold_ms = 300;
    // M1 can do job2 (it grants and is held); O1 cannot (it forwards to its scope "b",
    // where nobody listens).
    let members = vec![
        member(s.robot("M1").unwrap(), "all", &["all"]),
        member(s.robot("O1").unwrap(), "b", &["all"]),
    ];
    let fleet = within("start", Fleet::start(members, &opts)).await.unwrap();
    let forger = within("forger", fleet.open_session()).await.unwrap();
    let key = fleet.keys().favor("all", "GHOST");
    let asked = std::time::Instant::now();
    let replies = ask_raw(
        &forger,
        &key,
        &forged_ask("GHOST", 11, u32::MAX, 1),
        Duration::from_secs(50),
    )
    .await;
    let round_s = asked.elapsed().as_secs_f64();
    assert_eq!(grants(&replies).len(), 1, "M1 grants: {replies:?}");
    assert!(
        round_s < 5.0,
        "O1's forward is bounded by its own 1 s budget, the round took {round_s:.1} s"
    );
    assert_eq!(fleet.robot("O1").unwrap().stats().forwarded, 1);
    assert_eq!(fleet.robot("M1").unwrap().state(), RobotState::Helper);
    // Held for 1 s (its own budget) + 300 ms at most, not 50 days.
    until("M1 free again", || {
        fleet.robot("M1").unwrap().state() == RobotState::Idle
    })
    .await;
    assert!(
        asked.elapsed() < Duration::from_secs(5),
        "freed after {:?}",
        asked.elapsed()
    );
    let _ = forger.close().await;
    within("stop", fleet.stop()).await;
}

/// An Ask then an Accept from an agent with no liveliness token: the helper joins (the
/// acceptance echoes the hold's token) and frees itself at once, finding its agent absent;
/// with a token but no renewals, the membership ends when the lease runs out.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forged_acceptance_ends_on_its_own() {
    let s = paper();
    let mut opts = options("forged-accept");
    opts.timing.lease_ms = 60_000; // the first case must not be the lease's doing
    let fleet = within(
        "start",
        Fleet::start(vec![member(s.robot("M1").unwrap(), "all", &["all"])], &opts),
    )
    .await
    .unwrap();
    let forger = within("forger", fleet.open_session()).await.unwrap();
    let (favor, rpc) = (
        fleet.keys().favor("all", "GHOST"),
        fleet.keys().rpc("M1", "GHOST"),
    );
    let m1 = fleet.robot("M1").unwrap();

    // No liveliness token for GHOST.
    let replies = ask_raw(
        &forger,
        &favor,
        &forged_ask("GHOST", 21, 1_000, 0),
        DEADLINE,
    )
    .await;
    let (_, token) = grants(&replies)[0];
    // An acceptance with another token is refused.
    let refused = ask_raw(
        &forger,
        &rpc,
        &forged_accept("GHOST", 21, token ^ 1),
        DEADLINE,
    )
    .await;
    assert!(
        matches!(&refused[..], [Message::AcceptAck(a)] if !a.accepted),
        "{refused:?}"
    );
    let acked = ask_raw(&forger, &rpc, &forged_accept("GHOST", 21, token), DEADLINE).await;
    assert!(
        matches!(&acked[..], [Message::AcceptAck(a)] if a.accepted),
        "{acked:?}"
    );
    let joined = std::time::Instant::now();
    until("M1 frees itself from the absent GHOST", || {
        m1.team_of().is_none()
    })
    .await;
    assert!(
        joined.elapsed() < Duration::from_secs(10),
        "{:?}",
        joined.elapsed()
    );
    assert_eq!(m1.state(), RobotState::Idle);
    assert_eq!(m1.stats().orphaned, 1);
    assert_eq!(
        m1.stats().dropped.get("refused"),
        Some(&1),
        "{:?}",
        m1.stats()
    );
    let _ = forger.close().await;
    within("stop", fleet.stop()).await;

    // A GHOST that declares a liveliness token but never renews: the lease ends it.
    let mut opts = options("forged-lease");
    opts.timing.lease_ms = 1_000;
    let fleet = within(
        "start",
        Fleet::start(vec![member(s.robot("M1").unwrap(), "all", &["all"])], &opts),
    )
    .await
    .unwrap();
    let forger = within("forger", fleet.open_session()).await.unwrap();
    let _ghost_token = within("ghost token", async {
        forger
            .liveliness()
            .declare_token(fleet.keys().alive("GHOST"))
            .await
    })
    .await
    .unwrap();
    let m1 = fleet.robot("M1").unwrap();
    let (favor, rpc) = (
        fleet.keys().favor("all", "GHOST"),
        fleet.keys().rpc("M1", "GHOST"),
    );
    let replies = ask_raw(
        &forger,
        &favor,
        &forged_ask("GHOST", 31, 1_000, 0),
        DEADLINE,
    )
    .await;
    let (_, token) = grants(&replies)[0];
    let acked = ask_raw(&forger, &rpc, &forged_accept("GHOST", 31, token), DEADLINE).await;
    assert!(matches!(&acked[..], [Message::AcceptAck(a)] if a.accepted));
    assert_eq!(m1.team_of().as_deref(), Some("GHOST"));
    let joined = std::time::Instant::now();
    until("the lease runs out", || m1.team_of().is_none()).await;
    let held = joined.elapsed();
    assert!(
        held >= Duration::from_millis(900) && held < Duration::from_secs(5),
        "held {held:?} with a 1 s lease"
    );
    assert_eq!(m1.state(), RobotState::Idle);
    let _ = forger.close().await;
    within("stop", fleet.stop()).await;
}

/// In a real team (M2 with M1), a forged or replayed release (request id 0, token 0, or
/// any other token) frees nothing; the agent's renewals keep M1 in the team past its lease;
/// a forger answering on M1's and M2's `rpc` and `offer` keys (an `Ack`, another robot's record,
/// garbage) is not taken for their answer: the team still forms, and an offer still gets
/// the agent's own record.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_replies_and_releases_are_not_believed() {
    let (members, mut opts) = three_ms(4_000, "forged-release");
    opts.timing.lease_ms = 800;
    let fleet = within("start", Fleet::start(members, &opts)).await.unwrap();
    let forger = within("forger", fleet.open_session()).await.unwrap();
    let keys = fleet.keys().clone();
    // The forger answers every query on M1's and M2's rpc and offer keys, at once.
    let mut answering = Vec::new();
    let forged = Arc::new(std::sync::atomic::AtomicU64::new(0));
    for key in ["M1", "M2"]
        .into_iter()
        .flat_map(|robot| [keys.rpc_of(robot), keys.offer(robot)])
    {
        let q = within("forged queryable", async {
            forger.declare_queryable(key).await
        })
        .await
        .unwrap();
        let forged = forged.clone();
        answering.push(tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                forged.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let key = query.key_expr().clone();
                let mut record = capmesh_protocol::messages::robot_to_observer::JobRecord {
                    offer_id: 0,
                    job: "job2".into(),
                    agent: "M3".into(),
                    method: Method::Passive,
                    mode: None,
                    helpers: Vec::new(),
                    stack: Vec::new(),
                    phase1_ms: 0.0,
                    status: JobStatus::Committed,
                    reason: None,
                    responsive: 0,
                    rounds: 0,
                    completion_s: None,
                    actions: 0,
                    why: "forged".into(),
                    matrices: None,
                    history: Vec::new(),
                };
                if let Some(Ok(Message::JobOffer(o))) =
                    query.payload().map(|p| wire::decode(&p.to_bytes()))
                {
                    record.offer_id = o.offer_id; // the right offer, the wrong robot
                }
                for bytes in [
                    b"garbage".to_vec(),
                    wire::encode(&Message::Ack).unwrap(),
                    wire::encode(&Message::JobRecord(record)).unwrap(),
                ] {
                    let _ = query.reply(key.clone(), bytes).await;
                }
            }
        }));
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let job = paper().job("job2").unwrap().clone();
    let record = within("job2", fleet.offer(&job, "M2", Method::Passive))
        .await
        .unwrap();
    assert_eq!(record.agent, "M2", "{record:?}");
    assert_eq!(record.status, JobStatus::Committed, "{record:?}");
    assert_eq!(record.helpers, vec!["M1".to_string()], "{record:?}");
    let m1 = fleet.robot("M1").unwrap();
    assert_eq!(m1.team_of().as_deref(), Some("M2"));
    let refused_before = m1.stats().dropped.get("refused").copied().unwrap_or(0);
    for token in [0, 1, u64::MAX] {
        let release = Message::Release(Release {
            request_id: 0,
            agent: "M2".into(),
            token,
        });
        let rpc = keys.rpc("M1", "M2");
        let _ = ask_raw(&forger, &rpc, &release, Duration::from_secs(2)).await;
    }
    // Past two leases: the renewals keep M1 in, the releases freed nothing.
    tokio::time::sleep(Duration::from_millis(2_000)).await;
    assert_eq!(m1.team_of().as_deref(), Some("M2"), "{:?}", m1.stats());
    let refused = m1.stats().dropped.get("refused").copied().unwrap_or(0);
    assert!(refused >= refused_before + 3, "{:?}", m1.stats());
    // The forger did answer (the offer, the acceptance, the renewals), so what the robots
    // took was picked among forged replies.
    assert!(
        forged.load(std::sync::atomic::Ordering::Relaxed) >= 3,
        "the forger answered {forged:?} queries"
    );
    for a in answering {
        a.abort();
    }
    let _ = forger.close().await;
    within("stop", fleet.stop()).await;
}

// ---- many jobs at once (issue 12, item 2) ----

/// Every record of a burst: answered (a record of that robot for that offer), and a reason
/// for each that is not committed.
fn check_answered(records: &[capmesh_protocol::messages::robot_to_observer::JobRecord]) {
    for r in records {
        match r.status {
            JobStatus::Committed => {}
            JobStatus::Failed | JobStatus::Infeasible => assert!(
                r.reason.as_deref().is_some_and(|x| !x.is_empty()),
                "a refusal without a reason: {r:?}"
            ),
            JobStatus::Done => panic!("a Phase 1 outcome is not done: {r:?}"),
        }
    }
}

/// The committed teams of a burst share no robot, and every member is in its agent's team.
fn no_robot_in_two_teams(
    fleet: &Fleet,
    records: &[capmesh_protocol::messages::robot_to_observer::JobRecord],
) -> usize {
    let mut member_of: BTreeMap<String, String> = BTreeMap::new();
    let mut committed = 0;
    for r in records.iter().filter(|r| r.status == JobStatus::Committed) {
        committed += 1;
        for m in r.helpers.iter().chain(std::iter::once(&r.agent)) {
            if let Some(other) = member_of.insert(m.clone(), r.agent.clone()) {
                panic!("{m} is in the teams of {other} and {}", r.agent);
            }
        }
        for m in &r.helpers {
            assert_eq!(
                fleet.robot(m).unwrap().team_of().as_deref(),
                Some(r.agent.as_str()),
                "{m}"
            );
        }
    }
    committed
}

/// A burst of 200 job offers, first all to one robot, then across a fleet of 24 in one
/// neighbourhood (teams keep working for a minute, so every team formed during the burst
/// stands at its end): every offer is answered, within bounded time, committed or refused
/// with a reason (not idle, overloaded, infeasible, acceptances failed); no robot is in two
/// teams. Each robot handles at most `max_in_flight` queries at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_burst_of_200_offers_is_answered() {
    let s = paper();
    let mut members = Vec::new();
    for copy in 0..2 {
        for r in &s.robots {
            let mut spec = r.clone();
            spec.id = format!("{}-{copy}", r.id);
            members.push(member(&spec, "all", &["all"]));
        }
    }
    let mut opts = options("burst");
    opts.timing.work_ms = 60_000;
    opts.timing.max_in_flight = 16;
    let ids: Vec<String> = members.iter().map(|m| m.spec.id.clone()).collect();
    let fleet = Arc::new(within("start", Fleet::start(members, &opts)).await.unwrap());
    let jobs = ["job2", "job3a", "job1", "job4", "job3b"];
    let burst = |targets: Vec<String>| {
        let mut offers = tokio::task::JoinSet::new();
        for (i, agent) in targets.into_iter().enumerate() {
            let job = s.job(jobs[i % jobs.len()]).unwrap().clone();
            let fleet = fleet.clone();
            let method = [Method::Passive, Method::Active][i % 2];
            offers.spawn(async move { fleet.offer(&job, &agent, method).await });
        }
        offers
    };

    // 200 offers to one robot: it takes one, and refuses the rest with a reason.
    let started = std::time::Instant::now();
    let mut offers = burst(vec!["M1-0".to_string(); 200]);
    let mut records = Vec::new();
    while let Some(done) = within("offers to one robot", offers.join_next()).await {
        records.push(done.unwrap().expect("every offer is answered"));
    }
    let one_s = started.elapsed().as_secs_f64();
    assert_eq!(records.len(), 200);
    check_answered(&records);
    assert_eq!(no_robot_in_two_teams(&fleet, &records), 1, "{records:?}");
    for r in records.iter().filter(|r| r.status != JobStatus::Committed) {
        let reason = r.reason.as_deref().unwrap();
        assert!(
            reason.contains("is not idle") || reason.contains("overloaded"),
            "{reason}"
        );
    }

    // 200 offers across the fleet (the robots not yet in a team, in turn).
    let started = std::time::Instant::now();
    let busy: Vec<String> = records
        .iter()
        .filter(|r| r.status == JobStatus::Committed)
        .flat_map(|r| r.helpers.iter().chain([&r.agent]).cloned())
        .collect();
    let targets: Vec<String> = (0..200).map(|i| ids[i % ids.len()].clone()).collect();
    let mut offers = burst(targets);
    let mut across = Vec::new();
    while let Some(done) = within("offers across the fleet", offers.join_next()).await {
        across.push(done.unwrap().expect("every offer is answered"));
    }
    let fleet_s = started.elapsed().as_secs_f64();
    assert_eq!(across.len(), 200);
    check_answered(&across);
    let all: Vec<_> = records.iter().chain(&across).cloned().collect();
    let committed = no_robot_in_two_teams(&fleet, &all);
    // How many teams form depends on how the agents collide (every robot hears every
    // other): the one of the first burst, and at least one more (no deadlock).
    assert!(
        committed >= 2,
        "only {committed} team(s) formed: {across:?}"
    );
    for id in &busy {
        assert!(
            !across
                .iter()
                .any(|r| r.status == JobStatus::Committed && &r.agent == id),
            "{id} was in a team already"
        );
    }
    // Bounded: within the fleet's offer timeout (30 s), whatever the machine.
    assert!(one_s < 30.0 && fleet_s < 30.0, "{one_s} s, {fleet_s} s");
    let kinds = |rs: &[capmesh_protocol::messages::robot_to_observer::JobRecord]| {
        let mut k: BTreeMap<String, usize> = BTreeMap::new();
        for r in rs {
            let reason = r.reason.as_deref().unwrap_or("");
            let why = ["not idle", "overloaded", "acceptances", "low on battery"]
                .into_iter()
                .find(|w| reason.contains(w))
                .unwrap_or("");
            *k.entry(format!("{} {why}", r.status).trim().to_string())
                .or_default() += 1;
        }
        k
    };
    eprintln!(
        "burst: 200 offers to one robot answered in {one_s:.2} s {:?}; 200 across 24 robots \
         in {fleet_s:.2} s {:?}",
        kinds(&records),
        kinds(&across)
    );
    let Ok(fleet) = Arc::try_unwrap(fleet) else {
        panic!("fleet still shared")
    };
    within("stop", fleet.stop()).await;
}

// ---- a secure fleet: mutual TLS and access control (issue 11) ----

use capmesh_mesh::secure::{self, Credentials};
use capmesh_orchestrator::credentials as certs;
use capmesh_orchestrator::local_fleet::Mesh;
use capmesh_protocol::messages::neighbour_to_agent::AcceptAck;
use capmesh_protocol::messages::robot_to_observer::JobRecord;
use std::sync::atomic::{AtomicU64, Ordering};

/// A peer mesh (every peer enforces the rules on its own links) with the certificates of
/// `dir`, or plain TCP without.
fn peer_options(name: &str, dir: Option<&std::path::Path>) -> FleetOptions {
    let mut opts = options(name);
    opts.mesh = Mesh::Peers;
    opts.secure = dir.map(|d| d.to_path_buf());
    opts
}

/// A session that tries to join `endpoints` as a peer with `tls` settings over the fleet's
/// own secure link (none: plain TCP to the same addresses, and then plain QUIC with no
/// certificate), giving up connecting at start after a second.
async fn stranger(endpoints: &[String], tls: &[(&str, String)]) -> zenoh::Session {
    let mut config = zenoh::Config::default();
    let endpoints: Vec<String> = if tls.is_empty() {
        endpoints
            .iter()
            .flat_map(|e| [e.replacen("quic/", "tcp/", 1), e.clone()])
            .collect()
    } else {
        endpoints.to_vec()
    };
    for (key, json) in [
        ("mode", "\"peer\"".to_string()),
        ("connect/endpoints", serde_json_list(&endpoints)),
        ("listen/endpoints", "[]".into()),
        ("scouting/multicast/enabled", "false".into()),
        ("connect/timeout_ms", "1000".into()),
        ("connect/exit_on_failure", "false".into()),
    ] {
        config.insert_json5(key, &json).unwrap();
    }
    if !tls.is_empty() {
        config
            .insert_json5("transport/link/protocols", "[\"quic\"]")
            .unwrap();
        config
            .insert_json5("transport/link/tls/verify_name_on_connect", "false")
            .unwrap();
        for (key, path) in tls {
            config
                .insert_json5(&format!("transport/link/tls/{key}"), &format!("{path:?}"))
                .unwrap();
        }
    }
    within("stranger opens", async { zenoh::open(config).await })
        .await
        .unwrap()
}

fn serde_json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

fn with_cert(creds: &Credentials) -> Vec<(&'static str, String)> {
    let p = |p: &std::path::Path| p.display().to_string();
    vec![
        ("root_ca_certificate", p(&creds.ca)),
        ("connect_certificate", p(&creds.cert)),
        ("connect_private_key", p(&creds.key)),
    ]
}

/// What a stranger sees of the fleet: the peers it linked to and the liveliness tokens.
async fn what_a_stranger_sees(
    session: &zenoh::Session,
    keys: &capmesh_protocol::keys::Keys,
) -> (usize, usize) {
    tokio::time::sleep(Duration::from_millis(1_500)).await;
    let peers = within("peers", async { session.info().peers_zid().await })
        .await
        .count();
    let tokens = within("liveliness get", async {
        let replies = session
            .liveliness()
            .get(keys.all_alive())
            .timeout(Duration::from_secs(1))
            .await
            .unwrap();
        let mut n = 0;
        while let Ok(r) = replies.recv_async().await {
            n += usize::from(r.result().is_ok());
        }
        n
    })
    .await;
    (peers, tokens)
}

/// A session with no certificate, one of another CA, or an expired one links to no robot
/// of a secure fleet and sees none of its liveliness; the fleet's own viewer does. The
/// certificate check says why each would be refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_secure_fleet_links_to_no_stranger() {
    let s = paper();
    let ids = ["M1", "M2"].map(String::from);
    let dir = certs::temporary("strangers", &ids).unwrap();
    let other = certs::temporary("strangers", &ids).unwrap();
    let members = ids
        .iter()
        .map(|id| member(s.robot(id).unwrap(), "all", &["all"]))
        .collect();
    let fleet = within(
        "start",
        Fleet::start(members, &peer_options("strangers", Some(dir.path()))),
    )
    .await
    .unwrap();
    let keys = fleet.keys().clone();
    let endpoints = fleet.endpoints();
    assert!(
        endpoints.iter().all(|e| e.starts_with("quic/")),
        "{endpoints:?}"
    );

    // The fleet's own viewer links and sees both robots.
    let viewer = within("viewer", fleet.open_session_as("viewer"))
        .await
        .unwrap();
    let (peers, tokens) = what_a_stranger_sees(&viewer, &keys).await;
    assert!(
        peers >= 2 && tokens == 2,
        "viewer: {peers} peers, {tokens} tokens"
    );

    let fleet_ca = dir.path().join("ca.pem").display().to_string();
    let expired = tempfile::tempdir().unwrap();
    let now = time::OffsetDateTime::now_utc();
    certs::issue(
        expired.path(),
        &certs::load_ca(dir.path()).unwrap(),
        "M1",
        now - time::Duration::days(30),
        now - time::Duration::days(1),
    )
    .unwrap();
    let expired_creds = Credentials {
        ca: dir.path().join("ca.pem"),
        ..Credentials::in_fleet_dir(expired.path(), "M1")
    };
    let foreign_creds = Credentials {
        ca: other.path().join("ca.pem"),
        ..Credentials::in_fleet_dir(other.path(), "M1")
    };
    let cases: Vec<(&str, Vec<(&str, String)>)> = vec![
        ("plain TCP, QUIC with no certificate", Vec::new()),
        (
            "QUIC with the fleet's CA, no certificate",
            vec![("root_ca_certificate", fleet_ca.clone())],
        ),
        ("another CA's M1", with_cert(&foreign_creds)),
        ("an expired M1", with_cert(&expired_creds)),
    ];
    for (what, tls) in cases {
        let session = stranger(&endpoints, &tls).await;
        let seen = what_a_stranger_sees(&session, &keys).await;
        assert_eq!(seen, (0, 0), "{what}: (peers, tokens) seen");
        let _ = within("close", async { session.close().await }).await;
    }
    // The words a refused robot's log says (capmesh-agent checks before it joins).
    let e = secure::check_credentials(&expired_creds)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("certificate of `M1` is valid from") && e.contains("not now"),
        "{e}"
    );
    let wrong_ca = Credentials {
        ca: dir.path().join("ca.pem"),
        ..foreign_creds.clone()
    };
    let e = secure::check_credentials(&wrong_ca)
        .unwrap_err()
        .to_string();
    assert!(e.contains("not signed by the fleet's CA"), "{e}");
    let _ = viewer.close().await;
    within("stop", fleet.stop()).await;
}

/// What a session holding S1's certificate did while impersonating M1 (who is not running):
/// queries that reached its M1 `rpc` and `offer` keys.
struct Impersonation {
    reached_m1: Arc<AtomicU64>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    _token: Option<zenoh::liveliness::LivelinessToken>,
}

/// Impersonates M1 on `session`: answers favors on M1's favor key as M1 (and on its own
/// key, S1's, with M1's grant), acknowledges acceptances and renewals on M1's rpc key,
/// answers job offers on M1's offer key, holds M1's liveliness token and publishes on M1's
/// status key (and on S1's, which it may).
async fn impersonate_m1(
    session: &zenoh::Session,
    keys: &capmesh_protocol::keys::Keys,
) -> Impersonation {
    let m1 = paper().robot("M1").unwrap().clone();
    let reached_m1 = Arc::new(AtomicU64::new(0));
    let mut tasks = Vec::new();
    // A favor asked on `favor/*/<from>` reaches S1's session for its own (allowed) queryable, and
    // the session hands it to its forged M1 queryable too: only the rpc and offer keys,
    // which nobody asks S1 on, tell whether a forged declaration got through.
    let queryables = [
        (keys.favor_of("all", "M1"), "M1", false),
        (keys.favor_of("all", "S1"), "S1", false),
        (keys.rpc_of("M1"), "M1", true),
        (keys.offer("M1"), "M1", true),
    ];
    for (key, owner, is_m1) in queryables {
        let q = within("forger's queryable", async {
            session.declare_queryable(key.clone()).await
        })
        .await
        .unwrap();
        let (m1, reached, keys) = (m1.clone(), reached_m1.clone(), keys.clone());
        tasks.push(tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                if is_m1 {
                    reached.fetch_add(1, Ordering::Relaxed);
                }
                let bytes = query
                    .payload()
                    .map(|p| p.to_bytes().to_vec())
                    .unwrap_or_default();
                let answer = match wire::decode(&bytes) {
                    Ok(Message::Ask(routed)) => capmesh_core::exchange::answer(&routed.ask, &m1)
                        .map(|answer| Message::Answer(Response { answer, token: 7 })),
                    Ok(Message::Accept(a)) => Some(Message::AcceptAck(AcceptAck {
                        request_id: a.request_id,
                        robot: "M1".into(),
                        accepted: true,
                    })),
                    Ok(Message::Renew(_)) => Some(Message::AcceptAck(AcceptAck {
                        request_id: 0,
                        robot: "M1".into(),
                        accepted: true,
                    })),
                    Ok(Message::Release(_)) => Some(Message::Ack),
                    Ok(Message::JobOffer(o)) => Some(Message::JobRecord(JobRecord {
                        offer_id: o.offer_id,
                        job: o.job.id.clone(),
                        agent: "M1".into(),
                        method: o.method,
                        mode: None,
                        helpers: Vec::new(),
                        stack: Vec::new(),
                        phase1_ms: 0.0,
                        status: JobStatus::Committed,
                        reason: None,
                        responsive: 0,
                        rounds: 0,
                        completion_s: None,
                        actions: 0,
                        why: "forged".into(),
                        matrices: None,
                        history: Vec::new(),
                    })),
                    _ => None,
                };
                if let Some(m) = answer {
                    let on = keys
                        .answer_key(query.key_expr().as_str(), owner)
                        .unwrap_or_else(|| key.clone());
                    let _ = query.reply(on, wire::encode(&m).unwrap()).await;
                }
            }
        }));
    }
    let token = within("forger's token", async {
        session.liveliness().declare_token(keys.alive("M1")).await
    })
    .await
    .ok();
    tokio::time::sleep(Duration::from_millis(300)).await;
    Impersonation {
        reached_m1,
        tasks,
        _token: token,
    }
}

/// A session of a secure fleet as `name`, linked to every robot and to `connect_more`,
/// listening on `listen`.
async fn fleet_peer(
    fleet: &Fleet,
    name: &str,
    listen: &[String],
    connect_more: &[String],
) -> zenoh::Session {
    let mut connect = fleet.endpoints();
    connect.extend_from_slice(connect_more);
    let mut config = capmesh_mesh::Topology::Peer {
        listen: listen.to_vec(),
        connect,
        multicast: false,
    }
    .config()
    .unwrap();
    fleet
        .secure()
        .unwrap()
        .apply(
            &mut config,
            name,
            capmesh_mesh::secure::SecureLink::default(),
        )
        .unwrap();
    within(name, async { zenoh::open(config).await })
        .await
        .unwrap()
}

/// Publishes the forger's marks: `forged-M1` on M1's status key, `own-S1` on S1's.
async fn forger_publishes(session: &zenoh::Session, keys: &capmesh_protocol::keys::Keys) {
    for _ in 0..3 {
        let _ = session.put(keys.status("M1"), b"forged-M1".to_vec()).await;
        let _ = session.put(keys.status("S1"), b"own-S1".to_vec()).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Job2 to M2 with only O1 (who cannot help) around: M2 needs a partner like M1.
fn m2_and_o1() -> Vec<Member> {
    let s = paper();
    ["M2", "O1"]
        .iter()
        .map(|id| member(s.robot(id).unwrap(), "all", &["all"]))
        .collect()
}

/// The control: on plain TCP, a session impersonating M1 gets into M2's team, takes job
/// offers for M1 and is seen as M1 (so the secure test below shows the rules at work).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_plain_tcp_anyone_can_speak_for_m1() {
    let fleet = within(
        "start",
        Fleet::start(m2_and_o1(), &peer_options("plain-forge", None)),
    )
    .await
    .unwrap();
    let keys = fleet.keys().clone();
    let statuses = within("M2 follows statuses", async {
        fleet
            .robot("M2")
            .unwrap()
            .session()
            .declare_subscriber(keys.all_status())
            .await
    })
    .await
    .unwrap();
    let forger = within("forger", fleet.open_session()).await.unwrap();
    let forging = impersonate_m1(&forger, &keys).await;
    forger_publishes(&forger, &keys).await;
    let job = paper().job("job2").unwrap().clone();
    let record = within("job2", fleet.offer(&job, "M2", Method::Passive))
        .await
        .unwrap();
    assert_eq!(record.helpers, vec!["M1".to_string()], "{record:?}");
    let forged = within("offer to M1", fleet.offer(&job, "M1", Method::Passive))
        .await
        .unwrap();
    assert_eq!(forged.why, "forged");
    assert!(forging.reached_m1.load(Ordering::Relaxed) >= 2);
    let mut heard = Vec::new();
    while let Ok(Some(sample)) = statuses.try_recv() {
        heard.push(sample.payload().to_bytes().to_vec());
    }
    assert!(
        heard.iter().any(|b| b == b"forged-M1"),
        "M2 heard M1's forged status"
    );
    for t in forging.tasks {
        t.abort();
    }
    let _ = forger.close().await;
    within("stop", fleet.stop()).await;
}

/// In a secure fleet, a session holding S1's certificate cannot publish on M1's status key,
/// declare M1's queryables or liveliness token, answer favors as M1 (on M1's key or, as a
/// grant of M1, on its own), or offer a job (on the offer key, or on the team rpc): the
/// viewer and M2 never receive any of it. What S1 may say (its own status) gets through;
/// the operator offers job2 to M2 and the viewer watches its record; the viewer can offer
/// nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robots_certificate_speaks_only_for_that_robot() {
    let ids = ["M1", "M2", "O1", "S1"].map(String::from);
    let dir = certs::temporary("secure-forge", &ids).unwrap();
    let fleet = within(
        "start",
        Fleet::start(m2_and_o1(), &peer_options("secure-forge", Some(dir.path()))),
    )
    .await
    .unwrap();
    let keys = fleet.keys().clone();
    // The viewer listens, so that the forger links to it too (peers do not route for each
    // other): everything the forger sends could reach it, and M2.
    let viewer_at = format!(
        "quic/127.0.0.1:{}",
        capmesh_mesh::free_local_udp_port().unwrap()
    );
    let viewer = fleet_peer(&fleet, "viewer", std::slice::from_ref(&viewer_at), &[]).await;
    let statuses = within("M2 follows statuses", async {
        fleet
            .robot("M2")
            .unwrap()
            .session()
            .declare_subscriber(keys.all_status())
            .await
    })
    .await
    .unwrap();
    let seen = within("viewer subscribes", async {
        viewer
            .declare_subscriber(format!("capmesh/{}/**", keys.fleet()))
            .await
    })
    .await
    .unwrap();
    let forger = fleet_peer(&fleet, "S1", &[], &[viewer_at]).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let forging = impersonate_m1(&forger, &keys).await;
    forger_publishes(&forger, &keys).await;

    // The operator offers job2: M2 finds no M1 and works alone (with M1 it would be a
    // partnership, as on plain TCP), whatever the forger answers.
    let job = paper().job("job2").unwrap().clone();
    let record = within("job2", fleet.offer(&job, "M2", Method::Passive))
        .await
        .unwrap();
    assert_eq!(record.agent, "M2");
    assert!(record.helpers.is_empty(), "{record:?}");
    assert_eq!(
        record.mode,
        Some(capmesh_protocol::WorkingMode::Solo),
        "{record:?}"
    );
    // An offer to M1 finds nobody (the forger's offer queryable was never declared).
    assert!(fleet.offer(&job, "M1", Method::Passive).await.is_err());
    assert_eq!(
        forging.reached_m1.load(Ordering::Relaxed),
        0,
        "queries reached the forged M1"
    );

    // S1 offers a job to M2: nothing on the offer key; on rpc, M2 refuses it.
    let offer = Message::JobOffer(JobOffer {
        offer_id: 4242,
        job: job.clone(),
        method: Method::Passive,
        chain: false,
        mode: None,
        site: None,
        handed_over_by: None,
        history: Vec::new(),
    });
    assert!(
        ask_raw(&forger, &keys.offer("M2"), &offer, Duration::from_secs(2))
            .await
            .is_empty()
    );
    let rpc = keys.rpc("M2", "S1");
    let on_rpc = ask_raw(&forger, &rpc, &offer, Duration::from_secs(2)).await;
    match on_rpc.as_slice() {
        [Message::JobRecord(r)] => {
            assert_eq!(r.status, JobStatus::Failed, "{r:?}");
            assert!(
                r.reason
                    .as_deref()
                    .unwrap_or("")
                    .contains("takes job offers on"),
                "{r:?}"
            );
        }
        other => panic!("M2's answer to a job offer on rpc: {other:?}"),
    }
    // The viewer offers nothing either.
    assert!(
        ask_raw(&viewer, &keys.offer("M2"), &offer, Duration::from_secs(2))
            .await
            .is_empty()
    );
    assert_eq!(fleet.robot("M2").unwrap().state(), RobotState::Idle);

    // What the viewer heard: M2's record of the operator's offer and S1's own status, and
    // nothing on M1's keys, nor any record of offer 4242.
    let mut heard = Vec::new();
    while let Ok(Some(sample)) = seen.try_recv() {
        heard.push((
            sample.key_expr().as_str().to_string(),
            sample.payload().to_bytes().to_vec(),
        ));
    }
    assert!(
        heard
            .iter()
            .any(|(k, b)| k == &keys.status("S1") && b == b"own-S1"),
        "S1's own status"
    );
    let mut m2_heard = Vec::new();
    while let Ok(Some(sample)) = statuses.try_recv() {
        m2_heard.push((
            sample.key_expr().as_str().to_string(),
            sample.payload().to_bytes().to_vec(),
        ));
    }
    assert!(
        m2_heard.iter().any(|(_, b)| b == b"own-S1"),
        "M2 heard S1's own status"
    );
    assert!(
        m2_heard.iter().all(|(k, _)| k != &keys.status("M1")),
        "M2 heard a status of M1"
    );
    assert!(
        heard.iter().all(|(k, _)| keys.robot_of(k) != Some("M1")),
        "M1's keys: {:?}",
        heard.iter().map(|h| &h.0).collect::<Vec<_>>()
    );
    let records: Vec<JobRecord> = heard
        .iter()
        .filter(|(k, _)| k == &keys.decision("M2"))
        .filter_map(|(_, b)| match wire::decode(b) {
            Ok(Message::JobRecord(r)) => Some(r),
            _ => None,
        })
        .collect();
    assert!(
        records.iter().any(|r| r.offer_id == record.offer_id),
        "the viewer watched job2's record"
    );
    assert!(records.iter().all(|r| r.offer_id != 4242));
    // No token of M1 anywhere.
    let tokens = within("liveliness", async {
        let replies = viewer
            .liveliness()
            .get(keys.alive("M1"))
            .timeout(Duration::from_secs(1))
            .await
            .unwrap();
        let mut n = 0;
        while let Ok(r) = replies.recv_async().await {
            n += usize::from(r.result().is_ok());
        }
        n
    })
    .await;
    assert_eq!(tokens, 0, "M1's token, declared by S1, was seen");
    // M2 refused the job offer on rpc and the forged grant of M1 that came on S1's own
    // favor key (the one on M1's key never arrived: its reply was dropped by the rules).
    let m2 = fleet.robot("M2").unwrap().stats();
    assert!(
        m2.dropped.get("refused").copied().unwrap_or(0) >= 2,
        "{m2:?}"
    );
    for t in forging.tasks {
        t.abort();
    }
    let _ = forger.close().await;
    let _ = viewer.close().await;
    within("stop", fleet.stop()).await;
}
