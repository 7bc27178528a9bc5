//! The dispatcher's store and scheduler, through the crate's public API: one test binary
//! (the workspace keeps test binaries few), one module per concern.

mod asking;
mod bad_input;
mod durability;
mod schedule;
mod support;
mod transitions;
