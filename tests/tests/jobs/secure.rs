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

/// On a secure fleet (the paper's, behind the embedded router that enforces the rules) the
/// dispatcher runs as its own identity: the operator submits a job and it ends done, the
/// robots answering the dispatcher's hello on its own chunk (and not on another's). A
/// session with a robot's certificate can neither submit, list or cancel (as itself or as
/// the operator) nor serve the dispatcher's keys, its own name's or the dispatcher's: the
/// operator never hears it, and the dispatcher holds only the operator's job.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_a_secure_fleet_only_operators_ask_the_dispatcher_and_only_it_answers() {
    use super::dispatch::{self, DISPATCHER, OPERATOR};
    use capmesh_protocol::messages::dispatcher_to_operator::Reply;
    use capmesh_protocol::messages::operator_to_dispatcher::{Request, Submit};
    use capmesh_protocol::{wire, Message};
    use capmesh_tests::ask_raw;

    let s = paper();
    let dir =
        capmesh_orchestrator::credentials::temporary("dispatch-secure", &sim_ids(&s)).unwrap();
    let (s, sim) = paper_sim_secure("dispatch-secure", Some(dir.path().to_path_buf())).await;
    let keys = sim.fleet().keys().clone();
    let store = tempfile::tempdir().unwrap();
    let dispatcher = dispatch::start(
        &sim,
        &dispatch::store_path(&store),
        dispatch::options(&["S2"]),
    )
    .await;

    // The operator submits (asked until the dispatcher's queryable is known) and the job
    // ends done, offered to S2.
    let job = dispatch::submit(&sim, &s, "job2", "S2", 1).await;
    let d = dispatch::until(&sim, job.job, &["done", "failed", "cancelled"]).await;
    assert_eq!(d.summary.state, "done", "{d:#?}");
    assert_eq!(
        dispatch::path(&d),
        [
            "- -> queued",
            "queued -> offered",
            "offered -> running",
            "running -> done"
        ],
        "{d:#?}"
    );
    assert_eq!(d.offers.len(), 1, "{d:#?}");
    assert_eq!(d.offers[0].robot, "S2");

    // The dispatcher's hello, as it asks it before an offer: every robot answers on the
    // dispatcher's own chunk; on a chunk that is not its own, nobody hears it.
    let as_dispatcher = within("a session as the dispatcher", async {
        sim.fleet().open_session_as(DISPATCHER).await
    })
    .await
    .unwrap();
    let hello = ask_raw(
        &as_dispatcher,
        &keys.rpc("*", DISPATCHER),
        &Message::Hello,
        Duration::from_secs(20),
    )
    .await;
    let answered: BTreeSet<String> = hello
        .iter()
        .map(|m| match m {
            Message::Status(st) => st.robot.clone(),
            other => panic!("a robot answered a hello with {other:?}"),
        })
        .collect();
    assert_eq!(answered, sim_ids(&s).into_iter().collect(), "{hello:?}");
    for key in [keys.rpc("*", "*"), keys.rpc("*", "S1")] {
        let heard = ask_raw(
            &as_dispatcher,
            &key,
            &Message::Hello,
            Duration::from_secs(2),
        )
        .await;
        assert!(heard.is_empty(), "{key}: {heard:?}");
    }
    let _ = as_dispatcher.close().await;

    // A session with M1's certificate (M1 itself runs beside it).
    let m1 = within("a session as M1", sim.fleet().open_session_as("M1"))
        .await
        .unwrap();
    let spec = s.job("job2").unwrap().clone();
    let requests = [
        Request::Submit(Box::new(Submit {
            job: spec,
            method: Method::Passive,
            site: None,
            priority: 0,
            deadline_in_ms: None,
        })),
        Request::List,
        Request::Cancel {
            job: job.job,
            reason: "by a robot".into(),
        },
    ];
    for request in &requests {
        for from in ["M1", OPERATOR] {
            let key = keys.dispatch(DISPATCHER, request.kind(), from);
            let message = Message::DispatchRequest(request.clone());
            let heard = ask_raw(&m1, &key, &message, Duration::from_secs(2)).await;
            assert!(heard.is_empty(), "M1 asked {key}: {heard:?}");
        }
    }

    // M1's session serves the dispatcher's keys and its own name's, answering as a forger.
    let forged = Message::DispatchReply(Reply::Refused("forged by M1".into()));
    let mut serving = Vec::new();
    for key in [keys.dispatcher(DISPATCHER), keys.dispatcher("M1")] {
        let q = within("M1's queryable", async { m1.declare_queryable(key).await })
            .await
            .unwrap();
        let forged = wire::encode(&forged).unwrap();
        serving.push(tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                let key = query.key_expr().clone();
                let _ = query.reply(key, forged.clone()).await;
            }
        }));
    }
    // What M1's session sends after its declarations reaches the router after them (one
    // link, in order): once the operator hears M1's next put, the router has judged them.
    let probe = format!("capmesh/{}/robot/M1/probe", keys.fleet());
    let probes = within("the operator subscribes", async {
        sim.fleet().client().declare_subscriber(probe.clone()).await
    })
    .await
    .unwrap();
    within("the operator hears M1's probe", async {
        loop {
            m1.put(probe.clone(), b"probe".to_vec()).await.unwrap();
            if let Ok(Ok(_)) =
                tokio::time::timeout(Duration::from_millis(200), probes.recv_async()).await
            {
                break;
            }
        }
    })
    .await;
    let list = Message::DispatchRequest(Request::List);
    let on_m1 = ask_raw(
        sim.fleet().client(),
        &keys.dispatch("M1", "jobs", OPERATOR),
        &list,
        Duration::from_secs(2),
    )
    .await;
    assert!(on_m1.is_empty(), "M1 served a dispatcher: {on_m1:?}");
    let on_dispatcher = ask_raw(
        sim.fleet().client(),
        &keys.dispatch(DISPATCHER, "jobs", OPERATOR),
        &list,
        Duration::from_secs(20),
    )
    .await;
    // Only the dispatcher answered, and it holds the operator's one job, still done.
    match on_dispatcher.as_slice() {
        [Message::DispatchReply(Reply::Jobs(jobs))] => assert_eq!(
            jobs.iter()
                .map(|j| (j.job, j.state.as_str()))
                .collect::<Vec<_>>(),
            [(job.job, "done")]
        ),
        other => panic!("the dispatcher's list: {other:?}"),
    }
    for t in serving {
        t.abort();
    }
    let _ = m1.close().await;
    let stats = dispatcher.stop().await;
    assert_eq!(stats.offers, 1);
    within("stop", sim.stop()).await;
}
