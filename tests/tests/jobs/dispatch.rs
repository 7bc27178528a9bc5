//! Jobs through the dispatcher (`capmesh dispatch`'s service, in this process, on the
//! simulation's mesh, with a store in a temporary directory): a submitted job ends done; a
//! job offered while its robot is busy is re-queued and then done; a cancelled job; the
//! dispatcher dropped mid-job and started again on the same store follows that job to done
//! without offering it again; one that was down while its job's final record came learns
//! it by asking the robot. And the robots' side of it: an offer id a robot already holds is
//! not started again, and the robot says what became of an offer.

use super::*;
use capmesh_client::{Client, FollowOptions};
use capmesh_dispatch::{JobState, RetryPolicy, Store};
use capmesh_orchestrator::cmd::dispatch::{serve, Options, Stats};
use capmesh_orchestrator::placement::Layout;
use capmesh_protocol::messages::dispatcher_to_operator::{JobDetail, JobSummary, Reply};
use capmesh_protocol::messages::operator_to_dispatcher::{Request, Submit};
use capmesh_protocol::messages::robot_to_observer::Fate;
use capmesh_protocol::messages::to_robot::{JobOffer, Site};
use capmesh_world::sites::SiteRules;
use std::path::PathBuf;

/// The operator's name on the dispatcher's keys (on a secure fleet, its certificate's).
pub(super) const OPERATOR: &str = capmesh_orchestrator::local_fleet::OPERATOR;

/// The dispatcher's name (on a secure fleet, its certificate's).
pub(super) const DISPATCHER: &str = capmesh_orchestrator::local_fleet::DISPATCHER;

/// A dispatcher that offers only to `robots`, quick to retry.
pub(super) fn options(robots: &[&str]) -> Options {
    Options {
        id: DISPATCHER.into(),
        policy: RetryPolicy {
            base_ms: 300,
            cap_ms: 2_000,
            max_attempts: 40,
        },
        offer_timeout: Duration::from_secs(20),
        follow: FollowOptions {
            job_timeout: Duration::from_secs(150),
            ..FollowOptions::default()
        },
        robots: Some(robots.iter().map(|r| r.to_string()).collect()),
        resume_grace: Duration::from_secs(10),
        ask_timeout: Duration::from_secs(10),
        poll: Duration::from_millis(200),
    }
}

/// What the dispatcher's service returns.
type Served = Result<Stats, Box<dyn std::error::Error + Send + Sync>>;

/// A running dispatcher: its task and how to stop it.
pub(super) struct Running {
    task: tokio::task::JoinHandle<Served>,
    stop: tokio::sync::oneshot::Sender<()>,
    client: Client,
}

/// Starts the dispatcher on a session of its own on `sim`'s mesh (as [`DISPATCHER`] on a
/// secure fleet), over the store at `path`.
pub(super) async fn start(sim: &Simulation, path: &Path, opts: Options) -> Running {
    let session = within(
        "dispatcher session",
        sim.fleet().open_session_as(DISPATCHER),
    )
    .await
    .unwrap();
    let client = within(
        "dispatcher client",
        Client::new(session, sim.fleet().keys().clone()),
    )
    .await
    .unwrap();
    let store = Store::open(path).unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let serving = serve(client.clone(), store, opts, async move {
        let _ = stopped.await;
    });
    let task = tokio::spawn(async move { serving.await.map_err(Into::into) });
    Running { task, stop, client }
}

impl Running {
    /// Stops it as a signal does, and what it did.
    pub(super) async fn stop(self) -> Stats {
        let _ = self.stop.send(());
        let stats = within("dispatcher stops", self.task)
            .await
            .unwrap()
            .unwrap();
        self.client.close(Duration::from_secs(2)).await;
        stats
    }

    /// Drops it mid-work, as a crash would (its task aborted: nothing more is stored).
    async fn kill(self) {
        self.task.abort();
        assert!(self.task.await.unwrap_err().is_cancelled());
        self.client.close(Duration::from_secs(2)).await;
    }
}

/// Asks the dispatcher as the operator does.
pub(super) async fn ask(sim: &Simulation, request: Request) -> Reply {
    within(
        "the dispatcher answers",
        sim.fleet().operator().ask_dispatcher(
            DISPATCHER,
            OPERATOR,
            &request,
            Duration::from_secs(20),
        ),
    )
    .await
    .unwrap()
}

