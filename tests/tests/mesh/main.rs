//! Many robots on a real zenoh mesh on loopback (an embedded router, one session per
//! robot): the decisions reached by messages are the offline ones, favors travel two hops,
//! no robot joins two teams, and bad messages are dropped without harm. Every await that
//! could hang is under a timeout.
//!
//! One test binary (each links zenoh and rerun): what the tests share is here and in
//! `capmesh_tests`, the tests by what they check in the modules below.

use capmesh_agent::robot::Timing;
use capmesh_orchestrator::local_fleet::{Fleet, FleetOptions, Member};
use capmesh_orchestrator::paper_cases as cases;
use capmesh_protocol::messages::agent_to_neighbour::Release;
use capmesh_protocol::messages::neighbour_to_agent::Response;
use capmesh_protocol::messages::robot_to_observer::{JobStatus, RobotState};
use capmesh_protocol::messages::to_robot::JobOffer;
use capmesh_protocol::{wire, Message, Method};
use capmesh_tests::{
    ask_raw, forged_accept, forged_ask, forged_record, grants, job2_to_m2_with_m1, member, paper,
    paper_fleet_copies, workspace_file,
};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use capmesh_tests::within_a_minute as within;

const DEADLINE: Duration = Duration::from_secs(60);

/// A fleet named `name` whose rounds time out after 2 s.
fn options(name: &str) -> FleetOptions {
    FleetOptions {
        name: name.to_string(),
        timing: Timing {
            round_timeout_ms: 2_000,
            ..Timing::default()
        },
        ..FleetOptions::default()
    }
}

/// A fleet of the paper's M1 alone (asking and listening on `all`) with `opts`, started.
async fn m1_alone(opts: &FleetOptions) -> Fleet {
    let m1 = member(paper().robot("M1").unwrap(), &["all"], "all");
    within("start", Fleet::start(vec![m1], opts)).await.unwrap()
}

/// M2, M1 and M3 of the paper on scope `all`, and [`options`] named `name` in which a
/// team works `work_ms`.
fn three_ms(work_ms: u64, name: &str) -> (Vec<Member>, FleetOptions) {
    let s = paper();
    let members = ["M2", "M1", "M3"]
        .iter()
        .map(|id| member(s.robot(id).unwrap(), &["all"], "all"))
        .collect();
    let mut opts = options(name);
    opts.timing.work_ms = work_ms;
    (members, opts)
}

mod decisions;
mod forged;
mod hops;
mod secure;
mod teams;
