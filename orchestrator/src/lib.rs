//! # capmesh-orchestrator
//!
//! The `capmesh` command line and what it needs beside the robots themselves:
//!
//! - [`cases`]: the paper's reference cases as data, run through the robots' decision code;
//! - [`certs`]: a fleet's CA, certificates and secure zenoh configurations (`capmesh certs`);
//! - [`fleet`]: a whole fleet in one process, every robot its own zenoh session;
//! - [`follow`]: an offered job followed to its one final record, re-offered when its agent
//!   is lost with no successor;
//! - [`placement`]: where a simulated fleet stands, and so who hears whom;
//! - [`provision`]: one robot's provisioning bundle for its Pi's `/etc/capmesh`
//!   (`capmesh provision`);
//! - [`report`]: decisions as a table for people and as JSON for scripts;
//! - [`simulation`]: a fleet, the physics stub and jobs run from injection to done;
//! - [`cmd`]: the mesh subcommands of `capmesh` (`sim`, `inject`, `viz`, `experiment`,
//!   `bench`);
//! - [`select_neighbours`]: the neighbourhood an offline decision sees.
//!
//! The robot logic itself stays in `capmesh-agent` and the physics stub in `capmesh-world`;
//! this crate only injects jobs, runs the world beside a fleet, and watches.

pub mod cases;
pub mod certs;
pub mod cmd;
pub mod fleet;
pub mod follow;
pub mod placement;
pub mod provision;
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
