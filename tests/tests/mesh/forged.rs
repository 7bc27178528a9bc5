//! Bad and forged messages (a real zenoh session plays the forger): bytes that do not
//! decode are dropped and counted; a forged budget, acceptance, reply or release changes
//! nothing for long.

use super::*;

/// Malformed, oversized and wrong-version messages are dropped, counted and logged; the
/// robot that received them keeps working.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_messages_are_dropped_and_counted() {
    let s = paper();
    let members = vec![
        member(s.robot("M2").unwrap(), &["all"], "all"),
        member(s.robot("M1").unwrap(), &["all"], "all"),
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
    // M1 can do job2 (it grants and is held); O1 cannot (it forwards to its neighbourhood "b",
    // where nobody listens).
    let members = vec![
        member(s.robot("M1").unwrap(), &["all"], "all"),
        member(s.robot("O1").unwrap(), &["b"], "all"),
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
    let mut opts = options("forged-accept");
    opts.timing.lease_ms = 60_000; // the first case must not be the lease's doing
    let fleet = m1_alone(&opts).await;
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
    let fleet = m1_alone(&opts).await;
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
                let mut record = forged_record(0, "job2", "M3", Method::Passive);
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
