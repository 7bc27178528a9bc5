//! Sending capmesh messages: the one encode-and-send path and the one request/reply call.
//!
//! - [`encode`] is the only place a message becomes bytes for the mesh. A message that does
//!   not encode (over the 64 KiB limit: a bug, capmesh's messages stay far below it) is
//!   logged once here and **not sent**: every sender below returns
//!   [`SendError::Encode`] instead of putting an empty or truncated payload on the wire.
//! - [`reply`], [`publish`] (a declared publisher) and [`put`] (a bare key) send one message,
//!   each under [`SEND_TIMEOUT`].
//! - [`call`] is zenoh's `get` the way capmesh uses it everywhere (a favor round on a scope,
//!   a robot's `rpc`, a body's `act`, a step handed to a helper, an offer from the command
//!   line, an observer's hello): the message as the query's payload, every queryable on the
//!   key (`QueryTarget::All`), no consolidation (each robot's answer counts), and a timeout
//!   after which zenoh ends the query. Like zenoh's own examples, it hands back the reply
//!   receiver ([`Replies`]) and the caller loops on it; replies are decoded on the way,
//!   whatever does not decode is logged and counted by the caller's [`DropCounter`].
//!
//! ```ignore
//! let mut replies = mesh::call(&session, &keys.rpc("M1", "viewer"), &Message::Hello, timeout).await?;
//! while let Some(message) = replies.recv(&drops).await {
//!     // ...
//! }
//! ```

use crate::DropCounter;
use capmesh_protocol::wire::{self, Message, WireError};
use std::time::{Duration, Instant};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::query::{ConsolidationMode, Query, QueryTarget, Reply};
use zenoh::Session;

/// The longest a reply or a publication may take to be handed to zenoh.
pub const SEND_TIMEOUT: Duration = Duration::from_secs(5);

/// How long after a call's own timeout the caller stops waiting for zenoh to end the query
/// (zenoh ends it at the timeout; this only guards against a query that is never closed).
const END_GRACE: Duration = Duration::from_secs(1);

/// Why a message was not sent.
#[derive(Debug, thiserror::Error)]
pub enum SendError {
    /// The message does not encode (nothing was sent).
    #[error("cannot encode a {kind} message: {source}")]
    Encode {
        /// The message's kind ([`Message::kind`]).
        kind: &'static str,
        /// Why.
        source: WireError,
    },
    /// zenoh refused to send it.
    #[error("{key}: {message}")]
    Zenoh {
        /// The key it was for.
        key: String,
        /// zenoh's error, [`crate::tidy`]-ed.
        message: String,
    },
    /// zenoh did not take it within [`SEND_TIMEOUT`].
    #[error("{key}: not sent within {} ms", SEND_TIMEOUT.as_millis())]
    Timeout {
        /// The key it was for.
        key: String,
    },
}

/// Encodes a message for the mesh. A message that does not encode is a bug: it is logged
/// here (once, for every sender) and nothing is sent.
pub fn encode(message: &Message) -> Result<Vec<u8>, SendError> {
    wire::encode(message).map_err(|source| {
        tracing::error!(kind = message.kind(), reason = %source, "cannot encode a message; not sent");
        SendError::Encode {
            kind: message.kind(),
            source,
        }
    })
}

fn zenoh_error(key: &str, e: zenoh::Error) -> SendError {
    SendError::Zenoh {
        key: key.to_string(),
        message: crate::tidy(&e.to_string()),
    }
}

async fn sent(
    key: &str,
    send: impl std::future::IntoFuture<Output = zenoh::Result<()>>,
) -> Result<(), SendError> {
    match tokio::time::timeout(SEND_TIMEOUT, send).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(zenoh_error(key, e)),
        Err(_) => Err(SendError::Timeout {
            key: key.to_string(),
        }),
    }
}

/// Replies `message` to `query`, on the query's own key.
pub async fn reply(query: &Query, message: &Message) -> Result<(), SendError> {
    let bytes = encode(message)?;
    let key = query.key_expr().clone();
    sent(key.as_str(), query.reply(key.clone(), bytes)).await
}

/// Replies `message` to `query` on `key` (the replier's own key, which must intersect the
/// query's: a robot answers a favor asked on `.../favor/*/<from>` on its own
/// `.../favor/<id>/<from>`, so access control can tell who answers).
pub async fn reply_on(query: &Query, key: &str, message: &Message) -> Result<(), SendError> {
    let bytes = encode(message)?;
    sent(key, query.reply(key.to_string(), bytes)).await
}