/// `job`'s site laid out in the world near `near` (the `n`-th site of this test).
fn lay_site(sim: &Simulation, s: &Scenario, job: &str, near: &str, n: u64) -> Option<Site> {
    let spec = s.job(job).unwrap();
    let at = sim
        .world()
        .with_world(|w| w.body(near))
        .map(|b| [b.pose[0], b.pose[1]]);
    let rules = SiteRules {
        floor_side_units: floor_side_units(s.robots.len(), &Layout::default()),
        seed: 1,
        from_agent_units: Some(4.0),
    };
    let (table, place) = rules.draw(100 + n, at);
    spec.task.as_ref().map(|task| {
        sim.world()
            .add_site(&format!("{job}#d{n}"), task, table, place)
    })
}

/// Submits `job` with a site laid out near `near` (the `n`-th site of this test).
pub(super) async fn submit(
    sim: &Simulation,
    s: &Scenario,
    job: &str,
    near: &str,
    n: u64,
) -> JobSummary {
    let spec = s.job(job).unwrap().clone();
    let site = lay_site(sim, s, job, near, n);
    let request = Request::Submit(Box::new(Submit {
        job: spec,
        method: Method::Passive,
        site,
        priority: 0,
        deadline_in_ms: None,
    }));
    match ask(sim, request).await {
        Reply::Job(j) => {
            assert_eq!(j.state, "queued");
            j
        }
        other => panic!("submit: {other:?}"),
    }
}

async fn show(sim: &Simulation, job: i64) -> JobDetail {
    match ask(sim, Request::Show { job }).await {
        Reply::Detail(d) => d,
        other => panic!("show {job}: {other:?}"),
    }
}

