//! The messages of the mesh, one module per direction of traffic. Every one of them travels
//! inside a [`crate::wire::Message`], encoded and decoded by [`crate::wire`] alone.

use crate::favor::{
    CapabilityRequest, CapabilityRows, ConfigurationReply, FavorGrant, FavorRequest,
};
use crate::graph::{Edge, ObjectNode, Update};
use crate::model::{JobSpec, Method, WorkingMode};
use serde::{Deserialize, Serialize};

/// From whoever injects work (the orchestrator, `capmesh inject`) to a robot.
pub mod to_robot {
    use super::*;

    /// A job for the receiving robot, which becomes its agent. Asked on the robot's `rpc`
    /// key; the reply is a [`super::robot_to_observer::JobRecord`].
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct JobOffer {
        /// Unique per offer.
        pub offer_id: u64,
        /// What the job requires.
        pub job: JobSpec,
        /// Which method the agent matches with.
        pub method: Method,
        /// Method 1 with capmesh's chained favor (its own extension, off by default; see
        /// [`crate::FavorRequest::chain`]). Ignored by Method 2.
        pub chain: bool,
        /// Work only in this mode (experiments that compare modes, Fig. 16): candidates of
        /// other modes are dropped, and `Solo` ignores every helper. `None`: Fig. 3 decides.
        pub mode: Option<WorkingMode>,
        /// Where the job is, `G^job_initial` (Fig. 5: "kinematic graphs ... are sent to
        /// the agent when assigning a job"). `None` for a job without a task.
        pub site: Option<Site>,
        /// The agent that hands this job over (subcontract), with the receiver's token in
        /// its team: the receiver, a helper in that agent's team, takes the job as its own
        /// agent and leaves the team. `None` for a job from an operator.
        pub handed_over_by: Option<HandOver>,
        /// What happened to this job before this offer, one line each (`taken over by S1
        /// after M2 was lost`, `re-offered to L1 after ...`); copied into every record of it.
        pub history: Vec<String>,
    }

    impl JobOffer {
        /// A first offer of `job`: Fig. 3 decides the mode, no chain, no site, no history.
        pub fn new(offer_id: u64, job: JobSpec, method: Method) -> JobOffer {
            JobOffer {
                offer_id,
                job,
                method,
                chain: false,
                mode: None,
                site: None,
                handed_over_by: None,
                history: Vec::new(),
            }
        }
    }

    /// What became of offer `offer_id` of job `job`: asked on the robot's `offer` key (whoever
    /// may offer a job may ask about it: a dispatcher that restarted, or whose offer got no
    /// answer in time). The reply is a [`super::robot_to_observer::OfferFate`]: never seen,
    /// running (this robot its agent), or finished with its final record, while the robot
    /// still holds it (it remembers the offers it took: the ones running and a bounded window
    /// of finished ones). The question names an operator's offer (one that came on the
    /// `offer` key, not a subcontract handed over), as the robot identifies it: the job's id
    /// and the offer id.
    #[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
    pub struct WhatBecameOf {
        /// The offer.
        pub offer_id: u64,
        /// The job's id (`JobSpec::id`) the offer carried.
        pub job: String,
    }

    /// Who hands a job over, and the proof that it is that robot's agent: the membership
    /// token the receiver holds in the agent's team, which only the agent and the receiver
    /// know (a hand-over in another agent's name, or with another token, is refused).
    #[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
    pub struct HandOver {
        /// The agent that hands the job over.
        pub agent: String,
        /// The receiver's token in that agent's team.
        pub token: u64,
    }

    /// `G^job_initial` of a job as the world holds it: the objects (every box's `hot` is
    /// `false`: nobody knows until a heat sensor looks) and their `on` relations.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Site {
        /// The objects: boxes, table, place, ground.
        pub objects: Vec<ObjectNode>,
        /// Their kinematic relations (`box on table`, `table on ground`, ...).
        pub relations: Vec<Edge>,
        /// The world's clock when the job was issued, in simulated seconds (completion time
        /// is measured from it).
        pub issued_s: f64,
    }
}

