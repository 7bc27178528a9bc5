//! Asking one queryable until it answers ([`ask_until_answered`]): what an offer to a robot
//! and a request to a dispatcher share.

use crate::offer::OFFER_RETRY;
use crate::ClientError;
use capmesh_protocol::Message;
use std::time::Duration;
use zenoh::Session;

/// Why [`ask_until_answered`] found no reply it wanted: how many times it asked and, as
/// `", asked N times (skipped: ...)"`, what it skipped (at most 4), for the caller's error.
pub(crate) struct Unanswered {
    pub detail: String,
}

/// Asks `message` on `key` and returns the first reply that `wanted` takes (`Ok`); a reply
/// it refuses (`Err(what it was)`), or one that does not decode, is skipped and counted. A
/// question that reaches nobody (the query ends with no reply at all: no queryable known
/// yet on the key where it was routed) is asked again every [`OFFER_RETRY`] until
/// `timeout`; one that got replies, none wanted, is not. `what` names the question in a
/// mesh error ("offer to M1").
pub(crate) async fn ask_until_answered<T>(
    session: &Session,
    key: &str,
    message: &Message,
    timeout: Duration,
    what: impl Fn() -> String,
    mut wanted: impl FnMut(Message) -> Result<T, String>,
) -> Result<Result<T, Unanswered>, ClientError> {
    let deadline = tokio::time::Instant::now() + timeout;
    let mut skipped = Vec::new();
    let mut asked = 0u32;
    loop {
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        asked += 1;
        let mut replies = capmesh_mesh::call(session, key, message, left)
            .await
            .map_err(|reason| ClientError::Call {
                what: what(),
                reason,
            })?;
        let mut answered = false;
        while let Some(reply) = replies.recv_raw().await {
            answered = true;
            match reply.message {
                Ok(m) => match wanted(m) {
                    Ok(t) => return Ok(Ok(t)),
                    Err(skip) => skipped.push(skip),
                },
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
    Ok(Err(Unanswered { detail }))
}
