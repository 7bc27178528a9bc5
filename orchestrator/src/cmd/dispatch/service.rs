//! The dispatcher's loop ([`serve`]): re-attach to the jobs in flight, then offer queued
//! jobs to robots, follow each to its final record, and answer operators. Where it does not
//! know what became of an offer (re-attaching after a restart; an offer that got no answer
//! in time) it asks the robot ([`Client::what_became_of`]) and does what
//! [`schedule::after_asking`] says.

use super::answer;
use anyhow::{anyhow, Context, Result};
use capmesh_client::{AnyLiveRobot, Client, ClientError, FollowOptions};
use capmesh_dispatch::{
    now_ms, schedule, DispatchError, Disposition, Job, JobState, Learned, Next, RetryPolicy, Store,
};
use capmesh_protocol::graph::ObjectKind;
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus, RobotState};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::Message;
use std::collections::{BTreeMap, BTreeSet};
use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{watch, Notify};
use tokio::task::JoinSet;

/// How the dispatcher offers and follows.
#[derive(Debug, Clone)]
pub struct Options {
    /// The dispatcher's id: its keys are `.../dispatch/<id>/*/*`.
    pub id: String,
    /// Back-off and attempt limit of re-queued jobs.
    pub policy: RetryPolicy,
    /// How long one offer may take to be answered (its Phase 1 outcome).
    pub offer_timeout: Duration,
    /// How a committed job is followed (take-over grace, re-offers within one attempt, the
    /// longest a job may take).
    pub follow: FollowOptions,
    /// Offer only to these robots (`None`: any robot on the mesh).
    pub robots: Option<BTreeSet<String>>,
    /// How long a robot of a resumed job may take to appear after a restart before it is
    /// taken for lost.
    pub resume_grace: Duration,
    /// How long a robot may take to answer what became of an offer (asked after a restart
    /// and when an offer got no answer in time); one that does not is dealt with as before
    /// robots could be asked.
    pub ask_timeout: Duration,
    /// The longest the loop sleeps before it looks at the queue again (robots may have
    /// joined).
    pub poll: Duration,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            id: crate::local_fleet::DISPATCHER.to_string(),
            policy: RetryPolicy::default(),
            offer_timeout: Duration::from_secs(30),
            follow: FollowOptions::default(),
            robots: None,
            resume_grace: Duration::from_secs(5),
            ask_timeout: Duration::from_secs(5),
            poll: Duration::from_secs(1),
        }
    }
}

/// What a run of the dispatcher did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Stats {
    /// Jobs it re-attached to after the restart.
    pub resumed: usize,
    /// Offers it made.
    pub offers: usize,
    /// Operators' requests answered.
    pub requests: usize,
}

/// The store, shared by the loop, the followers and the answering task (one connection;
/// every call is short).
pub(super) type Shared = Arc<Mutex<Store>>;

/// Runs `store`'s queue on `client`'s mesh until `shutdown` resolves (see the module
/// documentation of [`super`]). Jobs in flight at shutdown stay `offered` or `running` in
/// the store, for the next run to re-attach to. Dropping the future (or aborting its task)
/// stops everything at once, as a crash would: what is on disk is what the next run sees.
pub async fn serve(
    client: Client,
    store: Store,
    opts: Options,
    shutdown: impl Future<Output = ()>,
) -> Result<Stats> {
    let store: Shared = Arc::new(Mutex::new(store));
    let wake = Arc::new(Notify::new());
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut tasks = JoinSet::new();
    let mut answering = JoinSet::new();
    let mut stats = Stats::default();

    let queryable = client
        .session()
        .declare_queryable(client.keys().dispatcher(&opts.id))
        .await
        .map_err(|e| {
            anyhow!(
                "dispatcher queryable: {}",
                capmesh_mesh::tidy(&e.to_string())
            )
        })?;
    let answered = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    {
        let store = store.clone();
        let wake = wake.clone();
        let keys = client.keys().clone();
        let answered = answered.clone();
        answering.spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                answer::one(&store, &keys, &query, &wake).await;
                answered.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        });
    }

    let follower = || Follower {
        client: client.clone(),
        store: store.clone(),
        opts: opts.clone(),
        wake: wake.clone(),
        stop: stop_rx.clone(),
    };
    // Re-attach first: a job in flight is followed, never offered again.
    let resumes = lock(&store)?.resume().context("the jobs in flight")?;
    stats.resumed = resumes.len();
    for r in resumes {
        let job = lock(&store)?.job(r.job)?;
        let follower = follower();
        tasks.spawn(async move { follower.resume(job, r.offer_id, r.robot).await });
    }

    tokio::pin!(shutdown);
    let result = loop {
        let step = next_step(&client, &store, &opts).await;
        let wait = match step {
            Err(e) => break Err(e),
            Ok(Step::Offered {
                job,
                offer_id,
                robot,
            }) => {
                stats.offers += 1;
                let follower = follower();
                tasks.spawn(async move { follower.offer(*job, offer_id, robot).await });
                continue;
            }
            Ok(Step::Again) => continue,
            Ok(Step::Wait(d)) => d,
        };
        tokio::select! {
            () = &mut shutdown => break Ok(()),
            () = wake.notified() => {}
            () = tokio::time::sleep(wait) => {}
            Some(done) = tasks.join_next(), if !tasks.is_empty() => {
                if let Err(e) = done {
                    if e.is_panic() {
                        tracing::error!("a dispatcher task panicked: {e}");
                    }
                }
            }
        }
    };
    answering.abort_all();
    let _ = stop_tx.send(true);
    // The followers end at once on the stop (their jobs stay in flight in the store).
    let ended = tokio::time::timeout(STOP_GRACE, async {
        while tasks.join_next().await.is_some() {}
    })
    .await;
    if ended.is_err() {
        tasks.abort_all();
    }
    stats.requests = answered.load(std::sync::atomic::Ordering::Relaxed);
    result.map(|()| stats)
}

