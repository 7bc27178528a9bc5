//! What the tests share: a job, a robot's record of it, a store in a fresh directory.

use capmesh_dispatch::{NewJob, Store};
use capmesh_protocol::messages::robot_to_observer::{JobRecord, JobStatus};
use capmesh_protocol::messages::to_robot::{JobOffer, Site};
use capmesh_protocol::{Component, Domain, JobSpec, Method};
use std::path::PathBuf;

/// A job that needs one level-1 gripper.
pub fn spec(id: &str) -> JobSpec {
    JobSpec {
        id: id.to_string(),
        description: format!("test job {id}"),
        levels: Default::default(),
        requirements: vec![Component {
            domain: Domain::Manipulation,
            level: 1,
            kind: 1,
            count: 1,
            position: [1, 1, 1],
        }],
        task: None,
    }
}

/// `spec(id)` for Method 1, priority 0, no deadline.
pub fn new_job(id: &str) -> NewJob {
    NewJob::new(spec(id), Method::Passive)
}

/// A job with a site, so the site's JSON goes through the store too.
pub fn new_job_with_site(id: &str) -> NewJob {
    let mut job = new_job(id);
    job.site = Some(Site {
        objects: Vec::new(),
        relations: Vec::new(),
        issued_s: 12.5,
    });
    job
}

/// `agent`'s record of offer `offer_id` of job `id`.
pub fn record(
    offer_id: u64,
    id: &str,
    agent: &str,
    status: JobStatus,
    reason: Option<&str>,
) -> JobRecord {
    let offer = JobOffer::new(offer_id, spec(id), Method::Passive);
    let mut r = JobRecord::failed_offer(&offer, agent);
    r.status = status;
    r.reason = reason.map(str::to_string);
    r
}

/// A directory that lives as long as the test, and the store's path in it.
pub fn temp_store() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let path = dir.path().join("dispatch.db");
    (dir, path)
}

/// Opens the store at `path`, failing the test with the error's text.
pub fn open(path: &std::path::Path) -> Store {
    Store::open(path).unwrap_or_else(|e| panic!("open {}: {e}", path.display()))
}

/// A "kill -9": the store's connection goes without `sqlite3_close` (no checkpoint, the WAL
/// stays as the last commit left it), as when the process dies.
pub fn crash(store: Store) {
    std::mem::forget(store);
}
