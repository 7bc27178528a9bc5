//! The mesh half of the bridge: [`Bridge`] subscribes on a zenoh session to what observers
//! see (every robot's status, Phase 1 records and events, the world's snapshots, the teams'
//! ODKG updates), decodes with `capmesh_protocol::wire` and hands the messages to one
//! [`Logger`] on a thread of its own.
//!
//! ```text
//!  robot/*/telemetry ─┐ (status and events)
//!  robot/*/decision  ├─ one task per subscriber: decode ─▶ bounded queue ─▶ logger thread
//!  world/snapshot    │                                                     (Logger::log, then
//!  robot/*/odkg     ─┘                                                      flush_pending when
//!                                                                           the queue runs dry)
//! ```
//!
//! The logger never shares a thread with an `.await`: rerun keeps its current time per
//! thread, and setting the time and logging stay in one synchronous call. The queue is
//! bounded, so a slow sink slows the subscribers down (zenoh buffers) instead of growing
//! memory. Bytes that do not decode are counted by reason and reported once per key (as a
//! `tracing` warning and a line on the recording's `bridge` entity); nothing panics.

use crate::logger::{Logger, LoggerStats};
use crate::VizError;
use capmesh_protocol::keys::Keys;
use capmesh_protocol::{wire, Message, WireError};
use std::collections::{BTreeMap, BTreeSet};
use tokio::sync::{mpsc, watch};

/// Messages waiting for the logger, at most.
const QUEUE: usize = 1024;
/// Messages logged between two flushes of the fleet's batch, at most (under a steady
/// stream the queue never runs dry).
const MAX_BATCH: usize = 512;

/// What the bridge did, returned by [`Bridge::stop`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BridgeStats {
    /// What the logger logged: messages per kind, batches, ignored kinds.
    pub logger: LoggerStats,
    /// Payloads that did not decode.
    pub bad: u64,
    /// The same, by reason (`malformed`, `version`, `too_large`, `not_capmesh`).
    pub bad_by_reason: BTreeMap<String, u64>,
    /// Messages that decoded but could not be logged (rerun refused them).
    pub log_errors: u64,
    /// Why the recording could not be completed at the end, if it could not.
    pub finish_error: Option<String>,
}

impl BridgeStats {
    /// Messages logged, all kinds together.
    pub fn logged_total(&self) -> u64 {
        self.logger.logged.values().sum()
    }
}

/// What a subscriber hands to the logger.
enum Incoming {
    Message(Box<Message>),
    Bad { key: String, error: WireError },
}

/// A running bridge: subscribers on the mesh feeding one [`Logger`]. Stop it with
/// [`Bridge::stop`], which completes the recording; dropping it stops the subscribers
/// without waiting for the recording to be complete.
pub struct Bridge {
    _session: zenoh::Session,
    subscribed: Vec<String>,
    stop: watch::Sender<bool>,
    forwarders: Vec<tokio::task::JoinHandle<()>>,
    logger: Option<std::thread::JoinHandle<BridgeStats>>,
}

impl Bridge {
    /// Subscribes on `session` to the observers' keys of `keys`' fleet (telemetry, decisions,
    /// world snapshots, team ODKG updates) and starts logging into `logger`. Needs a
    /// tokio runtime (the subscribers are tasks; the logger is a thread of its own).
    pub async fn start(
        session: zenoh::Session,
        keys: Keys,
        logger: Logger,
    ) -> Result<Bridge, VizError> {
        let subscribed = vec![
            keys.all_telemetry(),
            keys.all_decisions(),
            keys.world_snapshot(),
            keys.all_team_odkg(),
        ];
        let mut subscribers = Vec::with_capacity(subscribed.len());
        for key in &subscribed {
            let sub =
                session
                    .declare_subscriber(key.clone())
                    .await
                    .map_err(|e| VizError::Subscribe {
                        key: key.clone(),
                        reason: e.to_string(),
                    })?;
            subscribers.push(sub);
        }
        let (tx, rx) = mpsc::channel(QUEUE);
        let (stop, stop_rx) = watch::channel(false);
        let thread = std::thread::Builder::new()
            .name("capmesh-viz-logger".into())
            .spawn(move || run_logger(logger, rx))?;
        let forwarders = subscribers
            .into_iter()
            .map(|sub| {
                let tx = tx.clone();
                let mut stop = stop_rx.clone();
                tokio::spawn(async move {
                    loop {
                        let sample = tokio::select! {
                            biased;
                            _ = stop.changed() => {
                                // What was received before the stop is still logged.
                                while let Ok(Some(sample)) = sub.try_recv() {
                                    if tx.send(incoming(&sample)).await.is_err() {
                                        break;
                                    }
                                }
                                break;
                            }
                            r = sub.recv_async() => match r {
                                Ok(sample) => sample,
                                Err(_) => break,
                            },
                        };
                        if tx.send(incoming(&sample)).await.is_err() {
                            break;
                        }
                    }
                    if let Err(e) = sub.undeclare().await {
                        tracing::debug!(reason = %e, "viz: undeclaring a subscriber failed");
                    }
                })
            })
            .collect();
        // Whoever was there before the bridge: ask every robot and the world for the
        // current state (what they publish from now on the subscribers receive).
        let mut forwarders: Vec<tokio::task::JoinHandle<()>> = forwarders;
        forwarders.push(tokio::spawn(greet(
            session.clone(),
            vec![keys.rpc("*", "*"), keys.world_snapshot()],
            tx.clone(),
        )));
        Ok(Bridge {
            _session: session,
            subscribed,
            stop,
            forwarders,
            logger: Some(thread),
        })
    }

