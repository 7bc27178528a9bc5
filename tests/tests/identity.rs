//! Who may speak for whom (issue 24), with real zenoh sessions on loopback.
//!
//! - **Links**: a session that holds any certificate of the fleet (a robot's, the viewer's)
//!   and claims another member's zenoh id must not be taken as that member, on a peer mesh
//!   (a robot that dialled the member it claims to be) and behind routers (a router that
//!   dialled another router; a robot as a router's client). zenoh 1.10.2 added such a link
//!   to the member's transport; `patches/zenoh-transport` refuses it.
//! - **Requests**: a request that speaks for an agent (an acceptance, release, hand-over,
//!   a favor request in its name) is believed only from that agent: on a secure fleet the
//!   key names the sender and the rules let only the sender ask there; on a plain fleet a
//!   forger can write any key, and the tokens it cannot learn keep the robot where its real
//!   agent put it.
//!
//! Every await that could hang is under a timeout; sessions close at the end of each test.

use capmesh_agent::robot::Timing;
use capmesh_mesh::secure::{FleetDir, SecureLink};
use capmesh_orchestrator::credentials as certs;
use capmesh_orchestrator::local_fleet::{Fleet, FleetOptions, Member};
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::agent_to_neighbour::Release;
use capmesh_protocol::messages::neighbour_to_agent::{Answer, DeclineReason, Response};
use capmesh_protocol::messages::to_robot::{HandOver, JobOffer};
use capmesh_protocol::{Message, Method};
use capmesh_tests::{ask_raw, forged_accept, forged_ask, grants, job2_to_m2_with_m1, paper};
use std::time::Duration;

// `RUST_LOG=zenoh_transport=warn cargo test --test identity` shows refused links.
use capmesh_tests::within_a_minute as within;

// ---- links that claim another member's zenoh id ----

