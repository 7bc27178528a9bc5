//! Asking a dispatcher (`capmesh dispatch`) on the mesh: submit a job, list the jobs, show
//! or cancel one ([`crate::Client::ask_dispatcher`]).

use crate::offer::OFFER_RETRY;
use crate::{Client, ClientError};
use capmesh_protocol::messages::dispatcher_to_operator::Reply;
use capmesh_protocol::messages::operator_to_dispatcher::Request;
use capmesh_protocol::Message;
use std::time::Duration;

impl Client {
    /// Asks dispatcher `dispatcher` `request` as operator `from` (on
    /// `.../dispatch/<dispatcher>/<kind>/<from>`) and returns its answer: the first reply
    /// that is a [`Message::DispatchReply`] (others are skipped). A request that reaches
    /// nobody (no queryable known yet on the key, as just after this session joined) is
    /// asked again every [`OFFER_RETRY`] until `timeout`; a dispatcher that gets a request
    /// always answers it, so asking again does not submit a job twice.
    pub async fn ask_dispatcher(
        &self,
        dispatcher: &str,
        from: &str,
        request: &Request,
        timeout: Duration,
    ) -> Result<Reply, ClientError> {
        let key = self.keys.dispatch(dispatcher, request.kind(), from);
        let message = Message::DispatchRequest(request.clone());
        let deadline = tokio::time::Instant::now() + timeout;
        let mut skipped = Vec::new();
        let mut asked = 0u32;
        loop {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            asked += 1;
            let mut replies = capmesh_mesh::call(&self.session, &key, &message, left)
                .await
                .map_err(|reason| ClientError::Call {
                    what: format!("ask dispatcher {dispatcher}"),
                    reason,
                })?;
            let mut answered = false;
            while let Some(reply) = replies.recv_raw().await {
                answered = true;
                match reply.message {
                    Ok(Message::DispatchReply(r)) => return Ok(r),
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
        Err(ClientError::NoDispatcher {
            dispatcher: dispatcher.to_string(),
            timeout,
            detail,
        })
    }
}
