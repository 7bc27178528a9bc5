//! # capmesh-tests
//!
//! End-to-end tests of capmesh, in `tests/tests/`: the paper's reference cases through the
//! library (`paper_cases`), many agents on one mesh (`mesh`), Jobs 1-5 run to done over the
//! mesh with the viewer bridge recording (`jobs`), and who may speak for whom (`identity`:
//! zenoh links that claim another member's id, requests in another robot's name). Each file
//! or folder there is one test binary (each links zenoh and rerun); `mesh/` and `jobs/` hold
//! their tests by feature in modules. This library holds what those tests share: fleet
//! members and fleets (one member builder, the two-scope fleet of the hop tests, copies of the
//! paper's fleet), forged messages (asks, acceptances, records; a job offer is
//! `JobOffer::new`), raw gets and deadlines.

use capmesh_agent::robot::Scopes;
use capmesh_agent::spec::{load_scenario, Scenario};
use capmesh_orchestrator::local_fleet::{Fleet, Member};
use capmesh_protocol::messages::agent_to_neighbour::{Accept, Ask, Routed};
use capmesh_protocol::messages::neighbour_to_agent::{Answer, Response};
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::RobotSpec;
use capmesh_protocol::{wire, Message, Method};
use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

/// Awaits `f`, or panics naming `what` after `deadline`: no test can hang.
pub async fn within<T>(deadline: Duration, what: &str, f: impl Future<Output = T>) -> T {
    match tokio::time::timeout(deadline, f).await {
        Ok(v) => v,
        Err(_) => panic!("{what}: no answer within {deadline:?}"),
    }
}

/// [`within`] a minute, with the robots' logs shown where `RUST_LOG` asks for them
/// (`RUST_LOG=capmesh_agent=debug cargo test ...`).
pub async fn within_a_minute<T>(what: &str, f: impl Future<Output = T>) -> T {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_test_writer()
        .try_init();
    within(Duration::from_secs(60), what, f).await
}

/// A fleet member of `spec` that asks on the scopes `ask` and answers on its own scope
/// `own`, at the origin.
pub fn member(spec: &RobotSpec, ask: &[&str], own: &str) -> Member {
    Member {
        spec: spec.clone(),
        scopes: Scopes {
            ask: ask.iter().map(|s| s.to_string()).collect(),
            own: own.to_string(),
        },
        pose: [0.0, 0.0, 0.0],
    }
}

/// The paper's robots `[agent, relay, far]` on three scopes, the fleet of the tests of favors
/// that travel two hops: `agent` is on `a` and asks `a` and the relay's `r`; `relay` is on
/// `r` and asks `r` and `b`; `far` is on `b` and asks `b` and `r`. So the agent and the relay
/// hear each other, the relay and `far` too, and `far` is out of the agent's range (a favor
/// reaches it only through the relay).
pub fn two_scope_members([agent, relay, far]: [&str; 3]) -> Vec<Member> {
    let s = paper();
    vec![
        member(s.robot(agent).unwrap(), &["a", "r"], "a"),
        member(s.robot(relay).unwrap(), &["r", "b"], "r"),
        member(s.robot(far).unwrap(), &["b", "r"], "b"),
    ]
}

/// `copies` copies of the paper's fleet (ids `<id>-<copy>`: `M1-0`, `M1-1`, ...), every robot
/// asking and listening on scope `all`: all in range of each other.
pub fn paper_fleet_copies(copies: usize) -> Vec<Member> {
    let s = paper();
    let mut members = Vec::new();
    for copy in 0..copies {
        for r in &s.robots {
            let mut spec = r.clone();
            spec.id = format!("{}-{copy}", r.id);
            members.push(member(&spec, &["all"], "all"));
        }
    }
    members
}

/// Offers the paper's job2 (Method 1) to M2 on `fleet` and checks that M2 partners with M1;
/// the record.
pub async fn job2_to_m2_with_m1(fleet: &Fleet) -> JobRecord {
    let job = paper().job("job2").unwrap().clone();
    let record = within_a_minute("job2", fleet.offer(&job, "M2", Method::Passive))
        .await
        .unwrap();
    assert_eq!(record.helpers, vec!["M1".to_string()], "{record:?}");
    record
}

/// The paper's scenario (`orchestrator/scenarios/paper.toml`).
pub fn paper() -> Scenario {
    load_scenario(&workspace_file("orchestrator/scenarios/paper.toml")).unwrap()
}

/// A file of the workspace, from its path relative to the workspace root.
pub fn workspace_file(relative: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(relative)
}

/// Every reply to `message` asked on `key` from `session` (to every queryable, nothing
/// consolidated), decoded (what does not decode is left out), within `timeout`.
pub async fn ask_raw(
    session: &zenoh::Session,
    key: &str,
    message: &Message,
    timeout: Duration,
) -> Vec<Message> {
    let deadline = timeout + Duration::from_secs(10);
    let replies = within(deadline, "a raw get", async {
        session
            .get(key)
            .payload(wire::encode(message).unwrap())
            .target(zenoh::query::QueryTarget::All)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(timeout)
            .await
    })
    .await
    .unwrap();
    let mut out = Vec::new();
    while let Ok(r) = within(deadline, "a raw get's replies", replies.recv_async()).await {
        if let Ok(sample) = r.result() {
            if let Ok(m) = wire::decode(&sample.payload().to_bytes()) {
                out.push(m);
            }
        }
    }
    out
}

/// A favor request for job2 from `agent` (which need not exist), claiming `budget_ms`.
pub fn forged_ask(agent: &str, request_id: u64, budget_ms: u32, hops: u8) -> Message {
    let s = paper();
    let mut spec = s.robot("M2").unwrap().clone();
    spec.id = agent.to_string();
    let request = capmesh_core::passive::PassiveAgent::new(&spec, s.job("job2").unwrap())
        .favor_request(request_id);
    Message::Ask(Routed {
        ask: Ask::Favor(request),
        hops_left: hops,
        budget_ms,
        path: vec![agent.into()],
        asked: vec!["all".into()],
    })
}

/// The grants (with their hold tokens) among `replies`.
pub fn grants(replies: &[Message]) -> Vec<(String, u64)> {
    replies
        .iter()
        .filter_map(|m| match m {
            Message::Answer(Response {
                answer: Answer::Grant(g),
                token,
            }) => Some((g.helper.id.clone(), *token)),
            _ => None,
        })
        .collect()
}

/// A forged `committed` record of offer `offer_id` of `job` by `agent`, as if `agent` had
/// decided it: no mode, no team, no time, `why` "forged".
pub fn forged_record(offer_id: u64, job: &str, agent: &str, method: Method) -> JobRecord {
    JobRecord {
        offer_id,
        job: job.into(),
        agent: agent.into(),
        method,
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
    }
}

/// An acceptance of `agent`'s round `request_id` under `token`, for job2 (a partnership).
pub fn forged_accept(agent: &str, request_id: u64, token: u64) -> Message {
    let job = paper().job("job2").unwrap().clone();
    Message::Accept(Accept {
        request_id,
        agent: agent.into(),
        token,
        offer: JobOffer::new(1, job, Method::Passive),
        mode: capmesh_protocol::WorkingMode::Partnership,
        stack: Vec::new(),
        executes: false,
    })
}
