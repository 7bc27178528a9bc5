//! # capmesh-agent
//!
//! Everything one robot is. The decision modules do no I/O: [`robot`] moves their messages
//! over the robot's own zenoh session and calls them, and the offline `capmesh match` calls
//! the very same ones ([`decision::decide`]).
//!
//! - [`capability`]: Method 1's strength-based matrix `C = [s q P]`, verification and `C_req`
//!   (eq. 2-12), condensed vector and score `θ` (eq. 16-18);
//! - [`types`]: Method 2's type-based `T`, `q-hat`, `P-hat`, verification and `θ-hat`
//!   (eq. 20);
//! - [`team`]: tower assemblies: ports `A_P` (eq. 19), connectors, the team's capability;
//! - [`odkg`]: the two-layer knowledge graph `G^R` + `G^job` (Sec. III), shared updates, job
//!   completion by the job layer's Laplacian;
//! - [`control`]: hardware control (Sec. VI-A): `W(G^R)` and the least-cost component;
//! - [`plan`]: Phase 2, the team's action policy for pick-and-place jobs (Sec. VI-B):
//!   lanes per working mode, reactive to the ODKG, every action routed by [`control`];
//! - [`passive`]: Method 1's exchange (agent request, neighbour favor check, selection);
//! - [`active`]: Method 2's exchange and the modified assembly search tree;
//! - [`decision`]: working modes, the decision record, and the offline Phase 1 runner;
//! - [`spec`]: robots, fleets and jobs from TOML;
//! - [`mesh`]: zenoh configurations per topology, decoding with drop counters;
//! - [`robot`]: one robot on the mesh: state machine, favor rounds, acceptances, timeouts,
//!   and (`robot::execute`) Phases 2 and 3: the team's shared ODKG and the execution of the
//!   plan through the members' bodies.

pub mod active;
pub mod capability;
pub mod control;
pub mod decision;
pub mod mesh;
pub mod odkg;
pub mod passive;
pub mod plan;
#[cfg(test)]
mod properties;
pub mod robot;
pub mod spec;
pub mod team;
pub mod types;

pub use decision::{decide, DecideOptions, Decision};

/// The two methods and the four working modes are shared with every peer, so they live in
/// the protocol crate.
pub use capmesh_protocol::{Method, WorkingMode};
