//! The one encoding of the whole protocol: a 4-byte header (`CM` and the protocol version,
//! little endian) followed by the bincode 2 encoding of a [`Message`], with a size limit on
//! both sides. A message of another version, or one that does not decode, is an error the
//! receiver logs, counts and drops; it never panics and never allocates what a forged
//! length claims.

use crate::messages::{
    agent_to_neighbour, dispatcher_to_operator, driver_to_robot, neighbour_to_agent,
    operator_to_dispatcher, robot_to_driver, robot_to_observer, team, to_robot, to_world,
};
use serde::{Deserialize, Serialize};

/// Bumped on every incompatible change of [`Message`]'s encoding, not of the key layout.
/// Issue 20 (a lean robot: offers on `robot/<id>/offer/*`, favor rounds asked on every scope
/// of the neighbourhood, `Routed::asked` holding every scope asked) changed keys only: the
/// messages encode as before, and a robot of an older layout cannot reach a newer one
/// anyway (their keys do not meet), so the version stays, and so do the fuzz corpus's bytes.
pub const PROTOCOL_VERSION: u16 = 5;

/// The first two bytes of every capmesh message.
pub const MAGIC: [u8; 2] = *b"CM";

/// The largest message capmesh sends or accepts, header included.
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024;

const HEADER_BYTES: usize = 4;

/// Everything that travels on the mesh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// A job for a robot.
    JobOffer(to_robot::JobOffer),
    /// A Phase 1 request on a neighbourhood scope.
    Ask(agent_to_neighbour::Routed),
    /// An answer to an [`Message::Ask`], with the token of the hold it grants.
    Answer(neighbour_to_agent::Response),
    /// The agent accepts a helper.
    Accept(agent_to_neighbour::Accept),
    /// The helper's answer to an acceptance.
    AcceptAck(neighbour_to_agent::AcceptAck),
    /// A helper is free again.
    Release(agent_to_neighbour::Release),
    /// A helper leaves its team.
    Leave(neighbour_to_agent::Leave),
    /// A robot's state.
    Status(robot_to_observer::Status),
    /// A Phase 1 outcome (also the reply to a job offer).
    JobRecord(robot_to_observer::JobRecord),
    /// A plain acknowledgement.
    Ack,
    /// An action for a robot's body.
    Act(robot_to_driver::Act),
    /// How an action ended.
    Outcome(driver_to_robot::Outcome),
    /// A body's state.
    Body(driver_to_robot::Body),
    /// The world, for observers.
    Snapshot(driver_to_robot::Snapshot),
    /// The agent hands a step to a member.
    Perform(team::Perform),
    /// A member's answer to a [`Message::Perform`].
    Performed(team::Performed),
    /// ODKG updates shared in a team.
    Shared(team::Shared),
    /// Something that happened on a robot.
    Event(robot_to_observer::Event),
    /// An observer that just joined asks for the current state (a `get` on every robot's
    /// `rpc` key and on the world's `snapshot` key): a robot answers with its
    /// [`Message::Status`], the physics stub with [`Message::Snapshot`]s of the whole world.
    Hello,
    /// The agent renews a helper's membership of its team.
    Renew(agent_to_neighbour::Renew),
    // Appended after version 4's variants, which keep their encodings: a peer without them
    // drops these as malformed and reads everything else as before.
    /// Lay out a job's site in the world (`capmesh world`).
    LaySite(to_world::LaySite),
    /// The world's answer to a [`Message::LaySite`].
    SiteLaid(to_world::SiteLaid),
    /// Clear a job's site from the world.
    ClearSite(to_world::ClearSite),
    // Appended after version 5's variants (issue 22, the dispatcher), which keep their
    // encodings: a peer without them drops these as malformed, so the version stays.
    /// An operator asks a dispatcher (`capmesh submit`, `capmesh jobs`).
    DispatchRequest(operator_to_dispatcher::Request),
    /// A dispatcher's answer to a [`Message::DispatchRequest`].
    DispatchReply(dispatcher_to_operator::Reply),
    /// What became of an offer (a dispatcher asks the robot it offered a job to).
    WhatBecameOf(to_robot::WhatBecameOf),
    /// A robot's answer to a [`Message::WhatBecameOf`].
    OfferFate(robot_to_observer::OfferFate),
}

