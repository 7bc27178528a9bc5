//! # capmesh-world
//!
//! The physics stub: the "world" that simulated robots act through, as the bodies a real
//! robot's drivers would be.
//!
//! - [`physics`]: [`World`], pure and deterministic: robots' bodies, job sites (tables,
//!   places, boxes), the actions of `capmesh_protocol::messages::robot_to_driver` and the
//!   rules they follow (force-based motion, reach, heat sensing, towers, battery);
//! - [`service`]: [`WorldService`], the world on the mesh: one queryable on every robot's
//!   `act` key that replies with each action's `Outcome` when it ends, a simulated clock that
//!   runs only while some robot acts, and `Body`/`Snapshot` publications for robots and
//!   observers; on request (`capmesh world`, [`WorldService::serve_sites`]) it also lays
//!   out and clears job sites for injectors in other processes;
//! - [`sites`]: where a job's site stands ([`SiteRules`]: near its agent, drawn from a
//!   seed).
//!
//! Its unit tests also run the Phase 2 planner (`capmesh_core::plan`) against this world
//! (`planner_tests`), so the planner is tested by the rules it will meet.
//!
//! A robot's software asks its body with a `get` on `capmesh/<fleet>/robot/<id>/act` (a
//! `Message::Act`) and waits for the reply (a `Message::Outcome`, sent when the action is
//! over); a real robot's driver answers the same key.

pub mod physics;
#[cfg(test)]
mod planner_tests;
pub mod service;
pub mod sites;
#[cfg(test)]
mod testing;

pub use physics::{Platform, SetupError, World, WorldConfig, SNAPSHOT_BUDGET_BYTES};
pub use service::{Clock, ServiceStats, WorldError, WorldService, BODIES_PER_SNAPSHOT};
pub use sites::SiteRules;