fn quic_endpoint() -> String {
    format!(
        "quic/127.0.0.1:{}",
        capmesh_mesh::free_local_udp_port().unwrap()
    )
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// A session of the fleet in `dir` holding `name`'s certificate, as a zenoh `mode`, with
/// the fleet's rules; `zid`: the zenoh id it claims (else a random one).
async fn session(
    fleet: &FleetDir,
    name: &str,
    mode: &str,
    listen: &[String],
    connect: &[String],
    zid: Option<String>,
) -> zenoh::Session {
    try_session(fleet, name, mode, listen, connect, zid)
        .await
        .unwrap()
}

/// [`session`], or zenoh's error when it cannot open (a client whose one link is refused).
async fn try_session(
    fleet: &FleetDir,
    name: &str,
    mode: &str,
    listen: &[String],
    connect: &[String],
    zid: Option<String>,
) -> zenoh::Result<zenoh::Session> {
    let mut config = zenoh::Config::default();
    for (key, json) in [
        ("mode", format!("{mode:?}")),
        ("listen/endpoints", json_list(listen)),
        ("connect/endpoints", json_list(connect)),
        ("scouting/multicast/enabled", "false".into()),
        ("connect/timeout_ms", "1000".into()),
        ("connect/exit_on_failure", "false".into()),
    ] {
        config.insert_json5(key, &json).unwrap();
    }
    if let Some(zid) = zid {
        config.insert_json5("id", &format!("{zid:?}")).unwrap();
    }
    fleet.apply(&mut config, name, SecureLink::Quic).unwrap();
    within(name, async { zenoh::open(config).await }).await
}

/// A client of the router at `at` holding `name`'s certificate.
async fn client_of(fleet: &FleetDir, name: &str, at: &str) -> zenoh::Session {
    session(fleet, name, "client", &[], &[at.to_string()], None).await
}

/// Waits until `session` has a transport to `zid` (a peer or a router).
async fn linked(session: &zenoh::Session, zid: zenoh::session::ZenohId) {
    within("linked", async {
        loop {
            let peers: Vec<_> = session.info().peers_zid().await.collect();
            let routers: Vec<_> = session.info().routers_zid().await.collect();
            if peers.contains(&zid) || routers.contains(&zid) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
}

/// `forger` puts `forged` on `robot`'s status key a few times, while `real` (when given)
/// puts `real` there; returns what `listener`'s subscriber to that key received.
async fn status_heard(
    listener: &zenoh::Session,
    real: Option<&zenoh::Session>,
    forger: &zenoh::Session,
    keys: &Keys,
    robot: &str,
) -> Vec<Vec<u8>> {
    let sub = within("subscribe", async {
        listener.declare_subscriber(keys.telemetry(robot)).await
    })
    .await
    .unwrap();
    // The forger's handshake, refused or not, and the subscription's propagation.
    tokio::time::sleep(Duration::from_millis(1_500)).await;
    for _ in 0..5 {
        let _ = forger.put(keys.telemetry(robot), b"forged".to_vec()).await;
        if let Some(real) = real {
            let _ = real.put(keys.telemetry(robot), b"real".to_vec()).await;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut heard = Vec::new();
    while let Ok(Some(sample)) = sub.try_recv() {
        heard.push(sample.payload().to_bytes().to_vec());
    }
    heard
}

/// A client with S1's certificate that claims `zid` links to the router at `at` and publishes
/// on M1's status key: `listener` hears none of it, and M1's own status (`m1`) still. A
/// client opens only once its link is up: refused, it does not open at all.
async fn a_client_claiming_is_not_heard(
    fleet: &FleetDir,
    at: &str,
    zid: zenoh::session::ZenohId,
    listener: &zenoh::Session,
    m1: &zenoh::Session,
    keys: &Keys,
) {
    let at = at.to_string();
    let forger = try_session(
        fleet,
        "S1",
        "client",
        &[],
        std::slice::from_ref(&at),
        Some(zid.to_string()),
    )
    .await;
    if let Ok(forger) = forger {
        let heard = status_heard(listener, Some(m1), &forger, keys, "M1").await;
        assert!(heard.iter().any(|h| h == b"real"), "M1's own status");
        assert!(
            !heard.iter().any(|h| h == b"forged"),
            "S1's certificate spoke as {zid}, a client of the router at {at}"
        );
        let _ = within("close", async { forger.close().await }).await;
    }
}

/// The attack of issue 24 on a peer mesh: M1 and S2 are peers and S2 dialled M1; a session
/// with S1's (or the viewer's) own certificate and M1's zenoh id links to S2 and publishes
/// on M1's status key. S2 must not take it as M1's (zenoh 1.10.2 added the link to M1's
/// transport, and the rules let it through as M1); M1's own status still arrives.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_link_that_claims_another_robots_id_is_refused() {
    let ids = ["M1", "S1", "S2"].map(String::from);
    let dir = certs::temporary("identity", &ids).unwrap();
    let fleet = FleetDir::open(dir.path()).unwrap();
    let keys = Keys::new("identity").unwrap();
    let (at_m1, at_s2) = (quic_endpoint(), quic_endpoint());
    let m1 = session(
        &fleet,
        "M1",
        "peer",
        std::slice::from_ref(&at_m1),
        &[],
        None,
    )
    .await;
    let s2 = session(
        &fleet,
        "S2",
        "peer",
        std::slice::from_ref(&at_s2),
        &[at_m1],
        None,
    )
    .await;
    linked(&s2, m1.zid()).await;
    for impostor in ["S1", "viewer"] {
        let forger = session(
            &fleet,
            impostor,
            "peer",
            &[],
            std::slice::from_ref(&at_s2),
            Some(m1.zid().to_string()),
        )
        .await;
        let heard = status_heard(&s2, Some(&m1), &forger, &keys, "M1").await;
        assert!(
            heard.iter().any(|h| h == b"real"),
            "{impostor}: M1's own status did not arrive"
        );
        assert!(
            !heard.iter().any(|h| h == b"forged"),
            "{impostor}'s certificate spoke as M1 through a link claiming M1's zenoh id"
        );
        let _ = within("close", async { forger.close().await }).await;
    }
    let _ = s2.close().await;
    let _ = m1.close().await;
}

/// The same attack behind routers: router R1 dialled router R2; a session with S1's
/// certificate that claims R2's zenoh id links to R1 and publishes on M1's status key
/// (routers may publish anything). R1 must not take it as R2. And robots as clients: a
/// session with S1's certificate that claims M1's zenoh id, while M1 is R1's client, is
/// not taken as M1 either.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_router_link_that_claims_another_routers_id_is_refused() {
    let ids = ["M1", "S1"].map(String::from);
    let dir = certs::temporary("identity-routers", &ids).unwrap();
    let fleet = FleetDir::open(dir.path()).unwrap();
    let keys = Keys::new("identity-routers").unwrap();
    let router = capmesh_orchestrator::local_fleet::ROUTER;
    let (at_r1, at_r2) = (quic_endpoint(), quic_endpoint());
    let r2 = session(
        &fleet,
        router,
        "router",
        std::slice::from_ref(&at_r2),
        &[],
        None,
    )
    .await;
    let r1 = session(
        &fleet,
        router,
        "router",
        std::slice::from_ref(&at_r1),
        &[at_r2],
        None,
    )
    .await;
    linked(&r1, r2.zid()).await;
    let viewer = client_of(&fleet, "viewer", &at_r1).await;

    let forger = session(
        &fleet,
        "S1",
        "router",
        &[],
        std::slice::from_ref(&at_r1),
        Some(r2.zid().to_string()),
    )
    .await;
    let heard = status_heard(&viewer, None, &forger, &keys, "M1").await;
    assert!(
        heard.is_empty(),
        "S1's certificate spoke as router R2: {heard:?}"
    );
    let _ = within("close", async { forger.close().await }).await;

    let m1 = client_of(&fleet, "M1", &at_r1).await;
    linked(&m1, r1.zid()).await;
    a_client_claiming_is_not_heard(&fleet, &at_r1, m1.zid(), &r1, &m1, &keys).await;
    let _ = m1.close().await;
    let _ = r1.close().await;
    let _ = r2.close().await;
}

// ---- requests that speak for another robot ----

/// Robot `id` of the paper, asking and answering on one scope, `all`.
fn member(id: &str) -> Member {
    capmesh_tests::member(paper().robot(id).unwrap(), &["all"], "all")
}

/// Offer `offer_id` of job2 handed over in M2's name with a guessed token (1): what a
/// forger sends to make a robot take a job as if M2 had subcontracted it.
fn job2_handed_over_by_m2(offer_id: u64) -> JobOffer {
    let mut offer = JobOffer::new(
        offer_id,
        paper().job("job2").unwrap().clone(),
        Method::Passive,
    );
    offer.handed_over_by = Some(HandOver {
        agent: "M2".into(),
        token: 1,
    });
    offer
}

/// M2 and M1 on one plain mesh (an embedded router): job2 to M2 is a partnership with M1,
/// which then works for a minute (M1 stays in M2's team while the test forges).
async fn m1_in_m2s_team(name: &str) -> Fleet {
    let opts = FleetOptions {
        name: name.to_string(),
        timing: Timing {
            round_timeout_ms: 2_000,
            work_ms: 60_000,
            ..Timing::default()
        },
        ..FleetOptions::default()
    };
    let fleet = within(
        "start",
        Fleet::start(vec![member("M2"), member("M1")], &opts),
    )
    .await
    .unwrap();
    job2_to_m2_with_m1(&fleet).await;
    fleet
}

/// The three forgeries of issue 24 on a plain fleet, where a forger can ask on any key and
/// name any agent: each leaves M1 in its real team, and no answer hands the forger a token.
/// 1. An Ask in M2's name gets an answer without M1's membership token, so the Release
///    that follows (with the token it got) frees nothing.
/// 2. A hand-over in M2's name, without the membership token, is refused.
/// 3. A hold: M1 held for GHOST (the forger's own agent name) declines an Ask in GHOST's
///    name without naming anyone and without a new token; GHOST's first token still
///    accepts.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_requests_in_an_agents_name_leave_m1_in_its_team() {
    let fleet = m1_in_m2s_team("forged-agent").await;
    let keys = fleet.keys().clone();
    let m1 = fleet.robot("M1").unwrap();
    assert_eq!(m1.team_of().as_deref(), Some("M2"));
    let forger = within("forger", fleet.open_session()).await.unwrap();

    // 1. An Ask in M2's name, on M2's own chunk of the key.
    let replies = ask_raw(
        &forger,
        &keys.favor("all", "M2"),
        &forged_ask("M2", 71, 1_000, 0),
        Duration::from_secs(3),
    )
    .await;
    let granted = grants(&replies);
    assert!(
        granted.iter().all(|(_, token)| *token == 0),
        "an answer gave a token away: {replies:?}"
    );
    for (_, token) in granted {
        let release = Message::Release(Release {
            request_id: 71,
            agent: "M2".into(),
            token,
        });
        let _ = ask_raw(
            &forger,
            &keys.rpc("M1", "M2"),
            &release,
            Duration::from_secs(2),
        )
        .await;
    }
    assert_eq!(m1.team_of().as_deref(), Some("M2"), "{:?}", m1.stats());

    // 2. A hand-over in M2's name: the token is a guess.
    let offer = job2_handed_over_by_m2(4_711);
    let answer = ask_raw(
        &forger,
        &keys.rpc("M1", "M2"),
        &Message::JobOffer(offer),
        Duration::from_secs(2),
    )
    .await;
    assert!(
        matches!(&answer[..], [Message::JobRecord(r)] if r.helpers.is_empty() && r.reason.is_some()),
        "{answer:?}"
    );
    assert_eq!(m1.team_of().as_deref(), Some("M2"), "{:?}", m1.stats());
    let _ = forger.close().await;
    within("stop", fleet.stop()).await;

    // 3. A hold is not replaced by a request in its agent's name.
    let opts = FleetOptions {
        name: "forged-hold".into(),
        ..FleetOptions::default()
    };
    let fleet = within("start", Fleet::start(vec![member("M1")], &opts))
        .await
        .unwrap();
    let keys = fleet.keys().clone();
    let agent = within("agent", fleet.open_session()).await.unwrap();
    let forger = within("forger", fleet.open_session()).await.unwrap();
    let (favor, rpc) = (keys.favor("all", "GHOST"), keys.rpc("M1", "GHOST"));
    let first = ask_raw(
        &agent,
        &favor,
        &forged_ask("GHOST", 81, 2_000, 0),
        Duration::from_secs(3),
    )
    .await;
    let [(_, token)] = grants(&first)[..] else {
        panic!("M1 did not grant: {first:?}");
    };
    let again = ask_raw(
        &forger,
        &favor,
        &forged_ask("GHOST", 82, 2_000, 0),
        Duration::from_secs(3),
    )
    .await;
    assert!(
        matches!(
            &again[..],
            [Message::Answer(Response {
                answer: Answer::Decline {
                    reason: DeclineReason::Held,
                    ..
                },
                token: 0,
            })]
        ),
        "{again:?}"
    );
    let acked = ask_raw(
        &agent,
        &rpc,
        &forged_accept("GHOST", 81, token),
        Duration::from_secs(3),
    )
    .await;
    assert!(
        matches!(&acked[..], [Message::AcceptAck(a)] if a.accepted),
        "the real agent's acceptance: {acked:?}"
    );
    let _ = forger.close().await;
    let _ = agent.close().await;
    within("stop", fleet.stop()).await;
}

/// On a secure fleet a robot asks only on its own chunk of a key, and a request that
/// speaks for another robot than the one that asked is dropped: S1's session, holding S1's
/// certificate, sends M1 a release and a hand-over in M2's name, on its own chunk (M1
/// drops them, counted as `unproven`) and on M2's (the rules drop them: no answer at all).
/// M1 stays in M2's team.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_a_secure_fleet_a_request_speaks_only_for_its_sender() {
    let ids = ["M1", "M2", "S1"].map(String::from);
    let dir = certs::temporary("secure-agent", &ids).unwrap();
    let opts = FleetOptions {
        name: "secure-agent".into(),
        timing: Timing {
            round_timeout_ms: 2_000,
            work_ms: 60_000,
            ..Timing::default()
        },
        secure: Some(dir.path().to_path_buf()),
        ..FleetOptions::default()
    };
    let fleet = within(
        "start",
        Fleet::start(vec![member("M2"), member("M1")], &opts),
    )
    .await
    .unwrap();
    let keys = fleet.keys().clone();
    job2_to_m2_with_m1(&fleet).await;
    let m1 = fleet.robot("M1").unwrap();
    let s1 = within("S1", fleet.open_session_as("S1")).await.unwrap();
    let release = Message::Release(Release {
        request_id: 0,
        agent: "M2".into(),
        token: 1,
    });
    let offer = job2_handed_over_by_m2(4_712);
    let unproven_before = m1.stats().dropped.get("unproven").copied().unwrap_or(0);
    for message in [release, Message::JobOffer(offer)] {
        let own = ask_raw(&s1, &keys.rpc("M1", "S1"), &message, Duration::from_secs(2)).await;
        assert!(own.is_empty(), "M1 answered {own:?}");
        let as_m2 = ask_raw(&s1, &keys.rpc("M1", "M2"), &message, Duration::from_secs(2)).await;
        assert!(as_m2.is_empty(), "the rules let S1 ask as M2: {as_m2:?}");
    }
    let unproven = m1.stats().dropped.get("unproven").copied().unwrap_or(0);
    assert_eq!(unproven, unproven_before + 2, "{:?}", m1.stats());
    assert_eq!(m1.team_of().as_deref(), Some("M2"), "{:?}", m1.stats());
    let _ = s1.close().await;
    within("stop", fleet.stop()).await;
}

// ---- the shipped topologies beyond one process: zenohd, multicast scouting ----

/// A `zenohd` of the fleet in `dir`, as router `name`'s configuration from `capmesh certs`
/// (`certs::zenoh_config`) with `id`, listening on `listen` and dialling `connect`; killed
/// when dropped.
struct Zenohd(std::process::Child);

impl Zenohd {
    fn start(
        zenohd: &str,
        fleet: &FleetDir,
        id: &str,
        listen: &str,
        connect: &[String],
        dir: &std::path::Path,
    ) -> Zenohd {
        let router = capmesh_orchestrator::local_fleet::ROUTER;
        let member = capmesh_mesh::secure::Member::new(router, capmesh_mesh::secure::Role::Router);
        let mut config = certs::zenoh_config(
            &member,
            &fleet.credentials(router),
            fleet.acl(),
            &[listen.to_string()],
            connect,
            SecureLink::Quic,
        );
        config["id"] = id.into();
        let file = dir.join(format!("zenohd-{id}.json5"));
        std::fs::write(&file, config.to_string()).unwrap();
        let child = std::process::Command::new(zenohd)
            .arg("--config")
            .arg(&file)
            .env("RUST_LOG", "warn")
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {zenohd}: {e}"));
        Zenohd(child)
    }
}

impl Drop for Zenohd {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Waits until `listener` hears `speaker`'s puts on M1's status key (the mesh between them
/// is up).
async fn hears(listener: &zenoh::Session, speaker: &zenoh::Session, keys: &Keys) {
    let sub = within("subscribe", async {
        listener.declare_subscriber(keys.telemetry("M1")).await
    })
    .await
    .unwrap();
    within("the mesh links up", async {
        loop {
            let _ = speaker.put(keys.telemetry("M1"), b"real".to_vec()).await;
            tokio::time::sleep(Duration::from_millis(200)).await;
            if let Ok(Some(_)) = sub.try_recv() {
                return;
            }
        }
    })
    .await
}

/// The lab's router, `zenohd` 1.10.2 built with the patch (`deploy/zenohd.sh`; CI passes it
/// in `CAPMESH_ZENOHD`), against the attack: routers R1 and R2, R1 dialling R2, robot M1 and
/// a viewer clients of R1, another viewer a client of R2. A session with S1's certificate
/// that claims R2's zenoh id, one that claims M1's, and S1 as itself link to R1 and publish
/// on M1's status key: the viewer on R1 hears none of it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs zenohd: CAPMESH_ZENOHD=$(deploy/zenohd.sh --debug) cargo test --test identity -- --ignored lab_identity"]
async fn lab_identity_zenohd_refuses_links_that_claim_another_members_id() {
    let zenohd = std::env::var("CAPMESH_ZENOHD")
        .expect("CAPMESH_ZENOHD: the patched zenohd (deploy/zenohd.sh)");
    let ids = ["M1", "S1"].map(String::from);
    let dir = certs::temporary("identity-zenohd", &ids).unwrap();
    let fleet = FleetDir::open(dir.path()).unwrap();
    let keys = Keys::new("identity-zenohd").unwrap();
    let (at_r1, at_r2) = (quic_endpoint(), quic_endpoint());
    let r2_id = "a2a2a2a2a2a2a2a2a2a2a2a2a2a2a2a2";
    let _r2 = Zenohd::start(&zenohd, &fleet, r2_id, &at_r2, &[], dir.path());
    let _r1 = Zenohd::start(
        &zenohd,
        &fleet,
        "a1a1a1a1a1a1a1a1a1a1a1a1a1a1a1a1",
        &at_r1,
        std::slice::from_ref(&at_r2),
        dir.path(),
    );
    let client = |name: &'static str, at: String| {
        let fleet = fleet.clone();
        async move {
            within("a client of zenohd", async {
                loop {
                    match try_session(&fleet, name, "client", &[], std::slice::from_ref(&at), None)
                        .await
                    {
                        Ok(s) => return s,
                        Err(_) => tokio::time::sleep(Duration::from_millis(300)).await,
                    }
                }
            })
            .await
        }
    };
    let m1 = client("M1", at_r1.clone()).await;
    let on_r1 = client("viewer", at_r1.clone()).await;
    let on_r2 = client("viewer", at_r2.clone()).await;
    hears(&on_r2, &m1, &keys).await;

    let as_router = try_session(
        &fleet,
        "S1",
        "router",
        &[],
        std::slice::from_ref(&at_r1),
        Some(r2_id.to_string()),
    )
    .await
    .unwrap();
    let heard = status_heard(&on_r1, Some(&m1), &as_router, &keys, "M1").await;
    assert!(heard.iter().any(|h| h == b"real"), "M1's own status");
    assert!(
        !heard.iter().any(|h| h == b"forged"),
        "zenohd took S1's certificate as router R2"
    );
    let _ = as_router.close().await;
    a_client_claiming_is_not_heard(&fleet, &at_r1, m1.zid(), &on_r1, &m1, &keys).await;
    // S1 as itself, publishing on M1's key: zenohd's rules drop it.
    let s1 = client("S1", at_r1.clone()).await;
    let heard = status_heard(&on_r1, Some(&m1), &s1, &keys, "M1").await;
    assert!(
        !heard.iter().any(|h| h == b"forged"),
        "zenohd let S1 publish as M1"
    );
    let _ = s1.close().await;
    for s in [m1, on_r1, on_r2] {
        let _ = s.close().await;
    }
}

/// A network namespace of this test's own with multicast on its loopback (for zenoh's
/// scouting), deleted when dropped.
struct Namespace(String);

impl Namespace {
    fn new() -> Namespace {
        let name = format!("capmesh-id-{}", std::process::id());
        let ip = |args: &[&str]| {
            let ok = std::process::Command::new("ip")
                .args(args)
                .status()
                .is_ok_and(|s| s.success());
            assert!(ok, "ip {}", args.join(" "));
        };
        ip(&["netns", "add", &name]);
        let ns = Namespace(name);
        ip(&["-n", &ns.0, "link", "set", "lo", "up"]);
        ip(&["-n", &ns.0, "link", "set", "lo", "multicast", "on"]);
        ip(&["-n", &ns.0, "route", "add", "224.0.0.0/4", "dev", "lo"]);
        ns
    }
}

impl Drop for Namespace {
    fn drop(&mut self) {
        let _ = std::process::Command::new("ip")
            .args(["netns", "del", &self.0])
            .status();
    }
}

/// Peers that find each other by multicast scouting (`--multicast`, the Wi-Fi deployment
/// where multicast gets through), in a network namespace of the test's own: the attack both
/// ways ([`multicast_scouted_peers_refuse_links_that_claim_a_peers_id`], run inside it by
/// this test binary). Needs root and iproute2.
#[test]
#[ignore = "needs root and iproute2: cargo test --test identity -- --ignored lab_identity"]
fn lab_identity_multicast_scouted_peers_refuse_forged_links() {
    let ns = Namespace::new();
    let exe = std::env::current_exe().unwrap();
    let mut child = std::process::Command::new("ip")
        .args(["netns", "exec", &ns.0])
        .arg(&exe)
        .args([
            "--ignored",
            "--exact",
            "multicast_scouted_peers_refuse_links_that_claim_a_peers_id",
            "--nocapture",
        ])
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            panic!("the test inside the namespace ran past 120 s");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(status.success(), "the test inside the namespace: {status}");
}

/// Inside a namespace (see the test above): M1 and S2 find each other by multicast
/// scouting on loopback and link; a session with S1's certificate claims M1's id, another
/// S2's, a third is S1 as itself, all scouting too. Neither peer takes the forger's status
/// as the other's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "run by lab_identity_multicast_scouted_peers_refuse_forged_links, in a namespace"]
async fn multicast_scouted_peers_refuse_links_that_claim_a_peers_id() {
    let ids = ["M1", "S1", "S2"].map(String::from);
    let dir = certs::temporary("identity-scouted", &ids).unwrap();
    let fleet = FleetDir::open(dir.path()).unwrap();
    let keys = Keys::new("identity-scouted").unwrap();
    let scouting = |config: &mut zenoh::Config| {
        for (key, json) in [
            ("scouting/multicast/enabled", "true"),
            ("scouting/multicast/interface", "\"lo\""),
        ] {
            config.insert_json5(key, json).unwrap();
        }
    };
    let open = |name: &'static str, zid: Option<String>| {
        let fleet = fleet.clone();
        async move {
            let mut config = zenoh::Config::default();
            config.insert_json5("mode", "\"peer\"").unwrap();
            config
                .insert_json5("listen/endpoints", &json_list(&[quic_endpoint()]))
                .unwrap();
            scouting(&mut config);
            if let Some(zid) = zid {
                config.insert_json5("id", &format!("{zid:?}")).unwrap();
            }
            fleet.apply(&mut config, name, SecureLink::Quic).unwrap();
            within(name, async { zenoh::open(config).await })
                .await
                .unwrap()
        }
    };
    let m1 = open("M1", None).await;
    let s2 = open("S2", None).await;
    linked(&s2, m1.zid()).await;
    let as_m1 = open("S1", Some(m1.zid().to_string())).await;
    let heard = status_heard(&s2, Some(&m1), &as_m1, &keys, "M1").await;
    assert!(heard.iter().any(|h| h == b"real"), "M1's own status");
    assert!(
        !heard.iter().any(|h| h == b"forged"),
        "S2 took S1's certificate as M1"
    );
    let _ = as_m1.close().await;
    // S1 as itself, publishing on M1's key: S2's rules drop it.
    let s1 = open("S1", None).await;
    let heard = status_heard(&s2, Some(&m1), &s1, &keys, "M1").await;
    assert!(
        !heard.iter().any(|h| h == b"forged"),
        "S2 let S1 publish as M1"
    );
    let _ = s1.close().await;
    // The other way round: whichever of the two dialled, one of these is the dialler.
    let as_s2 = open("S1", Some(s2.zid().to_string())).await;
    let heard = status_heard(&m1, Some(&s2), &as_s2, &keys, "S2").await;
    assert!(heard.iter().any(|h| h == b"real"), "S2's own status");
    assert!(
        !heard.iter().any(|h| h == b"forged"),
        "M1 took S1's certificate as S2"
    );
    for s in [as_s2, s2, m1] {
        let _ = s.close().await;
    }
}
