//! The soak's observer: a session's view of the robots' `status`, `decision` and liveliness
//! streams, and the invariants computed from them ([`super::Summary`]).

use super::{InjectorFinal, Offered, Summary};
use anyhow::{anyhow, Context, Result};
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus, RobotState};
use capmesh_protocol::{Message, WorkingMode};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::sample::SampleKind;
use zenoh::Session;

/// A robot's published state, as the observer last saw it.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Seen {
    pub(super) state: RobotState,
    pub(super) team_of: Option<String>,
}

#[derive(Default)]
pub(super) struct ObserverState {
    statuses: BTreeMap<String, Seen>,
    /// Every record of every offer, in the order seen: (agent, status, reason).
    records: BTreeMap<u64, Vec<JobRecord>>,
    /// When each offer went out (for the time to its final record).
    offered_at: BTreeMap<u64, Instant>,
    /// The committed teams of unfinished jobs: offer -> (agent, members).
    active: BTreeMap<u64, (String, BTreeSet<String>)>,
    double: Vec<String>,
    /// What the injector's follow ended with, per offer.
    injector: BTreeMap<u64, (Duration, std::result::Result<JobRecord, String>)>,
}

/// Watches the robots' telemetry (their statuses; their events are skipped), decisions and
/// liveliness.
#[derive(Clone)]
pub(super) struct Observer {
    state: Arc<Mutex<ObserverState>>,
    _tasks: Arc<Vec<tokio::task::JoinHandle<()>>>,
}

impl Observer {
    pub(super) async fn start(session: &Session, keys: &Keys) -> Result<Observer> {
        let state = Arc::new(Mutex::new(ObserverState::default()));
        let statuses = session
            .declare_subscriber(keys.all_telemetry())
            .await
            .map_err(|e| anyhow!("telemetry subscriber: {e}"))?;
        let decisions = session
            .declare_subscriber(keys.all_decisions())
            .await
            .map_err(|e| anyhow!("decision subscriber: {e}"))?;
        let alive = session
            .liveliness()
            .declare_subscriber(keys.all_alive())
            .await
            .map_err(|e| anyhow!("liveliness subscriber: {e}"))?;
        let mut tasks = Vec::new();
        let s = state.clone();
        tasks.push(tokio::spawn(async move {
            while let Ok(sample) = statuses.recv_async().await {
                if let Ok(Message::Status(st)) =
                    capmesh_protocol::wire::decode(&sample.payload().to_bytes())
                {
                    s.lock().expect("observer lock").status(&st);
                }
            }
        }));
        let s = state.clone();
        tasks.push(tokio::spawn(async move {
            while let Ok(sample) = decisions.recv_async().await {
                if let Ok(Message::JobRecord(r)) =
                    capmesh_protocol::wire::decode(&sample.payload().to_bytes())
                {
                    s.lock().expect("observer lock").record(r);
                }
            }
        }));
        let s = state.clone();
        let keys2 = keys.clone();
        tasks.push(tokio::spawn(async move {
            while let Ok(sample) = alive.recv_async().await {
                if sample.kind() == SampleKind::Delete {
                    if let Some(id) = keys2.robot_of(sample.key_expr().as_str()) {
                        s.lock().expect("observer lock").gone(id);
                    }
                }
            }
        }));
        Ok(Observer {
            state,
            _tasks: Arc::new(tasks),
        })
    }

    pub(super) fn statuses(&self) -> BTreeMap<String, Seen> {
        self.state.lock().expect("observer lock").statuses.clone()
    }

    pub(super) fn is_idle(&self, id: &str) -> bool {
        use RobotState;
        self.state
            .lock()
            .expect("observer lock")
            .statuses
            .get(id)
            .is_some_and(|s| s.state == RobotState::Idle)
    }

    pub(super) fn offered(&self, offer_id: u64) {
        self.state
            .lock()
            .expect("observer lock")
            .offered_at
            .insert(offer_id, Instant::now());
    }

    pub(super) fn killed(&self, id: &str) {
        self.state.lock().expect("observer lock").gone(id);
    }

    pub(super) fn injector_final(&self, (offer_id, took, r): InjectorFinal) {
        self.state
            .lock()
            .expect("observer lock")
            .injector
            .insert(offer_id, (took, r.map_err(|e| format!("{e:#}"))));
    }

