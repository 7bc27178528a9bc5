//! The agent's side after the commit: its team at work ([`supervise`]) while the agent
//! renews its helpers' memberships ([`renew_members`]: a lease each helper ends on its own
//! when it is not renewed) and watches their liveliness tokens ([`watch_helpers`]) and their
//! `Leave` messages (which the hub reports as [`Lost`], believed only with the helper's
//! token); a lost helper is replaced by the same recruiting routine as the first round
//! ([`recruit`]), and the plan starts again for the new team from what the graph knows. At
//! the end the agent releases its helpers and publishes the final [`JobRecord`] (done, or
//! failed with the reason). A subcontract is not supervised but handed over ([`hand_over`]).
//! It imports only the hub and the agent's rooms after it (`recruit`, `execute`).

use super::super::hub::{GraphHandle, Hub, Lost};
use super::execute::{execute, Executed};
use super::recruit::{recruit, release, Answered, Recruited};
use capmesh_core::decision::Decision;
use capmesh_core::WorkingMode;
use capmesh_protocol::messages::agent_to_neighbour::Renew;
use capmesh_protocol::messages::robot_to_observer::{EventKind, JobRecord, JobStatus, RobotState};
use capmesh_protocol::messages::to_robot::{HandOver, JobOffer};
use capmesh_protocol::Message;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc::UnboundedSender;
use tokio::task::JoinHandle;

/// The team works while the agent watches its helpers. With a site (a job in a world) it
/// plans and executes ([`execute`]); without one, its "work" is a wait of `work_ms`. A
/// helper whose liveliness token vanishes, or that leaves (low battery), is replaced by
/// [`recruit`] (the remaining members answer that round too) and the plan starts again for
/// the new team from what the graph knows. Then the agent releases its helpers and reports
/// the job done, or failed with the reason.
pub(super) fn supervise(
    hub: Arc<Hub>,
    offer: JobOffer,
    mut record: JobRecord,
    d: Decision,
    answered: Answered,
) {
    tokio::spawn(async move {
        if d.mode == Some(WorkingMode::Subcontract) && offer.site.is_some() {
            return hand_over(hub, offer, record, d, answered).await;
        }
        let (tx, mut lost_rx) = tokio::sync::mpsc::unbounded_channel();
        hub.report_losses_to(Some(tx.clone()));
        let mut decision = d;
        let mut specs = answered;
        let mut watchers = watch_helpers(&hub, &decision.helpers, &tx).await;
        watchers.push(renew_members(&hub, &decision, &specs, &tx));
        let mut failure = None;
        let graph = hub.team_graph().unwrap_or_default();
        let start = |decision: &Decision, specs: &Answered| {
            Box::pin(do_work(
                hub.clone(),
                offer.clone(),
                decision.clone(),
                specs.clone(),
                graph.clone(),
            ))
        };
        let mut work = start(&decision, &specs);
        loop {
            let lost = tokio::select! {
                result = &mut work => match result {
                    Ok(Some(executed)) => {
                        record.completion_s = Some(executed.completion_s);
                        record.actions += executed.actions;
                        break;
                    }
                    Ok(None) => break,
                    Err(reason) => {
                        // A helper that vanished makes its steps fail before its liveliness
                        // token's deletion arrives: wait a moment for it, and replace the
                        // helper rather than fail the job.
                        let heard = match tokio::time::timeout(LOST_GRACE, lost_rx.recv()).await {
                            Ok(Some(lost)) if is_member(&lost, &decision, &specs) => Some(lost.helper),
                            _ => None,
                        };
                        // The deletion may travel slower than that on a loaded machine: ask.
                        let gone = match heard {
                            Some(h) => Some(h),
                            None => first_gone(&hub, &decision.helpers).await,
                        };
                        match gone {
                            Some(helper) => {
                                tracing::info!(robot = hub.id(), %helper, %reason, "a step failed with its helper gone");
                                helper
                            }
                            None => {
                                failure = Some(reason);
                                break;
                            }
                        }
                    }
                },
                Some(lost) = lost_rx.recv() => {
                    if !is_member(&lost, &decision, &specs) {
                        if lost.token.is_some() {
                            hub.drops().refused(&hub.keys().rpc_of(hub.id()), "leave");
                        }
                        continue;
                    }
                    lost.helper
                }
            };
            tracing::info!(robot = hub.id(), helper = %lost, job = %offer.job.id, "lost a helper; recruiting");
            hub.event(
                EventKind::HelperLost,
                &offer.job.id,
                Some(&lost),
                format!("lost {lost}; recruiting"),
            )
            .await;
            for w in watchers.drain(..) {
                w.abort();
            }
            let recruitment = recruit(&hub, &offer, &specs).await;
            record.rounds += recruitment.rounds;
            let (new, answered) = match recruitment.outcome {
                Recruited::Team(new, answered) => (new, answered),
                Recruited::Infeasible(d) => {
                    failure = Some(no_replacement(&lost, d.reason));
                    break;
                }
                Recruited::AcceptancesFailed => {
                    failure = Some(no_replacement(&lost, None));
                    break;
                }
            };
            for old in decision.helpers.iter().filter(|m| !new.helpers.contains(m)) {
                if let Some(a) = specs.get(old) {
                    release(&hub, old, 0, a.token).await;
                }
            }
            specs.extend(answered);
            record.mode = new.mode;
            record.helpers = new.helpers.clone();
            record.stack = new.stack.clone();
            decision = new;
            watchers = watch_helpers(&hub, &decision.helpers, &tx).await;
            watchers.push(renew_members(&hub, &decision, &specs, &tx));
            hub.set_mode(RobotState::Busy);
            work = start(&decision, &specs);
        }
        drop(work);
        for w in watchers {
            w.abort();
        }
        hub.report_losses_to(None);
        for helper in &decision.helpers {
            if let Some(a) = specs.get(helper) {
                release(&hub, helper, 0, a.token).await;
            }
        }
        hub.state().finish_as_agent();
        match failure {
            None => {
                record.status = JobStatus::Done;
                tracing::info!(robot = hub.id(), job = %offer.job.id, completion_s = ?record.completion_s, "job done");
            }
            Some(reason) => {
                record.status = JobStatus::Failed;
                tracing::warn!(robot = hub.id(), job = %offer.job.id, %reason, "job failed");
                record.reason = Some(reason);
            }
        }
        hub.publish_record(&offer, &record).await;
        hub.publish_status().await;
    });
}

