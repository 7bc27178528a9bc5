//! # capmesh-tests
//!
//! End-to-end tests of capmesh, in `tests/tests/`: the paper's reference cases through the
//! library here; many agents on one mesh once the mesh exists. This library holds what those
//! tests share.

use std::path::PathBuf;

/// A file of the workspace, from its path relative to the workspace root.
pub fn workspace_file(relative: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(relative)
}