/// From whoever injects work (`capmesh inject --site`) to the world that holds the robots'
/// bodies (`capmesh world`, the physics stub on its own mesh session): job sites.
pub mod to_world {
    use super::*;

    /// Lay out a site for `job`'s task in the world. Asked on the world's `site` key
    /// ([`crate::keys::Keys::world_site`]); the reply is a [`SiteLaid`].
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct LaySite {
        /// The job (it must have a task: boxes, table height).
        pub job: JobSpec,
        /// The robot the job goes to (its agent): the table stands near its body, as a job
        /// arrives where the work is. `None`, or a robot the world does not hold: anywhere
        /// on the floor.
        pub near: Option<String>,
    }

    /// The world's answer to a [`LaySite`].
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct SiteLaid {
        /// The site's name in the world (`<job>#<n>`, the prefix of its objects' ids): what a
        /// [`ClearSite`] names.
        pub prefix: String,
        /// The site, `G^job_initial`, for the offer's `site`; `None` when the world refused.
        pub site: Option<super::to_robot::Site>,
        /// Why the world refused (a job without a task, a bad job); `None` when laid out.
        pub error: Option<String>,
    }

    /// Clear a site from the floor (its job ended). Asked on the world's `site` key; the reply
    /// is a [`crate::wire::Message::Ack`], whether or not the site was there.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct ClearSite {
        /// The site's name, as [`SiteLaid::prefix`] gave it.
        pub prefix: String,
    }
}

/// From a robot's control software to its body: the physics stub in a simulation, a driver
/// on a real robot. Asked on the robot's `act` key; the reply, once the action is over, is a
/// [`driver_to_robot::Outcome`].
pub mod robot_to_driver {
    use super::*;

    /// One action for one robot's body.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Act {
        /// The robot whose body acts.
        pub robot: String,
        /// Unique per robot; the outcome carries it back.
        pub action_id: u64,
        /// What to do.
        pub command: Command,
    }

    /// The actions of the paper's policies (Sec. VI-B), as a body executes them. Floor
    /// points are `[x, z]` in the world frame (`y` up, as everywhere in capmesh).
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub enum Command {
        /// Drive with the force-based planner (carrying whatever stands on the robot) until
        /// within `within_units` of `goal_units`.
        MoveTo {
            /// The goal on the floor.
            goal_units: [f64; 2],
            /// How close is close enough.
            within_units: f64,
        },
        /// Look with perception component `component`: the objects in range.
        Detect {
            /// Index in the robot's `model.components`.
            component: u32,
        },
        /// Take hold of `object` with manipulation component `component`.
        Grasp {
            /// Index in the robot's `model.components`.
            component: u32,
            /// The object's id.
            object: String,
        },
        /// Put what component `component` holds onto `onto` (a place or a table).
        Release {
            /// Index in the robot's `model.components`.
            component: u32,
            /// The support's id.
            onto: String,
        },
        /// Join the tower of robot `onto`, on its top (tower assembly, ground robot at the
        /// bottom).
        Assemble {
            /// A robot of the tower to join.
            onto: String,
        },
        /// Leave the tower: back on the floor beside it (with whatever stands on this
        /// robot).
        Detach,
        /// Report the body's state (pose, battery, tower) at once: no motion, no simulated
        /// time. An agent asks every member's body before it plans.
        Report,
    }
}

/// From a robot's body back to its control software (and to whoever watches the world).
pub mod driver_to_robot {
    use super::*;

