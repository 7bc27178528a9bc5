//! Method 2, the active distributed method (Sec. V): the agent asks idle neighbours for their
//! configurations (disclosing nothing of the job), then decides alone with the modified
//! assembly search tree (Sec. V-C, Fig. 9).
//!
//! The search, layer by layer; the first layer with any solution ends it, and `θ-hat`
//! (eq. 20) picks among that layer's solutions:
//! - layer 1: single neighbours that can do the job alone (partnership if the agent can do
//!   it too, subcontract if not);
//! - layer k >= 2: the agent plus k − 1 assemblable helpers, never a robot twice, grown only
//!   while the team has a free port (the root needs `A_P >= 1`, every team `A_P >= 0`,
//!   eq. 19), solved when some tower order is valid and meets the job.
//!
//! Pruning that keeps the smallest team and its best score:
//! - neighbours with identical hardware (components, height, ports, connectors) are one
//!   *class*; a team takes the lowest ids of a class, so layer k enumerates multisets of
//!   classes instead of subsets of robots (9 classes in the paper's fleet, whatever its size);
//! - a counting bound starts the search at the first layer that could supply the missing
//!   number of components of each (domain, type), and a whole-neighbourhood check stops it
//!   at once when even all helpers together lack a type;
//! - cheap port checks (at most one one-port member, on top) run before any tower order.

use crate::decision::{Candidate, DecideOptions, Decision, WorkingMode};
use crate::team;
use crate::types::{self, TypeCounts, TypeVerification};
use crate::Method;
use capmesh_protocol::{CapabilityRequest, Component, ConfigurationReply, JobSpec, RobotSpec};
use std::collections::BTreeMap;

/// The agent's side of Method 2 for one job.
#[derive(Debug, Clone)]
pub struct ActiveAgent<'a> {
    agent: &'a RobotSpec,
    job: &'a JobSpec,
    job_counts: TypeCounts,
    own: TypeVerification,
}

/// A neighbour's side of Method 2: an idle robot replies with its configuration, with no
/// pre-calculation; a robot that is not idle stays silent.
pub fn configuration_reply(
    request: &CapabilityRequest,
    me: &RobotSpec,
) -> Option<ConfigurationReply> {
    me.has_idle_battery().then(|| ConfigurationReply {
        request_id: request.request_id,
        robot: me.clone(),
    })
}

fn meets(job: &JobSpec, components: &[Component]) -> bool {
    types::verify_types(&job.requirements, components).covers()
}

/// Hardware that makes two robots interchangeable for the search.
fn class_key(r: &RobotSpec) -> String {
    let mut comps: Vec<String> = r
        .model
        .components
        .iter()
        .map(|c| format!("{:?}", (c.domain, c.level, c.kind, c.position, c.count)))
        .collect();
    comps.sort();
    let mut types = r.model.collaborability_types.clone();
    types.sort_unstable();
    types.dedup();
    format!(
        "{}|{}|{}|{:?}|{}",
        r.model.height_units,
        r.model.ports,
        r.model.collaborability_level,
        types,
        comps.join(",")
    )
}

impl<'a> ActiveAgent<'a> {
    /// Verifies the agent's own types against the job (Sec. V-B).
    pub fn new(agent: &'a RobotSpec, job: &'a JobSpec) -> Self {
        Self {
            agent,
            job,
            job_counts: types::type_counts(&job.requirements),
            own: types::verify_types(&job.requirements, &agent.model.components),
        }
    }

    /// The agent can do the job alone.
    pub fn can_solo(&self) -> bool {
        self.own.covers()
    }

    /// The capability request to spread.
    pub fn capability_request(&self, request_id: u64) -> CapabilityRequest {
        CapabilityRequest {
            request_id,
            agent: self.agent.id.clone(),
        }
    }

