//! # capmesh-agent
//!
//! One robot on the mesh. What it decides is [`capmesh_core`]'s (no I/O there); this crate
//! moves those decisions' messages over the robot's own zenoh session:
//!
//! - [`spec`]: robot and scenario files read from disk (parsed by `capmesh_core::spec`);
//! - [`robot`]: one robot on the mesh, one file per role: its state, what a neighbour does,
//!   the agent's Phase 1 (one recruiting routine), supervising a team, and Phases 2 and 3
//!   (the team's shared ODKG and the execution of the plan through the members' bodies).
//!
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
