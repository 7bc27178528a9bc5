//! # capmesh-client
//!
//! The operator's side of a capmesh mesh, as mini-redis has its `Client`: one [`Client`] over
//! one zenoh session for everything a program that is not a robot does with the fleet.
//!
//! - **who is alive**: one liveliness subscriber with history, declared when the client is
//!   made ([`capmesh_mesh::presence::Presence`]): [`Client::live_robot_ids`],
//!   [`Client::wait_until_live`];
//! - **offer a job** on a robot's `offer` key and read its Phase 1 record
//!   ([`Client::offer`]);
//! - **follow it** to its one final record, re-offering it when its agent is lost with no
//!   successor ([`Client::subscribe_records`] before the offer, then [`Client::follow`]; see
//!   [`follow`]);
//! - **a job's site** in the world on the mesh (`capmesh world`): [`Client::lay_site`],
//!   [`Client::clear_site`], and the job's final record on its agent's `decision` key
//!   ([`Client::subscribe_decisions`], [`final_record`]);
//! - **a dispatcher** (`capmesh dispatch`): submit, list, show, cancel
//!   ([`Client::ask_dispatcher`]);
//! - **snapshots**: the current state of every robot and of the world, asked with a hello
//!   ([`Client::snapshots`]).
//!
//! Every call fails with one error type, [`ClientError`]. A call that can run long takes
//! its timeout, and [`Client::follow`] also a shutdown future: when it resolves first, the
//! call ends with [`ClientError::Shutdown`].
//!
//! `examples/offer_job.rs` is a dispatcher of one job, and `docs/client.md` shows it run
//! against a robot.
//!
//! ```ignore
//! let keys = Keys::new("capmesh")?;
//! let client = Client::open(config, keys, Duration::from_secs(10)).await?;
//! client.wait_until_live(&["M1".to_string()].into(), Duration::from_secs(10)).await?;
//! let record = client.offer("M1", &offer, Duration::from_secs(10)).await?;
//! ```

mod ask;
mod dispatch;
mod error;
pub mod follow;
mod offer;
mod site;

pub use error::ClientError;
pub use follow::{AnyLiveRobot, FollowOptions, Followed, Records, Reoffer};
pub use offer::OFFER_RETRY;
pub use site::{final_record, Decisions};

use capmesh_mesh::presence::Presence;
use capmesh_protocol::keys::Keys;
use capmesh_protocol::Message;
use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::Duration;
use zenoh::Session;

/// One zenoh session on a fleet's mesh, with the fleet's live robots kept up to date.
/// Cloning it is cheap: the clones share the session and the presence (for tasks that each
/// follow a job).
#[derive(Clone)]
pub struct Client {
    session: Session,
    keys: Keys,
    presence: Arc<Presence>,
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client")
            .field("fleet", &self.keys.fleet())
            .field("zid", &self.session.zid())
            .finish()
    }
}

impl Client {
    /// Opens a session of `config` (within `timeout`) on `keys`' fleet.
    pub async fn open(
        config: zenoh::Config,
        keys: Keys,
        timeout: Duration,
    ) -> Result<Client, ClientError> {
        let session = tokio::time::timeout(timeout, zenoh::open(config))
            .await
            .map_err(|_| ClientError::OpenTimeout { timeout })?
            .map_err(|e| ClientError::Open {
                reason: capmesh_mesh::tidy(&e.to_string()),
            })?;
        match Client::new(session.clone(), keys).await {
            Ok(client) => Ok(client),
            Err(e) => {
                let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
                Err(e)
            }
        }
    }

    /// A client over an open session (which it shares: closing either closes both).
    pub async fn new(session: Session, keys: Keys) -> Result<Client, ClientError> {
        let presence = Arc::new(Presence::declare(&session, &keys).await?);
        Ok(Client {
            session,
            keys,
            presence,
        })
    }

    /// The zenoh session (for what the client does not do itself).
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The fleet's key expressions.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// The fleet's live robots, kept up to date.
    pub fn presence(&self) -> &Presence {
        &self.presence
    }

    /// The robots whose liveliness tokens are on the mesh now, by id.
    pub fn live_robot_ids(&self) -> BTreeSet<String> {
        self.presence.live_robot_ids()
    }

    /// Waits until every robot of `robot_ids` is on the mesh, up to `timeout`.
    pub async fn wait_until_live(
        &self,
        robot_ids: &BTreeSet<String>,
        timeout: Duration,
    ) -> Result<(), ClientError> {
        self.presence
            .wait_until_live(robot_ids, timeout)
            .await
            .map_err(|missing| ClientError::NotLive {
                missing: missing.into_iter().collect(),
                timeout,
            })
    }

    /// Asks every robot and the world for their current state (a [`Message::Hello`] on
    /// every robot's `rpc` key and on the world's snapshot key) and returns the answers
    /// that decode, within `timeout` per key.
    pub async fn snapshots(&self, timeout: Duration) -> Vec<Message> {
        let mut answers = Vec::new();
        for key in [self.keys.rpc("*", "*"), self.keys.world_snapshot()] {
            let Ok(mut replies) =
                capmesh_mesh::call(&self.session, &key, &Message::Hello, timeout).await
            else {
                continue;
            };
            while let Some(reply) = replies.recv_raw().await {
                if let Ok(message) = reply.message {
                    answers.push(message);
                }
            }
        }
        answers
    }

    /// Closes the session (within `timeout`; a session that does not close in time is
    /// left to zenoh), for every clone.
    pub async fn close(self, timeout: Duration) {
        let _ = tokio::time::timeout(timeout, self.session.close()).await;
    }
}
