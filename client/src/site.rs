//! A job's site in the world on the mesh (`capmesh world`, or a simulation's world): laid
//! out before the offer, cleared after the job, and the job's final record read from its
//! agent's `decision` key in between.

use crate::{Client, ClientError};
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus};
use capmesh_protocol::messages::to_world::{ClearSite, LaySite, SiteLaid};
use capmesh_protocol::{JobSpec, Message};
use std::time::Duration;

/// A subscriber to one robot's records ([`Client::subscribe_decisions`]).
pub type Decisions =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

impl Client {
    /// Asks the world on this mesh to lay out `job`'s site near robot `near`, within
    /// `timeout`.
    pub async fn lay_site(
        &self,
        job: &JobSpec,
        near: &str,
        timeout: Duration,
    ) -> Result<SiteLaid, ClientError> {
        let key = self.keys.world_site();
        let deadline = tokio::time::Instant::now() + timeout;
        let no_world = |how, within| ClientError::NoWorld {
            how,
            key: key.clone(),
            within,
            timeout,
            fleet: self.keys.fleet().to_string(),
        };
        // A site request is not idempotent (it lays out the next site): ask once, when the
        // world's queryable is known to this session.
        if !self.wait_for_queryable(&key, deadline).await {
            return Err(no_world("serves", ": nothing answered"));
        }
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        let request = Message::LaySite(LaySite {
            job: job.clone(),
            near: Some(near.to_string()),
        });
        let mut replies = capmesh_mesh::call(
            &self.session,
            &key,
            &request,
            left.max(Duration::from_millis(1)),
        )
        .await
        .map_err(|reason| ClientError::Call {
            what: format!("cannot ask the world on {key}"),
            reason,
        })?;
        let drops = capmesh_mesh::DropCounter::default();
        replies
            .first(&drops, |m| match m {
                Message::SiteLaid(laid) => Some(laid),
                _ => None,
            })
            .await
            .ok_or_else(|| no_world("answered on", ""))
    }

    /// Polls a querier's matching status until some queryable serves `key`, or the
    /// deadline.
    async fn wait_for_queryable(&self, key: &str, deadline: tokio::time::Instant) -> bool {
        let declared =
            tokio::time::timeout_at(deadline, self.session.declare_querier(key.to_string()));
        let querier = match declared.await {
            Ok(Ok(q)) => q,
            _ => return false,
        };
        loop {
            if let Ok(Ok(status)) =
                tokio::time::timeout_at(deadline, querier.matching_status()).await
            {
                if status.matching() {
                    return true;
                }
            }
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Asks the world to clear a site (best effort: a world that is gone has no site to
    /// clear); whether it said it did.
    pub async fn clear_site(&self, prefix: &str, timeout: Duration) -> bool {
        let request = Message::ClearSite(ClearSite {
            prefix: prefix.to_string(),
        });
        let key = self.keys.world_site();
        let Ok(mut replies) = capmesh_mesh::call(&self.session, &key, &request, timeout).await
        else {
            return false;
        };
        let drops = capmesh_mesh::DropCounter::default();
        replies
            .first(&drops, |m| matches!(m, Message::Ack).then_some(()))
            .await
            .is_some()
    }

    /// Subscribes to robot `agent`'s records (its `decision` key): declare it before the
    /// offer, so that no record slips by, and read the final one with [`final_record`].
    pub async fn subscribe_decisions(&self, agent: &str) -> Result<Decisions, ClientError> {
        self.session
            .declare_subscriber(self.keys.decision(agent))
            .await
            .map_err(|e| ClientError::Subscribe {
                what: "decision subscriber",
                reason: capmesh_mesh::tidy(&e.to_string()),
            })
    }
}

/// Waits on `decisions` (a subscriber on the agent's `decision` key, declared before the
/// offer) for `job`'s final record: `done` or `failed`, within `timeout`.
pub async fn final_record(
    decisions: &Decisions,
    job: &str,
    timeout: Duration,
) -> Result<JobRecord, ClientError> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let sample = tokio::time::timeout_at(deadline, decisions.recv_async())
            .await
            .map_err(|_| ClientError::NoFinalRecord {
                job: job.to_string(),
                timeout,
            })?
            .map_err(|_| ClientError::SubscriberClosed {
                what: "decision subscriber",
            })?;
        if let Ok(Message::JobRecord(r)) =
            capmesh_protocol::wire::decode(&sample.payload().to_bytes())
        {
            if r.job == job && r.status != JobStatus::Committed {
                return Ok(r);
            }
        }
    }
}