    /// The key expressions it subscribes to.
    pub fn subscribed(&self) -> &[String] {
        &self.subscribed
    }

    /// Stops the subscribers, logs what is still queued, flushes the recording and closes
    /// it (an `.rrd` file is complete when this returns), and says what the bridge did.
    pub async fn stop(mut self) -> BridgeStats {
        let _ = self.stop.send(true);
        for f in self.forwarders.drain(..) {
            let _ = f.await;
        }
        let Some(thread) = self.logger.take() else {
            return BridgeStats::default();
        };
        match tokio::task::spawn_blocking(move || thread.join()).await {
            Ok(Ok(stats)) => stats,
            _ => BridgeStats {
                finish_error: Some("the logger thread panicked".into()),
                ..BridgeStats::default()
            },
        }
    }
}

/// Decodes a sample for the logger.
/// How long the bridge waits for the answers to its hello.
const HELLO_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

/// Sends a [`Message::Hello`] to every queryable on `keys` and forwards the answers.
async fn greet(session: zenoh::Session, keys: Vec<String>, tx: mpsc::Sender<Incoming>) {
    for key in keys {
        let mut replies =
            match capmesh_mesh::call(&session, &key, &Message::Hello, HELLO_TIMEOUT).await {
                Ok(r) => r,
                Err(e) => {
                    tracing::debug!(%key, reason = %e, "viz: hello not sent");
                    continue;
                }
            };
        while let Some(reply) = replies.recv_raw().await {
            let item = match reply.message {
                Ok(m) => Incoming::Message(Box::new(m)),
                Err(error) => Incoming::Bad {
                    key: reply.key,
                    error,
                },
            };
            if tx.send(item).await.is_err() {
                return;
            }
        }
    }
}

fn incoming(sample: &zenoh::sample::Sample) -> Incoming {
    match wire::decode(&sample.payload().to_bytes()) {
        Ok(m) => Incoming::Message(Box::new(m)),
        Err(error) => Incoming::Bad {
            key: sample.key_expr().as_str().to_string(),
            error,
        },
    }
}

/// The logger thread: logs every message, flushes the fleet's batch whenever the queue
/// runs dry (or every [`MAX_BATCH`] messages), and completes the recording once every
/// subscriber is gone.
fn run_logger(mut logger: Logger, mut rx: mpsc::Receiver<Incoming>) -> BridgeStats {
    let mut stats = BridgeStats::default();
    let mut failed_kinds = BTreeSet::new();
    let mut handle = |logger: &mut Logger, stats: &mut BridgeStats, item: Incoming| match item {
        Incoming::Message(m) => {
            if let Err(e) = logger.log(&m) {
                stats.log_errors += 1;
                if failed_kinds.insert(m.kind()) {
                    tracing::warn!(kind = m.kind(), reason = %e, "viz: cannot log a message (further failures of this kind are only counted)");
                }
            }
        }
        Incoming::Bad { key, error } => {
            stats.bad += 1;
            *stats
                .bad_by_reason
                .entry(error.kind().to_string())
                .or_default() += 1;
            if !matches!(logger.note_once(&key, &error.to_string()), Ok(false)) {
                tracing::warn!(%key, reason = %error, "viz: dropped bytes that do not decode (further ones on this key are only counted)");
            }
        }
    };
    while let Some(item) = rx.blocking_recv() {
        handle(&mut logger, &mut stats, item);
        for _ in 0..MAX_BATCH {
            match rx.try_recv() {
                Ok(item) => handle(&mut logger, &mut stats, item),
                Err(_) => break,
            }
        }
        if let Err(e) = logger.flush_pending() {
            stats.log_errors += 1;
            tracing::warn!(reason = %e, "viz: cannot log the fleet");
        }
    }
    stats.logger = logger.stats().clone();
    match logger.finish() {
        Ok(s) => stats.logger = s,
        Err(e) => {
            tracing::warn!(reason = %e, "viz: the recording could not be completed");
            stats.finish_error = Some(e.to_string());
        }
    }
    stats
}