    /// What a body knows about itself.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Body {
        /// The robot.
        pub robot: String,
        /// `world_from_robot` on the floor: x, z (units) and heading (rad).
        pub pose: [f64; 3],
        /// Height of the robot's base above the floor's zero: the floor under it plus the
        /// robots it stands on.
        pub base_height_units: f64,
        /// The robot's own height.
        pub height_units: f64,
        /// Battery in percent.
        pub battery_pct: f64,
        /// The robot it stands on, in a tower.
        pub carried_by: Option<String>,
        /// What its manipulators hold: (component index, object id).
        pub holding: Vec<(u32, String)>,
    }

    impl Body {
        /// The body of a robot nobody knows anything about (a failed action's outcome when
        /// there is no report of it): at the origin, no height, empty battery.
        pub fn unknown(robot: &str) -> Body {
            Body {
                robot: robot.to_string(),
                pose: [0.0; 3],
                base_height_units: 0.0,
                height_units: 0.0,
                battery_pct: 0.0,
                carried_by: None,
                holding: Vec::new(),
            }
        }
    }

    /// An object as a sensor reports it.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Seen {
        /// The object (its `hot` is only meaningful when `hot_known`).
        pub object: ObjectNode,
        /// The sensor can tell heat (level 3 / type 3).
        pub hot_known: bool,
        /// What it rests on, if anything (`None` while held).
        pub on: Option<String>,
    }

    /// How an action ended.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Outcome {
        /// The robot.
        pub robot: String,
        /// The action's id.
        pub action_id: u64,
        /// Why it failed; `None` when it succeeded.
        pub error: Option<String>,
        /// The world's clock at the end, in simulated seconds.
        pub sim_time_s: f64,
        /// What a `Detect` saw (empty for other actions).
        pub seen: Vec<Seen>,
        /// The body after the action.
        pub body: Body,
    }

    impl Outcome {
        /// An action that failed with `error` before any world could say when: the world's
        /// clock is unknown (0), nothing was seen, and `body` is the body as last known (its
        /// `robot` is the outcome's). Every failed outcome a robot makes is this one.
        pub fn failed(body: Body, action_id: u64, error: impl Into<String>) -> Outcome {
            Outcome {
                robot: body.robot.clone(),
                action_id,
                error: Some(error.into()),
                sim_time_s: 0.0,
                seen: Vec::new(),
                body,
            }
        }
    }

    /// The world as observers (the viewer bridge) see it, published on the world's
    /// `snapshot` key: the bodies that changed since the last snapshot, and every object.
    /// A large fleet's bodies come in several snapshots of the same `sim_time_s`.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Snapshot {
        /// The world's clock, in simulated seconds.
        pub sim_time_s: f64,
        /// Bodies that changed.
        pub bodies: Vec<Body>,
        /// The objects of every job site.
        pub objects: Vec<ObjectNode>,
        /// Their kinematic relations.
        pub relations: Vec<Edge>,
    }
}

/// Inside a team: the agent hands steps of the plan to members, and every member shares
/// what it learns.
pub mod team {
    use super::*;

    /// The agent asks a member to execute one step of the plan (Phase 3) with its own body.
    /// Asked on the member's `rpc` key; the reply is a [`Performed`].
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Perform {
        /// The agent (the member executes only for the team it is in).
        pub agent: String,
        /// The member's token in that team (the one of its acceptance): a step that does not
        /// carry it is refused.
        pub token: u64,
        /// The job.
        pub job: String,
        /// The action, for the member's body.
        pub act: super::robot_to_driver::Act,
    }

    /// A member's answer to a [`Perform`]: how the action ended. The member makes no ODKG
    /// updates of its own: the agent, which planned the step, turns the outcome into
    /// observations and publishes them on the team's `odkg` key ([`Shared`]).
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Performed {
        /// The body's outcome.
        pub outcome: super::driver_to_robot::Outcome,
    }

    /// ODKG updates a member made, published on the team's `odkg` key; every member applies
    /// them, so each member's graph converges to the team's (Sec. III-B).
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Shared {
        /// The team's agent.
        pub agent: String,
        /// The job.
        pub job: String,
        /// The updates, in the order they were made.
        pub updates: Vec<Update>,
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
        /// The scopes it was already asked on (every scope of each round's neighbourhood):
        /// a robot whose whole neighbourhood is among them does not forward (its neighbours
        /// have heard the request already).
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
        /// The token of the helper's hold, as its answer gave it: an acceptance that does not
        /// echo it is refused. It stays the helper's token in the team (renewals, steps,
        /// release and leave carry it).
        pub token: u64,
        /// The job as it was offered to the agent: what a member needs to take the job over
        /// if the agent is lost.
        pub offer: super::to_robot::JobOffer,
        /// The working mode the helper joins.
        pub mode: WorkingMode,
        /// For an assembly, the tower bottom to top.
        pub stack: Vec<String>,
        /// The team will execute the job in a world and share its knowledge graph: the
        /// helper follows the team's `odkg` key (a team that only commits, as in Phase 1
        /// studies, skips that declaration).
        pub executes: bool,
    }

