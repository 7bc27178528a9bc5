//! The raw round `capmesh bench phase1` times beside Phase 1: one `get` on
//! `Keys::raw(scope)` per scope the agent asks (at once, as a favor round), that every robot
//! whose own scope it is answers at once with its id ([`Echo`] says how), the floor for one
//! broadcast and one reply round.

use crate::local_fleet::Fleet;
use anyhow::{anyhow, Result};
use std::time::{Duration, Instant};
use zenoh::query::Queryable;
use zenoh::{Session, Wait};

/// What a raw round's request carries: about the size of a favor request.
pub const RAW_REQUEST_BYTES: usize = 100;
/// About the size of an encoded status message.
pub const STATUS_BYTES: usize = 64;
/// The longest a raw round may take (a lost echo shows up as a round this long).
pub const RAW_TIMEOUT: Duration = Duration::from_secs(2);
/// How the raw echo answers.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Echo {
    /// From zenoh's callback, at once: the floor.
    Callback,
    /// As a robot's favor queryable does: a tokio task per queryable, a task per query,
    /// the reply awaited.
    Task,
    /// As `task`, then a put of about a status message's size to an undeclared key under
    /// the robot's status key before the query is dropped (and so before zenoh's final
    /// reply), as a robot that grants a favor publishes its status today.
    TaskPut,
}

impl Echo {
    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Echo::Callback => "callback",
            Echo::Task => "task",
            Echo::TaskPut => "task-put",
        }
    }
}

/// The raw echoes: undeclared when dropped.
pub struct Echoes {
    callbacks: Vec<Queryable<()>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Drop for Echoes {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
        self.callbacks.clear();
    }
}

/// On every robot's session, one queryable on `Keys::raw_of(own scope, id)` (asked on
/// `Keys::raw(scope)`), answering the robot's id on that key.
pub async fn declare_echoes(fleet: &Fleet, echo: Echo) -> Result<Echoes> {
    let mut echoes = Echoes {
        callbacks: Vec::new(),
        tasks: Vec::new(),
    };
    for robot in fleet.robots().values() {
        for scope in [&robot.scopes().own] {
            // Each echo declares and answers on its own key, as a robot's favor queryable.
            let key = fleet.keys().raw_of(scope, robot.id());
            let reply_key = key.clone();
            let id = robot.id().as_bytes().to_vec();
            let declared =
                |e: zenoh::Error| anyhow!("robot {}: cannot declare {key}: {e}", robot.id());
            if echo == Echo::Callback {
                let queryable = robot
                    .session()
                    .declare_queryable(&key)
                    .callback(move |query| {
                        if let Err(e) = query.reply(reply_key.clone(), id.clone()).wait() {
                            tracing::debug!(error = %e, "raw echo not sent");
                        }
                    })
                    .await
                    .map_err(declared)?;
                echoes.callbacks.push(queryable);
                continue;
            }
            let queryable = robot
                .session()
                .declare_queryable(&key)
                .await
                .map_err(declared)?;
            let session = robot.session().clone();
            let put_key = (echo == Echo::TaskPut)
                .then(|| format!("{}/bench", fleet.keys().telemetry(robot.id())));
            echoes.tasks.push(tokio::spawn(async move {
                while let Ok(query) = queryable.recv_async().await {
                    let (id, session, put_key) = (id.clone(), session.clone(), put_key.clone());
                    let reply_key = reply_key.clone();
                    tokio::spawn(async move {
                        if let Err(e) = query.reply(reply_key, id).await {
                            tracing::debug!(error = %e, "raw echo not sent");
                        }
                        if let Some(key) = put_key {
                            let _ = session.put(key, vec![0u8; STATUS_BYTES]).await;
                        }
                    });
                }
            }));
        }
    }
    Ok(echoes)
}

/// One raw round: a `get` to every echo on each of `keys` (at once); the time until the
/// last reply (zenoh's final reply of the last `get`) and how many robots other than `me`
/// answered.
pub async fn raw_round(session: &Session, keys: &[String], me: &str) -> Result<(f64, usize)> {
    let started = Instant::now();
    let bytes = vec![0u8; RAW_REQUEST_BYTES];
    let mut replies = capmesh_mesh::get_all(session, keys, bytes, RAW_TIMEOUT)
        .await
        .map_err(|e| anyhow!("raw round: {e}"))?;
    let mut answered = 0;
    while let Some(reply) = replies.recv().await {
        if let Ok(sample) = reply.result() {
            if sample.payload().to_bytes().as_ref() != me.as_bytes() {
                answered += 1;
            }
        }
    }
    Ok((started.elapsed().as_secs_f64() * 1e3, answered))
}
