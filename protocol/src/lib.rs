//! # capmesh-protocol
//!
//! The vocabulary every capmesh process shares, kept free of heavy dependencies so the robot
//! binary, the orchestrator and the viewer bridge can all speak it:
//!
//! - [`model`]: robots (their components, size, ports, collaborability, battery) and jobs
//!   (the components they require), as in the paper's Tables II and III; the two methods
//!   and the four working modes;
//! - [`favor`]: the Phase 1 payloads of Method 1 (request with `C_job`/`C_req`, grant with
//!   `C_fav`) and Method 2 (capability request, configuration reply);
//! - [`graph`]: the knowledge graph's nodes, edges and stamped updates, as members share
//!   them;
//! - [`messages`]: the mesh's messages, one module per direction of traffic (to a robot,
//!   agent to neighbours and back, robot to its body and back, inside a team, to observers);
//! - [`wire`]: the one `encode`/`decode` pair, versioned and size-limited;
//! - [`keys`]: every key expression (`capmesh/<fleet>/...`), and the neighbourhood scopes;
//! - [`validate`]: range and consistency checks whose errors name the offending field.

pub mod favor;
pub mod graph;
pub mod keys;
pub mod messages;
pub mod model;
pub mod validate;
pub mod wire;

pub use favor::{
    AssemblyOffer, CapabilityRequest, CapabilityRow, CapabilityRows, ConfigurationReply,
    FavorGrant, FavorRequest,
};
pub use model::{
    Component, Domain, JobSpec, LevelStructureSpec, Method, Planes, RobotModel, RobotSpec,
    TaskSpec, WorkingMode,
};
pub use validate::SpecError;
pub use wire::{decode, encode, Message, WireError};