    /// The helper is free again: not chosen, or the job is over.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Release {
        /// The round or team it concerns (for logs).
        pub request_id: u64,
        /// The agent releasing it.
        pub agent: String,
        /// The token of the hold or membership it ends: a release with another token (a
        /// replayed or stale one) frees nothing.
        pub token: u64,
    }

    /// The agent renews a helper's membership of its team (a lease: a membership that is
    /// not renewed within the helper's `lease_ms` ends on its own). Asked on the helper's
    /// `rpc` key; the reply is an [`super::neighbour_to_agent::AcceptAck`] whose
    /// `accepted` says whether the helper is still in the team.
    #[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
    pub struct Renew {
        /// The agent.
        pub agent: String,
        /// The helper's token in the team.
        pub token: u64,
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
        /// Held for an agent's round until that agent accepts or releases it (or the hold
        /// expires). Which agent is not said: who holds a robot is none of the asker's
        /// business, and a name would tell a forger whom to speak for.
        Held,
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

    impl Answer {
        /// The robot that answers (a grant's helper, a configuration's robot, who declines).
        pub fn robot(&self) -> &str {
            match self {
                Answer::Grant(g) => &g.helper.id,
                Answer::Configuration(c) => &c.robot.id,
                Answer::Decline { robot, .. } => robot,
            }
        }
    }

    /// An [`Answer`] as it travels back to the agent: a robot that answers with help is
    /// *held* for the agent, and the hold has a fresh random token that only the agent
    /// learns; its acceptance or release must echo it. 0 for a decline.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Response {
        /// The answer.
        pub answer: Answer,
        /// The hold's token (0: no hold).
        pub token: u64,
    }

    /// A helper leaves its team (battery at or below the idle threshold, or shutting down):
    /// the agent recruits a replacement. Sent on the agent's `rpc` key.
    #[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
    pub struct Leave {
        /// The helper.
        pub robot: String,
        /// The agent whose team it leaves.
        pub agent: String,
        /// The helper's token in the team (a leave without it is not believed).
        pub token: u64,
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

    impl std::fmt::Display for RobotState {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(match self {
                RobotState::Idle => "idle",
                RobotState::Agent => "agent",
                RobotState::SeekingHelp => "seeking help",
                RobotState::Helper => "helper",
                RobotState::Busy => "busy",
                RobotState::LowBattery => "low battery",
            })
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
        /// `world_from_robot`: x, z on the floor (units) and heading (rad).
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

    impl std::fmt::Display for JobStatus {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(match self {
                JobStatus::Committed => "committed",
                JobStatus::Infeasible => "infeasible",
                JobStatus::Failed => "failed",
                JobStatus::Done => "done",
            })
        }
    }

    /// A job as its agent reports it: the Phase 1 outcome (the reply to the offer, status
    /// `committed`, `infeasible` or `failed`), then once more when the job ends (`done` or
    /// `failed`, with `completion_s` and `actions`).
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct JobRecord {
        /// The offer this record answers (every record of one offered job carries its id,
        /// whichever robot ends up its agent).
        pub offer_id: u64,
        /// The job.
        pub job: String,
        /// The agent.
        pub agent: String,
        /// The method.
        pub method: Method,
        /// The working mode, when a team was committed.
        pub mode: Option<WorkingMode>,
        /// The helpers, in the order they joined.
        pub helpers: Vec<String>,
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
        /// For a job that ended `Done` in a world: simulated seconds from the offer's
        /// `issued_s` to the last box placed.
        pub completion_s: Option<f64>,
        /// Actions the team's bodies executed.
        pub actions: u32,
        /// One line on how the decision was reached (the decision's `why`).
        pub why: String,
        /// The Method 1 matrices of Fig. 14, for the viewer: `C_job`, the agent's `C_self`
        /// and `C_req` (what the agent lacks), on the job's level structure.
        pub matrices: Option<Matrices>,
        /// What happened to the job on the way, one line each: `taken over by S1 after M2
        /// was lost`, `re-offered to L1 after M2 was lost with its team`.
        pub history: Vec<String>,
    }

    impl JobRecord {
        /// `agent`'s record of `offer` before anything happened: failed, no team, no reason
        /// yet (the caller says why), the offer's history.
        pub fn failed_offer(offer: &super::to_robot::JobOffer, agent: &str) -> JobRecord {
            JobRecord {
                offer_id: offer.offer_id,
                job: offer.job.id.clone(),
                agent: agent.to_string(),
                method: offer.method,
                mode: None,
                helpers: Vec::new(),
                stack: Vec::new(),
                phase1_ms: 0.0,
                status: JobStatus::Failed,
                reason: None,
                responsive: 0,
                rounds: 0,
                completion_s: None,
                actions: 0,
                why: String::new(),
                matrices: None,
                history: offer.history.clone(),
            }
        }
    }

    /// A robot's answer to a [`super::to_robot::WhatBecameOf`]: what it knows of that offer.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct OfferFate {
        /// The robot that answers.
        pub robot: String,
        /// The offer asked about.
        pub offer_id: u64,
        /// Its job's id, as asked.
        pub job: String,
        /// What became of it.
        pub fate: Fate,
    }

    /// What became of an offer, as the robot asked holds it.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub enum Fate {
        /// The robot does not hold it: never offered to it, refused (not taken), or forgotten
        /// (the robot restarted, or the offer finished so long ago that it left the window).
        NeverSeen,
        /// The robot took it and runs it as its agent: its latest record of it (`committed`),
        /// or `None` while its Phase 1 is not over.
        Running(Option<Box<JobRecord>>),
        /// It finished: its final record (done, failed or infeasible), as it was published.
        Finished(Box<JobRecord>),
        /// The question was not one the robot can answer (a job id that is not one), and why.
        Refused(String),
    }

    /// `C_job`, `C_self` and `C_req` of one decision.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Matrices {
        /// What the job requires.
        pub c_job: CapabilityRows,
        /// What the agent has.
        pub c_self: CapabilityRows,
        /// What the agent lacks.
        pub c_req: CapabilityRows,
    }

    /// Something that happened on a robot, for the viewer's event log: favor traffic and
    /// the team's actions. Published on the robot's `event` key.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Event {
        /// The robot it happened on.
        pub robot: String,
        /// The job it concerns.
        pub job: String,
        /// What happened.
        pub kind: EventKind,
        /// The other robot involved (helper, agent), if any.
        pub peer: Option<String>,
        /// A human-readable line.
        pub detail: String,
    }

    /// The kinds of [`Event`].
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
    #[serde(rename_all = "snake_case")]
    pub enum EventKind {
        /// An agent asked its neighbourhood for a favor (a round started).
        FavorRequested,
        /// A neighbour answered with help (grant or configuration).
        FavorGranted,
        /// A neighbour declined.
        FavorDeclined,
        /// A request was passed on to the next neighbourhood.
        FavorForwarded,
        /// The agent accepted a helper, which joined.
        Accepted,
        /// A helper was released (not chosen, or the job is over).
        Released,
        /// A hold ran out without an acceptance (timeout means rejection).
        HoldExpired,
        /// A helper vanished or left; the agent recruits.
        HelperLost,
        /// A member's body started an action.
        ActionStarted,
        /// An action ended well.
        ActionDone,
        /// An action failed.
        ActionFailed,
    }
}

