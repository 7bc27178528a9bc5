//! The durable job store: one SQLite file (WAL mode, `synchronous = FULL`: a state change is
//! on disk before [`Store`]'s call returns, so before the dispatcher acts on it).
//!
//! Tables (schema version [`SCHEMA_VERSION`] in `PRAGMA user_version`, the file marked as
//! capmesh's by `PRAGMA application_id` = [`APPLICATION_ID`]):
//! - `jobs`: one row per submitted job: its spec and site as JSON, method, priority,
//!   deadline, state, attempts, `next_try_at_ms`, the current offer, the last reason,
//!   created and updated;
//! - `offers`: one row per offer ever made (`AUTOINCREMENT`: an offer id is never reused,
//!   not even after a restart or a crash; a new store's ids start after a random point of
//!   `[2^32, 2^47)` (`offer_id_base`), so that another sender's offers on the fleet, which
//!   count from 1, are not taken by the robots for this store's), with the robot it went to,
//!   the robot responsible for it now, and when it ended; a partial unique index allows one
//!   open offer per job;
//! - `history`: append-only (triggers refuse updates and deletes), one row per transition
//!   of a job: `(job, seq, at, from_state, to_state, reason)`.
//!
//! Every state change is one `IMMEDIATE` transaction: the job's row, its offer's row and
//! the history line are written together or not at all; an illegal transition is an error
//! ([`DispatchError::IllegalTransition`]) and changes nothing.
//!
//! Opening a file that is not SQLite, is corrupt, belongs to another application or was
//! written by a newer schema is an error that names the file; nothing panics. Opening finds
//! the jobs that were in flight when the last process died ([`Store::resume`]).
//!
//! Times are Unix time in ms, given by the caller (`now_ms`): the store reads no clock.

use crate::error::{DispatchError, Result};
use crate::job::{HistoryEntry, Job, JobId, JobState, NewJob, OfferRow};
use crate::schedule::{self, Disposition, Resume, RetryPolicy, Sight, Verdict};
use capmesh_protocol::messages::robot_to_observer::JobRecord;
use rusqlite::{params, Connection, OptionalExtension, Transaction, TransactionBehavior};
use std::path::{Path, PathBuf};
use std::time::Duration;

mod row;
use row::{RawJob, JOB_COLUMNS};

/// The schema this build writes and reads.
pub const SCHEMA_VERSION: i64 = 1;

/// `PRAGMA application_id` of a dispatch store: `cmdq`.
pub const APPLICATION_ID: i64 = 0x636d_6471;

/// How long a call waits for another connection's write lock before it fails.
const BUSY_TIMEOUT: Duration = Duration::from_secs(5);

const SCHEMA: &str = "
CREATE TABLE jobs (
    id             INTEGER PRIMARY KEY AUTOINCREMENT,
    spec_id        TEXT    NOT NULL,
    spec           TEXT    NOT NULL,
    method         TEXT    NOT NULL,
    site           TEXT,
    priority       INTEGER NOT NULL,
    deadline_ms    INTEGER,
    state          TEXT    NOT NULL CHECK (state IN
                       ('queued', 'offered', 'running', 'done', 'failed', 'cancelled')),
    attempts       INTEGER NOT NULL,
    next_try_at_ms INTEGER NOT NULL,
    offer_id       INTEGER REFERENCES offers (offer_id),
    reason         TEXT,
    created_ms     INTEGER NOT NULL,
    updated_ms     INTEGER NOT NULL
);
CREATE INDEX jobs_by_state ON jobs (state);
CREATE TABLE offers (
    offer_id    INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id      INTEGER NOT NULL REFERENCES jobs (id),
    robot       TEXT    NOT NULL,
    responsible TEXT    NOT NULL,
    offered_ms  INTEGER NOT NULL,
    ended_ms    INTEGER
);
CREATE UNIQUE INDEX offers_one_open_per_job ON offers (job_id) WHERE ended_ms IS NULL;
CREATE TABLE history (
    job_id     INTEGER NOT NULL REFERENCES jobs (id),
    seq        INTEGER NOT NULL,
    at_ms      INTEGER NOT NULL,
    from_state TEXT,
    to_state   TEXT    NOT NULL,
    reason     TEXT    NOT NULL,
    PRIMARY KEY (job_id, seq)
);
CREATE TRIGGER history_no_update BEFORE UPDATE ON history
    BEGIN SELECT RAISE(ABORT, 'history is append-only'); END;