    /// Runs the modified assembly search tree over the replies and decides (Fig. 3).
    pub fn decide(&self, replies: &[ConfigurationReply], options: &DecideOptions) -> Decision {
        let mut d = Decision::new(Method::Active, self.job, self.agent);
        d.responsive = replies.len();
        let mut seen = std::collections::BTreeSet::new();
        let neighbours: Vec<&RobotSpec> = replies
            .iter()
            .map(|r| &r.robot)
            .filter(|r| r.id != self.agent.id && seen.insert(r.id.as_str()))
            .collect();

        // Layer 1: single neighbours.
        let single_mode = if self.can_solo() {
            WorkingMode::Partnership
        } else {
            WorkingMode::Subcontract
        };
        let singles: Vec<Candidate> = neighbours
            .iter()
            .filter(|n| meets(self.job, &n.model.components))
            .map(|n| Candidate {
                mode: single_mode,
                members: vec![n.id.clone()],
                stack: Vec::new(),
                score: types::score_hat(&types::type_counts(&n.model.components), &self.job_counts),
            })
            .collect();
        d.teams_checked = neighbours.len();
        if d.choose(singles) {
            d.why = format!(
                "layer 1: {} by θ-hat = {:.1}, the best of {} neighbour(s) that can do {} alone",
                single_mode,
                d.candidates[0].score,
                d.candidates.len(),
                self.job.id
            );
            return d;
        }
        if self.can_solo() {
            d.solo(format!(
                "{} can do {} alone and no idle neighbour can share it",
                self.agent.id, self.job.id
            ));
            return d;
        }
        let lacks = format!(
            "{} cannot do {} alone ({})",
            self.agent.id,
            self.job.id,
            self.own.describe()
        );
        if !self.agent.is_assemblable() {
            d.infeasible(format!(
                "{lacks}; {} is non-assemblable, so only subcontract is possible, and none of \
                 the {} idle neighbour(s) can do it alone",
                self.agent.id,
                neighbours.len()
            ));
            return d;
        }
        if team::available_ports([self.agent]) < 1 {
            d.infeasible(format!(
                "{lacks}; {} has no free assembly port (A_P = 0), so only subcontract is \
                 possible, and none of the {} idle neighbour(s) can do it alone",
                self.agent.id,
                neighbours.len()
            ));
            return d;
        }
        self.assemble(&mut d, &neighbours, options, lacks);
        d
    }

    fn assemble(
        &self,
        d: &mut Decision,
        neighbours: &[&RobotSpec],
        options: &DecideOptions,
        lacks: String,
    ) {
        let helpers: Vec<&RobotSpec> = neighbours
            .iter()
            .copied()
            .filter(|n| n.is_assemblable())
            .collect();

        // Whole-neighbourhood check: types and counts, positions aside.
        let mut everyone: Vec<Component> = self.agent.model.components.clone();
        everyone.extend(helpers.iter().flat_map(|h| h.model.components.iter().cloned()));
        let pooled = types::type_counts(&everyone);
        let mut never = Vec::new();
        for (&(domain, kind), &need) in &self.job_counts {
            let have = pooled.get(&(domain, kind)).copied().unwrap_or(0);
            if have < need {
                never.push(format!("{domain} type {kind} (needs {need}, all have {have})"));
            }
        }
        if !never.is_empty() {
            d.infeasible(format!(
                "{lacks}; no idle neighbour can do it alone, and even the agent with all {} \
                 assemblable idle neighbour(s) lacks {}",
                helpers.len(),
                never.join(", ")
            ));
            return;
        }

        // Classes of interchangeable helpers, each with its robots by id.
        let mut by_key: BTreeMap<String, Vec<&RobotSpec>> = BTreeMap::new();
        for (i, h) in helpers.iter().enumerate() {
            let key = if options.collapse_equivalent {
                class_key(h)
            } else {
                format!("{i:08}")
            };
            by_key.entry(key).or_default().push(h);
        }
        let mut classes: Vec<Vec<&RobotSpec>> = by_key.into_values().collect();
        for c in &mut classes {
            c.sort_by(|a, b| a.id.cmp(&b.id));
        }
        // Deterministic class order, by each class's lowest id.
        classes.sort_by(|a, b| a[0].id.cmp(&b[0].id));

        let first_layer = self.counting_bound(&classes);
        let max_helpers = options.max_team_size.saturating_sub(1);
        let mut search = Search {
            job: self.job,
            job_counts: &self.job_counts,
            agent: self.agent,
            classes: &classes,
            chosen: Vec::new(),
            solutions: Vec::new(),
            teams_checked: 0,
        };
        let mut layer = first_layer.max(1);
        while layer <= max_helpers {
            search.layer(layer, 0);
            if !search.solutions.is_empty() {
                break;
            }
            layer += 1;
        }
        d.teams_checked += search.teams_checked;
        let solutions = std::mem::take(&mut search.solutions);
        if d.choose(solutions) {
            d.why = format!(
                "layer {}: assembly by θ-hat = {:.1}, the best of {} team(s) of {} ({} teams checked)",
                layer + 1,
                d.candidates[0].score,
                d.candidates.len(),
                layer + 1,
                d.teams_checked
            );
        } else {
            d.infeasible(format!(
                "{lacks}; no idle neighbour can do it alone, and no tower of at most {} robots \
                 from {} assemblable idle neighbour(s) meets it",
                options.max_team_size,
                helpers.len()
            ));
        }
    }