    /// Every record seen, per offer, and the injector's outcome of each, as JSON.
    pub(super) fn write_records(&self, path: &Path) -> Result<()> {
        let g = self.state.lock().expect("observer lock");
        let injector: BTreeMap<String, String> = g
            .injector
            .iter()
            .map(|(id, (_, r))| {
                let what = match r {
                    Ok(r) => format!("{} {}", r.status, r.reason.clone().unwrap_or_default()),
                    Err(e) => format!("error: {e}"),
                };
                (id.to_string(), what)
            })
            .collect();
        let records: BTreeMap<String, &Vec<JobRecord>> = g
            .records
            .iter()
            .map(|(id, r)| (id.to_string(), r))
            .collect();
        let v = serde_json::json!({ "records": records, "injector": injector });
        std::fs::write(path, serde_json::to_string_pretty(&v)?)
            .with_context(|| format!("{}", path.display()))
    }

    pub(super) fn summarise(&self, offered: &[Offered], levels: &[f64], summary: &mut Summary) {
        let g = self.state.lock().expect("observer lock");
        summary.jobs_injected = offered.len();
        summary.double_booked = g.double.len();
        summary.double_booked_examples = g.double.iter().take(5).cloned().collect();
        let mut times = Vec::new();
        for o in offered {
            let finals: Vec<&JobRecord> = g
                .records
                .get(&o.offer_id)
                .map(|rs| {
                    rs.iter()
                        .filter(|r| r.status != JobStatus::Committed)
                        .collect()
                })
                .unwrap_or_default();
            // Done by two robots (the subcontracting agent relays its helper's final record:
            // one outcome). A re-offer that a robot refuses or finds infeasible is not an
            // outcome of the job: follow passes it on.
            let done_by: BTreeSet<&str> = finals
                .iter()
                .filter(|r| r.status == JobStatus::Done && r.mode != Some(WorkingMode::Subcontract))
                .map(|r| r.agent.as_str())
                .collect();
            if done_by.len() > 1 {
                summary.done_twice += 1;
            }
            // The job's final record: the one the injector's follow ended with (a robot's,
            // or made by follow, saying why), else the last one a robot published.
            let injector = g.injector.get(&o.offer_id);
            let record = injector
                .and_then(|(_, r)| r.as_ref().ok().cloned())
                .filter(|r| r.status != JobStatus::Committed)
                .or_else(|| finals.last().map(|r| (*r).clone()));
            let Some(record) = record else {
                summary.lost += 1;
                if let Some((_, Err(e))) = injector {
                    *summary
                        .failed_by_reason
                        .entry(format!("(lost) {}", short(e)))
                        .or_default() += 1;
                }
                continue;
            };
            if !finals.iter().any(|r| {
                r.offer_id == record.offer_id
                    && r.agent == record.agent
                    && r.status == record.status
            }) {
                summary.final_by_injector += 1;
            }
            summary.jobs_final += 1;
            if let Some((took, _)) = injector {
                times.push(took.as_secs_f64());
            }
            match record.status {
                JobStatus::Done => {
                    summary.done += 1;
                    let level = levels.get(o.level).copied().unwrap_or(0.0);
                    *summary
                        .done_by_loss_pct
                        .entry(format!("{level}"))
                        .or_default() += 1;
                }
                JobStatus::Infeasible => summary.infeasible += 1,
                JobStatus::Failed => match &record.reason {
                    Some(why) if !why.is_empty() => {
                        *summary.failed_by_reason.entry(short(why)).or_default() += 1
                    }
                    _ => summary.failed_without_reason += 1,
                },
                JobStatus::Committed => {}
            }
            let _ = &o.job;
        }
        times.sort_by(f64::total_cmp);
        let pick = |q: f64| -> Option<f64> {
            (!times.is_empty()).then(|| {
                let i = ((times.len() as f64 - 1.0) * q).round() as usize;
                (times[i] * 10.0).round() / 10.0
            })
        };
        summary.p50_final_s = pick(0.5);
        summary.p99_final_s = pick(0.99);
    }
}

impl ObserverState {
    /// A robot's status: a helper that moves from one agent's team to another's without
    /// being in none between is double booked.
    fn status(&mut self, st: &capmesh_protocol::messages::robot_to_observer::Status) {
        let seen = Seen {
            state: st.state,
            team_of: st.team_of.clone(),
        };
        if let Some(before) = self.statuses.get(&st.robot) {
            if let (Some(a), Some(b)) = (&before.team_of, &seen.team_of) {
                if a != b && a != &st.robot && b != &st.robot {
                    self.double.push(format!(
                        "{} went from {a}'s team to {b}'s without leaving",
                        st.robot
                    ));
                }
            }
        }
        self.statuses.insert(st.robot.clone(), seen);
    }