/// How long the followers may take to stop.
const STOP_GRACE: Duration = Duration::from_secs(5);

/// What the loop does next.
enum Step {
    /// A job was offered (stored): send it.
    Offered {
        job: Box<Job>,
        offer_id: u64,
        robot: String,
    },
    /// Something changed (a job expired): look again at once.
    Again,
    /// Nothing to do now: sleep this long, or until woken.
    Wait(Duration),
}

async fn next_step(client: &Client, store: &Shared, opts: &Options) -> Result<Step> {
    let now = now_ms();
    let queued = lock(store)?.jobs_in(JobState::Queued)?;
    match schedule::next(&queued, now) {
        Next::Idle => Ok(Step::Wait(opts.poll)),
        Next::WaitUntil(at_ms) => {
            let ms = u64::try_from(at_ms.saturating_sub(now)).unwrap_or(0);
            Ok(Step::Wait(Duration::from_millis(ms).min(opts.poll)))
        }
        Next::Expire(id) => {
            lock(store)?.expire(id, now)?;
            Ok(Step::Again)
        }
        Next::Offer(id) => {
            let Some(job) = queued.into_iter().find(|j| j.id == id) else {
                return Ok(Step::Again);
            };
            let busy_here = in_flight_robots(store)?;
            let mut tried = BTreeMap::new();
            for o in lock(store)?.offers(id)? {
                *tried.entry(o.robot).or_insert(0u32) += 1;
            }
            let Some(robot) = choose(client, opts, &job, &busy_here, &tried).await else {
                return Ok(Step::Wait(opts.poll));
            };
            // Stored before it is sent: a restart re-attaches to it instead of offering again.
            let offer_id = match lock(store)?.offer(id, &robot, now_ms()) {
                Ok(offer_id) => offer_id,
                // Cancelled between the read and the offer.
                Err(DispatchError::IllegalTransition { .. }) => return Ok(Step::Again),
                Err(e) => return Err(e.into()),
            };
            let job = Box::new(lock(store)?.job(id)?);
            Ok(Step::Offered {
                job,
                offer_id,
                robot,
            })
        }
    }
}

/// The robots this dispatcher has a job in flight with.
fn in_flight_robots(store: &Shared) -> Result<BTreeSet<String>> {
    let s = lock(store)?;
    let mut out = BTreeSet::new();
    for state in [JobState::Offered, JobState::Running] {
        for j in s.jobs_in(state)? {
            if let Some(o) = j.offer {
                out.insert(o.responsible);
            }
        }
    }
    Ok(out)
}

/// The robot to offer `job` to: among the live robots (of `opts.robots`), those offered
/// this job the fewest times first (`tried`: a robot that could not lead it is not asked
/// again before the others), then those that said they are idle, then those not holding a
/// job of this dispatcher; within each, the nearest to the job's table when it has a site,
/// else by id. A busy robot may still be chosen: its refusal re-queues the job with
/// back-off.
async fn choose(
    client: &Client,
    opts: &Options,
    job: &Job,
    busy_here: &BTreeSet<String>,
    tried: &BTreeMap<String, u32>,
) -> Option<String> {
    let live: Vec<String> = client
        .live_robot_ids()
        .into_iter()
        .filter(|r| opts.robots.as_ref().is_none_or(|w| w.contains(r)))
        .collect();
    if live.is_empty() {
        return None;
    }
    let table = job.site.as_ref().and_then(|s| {
        s.objects
            .iter()
            .find(|o| o.attributes.kind == ObjectKind::Table)
            .map(|t| [t.attributes.location[0], t.attributes.location[2]])
    });
    let statuses = robot_statuses(client, &opts.id).await;
    let mut ranked: Vec<(u32, bool, bool, u64, String)> = live
        .into_iter()
        .map(|id| {
            let status = statuses.get(&id);
            let idle = status.is_some_and(|s| s.state == RobotState::Idle);
            let distance = match (table, status) {
                (Some(t), Some(s)) => {
                    let d = ((s.pose[0] - t[0]).powi(2) + (s.pose[1] - t[1]).powi(2)).sqrt();
                    // Millimetre units, to order by.
                    (d * 1000.0) as u64
                }
                _ => 0,
            };
            let tries = tried.get(&id).copied().unwrap_or(0);
            (tries, !idle, busy_here.contains(&id), distance, id)
        })
        .collect();
    ranked.sort();
    ranked.into_iter().next().map(|(_, _, _, _, id)| id)
}