/// From an operator (`capmesh submit`, `capmesh jobs`) to a dispatcher (`capmesh dispatch`).
/// Asked on the dispatcher's keys ([`crate::keys::Keys::dispatch`]: the kind chunk is
/// [`Request::kind`]); the reply is a [`super::dispatcher_to_operator::Reply`].
pub mod operator_to_dispatcher {
    use super::*;

    /// What an operator asks a dispatcher.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub enum Request {
        /// Queue a job; answered with its id and state.
        Submit(Box<Submit>),
        /// Every job the dispatcher holds, by id.
        List,
        /// One job, with its history and its offers.
        Show {
            /// The dispatcher's id of the job.
            job: i64,
        },
        /// Cancel a job (queued, offered or running).
        Cancel {
            /// The dispatcher's id of the job.
            job: i64,
            /// Why, for its history.
            reason: String,
        },
    }

    impl Request {
        /// Every kind chunk a request is asked on ([`Request::kind`]): what a secure
        /// fleet's operators may ask a dispatcher.
        pub const KINDS: [&'static str; 3] = ["submit", "jobs", "cancel"];

        /// The kind chunk of the dispatcher key it is asked on: `submit`, `jobs` (list and
        /// show: reading) or `cancel`, so that access control can say who may do which.
        pub fn kind(&self) -> &'static str {
            match self {
                Request::Submit(_) => "submit",
                Request::List | Request::Show { .. } => "jobs",
                Request::Cancel { .. } => "cancel",
            }
        }
    }

    /// A job to queue.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Submit {
        /// What the job requires.
        pub job: JobSpec,
        /// Which method its agent matches with.
        pub method: Method,
        /// Where the job is (`G^job_initial`, as the world laid it out); `None` for a job
        /// without a task, or one whose site the robots do not need.
        pub site: Option<super::to_robot::Site>,
        /// Higher goes first.
        pub priority: i32,
        /// The job must have been offered within this many ms of the dispatcher storing it;
        /// `None`: no deadline.
        pub deadline_in_ms: Option<u64>,
    }
}

