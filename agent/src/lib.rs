//! # capmesh-agent
//!
//! One robot on the mesh. What it decides is [`capmesh_core`]'s (no I/O there); this crate
//! moves those decisions' messages over the robot's own zenoh session:
//!
//! - [`spec`]: robot and scenario files read from disk (parsed by `capmesh_core::spec`);
//! - [`robot`]: one robot on the mesh, a hub with spokes: the hub (its state, a helper's
//!   membership, the team's shared ODKG, its voice on the mesh) and one room per role that
//!   uses it: a neighbour answering favors, the agent running a job (Phase 1, supervising its
//!   team, Phases 2 and 3 through the members' bodies), a helper doing its agent's steps.
//! - [`driver`]: the robot's body on real hardware: the [`driver::Driver`] trait a robot's
//!   hardware implements, [`driver::serve`] that puts it on the mesh, and the example
//!   [`driver::DryRun`].
//!
//! The `capmesh-agent` binary (what a Raspberry Pi runs) is one [`robot::Robot`] on one
//! session (and, with `--driver dry-run`, the example driver as its body).

pub mod driver;
pub mod robot;
pub mod shutdown;
pub mod spec;

pub use capmesh_core::{decide, DecideOptions, Decision, Method, WorkingMode};