/// True when `lost` concerns a helper of `decision` (and, for a `Leave`, carries its token).
fn is_member(lost: &Lost, decision: &Decision, specs: &Answered) -> bool {
    decision.helpers.contains(&lost.helper)
        && lost
            .token
            .is_none_or(|t| specs.get(&lost.helper).is_some_and(|a| a.token == t))
}

/// Why a job failed when `lost` could not be replaced.
fn no_replacement(lost: &str, reason: Option<String>) -> String {
    format!(
        "lost helper {lost} and found no replacement: {}",
        reason.unwrap_or_else(|| "acceptances kept failing".into())
    )
}

/// The work of a committed team: the plan executed in the world when the offer has a site,
/// else a wait of `work_ms`.
async fn do_work(
    hub: Arc<Hub>,
    offer: JobOffer,
    d: Decision,
    specs: Answered,
    graph: GraphHandle,
) -> Result<Option<Executed>, String> {
    let Some(site) = &offer.site else {
        tokio::time::sleep(Duration::from_millis(hub.timing().work_ms)).await;
        return Ok(None);
    };
    let me = hub.spec_now();
    let members = specs.values().map(|a| &a.spec).chain([&me]);
    let roster = capmesh_core::plan::Roster::from_decision(&d, members)
        .map_err(|e| format!("no team for {}: {e}", offer.job.id))?;
    let tokens = specs.iter().map(|(id, a)| (id.clone(), a.token)).collect();
    execute(&hub, &offer, site, roster, &graph, &tokens)
        .await
        .map(Some)
}

/// The first of `helpers` whose liveliness token is not on the mesh (a liveliness `get` on
/// each helper's own key).
async fn first_gone(hub: &Hub, helpers: &[String]) -> Option<String> {
    let alive = hub.alive_among(helpers).await?;
    helpers.iter().find(|h| !alive.contains(*h)).cloned()
}

/// How long an agent whose step failed waits to hear that the helper is gone (its
/// liveliness token's deletion travels behind the failed step).
const LOST_GRACE: Duration = Duration::from_millis(500);

/// Renews every helper's membership every quarter of `lease_ms` (a `Renew` on its `rpc`
/// key). A helper that answers that it is no longer in the team (its lease ran out, it
/// freed itself) is reported on `lost`; one that does not answer is left to its liveliness
/// watcher.
fn renew_members(
    hub: &Arc<Hub>,
    decision: &Decision,
    specs: &Answered,
    lost: &UnboundedSender<Lost>,
) -> JoinHandle<()> {
    let members: Vec<(String, u64)> = decision
        .helpers
        .iter()
        .filter_map(|h| specs.get(h).map(|a| (h.clone(), a.token)))
        .collect();
    let (hub, lost) = (hub.clone(), lost.clone());
    tokio::spawn(async move {
        let every = Duration::from_millis((hub.timing().lease_ms / 4).max(10));
        let mut members = members;
        loop {
            tokio::time::sleep(every).await;
            let mut renewals = tokio::task::JoinSet::new();
            for (helper, token) in members.clone() {
                let hub = hub.clone();
                renewals.spawn(async move {
                    let renew = Message::Renew(Renew {
                        agent: hub.id().to_string(),
                        token,
                    });
                    let reply = hub.rpc(&helper, &renew).await;
                    (helper, reply)
                });
            }
            while let Some(Ok((helper, reply))) = renewals.join_next().await {
                if let Some(Message::AcceptAck(ack)) = reply {
                    if !ack.accepted {
                        tracing::info!(robot = hub.id(), %helper, "a helper is no longer in the team");
                        members.retain(|(h, _)| h != &helper);
                        let _ = lost.send(Lost {
                            helper,
                            token: None,
                        });
                    }
                }
            }
        }
    })
}

