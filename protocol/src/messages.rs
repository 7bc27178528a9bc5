//! The messages of the mesh, one module per direction of traffic. Every one of them travels
//! inside a [`crate::wire::Message`], encoded and decoded by [`crate::wire`] alone.

use crate::favor::{CapabilityRequest, ConfigurationReply, FavorGrant, FavorRequest};
use crate::model::{JobSpec, Method, WorkingMode};
use serde::{Deserialize, Serialize};

/// From whoever injects work (the orchestrator, `capmesh inject`) to a robot.
pub mod to_robot {
    use super::*;

    /// A job for the receiving robot, which becomes its agent. Asked on the robot's `rpc`
    /// key; the reply is a [`super::robot_to_observer::PhaseOneRecord`].
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct JobOffer {
        /// Unique per offer.
        pub offer_id: u64,
        /// What the job requires.
        pub job: JobSpec,
        /// Which method the agent matches with.
        pub method: Method,
    }
}

/// From an agent (or a robot forwarding for it) to the robots in a neighbourhood.
pub mod agent_to_neighbour {
    use super::*;

    /// What Phase 1 asks for.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub enum Ask {
        /// Method 1: `C_job` (+ `C_req`); neighbours check themselves.
        Favor(FavorRequest),
        /// Method 2: configurations, nothing disclosed.
        Capability(CapabilityRequest),
    }

    impl Ask {
        /// The request id, the same along every hop.
        pub fn request_id(&self) -> u64 {
            match self {
                Ask::Favor(r) => r.request_id,
                Ask::Capability(r) => r.request_id,
            }
        }

        /// The agent that asks.
        pub fn agent(&self) -> &str {
            match self {
                Ask::Favor(r) => &r.agent,
                Ask::Capability(r) => &r.agent,
            }
        }
    }

    /// A request as it travels: neighbours that cannot help pass it on while hops and time
    /// are left (Fig. 5).
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Routed {
        /// The request.
        pub ask: Ask,
        /// How many more times it may be forwarded (0: answer, never forward).
        pub hops_left: u8,
        /// Time left, in ms, until the agent closes its round (each hop subtracts its own
        /// share, so no clocks need to agree).
        pub budget_ms: u32,
        /// The robots it passed through, agent first.
        pub path: Vec<String>,
        /// The scopes it was already asked on: a robot whose own scope is among them does
        /// not forward (its neighbours have heard the request already).
        pub asked: Vec<String>,
    }

    /// The agent chose this helper (the favor acceptance of Sec. IV-D). Asked on the
    /// helper's `rpc` key; the reply is an [`super::neighbour_to_agent::AcceptAck`].
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Accept {
        /// The round that produced the grant.
        pub request_id: u64,
        /// The agent.
        pub agent: String,
        /// The job.
        pub job: String,
        /// The working mode the helper joins.
        pub mode: WorkingMode,
        /// For an assembly, the tower bottom to top.
        pub stack: Vec<String>,
    }

    /// The helper is free again: not chosen, or the job is over.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Release {
        /// The round or team it concerns.
        pub request_id: u64,
        /// The agent releasing it.
        pub agent: String,
    }
}

/// From a neighbour back to the agent.
pub mod neighbour_to_agent {
    use super::*;

    /// Why a robot does not help.
    #[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
    pub enum DeclineReason {
        /// It cannot do what is asked (and found nobody who can, if it forwarded).
        CannotHelp,
        /// Busy with a job of its own or a team's.
        Busy,
        /// Battery at or below the idle threshold.
        LowBattery,
        /// Held for another agent's round until that agent accepts or releases it.
        Held {
            /// The agent it is held for.
            agent: String,
        },
        /// It has already answered this request (reached again by another path).
        Duplicate,
    }

