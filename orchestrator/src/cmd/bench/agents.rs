//! Which robots `capmesh bench phase1` offers its job to, and how many hear each of them.

use crate::local_fleet::Member;
use capmesh_agent::robot::Scopes;
use capmesh_core::{decide, DecideOptions};
use capmesh_protocol::{JobSpec, Method, RobotSpec};
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;

/// Robots that hear a robot of `asker`'s scopes (their own scope is one it asks), the one
/// asking excluded.
pub fn listeners(members: &[Member], asker: &Scopes, asking: &str) -> usize {
    members
        .iter()
        .filter(|m| m.spec.id != asking && m.scopes.hears(asker))
        .count()
}

/// The agents, in the order they are offered the job, shuffled by the seed. When some idle
/// robots could do the job alone, those (so every sample ends in a committed team, solo at
/// worst, unless the messaging fails: the figures of job2 and the like measure the same
/// thing as ever). When none could (assembly and subcontract jobs: job1, job3c, job5), every
/// idle robot whose neighbourhood (the robots whose own scope it asks) makes the job
/// feasible offline, so Phase 1 includes recruiting and accepting every helper of the team.
pub fn agents(
    members: &[Member],
    job: &JobSpec,
    method: Method,
    chain: bool,
    seed: u64,
) -> Vec<String> {
    let options = DecideOptions {
        chain,
        ..DecideOptions::default()
    };
    let idle: Vec<&Member> = members
        .iter()
        .filter(|m| m.spec.has_idle_battery())
        .collect();
    let feasible = |m: &Member, neighbours: &[&RobotSpec]| {
        decide(method, &m.spec, neighbours, job, &options).feasible
    };
    let mut ids: Vec<String> = idle
        .iter()
        .filter(|m| feasible(m, &[]))
        .map(|m| m.spec.id.clone())
        .collect();
    if ids.is_empty() {
        ids = idle
            .iter()
            .filter(|m| {
                let hood: Vec<&RobotSpec> = members
                    .iter()
                    .filter(|n| n.spec.id != m.spec.id && n.scopes.hears(&m.scopes))
                    .map(|n| &n.spec)
                    .collect();
                feasible(m, &hood)
            })
            .map(|m| m.spec.id.clone())
            .collect();
    }
    ids.shuffle(&mut StdRng::seed_from_u64(seed ^ 0x5eed_a6e7));
    ids
}
