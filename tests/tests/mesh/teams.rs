//! Teams under load and loss: no robot joins two teams, a lost or drained helper is
//! replaced, a helper whose agent vanished or whose grant is never answered is free again, a
//! burst of 200 offers is answered.

use super::*;

/// Many agents ask at once in one neighbourhood: every robot ends in at most one team.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_robot_joins_two_teams() {
    let s = paper();
    // Four copies of the paper fleet, all in range of each other.
    let members = paper_fleet_copies(4);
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
    // Two teams at once at least, or nothing was contended. How many more commit depends
    // on who asked whom first (a CI run under load saw 3 of 8): not asserted.
    assert!(committed >= 2, "only {committed} team(s) formed");
    let Ok(fleet) = Arc::try_unwrap(fleet) else {
        panic!("fleet still shared")
    };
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
    job2_to_m2_with_m1(&fleet).await;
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
    let fleet = m1_alone(&opts).await;
    let keys = fleet.keys().clone();
    let events = within("events", async {
        fleet
            .client()
            .declare_subscriber(keys.telemetry("M1"))
            .await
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
    let members = paper_fleet_copies(2);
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

/// A robot declares four entities on the mesh (issue 20: its favor queryable, the queryable
/// of what is addressed to it, its body's subscriber, its liveliness token); a team adds
/// what it needs while it works (the helper watches its agent, the agent its helper) and
/// takes it away when the job is over.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_declares_four_entities_and_a_team_more_while_it_works() {
    let (members, opts) = three_ms(2_000, "declarations");
    let fleet = within("start", Fleet::start(members, &opts)).await.unwrap();
    let declarations = |id: &str| fleet.robot(id).unwrap().declarations();
    for id in ["M1", "M2", "M3"] {
        assert_eq!(declarations(id), 4, "{id}");
    }
    job2_to_m2_with_m1(&fleet).await;
    within("the team's declarations", async {
        while declarations("M1") <= 4 || declarations("M2") <= 4 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    assert_eq!(declarations("M3"), 4, "not in the team");
    within("four again after the job", async {
        while ["M1", "M2"].iter().any(|id| declarations(id) != 4) {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await;
    within("stop", fleet.stop()).await;
}
