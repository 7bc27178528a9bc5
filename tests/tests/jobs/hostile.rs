//! A hostile session during a job: random, truncated, oversized and forged messages on every
//! key, replays; the job still ends done and no robot panics.

use super::*;

/// The worker threads of the hostile test's own runtime (its robots' tasks run there).
const HOSTILE_THREADS: &str = "hostile-worker";

/// Panics on the hostile test's runtime (robot tasks included: a panic in a spawned task
/// does not fail a test by itself), counted by a hook installed once. Other tests of this
/// binary run on threads of other names and are not counted.
fn count_panics() -> &'static std::sync::atomic::AtomicU64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static PANICS: AtomicU64 = AtomicU64::new(0);
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if std::thread::current().name() == Some(HOSTILE_THREADS) {
                PANICS.fetch_add(1, Ordering::SeqCst);
            }
            default(info);
        }));
    });
    &PANICS
}

/// What a hostile session sends in one burst on every key a robot listens to.
struct Hostile {
    rng: rand::rngs::StdRng,
    /// Real messages it overheard (team graph updates, bodies), to replay out of order.
    heard: Vec<(String, Vec<u8>)>,
}

impl Hostile {
    /// Random bytes, a truncated and a wrong-version encoding of `valid`, an oversized
    /// message, and `valid` itself.
    fn variants(&mut self, valid: &capmesh_protocol::Message) -> Vec<Vec<u8>> {
        use capmesh_protocol::wire;
        use rand::Rng;
        let good = wire::encode(valid).unwrap();
        let len = self.rng.random_range(0..64);
        let random: Vec<u8> = (0..len).map(|_| self.rng.random()).collect();
        let cut = self.rng.random_range(4..good.len().max(5));
        let mut truncated = good.clone();
        truncated.truncate(cut.min(good.len().saturating_sub(1)).max(4));
        let mut version = good.clone();
        version[2] = version[2].wrapping_add(1);
        let mut oversized = good.clone();
        oversized.resize(wire::MAX_MESSAGE_BYTES + 1, 0);
        let mut capmesh_garbage = good[..4].to_vec();
        capmesh_garbage.extend((0..len).map(|_| self.rng.random::<u8>()));
        vec![random, truncated, version, oversized, capmesh_garbage, good]
    }
}

/// While a job runs, a hostile session sends random bytes, truncated, oversized and
/// wrong-version messages, and well-formed but stale or misdirected ones (acceptances and
/// releases with tokens nobody granted, renewals, leaves and steps for teams it is not in,
/// outcomes for actions never asked, replayed team-graph updates in reverse order) on every
/// key a robot listens to: the favor scopes, every robot's `rpc` and `body`, the teams'
/// `odkg`; and it answers on every robot's `act` key before the physics stub does. The job
/// still ends done with its team, the robots count what they dropped, nothing panics, and
/// afterwards every robot is free and the team's members hold the same, finished graph.
#[test]
fn a_hostile_session_does_not_stop_a_job() {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name(HOSTILE_THREADS)
        .enable_all()
        .build()
        .unwrap()
        .block_on(hostile_session_during_a_job());
}