/// Every robot's status, as it answers a hello now (state and pose), by id. Asked as the
/// dispatcher `me` (`robot/*/rpc/<me>`), the one rpc key a secure fleet lets it ask.
async fn robot_statuses(
    client: &Client,
    me: &str,
) -> BTreeMap<String, capmesh_protocol::messages::robot_to_observer::Status> {
    let key = client.keys().rpc("*", me);
    let mut out = BTreeMap::new();
    let Ok(mut replies) =
        capmesh_mesh::call(client.session(), &key, &Message::Hello, STATUS_TIMEOUT).await
    else {
        return out;
    };
    while let Some(reply) = replies.recv_raw().await {
        if let Ok(Message::Status(s)) = reply.message {
            out.insert(s.robot.clone(), s);
        }
    }
    out
}

/// How long the robots' statuses are waited for before an offer.
const STATUS_TIMEOUT: Duration = Duration::from_millis(500);

/// One job in flight, offered or re-attached to, followed to its final record.
struct Follower {
    client: Client,
    store: Shared,
    opts: Options,
    wake: Arc<Notify>,
    stop: watch::Receiver<bool>,
}

impl Follower {
    /// Sends the (stored) offer `offer_id` of `job` to `robot` and follows it.
    async fn offer(self, job: Job, offer_id: u64, robot: String) {
        let offer = job_offer(&job, offer_id);
        let records = match self.client.subscribe_records().await {
            Ok(r) => r,
            Err(e) => return self.lost(&job, offer_id, &format!("cannot follow: {e}")),
        };
        let answer = tokio::select! {
            a = self.client.offer(&robot, &offer, self.opts.offer_timeout) => a,
            () = stopped(self.stop.clone()) => return,
        };
        let first = match answer {
            Ok(r) => r,
            Err(e) => {
                // The offer may have reached the robot all the same: ask before re-queueing.
                let no_answer = format!("{robot} gave no answer: {e}");
                let learned = tokio::select! {
                    l = self.ask(&robot, &offer) => l,
                    () = stopped(self.stop.clone()) => return,
                };
                return match learned {
                    Learned::Final(r) => {
                        self.record(&job, &r);
                    }
                    Learned::Running(Some(r)) => {
                        if let Some(Disposition::Run { .. }) = self.record(&job, &r) {
                            self.follow(&job, &records, &offer, r).await;
                        }
                    }
                    Learned::Running(None) => {
                        let first = committed(&offer, &robot);
                        self.follow(&job, &records, &offer, first).await;
                    }
                    Learned::NeverSeen(why) | Learned::Unknown(why) => {
                        self.lost(&job, offer_id, &format!("{no_answer}; {why}"));
                    }
                };
            }
        };
        match self.record(&job, &first) {
            Some(Disposition::Run { .. }) => {}
            _ => return,
        }
        self.follow(&job, &records, &offer, first).await;
    }

    /// Asks `robot` what became of `offer` and what that means for the job
    /// ([`schedule::after_asking`]; no answer within `ask_timeout` is
    /// [`Learned::Unknown`]).
    async fn ask(&self, robot: &str, offer: &JobOffer) -> Learned {
        let answer = self
            .client
            .what_became_of(robot, offer.offer_id, &offer.job.id, self.opts.ask_timeout)
            .await;
        let learned = match &answer {
            Ok(fate) => schedule::after_asking(robot, offer.offer_id, &offer.job.id, Some(fate)),
            Err(e) => match schedule::after_asking(robot, offer.offer_id, &offer.job.id, None) {
                Learned::Unknown(why) => Learned::Unknown(format!("{why} ({e})")),
                other => other,
            },
        };
        tracing::info!(offer_id = offer.offer_id, %robot, ?learned, "asked what became of an offer");
        learned
    }

