//! # capmesh-orchestrator
//!
//! The `capmesh` command line and what it needs beside the robots themselves. Two kinds of
//! module, kept apart so that a command and the library it uses never share a name:
//!
//! - [`cmd`]: the subcommands, one module each (`capmesh experiment ...` and `capmesh
//!   bench ...` are folders of their own), each with its clap arguments and a `run`;
//!   `bin/capmesh.rs` only parses and dispatches. What the operator does on a mesh (who is
//!   alive, offering, following, job sites) is `capmesh_client`'s, used by the commands.
//! - the library, named for what it is rather than for the command that uses it:
//!   - [`bundle`]: one robot's provisioning bundle for its Pi's `/etc/capmesh` (used by
//!     `capmesh provision`);
//!   - [`credentials`]: a fleet's CA, certificates and secure zenoh configurations (used by
//!     `capmesh certs`, and by the secure in-process fleets);
//!   - [`declarations`]: the zenoh entities each robot costs its router, as the router's
//!     admin space counts them (used by `capmesh fleet` and `capmesh bench router`);
//!   - [`local_fleet`]: a whole fleet in this process, every robot its own zenoh session, and
//!     an operator's client (used by `capmesh sim`, `fleet`, `bench`, `experiment` and the
//!     end-to-end tests);
//!   - [`paper_cases`]: the paper's reference cases as data, run through the robots'
//!     decision code (used by `capmesh cases`);
//!   - [`placement`]: where a simulated fleet stands, and so who hears whom;
//!   - [`report`]: decisions as a table for people and as JSON for scripts;
//!   - [`simulation`]: a local fleet, the physics stub and jobs run from injection to done;
//!   - [`select_neighbours`]: the neighbourhood an offline decision sees.
//!
//! The robot logic itself stays in `capmesh-agent` and the physics stub in `capmesh-world`;
//! this crate only injects jobs, runs the world beside a fleet, and watches.

pub mod bundle;
pub mod cmd;
pub mod credentials;
pub mod declarations;
pub mod local_fleet;
pub mod paper_cases;
pub mod placement;
pub mod report;
pub mod simulation;

use anyhow::{bail, Result};
use capmesh_protocol::RobotSpec;

/// The agent's neighbourhood: the robots named in `ids`, or every robot but the agent.
pub fn select_neighbours<'a>(
    robots: &'a [RobotSpec],
    agent: &RobotSpec,
    ids: Option<&[String]>,
) -> Result<Vec<&'a RobotSpec>> {
    let Some(ids) = ids else {
        return Ok(robots.iter().filter(|r| r.id != agent.id).collect());
    };
    let mut out = Vec::with_capacity(ids.len());
    for id in ids {
        if id == &agent.id {
            bail!("neighbours: `{id}` is the agent itself");
        }
        match robots.iter().find(|r| &r.id == id) {
            Some(r) if !out.iter().any(|o: &&RobotSpec| o.id == r.id) => out.push(r),
            Some(_) => bail!("neighbours: `{id}` is named twice"),
            None => bail!("neighbours: unknown robot `{id}`"),
        }
    }
    Ok(out)
}
