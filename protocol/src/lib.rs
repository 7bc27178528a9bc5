//! # capmesh-protocol
//!
//! The vocabulary every capmesh process shares, kept free of heavy dependencies so the robot
//! binary, the orchestrator and the viewer bridge can all speak it:
//!
//! - [`model`]: robots (their components, size, ports, collaborability, battery) and jobs
//!   (the components they require), as in the paper's Tables II and III;
//! - [`favor`]: the favor exchange of Method 1 (request with `C_job`/`C_req`, grant with
//!   `C_fav`) and Method 2 (capability request, configuration reply);
//! - [`validate`]: range and consistency checks whose errors name the offending field.

pub mod favor;
pub mod model;
pub mod validate;

pub use favor::{
    AssemblyOffer, CapabilityRequest, CapabilityRow, CapabilityRows, ConfigurationReply,
    FavorGrant, FavorRequest,
};
pub use model::{Component, Domain, JobSpec, LevelStructureSpec, Planes, RobotModel, RobotSpec};
pub use validate::SpecError;