    /// One answer to a [`super::agent_to_neighbour::Routed`] request. A robot that
    /// forwarded a request answers once for itself and once per grant it gathered.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub enum Answer {
        /// Method 1 grant (`C_fav`).
        Grant(FavorGrant),
        /// Method 2 configuration.
        Configuration(ConfigurationReply),
        /// No help from this robot.
        Decline {
            /// The request.
            request_id: u64,
            /// Who declines.
            robot: String,
            /// Why.
            reason: DeclineReason,
        },
    }

    /// A helper leaves its team (battery at or below the idle threshold, or shutting down):
    /// the agent recruits a replacement. Sent on the agent's `rpc` key.
    #[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
    pub struct Leave {
        /// The helper.
        pub robot: String,
        /// The agent whose team it leaves.
        pub agent: String,
        /// Why.
        pub reason: String,
    }

    /// The helper's answer to an acceptance.
    #[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
    pub struct AcceptAck {
        /// The round.
        pub request_id: u64,
        /// The helper.
        pub robot: String,
        /// True: it joined the team. False: it is no longer held for this agent.
        pub accepted: bool,
    }
}

/// From robots to whoever watches (orchestrator, viewer bridge, `capmesh inject`).
pub mod robot_to_observer {
    use super::*;

    /// The robot states of the mesh.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
    #[serde(rename_all = "snake_case")]
    pub enum RobotState {
        /// No job, battery above 30%.
        Idle,
        /// Received a job and is deciding.
        Agent,
        /// Agent waiting for favors.
        SeekingHelp,
        /// Granted a favor or joined a team.
        Helper,
        /// Working on a job.
        Busy,
        /// Battery at or below 30%.
        LowBattery,
    }

    /// The LED of Fig. 1.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
    #[serde(rename_all = "snake_case")]
    pub enum Led {
        /// Idle.
        Green,
        /// Job received (agent, busy).
        Blue,
        /// Agent seeking a favor (blue with the red "Help" of Fig. 15).
        BlueHelp,
        /// Helping as a team-mate.
        White,
        /// Out of service.
        Off,
    }

    impl RobotState {
        /// The LED colour of Fig. 1 for this state.
        pub fn led(self) -> Led {
            match self {
                RobotState::Idle => Led::Green,
                RobotState::Agent | RobotState::Busy => Led::Blue,
                RobotState::SeekingHelp => Led::BlueHelp,
                RobotState::Helper => Led::White,
                RobotState::LowBattery => Led::Off,
            }
        }
    }

    /// A robot's state, as it publishes it.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Status {
        /// The robot.
        pub robot: String,
        /// Its state.
        pub state: RobotState,
        /// Its LED.
        pub led: Led,
        /// `world_from_robot`: x, y on the floor (units) and heading (rad).
        pub pose: [f64; 3],
        /// Battery in percent.
        pub battery_pct: f64,
        /// The agent it works for, when a helper; its own id, when an agent.
        pub team_of: Option<String>,
    }

    /// How a job stands.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
    #[serde(rename_all = "snake_case")]
    pub enum JobStatus {
        /// Phase 1 done: the team is committed (or the agent works solo).
        Committed,
        /// No team can do it; `reason` says what is missing.
        Infeasible,
        /// The robot refused the job or lost its team for good; `reason` says why.
        Failed,
        /// The job is finished.
        Done,
    }

    /// One Phase 1 outcome, as the agent reports it.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct PhaseOneRecord {
        /// The job.
        pub job: String,
        /// The agent.
        pub agent: String,
        /// The method.
        pub method: Method,
        /// The working mode, when a team was committed.
        pub mode: Option<WorkingMode>,
        /// The helpers, in the order they joined.
        pub members: Vec<String>,
        /// For an assembly, the tower bottom to top.
        pub stack: Vec<String>,
        /// Job received to team committed, acceptances included, in ms.
        pub phase1_ms: f64,
        /// How the job stands.
        pub status: JobStatus,
        /// Why it is infeasible or failed.
        pub reason: Option<String>,
        /// Idle robots that answered with help.
        pub responsive: u32,
        /// Favor rounds run (more than one when acceptances failed or helpers were lost).
        pub rounds: u32,
    }
}