async fn hostile_session_during_a_job() {
    use capmesh_protocol::messages::agent_to_neighbour::{Accept, Release, Renew};
    use capmesh_protocol::messages::driver_to_robot::{Body, Outcome};
    use capmesh_protocol::messages::neighbour_to_agent::Leave;
    use capmesh_protocol::messages::robot_to_driver::{Act, Command};
    use capmesh_protocol::messages::team::Perform;
    use capmesh_protocol::messages::to_robot::JobOffer;
    use capmesh_protocol::Message;
    use rand::{Rng, SeedableRng};
    use std::sync::atomic::{AtomicBool, Ordering};
    let panics = count_panics();
    let panics_before = panics.load(Ordering::SeqCst);
    let (s, sim, _decisions) = slow_sim_watching("jobshostile", "L1").await;
    let keys = sim.fleet().keys().clone();
    let ids = sim_ids(&s);
    let scopes: BTreeSet<String> = sim
        .fleet()
        .robots()
        .values()
        .map(|r| r.scopes().own.clone())
        .collect();
    let forger = within("hostile session", sim.fleet().open_session())
        .await
        .unwrap();
    // It overhears the teams' graphs and the bodies, to replay them.
    let overheard = within("overhear", async {
        forger.declare_subscriber(keys.all_team_odkg()).await
    })
    .await
    .unwrap();
    // It answers on every robot's `act` key, at once: junk, and outcomes of actions never
    // asked (a wrong id, a wrong robot).
    let act = within("hostile act", async {
        forger.declare_queryable(keys.all_act()).await
    })
    .await
    .unwrap();
    let acting = tokio::spawn(async move {
        let mut n = 0u64;
        while let Ok(query) = act.recv_async().await {
            n += 1;
            let key = query.key_expr().clone();
            let robot = keys_robot(key.as_str());
            let never_asked = Outcome::failed(Body::unknown(&robot), u64::MAX - n, "forged");
            let other_robot = Outcome::failed(Body::unknown("NOBODY"), n, "forged");
            for m in [never_asked, other_robot] {
                let bytes = capmesh_protocol::wire::encode(&Message::Outcome(m)).unwrap();
                let _ = query.reply(key.clone(), bytes).await;
            }
            let _ = query.reply(key.clone(), b"junk".to_vec()).await;
        }
    });
    let stop = AtomicBool::new(false);
    let hostile = async {
        let mut h = Hostile {
            rng: rand::rngs::StdRng::seed_from_u64(12),
            heard: Vec::new(),
        };
        let mut sent = 0u64;
        let job = s.job("job3b").unwrap().clone();
        while !stop.load(Ordering::Relaxed) {
            while let Ok(Some(sample)) = overheard.try_recv() {
                h.heard.push((
                    sample.key_expr().as_str().to_string(),
                    sample.payload().to_bytes().to_vec(),
                ));
            }
            let token: u64 = h.rng.random();
            let agent = ids[h.rng.random_range(0..ids.len())].clone();
            let robot = ids[h.rng.random_range(0..ids.len())].clone();
            let offer = JobOffer::new(h.rng.random(), job.clone(), Method::Passive);
            let rpc_messages = [
                Message::Accept(Accept {
                    request_id: h.rng.random(),
                    agent: agent.clone(),
                    token,
                    offer,
                    mode: WorkingMode::Assembly,
                    stack: vec![agent.clone(), robot.clone()],
                    executes: true,
                }),
                Message::Release(Release {
                    request_id: 0,
                    agent: agent.clone(),
                    token,
                }),
                Message::Renew(Renew {
                    agent: agent.clone(),
                    token,
                }),
                Message::Leave(Leave {
                    robot: robot.clone(),
                    agent: agent.clone(),
                    token,
                    reason: "forged".into(),
                }),
                Message::Perform(Perform {
                    agent: agent.clone(),
                    token,
                    job: "job3b".into(),
                    act: Act {
                        robot: robot.clone(),
                        action_id: h.rng.random(),
                        command: Command::Detach,
                    },
                }),
                Message::Outcome(Outcome::failed(Body::unknown(&robot), 7, "never asked")),
            ];
            let mut queries = Vec::new();
            for m in &rpc_messages {
                for bytes in h.variants(m) {
                    // As the robot the message names, so that its token is what is tried.
                    queries.push((keys.rpc(&robot, m.sender().unwrap_or("forger")), bytes));
                }
            }
            let ask = Message::Ack; // not an Ask: unexpected on a scope
            for scope in &scopes {
                for bytes in h.variants(&ask) {
                    queries.push((keys.favor(scope, "forger"), bytes));
                }
            }
            for (key, bytes) in queries {
                sent += 1;
                if let Ok(replies) = forger
                    .get(&key)
                    .payload(bytes)
                    .target(zenoh::query::QueryTarget::All)
                    .consolidation(zenoh::query::ConsolidationMode::None)
                    .timeout(Duration::from_millis(500))
                    .await
                {
                    // Do not wait for the answers: the next burst goes out at once.
                    drop(replies);
                }
            }
            // A body told to a robot as the world would (a query on its addressed
            // queryable), for another robot and mangled.
            let body = Message::Body(Body::unknown("NOBODY"));
            for bytes in h.variants(&body) {
                sent += 1;
                if let Ok(replies) = forger
                    .get(keys.body(&robot, "world"))
                    .payload(bytes)
                    .timeout(Duration::from_millis(500))
                    .await
                {
                    drop(replies);
                }
            }
            // Puts on the teams' graphs (replayed, newest first, and mangled).
            let replays: Vec<(String, Vec<u8>)> = h.heard.iter().rev().take(8).cloned().collect();
            for (key, bytes) in replays {
                sent += 2;
                let _ = forger.put(&key, bytes.clone()).await;
                let mut cut = bytes;
                cut.truncate(cut.len() / 2);
                let _ = forger.put(&key, cut).await;
            }
            for bytes in h.variants(&Message::Hello) {
                sent += 1;
                let _ = forger.put(keys.team_odkg("L1"), bytes).await;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        sent
    };
    let job = s.job("job3b").unwrap();
    let (record, sent) = within("job3b under a hostile session", async {
        tokio::join!(
            async {
                let r = sim.run_job(first_run(job, "L1", Method::Passive)).await;
                stop.store(true, Ordering::Relaxed);
                r
            },
            hostile
        )
    })
    .await;
    acting.abort();
    let record = record.unwrap();
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert_eq!(record.stack, strings(&["L1", "M1"]), "{record:?}");
    assert!(sent > 100, "the hostile session sent only {sent} messages");
    // Everyone counted what it dropped, by reason.
    let mut dropped: BTreeMap<String, u64> = BTreeMap::new();
    for robot in sim.fleet().robots().values() {
        for (why, n) in robot.stats().dropped {
            *dropped.entry(why).or_default() += n;
        }
    }
    for why in [
        "malformed",
        "version",
        "too_large",
        "not_capmesh",
        "unexpected",
        "refused",
    ] {
        assert!(
            dropped.get(why).is_some_and(|&n| n > 0),
            "{why}: {dropped:?}"
        );
    }
    // Nobody was taken into a team it should not be in, and the team agrees on its graph.
    tokio::time::sleep(Duration::from_millis(500)).await;
    for (id, robot) in sim.fleet().robots() {
        assert_eq!(robot.team_of(), None, "{id}");
        assert_eq!(robot.state(), RobotState::Idle, "{id}");
    }
    let agent_graph = sim.fleet().robot("L1").unwrap().team_graph().unwrap();
    assert!(job_layer_done(&agent_graph));
    assert_eq!(
        robots_in(&agent_graph),
        BTreeSet::from(["L1".into(), "M1".into()])
    );
    assert_eq!(layers(&agent_graph).job, job_layer_of(&s, "job3b"));
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    let helper = sim.fleet().robot("M1").unwrap();
    while helper.team_graph().as_ref() != Some(&agent_graph)
        && tokio::time::Instant::now() < deadline
    {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(helper.team_graph().as_ref(), Some(&agent_graph));
    assert_eq!(panics.load(Ordering::SeqCst), panics_before, "a panic");
    eprintln!("hostile: {sent} messages sent, robots dropped {dropped:?}");
    let _ = forger.close().await;
    within("stop", sim.stop()).await;
}
