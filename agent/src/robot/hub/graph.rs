//! The team's shared graph (Sec. III-B) as a member holds it: [`TeamGraph`] (the
//! [`Odkg`] and the log of every update applied), shared between the member's tasks through
//! a [`GraphHandle`], and fed while the member follows the team's `odkg` key
//! (`robot/<agent>/odkg`, the agent's own key) by a [`GraphFeed`]. Below the hub: it
//! imports only the core and the protocol; the hub subscribes and publishes
//! (`Hub::follow_graph`, `Hub::share_graph`).
//!
//! The agent turns each step's outcome into observations, stamps them with its Lamport
//! clock and publishes them in `Shared` batches of [`Update`]s. The merge is order-free
//! ([`capmesh_core::odkg`]), so members converge. A subscriber that was not declared yet
//! misses a publication, so the agent also publishes its whole log when a team starts
//! working (after a replacement or a take-over too) and once the job is over
//! (anti-entropy): every member that is still on the mesh holds the same graph, and a member
//! that takes the job over when the agent is lost finishes from it. On a secure fleet only
//! the agent may publish on the key (it is one of the agent's own); on a plain fleet anyone
//! may. Updates are only ever merged (a replayed one changes nothing), and what does not
//! decode is counted and dropped.

use capmesh_core::odkg::{Observation, Odkg, Update};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// Updates per [`Shared`](capmesh_protocol::messages::team::Shared) message: well under the 64 KiB message limit.
pub(crate) const UPDATES_PER_MESSAGE: usize = 64;

/// One team's graph as a member holds it.
#[derive(Debug, Default)]
pub(crate) struct TeamGraph {
    /// The team's agent (whose `odkg` key the team publishes on).
    pub agent: String,
    /// The job the team works on.
    pub job: String,
    /// The graph.
    pub odkg: Odkg,
    /// Every update applied, in the order applied (what the agent re-publishes at the end).
    pub log: Vec<Update>,
}

impl TeamGraph {
    /// Applies a batch the team published (a refused update is logged and skipped).
    pub(crate) fn apply_all(&mut self, updates: &[Update]) {
        for u in updates {
            match self.odkg.apply(u) {
                Ok(_) => self.log.push(u.clone()),
                Err(e) => tracing::warn!(agent = %self.agent, error = %e, "team update refused"),
            }
        }
    }

    pub(crate) fn observe_all(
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
pub(crate) struct GraphHandle(Arc<Mutex<TeamGraph>>);

impl GraphHandle {
    /// A fresh graph of `agent`'s team on `job`.
    pub(crate) fn new(agent: &str, job: &str) -> GraphHandle {
        GraphHandle(Arc::new(Mutex::new(TeamGraph {
            agent: agent.into(),
            job: job.into(),
            ..Default::default()
        })))
    }

    pub(crate) fn lock(&self) -> MutexGuard<'_, TeamGraph> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A member following a team's graph: the graph and the task that applies what the team
/// publishes.
#[derive(Debug)]
pub(crate) struct GraphFeed {
    pub graph: GraphHandle,
    task: tokio::task::JoinHandle<()>,
}

impl GraphFeed {
    /// `graph`, fed by `task` (the subscriber's loop).
    pub(crate) fn new(graph: GraphHandle, task: tokio::task::JoinHandle<()>) -> GraphFeed {
        GraphFeed { graph, task }
    }

    /// Stops listening; the graph stays as it was.
    pub(crate) fn end(self) -> GraphHandle {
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