/// From a dispatcher (`capmesh dispatch`) to an operator: the answers to
/// [`super::operator_to_dispatcher::Request`]s.
pub mod dispatcher_to_operator {
    use super::*;

    /// A dispatcher's answer.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub enum Reply {
        /// The job as it stands after a submit or a cancel.
        Job(JobSummary),
        /// Every job, by id.
        Jobs(Vec<JobSummary>),
        /// One job, with its history and offers.
        Detail(JobDetail),
        /// The request was refused (no such job, a job that cannot be cancelled, a job
        /// that is not valid), and why.
        Refused(String),
    }

    /// One job as the dispatcher holds it.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct JobSummary {
        /// The dispatcher's id of the job (not the spec's id, which many jobs share).
        pub job: i64,
        /// The spec's id (`job2`).
        pub spec_id: String,
        /// Its state: `queued`, `offered`, `running`, `done`, `failed` or `cancelled`.
        pub state: String,
        /// Higher goes first.
        pub priority: i32,
        /// Offers made of it so far.
        pub attempts: u32,
        /// The offer it is in flight under, if any.
        pub offer_id: Option<u64>,
        /// The robot responsible for it now (its agent), if it is in flight.
        pub robot: Option<String>,
        /// The last reason of its history (why it is where it is).
        pub reason: Option<String>,
        /// Unix time in ms: submitted.
        pub created_ms: i64,
        /// Unix time in ms: last changed.
        pub updated_ms: i64,
        /// Unix time in ms: the deadline, if any.
        pub deadline_ms: Option<i64>,
    }

    /// One job with everything that happened to it.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct JobDetail {
        /// The job.
        pub summary: JobSummary,
        /// Its transitions, in order.
        pub history: Vec<HistoryLine>,
        /// Its offers, oldest first.
        pub offers: Vec<OfferLine>,
    }

    /// One transition of a job.
    #[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
    pub struct HistoryLine {
        /// Unix time in ms.
        pub at_ms: i64,
        /// The state before (`None` for the submission).
        pub from: Option<String>,
        /// The state after.
        pub to: String,
        /// Why.
        pub reason: String,
    }

    /// One offer of a job.
    #[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
    pub struct OfferLine {
        /// The offer id the robots saw.
        pub offer_id: u64,
        /// The robot it went to.
        pub robot: String,
        /// Unix time in ms: offered.
        pub offered_ms: i64,
        /// Unix time in ms: ended (`None`: still open).
        pub ended_ms: Option<i64>,
    }
}
