//! The subcommands of `capmesh` that run on the mesh, one module each, each with its clap
//! arguments and an async `run`.

pub mod bench;
pub mod chain;
pub mod experiment;
pub mod inject;
pub mod sim;
pub mod viz;