impl Message {
    /// The robot a request says it comes from, where it names one: an acceptance's,
    /// renewal's, release's or step's agent, a leave's helper, a hand-over's agent, a favor
    /// request's last hop (its agent, or the neighbour that passed it on). The receiver
    /// holds it against the robot that asked (`keys::Keys::sender_of`). `None` for what
    /// anyone may ask (a job offer from an operator, `Hello`) and for every reply.
    pub fn sender(&self) -> Option<&str> {
        match self {
            Message::Accept(a) => Some(&a.agent),
            Message::Renew(r) => Some(&r.agent),
            Message::Release(r) => Some(&r.agent),
            Message::Perform(p) => Some(&p.agent),
            Message::Leave(l) => Some(&l.robot),
            Message::JobOffer(o) => o.handed_over_by.as_ref().map(|h| h.agent.as_str()),
            Message::Ask(routed) => Some(
                routed
                    .path
                    .last()
                    .map_or(routed.ask.agent(), String::as_str),
            ),
            _ => None,
        }
    }

    /// A short name for logs and drop counters.
    pub fn kind(&self) -> &'static str {
        match self {
            Message::JobOffer(_) => "job_offer",
            Message::Ask(_) => "ask",
            Message::Answer(_) => "answer",
            Message::Accept(_) => "accept",
            Message::AcceptAck(_) => "accept_ack",
            Message::Release(_) => "release",
            Message::Leave(_) => "leave",
            Message::Status(_) => "status",
            Message::JobRecord(_) => "job_record",
            Message::Ack => "ack",
            Message::Act(_) => "act",
            Message::Outcome(_) => "outcome",
            Message::Body(_) => "body",
            Message::Snapshot(_) => "snapshot",
            Message::Perform(_) => "perform",
            Message::Performed(_) => "performed",
            Message::Shared(_) => "shared",
            Message::Event(_) => "event",
            Message::Hello => "hello",
            Message::Renew(_) => "renew",
            Message::LaySite(_) => "lay_site",
            Message::SiteLaid(_) => "site_laid",
            Message::ClearSite(_) => "clear_site",
            Message::DispatchRequest(_) => "dispatch_request",
            Message::DispatchReply(_) => "dispatch_reply",
            Message::WhatBecameOf(_) => "what_became_of",
            Message::OfferFate(_) => "offer_fate",
        }
    }
}

/// Why bytes are not a message this peer can use.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Larger than [`MAX_MESSAGE_BYTES`].
    #[error("message of {len} bytes exceeds the {max}-byte limit")]
    TooLarge {
        /// Its size.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// No capmesh header.
    #[error("not a capmesh message ({len} bytes, no `CM` header)")]
    NotCapmesh {
        /// Its size.
        len: usize,
    },
    /// Another protocol version: an incompatible peer.
    #[error("protocol version {theirs}, this peer speaks {ours}")]
    Version {
        /// The sender's version.
        theirs: u16,
        /// Ours.
        ours: u16,
    },
    /// The header is right but the body does not decode.
    #[error("malformed message body: {0}")]
    Malformed(String),
}

impl WireError {
    /// A short name for drop counters.
    pub fn kind(&self) -> &'static str {
        match self {
            WireError::TooLarge { .. } => "too_large",
            WireError::NotCapmesh { .. } => "not_capmesh",
            WireError::Version { .. } => "version",
            WireError::Malformed(_) => "malformed",
        }
    }
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_MESSAGE_BYTES>()
}

/// Encodes a message (header and body). Fails only if the message is larger than the
/// limit, which the receiver would refuse anyway.
pub fn encode(message: &Message) -> Result<Vec<u8>, WireError> {
    let mut out = Vec::with_capacity(256);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    let body = bincode::serde::encode_to_vec(message, config())
        .map_err(|e| WireError::Malformed(e.to_string()))?;
    out.extend_from_slice(&body);
    if out.len() > MAX_MESSAGE_BYTES {
        return Err(WireError::TooLarge {
            len: out.len(),
            max: MAX_MESSAGE_BYTES,
        });
    }
    Ok(out)
}