/// Publishes `message` on a declared publisher.
pub async fn publish(publisher: &Publisher<'_>, message: &Message) -> Result<(), SendError> {
    let bytes = encode(message)?;
    sent(publisher.key_expr().as_str(), publisher.put(bytes)).await
}

/// Puts `message` on `key` (no declared publisher): it declares nothing and sends no
/// subscriber interest (zenoh 1.10.2, `Session::resolve_put`: the sample goes to the router,
/// which routes it), with a declared publisher's default settings (congestion control
/// `Drop`, priority `Data`, reliable, not express). What a robot publishes goes this way, so
/// a robot costs the router mesh no publisher declarations.
pub async fn put(session: &Session, key: &str, message: &Message) -> Result<(), SendError> {
    let bytes = encode(message)?;
    sent(key, session.put(key, bytes)).await
}

/// Tells `message` to the queryable on `key` and does not wait for an answer (one `get`
/// whose replies, none expected, are dropped; zenoh ends it after `timeout` or once the
/// queryable has dropped the query). What the physics stub and a driver send a robot about
/// its body goes this way, on the robot's one queryable for what is addressed to it, so
/// the robot declares no subscriber for it. Queries from one session on one key reach the
/// queryable in the order they were asked, as a publisher's samples do.
pub async fn tell(
    session: &Session,
    key: &str,
    message: &Message,
    timeout: Duration,
) -> Result<(), SendError> {
    let bytes = encode(message)?;
    // Dropped, not blocked, where a queue toward the robot is full (a robot cut off): the
    // next report overwrites it anyway, and a blocked push would hold up the router's
    // handling of everything else the sender says (the world's sites), as a publisher
    // with `Drop` never does. Queries block by default.
    ask_every(
        session,
        key,
        bytes,
        timeout,
        CongestionControl::Drop,
        |_| {},
    )
    .await
}

/// How long a [`tell`] waits, at most, for its queryable to take it (a body report: the
/// next one overwrites it anyway).
pub const TELL_TIMEOUT: Duration = Duration::from_secs(5);

/// Asks every queryable on `key` with `message` (no consolidation: every answer counts) and
/// returns the replies as they come; zenoh ends the query after `timeout`, or earlier once
/// every queryable has answered.
pub async fn call(
    session: &Session,
    key: &str,
    message: &Message,
    timeout: Duration,
) -> Result<Replies, SendError> {
    call_all(
        session,
        std::slice::from_ref(&key.to_string()),
        message,
        timeout,
    )
    .await
}

/// [`call`] on each of `keys` at once (one `get` per key, each with the same `timeout`), the
/// replies merged in arrival order; over when every `get` is (an agent's round on the scopes
/// of its neighbourhood). A key zenoh refuses fails the whole call (the `get`s already asked
/// end on their own).
pub async fn call_all(
    session: &Session,
    keys: &[String],
    message: &Message,
    timeout: Duration,
) -> Result<Replies, SendError> {
    let bytes = encode(message)?;
    let asked_at = Instant::now();
    let receiver = get_all(session, keys, bytes, timeout).await?;
    Ok(Replies {
        receiver,
        key: keys.join(" "),
        asked_at,
        timeout,
    })
}

/// The `get`s of a [`call_all`] with raw `bytes` as the payload (`capmesh bench`'s raw
/// rounds): every reply of every key, in arrival order, on one channel that closes once
/// every `get` is over.
pub async fn get_all(
    session: &Session,
    keys: &[String],
    bytes: Vec<u8>,
    timeout: Duration,
) -> Result<tokio::sync::mpsc::UnboundedReceiver<Reply>, SendError> {
    let (tx, receiver) = tokio::sync::mpsc::unbounded_channel();
    for key in keys {
        let tx = tx.clone();
        // The callback (and its sender) is dropped when zenoh ends the query: the channel
        // closes once every get is over.
        ask_every(
            session,
            key,
            bytes.clone(),
            timeout,
            CongestionControl::Block,
            move |reply| {
                let _ = tx.send(reply);
            },
        )
        .await?;
    }
    Ok(receiver)
}

