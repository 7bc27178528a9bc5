//! # capmesh-tests
//!
//! End-to-end tests of capmesh, in `tests/tests/`: the paper's reference cases through the
//! library (`paper_cases`), many agents on one mesh (`mesh`), and Jobs 1-5 run to done over
//! the mesh with the viewer bridge recording (`jobs`). This library holds what those tests
//! share.

use capmesh_agent::spec::{load_scenario, Scenario};
use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

/// Awaits `f`, or panics naming `what` after `deadline`: no test can hang.
pub async fn within<T>(deadline: Duration, what: &str, f: impl Future<Output = T>) -> T {
    match tokio::time::timeout(deadline, f).await {
        Ok(v) => v,
        Err(_) => panic!("{what}: no answer within {deadline:?}"),
    }
}

/// The paper's scenario (`orchestrator/scenarios/paper.toml`).
pub fn paper() -> Scenario {
    load_scenario(&workspace_file("orchestrator/scenarios/paper.toml")).unwrap()
}

/// A file of the workspace, from its path relative to the workspace root.
pub fn workspace_file(relative: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(relative)
}