    /// The fewest helpers that could make up the agent's missing counts per (domain, type),
    /// if every helper brought the most any class brings: no smaller layer can be a solution.
    fn counting_bound(&self, classes: &[Vec<&RobotSpec>]) -> usize {
        let own = types::type_counts(&self.agent.model.components);
        let mut bound = 0;
        for (key, &need) in &self.job_counts {
            let missing = need.saturating_sub(own.get(key).copied().unwrap_or(0));
            if missing == 0 {
                continue;
            }
            let best = classes
                .iter()
                .map(|c| types::type_counts(&c[0].model.components).get(key).copied().unwrap_or(0))
                .max()
                .unwrap_or(0);
            if best > 0 {
                bound = bound.max(missing.div_ceil(best) as usize);
            }
        }
        bound
    }
}

/// The state of one layer's enumeration: multisets of classes, `chosen[i]` = (class, n).
struct Search<'s, 'r> {
    job: &'s JobSpec,
    job_counts: &'s TypeCounts,
    agent: &'r RobotSpec,
    classes: &'s [Vec<&'r RobotSpec>],
    chosen: Vec<(usize, usize)>,
    solutions: Vec<Candidate>,
    teams_checked: usize,
}

impl Search<'_, '_> {
    /// Enumerates every multiset of `remaining` more helpers from classes `from..`.
    fn layer(&mut self, remaining: usize, from: usize) {
        if remaining == 0 {
            self.check();
            return;
        }
        for class in from..self.classes.len() {
            let available = self.classes[class].len();
            for n in (1..=remaining.min(available)).rev() {
                self.chosen.push((class, n));
                self.layer(remaining - n, class + 1);
                self.chosen.pop();
            }
        }
    }

    fn check(&mut self) {
        let mut members: Vec<&RobotSpec> = vec![self.agent];
        for &(class, n) in &self.chosen {
            members.extend(self.classes[class].iter().take(n).copied());
        }
        // Cheap port checks before any tower order: A_P >= 0, and a tower has room for one
        // one-port member (on top).
        if team::available_ports(members.iter().copied()) < 0
            || members.iter().filter(|m| m.model.ports == 1).count() > 1
        {
            return;
        }
        self.teams_checked += 1;
        let Some(order) = team::arrange(&members, Method::Active, |comps| meets(self.job, comps))
        else {
            return;
        };
        let tower: Vec<&RobotSpec> = order.iter().map(|&i| members[i]).collect();
        let counts = types::type_counts(&team::usable_components(&tower));
        self.solutions.push(Candidate {
            mode: WorkingMode::Assembly,
            members: tower
                .iter()
                .filter(|r| r.id != self.agent.id)
                .map(|r| r.id.clone())
                .collect(),
            stack: tower.iter().map(|r| r.id.clone()).collect(),
            score: types::score_hat(&counts, self.job_counts),
        });
    }
}
