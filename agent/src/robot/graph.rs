//! The team's shared graph (Sec. III-B) as a member holds it. Every member (agent
//! included) keeps one [`Odkg`] per team it is in, subscribed to the team's `odkg` key
//! (`robot/<agent>/odkg`, the agent's own key), and applies every [`Shared`] batch of
//! [`Update`]s that arrives there. The agent turns each step's outcome into observations,
//! stamps them with its Lamport clock and publishes them ([`share`]). The merge is order-free
//! ([`capmesh_core::odkg`]), so members converge. A subscriber that was not declared yet
//! misses a publication, so the agent also publishes its whole log once the job is over
//! (anti-entropy): after that, every member that is still on the mesh holds the same graph.
//! The agent also publishes its whole log when a team starts working (after a replacement or
//! a take-over too), so that every member holds what the team knows, and a member that
//! takes the job over when the agent is lost finishes from it.
//! On a secure fleet only the agent may publish on the key (it is one of the agent's own);
//! on a plain fleet anyone may. Updates are only ever merged (a replayed one changes
//! nothing), and what does not decode is counted and dropped.

use super::state::Inner;
use capmesh_core::odkg::{Observation, Odkg, Update};
use capmesh_mesh as mesh;
use capmesh_protocol::messages::team::Shared;
use capmesh_protocol::Message;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// Updates per [`Shared`] message: well under the 64 KiB message limit.
const UPDATES_PER_MESSAGE: usize = 64;

/// One team's graph as a member holds it.
#[derive(Debug, Default)]
pub(super) struct TeamGraph {
    /// The team's agent.
    pub agent: String,
    /// The graph.
    pub odkg: Odkg,
    /// Every update applied, in the order applied (what the agent re-publishes at the end).
    pub log: Vec<Update>,
}

impl TeamGraph {
    fn apply_all(&mut self, updates: &[Update]) {
        for u in updates {
            match self.odkg.apply(u) {
                Ok(_) => self.log.push(u.clone()),
                Err(e) => tracing::warn!(agent = %self.agent, error = %e, "team update refused"),
            }
        }
    }

    pub(super) fn observe_all(
        &mut self,
        origin: &str,
        observations: Vec<Observation>,
    ) -> Vec<Update> {
        let mut made = Vec::new();
        for o in observations {
            match self.odkg.observe(origin, o) {
                Ok(u) => {
                    self.log.push(u.clone());
                    made.push(u);
                }
                Err(e) => tracing::warn!(robot = origin, error = %e, "observation refused"),
            }
        }
        made
    }
}

/// A team graph shared between the member's tasks.
#[derive(Debug, Clone, Default)]
pub(super) struct GraphHandle(Arc<Mutex<TeamGraph>>);

impl GraphHandle {
    pub(super) fn lock(&self) -> MutexGuard<'_, TeamGraph> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The member's membership of a team's graph: the graph and the task that applies what
/// the team publishes.
#[derive(Debug)]
pub(super) struct Membership {
    pub graph: GraphHandle,
    task: tokio::task::JoinHandle<()>,
}

impl Membership {
    /// Stops listening; the graph stays as it was.
    pub(super) fn end(self) -> GraphHandle {
        // Updates the agent published just before releasing this member may still be queued
        // in the subscriber (the release travels another way): let it drain for a moment.
        let task = self.task;
        tokio::spawn(async move {
            tokio::time::sleep(DRAIN_AFTER_RELEASE).await;
            task.abort();
        });
        self.graph
    }
}

/// How long a member keeps applying its last team's updates after it left the team.
const DRAIN_AFTER_RELEASE: Duration = Duration::from_secs(2);

/// Subscribes to `agent`'s team graph (the agent itself too) and returns the membership.
pub(super) async fn join_graph(inner: &Arc<Inner>, agent: &str) -> Membership {
    let graph = GraphHandle(Arc::new(Mutex::new(TeamGraph {
        agent: agent.into(),
        ..Default::default()
    })));
    join_graph_with(inner, agent, graph).await
}

/// Subscribes to `agent`'s team graph, starting from `graph` (what a member that takes a
/// job over already knows of it).
pub(super) async fn join_graph_with(
    inner: &Arc<Inner>,
    agent: &str,
    graph: GraphHandle,
) -> Membership {
    let key = inner.keys().team_odkg(agent);
    let sub = inner.session().declare_subscriber(&key).await;
    let task = match sub {
        Ok(sub) => {
            let (inner, graph, agent) = (inner.clone(), graph.clone(), agent.to_string());
            tokio::spawn(async move {
                while let Ok(sample) = sub.recv_async().await {
                    let bytes = sample.payload().to_bytes();
                    match inner.drops().decode(sample.key_expr().as_str(), &bytes) {
                        Some(Message::Shared(shared)) if shared.agent == agent => {
                            graph.lock().apply_all(&shared.updates);
                        }
                        Some(other) => inner.drops().unexpected(sample.key_expr().as_str(), &other),
                        None => {}
                    }
                }
            })
        }
        Err(e) => {
            tracing::warn!(robot = inner.id(), %key, error = %e, "cannot follow the team graph");
            tokio::spawn(async {})
        }
    };
    Membership { graph, task }
}

/// Publishes updates on `agent`'s team key, in chunks under the message limit.
pub(super) async fn share(inner: &Inner, agent: &str, job: &str, updates: &[Update]) {
    let key = inner.keys().team_odkg(agent);
    for chunk in updates.chunks(UPDATES_PER_MESSAGE) {
        let shared = Message::Shared(Shared {
            agent: agent.into(),
            job: job.into(),
            updates: chunk.to_vec(),
        });
        if let Err(e) = mesh::put(inner.session(), &key, &shared).await {
            tracing::debug!(robot = inner.id(), error = %e, "team update not published");
        }
    }
}
