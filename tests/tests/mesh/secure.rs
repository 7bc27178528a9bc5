//! A secure fleet: mutual TLS and access control. A stranger links to no one, and on plain
//! TCP anyone can speak for M1 while a robot's certificate speaks only for that robot.

use super::*;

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

/// How many liveliness tokens on `key` `session` sees (one liveliness get, a second long).
async fn liveliness_tokens(session: &zenoh::Session, key: String) -> usize {
    within("liveliness get", async {
        let replies = session
            .liveliness()
            .get(key)
            .timeout(Duration::from_secs(1))
            .await
            .unwrap();
        let mut n = 0;
        while let Ok(r) = replies.recv_async().await {
            n += usize::from(r.result().is_ok());
        }
        n
    })
    .await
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
    let tokens = liveliness_tokens(session, keys.all_alive()).await;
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
        .map(|id| member(s.robot(id).unwrap(), &["all"], "all"))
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
    // the session hands it to its forged M1 queryable too: only the rpc and offer keys (and
    // M1's one queryable for both, `addressed`), which nobody asks S1 on, tell whether a forged declaration got through.
    let queryables = [
        (keys.favor_of("all", "M1"), "M1", false),
        (keys.favor_of("all", "S1"), "S1", false),
        (keys.rpc_of("M1"), "M1", true),
        (keys.offer("M1"), "M1", true),
        (keys.addressed("M1"), "M1", true),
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
                    Ok(Message::JobOffer(o)) => Some(Message::JobRecord(forged_record(
                        o.offer_id, &o.job.id, "M1", o.method,
                    ))),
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
        let _ = session
            .put(keys.telemetry("M1"), b"forged-M1".to_vec())
            .await;
        let _ = session.put(keys.telemetry("S1"), b"own-S1".to_vec()).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Job2 to M2 with only O1 (who cannot help) around: M2 needs a partner like M1.
fn m2_and_o1() -> Vec<Member> {
    let s = paper();
    ["M2", "O1"]
        .iter()
        .map(|id| member(s.robot(id).unwrap(), &["all"], "all"))
        .collect()
}

/// M2 and O1 ([`m2_and_o1`]) started with [`peer_options`] `name` and `dir`, and M2's
/// subscriber to every robot's status.
async fn m2_and_o1_following_statuses(
    name: &str,
    dir: Option<&std::path::Path>,
) -> (
    Fleet,
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) {
    let fleet = within("start", Fleet::start(m2_and_o1(), &peer_options(name, dir)))
        .await
        .unwrap();
    let keys = fleet.keys().clone();
    let statuses = within("M2 follows statuses", async {
        fleet
            .robot("M2")
            .unwrap()
            .session()
            .declare_subscriber(keys.all_telemetry())
            .await
    })
    .await
    .unwrap();
    (fleet, statuses)
}

/// The control: on plain TCP, a session impersonating M1 gets into M2's team, takes job
/// offers for M1 and is seen as M1 (so the secure test below shows the rules at work).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_plain_tcp_anyone_can_speak_for_m1() {
    let (fleet, statuses) = m2_and_o1_following_statuses("plain-forge", None).await;
    let keys = fleet.keys().clone();
    let forger = within("forger", fleet.open_session()).await.unwrap();
    let forging = impersonate_m1(&forger, &keys).await;
    forger_publishes(&forger, &keys).await;
    job2_to_m2_with_m1(&fleet).await;
    let job = paper().job("job2").unwrap().clone();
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
    let (fleet, statuses) = m2_and_o1_following_statuses("secure-forge", Some(dir.path())).await;
    let keys = fleet.keys().clone();
    // The viewer listens, so that the forger links to it too (peers do not route for each
    // other): everything the forger sends could reach it, and M2.
    let viewer_at = format!(
        "quic/127.0.0.1:{}",
        capmesh_mesh::free_local_udp_port().unwrap()
    );
    let viewer = fleet_peer(&fleet, "viewer", std::slice::from_ref(&viewer_at), &[]).await;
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
    let offer = Message::JobOffer(JobOffer::new(4242, job.clone(), Method::Passive));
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
            .any(|(k, b)| k == &keys.telemetry("S1") && b == b"own-S1"),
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
        m2_heard.iter().all(|(k, _)| k != &keys.telemetry("M1")),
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
    let tokens = liveliness_tokens(&viewer, keys.alive("M1")).await;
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