    /// Re-attaches to `job`'s offer `offer_id` after a restart: asks `robot` (responsible for
    /// it when the last run stopped) what became of the offer: a final record it kept is
    /// stored, an offer it never saw re-queued, one it runs (or a robot that does not answer)
    /// followed to the final record; a robot that is not on the mesh is lost
    /// ([`Store::lost`]).
    async fn resume(self, job: Job, offer_id: u64, robot: String) {
        let records = match self.client.subscribe_records().await {
            Ok(r) => r,
            Err(e) => return self.lost(&job, offer_id, &format!("cannot follow: {e}")),
        };
        let wanted = BTreeSet::from([robot.clone()]);
        if self
            .client
            .wait_until_live(&wanted, self.opts.resume_grace)
            .await
            .is_err()
        {
            return self.lost(
                &job,
                offer_id,
                &format!("{robot} was not on the mesh when the dispatcher restarted"),
            );
        }
        tracing::info!(job = job.id, offer_id, %robot, "re-attached to a job in flight");
        let offer = job_offer(&job, offer_id);
        // Its final record may have come while no dispatcher listened: ask.
        let learned = tokio::select! {
            l = self.ask(&robot, &offer) => l,
            () = stopped(self.stop.clone()) => return,
        };
        match learned {
            Learned::Final(r) => {
                self.record(&job, &r);
            }
            Learned::NeverSeen(why) => self.lost(&job, offer_id, &why),
            Learned::Running(Some(r)) => {
                // An offered job whose Phase 1 ended while no dispatcher listened: running.
                if job.state == JobState::Offered {
                    self.record(&job, &r);
                }
                self.follow(&job, &records, &offer, r).await;
            }
            Learned::Running(None) | Learned::Unknown(_) => {
                let first = committed(&offer, &robot);
                self.follow(&job, &records, &offer, first).await;
            }
        }
    }

    async fn follow(
        &self,
        job: &Job,
        records: &capmesh_client::Records,
        offer: &JobOffer,
        first: JobRecord,
    ) {
        let followed = self
            .client
            .follow(
                records,
                offer,
                first,
                &self.opts.follow,
                &AnyLiveRobot,
                stopped(self.stop.clone()),
            )
            .await;
        match followed {
            Ok(f) => {
                self.record(job, &f.record);
            }
            Err(ClientError::Shutdown) => {}
            Err(e) => self.lost(job, offer.offer_id, &format!("following stopped: {e}")),
        }
    }

    /// Stores `record` of `job`'s current offer; `None` when it was not stored (stale: the
    /// job was cancelled or re-queued meanwhile; or the store failed, logged).
    fn record(&self, job: &Job, record: &JobRecord) -> Option<Disposition> {
        let now = now_ms();
        let result = lock(&self.store).and_then(|mut s| {
            s.record(job.id, record, &self.opts.policy, now)
                .map_err(anyhow::Error::from)
        });
        self.wake.notify_one();
        match result {
            Ok(d) => {
                tracing::info!(job = job.id, offer_id = record.offer_id, status = %record.status, ?d, "record stored");
                Some(d)
            }
            Err(e) => {
                tracing::info!(
                    job = job.id,
                    offer_id = record.offer_id,
                    "record not stored: {e:#}"
                );
                None
            }
        }
    }

    fn lost(&self, job: &Job, offer_id: u64, why: &str) {
        let result = match lock(&self.store) {
            Ok(mut s) => s
                .lost(job.id, offer_id, why, &self.opts.policy, now_ms())
                .map_err(anyhow::Error::from),
            Err(e) => Err(e),
        };
        self.wake.notify_one();
        if let Err(e) = result {
            tracing::info!(job = job.id, offer_id, "lost not stored: {e:#}");
        }
    }
}

/// A `committed` record of `offer` with `robot` responsible, to follow a job from when the
/// robot's own record is not at hand.
fn committed(offer: &JobOffer, robot: &str) -> JobRecord {
    let mut first = JobRecord::failed_offer(offer, robot);
    first.status = JobStatus::Committed;
    first.reason = None;
    first
}

/// The offer of `job` under `offer_id`, as the robots see it.
fn job_offer(job: &Job, offer_id: u64) -> JobOffer {
    let mut offer = JobOffer::new(offer_id, job.spec.clone(), job.method);
    offer.site = job.site.clone();
    offer.history.push(format!(
        "dispatched as job {} (attempt {})",
        job.id, job.attempts
    ));
    offer
}

/// Resolves once `stop` says so (or its sender is gone).
async fn stopped(mut stop: watch::Receiver<bool>) {
    while !*stop.borrow() {
        if stop.changed().await.is_err() {
            return;
        }
    }
}

/// The store, locked (a poisoned lock is an error: a task panicked while it held it).
pub(super) fn lock(store: &Shared) -> Result<std::sync::MutexGuard<'_, Store>> {
    store
        .lock()
        .map_err(|_| anyhow!("the store's lock is poisoned (a dispatcher task panicked)"))
}
