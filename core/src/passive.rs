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
//!
//! **The chained favor** (capmesh's own extension, off by default: [`PassiveAgent::chained`],
//! `chain` on a job offer, `--chain` on the CLI). Eq. 18 joins one helper, so Method 1
//! cannot form the three-robot towers of Job 3(c) and Job 5. With the chain, a neighbour
//! that covers only part of `C_req` grants that part ([`FavorGrant::covers_part`]) and asks
//! its own scope for the rest ([`residual_request`]: `C_req` less what it brings), relaying
//! the grants it gathers; the agent then looks for the smallest tower of itself and several
//! grants ([`PassiveAgent::select`]), verified from scratch like every Method 1 team. The
//! paper's single-helper candidates come first: a chained team is formed only when no
//! single helper makes the job workable.

use crate::capability::{self, CapabilityMatrix, LevelStructure, Verification};
use crate::decision::{Candidate, DecideOptions, Decision};
use crate::tower;
use crate::Method;
use crate::WorkingMode;
use capmesh_protocol::{AssemblyOffer, FavorGrant, FavorRequest, JobSpec, RobotSpec};
use std::collections::{BTreeMap, BTreeSet};

/// The agent's side of Method 1 for one job.
#[derive(Debug, Clone)]
pub struct PassiveAgent<'a> {
    agent: &'a RobotSpec,
    job: &'a JobSpec,
    c_job: CapabilityMatrix,
    own: Verification,
    assembly_possible: bool,
    chain: bool,
}