/// One `get` on `key` that reaches every queryable (no consolidation: every answer counts),
/// each reply to `callback`; zenoh ends it after `timeout` or once every queryable is done.
/// `congestion`: what a full queue on the way does with it (`Block` is zenoh's default for
/// queries).
async fn ask_every(
    session: &Session,
    key: &str,
    bytes: Vec<u8>,
    timeout: Duration,
    congestion: CongestionControl,
    callback: impl Fn(Reply) + Send + Sync + 'static,
) -> Result<(), SendError> {
    session
        .get(key)
        .payload(bytes)
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .congestion_control(congestion)
        .timeout(timeout)
        .callback(callback)
        .await
        .map_err(|e| zenoh_error(key, e))
}

/// One reply of a [`call`], decoded or not.
#[derive(Debug)]
pub struct Received {
    /// The key it was sent on.
    pub key: String,
    /// The message, or why its bytes are not one.
    pub message: Result<Message, WireError>,
}

/// The replies of a [`call`], in arrival order, until the query ends.
#[derive(Debug)]
pub struct Replies {
    receiver: tokio::sync::mpsc::UnboundedReceiver<Reply>,
    key: String,
    asked_at: Instant,
    timeout: Duration,
}

impl Replies {
    /// The key that was asked (the keys, space-separated, of a [`call_all`]).
    pub fn key(&self) -> &str {
        &self.key
    }

    /// True once the call's timeout has passed: a query that ended only then did not hear
    /// from every queryable.
    pub fn ran_out(&self) -> bool {
        self.asked_at.elapsed() >= self.timeout
    }

    /// The next reply as it came (decoded or not); `None` when the query is over. Error
    /// replies (a queryable's `reply_err`, which capmesh never sends) are skipped.
    pub async fn recv_raw(&mut self) -> Option<Received> {
        let deadline = tokio::time::Instant::from_std(self.asked_at + self.timeout + END_GRACE);
        loop {
            let reply = match tokio::time::timeout_at(deadline, self.receiver.recv()).await {
                Ok(Some(reply)) => reply,
                Ok(None) | Err(_) => return None,
            };
            match reply.result() {
                Ok(sample) => {
                    return Some(Received {
                        key: sample.key_expr().as_str().to_string(),
                        message: wire::decode(&sample.payload().to_bytes()),
                    })
                }
                Err(e) => {
                    tracing::debug!(key = %self.key, error = ?e, "an error reply, skipped");
                }
            }
        }
    }

    /// The next reply that decodes; `None` when the query is over. What does not decode is
    /// logged and counted by `drops`, and skipped.
    pub async fn recv(&mut self, drops: &DropCounter) -> Option<Message> {
        while let Some(received) = self.recv_raw().await {
            match received.message {
                Ok(m) => return Some(m),
                Err(e) => drops.dropped(&received.key, &e),
            }
        }
        None
    }

    /// The first reply that `pick` takes (`Some`); the messages it does not take are
    /// counted as unexpected.
    pub async fn first<T>(
        &mut self,
        drops: &DropCounter,
        mut pick: impl FnMut(Message) -> Option<T>,
    ) -> Option<T> {
        self.next_taken(drops, &mut pick).await
    }

    /// Every reply until the query is over that `pick` takes; the rest count as unexpected.
    pub async fn collect<T>(
        &mut self,
        drops: &DropCounter,
        mut pick: impl FnMut(Message) -> Option<T>,
    ) -> Vec<T> {
        let mut out = Vec::new();
        while let Some(t) = self.next_taken(drops, &mut pick).await {
            out.push(t);
        }
        out
    }

    async fn next_taken<T>(
        &mut self,
        drops: &DropCounter,
        pick: &mut impl FnMut(Message) -> Option<T>,
    ) -> Option<T> {
        while let Some(message) = self.recv(drops).await {
            let kind = message.kind();
            match pick(message) {
                Some(t) => return Some(t),
                None => drops.unexpected_kind(&self.key, kind),
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use capmesh_protocol::messages::robot_to_observer::{Event, EventKind};

    fn event(detail_bytes: usize) -> Message {
        Message::Event(Event {
            robot: "M1".into(),
            job: "J1".into(),
            kind: EventKind::FavorRequested,
            peer: None,
            detail: "x".repeat(detail_bytes),
        })
    }

    #[test]
    fn a_message_that_does_not_encode_is_refused_not_sent_empty() {
        let bytes = encode(&event(10)).unwrap();
        assert_eq!(wire::decode(&bytes).unwrap(), event(10));
        match encode(&event(wire::MAX_MESSAGE_BYTES)) {
            Err(SendError::Encode {
                kind: "event",
                source: WireError::TooLarge { .. },
            }) => {}
            other => panic!("expected a refusal, got {other:?}"),
        }
    }
}
