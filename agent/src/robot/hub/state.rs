//! The robot's state, behind the hub's one lock: its mode, the hold a neighbour keeps for
//! an agent's round ([`Hold`]), a helper's [`Membership`] of a team, the team graph it
//! follows, its body as last reported, the requests it remembers, the offers it took
//! ([`Offers`]), and its counters; and
//! the transitions between them (join, leave, finish a job, renew a lease, follow a graph).
//! Plain data below the hub: it imports only its siblings (`config`, `graph`, `offers`) and the
//! protocol.

use super::config::{RobotConfig, RobotStats};
use super::graph::{GraphFeed, GraphHandle};
use super::offers::Offers;
use capmesh_protocol::messages::driver_to_robot::Body;
use capmesh_protocol::messages::robot_to_observer::RobotState;
use capmesh_protocol::messages::to_robot::JobOffer;
use std::collections::{HashSet, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A neighbour's hold: it answered `agent`'s round `request_id` with help and waits for an
/// acceptance (echoing `token`) until `until`.
#[derive(Debug, Clone)]
pub(crate) struct Hold {
    pub agent: String,
    pub request_id: u64,
    pub token: u64,
    pub until: Instant,
}

/// A helper's membership of a team, as the helper holds it: whose team, since which round,
/// under which token, until when unless renewed, and the job (for a take-over).
#[derive(Debug, Clone)]
pub(crate) struct Membership {
    pub agent: String,
    pub since: u64,
    pub token: u64,
    pub lease_until: Instant,
    pub offer: JobOffer,
}

/// What the robot's handlers share, behind [`Hub::state`]'s lock.
#[derive(Debug)]
pub(crate) struct State {
    pub mode: RobotState,
    /// Held for an agent's round (answered with help, no acceptance yet).
    pub hold: Option<Hold>,
    /// The agent whose team it is in (its own id when it is the agent).
    pub team_of: Option<String>,
    /// A helper's membership (its token, lease and job); `None` for an agent or a free
    /// robot.
    pub membership: Option<Membership>,
    pub battery_pct: f64,
    /// `world_from_robot` on the floor: x, z, heading (from the body, once it reports).
    pub pose: [f64; 3],
    /// The body's last report.
    pub body: Option<Body>,
    /// The graph of the team it is in, followed while it is in one.
    pub graph_feed: Option<GraphFeed>,
    /// The graph of the last team it was in (kept for inspection once the job is over).
    pub last_graph: Option<GraphHandle>,
    seen: HashSet<(String, u64)>,
    seen_order: VecDeque<(String, u64)>,
    /// The offers it took as an agent: running, and the last finished ones.
    pub offers: Offers,
    pub stats: RobotStats,
}

const SEEN_CAPACITY: usize = 4096;

impl State {
    pub(crate) fn new(cfg: &RobotConfig) -> State {
        State {
            mode: if cfg.spec.has_idle_battery() {
                RobotState::Idle
            } else {
                RobotState::LowBattery
            },
            hold: None,
            team_of: None,
            membership: None,
            battery_pct: cfg.spec.battery_pct,
            pose: cfg.pose,
            body: None,
            graph_feed: None,
            last_graph: None,
            seen: HashSet::new(),
            seen_order: VecDeque::new(),
            offers: Offers::default(),
            stats: RobotStats::default(),
        }
    }

    /// Remembers a request; false when it was seen before (a duplicate).
    pub fn remember(&mut self, agent: &str, request_id: u64) -> bool {
        let key = (agent.to_string(), request_id);
        if !self.seen.insert(key.clone()) {
            return false;
        }
        self.seen_order.push_back(key);
        if self.seen_order.len() > SEEN_CAPACITY {
            if let Some(old) = self.seen_order.pop_front() {
                self.seen.remove(&old);
            }
        }
        true
    }

    /// How many request ids [`State::remember`] holds (at most `SEEN_CAPACITY`).
    pub fn remembered(&self) -> usize {
        self.seen_order.len()
    }

    /// Takes the battery's level: a helper at or below the idle threshold leaves its team
    /// (`Some((agent, token))`: the agent to tell), a robot at or below it is never idle.
    /// `None` when nothing worth a status changed (no mode, no team, less than 1%).
    pub fn take_battery(&mut self, pct: f64) -> Option<Option<(String, u64)>> {
        let was = self.battery_pct;
        self.battery_pct = pct;
        let leaving = match &self.membership {
            Some(m) if self.low_battery() => Some((m.agent.clone(), m.token)),
            _ => None,
        };
        if leaving.is_some() {
            self.team_of = None;
            self.membership = None;
            self.hold = None;
        }
        let changed_mode =
            if self.low_battery() && matches!(self.mode, RobotState::Idle | RobotState::Helper) {
                self.mode = RobotState::LowBattery;
                true
            } else if !self.low_battery() && self.mode == RobotState::LowBattery {
                self.mode = RobotState::Idle;
                true
            } else {
                false
            };
        if !changed_mode && leaving.is_none() && (was - pct).abs() < 1.0 {
            return None;
        }
        if leaving.is_some() {
            self.stop_following();
        }
        Some(leaving)
    }

    /// Frees an expired hold.
    pub fn expire(&mut self, now: Instant) {
        if self.hold.as_ref().is_some_and(|h| h.until <= now) {
            self.hold = None;
            if self.mode == RobotState::Helper && self.team_of.is_none() {
                self.mode = RobotState::Idle;
            }
        }
    }

    pub fn low_battery(&self) -> bool {
        self.battery_pct <= capmesh_protocol::model::IDLE_BATTERY_PCT
    }

    /// Idle, or low on battery: what a robot is once it is in no team.
    pub fn free_mode(&self) -> RobotState {
        if self.low_battery() {
            RobotState::LowBattery
        } else {
            RobotState::Idle
        }
    }

    /// True when this robot is a helper in `agent`'s team under `token`.
    pub fn member_of(&self, agent: &str, token: u64) -> bool {
        self.team_of.as_deref() == Some(agent)
            && self
                .membership
                .as_ref()
                .is_some_and(|m| m.agent == agent && m.token == token)
    }

    /// Leaves the team it is in as a helper (graph kept as the last one); free again.
    pub fn leave_team(&mut self) {
        self.team_of = None;
        self.membership = None;
        self.stop_following();
        if self.hold.is_none() && matches!(self.mode, RobotState::Helper | RobotState::Busy) {
            self.mode = self.free_mode();
        }
    }

    /// True when `offer` is a subcontract handed over by the agent whose team this robot is
    /// in, under this robot's token in that team.
    pub fn handed_over_by_my_agent(&self, offer: &JobOffer) -> bool {
        offer
            .handed_over_by
            .as_ref()
            .is_some_and(|h| self.member_of(&h.agent, h.token))
    }

    /// Renews the membership of `agent`'s team under `token` for `lease` from now, if this
    /// robot is in it (an agent's `Renew`, and every step it hands the helper).
    pub fn renew_lease(&mut self, agent: &str, token: u64, lease: Duration) -> bool {
        if !self.member_of(agent, token) {
            return false;
        }
        if let Some(membership) = self.membership.as_mut() {
            membership.lease_until = Instant::now() + lease;
        }
        true
    }

    /// The agent is done with its job (or the job with it): free again, off its team's graph.
    pub fn finish_as_agent(&mut self) {
        self.team_of = None;
        self.stop_following();
        self.mode = self.free_mode();
    }

    /// Stops following the team graph (kept as the last one).
    pub fn stop_following(&mut self) {
        if let Some(feed) = self.graph_feed.take() {
            self.last_graph = Some(feed.end());
        }
    }

    /// Follows a new team graph (ending the one it followed, if any).
    pub fn follow(&mut self, feed: GraphFeed) {
        if let Some(old) = self.graph_feed.replace(feed) {
            old.end();
        }
    }
}

/// A fresh random token for a hold (and then a membership): SipHash keyed from the
/// operating system's randomness (std's `RandomState`) over a counter and the clock, never
/// 0 (0 means "no hold"). A forger that did not see the grant cannot guess it.
pub(crate) fn fresh_token() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u64(COUNTER.fetch_add(1, Ordering::Relaxed));
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    h.write_u128(nanos);
    h.finish().max(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{Scopes, Timing};
    use capmesh_protocol::keys::Keys;
    use std::path::Path;

    const B1: &str = r#"
id = "B1"
battery_pct = 100.0
[model]
name = "B"
height_units = 4
ports = 0
collaborability_level = 1
collaborability_types = [1]
speed_units_per_s = 1.0
components = [
  { domain = "perception",   level = 1, type = 1, position = [1, 4, 1] },
  { domain = "manipulation", level = 1, type = 1, count = 2, position = [1, 4, 1] },
  { domain = "locomotion",   level = 2, type = 1, position = [1, 1, 1] },
]
"#;

    fn idle_robot() -> State {
        let cfg = RobotConfig {
            keys: Keys::new("test").unwrap(),
            spec: capmesh_core::spec::parse_robot(Path::new("B1.toml"), B1).unwrap(),
            scopes: Scopes::single("s"),
            pose: [0.0; 3],
            timing: Timing::default(),
            options: Default::default(),
        };
        State::new(&cfg)
    }

    /// Makes `s` a helper in `agent`'s team under `token` (the job does not matter here).
    fn helper_of(s: &mut State, agent: &str, token: u64) {
        let job = capmesh_protocol::JobSpec {
            id: "j".into(),
            description: String::new(),
            levels: Default::default(),
            requirements: Vec::new(),
            task: None,
        };
        s.mode = RobotState::Helper;
        s.team_of = Some(agent.into());
        s.membership = Some(Membership {
            agent: agent.into(),
            since: 1,
            token,
            lease_until: Instant::now(),
            offer: JobOffer::new(1, job, capmesh_protocol::Method::Passive),
        });
    }

    #[test]
    fn a_request_is_remembered_once() {
        let mut s = idle_robot();
        assert!(s.remember("A", 1));
        assert!(!s.remember("A", 1));
        assert!(s.remember("A", 2));
        assert_eq!(s.remembered(), 2);
    }

    #[test]
    fn a_lease_is_renewed_only_under_the_membership_s_token() {
        let mut s = idle_robot();
        helper_of(&mut s, "A", 7);
        let lease = Duration::from_secs(6);
        assert!(!s.renew_lease("A", 8, lease), "another token");
        assert!(!s.renew_lease("C", 7, lease), "another agent");
        assert!(s.renew_lease("A", 7, lease));
        assert!(s.membership.as_ref().unwrap().lease_until > Instant::now());
    }

    #[test]
    fn a_helper_low_on_battery_leaves_its_team() {
        let mut s = idle_robot();
        helper_of(&mut s, "A", 7);
        assert_eq!(s.take_battery(99.5), None, "less than 1%: nothing to say");
        assert_eq!(s.take_battery(20.0), Some(Some(("A".to_string(), 7))));
        assert_eq!(s.mode, RobotState::LowBattery);
        assert!(s.membership.is_none() && s.team_of.is_none());
        assert_eq!(s.take_battery(90.0), Some(None), "charged: idle again");
        assert_eq!(s.mode, RobotState::Idle);
    }
}
