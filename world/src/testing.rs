//! Support for this crate's unit tests (compiled only for them): the paper's scenario, as
//! the orchestrator ships it.

use capmesh_core::spec::{parse_scenario, Scenario};
use std::sync::OnceLock;

/// The paper's scenario (its robots and jobs), parsed once.
pub(crate) fn paper() -> &'static Scenario {
    static PAPER: OnceLock<Scenario> = OnceLock::new();
    PAPER.get_or_init(|| {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../orchestrator/scenarios/paper.toml");
        parse_scenario(&path, &std::fs::read_to_string(&path).unwrap()).unwrap()
    })
}
