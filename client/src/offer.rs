//! Offering a job to a robot and reading its Phase 1 record ([`crate::Client::offer`]).

use crate::{Client, ClientError};
use capmesh_protocol::messages::robot_to_observer::JobRecord;
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::{JobSpec, Message, Method};
use std::time::Duration;

/// How soon an offer that reached nobody is asked again ([`Client::offer`]).
pub const OFFER_RETRY: Duration = Duration::from_millis(100);

/// A first offer of `job` by `method` (no site, no history) under `offer_id`, which every
/// record of the job will carry.
pub fn new_offer(offer_id: u64, job: JobSpec, method: Method) -> JobOffer {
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
        let deadline = tokio::time::Instant::now() + timeout;
        let mut skipped = Vec::new();
        let mut asked = 0u32;
        loop {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            asked += 1;
            let mut replies =
                capmesh_mesh::call(&self.session, &self.keys.offer(agent), &message, left)
                    .await
                    .map_err(|reason| ClientError::Call {
                        what: format!("offer to {agent}"),
                        reason,
                    })?;
            let mut answered = false;
            while let Some(reply) = replies.recv_raw().await {
                answered = true;
                match reply.message {
                    Ok(Message::JobRecord(r))
                        if r.agent == agent && r.offer_id == job_offer.offer_id =>
                    {
                        return Ok(r)
                    }
                    Ok(Message::JobRecord(r)) => {
                        skipped.push(format!("a record of {} for offer {}", r.agent, r.offer_id))
                    }
                    Ok(other) => skipped.push(format!("a {} message", other.kind())),
                    Err(e) => skipped.push(format!("bytes that do not decode ({e})")),
                }
            }
            if answered || tokio::time::Instant::now() + OFFER_RETRY >= deadline {
                break;
            }
            tokio::time::sleep(OFFER_RETRY).await;
        }
        let mut detail = String::new();
        if asked > 1 {
            detail.push_str(&format!(", asked {asked} times"));
        }
        if !skipped.is_empty() {
            skipped.truncate(4);
            detail.push_str(&format!(" (skipped: {})", skipped.join("; ")));
        }
        Err(ClientError::NoAnswer {
            agent: agent.to_string(),
            timeout,
            detail,
        })
    }
}