/// Decodes a message, checking size, header, version and that the body is used whole.
pub fn decode(bytes: &[u8]) -> Result<Message, WireError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(WireError::TooLarge {
            len: bytes.len(),
            max: MAX_MESSAGE_BYTES,
        });
    }
    if bytes.len() < HEADER_BYTES || bytes[..2] != MAGIC {
        return Err(WireError::NotCapmesh { len: bytes.len() });
    }
    let theirs = u16::from_le_bytes([bytes[2], bytes[3]]);
    if theirs != PROTOCOL_VERSION {
        return Err(WireError::Version {
            theirs,
            ours: PROTOCOL_VERSION,
        });
    }
    let (message, used): (Message, usize) =
        bincode::serde::decode_from_slice(&bytes[HEADER_BYTES..], config())
            .map_err(|e| WireError::Malformed(e.to_string()))?;
    if used != bytes.len() - HEADER_BYTES {
        return Err(WireError::Malformed(format!(
            "{} trailing byte(s)",
            bytes.len() - HEADER_BYTES - used
        )));
    }
    Ok(message)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::favor::CapabilityRequest;
    use crate::messages::agent_to_neighbour::{Ask, Routed};

    fn ask() -> Message {
        Message::Ask(Routed {
            ask: Ask::Capability(CapabilityRequest {
                request_id: 42,
                agent: "M3".into(),
            }),
            hops_left: 2,
            budget_ms: 250,
            path: vec!["M3".into()],
            asked: vec!["c1_1".into()],
        })
    }

    #[test]
    fn round_trip() {
        let bytes = encode(&ask()).unwrap();
        assert_eq!(&bytes[..4], &[b'C', b'M', PROTOCOL_VERSION as u8, 0]);
        assert_eq!(decode(&bytes).unwrap(), ask());
    }

    #[test]
    fn other_versions_and_garbage_are_told_apart() {
        let mut bytes = encode(&ask()).unwrap();
        bytes[2] = 9;
        assert_eq!(
            decode(&bytes),
            Err(WireError::Version {
                theirs: 9,
                ours: PROTOCOL_VERSION
            })
        );
        assert_eq!(decode(b"hello"), Err(WireError::NotCapmesh { len: 5 }));
        assert_eq!(decode(b""), Err(WireError::NotCapmesh { len: 0 }));
        let mut truncated = encode(&ask()).unwrap();
        truncated.truncate(8);
        assert_eq!(decode(&truncated).unwrap_err().kind(), "malformed");
        let mut trailing = encode(&ask()).unwrap();
        trailing.push(0);
        assert_eq!(decode(&trailing).unwrap_err().kind(), "malformed");
    }

    #[test]
    fn site_messages_round_trip_and_keep_version_4_encodings() {
        use crate::messages::to_world::{ClearSite, LaySite, SiteLaid};
        use crate::model::{Component, Domain, JobSpec, TaskSpec};
        // Appended variants: the ones before them encode as they did (`Hello` is the 19th).
        assert_eq!(encode(&Message::Hello).unwrap()[4..], [18]);
        let job = JobSpec {
            id: "job2".into(),
            description: String::new(),
            requirements: vec![Component {
                domain: Domain::Manipulation,
                level: 1,
                kind: 1,
                count: 1,
                position: [1, 1, 1],
            }],
            levels: Default::default(),
            task: Some(TaskSpec {
                boxes: 2,
                hot_boxes: 0,
                table_height_units: 1.0,
            }),
        };
        let lay = LaySite {
            job: job.clone(),
            near: Some("S2".into()),
        };
        lay.validate().unwrap();
        let mut no_task = lay.clone();
        no_task.job.task = None;
        assert_eq!(no_task.validate().unwrap_err().field, "job.task");
        let mut bad_near = lay.clone();
        bad_near.near = Some(String::new());
        assert_eq!(bad_near.validate().unwrap_err().field, "near");
        let mut bad_job = lay.clone();
        bad_job.job.requirements.clear();
        assert_eq!(bad_job.validate().unwrap_err().field, "job.requirements");
        for m in [
            Message::LaySite(lay),
            Message::SiteLaid(SiteLaid {
                prefix: "job2#1".into(),
                site: None,
                error: Some("no task".into()),
            }),
            Message::ClearSite(ClearSite {
                prefix: "job2#1".into(),
            }),
        ] {
            assert_eq!(decode(&encode(&m).unwrap()).unwrap(), m, "{}", m.kind());
        }
    }

    #[test]
    fn dispatch_messages_round_trip_and_keep_version_5_encodings() {
        use crate::messages::dispatcher_to_operator::{
            HistoryLine, JobDetail, JobSummary, OfferLine, Reply,
        };
        use crate::messages::operator_to_dispatcher::{Request, Submit};
        use crate::model::{Component, Domain, JobSpec};
        // Appended variants: the ones before them encode as they did.
        assert_eq!(encode(&Message::Hello).unwrap()[4..], [18]);
        let clear = Message::ClearSite(to_world::ClearSite { prefix: "j".into() });
        assert_eq!(encode(&clear).unwrap()[4], 22);
        let job = JobSpec {
            id: "job2".into(),
            description: String::new(),
            requirements: vec![Component {
                domain: Domain::Locomotion,
                level: 1,
                kind: 1,
                count: 1,
                position: [1, 1, 1],
            }],
            levels: Default::default(),
            task: None,
        };
        let summary = JobSummary {
            job: 7,
            spec_id: "job2".into(),
            state: "running".into(),
            priority: -3,
            attempts: 2,
            offer_id: Some(12),
            robot: Some("S2".into()),
            reason: Some("committed, S2 responsible".into()),
            created_ms: 1_700_000_000_000,
            updated_ms: 1_700_000_000_500,
            deadline_ms: None,
        };
        let requests = [
            Request::Submit(Box::new(Submit {
                job,
                method: crate::Method::Active,
                site: None,
                priority: 5,
                deadline_in_ms: Some(60_000),
            })),
            Request::List,
            Request::Show { job: 7 },
            Request::Cancel {
                job: 7,
                reason: "operator".into(),
            },
        ];
        let kinds: Vec<&str> = requests.iter().map(Request::kind).collect();
        assert_eq!(kinds, ["submit", "jobs", "jobs", "cancel"]);
        assert!(
            kinds.iter().all(|k| Request::KINDS.contains(k)),
            "{kinds:?}"
        );
        assert!(Request::KINDS.iter().all(|k| kinds.contains(k)));
        let replies = [
            Reply::Job(summary.clone()),
            Reply::Jobs(vec![summary.clone(), summary.clone()]),
            Reply::Detail(JobDetail {
                summary,
                history: vec![HistoryLine {
                    at_ms: 1,
                    from: None,
                    to: "queued".into(),
                    reason: "submitted".into(),
                }],
                offers: vec![OfferLine {
                    offer_id: 12,
                    robot: "S2".into(),
                    offered_ms: 2,
                    ended_ms: None,
                }],
            }),
            Reply::Refused("no job 9".into()),
        ];
        let messages = requests
            .into_iter()
            .map(Message::DispatchRequest)
            .chain(replies.into_iter().map(Message::DispatchReply));
        for m in messages {
            let bytes = encode(&m).unwrap();
            assert_eq!(decode(&bytes).unwrap(), m, "{}", m.kind());
            assert_eq!(m.sender(), None, "anyone may ask; the key says who");
            // A peer of version 5 without these variants: the variant's tag is past its
            // last, so it is malformed there, not something else.
            assert!(bytes[4] >= 23, "{}", m.kind());
        }
    }

    #[test]
    fn offer_questions_round_trip_after_the_dispatch_messages() {
        use crate::messages::robot_to_observer::{Fate, JobRecord, JobStatus, OfferFate};
        use crate::messages::to_robot::{JobOffer, WhatBecameOf};
        use crate::model::JobSpec;
        let question = WhatBecameOf {
            offer_id: 12,
            job: "job2".into(),
        };
        assert!(question.validate().is_ok());
        let empty = WhatBecameOf {
            offer_id: 12,
            job: " ".into(),
        };
        assert!(empty.validate().is_err());
        let spec = JobSpec {
            id: "job2".into(),
            description: String::new(),
            requirements: Vec::new(),
            levels: Default::default(),
            task: None,
        };
        let mut done =
            JobRecord::failed_offer(&JobOffer::new(12, spec, crate::Method::Passive), "S2");
        done.status = JobStatus::Done;
        let fates = [
            Fate::NeverSeen,
            Fate::Running(None),
            Fate::Running(Some(Box::new(done.clone()))),
            Fate::Finished(Box::new(done)),
            Fate::Refused("job: must not be empty".into()),
        ];
        let messages =
            std::iter::once(Message::WhatBecameOf(question)).chain(fates.into_iter().map(|fate| {
                Message::OfferFate(OfferFate {
                    robot: "S2".into(),
                    offer_id: 12,
                    job: "job2".into(),
                    fate,
                })
            }));
        for m in messages {
            let bytes = encode(&m).unwrap();
            assert_eq!(decode(&bytes).unwrap(), m, "{}", m.kind());
            assert_eq!(m.sender(), None);
            // Appended after the dispatch messages (tags 23 and 24), which keep theirs.
            assert!(bytes[4] >= 25, "{}", m.kind());
        }
    }

    #[test]
    fn forged_lengths_do_not_allocate() {
        // A path vector claiming u64::MAX entries: bincode's limit refuses it instead of
        // allocating.
        let mut bytes = MAGIC.to_vec();
        bytes.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
        bytes.push(1); // variant Ask
        bytes.push(1); // Ask::Capability
        bytes.push(42); // request_id
        bytes.push(0); // agent: empty string
        bytes.push(2); // hops_left
        bytes.push(250); // budget_ms
        bytes.push(253); // varint marker: a u64 follows
        bytes.extend_from_slice(&u64::MAX.to_le_bytes());
        assert_eq!(decode(&bytes).unwrap_err().kind(), "malformed");
        let huge = vec![0u8; MAX_MESSAGE_BYTES + 1];
        assert_eq!(decode(&huge).unwrap_err().kind(), "too_large");
    }
}
