//! The favor exchange of both methods, as data: what an agent sends to its neighbours and
//! what they answer. The mesh (a later layer) only moves these values; the offline matcher
//! passes them by hand, so both run the same decision code.

use crate::model::{Domain, Planes, RobotSpec};
use serde::{Deserialize, Serialize};

/// One row of a Method 1 capability matrix `C = [s q P]` (eq. 2): a strength level of one
/// domain, how many components reach it, and the position of the row.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CapabilityRow {
    /// Domain the row belongs to.
    pub domain: Domain,
    /// `s_i`, the strength level of the row.
    pub level: u32,
    /// `q_i`, the number of components (of a robot, or required) at level >= `s_i`.
    pub quantity: u32,
    /// `r_i`, the row's position in planes (0 = none).
    pub position: Planes,
}

/// A whole Method 1 capability matrix on the wire: its rows in order. The row order is the
/// level structure `s^job`, so a receiver can rebuild its own `C` for the same structure
/// (the paper's "synchronization mapping", Sec. IV-C).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CapabilityRows {
    /// Rows grouped by domain, levels ascending within a domain.
    pub rows: Vec<CapabilityRow>,
}

/// The connector facts a neighbour needs to tell whether it could assemble with the agent.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct AssemblyOffer {
    /// The agent's Method 1 collaborability level.
    pub collaborability_level: u32,
    /// The agent's Method 2 collaborability types.
    pub collaborability_types: Vec<u32>,
}

/// Method 1 favor request (Sec. IV-C): `C_job`, plus `C_req` when assembly is possible.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FavorRequest {
    /// Unique per request, for duplicate suppression once requests are forwarded.
    pub request_id: u64,
    /// The agent asking.
    pub agent: String,
    /// The job's id.
    pub job: String,
    /// What the whole job requires.
    pub c_job: CapabilityRows,
    /// What the agent still lacks, sent only when the agent could assemble.
    pub c_req: Option<CapabilityRows>,
    /// The agent's connectors, sent with `c_req`.
    pub assembly: Option<AssemblyOffer>,
    /// capmesh's chained favor (its own extension of Method 1, off by default): a neighbour
    /// that covers only part of `c_req` grants that part (`covers_part`) and asks its own
    /// scope for the rest, so teams of three or more can form.
    pub chain: bool,
}

/// Method 1 favor grant: the neighbour's own capability `C_fav` for the request's level
/// structure, and which of the two requests it covers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FavorGrant {
    /// The request this answers.
    pub request_id: u64,
    /// `C_fav` (Sec. IV-C), rebuilt for the request's structure.
    pub c_fav: CapabilityRows,
    /// The helper could do the whole job alone (partnership or subcontract).
    pub covers_job: bool,
    /// The helper covers `C_req` and can assemble with the agent.
    pub covers_req: bool,
    /// The helper covers part of `C_req` and can assemble with the agent (only for a
    /// request with `chain`): it asks for the rest and relays what it gathers.
    pub covers_part: bool,
    /// The helper's description, so the agent can verify a team from scratch.
    pub helper: RobotSpec,
}

/// Method 2 capability request (Sec. V-B): the agent asks for configurations and discloses
/// nothing about the job.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CapabilityRequest {
    /// Unique per request.
    pub request_id: u64,
    /// The agent asking.
    pub agent: String,
}

/// Method 2 configuration reply: `T`, `q-hat` and `P-hat` travel as the component list they
/// are computed from, with no pre-calculation by the neighbour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfigurationReply {
    /// The request this answers.
    pub request_id: u64,
    /// The idle neighbour's description.
    pub robot: RobotSpec,
}