    pub(super) fn record(&mut self, r: JobRecord) {
        match r.status {
            // A subcontract hands the job over (the same offer id): the agent is free at
            // once, and the helper's own record gives the team that works.
            JobStatus::Committed if r.mode == Some(WorkingMode::Subcontract) => {}
            JobStatus::Committed => {
                let mut members: BTreeSet<String> = r.helpers.iter().cloned().collect();
                members.insert(r.agent.clone());
                for m in &members {
                    for (other, (agent, team)) in &self.active {
                        if *other != r.offer_id && agent != &r.agent && team.contains(m) {
                            self.double.push(format!(
                                "{m} in {}'s team (offer {}) and {agent}'s (offer {other}) at once",
                                r.agent, r.offer_id
                            ));
                        }
                    }
                }
                self.active.insert(r.offer_id, (r.agent.clone(), members));
            }
            _ => {
                self.active.remove(&r.offer_id);
            }
        }
        self.records.entry(r.offer_id).or_default().push(r);
    }

    /// A robot whose token went (killed, cut off, or its link broke): no longer counted as a
    /// member of any team, nor as idle.
    pub(super) fn gone(&mut self, id: &str) {
        // A team whose agent is gone is dissolved (its helpers free themselves); a member
        // that takes the job over says so with a `committed` record of its own.
        self.active.retain(|_, (agent, _)| agent != id);
        for (_, team) in self.active.values_mut() {
            team.remove(id);
        }
        self.statuses.remove(id);
    }
}

/// Shortens a reason for counting: at most 160
/// characters.
pub(super) fn short(why: &str) -> String {
    let mut s: String = why.chars().take(160).collect();
    if why.chars().count() > 160 {
        s.push('…');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use capmesh_protocol::messages::robot_to_observer::{Led, Status};
    use capmesh_protocol::Method;

    fn status(robot: &str, team_of: Option<&str>) -> Status {
        Status {
            robot: robot.into(),
            state: if team_of.is_some() {
                RobotState::Helper
            } else {
                RobotState::Idle
            },
            led: Led::Green,
            pose: [0.0; 3],
            battery_pct: 90.0,
            team_of: team_of.map(Into::into),
        }
    }

    fn record(offer_id: u64, agent: &str, helpers: &[&str], status: JobStatus) -> JobRecord {
        let mut r = JobRecord::failed_offer(
            &capmesh_protocol::messages::to_robot::JobOffer::new(
                offer_id,
                toml::from_str("id = \"job2\"\nrequirements = []").unwrap(),
                Method::Passive,
            ),
            agent,
        );
        r.status = status;
        r.mode = Some(WorkingMode::Partnership);
        r.helpers = helpers.iter().map(|h| h.to_string()).collect();
        r
    }

    #[test]
    fn a_helper_in_two_teams_at_once_is_double_booked() {
        let mut g = ObserverState::default();
        g.record(record(1, "S2", &["S1"], JobStatus::Committed));
        g.record(record(2, "M1", &["S1"], JobStatus::Committed));
        assert_eq!(g.double.len(), 1, "{:?}", g.double);
        // From the status stream too: S1 from S2's team to M1's without leaving.
        let mut g = ObserverState::default();
        g.status(&status("S1", Some("S2")));
        g.status(&status("S1", Some("M1")));
        assert_eq!(g.double.len(), 1, "{:?}", g.double);
    }

    #[test]
    fn leaving_a_team_or_losing_its_agent_frees_the_helper() {
        let mut g = ObserverState::default();
        g.record(record(1, "S2", &["S1"], JobStatus::Committed));
        g.record(record(1, "S2", &["S1"], JobStatus::Done));
        g.record(record(2, "M1", &["S1"], JobStatus::Committed));
        // The agent of offer 2 is lost: its team is dissolved.
        g.gone("M1");
        g.record(record(3, "L1", &["S1"], JobStatus::Committed));
        assert!(g.double.is_empty(), "{:?}", g.double);
        g.status(&status("S1", Some("S2")));
        g.status(&status("S1", None));
        g.status(&status("S1", Some("M1")));
        // A helper handed the job becomes its own agent.
        g.status(&status("S1", Some("S1")));
        assert!(g.double.is_empty(), "{:?}", g.double);
    }

    #[test]
    fn a_subcontracting_agent_is_free_at_once() {
        let mut g = ObserverState::default();
        let mut handed = record(1, "S2", &["S1"], JobStatus::Committed);
        handed.mode = Some(WorkingMode::Subcontract);
        g.record(handed);
        g.record(record(1, "S1", &[], JobStatus::Committed));
        g.record(record(2, "S2", &["M1"], JobStatus::Committed));
        assert!(g.double.is_empty(), "{:?}", g.double);
    }
}
