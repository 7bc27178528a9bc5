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
//! # Pruning
//!
//! Two kinds of rule. *Bounds* skip only teams, or whole layers, that contain no solution:
//! with or without them the search ends at the same layer with the same solutions, scores
//! and choice (the candidate list included). *Classes* skip copies of a kept team (the same
//! tower with other ids, so the same validity and `θ-hat`): the layer that ends the search,
//! its best score and the chosen team are those of the search over all subsets, only the
//! copies drop out of the candidate list. Either way the smallest team and its best `θ-hat`
//! are never lost. `teams_checked` counts the single neighbours of layer 1 plus the teams
//! that reach the tower check ([`tower::arrange`], the expensive step); the rules make it
//! smaller.
//!
//! Always on:
//! - *counting bound*: a layer whose helpers, each bringing the most components of a
//!   (domain, type) any helper brings, could not make up what the agent lacks of it has no
//!   solution, so the search starts at the first layer that could;
//! - *whole-neighbourhood check*: when even the agent with every helper lacks a type (or
//!   enough of it), no team can meet the job: the search stops at once;
//! - *port checks*: `A_P >= 0` (eq. 19) and at most one one-port member (a one-port member
//!   can only be the top of a tower), before any tower order: [`tower::tower_valid`] would
//!   reject every order of such a team.
//!
//! Before any of it, every robot is taken as the job sees it ([`types::JobSight`]): a
//! component's position is clamped, axis by axis, to the highest position the job requires
//! of its (domain, type), components of types the job does not require keep only their
//! count, and entries that become alike are merged. Whether a tower meets the job depends
//! only on thresholds (a component at `y >= 9`, lifted or not, serves every requirement at
//! `y <= 9` that one at `y = 9` serves), and `θ-hat` only on counts, so every team meets the
//! job, and scores, exactly as before; robots that differ only where the job does not look
//! (a camera one plane further back, a wheel a little higher) become identical. The one
//! thing that can change is which of two equally good tower orders [`tower::arrange`] lists
//! first when only such job-invisible details told them apart.
//!
//! With [`DecideOptions::collapse_equivalent`] (the default; off only to measure the
//! unpruned search):
//! - *classes*: neighbours with identical hardware as the job sees it (components, height,
//!   ports, connectors) are one class, and a team takes the lowest ids of a class, so layer k enumerates
//!   multisets of classes instead of subsets of robots (9 classes in the paper's fleet,
//!   whatever its size). Swapping a member for an identical robot gives the same tower
//!   (only the ids change), so each skipped team is a copy of a kept one;
//! - *reach bound* (per team): in a tower a member's components are lifted by the heights
//!   below it, at most the team's total height minus its own; locomotion works only on the
//!   ground (lifted by 0). A team in which some required component has no member with a
//!   component of its domain and type that fits on x and z and, lifted that much, reaches
//!   the required y cannot meet the job in any order: it is skipped before any tower order;
//! - *count bound* (per team): the team's components of each required (domain, type) (only
//!   one member's locomotion: the bottom's) must be at least as many as the job requires,
//!   or no order meets it;
//! - *stacking bound* (per team): the members serving a requirement group have a lowest
//!   one, and only robots outside the group stand below it: some subset of members must
//!   bring enough fitting components while the others are tall enough to lift its highest
//!   one to the required height (`Bounds::stackable`), or no order meets the job;
//! - *reach bound* (per layer): the tallest team of a layer (the agent and the tallest
//!   helpers) bounds every team's height in it, so a layer in which even that height is too
//!   low for some required component (given the best lift any robot's component needs) has
//!   no solution and is skipped; if no layer up to `max_team_size` is tall enough, the job is
//!   infeasible without enumerating any team (a job out of reach costs no search).
//!
//! Not used: dominance between *different* hardware (dropping a helper because another one
//! has everything it has). A dominated helper's team can still be a solution, and `θ-hat`
//! penalises components the job did not ask for, so it can even score higher; dropping it
//! would change the candidates and possibly the choice.
//!
//! [`tower::arrange`] itself skips tower orders with an invalid prefix and orders that only
//! swap identical robots (see there), and the job's requirements are grouped once
//! ([`TypeRequirements`]) for the many checks of one decision.

use crate::decision::{Candidate, DecideOptions, Decision};
use crate::tower;
use crate::types::{self, TypeCounts, TypeRequirements, TypeVerification};
use crate::Method;
use crate::WorkingMode;
use capmesh_protocol::{CapabilityRequest, ConfigurationReply, Domain, JobSpec, RobotSpec};
use std::collections::BTreeMap;

