//! Operators' requests (`capmesh submit`, `capmesh jobs`) answered from the store, and the
//! store's jobs as the wire carries them.

use super::service::{lock, Shared};
use capmesh_dispatch::{now_ms, DispatchError, HistoryEntry, Job, NewJob, OfferRow, Store};
use capmesh_protocol::keys::Keys;
use capmesh_protocol::messages::dispatcher_to_operator::{
    HistoryLine, JobDetail, JobSummary, OfferLine, Reply,
};
use capmesh_protocol::messages::operator_to_dispatcher::{Request, Submit};
use capmesh_protocol::Message;
use tokio::sync::Notify;
use zenoh::query::Query;

/// Answers one query on the dispatcher's key. What does not decode, is not a request, or
/// is asked on the key of another kind (a submit asked on `.../cancel/...`) is refused,
/// saying why; nothing panics.
pub(super) async fn one(store: &Shared, keys: &Keys, query: &Query, wake: &Notify) {
    let bytes = query.payload().map(|p| p.to_bytes().to_vec());
    let reply = match bytes.as_deref().map(capmesh_protocol::wire::decode) {
        None => Reply::Refused("an empty request".to_string()),
        Some(Err(e)) => Reply::Refused(format!("a request that does not decode: {e}")),
        Some(Ok(Message::DispatchRequest(request))) => {
            let kind = keys.dispatch_kind(query.key_expr().as_str());
            if kind != Some(request.kind()) {
                Reply::Refused(format!(
                    "a {} request asked on {} (kind {})",
                    request.kind(),
                    query.key_expr(),
                    kind.unwrap_or("-")
                ))
            } else {
                let reply = match lock(store) {
                    Ok(mut s) => handle(&mut s, request),
                    Err(e) => Reply::Refused(format!("{e:#}")),
                };
                wake.notify_one();
                reply
            }
        }
        Some(Ok(other)) => Reply::Refused(format!("a {} message is no request", other.kind())),
    };
    if let Err(e) = capmesh_mesh::reply(query, &Message::DispatchReply(reply)).await {
        tracing::info!(key = %query.key_expr(), "a dispatcher reply was not sent: {e}");
    }
}

/// What `request` does to the store, and the answer.
pub(super) fn handle(store: &mut Store, request: Request) -> Reply {
    let now = now_ms();
    let result = match request {
        Request::Submit(submit) => submit_job(store, *submit, now),
        Request::List => store
            .jobs()
            .map(|jobs| Reply::Jobs(jobs.iter().map(summary).collect())),
        Request::Show { job } => detail(store, job).map(Reply::Detail),
        Request::Cancel { job, reason } => store
            .cancel(job, &reason, now)
            .and_then(|()| store.job(job))
            .map(|j| Reply::Job(summary(&j))),
    };
    result.unwrap_or_else(|e| Reply::Refused(e.to_string()))
}

fn submit_job(store: &mut Store, s: Submit, now_ms: i64) -> Result<Reply, DispatchError> {
    if let Err(e) = s.job.validate() {
        return Ok(Reply::Refused(format!("job {}: {e}", s.job.id)));
    }
    let deadline_ms = match s.deadline_in_ms.map(i64::try_from) {
        None => None,
        Some(Ok(ms)) => Some(now_ms.saturating_add(ms)),
        Some(Err(_)) => return Ok(Reply::Refused("deadline_in_ms: too large".to_string())),
    };
    let job = NewJob {
        spec: s.job,
        method: s.method,
        site: s.site,
        priority: s.priority,
        deadline_ms,
    };
    let id = store.submit(&job, now_ms)?;
    Ok(Reply::Job(summary(&store.job(id)?)))
}

/// One job with its history and offers.
pub fn detail(store: &Store, job: i64) -> Result<JobDetail, DispatchError> {
    Ok(JobDetail {
        summary: summary(&store.job(job)?),
        history: store.history(job)?.iter().map(history_line).collect(),
        offers: store.offers(job)?.iter().map(offer_line).collect(),
    })
}

/// A job as the wire carries it.
pub fn summary(j: &Job) -> JobSummary {
    JobSummary {
        job: j.id,
        spec_id: j.spec.id.clone(),
        state: j.state.name().to_string(),
        priority: j.priority,
        attempts: j.attempts,
        offer_id: j.offer.as_ref().map(|o| o.offer_id),
        robot: j.offer.as_ref().map(|o| o.responsible.clone()),
        reason: j.reason.clone(),
        created_ms: j.created_ms,
        updated_ms: j.updated_ms,
        deadline_ms: j.deadline_ms,
    }
}

fn history_line(h: &HistoryEntry) -> HistoryLine {
    HistoryLine {
        at_ms: h.at_ms,
        from: h.from.map(|s| s.name().to_string()),
        to: h.to.name().to_string(),
        reason: h.reason.clone(),
    }
}

fn offer_line(o: &OfferRow) -> OfferLine {
    OfferLine {
        offer_id: o.offer_id,
        robot: o.robot.clone(),
        offered_ms: o.offered_ms,
        ended_ms: o.ended_ms,
    }
}
