//! Writes the seed corpus of `wire_decode`: one well-formed encoding of the messages a robot
//! receives most (job offers, Phase 1 requests and answers, acceptances, releases, statuses)
//! and the world's site requests,
//! so the fuzzer starts from real structure. Run from `fuzz/`:
//! `cargo +nightly run --bin seed_corpus -- corpus/wire_decode`.

use capmesh_protocol::messages::agent_to_neighbour::{Accept, Ask, Release, Renew, Routed};
use capmesh_protocol::messages::neighbour_to_agent::{
    AcceptAck, Answer, DeclineReason, Leave, Response,
};
use capmesh_protocol::messages::robot_to_observer::{Led, RobotState, Status};
use capmesh_protocol::messages::to_robot::{HandOver, JobOffer};
use capmesh_protocol::messages::to_world::{ClearSite, LaySite};
use capmesh_protocol::wire::{encode, Message};
use capmesh_protocol::{
    AssemblyOffer, CapabilityRequest, CapabilityRow, CapabilityRows, Component, ConfigurationReply,
    Domain, FavorGrant, FavorRequest, JobSpec, Method, RobotModel, RobotSpec, TaskSpec,
    WorkingMode,
};

fn robot() -> RobotSpec {
    RobotSpec {
        id: "M1".into(),
        battery_pct: 90.0,
        model: RobotModel {
            name: "M".into(),
            height_units: 3,
            ports: 2,
            collaborability_level: 1,
            collaborability_types: vec![1],
            speed_units_per_s: 1.0,
            components: vec![Component {
                domain: Domain::Manipulation,
                level: 1,
                kind: 1,
                count: 2,
                position: [1, 3, 1],
            }],
        },
    }
}

fn rows() -> CapabilityRows {
    CapabilityRows {
        rows: vec![CapabilityRow {
            domain: Domain::Perception,
            level: 3,
            quantity: 1,
            position: [1, 1, 1],
        }],
    }
}

fn main() -> std::io::Result<()> {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "corpus/wire_decode".into());
    std::fs::create_dir_all(&dir)?;
    let job = JobSpec {
        id: "job1".into(),
        description: String::new(),
        levels: Default::default(),
        requirements: robot().model.components,
        task: None,
    };
    let routed = |ask| Routed {
        ask,
        hops_left: 1,
        budget_ms: 500,
        path: vec!["M1".into()],
        asked: vec!["lab".into()],
    };
    let offer = JobOffer {
        offer_id: 1,
        job: job.clone(),
        method: Method::Passive,
        chain: false,
        mode: Some(WorkingMode::Solo),
        site: None,
        handed_over_by: None,
        history: vec!["taken over by S1 after M2 was lost".into()],
    };
    let messages = [
        Message::JobOffer(offer.clone()),
        Message::JobOffer(JobOffer {
            handed_over_by: Some(HandOver {
                agent: "M2".into(),
                token: 0x0fed_cba9_8765_4321,
            }),
            ..offer.clone()
        }),
        Message::Ask(routed(Ask::Favor(FavorRequest {
            request_id: 7,
            agent: "M1".into(),
            job: "job1".into(),
            c_job: rows(),
            c_req: Some(rows()),
            assembly: Some(AssemblyOffer {
                collaborability_level: 1,
                collaborability_types: vec![1],
            }),
            chain: true,
        }))),
        Message::Ask(routed(Ask::Capability(CapabilityRequest {
            request_id: 8,
            agent: "M1".into(),
        }))),
        Message::Answer(Response {
            answer: Answer::Grant(FavorGrant {
                request_id: 7,
                c_fav: rows(),
                covers_job: false,
                covers_req: true,
                covers_part: false,
                helper: robot(),
            }),
            token: 0x1234_5678_9abc_def0,
        }),
        Message::Answer(Response {
            answer: Answer::Configuration(ConfigurationReply {
                request_id: 8,
                robot: robot(),
            }),
            token: 99,
        }),
        Message::Answer(Response {
            answer: Answer::Decline {
                request_id: 8,
                robot: "S1".into(),
                reason: DeclineReason::Held,
            },
            token: 0,
        }),
        Message::Accept(Accept {
            request_id: 7,
            agent: "M1".into(),
            token: 0x1234_5678_9abc_def0,
            offer,
            mode: WorkingMode::Assembly,
            stack: vec!["M1".into(), "O1".into()],
            executes: true,
        }),
        Message::AcceptAck(AcceptAck {
            request_id: 7,
            robot: "O1".into(),
            accepted: true,
        }),
        Message::Release(Release {
            request_id: 7,
            agent: "M1".into(),
            token: 0x1234_5678_9abc_def0,
        }),
        Message::Renew(Renew {
            agent: "M1".into(),
            token: 0x1234_5678_9abc_def0,
        }),
        Message::Leave(Leave {
            robot: "O1".into(),
            agent: "M1".into(),
            token: 0x1234_5678_9abc_def0,
            reason: "battery at 20%".into(),
        }),
        Message::Status(Status {
            robot: "M1".into(),
            state: RobotState::Idle,
            led: Led::Green,
            pose: [1.0, 2.0, 0.5],
            battery_pct: 90.0,
            team_of: None,
        }),
        Message::Ack,
        Message::Hello,
        Message::LaySite(LaySite {
            job: JobSpec {
                task: Some(TaskSpec {
                    boxes: 2,
                    hot_boxes: 1,
                    table_height_units: 1.0,
                }),
                ..job.clone()
            },
            near: Some("M1".into()),
        }),
        Message::ClearSite(ClearSite {
            prefix: "job1#1".into(),
        }),
    ];
    for (i, m) in messages.iter().enumerate() {
        let bytes = encode(m).expect("a seed encodes");
        std::fs::write(format!("{dir}/seed-{i:02}-{}", m.kind()), bytes)?;
    }
    Ok(())
}
