//! Method 1, the passive distributed method (Sec. IV-B to IV-D): the agent verifies itself,
//! sends `C_job` (and `C_req` when it could assemble), each idle neighbour checks itself
//! against what it received ([`favor_check`]), and the agent picks the best grant by `θ`.
//!
//! How the scores pick both the member and the mode (the reading of `paper-outcomes.md`):
//! a grant that covers `C_job` is a partnership candidate (agent can do the job alone) or a
//! subcontract candidate (it cannot), scored `θ^job`; a grant that covers `C_req` from an
//! assemblable neighbour is an assembly candidate scored `θ^req`. The highest score wins.
//! An assembly joins one helper, as eq. 18 selects one neighbour; the team is verified
//! from scratch as a tower before it can win.

use crate::capability::{self, CapabilityMatrix, LevelStructure, Verification};
use crate::decision::{Candidate, Decision};
use crate::team;
use crate::Method;
use crate::WorkingMode;
use capmesh_protocol::{AssemblyOffer, FavorGrant, FavorRequest, JobSpec, RobotSpec};

/// The agent's side of Method 1 for one job.
#[derive(Debug, Clone)]
pub struct PassiveAgent<'a> {
    agent: &'a RobotSpec,
    job: &'a JobSpec,
    c_job: CapabilityMatrix,
    own: Verification,
    assembly_possible: bool,
}

/// `C_job` for a job (its required components, on its level structure).
pub fn job_matrix(job: &JobSpec) -> CapabilityMatrix {
    let structure = LevelStructure::from_spec(&job.levels);
    CapabilityMatrix::from_components(&structure, &job.requirements)
}

impl<'a> PassiveAgent<'a> {
    /// Verifies the agent against the job (eq. 6-12).
    pub fn new(agent: &'a RobotSpec, job: &'a JobSpec) -> Self {
        let c_job = job_matrix(job);
        let own = capability::verify(&c_job, &agent.model.components);
        let assembly_possible =
            !own.covers() && agent.is_assemblable() && team::available_ports([agent]) > 0;
        Self {
            agent,
            job,
            c_job,
            own,
            assembly_possible,
        }
    }

    /// The agent can do the job alone.
    pub fn can_solo(&self) -> bool {
        self.own.covers()
    }

    /// `C_job`.
    pub fn c_job(&self) -> &CapabilityMatrix {
        &self.c_job
    }

    /// The agent's own verification (with `C_req`).
    pub fn verification(&self) -> &Verification {
        &self.own
    }

    /// The favor request to spread: `C_job`, plus `C_req` and the agent's connectors when
    /// assembly is possible (Sec. IV-C).
    pub fn favor_request(&self, request_id: u64) -> FavorRequest {
        FavorRequest {
            request_id,
            agent: self.agent.id.clone(),
            job: self.job.id.clone(),
            c_job: self.c_job.to_wire(),
            c_req: self.assembly_possible.then(|| self.own.c_req.to_wire()),
            assembly: self.assembly_possible.then(|| AssemblyOffer {
                collaborability_level: self.agent.model.collaborability_level,
                collaborability_types: self.agent.model.collaborability_types.clone(),
            }),
        }
    }

