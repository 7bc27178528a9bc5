//! What a robot is told before it starts: its configuration ([`RobotConfig`], [`Timing`],
//! [`Scopes`]), and what it reports: its counters ([`RobotStats`]) and why it could not start
//! ([`RobotError`]). Plain data, below the hub; it imports only the core and the protocol.
//!
//! What a message claims is bounded by this robot's own limits ([`Timing`]): a round's
//! budget by `round_timeout_ms`, a membership by `lease_ms` unless the agent renews it, the
//! handlers running at once by `max_in_flight`.

use capmesh_core::decision::DecideOptions;
use capmesh_protocol::keys::Keys;
use capmesh_protocol::RobotSpec;
use std::collections::BTreeMap;

/// Timeouts and limits of the protocol.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Timing {
    /// The longest an agent gathers answers in one round.
    pub round_timeout_ms: u64,
    /// How long a helper that answered with help stays held without an acceptance.
    pub hold_ms: u64,
    /// The longest an acceptance (or release) round trip may take.
    pub rpc_timeout_ms: u64,
    /// The longest a subcontract's hand-over may take to be answered: the helper runs its
    /// own Phase 1 (solo) before it answers, on a Pi, over Wi-Fi that loses packets.
    pub handover_timeout_ms: u64,
    /// How many times a favor request may be forwarded (in the second round, when the
    /// agent's own neighbourhood cannot make a team; 1 reaches helpers two hops away).
    pub hop_limit: u8,
    /// Time a forwarder keeps back for relaying its answers, per hop.
    pub forward_margin_ms: u64,
    /// Rounds an agent runs before it gives up on a job (acceptances refused, neighbours
    /// held by other agents, the expanding ring).
    pub max_rounds: u32,
    /// How long a committed team "works" on a job that has no task (no world to act in:
    /// Phase 1 studies).
    pub work_ms: u64,
    /// The longest one action of a body (a drive across the floor, an assembly) may take,
    /// in wall time, before the agent counts it failed.
    pub action_timeout_ms: u64,
    /// A helper's membership of a team ends on its own when its agent has not renewed it
    /// for this long (the agent renews every quarter of it, and every step it hands the
    /// helper renews it too).
    pub lease_ms: u64,
    /// The most queries of one kind (favor requests, job offers, the robot's `rpc`) handled at
    /// once; more are answered at once with a refusal (a job offer: a failed record naming
    /// the overload; a favor request: a `Busy` decline) and counted as `overloaded`.
    pub max_in_flight: usize,
}

impl Default for Timing {
    fn default() -> Self {
        Self {
            round_timeout_ms: 500,
            hold_ms: 2_000,
            rpc_timeout_ms: 500,
            handover_timeout_ms: 5_000,
            hop_limit: 1,
            forward_margin_ms: 50,
            max_rounds: 5,
            work_ms: 0,
            action_timeout_ms: 120_000,
            lease_ms: 6_000,
            max_in_flight: 64,
        }
    }
}

/// Where a robot asks and listens (see [`capmesh_protocol::keys`]): it listens on one scope,
/// its own (one favor queryable), and asks every scope of its neighbourhood (one `get` per
/// scope, at once). Robot `R` hears agent `A` when `A.ask` holds `R.own` ([`Scopes::hears`]).
/// On a grid (`capmesh fleet`, `capmesh sim`) `own` is the robot's cell and `ask` the 3 x 3
/// cells around it ([`Scopes::cell`]); elsewhere one scope is both (`Scopes::single`, the
/// `capmesh-agent --scope NAME` of a robot's unit).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Scopes {
    /// The scopes its own requests go to: its neighbourhood (its own scope among them, as a
    /// rule). A round records them in `Routed::asked`, and a neighbour passes a request on
    /// (Method 1's forward, Method 2's wider ring, the chained favor) only while some scope
    /// of its own neighbourhood is not there yet ([`Scopes::not_asked`]).
    pub ask: Vec<String>,
    /// The one scope whose requests it answers, its own (its one favor queryable).
    pub own: String,
}

impl Scopes {
    /// One scope for everything: every robot on the network is a neighbour.
    pub fn single(name: &str) -> Self {
        Self {
            ask: vec![name.to_string()],
            own: name.to_string(),
        }
    }