CREATE TRIGGER history_no_delete BEFORE DELETE ON history
    BEGIN SELECT RAISE(ABORT, 'history is append-only'); END;
";

/// The durable job store. One process owns it (the dispatcher); it is not `Sync`.
#[derive(Debug)]
pub struct Store {
    conn: Connection,
    path: PathBuf,
}

/// How a store's connection writes, as SQLite reports it (for tests and `capmesh jobs`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Durability {
    /// `wal`.
    pub journal_mode: String,
    /// 2: `FULL`.
    pub synchronous: i64,
}

impl Store {
    /// Opens the store at `path`, creating it (and its schema) when the file is missing or
    /// empty.
    pub fn open(path: impl AsRef<Path>) -> Result<Store> {
        let path = path.as_ref().to_path_buf();
        let open_err = |source| DispatchError::Open {
            path: path.clone(),
            source,
        };
        let conn = Connection::open(&path).map_err(open_err)?;
        conn.busy_timeout(BUSY_TIMEOUT).map_err(open_err)?;
        // The first read: a file that is not SQLite fails here ("file is not a database").
        let application_id: i64 = conn
            .pragma_query_value(None, "application_id", |r| r.get(0))
            .map_err(open_err)?;
        let version: i64 = conn
            .pragma_query_value(None, "user_version", |r| r.get(0))
            .map_err(open_err)?;
        let objects: i64 = conn
            .query_row("SELECT count(*) FROM sqlite_master", [], |r| r.get(0))
            .map_err(open_err)?;
        let fresh = application_id == 0 && version == 0 && objects == 0;
        if !fresh {
            if application_id != APPLICATION_ID {
                return Err(DispatchError::NotAStore {
                    path,
                    why: format!(
                        "application_id {application_id:#x} with {objects} schema object(s), \
                         not capmesh's {APPLICATION_ID:#x}"
                    ),
                });
            }
            if version != SCHEMA_VERSION {
                return Err(DispatchError::SchemaVersion {
                    path,
                    found: version,
                    supported: SCHEMA_VERSION,
                });
            }
            let check: String = conn
                .query_row("PRAGMA quick_check", [], |r| r.get(0))
                .map_err(open_err)?;
            if check != "ok" {
                return Err(DispatchError::NotAStore {
                    path,
                    why: format!("corrupt: {check}"),
                });
            }
        }
        let mode: String = conn
            .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
            .map_err(open_err)?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(DispatchError::NotAStore {
                path,
                why: format!(
                    "journal_mode stays {mode}, WAL refused (a read-only or network file system?)"
                ),
            });
        }
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(open_err)?;
        conn.pragma_update(None, "foreign_keys", true)
            .map_err(open_err)?;
        let mut store = Store { conn, path };
        if fresh {
            store.create()?;
        }
        Ok(store)
    }

    fn create(&mut self) -> Result<()> {
        let path = self.path.clone();
        let tx = self.begin("create the schema")?;
        tx.execute_batch(SCHEMA)
            .and_then(|()| {
                tx.execute(
                    "INSERT INTO sqlite_sequence (name, seq) VALUES ('offers', ?1)",
                    [offer_id_base()],
                )
                .map(|_| ())
            })
            .and_then(|()| tx.pragma_update(None, "application_id", APPLICATION_ID))
            .and_then(|()| tx.pragma_update(None, "user_version", SCHEMA_VERSION))
            .and_then(|()| tx.commit())
            .map_err(|source| DispatchError::Sql {
                path,
                what: "create the schema",
                source,
            })
    }

    /// The store's file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// How this connection writes.
    pub fn durability(&self) -> Result<Durability> {
        let what = "read the journal settings";
        Ok(Durability {
            journal_mode: self
                .conn
                .pragma_query_value(None, "journal_mode", |r| r.get(0))
                .map_err(|e| self.sql(what, e))?,
            synchronous: self
                .conn
                .pragma_query_value(None, "synchronous", |r| r.get(0))
                .map_err(|e| self.sql(what, e))?,
        })
    }

    fn sql(&self, what: &'static str, source: rusqlite::Error) -> DispatchError {
        DispatchError::Sql {
            path: self.path.clone(),
            what,
            source,
        }
    }

    fn begin(&mut self, what: &'static str) -> Result<Transaction<'_>> {
        let path = self.path.clone();
        self.conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(|source| DispatchError::Sql { path, what, source })
    }

    /// Adds `job` to the queue (state `queued`, due at once); its history starts with
    /// `submitted`.
    pub fn submit(&mut self, job: &NewJob, now_ms: i64) -> Result<JobId> {
        let spec = serde_json::to_string(&job.spec).map_err(|source| DispatchError::Encode {
            job: job.spec.id.clone(),
            field: "spec",
            source,
        })?;
        let site = job
            .site
            .as_ref()
            .map(serde_json::to_string)
            .transpose()
            .map_err(|source| DispatchError::Encode {
                job: job.spec.id.clone(),
                field: "site",
                source,
            })?;
        let what = "submit a job";
        let sql = sql_error(self.path.clone(), what);
        let tx = self.begin(what)?;
        tx.execute(
            "INSERT INTO jobs (spec_id, spec, method, site, priority, deadline_ms, state, \
             attempts, next_try_at_ms, reason, created_ms, updated_ms) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, 'queued', 0, 0, 'submitted', ?7, ?7)",
            params![
                job.spec.id,
                spec,
                job.method.to_string(),
                site,
                job.priority,
                job.deadline_ms,
                now_ms
            ],
        )
        .map_err(&sql)?;
        let id = tx.last_insert_rowid();
        append_history(&tx, id, now_ms, None, JobState::Queued, "submitted").map_err(&sql)?;
        tx.commit().map_err(&sql)?;
        Ok(id)
    }

    /// The job `id`.
    pub fn job(&self, id: JobId) -> Result<Job> {
        let sql = format!(
            "SELECT {JOB_COLUMNS} FROM jobs j LEFT JOIN offers o ON o.offer_id = j.offer_id \
             WHERE j.id = ?1"
        );
        let row = self
            .conn
            .query_row(&sql, [id], RawJob::read)
            .optional()
            .map_err(|e| self.sql("read a job", e))?;
        row.ok_or(DispatchError::NoSuchJob(id))?.decode(&self.path)
    }

    /// Every job, by id.
    pub fn jobs(&self) -> Result<Vec<Job>> {
        self.select_jobs("", [])
    }

    /// The jobs in `state`, by id.
    pub fn jobs_in(&self, state: JobState) -> Result<Vec<Job>> {
        self.select_jobs("WHERE j.state = ?1", [state.name()])
    }

    fn select_jobs<P: rusqlite::Params>(&self, filter: &str, params: P) -> Result<Vec<Job>> {
        let what = "list jobs";
        let sql = format!(
            "SELECT {JOB_COLUMNS} FROM jobs j LEFT JOIN offers o ON o.offer_id = j.offer_id \
             {filter} ORDER BY j.id"
        );
        let mut stmt = self.conn.prepare(&sql).map_err(|e| self.sql(what, e))?;
        let raws = stmt
            .query_map(params, RawJob::read)
            .and_then(|rows| rows.collect::<rusqlite::Result<Vec<_>>>())
            .map_err(|e| self.sql(what, e))?;
        raws.into_iter().map(|r| r.decode(&self.path)).collect()
    }

    /// `job`'s history, in order.
    pub fn history(&self, job: JobId) -> Result<Vec<HistoryEntry>> {
        let what = "read a job's history";
        let mut stmt = self
            .conn
            .prepare(
                "SELECT seq, at_ms, from_state, to_state, reason FROM history \
                 WHERE job_id = ?1 ORDER BY seq",
            )
            .map_err(|e| self.sql(what, e))?;
        let rows = stmt
            .query_map([job], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get::<_, Option<String>>(2)?,
                    r.get::<_, String>(3)?,
                    r.get::<_, String>(4)?,
                ))
            })
            .and_then(|rows| rows.collect::<rusqlite::Result<Vec<_>>>())
            .map_err(|e| self.sql(what, e))?;
        let state = |name: &str| {
            JobState::from_name(name).ok_or_else(|| DispatchError::Corrupt {
                path: self.path.clone(),
                job,
                field: "history state",
                why: format!("unknown state `{name}`"),
            })
        };
        rows.into_iter()
            .map(|(seq, at_ms, from, to, reason)| {
                Ok(HistoryEntry {
                    job,
                    seq: u32::try_from(seq).unwrap_or(u32::MAX),
                    at_ms,
                    from: from.as_deref().map(state).transpose()?,
                    to: state(&to)?,
                    reason,
                })
            })
            .collect()
    }

    /// Every offer of `job`, oldest first.
    pub fn offers(&self, job: JobId) -> Result<Vec<OfferRow>> {
        let what = "read a job's offers";
        let mut stmt = self
            .conn
            .prepare(
                "SELECT offer_id, robot, offered_ms, ended_ms FROM offers \
                 WHERE job_id = ?1 ORDER BY offer_id",
            )
            .map_err(|e| self.sql(what, e))?;
        let rows = stmt
            .query_map([job], |r| {
                Ok(OfferRow {
                    offer_id: r.get::<_, i64>(0)?.unsigned_abs(),
                    job,
                    robot: r.get(1)?,
                    offered_ms: r.get(2)?,
                    ended_ms: r.get(3)?,
                })
            })
            .and_then(|rows| rows.collect::<rusqlite::Result<Vec<_>>>())
            .map_err(|e| self.sql(what, e))?;
        Ok(rows)
    }

    /// The jobs that were offered or running when the last process stopped, to follow
    /// rather than offer again ([`schedule::resume`]).
    pub fn resume(&self) -> Result<Vec<Resume>> {
        let mut jobs = self.jobs_in(JobState::Offered)?;
        jobs.extend(self.jobs_in(JobState::Running)?);
        Ok(schedule::resume(&jobs))
    }

    /// Offers the queued `job` to `robot`: a fresh offer id (never used before in this
    /// store), one more attempt, state `offered`. The id is on disk when this returns, so the
    /// offer may be sent.
    pub fn offer(&mut self, job: JobId, robot: &str, now_ms: i64) -> Result<u64> {
        let mut offer_id = 0;
        self.change(job, JobState::Offered, now_ms, Expect::Any, |tx| {
            tx.execute(
                "INSERT INTO offers (job_id, robot, responsible, offered_ms) VALUES (?1, ?2, ?2, ?3)",
                params![job, robot, now_ms],
            )?;
            let id = tx.last_insert_rowid();
            tx.execute(
                "UPDATE jobs SET offer_id = ?2, attempts = attempts + 1 WHERE id = ?1",
                params![job, id],
            )?;
            offer_id = id.unsigned_abs();
            Ok(format!("offered to {robot} as offer {id}"))
        })?;
        Ok(offer_id)
    }

    /// Applies `disposition` (from [`schedule::after_record`]) to `job`, whose current offer
    /// must be `offer_id` ([`DispatchError::StaleOffer`] otherwise, and nothing changes).
    /// Returns the job's state after it.
    pub fn apply(
        &mut self,
        job: JobId,
        offer_id: u64,
        disposition: &Disposition,
        now_ms: i64,
    ) -> Result<JobState> {
        // Checked here to choose between a take-over and a transition, and again inside the
        // transaction that writes.
        let current = self.job(job)?;
        let held = current
            .offer
            .as_ref()
            .and_then(|o| i64::try_from(o.offer_id).ok());
        check_offer(job, current.state, held, Some(offer_id))?;
        match disposition {
            Disposition::Run { responsible } if current.state == JobState::Running => {
                self.take_over(job, offer_id, responsible, now_ms)?;
                Ok(JobState::Running)
            }
            Disposition::Run { responsible } => {
                self.change(
                    job,
                    JobState::Running,
                    now_ms,
                    Expect::Offer(offer_id),
                    |tx| {
                        tx.execute(
                            "UPDATE offers SET responsible = ?2 WHERE offer_id = ?1",
                            params![row_id(offer_id), responsible],
                        )?;
                        Ok(format!("committed, {responsible} responsible"))
                    },
                )?;
                Ok(JobState::Running)
            }
            Disposition::Requeue {
                next_try_at_ms,
                reason,
            } => {
                self.change(
                    job,
                    JobState::Queued,
                    now_ms,
                    Expect::Offer(offer_id),
                    |tx| {
                        end_offer(tx, offer_id, now_ms)?;
                        tx.execute(
                            "UPDATE jobs SET offer_id = NULL, next_try_at_ms = ?2 WHERE id = ?1",
                            params![job, next_try_at_ms],
                        )?;
                        Ok(reason.clone())
                    },
                )?;
                Ok(JobState::Queued)
            }
            Disposition::Done => {
                self.change(job, JobState::Done, now_ms, Expect::Offer(offer_id), |tx| {
                    end_offer(tx, offer_id, now_ms)?;
                    Ok("done".to_string())
                })?;
                Ok(JobState::Done)
            }
            Disposition::Fail { reason } => {
                self.change(
                    job,
                    JobState::Failed,
                    now_ms,
                    Expect::Offer(offer_id),
                    |tx| {
                        end_offer(tx, offer_id, now_ms)?;
                        Ok(reason.clone())
                    },
                )?;
                Ok(JobState::Failed)
            }
        }
    }

    /// A record of `job`'s current offer: classified ([`schedule::classify`]), decided
    /// ([`schedule::after_record`]) and applied, in one go. `sight.others_in_flight` is
    /// filled in from the store (other jobs offered or running). Returns what was done.
    pub fn record(
        &mut self,
        job: JobId,
        record: &JobRecord,
        policy: &RetryPolicy,
        now_ms: i64,
    ) -> Result<Disposition> {
        let current = self.job(job)?;
        let others = self
            .conn
            .query_row(
                "SELECT count(*) FROM jobs WHERE state IN ('offered', 'running') AND id != ?1",
                [job],
                |r| r.get::<_, i64>(0),
            )
            .map_err(|e| self.sql("count jobs in flight", e))?;
        let verdict = schedule::classify(
            record,
            Sight {
                others_in_flight: others > 0,
            },
        );
        let disposition = schedule::after_record(&current, &verdict, policy, now_ms);
        self.apply(job, record.offer_id, &disposition, now_ms)?;
        Ok(disposition)
    }

    /// The robot responsible for `job`'s offer `offer_id` is lost and nobody took the job
    /// over: like a record of [`schedule::Transient::TeamLost`].
    pub fn lost(
        &mut self,
        job: JobId,
        offer_id: u64,
        why: &str,
        policy: &RetryPolicy,
        now_ms: i64,
    ) -> Result<Disposition> {
        let current = self.job(job)?;
        let verdict = Verdict::Retry(schedule::Transient::TeamLost(why.to_string()));
        let disposition = schedule::after_record(&current, &verdict, policy, now_ms);
        self.apply(job, offer_id, &disposition, now_ms)?;
        Ok(disposition)
    }

    /// The queued `job`'s deadline passed: it fails ([`schedule::DEADLINE_PASSED`]).
    pub fn expire(&mut self, job: JobId, now_ms: i64) -> Result<()> {
        self.change(
            job,
            JobState::Failed,
            now_ms,
            Expect::From(JobState::Queued),
            |_| Ok(schedule::DEADLINE_PASSED.to_string()),
        )
    }

    /// Cancels `job` (queued, offered or running; its open offer ends). The robot holding it
    /// is not told: the protocol has no cancel message yet, so a running team finishes and
    /// its final record is stale ([`DispatchError::StaleOffer`]).
    pub fn cancel(&mut self, job: JobId, reason: &str, now_ms: i64) -> Result<()> {
        self.change(job, JobState::Cancelled, now_ms, Expect::Any, |tx| {
            tx.execute(
                "UPDATE offers SET ended_ms = ?2 WHERE job_id = ?1 AND ended_ms IS NULL",
                params![job, now_ms],
            )?;
            Ok(format!("cancelled: {reason}"))
        })
    }

    /// A running job's responsible robot changed (a take-over): the offer follows the new
    /// robot; the history says so in a line from `running` to `running`.
    fn take_over(&mut self, job: JobId, offer_id: u64, robot: &str, now_ms: i64) -> Result<()> {
        let what = "record a take-over";
        let sql = sql_error(self.path.clone(), what);
        let tx = self.begin(what)?;
        let (state, offer): (String, Option<i64>) = tx
            .query_row(
                "SELECT state, offer_id FROM jobs WHERE id = ?1",
                [job],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .map_err(&sql)?;
        if state != JobState::Running.name() {
            return Err(DispatchError::StaleOffer {
                job,
                offer_id,
                current: None,
            });
        }
        check_offer(job, JobState::Running, offer, Some(offer_id))?;
        let before: String = tx
            .query_row(
                "SELECT responsible FROM offers WHERE offer_id = ?1",
                [row_id(offer_id)],
                |r| r.get(0),
            )
            .map_err(&sql)?;
        if before == robot {
            return Ok(());
        }
        tx.execute(
            "UPDATE offers SET responsible = ?2 WHERE offer_id = ?1",
            params![row_id(offer_id), robot],
        )
        .map_err(&sql)?;
        tx.execute(
            "UPDATE jobs SET updated_ms = ?2 WHERE id = ?1",
            params![job, now_ms],
        )
        .map_err(&sql)?;
        let line = format!("{robot} responsible (was {before})");
        append_history(
            &tx,
            job,
            now_ms,
            Some(JobState::Running),
            JobState::Running,
            &line,
        )
        .map_err(&sql)?;
        tx.commit().map_err(&sql)
    }

    /// One transition of `job` to `to`, in one transaction: `extra` writes what the
    /// transition needs beside the state and returns the history's reason; the job's state,
    /// reason and `updated_ms` and the history line follow. Illegal: nothing is written.
    fn change<F>(
        &mut self,
        job: JobId,
        to: JobState,
        now_ms: i64,
        expect: Expect,
        extra: F,
    ) -> Result<()>
    where
        F: FnOnce(&Transaction<'_>) -> rusqlite::Result<String>,
    {
        let what = "change a job's state";
        let path = self.path.clone();
        let sql = sql_error(path.clone(), what);
        let tx = self.begin(what)?;
        let row: Option<(String, Option<i64>)> = tx
            .query_row(
                "SELECT state, offer_id FROM jobs WHERE id = ?1",
                [job],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()
            .map_err(&sql)?;
        let (state, offer) = row.ok_or(DispatchError::NoSuchJob(job))?;
        let from = JobState::from_name(&state).ok_or_else(|| DispatchError::Corrupt {
            path: path.clone(),
            job,
            field: "state",
            why: format!("unknown state `{state}`"),
        })?;
        match expect {
            Expect::Any => {}
            Expect::Offer(id) => check_offer(job, from, offer, Some(id))?,
            Expect::From(state) if state == from => {}
            Expect::From(_) => return Err(DispatchError::IllegalTransition { job, from, to }),
        }
        if !from.can_go_to(to) {
            return Err(DispatchError::IllegalTransition { job, from, to });
        }
        let reason = extra(&tx).map_err(&sql)?;
        tx.execute(
            "UPDATE jobs SET state = ?2, reason = ?3, updated_ms = ?4 WHERE id = ?1",
            params![job, to.name(), reason, now_ms],
        )
        .map_err(&sql)?;
        append_history(&tx, job, now_ms, Some(from), to, &reason).map_err(&sql)?;
        tx.commit().map_err(&sql)
    }
}

/// An offer id as its row id (ids are 1, 2, ...; one beyond `i64` names no row).
/// What a failed statement of `what` on the store at `path` becomes.
fn sql_error(path: PathBuf, what: &'static str) -> impl Fn(rusqlite::Error) -> DispatchError {
    move |source| DispatchError::Sql {
        path: path.clone(),
        what,
        source,
    }
}

fn row_id(offer_id: u64) -> i64 {
    i64::try_from(offer_id).unwrap_or(-1)
}

/// What a transition requires of the job beside its legality.
#[derive(Debug, Clone, Copy)]
enum Expect {
    /// Nothing.
    Any,
    /// In flight under this offer ([`DispatchError::StaleOffer`] otherwise).
    Offer(u64),
    /// In this state ([`DispatchError::IllegalTransition`] otherwise).
    From(JobState),
}

/// A change asked for offer `expected` of `job` (`None`: for no particular offer) is stale
/// unless the job is in flight under exactly that offer.
fn check_offer(
    job: JobId,
    state: JobState,
    current: Option<i64>,
    expected: Option<u64>,
) -> Result<()> {
    let Some(offer_id) = expected else {
        return Ok(());
    };
    let current = current
        .map(i64::unsigned_abs)
        .filter(|_| state.is_in_flight());
    if current == Some(offer_id) {
        Ok(())
    } else {
        Err(DispatchError::StaleOffer {
            job,
            offer_id,
            current,
        })
    }
}

fn end_offer(tx: &Transaction<'_>, offer_id: u64, now_ms: i64) -> rusqlite::Result<()> {
    tx.execute(
        "UPDATE offers SET ended_ms = ?2 WHERE offer_id = ?1 AND ended_ms IS NULL",
        params![row_id(offer_id), now_ms],
    )
    .map(|_| ())
}

fn append_history(
    tx: &Transaction<'_>,
    job: JobId,
    at_ms: i64,
    from: Option<JobState>,
    to: JobState,
    reason: &str,
) -> rusqlite::Result<()> {
    tx.execute(
        "INSERT INTO history (job_id, seq, at_ms, from_state, to_state, reason) \
         SELECT ?1, coalesce(max(seq), 0) + 1, ?2, ?3, ?4, ?5 FROM history WHERE job_id = ?1",
        params![job, at_ms, from.map(JobState::name), to.name(), reason],
    )
    .map(|_| ())
}

/// Where a new store's offer ids start (the first is one more): a random point of
/// `[2^32, 2^47)`, from std's randomly keyed SipHash over the clock. Robots tell offers apart
/// by job and offer id (they cannot tell operators apart), and `capmesh sim` and a fleet's
/// own offers count from 1: a store counting from 1 too would hand out ids those already
/// used for the same job (a robot would take this store's offer for that one, held already).
/// Below 2^53, so the ids stay exact as JSON numbers (`capmesh jobs --json`).
fn offer_id_base() -> i64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    h.write_u128(nanos);
    let span = (1_u64 << 47) - (1_u64 << 32);
    i64::try_from((1_u64 << 32) + h.finish() % span).unwrap_or(1 << 32)
}