/// One liveliness watcher per helper, reporting a vanished token on `lost`.
async fn watch_helpers(
    hub: &Arc<Hub>,
    members: &[String],
    lost: &UnboundedSender<Lost>,
) -> Vec<JoinHandle<()>> {
    let mut watchers = Vec::new();
    for helper in members {
        let Some(sub) = hub.watch_alive(helper).await else {
            continue;
        };
        let lost = lost.clone();
        // A helper that vanished before the subscriber existed sends no `Delete`: the
        // subscriber's history must show its token, or a liveliness `get` find it (either
        // alone was seen to miss a live token right after the declaration).
        let first = tokio::time::timeout(
            Duration::from_millis(hub.timing().rpc_timeout_ms),
            sub.recv_async(),
        )
        .await;
        let gone = Lost {
            helper: helper.clone(),
            token: None,
        };
        if !matches!(&first, Ok(Ok(s)) if s.kind() == zenoh::sample::SampleKind::Put)
            && !hub.is_alive(helper).await
        {
            let _ = lost.send(gone);
            continue;
        }
        watchers.push(tokio::spawn(async move {
            while let Ok(sample) = sub.recv_async().await {
                if sample.kind() == zenoh::sample::SampleKind::Delete {
                    let _ = lost.send(gone);
                    return;
                }
            }
        }));
    }
    watchers
}

/// A subcontract hands the job over (Sec. II-B: "the job is transferred"): the helper gets
/// it as its own agent, told to work solo, and this robot is free at once. It reports the
/// job's end when the helper reports it (or fails it if the helper vanishes first).
async fn hand_over(
    hub: Arc<Hub>,
    offer: JobOffer,
    mut record: JobRecord,
    d: Decision,
    answered: Answered,
) {
    let Some(helper) = d.helpers.first().cloned() else {
        return;
    };
    let Some(token) = answered.get(&helper).map(|a| a.token) else {
        // The decision names only robots that answered.
        tracing::error!(robot = hub.id(), %helper, "a subcontract to a helper that never answered");
        return;
    };
    let key = hub.keys().decision(&helper);
    let finals = hub.session().declare_subscriber(&key).await;
    let _finals_counted = finals.is_ok().then(|| hub.declared());
    let (tx, mut lost_rx) = tokio::sync::mpsc::unbounded_channel();
    let watchers = watch_helpers(&hub, std::slice::from_ref(&helper), &tx).await;
    // An offer id of its own: the offer's records stay this robot's (its final record relays
    // the helper's). So a follower that sees this robot lost after the hand-over re-offers
    // the job while the helper still does it (docs/reliability.md, Limits that remain).
    let handover = JobOffer {
        offer_id: hub.next_request_id(),
        job: offer.job.clone(),
        method: offer.method,
        chain: offer.chain,
        mode: Some(WorkingMode::Solo),
        site: offer.site.clone(),
        handed_over_by: Some(HandOver {
            agent: hub.id().to_string(),
            token,
        }),
        history: offer.history.clone(),
    };
    // The helper answers after its own Phase 1: that takes longer than an acknowledgement
    // (at rpc_timeout_ms, 2 of 500 hand-overs of `experiment throughput` at 1000 robots
    // ended "did not answer the handover").
    let wait = Duration::from_millis(hub.timing().handover_timeout_ms);
    let answer = hub
        .rpc_within(&helper, &Message::JobOffer(handover), wait)
        .await;
    hub.state().finish_as_agent();
    hub.publish_status().await;
    let outcome = match (answer, finals) {
        (Some(Message::JobRecord(r)), Ok(finals)) if r.status == JobStatus::Committed => {
            hub.event(
                EventKind::Released,
                &offer.job.id,
                Some(&helper),
                format!("{} hands {} over to {helper}", hub.id(), offer.job.id),
            )
            .await;
            loop {
                tokio::select! {
                    sample = finals.recv_async() => {
                        let Ok(sample) = sample else { break Err("the helper's records stopped".to_string()) };
                        let key = sample.key_expr().as_str().to_string();
                        match hub.drops().decode(&key, &sample.payload().to_bytes()) {
                            Some(Message::JobRecord(r)) if r.job == offer.job.id && r.status != JobStatus::Committed => break Ok(r),
                            _ => {}
                        }
                    }
                    Some(lost) = lost_rx.recv() => {
                        if lost.token.is_none() {
                            break Err(format!("{} vanished after the job was handed over", lost.helper));
                        }
                    }
                }
            }
        }
        (Some(Message::JobRecord(r)), _) => Err(format!(
            "{helper} did not take the job over: {}",
            r.reason.unwrap_or_else(|| format!("{:?}", r.status))
        )),
        _ => Err(format!("{helper} did not answer the handover")),
    };
    for w in watchers {
        w.abort();
    }
    match outcome {
        Ok(r) => {
            record.status = r.status;
            record.completion_s = r.completion_s;
            record.actions = r.actions;
            record.reason = r.reason;
        }
        Err(reason) => {
            record.status = JobStatus::Failed;
            record.reason = Some(reason);
        }
    }
    hub.publish_record(&offer, &record).await;
}
