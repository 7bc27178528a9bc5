//! Who is on the mesh: one liveliness subscriber on a fleet's `alive/*` keys, declared once
//! with history (the tokens already there arrive first, then every token that comes or goes),
//! keeping the set of live robot ids up to date.
//!
//! Every program that needs to know which robots are up (the operator's client, a robot
//! waiting for its helpers) subscribes once here instead of asking `get(alive/*)` again and
//! again:
//!
//! ```ignore
//! let presence = Presence::declare(&session, &keys).await?;
//! presence.wait_until_live(&["M1".to_string()].into(), Duration::from_secs(10)).await?;
//! let live_robot_ids = presence.live_robot_ids();
//! presence.wait_until_gone("M1").await; // its session closed, or its lease ran out
//! ```
//!
//! The history arrives asynchronously: right after [`Presence::declare`] the set may still
//! be filling. Wait for what is needed ([`Presence::wait_until_live`]) or for the set to be
//! quiet ([`Presence::wait_until_settled`]) rather than reading it at once.

use capmesh_protocol::keys::Keys;
use std::collections::BTreeSet;
use std::time::Duration;
use tokio::sync::watch;
use zenoh::sample::SampleKind;
use zenoh::Session;

/// The liveliness subscriber could not be declared.
#[derive(Debug, thiserror::Error)]
#[error("cannot subscribe to the robots' liveliness on {key}: {reason}")]
pub struct PresenceError {
    /// The key expression subscribed to.
    pub key: String,
    /// What zenoh said.
    pub reason: String,
}

/// The live robots of one fleet, kept up to date by one liveliness subscriber; undeclared
/// when dropped.
pub struct Presence {
    live_robot_ids: watch::Receiver<BTreeSet<String>>,
    /// For [`Presence::wait_until_live`]'s asking again (see there).
    found: watch::Sender<BTreeSet<String>>,
    session: Session,
    keys: Keys,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

/// How often [`Presence::wait_until_live`] asks again for the robots still missing.
const ASK_AGAIN_EVERY: Duration = Duration::from_secs(1);

/// At most this many missing robots are asked for at a time, each by its own key (never a
/// wildcard: a liveliness `get` on `alive/*` costs the router every token of the fleet,
/// issue 20); the next ones a second later.
const ASK_BY_KEY_UP_TO: usize = 32;

impl std::fmt::Debug for Presence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Presence")
            .field("live_robot_ids", &*self.live_robot_ids.borrow())
            .finish()
    }
}

impl Presence {
    /// Subscribes on `session` to `keys`' liveliness tokens (`alive/*`), with history.
    pub async fn declare(session: &Session, keys: &Keys) -> Result<Presence, PresenceError> {
        let key = keys.all_alive();
        let (sender, live_robot_ids) = watch::channel(BTreeSet::new());
        let found = sender.clone();
        let fleet = keys.clone();
        let subscriber = session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .callback(move |sample| {
                let Some(robot_id) = fleet.robot_of(sample.key_expr().as_str()) else {
                    return;
                };
                let put = sample.kind() == SampleKind::Put;
                sender.send_if_modified(|live| {
                    if put {
                        live.insert(robot_id.to_string())
                    } else {
                        live.remove(robot_id)
                    }
                });
            })
            .await
            .map_err(|e| PresenceError {
                key: key.clone(),
                reason: crate::tidy(&e.to_string()),
            })?;
        Ok(Presence {
            live_robot_ids,
            found,
            session: session.clone(),
            keys: keys.clone(),
            _subscriber: subscriber,
        })
    }

    /// The robots whose tokens are on the mesh now, by id.
    pub fn live_robot_ids(&self) -> BTreeSet<String> {
        self.live_robot_ids.borrow().clone()
    }

    /// Whether `robot_id`'s token is on the mesh now.
    pub fn is_live(&self, robot_id: &str) -> bool {
        self.live_robot_ids.borrow().contains(robot_id)
    }

    /// A receiver that sees every change of the set.
    pub fn changes(&self) -> watch::Receiver<BTreeSet<String>> {
        self.live_robot_ids.clone()
    }

    /// Waits until every robot of `robot_ids` is live, up to `timeout`; the ones still
    /// missing then as the error.
    ///
    /// The subscriber's history can miss a token: a subscriber declared while the session's
    /// links are still coming up (a peer reached over QUIC a moment later) was seen here to
    /// get neither the history nor the token, for 30 s and more. So while robots are missing
    /// it asks again every [`ASK_AGAIN_EVERY`], with liveliness `get`s ([`live_now`]) on the
    /// own keys of up to 32 of them at a time (never on a wildcard). It asks only while it
    /// waits for someone, and never when the subscriber has everyone.
    pub async fn wait_until_live(
        &self,
        robot_ids: &BTreeSet<String>,
        timeout: Duration,
    ) -> Result<(), BTreeSet<String>> {
        let deadline = tokio::time::Instant::now() + timeout;
        let mut changes = self.changes();
        loop {
            let missing: BTreeSet<String> = robot_ids
                .difference(&self.live_robot_ids.borrow())
                .cloned()
                .collect();
            if missing.is_empty() {
                return Ok(());
            }
            let until = (tokio::time::Instant::now() + ASK_AGAIN_EVERY).min(deadline);
            // The guard `wait_for` returns is dropped here, before the next await.
            let waited =
                tokio::time::timeout_at(until, changes.wait_for(|live| robot_ids.is_subset(live)))
                    .await
                    .map(|everyone| everyone.is_ok());
            match waited {
                Ok(true) => return Ok(()),
                Ok(false) => return Err(missing),
                Err(_) if tokio::time::Instant::now() >= deadline => return Err(missing),
                Err(_) => self.ask_again(&missing).await,
            }
        }
    }

