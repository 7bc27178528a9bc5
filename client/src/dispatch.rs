//! Asking a dispatcher (`capmesh dispatch`) on the mesh: submit a job, list the jobs, show
//! or cancel one ([`crate::Client::ask_dispatcher`]).

use crate::ask::{ask_until_answered, Unanswered};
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
    /// asked again every [`crate::OFFER_RETRY`] until `timeout`; a dispatcher that gets a request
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
        let asked = ask_until_answered(
            &self.session,
            &key,
            &message,
            timeout,
            || format!("ask dispatcher {dispatcher}"),
            |m| match m {
                Message::DispatchReply(r) => Ok(r),
                other => Err(format!("a {} message", other.kind())),
            },
        )
        .await?;
        asked.map_err(|Unanswered { detail }| ClientError::NoDispatcher {
            dispatcher: dispatcher.to_string(),
            timeout,
            detail,
        })
    }
}
