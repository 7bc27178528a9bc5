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
use crate::decision::{Candidate, Decision, WorkingMode};
use crate::team;
use crate::Method;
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
            if grant.covers_job && capability::verify(&self.c_job, &helper.model.components).covers()
            {
                candidates.push(Candidate {
                    mode: single_mode,
                    members: vec![helper.id.clone()],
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
                        members: vec![helper.id.clone()],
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
            format!("{lacks}; {asked} covering C_job, or C_req in a tower with {}", self.agent.id)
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
                (me.model.collaborability_level, &me.model.collaborability_types),
            ) && capability::verify(&c_req, &me.model.components).covers()
        }
        _ => false,
    };
    (covers_job || covers_req).then(|| FavorGrant {
        request_id: request.request_id,
        c_fav: CapabilityMatrix::from_components(c_job.structure(), &me.model.components)
            .to_wire(),
        covers_job,
        covers_req,
        helper: me.clone(),
    })
}
