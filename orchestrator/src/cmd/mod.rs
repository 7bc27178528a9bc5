//! The subcommands of `capmesh`, one module each (a subcommand with subcommands of its own
//! is a folder: `experiment/`, `bench/`, `soak/`), each with its clap arguments and a `run`.
//! `bin/capmesh.rs` only parses the command line and dispatches here.
//!
//! Every subcommand fails with one error type for its exit code, [`CliError`]: bad input
//! (exit code [`EXIT_BAD_INPUT`]) or a mesh that did not deliver ([`EXIT_NO_ANSWER`]).
//! What the operator's side does on the mesh is `capmesh_client`'s; the in-process fleets,
//! certificates and bundles are library modules of this crate, not commands.

pub mod alive;
pub mod bench;
pub mod cases;
pub mod certs;
pub mod dispatch;
pub mod experiment;
pub mod fleet;
pub mod inject;
pub mod jobs;
pub mod matching;
pub mod provision;
pub mod sim;
pub mod soak;
pub mod submit;
pub mod viz;
pub mod world;

/// The exit code when the mesh does not deliver (a session that does not open, a robot not
/// seen or not answering, a world that fails).
pub const EXIT_NO_ANSWER: u8 = 1;

/// The exit code on bad input, and on every error that is not a [`CliError`].
pub const EXIT_BAD_INPUT: u8 = 2;

/// Why a subcommand stopped with an error; `capmesh` turns it into the exit code with
/// [`CliError::exit_code`] (it stays one inside an `anyhow::Error`: downcast it).
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// Bad arguments or files (exit code [`EXIT_BAD_INPUT`]).
    #[error("{0:#}")]
    Input(anyhow::Error),
    /// The mesh did not deliver (exit code [`EXIT_NO_ANSWER`]).
    #[error("{0:#}")]
    Mesh(anyhow::Error),
}

impl CliError {
    /// The exit code for this error: [`EXIT_BAD_INPUT`] or [`EXIT_NO_ANSWER`].
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Input(_) => EXIT_BAD_INPUT,
            CliError::Mesh(_) => EXIT_NO_ANSWER,
        }
    }
}

/// The name a session of `config` goes by on the keys that name it (`capmesh dispatch
/// --id`, `capmesh submit` and `capmesh jobs --as`): on a secure fleet its certificate's
/// common name, which `given` (the flag `flag`) must then be, since the fleet's rules let a
/// session use no other; on a plain fleet `given`, else `default`. A certificate peers
/// would refuse, or another name than the certificate's, is bad input, saying why.
pub fn own_name(
    config: &zenoh::Config,
    flag: &str,
    given: Option<&str>,
    default: &str,
) -> Result<String, CliError> {
    let identity = capmesh_mesh::secure::identity_of(config).map_err(input)?;
    match (identity, given) {
        (None, given) => Ok(given.unwrap_or(default).to_string()),
        (Some(cert), None) => Ok(cert.name),
        (Some(cert), Some(given)) if cert.name == given => Ok(cert.name),
        (Some(cert), Some(given)) => Err(input(anyhow::anyhow!(
            "{flag} {given}: the session's certificate is `{}`'s, and the fleet's rules let it \
             go by no other name (give {flag} {}, or the zenoh configuration of `{given}`)",
            cert.name,
            cert.name
        ))),
    }
}

/// Bad input.
pub fn input(e: impl Into<anyhow::Error>) -> CliError {
    CliError::Input(e.into())
}

/// The mesh did not deliver.
pub fn mesh(e: impl Into<anyhow::Error>) -> CliError {
    CliError::Mesh(e.into())
}