    /// Picks the member and the mode from the grants received (eq. 16-18, Fig. 3).
    pub fn select(&self, grants: &[FavorGrant]) -> Decision {
        let mut d = Decision::new(Method::Passive, self.job, self.agent);
        d.c_req = Some(self.own.c_req.as_rows());
        d.responsive = grants.len();
        let single_mode = if self.can_solo() {
            WorkingMode::Partnership
        } else {
            WorkingMode::Subcontract
        };
        let mut candidates = Vec::new();
        for grant in grants {
            let helper = &grant.helper;
            // The grant's own claims are re-checked from the helper's components: a peer's
            // mistake must not put a team on a job it cannot do.
            let Some(c_fav) = CapabilityMatrix::from_wire(&grant.c_fav) else {
                continue;
            };
            if grant.covers_job
                && capability::verify(&self.c_job, &helper.model.components).covers()
            {
                candidates.push(Candidate {
                    mode: single_mode,
                    helpers: vec![helper.id.clone()],
                    stack: Vec::new(),
                    score: capability::score(&c_fav, &self.c_job),
                });
            }
            if grant.covers_req && self.assembly_possible {
                let members = [self.agent, helper];
                let order = team::arrange(&members, Method::Passive, |comps| {
                    capability::verify(&self.c_job, comps).covers()
                });
                if let Some(order) = order {
                    candidates.push(Candidate {
                        mode: WorkingMode::Assembly,
                        helpers: vec![helper.id.clone()],
                        stack: order.iter().map(|&i| members[i].id.clone()).collect(),
                        score: capability::score(&c_fav, &self.own.c_req),
                    });
                }
            }
        }
        if d.choose(candidates) {
            d.why = format!(
                "{} by θ = {:.1}, the best of {} candidate(s) from {} grant(s)",
                d.mode.map(|m| m.to_string()).unwrap_or_default(),
                d.candidates[0].score,
                d.candidates.len(),
                grants.len()
            );
        } else if self.can_solo() {
            d.solo(format!(
                "{} can do {} alone and no idle neighbour granted a partnership",
                self.agent.id, self.job.id
            ));
        } else {
            d.infeasible(self.infeasible_reason(grants.len()));
        }
        d
    }

    fn infeasible_reason(&self, grants: usize) -> String {
        let lacks = format!(
            "{} cannot do {} alone ({})",
            self.agent.id,
            self.job.id,
            self.own.describe()
        );
        let asked = if grants == 0 {
            "no idle neighbour granted a favor".to_string()
        } else {
            format!("none of the {grants} grant(s) gives a workable team")
        };
        if !self.agent.is_assemblable() {
            format!(
                "{lacks}; {} is non-assemblable, so only subcontract is possible, and {asked}",
                self.agent.id
            )
        } else if !self.assembly_possible {
            format!(
                "{lacks}; {} has no free assembly port (A_P = 0), so only subcontract is \
                 possible, and {asked}",
                self.agent.id
            )
        } else {
            format!(
                "{lacks}; {asked} covering C_job, or C_req in a tower with {}",
                self.agent.id
            )
        }
    }
}

