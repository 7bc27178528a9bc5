//! The subcommands of `capmesh` that run on the mesh, one module each, each with its clap
//! arguments and an async `run` (and `signals`, the stop signals of the long-running ones).

pub mod alive;
pub mod bench;
pub mod certs;
pub mod chain;
pub mod experiment;
pub mod fleet;
pub mod inject;
pub mod provision;
pub mod signals;
pub mod sim;
pub mod soak;
pub mod viz;
pub mod world;
