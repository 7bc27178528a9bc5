//! The exchange of a method: one Phase 1 conversation between an agent and its
//! neighbours, whichever method it runs. [`Exchange`] is the agent's side (the request it
//! spreads, the decision it takes from the answers); [`answer`] is a neighbour's side.
//!
//! The robot on the mesh and the offline [`decide`] call exactly these, so "the same code
//! offline and on the mesh" holds by construction, and the method is matched here once:
//! nothing above this module asks which method a job runs.

use crate::active::{self, ActiveAgent};
use crate::decision::{DecideOptions, Decision};
use crate::passive::{self, PassiveAgent};
use crate::{Method, WorkingMode};
use capmesh_protocol::messages::agent_to_neighbour::Ask;
use capmesh_protocol::messages::neighbour_to_agent::Answer;
use capmesh_protocol::{ConfigurationReply, FavorGrant, JobSpec, RobotSpec};

/// The agent's side of one job's Phase 1, for its method.
#[derive(Debug, Clone)]
pub enum Exchange<'a> {
    /// Method 1: `C_job` (+ `C_req`) out, favor grants back, `θ` picks.
    Passive(Box<PassiveAgent<'a>>),
    /// Method 2: a capability request out, configurations back, the assembly search tree
    /// picks.
    Active(ActiveAgent<'a>),
}

impl<'a> Exchange<'a> {
    /// Verifies `agent` against `job` with `method` (eq. 6-12, or Sec. V-B).
    pub fn new(method: Method, agent: &'a RobotSpec, job: &'a JobSpec) -> Self {
        match method {
            Method::Passive => Exchange::Passive(Box::new(PassiveAgent::new(agent, job))),
            Method::Active => Exchange::Active(ActiveAgent::new(agent, job)),
        }
    }

    /// With capmesh's chained favor for Method 1 ([`PassiveAgent::chained`]); Method 2
    /// ignores it.
    pub fn chained(self, on: bool) -> Self {
        match self {
            Exchange::Passive(p) => Exchange::Passive(Box::new(p.chained(on))),
            active => active,
        }
    }

    /// The method.
    pub fn method(&self) -> Method {
        match self {
            Exchange::Passive(_) => Method::Passive,
            Exchange::Active(_) => Method::Active,
        }
    }

    /// The agent can do the job alone.
    pub fn can_solo(&self) -> bool {
        match self {
            Exchange::Passive(p) => p.can_solo(),
            Exchange::Active(a) => a.can_solo(),
        }
    }

    /// The request to spread to the neighbourhood.
    pub fn request(&self, request_id: u64) -> Ask {
        match self {
            Exchange::Passive(p) => Ask::Favor(p.favor_request(request_id)),
            Exchange::Active(a) => Ask::Capability(a.capability_request(request_id)),
        }
    }

    /// Decides from the answers of one round (Fig. 3). Answers of the other method, and
    /// declines, carry nothing to decide on and are passed over; so is an answer whose
    /// robot is out of the bounds a robot file must keep (`RobotSpec::validate`): a peer's
    /// description is believed only as far as a file of it would be.
    pub fn decide(&self, answers: &[Answer], options: &DecideOptions) -> Decision {
        match self {
            Exchange::Passive(p) => {
                let grants: Vec<FavorGrant> = answers
                    .iter()
                    .filter_map(|a| match a {
                        Answer::Grant(g) if g.helper.validate().is_ok() => Some(g.clone()),
                        _ => None,
                    })
                    .collect();
                p.select(&grants, options)
            }
            Exchange::Active(a) => {
                let replies: Vec<ConfigurationReply> = answers
                    .iter()
                    .filter_map(|a| match a {
                        Answer::Configuration(c) if c.robot.validate().is_ok() => Some(c.clone()),
                        _ => None,
                    })
                    .collect();
                a.decide(&replies, options)
            }
        }
    }

    /// Narrows a round's decision to the working mode the offer asks for (an experiment
    /// comparing modes, Fig. 16); see [`Decision::restrict_to`].
    pub fn restrict(&self, decision: &mut Decision, mode: WorkingMode) {
        decision.restrict_to(mode, self.can_solo());
    }

    /// The decision of an agent told to work alone: no request is spread.
    pub fn solo(&self, agent: &RobotSpec, job: &JobSpec) -> Decision {
        let mut d = Decision::new(self.method(), job, agent);
        d.restrict_to(WorkingMode::Solo, self.can_solo());
        d
    }
}

/// A neighbour's side: what `me` offers for `ask`, if anything (a grant after its own
/// favor check, or its configuration). `None` means it cannot help.
pub fn answer(ask: &Ask, me: &RobotSpec) -> Option<Answer> {
    match ask {
        Ask::Favor(request) => passive::favor_check(request, me).map(Answer::Grant),
        Ask::Capability(request) => {
            active::configuration_reply(request, me).map(Answer::Configuration)
        }
    }
}

/// Runs one Phase 1 offline: `neighbours` are the robots in the agent's neighbourhood (those
/// that are not idle decline, as they would on the mesh). With `options.chain`, Method 1
/// runs capmesh's chained favor: every neighbour hears the request directly here, so the
/// partial grants it would gather on the mesh are among the answers already.
pub fn decide(
    method: Method,
    agent: &RobotSpec,
    neighbours: &[&RobotSpec],
    job: &JobSpec,
    options: &DecideOptions,
) -> Decision {
    let exchange = Exchange::new(method, agent, job).chained(options.chain);
    let ask = exchange.request(1);
    let answers: Vec<Answer> = neighbours
        .iter()
        .filter(|n| n.id != agent.id)
        .filter_map(|n| answer(&ask, n))
        .collect();
    exchange.decide(&answers, options)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::tests::paper_scenario;

    /// A description no file could hold (a gripper count of 2^31) is not decided on, so it
    /// cannot make the agent expand billions of entries nor wrap a pooled count.
    #[test]
    fn answers_out_of_bounds_are_passed_over() {
        let s = paper_scenario();
        let job = s.job("job3c").unwrap();
        let agent = s.robot("M3").unwrap();
        let exchange = Exchange::new(Method::Active, agent, job);
        let ask = exchange.request(7);
        let honest: Vec<Answer> = ["L1", "S1"]
            .iter()
            .filter_map(|id| answer(&ask, s.robot(id).unwrap()))
            .collect();
        let mut forged = s.robot("O1").unwrap().clone();
        forged.model.components[0].count = 1 << 31;
        let mut with_forged = honest.clone();
        with_forged.extend(answer(&ask, &forged));
        let options = DecideOptions::default();
        let d = exchange.decide(&with_forged, &options);
        assert_eq!(d, exchange.decide(&honest, &options));
        assert!(!d.helpers.contains(&forged.id), "{d:?}");
    }
}
