//! Offering a job to a robot and reading its Phase 1 record ([`crate::Client::offer`]).

use crate::ask::{ask_until_answered, Unanswered};
use crate::{Client, ClientError};
use capmesh_protocol::messages::robot_to_observer::{JobRecord, OfferFate};
use capmesh_protocol::messages::to_robot::{JobOffer, WhatBecameOf};
use capmesh_protocol::Message;
use std::time::Duration;

/// How soon an offer that reached nobody is asked again ([`Client::offer`]).
pub const OFFER_RETRY: Duration = Duration::from_millis(100);

impl Client {
    /// Offers a job to robot `agent` and waits for the Phase 1 outcome: the first reply
    /// that is `agent`'s record of this offer. Replies that do not decode, of another kind,
    /// or from another robot or offer (a forger answering on the robot's key) are skipped
    /// and counted; the offer fails only when no such record comes within `timeout`.
    ///
    /// An offer that reaches nobody (the query ends at once with no reply: no queryable on
    /// the robot's offer key is known yet where the query was routed, as just after the
    /// robot joined) is asked again every [`OFFER_RETRY`] until `timeout`. A robot that gets
    /// an offer always answers it, so an offer that ended with no reply was not received,
    /// and asking again cannot hand it over twice.
    pub async fn offer(
        &self,
        agent: &str,
        job_offer: &JobOffer,
        timeout: Duration,
    ) -> Result<JobRecord, ClientError> {
        let message = Message::JobOffer(job_offer.clone());
        let what = || format!("offer to {agent}");
        self.ask_on_offer_key(agent, &message, timeout, what, |m| match m {
            Message::JobRecord(r) if r.agent == agent && r.offer_id == job_offer.offer_id => Ok(r),
            Message::JobRecord(r) => {
                Err(format!("a record of {} for offer {}", r.agent, r.offer_id))
            }
            other => Err(format!("a {} message", other.kind())),
        })
        .await
    }

    /// Asks robot `agent` what became of offer `offer_id` of job `job` (an operator's offer:
    /// one made on its `offer` key), on that same key: the first answer of `agent` about that
    /// offer ([`OfferFate`]: never seen, running, finished with its final record, or the
    /// question refused). Replies that do not decode, of another kind, or about another
    /// robot or offer are skipped; no answer within `timeout` (the robot is gone, or a robot
    /// of an older build that does not know the question) is [`ClientError::NoAnswer`].
    pub async fn what_became_of(
        &self,
        agent: &str,
        offer_id: u64,
        job: &str,
        timeout: Duration,
    ) -> Result<OfferFate, ClientError> {
        let message = Message::WhatBecameOf(WhatBecameOf {
            offer_id,
            job: job.to_string(),
        });
        let what = || format!("question to {agent} about offer {offer_id}");
        self.ask_on_offer_key(agent, &message, timeout, what, |m| match m {
            Message::OfferFate(f) if f.robot == agent && f.offer_id == offer_id && f.job == job => {
                Ok(f)
            }
            Message::OfferFate(f) => Err(format!(
                "an answer of {} about offer {} of {}",
                f.robot, f.offer_id, f.job
            )),
            other => Err(format!("a {} message", other.kind())),
        })
        .await
    }

    /// Asks `message` on robot `agent`'s `offer` key until a reply `wanted` takes
    /// ([`ask_until_answered`]); none within `timeout` is [`ClientError::NoAnswer`].
    async fn ask_on_offer_key<T>(
        &self,
        agent: &str,
        message: &Message,
        timeout: Duration,
        what: impl Fn() -> String,
        wanted: impl FnMut(Message) -> Result<T, String>,
    ) -> Result<T, ClientError> {
        let key = self.keys.offer(agent);
        let asked = ask_until_answered(&self.session, &key, message, timeout, what, wanted).await?;
        asked.map_err(|Unanswered { detail }| ClientError::NoAnswer {
            agent: agent.to_string(),
            timeout,
            detail,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use capmesh_mesh::Topology;
    use capmesh_protocol::keys::Keys;
    use capmesh_protocol::{Component, Domain, JobSpec, Method};

    fn job() -> JobSpec {
        JobSpec {
            id: "job2".into(),
            description: String::new(),
            levels: Default::default(),
            requirements: vec![Component {
                domain: Domain::Locomotion,
                level: 1,
                kind: 1,
                count: 1,
                position: [1, 1, 1],
            }],
            task: None,
        }
    }

    /// A robot `R1` that answers every offer with a forged record first (another robot's),
    /// then its own: the client skips the first and takes the second; an offer to a robot
    /// that is not there is no answer, within its timeout.
    #[tokio::test(flavor = "multi_thread")]
    async fn the_robots_own_record_is_taken_and_a_missing_robot_is_no_answer() {
        let keys = Keys::new("client-test").unwrap();
        let endpoint = format!("tcp/127.0.0.1:{}", capmesh_mesh::free_local_port().unwrap());
        let robot_topology = Topology::Peer {
            listen: vec![endpoint.clone()],
            connect: Vec::new(),
            multicast: false,
        };
        let robot = zenoh::open(robot_topology.config().unwrap()).await.unwrap();
        let queryable = robot.declare_queryable(keys.offer("R1")).await.unwrap();
        let _token = robot.liveliness().declare_token(keys.alive("R1")).await;
        tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                let bytes = query.payload().map(|p| p.to_bytes().to_vec());
                let Some(Ok(Message::JobOffer(offer))) =
                    bytes.map(|b| capmesh_protocol::wire::decode(&b))
                else {
                    continue;
                };
                let forged = Message::JobRecord(JobRecord::failed_offer(&offer, "X1"));
                let own = Message::JobRecord(JobRecord::failed_offer(&offer, "R1"));
                capmesh_mesh::reply(&query, &forged).await.unwrap();
                capmesh_mesh::reply(&query, &own).await.unwrap();
            }
        });
        let operator_topology = Topology::Peer {
            listen: Vec::new(),
            connect: vec![endpoint],
            multicast: false,
        };
        let within = Duration::from_secs(10);
        let client = Client::open(operator_topology.config().unwrap(), keys, within)
            .await
            .unwrap();
        client
            .wait_until_live(&["R1".to_string()].into(), within)
            .await
            .unwrap();
        let offer = JobOffer::new(7, job(), Method::Passive);
        let record = client.offer("R1", &offer, within).await.unwrap();
        assert_eq!((record.agent.as_str(), record.offer_id), ("R1", 7));
        let missing = client
            .offer("R9", &offer, Duration::from_millis(300))
            .await
            .unwrap_err();
        assert!(
            matches!(&missing, ClientError::NoAnswer { agent, .. } if agent == "R9"),
            "{missing}"
        );
        client.close(within).await;
    }
}