    /// A robot in grid cell `(cx, cy)`: it listens on its cell and asks the 3 x 3 cells
    /// around it ([`capmesh_protocol::keys::neighbourhood`]).
    pub fn cell(cx: i64, cy: i64) -> Self {
        Self {
            ask: capmesh_protocol::keys::neighbourhood(cx, cy),
            own: capmesh_protocol::keys::cell_scope(cx, cy),
        }
    }

    /// The scopes of its neighbourhood that `asked` (a request's `Routed::asked`) does not
    /// hold yet: empty when every robot it would reach was asked already on the request's
    /// way. On a grid a neighbour in cell `f` of an agent in cell `a` finds some exactly when
    /// `f != a`, as when each round recorded only its centre.
    pub fn not_asked(&self, asked: &[String]) -> Vec<String> {
        (self.ask.iter())
            .filter(|s| !asked.contains(s))
            .cloned()
            .collect()
    }

    /// True when a robot with these scopes answers the requests of `asker` (they reach its
    /// own scope).
    pub fn hears(&self, asker: &Scopes) -> bool {
        asker.ask.contains(&self.own)
    }
}

/// Everything a robot needs to run.
#[derive(Debug, Clone)]
pub struct RobotConfig {
    /// The fleet's key expressions.
    pub keys: Keys,
    /// The robot.
    pub spec: RobotSpec,
    /// Its neighbourhood.
    pub scopes: Scopes,
    /// `world_from_robot` pose: x, y (units), heading (rad).
    pub pose: [f64; 3],
    /// Protocol timing.
    pub timing: Timing,
    /// Decision knobs (the same as offline).
    pub options: DecideOptions,
}

/// A robot's counters, for tests and benchmarks.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RobotStats {
    /// Messages dropped, by reason.
    pub dropped: BTreeMap<String, u64>,
    /// Requests answered with help (grants and configurations).
    pub helped: u64,
    /// Requests declined.
    pub declined: u64,
    /// Requests forwarded.
    pub forwarded: u64,
    /// Acceptances taken (teams joined).
    pub joined: u64,
    /// Jobs this robot took over as the successor of a lost agent.
    pub taken_over: u64,
    /// Memberships that ended because the agent did not renew them in time, or vanished.
    pub orphaned: u64,
}

/// Errors that stop a robot from starting.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// A zenoh declaration failed.
    #[error("robot {robot}: cannot declare {what}: {message}")]
    Declare {
        /// The robot.
        robot: String,
        /// What it tried to declare.
        what: String,
        /// zenoh's error.
        message: String,
    },
}

/// The error of `robot`'s declaration of `what` that zenoh refused.
pub(crate) fn declare_error(
    robot: &str,
    what: impl Into<String>,
) -> impl FnOnce(zenoh::Error) -> RobotError {
    let (robot, what) = (robot.to_string(), what.into());
    move |e| RobotError::Declare {
        robot,
        what,
        message: e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::Scopes;

    /// On a grid, listening on one's own cell and asking the 3 x 3 around it gives the same
    /// neighbours as listening on the 3 x 3 and asking one's own cell (the layout before
    /// issue 20): a robot hears an agent exactly when their cells are equal or adjacent. And
    /// a neighbour passes a request on exactly when its cell is not the agent's (before:
    /// when its own cell was not asked yet).
    #[test]
    fn a_grid_robot_hears_the_same_neighbours_and_forwards_as_before() {
        let cells: Vec<(i64, i64)> = (-3..=3)
            .flat_map(|x| (-3..=3).map(move |y| (x, y)))
            .collect();
        for &(ax, ay) in &cells {
            let agent = Scopes::cell(ax, ay);
            for &(rx, ry) in &cells {
                let robot = Scopes::cell(rx, ry);
                let adjacent = (ax - rx).abs() <= 1 && (ay - ry).abs() <= 1;
                assert_eq!(
                    robot.hears(&agent),
                    adjacent,
                    "{:?} {:?}",
                    (ax, ay),
                    (rx, ry)
                );
                if adjacent {
                    let forwards = !robot.not_asked(&agent.ask).is_empty();
                    assert_eq!(forwards, (rx, ry) != (ax, ay));
                }
            }
        }
        let lab = Scopes::single("lab");
        assert!(lab.hears(&lab));
        assert!(lab.not_asked(&lab.ask).is_empty());
    }
}