/// The agent's side of Method 2 for one job.
#[derive(Debug, Clone)]
pub struct ActiveAgent<'a> {
    agent: &'a RobotSpec,
    job: &'a JobSpec,
    job_counts: TypeCounts,
    needs: TypeRequirements,
    own: TypeVerification,
    /// What the job sees of a robot ([`types::JobSight`]).
    sight: types::JobSight,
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

/// Hardware that makes two robots interchangeable for the search: height, ports, and the
/// rest of the hardware in [`tower::hardware_key`]'s canonical form.
type ClassKey = (u32, u32, tower::HardwareKey);

fn class_key(r: &RobotSpec) -> ClassKey {
    (r.model.height_units, r.model.ports, tower::hardware_key(r))
}

impl<'a> ActiveAgent<'a> {
    /// Verifies the agent's own types against the job (Sec. V-B).
    pub fn new(agent: &'a RobotSpec, job: &'a JobSpec) -> Self {
        Self {
            agent,
            job,
            job_counts: types::type_counts(&job.requirements),
            needs: TypeRequirements::new(&job.requirements),
            own: types::verify_types(&job.requirements, &agent.model.components),
            sight: types::JobSight::new(&job.requirements),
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
        // Every robot as the job sees it (`types::JobSight`): the same teams meet the job
        // with the same scores, and robots that differ only where the job does not look
        // fall into one class.
        let views: Vec<RobotSpec> = replies
            .iter()
            .map(|r| &r.robot)
            .filter(|r| r.id != self.agent.id && seen.insert(r.id.as_str()))
            .map(|r| self.sight.view(r))
            .collect();
        let neighbours: Vec<&RobotSpec> = views.iter().collect();

        // Layer 1: single neighbours.
        let single_mode = if self.can_solo() {
            WorkingMode::Partnership
        } else {
            WorkingMode::Subcontract
        };
        let singles: Vec<Candidate> = neighbours
            .iter()
            .filter(|n| self.needs.met_by(&n.model.components))
            .map(|n| Candidate {
                mode: single_mode,
                helpers: vec![n.id.clone()],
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
        if tower::available_ports([self.agent]) < 1 {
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
        let agent = self.sight.view(self.agent);
        let helpers: Vec<&RobotSpec> = neighbours
            .iter()
            .copied()
            .filter(|n| n.is_assemblable())
            .collect();

        // Whole-neighbourhood check: types and counts, positions aside.
        let mut pooled = types::type_counts(&self.agent.model.components);
        for c in helpers.iter().flat_map(|h| &h.model.components) {
            let n = pooled.entry((c.domain, c.kind)).or_default();
            *n = n.saturating_add(c.count);
        }
        let mut never = Vec::new();
        for (&(domain, kind), &need) in &self.job_counts {
            let have = pooled.get(&(domain, kind)).copied().unwrap_or(0);
            if have < need {
                never.push(format!(
                    "{domain} type {kind} (needs {need}, all have {have})"
                ));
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

        // Classes of interchangeable helpers, each with its robots by id (one robot each
        // without collapsing).
        let mut classes: Vec<Vec<&RobotSpec>> = if options.collapse_equivalent {
            let mut by_key: BTreeMap<ClassKey, Vec<&RobotSpec>> = BTreeMap::new();
            for h in &helpers {
                by_key.entry(class_key(h)).or_default().push(h);
            }
            by_key.into_values().collect()
        } else {
            helpers.iter().map(|&h| vec![h]).collect()
        };
        for c in &mut classes {
            c.sort_by(|a, b| a.id.cmp(&b.id));
        }
        // Deterministic class order, by each class's lowest id.
        classes.sort_by(|a, b| a[0].id.cmp(&b[0].id));

        let class_counts: Vec<TypeCounts> = classes
            .iter()
            .map(|c| types::type_counts(&c[0].model.components))
            .collect();
        let max_helpers = options.max_team_size.saturating_sub(1);
        let mut first_layer = self.counting_bound(&class_counts);
        let bounds = options
            .collapse_equivalent
            .then(|| Bounds::new(&agent, &self.needs, &classes));
        if let Some(b) = &bounds {
            first_layer = first_layer.max(b.reach_layer.unwrap_or(max_helpers + 1));
        }
        let mut search = Search {
            needs: &self.needs,
            job_counts: &self.job_counts,
            agent: &agent,
            classes: &classes,
            bounds: bounds.as_ref(),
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
    fn counting_bound(&self, class_counts: &[TypeCounts]) -> usize {
        let own = types::type_counts(&self.agent.model.components);
        let mut bound = 0;
        for (key, &need) in &self.job_counts {
            let missing = need.saturating_sub(own.get(key).copied().unwrap_or(0));
            if missing == 0 {
                continue;
            }
            let best = class_counts
                .iter()
                .map(|c| c.get(key).copied().unwrap_or(0))
                .max()
                .unwrap_or(0);
            if best > 0 {
                bound = bound.max(missing.div_ceil(best) as usize);
            }
        }
        bound
    }
}

/// What the per-team and per-layer bounds need to know of one robot (the agent, or a class's
/// robots), for the job's requirements.
#[derive(Debug, Clone)]
struct Profile {
    height: i64,
    /// Components of each required (domain, type), in the order of
    /// [`TypeRequirements::groups`].
    counts: Vec<u32>,
    /// For each required component (one per physical component, groups in order): the
    /// largest `y − height` of this robot's components that could serve it (its domain and
    /// type, fitting on x and z); `None` when none could. A member of a team of height `H`
    /// is lifted by at most `H − height`, so such a component reaches at most `lift + H`.
    /// Locomotion only works on the ground (never lifted): `READY` when one fits as it is.
    lift: Vec<Option<i64>>,
    /// Per requirement group: the components of its (domain, type) that fit the group's
    /// least position on x and z (only those can serve any of its requirements), and the
    /// highest `y` among them.
    fitting: Vec<(u32, i64)>,
}

/// Locomotion that meets a required position without being lifted.
const READY: i64 = i64::MAX / 4;

impl Profile {
    fn new(robot: &RobotSpec, needs: &TypeRequirements) -> Self {
        let comps = &robot.model.components;
        let height = i64::from(robot.model.height_units);
        let mut counts = Vec::new();
        let mut lift = Vec::new();
        let mut fitting = Vec::new();
        for ((domain, kind), need) in needs.groups() {
            let of_type = || {
                comps
                    .iter()
                    .filter(move |c| c.domain == domain && c.kind == kind && c.count > 0)
            };
            counts.push(of_type().fold(0u32, |n, c| n.saturating_add(c.count)));
            let least = least_position(need);
            let fit_least = || {
                of_type().filter(move |c| c.position[0] >= least[0] && c.position[2] >= least[2])
            };
            fitting.push((
                fit_least().fold(0u32, |n, c| n.saturating_add(c.count)),
                fit_least()
                    .map(|c| i64::from(c.position[1]))
                    .max()
                    .unwrap_or(0),
            ));
            for p in need {
                let mut fit = of_type().filter(|c| c.position[0] >= p[0] && c.position[2] >= p[2]);
                lift.push(if domain == Domain::Locomotion {
                    fit.any(|c| c.position[1] >= p[1]).then_some(READY)
                } else {
                    fit.map(|c| i64::from(c.position[1]) - height).max()
                });
            }
        }
        Self {
            height,
            counts,
            lift,
            fitting,
        }
    }
}

/// The least of `need`'s positions on every axis (a component that serves any of them fits
/// it).
fn least_position(need: &[[u32; 3]]) -> [u32; 3] {
    [0, 1, 2].map(|axis| need.iter().map(|p| p[axis]).min().unwrap_or(0))
}

/// The pruning bounds of [`DecideOptions::collapse_equivalent`] (see the module doc).
struct Bounds {
    agent: Profile,
    classes: Vec<Profile>,
    /// Per requirement group: components required, and whether it is locomotion.
    need_counts: Vec<u32>,
    locomotion: Vec<bool>,
    /// Per required component: the required y.
    need_y: Vec<i64>,
    /// Per requirement group: the least required y.
    least_y: Vec<i64>,
    /// The first layer (number of helpers) tall enough for every required component;
    /// `None`: none is.
    reach_layer: Option<usize>,
}

impl Bounds {
    fn new(agent: &RobotSpec, needs: &TypeRequirements, classes: &[Vec<&RobotSpec>]) -> Self {
        let agent_profile = Profile::new(agent, needs);
        let profiles: Vec<Profile> = classes.iter().map(|c| Profile::new(c[0], needs)).collect();
        let mut need_counts = Vec::new();
        let mut locomotion = Vec::new();
        let mut need_y = Vec::new();
        let mut least_y = Vec::new();
        for ((domain, _), need) in needs.groups() {
            least_y.push(i64::from(least_position(need)[1]));
            need_counts.push(need.len() as u32);
            locomotion.push(domain == Domain::Locomotion);
            need_y.extend(need.iter().map(|p| i64::from(p[1])));
        }
        // The least team height any required component needs, with the best lift of all.
        let mut min_height = Some(i64::MIN);
        for (j, &y) in need_y.iter().enumerate() {
            let best = std::iter::once(&agent_profile)
                .chain(&profiles)
                .map(|p| p.lift[j])
                .max()
                .flatten();
            min_height = match (min_height, best) {
                (Some(h), Some(lift)) => Some(h.max(y - lift)),
                _ => None,
            };
        }
        // The tallest team of k helpers: the agent and the k tallest helpers.
        let mut heights: Vec<i64> = classes
            .iter()
            .zip(&profiles)
            .flat_map(|(c, p)| std::iter::repeat_n(p.height, c.len()))
            .collect();
        heights.sort_unstable_by(|a, b| b.cmp(a));
        let reach_layer = min_height.and_then(|need| {
            let mut tallest = agent_profile.height;
            (0..=heights.len()).find(|&k| {
                if k > 0 {
                    tallest += heights[k - 1];
                }
                tallest >= need
            })
        });
        Self {
            agent: agent_profile,
            classes: profiles,
            need_counts,
            locomotion,
            need_y,
            least_y,
            reach_layer,
        }
    }

    /// The reach and count bounds of one team (the agent and `chosen`): false when no tower
    /// order of it can meet the job.
    fn may_meet(&self, chosen: &[(usize, usize)]) -> bool {
        let members = || chosen.iter().map(|&(c, n)| (&self.classes[c], n));
        let height = self.agent.height + members().map(|(p, n)| p.height * n as i64).sum::<i64>();
        for (g, &need) in self.need_counts.iter().enumerate() {
            let have = if self.locomotion[g] {
                // Only the bottom member's locomotion is usable.
                members()
                    .map(|(p, _)| p.counts[g])
                    .fold(self.agent.counts[g], u32::max)
            } else {
                self.agent.counts[g] + members().map(|(p, n)| p.counts[g] * n as u32).sum::<u32>()
            };
            if have < need {
                return false;
            }
        }
        let reaches = self.need_y.iter().enumerate().all(|(j, &y)| {
            members()
                .map(|(p, _)| p.lift[j])
                .fold(self.agent.lift[j], Option::max)
                .is_some_and(|lift| lift.saturating_add(height) >= y)
        });
        reaches && self.stackable(chosen, height)
    }

    /// The stacking bound: in any tower order, the members whose components serve a group
    /// (`S`) have a lowest one, and everything below it is outside `S`; so the members
    /// outside `S` must be tall enough to lift `S`'s highest fitting component to the
    /// group's least required `y`, and `S` must bring enough fitting components. A team for
    /// which no subset `S` does that, for some group, meets the job in no order. (Locomotion
    /// is not lifted: the count bound covers it.) Teams have at most
    /// [`DecideOptions::max_team_size`] members, so trying every subset is cheap next to
    /// trying tower orders.
    fn stackable(&self, chosen: &[(usize, usize)], height: i64) -> bool {
        let mut team: Vec<&Profile> = vec![&self.agent];
        for &(c, n) in chosen {
            team.extend(std::iter::repeat_n(&self.classes[c], n));
        }
        if team.len() > 16 {
            return true; // a bound only; never hit with the default team sizes
        }
        (0..self.need_counts.len())
            .filter(|&g| !self.locomotion[g])
            .all(|g| {
                (1u32..1 << team.len()).any(|s| {
                    let (mut count, mut lifted, mut top) = (0u32, 0i64, i64::MIN);
                    for (i, p) in team.iter().enumerate() {
                        if s & (1 << i) != 0 {
                            let (n, y) = p.fitting[g];
                            count = count.saturating_add(n);
                            lifted += p.height;
                            if n > 0 {
                                top = top.max(y);
                            }
                        }
                    }
                    count >= self.need_counts[g] && height - lifted >= self.least_y[g] - top
                })
            })
    }
}

/// The state of one layer's enumeration: multisets of classes, `chosen[i]` = (class, n).
struct Search<'s, 'r> {
    needs: &'s TypeRequirements,
    job_counts: &'s TypeCounts,
    agent: &'r RobotSpec,
    classes: &'s [Vec<&'r RobotSpec>],
    bounds: Option<&'s Bounds>,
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
        // Cheap port checks before any tower order: A_P >= 0 (eq. 19), and a tower has room
        // for one one-port member (on top). A class's robots all have its first one's ports.
        let ports = |r: &RobotSpec| i64::from(r.model.ports);
        let (mut sum, mut f, mut one_port) = (
            ports(self.agent),
            1i64,
            u32::from(self.agent.model.ports == 1),
        );
        for &(class, n) in &self.chosen {
            let r = self.classes[class][0];
            sum += ports(r) * n as i64;
            f += n as i64;
            if r.model.ports == 1 {
                one_port += n as u32;
            }
        }
        if sum - 2 * (f - 1) - 1 < 0 || one_port > 1 {
            return;
        }
        if self.bounds.is_some_and(|b| !b.may_meet(&self.chosen)) {
            return;
        }
        self.teams_checked += 1;
        let mut members: Vec<&RobotSpec> = vec![self.agent];
        for &(class, n) in &self.chosen {
            members.extend(self.classes[class].iter().take(n).copied());
        }
        let Some(order) =
            tower::arrange(&members, Method::Active, |comps| self.needs.met_by(comps))
        else {
            return;
        };
        let tower: Vec<&RobotSpec> = order.iter().map(|&i| members[i]).collect();
        let counts = types::type_counts(&tower::usable_components(&tower));
        self.solutions.push(Candidate {
            mode: WorkingMode::Assembly,
            helpers: tower
                .iter()
                .filter(|r| r.id != self.agent.id)
                .map(|r| r.id.clone())
                .collect(),
            stack: tower.iter().map(|r| r.id.clone()).collect(),
            score: types::score_hat(&counts, self.job_counts),
        });
    }
}

#[cfg(test)]
mod tests {
    use crate::{decide, DecideOptions, Method};
    use capmesh_protocol::{Domain, JobSpec, RobotSpec};

    use crate::spec::tests::paper_scenario as paper;

    fn at_height(job: &JobSpec, count: u32, y: u32) -> JobSpec {
        let mut job = job.clone();
        job.id = format!("{}-{count}x{y}", job.id);
        for r in &mut job.requirements {
            if r.domain == Domain::Manipulation {
                r.count = count;
                r.position[1] = y;
            }
        }
        job
    }

    /// A job out of reach of every tower of `max_team_size` is infeasible without any team
    /// being checked: only the single neighbours of layer 1 count.
    #[test]
    fn reach_bound_answers_a_job_out_of_reach() {
        let s = paper();
        let job = at_height(s.job("job3c").unwrap(), 1, 30);
        let agent = s.robot("M1").unwrap();
        let neighbours: Vec<&RobotSpec> = s.robots.iter().filter(|r| r.id != "M1").collect();
        let d = decide(
            Method::Active,
            agent,
            &neighbours,
            &job,
            &DecideOptions::default(),
        );
        assert!(!d.feasible);
        assert_eq!(d.teams_checked, neighbours.len());
        let unpruned = DecideOptions {
            collapse_equivalent: false,
            ..DecideOptions::default()
        };
        let plain = decide(Method::Active, agent, &neighbours, &job, &unpruned);
        assert_eq!(plain.reason, d.reason);
        assert!(plain.teams_checked > d.teams_checked);
    }

    /// With and without pruning, every agent of the paper's fleet decides every job (and
    /// harder variants) the same way: mode, team, tower, best score, reason.
    #[test]
    fn pruning_keeps_the_decision() {
        let s = paper();
        let job3c = s.job("job3c").unwrap();
        let mut jobs = s.jobs.clone();
        jobs.extend([
            at_height(job3c, 1, 12),
            at_height(job3c, 3, 9),
            at_height(job3c, 4, 11),
            at_height(job3c, 1, 30),
        ]);
        let unpruned = DecideOptions {
            collapse_equivalent: false,
            ..DecideOptions::default()
        };
        for job in &jobs {
            for agent in &s.robots {
                let neighbours: Vec<&RobotSpec> = s.robots.iter().collect();
                let a = decide(
                    Method::Active,
                    agent,
                    &neighbours,
                    job,
                    &DecideOptions::default(),
                );
                let b = decide(Method::Active, agent, &neighbours, job, &unpruned);
                let best = |d: &crate::Decision| d.candidates.first().map(|c| c.score);
                assert_eq!(
                    (
                        a.feasible,
                        a.mode,
                        &a.helpers,
                        &a.stack,
                        best(&a),
                        &a.reason
                    ),
                    (
                        b.feasible,
                        b.mode,
                        &b.helpers,
                        &b.stack,
                        best(&b),
                        &b.reason
                    ),
                    "{} to {}",
                    job.id,
                    agent.id
                );
                assert!(a.teams_checked <= b.teams_checked);
            }
        }
    }
}