    /// Liveliness `get`s for the first [`ASK_BY_KEY_UP_TO`] of `missing`, at once, each on
    /// its own key; the ones found join the set.
    async fn ask_again(&self, missing: &BTreeSet<String>) {
        let keys: Vec<String> = (missing.iter().take(ASK_BY_KEY_UP_TO))
            .map(|id| self.keys.alive(id))
            .collect();
        let mut asks = tokio::task::JoinSet::new();
        for key in keys {
            let (session, fleet) = (self.session.clone(), self.keys.clone());
            asks.spawn(async move { live_now(&session, &fleet, &key, ASK_AGAIN_EVERY).await });
        }
        let mut found = BTreeSet::new();
        while let Some(asked) = asks.join_next().await {
            if let Ok(Some(ids)) = asked {
                found.extend(ids.intersection(missing).cloned());
            }
        }
        if !found.is_empty() {
            tracing::debug!(?found, "liveliness tokens the subscriber had not delivered");
            self.found.send_if_modified(|live| {
                let before = live.len();
                live.extend(found);
                live.len() != before
            });
        }
    }

    /// Resolves once `robot_id`'s token is gone (at once when it is not live); never when
    /// the subscriber is gone (its session closed).
    pub async fn wait_until_gone(&self, robot_id: &str) {
        let mut changes = self.changes();
        if changes
            .wait_for(|live| !live.contains(robot_id))
            .await
            .is_err()
        {
            std::future::pending::<()>().await;
        }
    }

    /// Waits until the set has not changed for `quiet` (the history has arrived), up to
    /// `timeout`, and returns it.
    pub async fn wait_until_settled(&self, quiet: Duration, timeout: Duration) -> BTreeSet<String> {
        let deadline = tokio::time::Instant::now() + timeout;
        let mut changes = self.changes();
        loop {
            let until = (tokio::time::Instant::now() + quiet).min(deadline);
            match tokio::time::timeout_at(until, changes.changed()).await {
                Ok(Ok(())) if tokio::time::Instant::now() < deadline => continue,
                _ => return self.live_robot_ids(),
            }
        }
    }
}

/// The robots whose liveliness tokens match `key` now (a robot's `alive(id)`, or a wildcard),
/// by one liveliness `get` that gathers replies for `timeout` (plus half a second for the
/// last ones in flight); `None` when the `get` could not be asked. For a one-off question
/// (is this robot still there? which of these members are?); a program that keeps asking
/// subscribes once with [`Presence::declare`] instead.
pub async fn live_now(
    session: &Session,
    keys: &Keys,
    key: &str,
    timeout: Duration,
) -> Option<BTreeSet<String>> {
    let asked = session.liveliness().get(key).timeout(timeout);
    let replies = match tokio::time::timeout(crate::SEND_TIMEOUT, asked).await {
        Ok(Ok(r)) => r,
        _ => return None,
    };
    let mut live_robot_ids = BTreeSet::new();
    let deadline = tokio::time::Instant::now() + timeout + Duration::from_millis(500);
    while let Ok(Ok(reply)) = tokio::time::timeout_at(deadline, replies.recv_async()).await {
        if let Ok(sample) = reply.result() {
            if let Some(id) = keys.robot_of(sample.key_expr().as_str()) {
                live_robot_ids.insert(id.to_string());
            }
        }
    }
    Some(live_robot_ids)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Topology;

    /// Two peer sessions on loopback, the second connected to the first.
    async fn two_peers() -> (Session, Session) {
        let endpoint = format!("tcp/127.0.0.1:{}", crate::free_local_port().unwrap());
        let listening = Topology::Peer {
            listen: vec![endpoint.clone()],
            connect: Vec::new(),
            multicast: false,
        };
        let connecting = Topology::Peer {
            listen: Vec::new(),
            connect: vec![endpoint],
            multicast: false,
        };
        let first = zenoh::open(listening.config().unwrap()).await.unwrap();
        let second = zenoh::open(connecting.config().unwrap()).await.unwrap();
        (first, second)
    }

    fn ids(names: &[&str]) -> BTreeSet<String> {
        names.iter().map(|n| n.to_string()).collect()
    }

    /// A token there before the subscriber (its history), one declared after, one that goes;
    /// a robot never seen is named as missing.
    #[tokio::test(flavor = "multi_thread")]
    async fn tokens_there_before_coming_and_going_are_seen() {
        let keys = Keys::new("presence-test").unwrap();
        let within = Duration::from_secs(10);
        let (robots, watcher) = two_peers().await;
        let r1 = robots.liveliness().declare_token(keys.alive("R1")).await;
        let r1 = r1.unwrap();
        let presence = Presence::declare(&watcher, &keys).await.unwrap();
        presence
            .wait_until_live(&ids(&["R1"]), within)
            .await
            .unwrap();
        let r2 = robots.liveliness().declare_token(keys.alive("R2")).await;
        let _r2 = r2.unwrap();
        presence
            .wait_until_live(&ids(&["R1", "R2"]), within)
            .await
            .unwrap();
        assert_eq!(presence.live_robot_ids(), ids(&["R1", "R2"]));
        r1.undeclare().await.unwrap();
        tokio::time::timeout(within, presence.wait_until_gone("R1"))
            .await
            .unwrap();
        assert!(presence.is_live("R2") && !presence.is_live("R1"));
        let missing = presence
            .wait_until_live(&ids(&["R2", "R3"]), Duration::from_millis(200))
            .await
            .unwrap_err();
        assert_eq!(missing, ids(&["R3"]));
        let settled = presence
            .wait_until_settled(Duration::from_millis(100), within)
            .await;
        assert_eq!(settled, ids(&["R2"]));
    }
}