/// A neighbour's side of Method 1 (Sec. IV-C): rebuild `C` for the request's structure,
/// compute `ΔC` against `C_job` and against `C_req`, and grant `C_fav` if either is met.
/// `None` means "cannot help" (decline, and forward the request on the mesh); so does a
/// robot that is not idle, or a request whose rows are not a level structure.
pub fn favor_check(request: &FavorRequest, me: &RobotSpec) -> Option<FavorGrant> {
    if !me.has_idle_battery() {
        return None;
    }
    let c_job = CapabilityMatrix::from_wire(&request.c_job)?;
    let covers_job = capability::verify(&c_job, &me.model.components).covers();
    let covers_req = match (&request.c_req, &request.assembly) {
        (Some(rows), Some(offer)) if me.is_assemblable() => {
            let c_req = CapabilityMatrix::from_wire(rows)?;
            team::connectors_meet(
                Method::Passive,
                (offer.collaborability_level, &offer.collaborability_types),
                (
                    me.model.collaborability_level,
                    &me.model.collaborability_types,
                ),
            ) && capability::verify(&c_req, &me.model.components).covers()
        }
        _ => false,
    };
    (covers_job || covers_req).then(|| FavorGrant {
        request_id: request.request_id,
        c_fav: CapabilityMatrix::from_components(c_job.structure(), &me.model.components).to_wire(),
        covers_job,
        covers_req,
        helper: me.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use capmesh_protocol::{Domain, LevelStructureSpec};

    use crate::spec::tests::paper_scenario as paper;

    /// A job on another level structure: every robot rebuilds its own `C` for the levels the
    /// request carries, so a robot whose components sit at levels 1 and 3 still answers a
    /// job written with levels [2, 5].
    #[test]
    fn synchronization_mapping_rebuilds_c_for_the_request_structure() {
        let s = paper();
        let mut job = s.job("job2").unwrap().clone();
        job.levels = LevelStructureSpec {
            perception: Some(vec![1, 3]),
            manipulation: Some(vec![1]),
            locomotion: Some(vec![1, 2]),
        };
        for r in &mut job.requirements {
            if r.domain == Domain::Locomotion {
                r.level = 2;
            }
        }
        let agent = s.robot("S1").unwrap();
        let plan = PassiveAgent::new(agent, &job);
        assert!(!plan.can_solo(), "S1's locomotion is level 1");
        let request = plan.favor_request(7);
        assert_eq!(request.c_job.rows.len(), 5);
        let m1 = s.robot("M1").unwrap();
        let grant = favor_check(&request, m1).expect("M1 has level-2 locomotion");
        assert!(grant.covers_job);
        let levels: Vec<(Domain, u32)> = grant
            .c_fav
            .rows
            .iter()
            .map(|r| (r.domain, r.level))
            .collect();
        assert_eq!(
            levels,
            [
                (Domain::Perception, 1),
                (Domain::Perception, 3),
                (Domain::Manipulation, 1),
                (Domain::Locomotion, 1),
                (Domain::Locomotion, 2)
            ]
        );
        assert_eq!(grant.c_fav.rows[1].quantity, 0, "M1 has no level-3 sensor");
        let d = plan.select(&[grant]);
        assert_eq!(d.mode, Some(WorkingMode::Subcontract));
    }

    /// A grant's claims are checked against the helper's own components: a neighbour that
    /// wrongly claims it can do the job does not get it.
    #[test]
    fn a_false_grant_is_not_a_candidate() {
        let s = paper();
        let job = s.job("job4").unwrap();
        let agent = s.robot("M1").unwrap();
        let plan = PassiveAgent::new(agent, job);
        let liar = s.robot("S1").unwrap();
        let forged = FavorGrant {
            request_id: 1,
            c_fav: CapabilityMatrix::from_components(
                plan.c_job().structure(),
                &liar.model.components,
            )
            .to_wire(),
            covers_job: true,
            covers_req: true,
            helper: liar.clone(),
        };
        let d = plan.select(&[forged]);
        assert!(!d.feasible, "{d:?}");
        assert!(d
            .reason
            .unwrap()
            .contains("manipulation level >= 2: needs 1, has 0"));
    }

    /// A robot at 30% battery or less is not idle and declines.
    #[test]
    fn a_robot_low_on_battery_declines() {
        let s = paper();
        let job = s.job("job2").unwrap();
        let plan = PassiveAgent::new(s.robot("M2").unwrap(), job);
        let mut m1 = s.robot("M1").unwrap().clone();
        assert!(favor_check(&plan.favor_request(1), &m1).is_some());
        m1.battery_pct = 30.0;
        assert!(favor_check(&plan.favor_request(1), &m1).is_none());
    }

    /// `C_req` travels only when the agent can assemble.
    #[test]
    fn c_req_is_sent_only_when_assembly_is_possible() {
        let s = paper();
        let job = s.job("job1").unwrap();
        let to_m = PassiveAgent::new(s.robot("M1").unwrap(), job).favor_request(1);
        assert!(to_m.c_req.is_some() && to_m.assembly.is_some());
        let to_b = PassiveAgent::new(s.robot("B1").unwrap(), job).favor_request(1);
        assert!(
            to_b.c_req.is_none() && to_b.assembly.is_none(),
            "B is non-assemblable"
        );
        let to_s2 = PassiveAgent::new(s.robot("S2").unwrap(), job).favor_request(1);
        assert!(to_s2.c_req.is_none(), "S2 has no free port");
    }
}
