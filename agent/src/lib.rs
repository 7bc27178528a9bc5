//! # capmesh-agent
//!
//! Everything one robot decides for itself. Nothing here does I/O on a network: the mesh
//! layer moves the favor messages of [`capmesh_protocol`] and calls these functions, and the
//! offline `capmesh match` calls the very same ones ([`decision::decide`]).
//!
//! - [`capability`]: Method 1's strength-based matrix `C = [s q P]`, verification and `C_req`
//!   (eq. 2-12), condensed vector and score `θ` (eq. 16-18);
//! - [`types`]: Method 2's type-based `T`, `q-hat`, `P-hat`, verification and `θ-hat`
//!   (eq. 20);
//! - [`team`]: tower assemblies: ports `A_P` (eq. 19), connectors, the team's capability;
//! - [`passive`]: Method 1's exchange (agent request, neighbour favor check, selection);
//! - [`active`]: Method 2's exchange and the modified assembly search tree;
//! - [`decision`]: working modes, the decision record, and the offline Phase 1 runner;
//! - [`spec`]: robots, fleets and jobs from TOML.

pub mod active;
pub mod capability;
pub mod decision;
pub mod passive;
pub mod spec;
pub mod team;
pub mod types;

pub use decision::{decide, DecideOptions, Decision, WorkingMode};

use serde::{Deserialize, Serialize};

/// The two capability-matching methods of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Method 1 (Sec. IV): strength levels; neighbours check themselves.
    Passive,
    /// Method 2 (Sec. V): types; the agent searches over all neighbours' configurations.
    Active,
}

impl std::str::FromStr for Method {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "passive" | "1" => Ok(Method::Passive),
            "active" | "2" => Ok(Method::Active),
            other => Err(format!("unknown method `{other}` (expected passive or active)")),
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Method::Passive => "passive",
            Method::Active => "active",
        })
    }
}