/// Waits until `job` is in one of `states` (asked every 200 ms) and returns it.
pub(super) async fn until(sim: &Simulation, job: i64, states: &[&str]) -> JobDetail {
    within(&format!("job {job} in {states:?}"), async {
        loop {
            let d = show(sim, job).await;
            if states.contains(&d.summary.state.as_str()) {
                return d;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    })
    .await
}

pub(super) fn store_path(dir: &tempfile::TempDir) -> PathBuf {
    dir.path().join("dispatch.sqlite")
}

/// The transitions of a job done with its first offer.
const DONE_AT_FIRST_OFFER: [&str; 4] = [
    "- -> queued",
    "queued -> offered",
    "offered -> running",
    "running -> done",
];

/// A dispatcher over a store in a fresh directory gets `job2` for S2 on `sim` and is
/// dropped (as a crash drops it) once the job runs: the directory, the job and its offer id.
async fn killed_while_its_job_runs(
    sim: &Simulation,
    s: &Scenario,
) -> (tempfile::TempDir, i64, u64) {
    let dir = tempfile::tempdir().unwrap();
    let first = start(sim, &store_path(&dir), options(&["S2"])).await;
    let job = submit(sim, s, "job2", "S2", 1).await;
    let running = until(sim, job.job, &["running", "done", "failed"]).await;
    assert_eq!(running.summary.state, "running", "{running:#?}");
    let offer_id = running.offers[0].offer_id;
    first.kill().await;
    (dir, job.job, offer_id)
}

/// The transitions of a job, `from -> to`.
pub(super) fn path(d: &JobDetail) -> Vec<String> {
    d.history
        .iter()
        .map(|h| format!("{} -> {}", h.from.as_deref().unwrap_or("-"), h.to))
        .collect()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_job_submitted_through_the_dispatcher_ends_done() {
    let (s, sim) = paper_sim("dispatch-done").await;
    let dir = tempfile::tempdir().unwrap();
    let dispatcher = start(&sim, &store_path(&dir), options(&["S2"])).await;
    let job = submit(&sim, &s, "job2", "S2", 1).await;
    let d = until(&sim, job.job, &["done", "failed", "cancelled"]).await;
    assert_eq!(d.summary.state, "done", "{d:#?}");
    assert_eq!(path(&d), DONE_AT_FIRST_OFFER, "{d:#?}");
    assert_eq!(d.offers.len(), 1, "{d:#?}");
    assert_eq!(d.offers[0].robot, "S2");
    assert!(d.offers[0].ended_ms.is_some());
    // The list holds it, done.
    match ask(&sim, Request::List).await {
        Reply::Jobs(jobs) => assert_eq!(
            jobs.iter()
                .map(|j| (j.job, j.state.as_str()))
                .collect::<Vec<_>>(),
            [(job.job, "done")]
        ),
        other => panic!("list: {other:?}"),
    }
    let stats = dispatcher.stop().await;
    assert_eq!((stats.offers, stats.resumed), (1, 0));
    // What the operator saw is what is on disk.
    let store = Store::open(store_path(&dir)).unwrap();
    assert_eq!(store.job(job.job).unwrap().state, JobState::Done);
    sim.stop().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_job_offered_while_its_robot_is_busy_is_requeued_then_done() {
    let (s, sim, decisions) = slow_sim_watching("dispatch-busy", "S2").await;
    // S2 takes a job of its own (offered directly, not through the dispatcher) ...
    let spec = s.job("job2").unwrap();
    let direct = sim.run_job(first_run(spec, "S2", Method::Passive));
    let beside = async {
        within("S2 committed", async {
            loop {
                let sample = decisions.recv_async().await.unwrap();
                if let Ok(capmesh_protocol::Message::JobRecord(r)) =
                    capmesh_protocol::wire::decode(&sample.payload().to_bytes())
                {
                    if r.status == JobStatus::Committed {
                        break;
                    }
                }
            }
        })
        .await;
        // ... and, while it works, the dispatcher (which may offer only to S2) gets a job.
        let dir = tempfile::tempdir().unwrap();
        let dispatcher = start(&sim, &store_path(&dir), options(&["S2"])).await;
        let job = submit(&sim, &s, "job2", "S2", 1).await;
        let d = until(&sim, job.job, &["done", "failed", "cancelled"]).await;
        dispatcher.stop().await;
        d
    };
    let (first, d) = within("both jobs", async { tokio::join!(direct, beside) }).await;
    assert_eq!(first.unwrap().status, JobStatus::Done);
    assert_eq!(d.summary.state, "done", "{d:#?}");
    let requeued: Vec<&str> = d
        .history
        .iter()
        .filter(|h| h.from.as_deref() == Some("offered") && h.to == "queued")
        .map(|h| h.reason.as_str())
        .collect();
    assert!(
        !requeued.is_empty(),
        "offered to a busy S2, it was re-queued: {d:#?}"
    );
    assert!(d.offers.len() >= 2, "{d:#?}");
    assert!(
        d.offers.windows(2).all(|w| w[0].offer_id < w[1].offer_id),
        "each attempt a new offer id: {d:#?}"
    );
    assert_eq!(d.summary.attempts as usize, d.offers.len());
    sim.stop().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_cancelled_job_is_never_offered() {
    let (s, sim) = paper_sim("dispatch-cancel").await;
    let dir = tempfile::tempdir().unwrap();
    // A robot that is not on the mesh: the job waits in the queue.
    let dispatcher = start(&sim, &store_path(&dir), options(&["Z9"])).await;
    let job = submit(&sim, &s, "job2", "S2", 1).await;
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert_eq!(show(&sim, job.job).await.summary.state, "queued");
    let cancel = Request::Cancel {
        job: job.job,
        reason: "not needed".into(),
    };
    match ask(&sim, cancel.clone()).await {
        Reply::Job(j) => assert_eq!(j.state, "cancelled"),
        other => panic!("cancel: {other:?}"),
    }
    // Once ended, a job cannot be cancelled again; an unknown job is refused too.
    assert!(matches!(ask(&sim, cancel).await, Reply::Refused(_)));
    assert!(matches!(
        ask(&sim, Request::Show { job: 999 }).await,
        Reply::Refused(_)
    ));
    let d = show(&sim, job.job).await;
    assert_eq!(path(&d), ["- -> queued", "queued -> cancelled"], "{d:#?}");
    assert!(d.offers.is_empty());
    assert_eq!(d.history[1].reason, "cancelled: not needed");
    assert_eq!(dispatcher.stop().await.offers, 0);
    sim.stop().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_dispatcher_dropped_mid_job_and_restarted_continues_it_without_offering_again() {
    let (s, sim, _decisions) = slow_sim_watching("dispatch-restart", "S2").await;
    // Dropped as a crash drops it; then started again on the same file.
    let (dir, job, _) = killed_while_its_job_runs(&sim, &s).await;
    let second = start(&sim, &store_path(&dir), options(&["S2"])).await;
    let d = until(&sim, job, &["done", "failed", "cancelled"]).await;
    let stats = second.stop().await;
    assert_eq!(d.summary.state, "done", "{d:#?}");
    assert_eq!(stats.resumed, 1, "the job in flight was re-attached to");
    assert_eq!(stats.offers, 0, "and not offered again");
    assert_eq!(d.offers.len(), 1, "one offer in all: {d:#?}");
    assert_eq!(path(&d), DONE_AT_FIRST_OFFER, "{d:#?}");
    sim.stop().await;
}

/// The next record of offer `offer_id` on `decisions` that is not `committed`: its final one.
async fn final_record_of(decisions: &Decisions, offer_id: u64) -> JobRecord {
    within(&format!("the final record of offer {offer_id}"), async {
        loop {
            let sample = decisions.recv_async().await.unwrap();
            if let Ok(capmesh_protocol::Message::JobRecord(r)) =
                capmesh_protocol::wire::decode(&sample.payload().to_bytes())
            {
                if r.offer_id == offer_id && r.status != JobStatus::Committed {
                    return r;
                }
            }
        }
    })
    .await
}

/// What `agent` says became of offer `offer_id` of `job`.
async fn fate(sim: &Simulation, agent: &str, offer_id: u64, job: &str) -> Fate {
    within(
        "the robot says what became of the offer",
        sim.fleet()
            .operator()
            .what_became_of(agent, offer_id, job, Duration::from_secs(20)),
    )
    .await
    .unwrap()
    .fate
}

#[tokio::test(flavor = "multi_thread")]
async fn a_robot_offered_the_same_offer_id_twice_runs_the_job_once() {
    let (s, sim, decisions) = slow_sim_watching("offer-twice", "S2").await;
    let spec = s.job("job2").unwrap().clone();
    let mut offer = JobOffer::new(4242, spec, Method::Passive);
    offer.site = lay_site(&sim, &s, "job2", "S2", 1);
    assert_eq!(fate(&sim, "S2", 4242, "job2").await, Fate::NeverSeen);
    let offer_to_s2 = || {
        within(
            "S2 answers the offer",
            sim.fleet().offer_exactly("S2", &offer),
        )
    };
    let first = offer_to_s2().await.unwrap();
    assert_eq!(first.status, JobStatus::Committed, "{first:#?}");
    let again_line = "offer 4242 of job2 offered again: S2 already holds it; not started again";
    // Offered again while it runs: its committed record again, not a second Phase 1 (which
    // would have answered without that line), nor "not idle" (which would re-queue it).
    let second = offer_to_s2().await.unwrap();
    assert_eq!(second.status, JobStatus::Committed, "{second:#?}");
    assert_eq!(second.history.last().map(String::as_str), Some(again_line));
    assert_eq!(
        (second.helpers, second.mode),
        (first.helpers.clone(), first.mode)
    );
    match fate(&sim, "S2", 4242, "job2").await {
        Fate::Running(Some(r)) => assert_eq!(r.status, JobStatus::Committed),
        other => panic!("running: {other:?}"),
    }
    let done = final_record_of(&decisions, 4242).await;
    assert_eq!(done.status, JobStatus::Done, "{done:#?}");
    // Offered again once finished: its final record again; the job is not run twice.
    let third = offer_to_s2().await.unwrap();
    assert_eq!(third.status, JobStatus::Done, "{third:#?}");
    assert_eq!(third.history.last().map(String::as_str), Some(again_line));
    assert_eq!(
        (third.actions, third.completion_s),
        (done.actions, done.completion_s)
    );
    assert_eq!(
        fate(&sim, "S2", 4242, "job2").await,
        Fate::Finished(Box::new(done))
    );
    // Another job under the same id is another offer; a question that is not one is refused.
    assert_eq!(fate(&sim, "S2", 4242, "job3").await, Fate::NeverSeen);
    assert!(matches!(
        fate(&sim, "S2", 4242, "").await,
        Fate::Refused(why) if why.contains("must not be empty")
    ));
    sim.stop().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_dispatcher_down_while_its_job_ended_learns_the_outcome_by_asking() {
    let (s, sim, decisions) = slow_sim_watching("dispatch-asks", "S2").await;
    let (dir, job, offer_id) = killed_while_its_job_runs(&sim, &s).await;
    // The job ends while no dispatcher listens.
    let done = final_record_of(&decisions, offer_id).await;
    assert_eq!(done.status, JobStatus::Done, "{done:#?}");
    let second = start(&sim, &store_path(&dir), options(&["S2"])).await;
    let d = until(&sim, job, &["done", "failed", "cancelled"]).await;
    let stats = second.stop().await;
    // Done with its one offer: learned from S2 (waiting for a record that already came
    // would have run into the job timeout and re-queued it, a second offer).
    assert_eq!(d.summary.state, "done", "{d:#?}");
    assert_eq!((stats.resumed, stats.offers), (1, 0));
    assert_eq!(d.offers.len(), 1, "one offer in all: {d:#?}");
    assert_eq!(path(&d), DONE_AT_FIRST_OFFER, "{d:#?}");
    // S2 ran it once: it still holds that one run's final record.
    assert_eq!(
        fate(&sim, "S2", offer_id, "job2").await,
        Fate::Finished(Box::new(done))
    );
    sim.stop().await;
}