/// The most classes of identical robots the chained search combines from (the best by
/// `θ^req`), a bound on its cost whatever the neighbourhood's size.
pub const CHAIN_POOL: usize = 24;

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
            !own.covers() && agent.is_assemblable() && tower::available_ports([agent]) > 0;
        Self {
            agent,
            job,
            c_job,
            own,
            assembly_possible,
            chain: false,
        }
    }

    /// With capmesh's chained favor (see the module doc): partial grants are asked for and
    /// towers of several helpers are formed. Has no effect when the agent cannot assemble.
    pub fn chained(mut self, on: bool) -> Self {
        self.chain = on && self.assembly_possible;
        self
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
            chain: self.chain,
        }
    }

    /// Picks the member and the mode from the grants received (eq. 16-18, Fig. 3); with the
    /// chain, and no single helper workable, the smallest tower of several grants.
    pub fn select(&self, grants: &[FavorGrant], options: &DecideOptions) -> Decision {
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
                let order = tower::arrange(&members, Method::Passive, |comps| {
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
        let chained = candidates.is_empty() && self.chain;
        if chained {
            let (found, teams_checked) = self.chain_candidates(grants, options);
            candidates = found;
            d.teams_checked = teams_checked;
        }
        if d.choose(candidates) {
            let how = if chained {
                " (chained favor: no single helper was workable)"
            } else {
                ""
            };
            d.why = format!(
                "{} by θ = {:.1}, the best of {} candidate(s) from {} grant(s){how}",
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

    /// The chained search, as the chain forms on the mesh: the agent, then a helper that
    /// covers part of `C_req`, then one that covers part of what is left, ... until what is
    /// left is covered; that team is then verified from scratch as a tower. Teams are tried
    /// smallest first (two helpers, then three, up to `max_team_size - 1`), and every tower
    /// that meets `C_job` at the smallest size is a candidate, scored by `θ` of the helpers'
    /// pooled capability against `C_req`. A helper must shrink what is left when it joins,
    /// so a robot that would only lift the others (height, none of the components asked
    /// for) is never chained. Also returns how many teams it verified.
    fn chain_candidates(
        &self,
        grants: &[FavorGrant],
        options: &DecideOptions,
    ) -> (Vec<Candidate>, usize) {
        let structure = self.c_job.structure();
        // The helpers that could stand in a tower with the agent, as classes of identical
        // hardware (each at most `max_helpers` robots, lowest ids), best by θ^req first; the
        // first `CHAIN_POOL` classes, identical robots next to each other (the search takes a
        // copy only after the one before it, so swapping twins is never tried twice).
        let max_helpers = options.max_team_size.saturating_sub(1);
        let mut classes: BTreeMap<(u32, u32, tower::HardwareKey), (f64, Vec<&RobotSpec>)> =
            BTreeMap::new();
        let mut seen = BTreeSet::new();
        for grant in grants {
            let helper = &grant.helper;
            if helper.id == self.agent.id
                || !helper.is_assemblable()
                || !tower::compatible(self.agent, helper, Method::Passive)
                || !seen.insert(helper.id.as_str())
            {
                continue;
            }
            let class = classes
                .entry((
                    helper.model.ports,
                    helper.model.height_units,
                    tower::hardware_key(helper),
                ))
                .or_insert_with(|| {
                    let c_fav =
                        CapabilityMatrix::from_components(structure, &helper.model.components);
                    (capability::score(&c_fav, &self.own.c_req), Vec::new())
                });
            class.1.push(helper);
        }
        let mut ranked: Vec<(f64, Vec<&RobotSpec>)> = classes.into_values().collect();
        // Stable: equal scores keep the hardware order of the map.
        ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
        let helpers: Vec<&RobotSpec> = ranked
            .into_iter()
            .take(CHAIN_POOL)
            .flat_map(|(_, mut robots)| {
                robots.sort_by(|a, b| a.id.cmp(&b.id));
                robots.truncate(max_helpers);
                robots
            })
            .collect();
        let mut search = ChainSearch {
            agent: self,
            pool: &helpers,
            twin: (0..helpers.len())
                .map(|i| (i > 0 && tower::same_hardware(helpers[i - 1], helpers[i])).then(|| i - 1))
                .collect(),
            found: Vec::new(),
            checked: 0,
        };
        let all = std::iter::once(self.agent).chain(helpers.iter().copied());
        let max_helpers = max_helpers.min(helpers.len());
        if capability::verify(&self.c_job, all.flat_map(|m| &m.model.components))
            .delta_q
            .iter()
            .any(|&v| v > 0)
        {
            return (Vec::new(), 0); // not even every grant together holds the quantities
        }
        for size in 2..=max_helpers {
            search.extend(&mut Vec::new(), 0, &self.own.c_req, size);
            if !search.found.is_empty() {
                break;
            }
        }
        (search.found, search.checked)
    }

    /// Necessary conditions for a tower of `members`, checked before its orders are tried:
    /// at most one member with fewer than two ports (only the top one may have one).
    fn tower_may_stand(members: &[&RobotSpec]) -> bool {
        let carriers = crate::rules::ports_needed(true);
        members.iter().filter(|m| m.model.ports < carriers).count() <= 1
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

/// The state of [`PassiveAgent`]'s chained search.
struct ChainSearch<'s, 'a> {
    agent: &'s PassiveAgent<'a>,
    /// The helpers that granted, best first, twins adjacent.
    pool: &'s [&'a RobotSpec],
    /// For each pool entry, the entry before it when that one is an identical robot.
    twin: Vec<Option<usize>>,
    found: Vec<Candidate>,
    checked: usize,
}

impl<'a> ChainSearch<'_, 'a> {
    /// Adds helpers from `pool[from..]` to `chosen` (pool indices) while what is `left` of
    /// `C_req` shrinks, up to `size` helpers; a team of exactly `size` that leaves nothing is
    /// verified as a tower.
    fn extend(
        &mut self,
        chosen: &mut Vec<usize>,
        from: usize,
        left: &CapabilityMatrix,
        size: usize,
    ) {
        for i in from..self.pool.len() {
            // The quantities left must be within what the helpers from `i` on hold together;
            // fewer helpers (a larger `i`) hold no more, so the loop ends there.
            let rest = self.pool[i..].iter().flat_map(|h| &h.model.components);
            if capability::verify(left, rest)
                .delta_q
                .iter()
                .any(|&v| v > 0)
            {
                break;
            }
            if self.twin[i].is_some_and(|t| !chosen.contains(&t)) {
                continue; // its identical twin before it is not in: tried with the twin
            }
            let helper = self.pool[i];
            let after = capability::verify(left, &helper.model.components);
            if after.c_req == *left {
                continue; // brings nothing of what is left
            }
            chosen.push(i);
            if after.covers() {
                if chosen.len() == size {
                    self.try_tower(chosen);
                }
            } else if chosen.len() < size {
                self.extend(chosen, i + 1, &after.c_req, size);
            }
            chosen.pop();
        }
    }

    fn try_tower(&mut self, chosen: &[usize]) {
        let agent = self.agent;
        let mut members: Vec<&RobotSpec> = vec![agent.agent];
        members.extend(chosen.iter().map(|&i| self.pool[i]));
        if !PassiveAgent::tower_may_stand(&members) {
            return;
        }
        self.checked += 1;
        let Some(order) = tower::arrange(&members, Method::Passive, |comps| {
            capability::verify(&agent.c_job, comps).covers()
        }) else {
            return;
        };
        let structure = agent.c_job.structure();
        let pooled = CapabilityMatrix::from_components(
            structure,
            members[1..].iter().flat_map(|m| &m.model.components),
        );
        let stack: Vec<String> = order.iter().map(|&i| members[i].id.clone()).collect();
        self.found.push(Candidate {
            mode: WorkingMode::Assembly,
            // In the order they stand in the tower, as Method 2 lists them.
            helpers: stack
                .iter()
                .filter(|id| **id != agent.agent.id)
                .cloned()
                .collect(),
            stack,
            score: capability::score(&pooled, &agent.own.c_req),
        });
    }
}

/// A neighbour's side of Method 1 (Sec. IV-C): rebuild `C` for the request's structure,
/// compute `ΔC` against `C_job` and against `C_req`, and grant `C_fav` if either is met;
/// with the chain, also when it covers part of `C_req` ([`FavorGrant::covers_part`]).
/// `None` means "cannot help" (decline, and forward the request on the mesh); so does a
/// robot that is not idle, or a request whose rows are not a level structure.
pub fn favor_check(request: &FavorRequest, me: &RobotSpec) -> Option<FavorGrant> {
    if !me.has_idle_battery() {
        return None;
    }
    let c_job = CapabilityMatrix::from_wire(&request.c_job)?;
    let covers_job = capability::verify(&c_job, &me.model.components).covers();
    let (mut covers_req, mut covers_part) = (false, false);
    if let Some((c_req, residual)) = residual(request, me) {
        covers_req = residual.covers();
        covers_part = request.chain && !covers_req && residual.c_req != c_req;
    }
    (covers_job || covers_req || covers_part).then(|| FavorGrant {
        request_id: request.request_id,
        c_fav: CapabilityMatrix::from_components(c_job.structure(), &me.model.components).to_wire(),
        covers_job,
        covers_req,
        covers_part,
        helper: me.clone(),
    })
}

/// `C_req` of the request and what `me` leaves of it (its verification against `C_req`),
/// when `me` could assemble with the agent; `None` when it could not, or there is no
/// `C_req`.
fn residual(request: &FavorRequest, me: &RobotSpec) -> Option<(CapabilityMatrix, Verification)> {
    let (rows, offer) = request.c_req.as_ref().zip(request.assembly.as_ref())?;
    let meets = me.is_assemblable()
        && tower::connectors_meet(
            Method::Passive,
            (offer.collaborability_level, &offer.collaborability_types),
            (
                me.model.collaborability_level,
                &me.model.collaborability_types,
            ),
        );
    let c_req = CapabilityMatrix::from_wire(rows).filter(|_| meets)?;
    let left = capability::verify(&c_req, &me.model.components);
    Some((c_req, left))
}

/// The chained favor a neighbour that granted part of `C_req` passes on to its own scope:
/// the same request with `C_req` narrowed to what this robot leaves of it. `None` unless
/// `grant` covers part (not all) of a chained request.
pub fn residual_request(request: &FavorRequest, me: &RobotSpec) -> Option<FavorRequest> {
    if !request.chain {
        return None;
    }
    let (c_req, left) = residual(request, me)?;
    (!left.covers() && left.c_req != c_req).then(|| FavorRequest {
        c_req: Some(left.c_req.to_wire()),
        ..request.clone()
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
        let d = plan.select(&[grant], &DecideOptions::default());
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
            covers_part: false,
            helper: liar.clone(),
        };
        let d = plan.select(&[forged], &DecideOptions::default());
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

    /// capmesh's chained favor on Job 5 (L1, Method 1): M1 grants the gripper part of
    /// `C_req` only with the chain, passes on the rest, which O1 covers; the agent forms the
    /// three-robot tower. Without the chain, M1 cannot help.
    #[test]
    fn chained_favor_forms_job5_tower() {
        let s = paper();
        let job = s.job("job5").unwrap();
        let l1 = s.robot("L1").unwrap();
        let (m1, o1) = (s.robot("M1").unwrap(), s.robot("O1").unwrap());
        let plain = PassiveAgent::new(l1, job);
        assert!(favor_check(&plain.favor_request(1), m1).is_none());
        let chained = PassiveAgent::new(l1, job).chained(true);
        let request = chained.favor_request(1);
        assert!(request.chain);
        let part = favor_check(&request, m1).expect("M1 brings the gripper");
        assert!(part.covers_part && !part.covers_req && !part.covers_job);
        let rest = residual_request(&request, m1).expect("the sensor is left");
        let rest_rows = CapabilityMatrix::from_wire(rest.c_req.as_ref().unwrap()).unwrap();
        let asked: Vec<(Domain, u32)> = (0..rest_rows.structure().len())
            .filter(|&i| rest_rows.q[i] > 0)
            .map(|i| rest_rows.structure().rows()[i])
            .collect();
        // A level-3 sensor counts in the level-2 and level-3 rows (eq. 3's rule).
        assert_eq!(
            asked,
            [(Domain::Perception, 2), (Domain::Perception, 3)],
            "only the level-3 sensor is left"
        );
        let o1_grant = favor_check(&rest, o1).expect("O1 has the level-3 sensor");
        assert!(o1_grant.covers_req, "O1 covers what M1 leaves");
        assert!(
            residual_request(&rest, o1).is_none(),
            "nothing is left to ask for"
        );
        let d = chained.select(&[part, o1_grant], &DecideOptions::default());
        assert_eq!(d.mode, Some(WorkingMode::Assembly), "{d:?}");
        assert_eq!(d.stack, ["L1", "M1", "O1"]);
        assert!(d.why.contains("chained favor"), "{}", d.why);
    }

    /// The chain changes no team the paper's Method 1 finds: on the paper's fleet, for every
    /// robot and job, a feasible decision without the chain chooses the same with it (more
    /// robots answer: those with partial grants); what the chain makes feasible is a tower of
    /// two helpers or more.
    #[test]
    fn chain_keeps_every_feasible_paper_decision() {
        let s = paper();
        let chained = DecideOptions {
            chain: true,
            ..DecideOptions::default()
        };
        for job in &s.jobs {
            for agent in &s.robots {
                let others: Vec<&RobotSpec> =
                    s.robots.iter().filter(|r| r.id != agent.id).collect();
                let plain = crate::exchange::decide(
                    Method::Passive,
                    agent,
                    &others,
                    job,
                    &DecideOptions::default(),
                );
                let with = crate::exchange::decide(Method::Passive, agent, &others, job, &chained);
                if plain.feasible {
                    // More robots answer (partial grants), the same team is chosen.
                    let team = |d: &Decision| (d.mode, d.helpers.clone(), d.stack.clone());
                    assert_eq!(team(&plain), team(&with), "{} to {}", job.id, agent.id);
                    assert_eq!(plain.candidates, with.candidates);
                } else if with.feasible {
                    assert_eq!(with.mode, Some(WorkingMode::Assembly));
                    assert!(with.helpers.len() >= 2, "{with:?}");
                }
            }
        }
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
