//! # capmesh-core
//!
//! What a capmesh robot decides, with no I/O: this crate links no zenoh, tokio or rerun, so
//! the decision code cannot touch the network, and the very same functions decide offline
//! (`capmesh match`) and on the mesh (`capmesh_agent::robot`, which only moves their
//! messages).
//!
//! Phase 1, matching (Sec. IV and V):
//! - [`capability`]: Method 1's strength-based matrix `C = [s q P]`, verification and `C_req`
//!   (eq. 2-12), condensed vector and score `θ` (eq. 16-18);
//! - [`types`]: Method 2's type-based `T`, `q-hat`, `P-hat`, verification and `θ-hat`
//!   (eq. 20);
//! - [`tower`]: tower assemblies (robots stacked in Assembly mode): ports `A_P` (eq. 19),
//!   connectors, the tower's capability;
//! - [`passive`]: Method 1's agent (request, selection) and neighbour (favor check);
//! - [`active`]: Method 2's agent (request, the modified assembly search tree) and
//!   neighbour (configuration reply);
//! - [`exchange`]: the exchange of either method as one type, the one place that matches
//!   on the method, and the offline Phase 1 ([`decide`]);
//! - [`decision`]: working modes, candidates and the decision record.
//!
//! Phases 2 and 3, the team at work (Sec. III and VI):
//! - [`odkg`]: the two-layer knowledge graph `G^R` + `G^job`, shared updates, job completion
//!   by the job layer's Laplacian;
//! - [`control`]: hardware control (Sec. VI-A): `W(G^R)` and the least-cost component;
//! - [`plan`]: the team's action policy for pick-and-place jobs (Sec. VI-B): lanes per
//!   working mode, reactive to the ODKG, every action routed by [`control`];
//! - [`rules`]: the world's rules (reach, docking, ports, landing, heat, goal), shared by the
//!   planner and the physics stub.
//!
//! And [`spec`]: robots, fleets and jobs parsed from TOML text (the agent reads the files).

pub mod active;
pub mod capability;
pub mod control;
pub mod decision;
pub mod exchange;
pub mod odkg;
pub mod passive;
pub mod plan;
#[cfg(test)]
mod properties;
pub mod rules;
pub mod spec;
pub mod tower;
pub mod types;

pub use decision::{DecideOptions, Decision};
pub use exchange::{decide, Exchange};

/// The two methods and the four working modes are shared with every peer, so they live in
/// the protocol crate.
pub use capmesh_protocol::{Method, WorkingMode};
