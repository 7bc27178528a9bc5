//! Method 2, type-based capability (Sec. V-A, V-B): the type matrix `T`, the quantities
//! `q-hat` and positions `P-hat`; verification by type, quantity (ReLU) and position; and the
//! score `θ-hat` (eq. 20).
//!
//! Readings fixed here:
//! - `q-hat` counts components per (domain, type), aligned with `T` (the paper's example
//!   `t_d = [1, 2]`, `q_d = [2]` is the domain total of the same counts).
//! - A robot meets a job when every required component can be given its own component of
//!   the same domain and type whose position is no lower on any axis (a matching, so two
//!   required grippers never count one physical gripper twice).
//! - `θ-hat` compares the per-(domain, type) counts over the union of both sides, so extra
//!   components the job did not ask for lower the similarity.

use capmesh_protocol::{Component, Domain, RobotSpec};
use nalgebra::DMatrix;
use std::collections::BTreeMap;
use std::fmt;

/// Per-(domain, type) component counts: `q-hat` keyed by `T`'s entries.
pub type TypeCounts = BTreeMap<(Domain, u32), u32>;

/// Counts components per (domain, type), honouring `count`.
pub fn type_counts<'a>(components: impl IntoIterator<Item = &'a Component>) -> TypeCounts {
    let mut counts = TypeCounts::new();
    for c in components {
        let n = counts.entry((c.domain, c.kind)).or_default();
        *n = n.saturating_add(c.count);
    }
    counts
}

/// `T` and `q-hat` as the paper draws them: one row per domain, the distinct types of that
/// domain ascending and padded with 0, and the aligned counts.
pub fn type_matrices(counts: &TypeCounts) -> (DMatrix<u32>, DMatrix<u32>) {
    let width = Domain::ALL
        .iter()
        .map(|&d| counts.keys().filter(|(cd, _)| *cd == d).count())
        .max()
        .unwrap_or(0);
    let mut t = DMatrix::zeros(Domain::ALL.len(), width);
    let mut q = DMatrix::zeros(Domain::ALL.len(), width);
    for (row, &d) in Domain::ALL.iter().enumerate() {
        for (col, (&(_, kind), &n)) in counts.iter().filter(|((cd, _), _)| *cd == d).enumerate() {
            t[(row, col)] = kind;
            q[(row, col)] = n;
        }
    }
    (t, q)
}

/// `θ-hat` (eq. 20): `1000 / (1 + ‖q-hat_i − q-hat_job‖)`.
pub fn score_hat(candidate: &TypeCounts, job: &TypeCounts) -> f64 {
    let mut sum = 0.0;
    let keys: std::collections::BTreeSet<_> = candidate.keys().chain(job.keys()).collect();
    for key in keys {
        let a = f64::from(candidate.get(key).copied().unwrap_or(0));
        let b = f64::from(job.get(key).copied().unwrap_or(0));
        sum += (a - b).powi(2);
    }
    1000.0 / (1.0 + sum.sqrt())
}

/// What a robot (or team) lacks for one required (domain, type).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeShortfall {
    /// Domain.
    pub domain: Domain,
    /// Type.
    pub kind: u32,
    /// Components of this type the job requires.
    pub required: u32,
    /// Components of this type the robot has.
    pub have: u32,
    /// Of the required ones, how many could be given a component at a good enough position.
    pub placed: u32,
}

impl fmt::Display for TypeShortfall {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} type {}: ", self.domain, self.kind)?;
        if self.have == 0 {
            write!(f, "type missing (needs {})", self.required)
        } else if self.have < self.required {
            write!(f, "needs {}, has {}", self.required, self.have)
        } else {
            write!(
                f,
                "needs {} at the required position, {} fit",
                self.required, self.placed
            )
        }
    }
}

/// The outcome of type verification: empty when the robot meets the job.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct TypeVerification {
    /// One entry per required (domain, type) that is not met.
    pub shortfalls: Vec<TypeShortfall>,
}

impl TypeVerification {
    /// Type, quantity and position all match.
    pub fn covers(&self) -> bool {
        self.shortfalls.is_empty()
    }

    /// The shortfalls as one line.
    pub fn describe(&self) -> String {
        self.shortfalls
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join("; ")
    }
}

fn fits(required: [u32; 3], own: [u32; 3]) -> bool {
    (0..3).all(|i| own[i] >= required[i])
}

/// Verifies components against the job's required components (Sec. V-B, V-C): type
/// present, quantity (`Δq-hat = ReLU(q-hat_job − q-hat_self)`), position (ReLU per axis == 0).
pub fn verify_types<'a>(
    required: impl IntoIterator<Item = &'a Component>,
    own: impl IntoIterator<Item = &'a Component> + Clone,
) -> TypeVerification {
    // Group both sides by (domain, type), one entry per physical component.
    let mut wanted: BTreeMap<(Domain, u32), Vec<[u32; 3]>> = BTreeMap::new();
    for c in required {
        let list = wanted.entry((c.domain, c.kind)).or_default();
        list.extend(std::iter::repeat_n(c.position, c.count as usize));
    }
    let mut shortfalls = Vec::new();
    for (&(domain, kind), need) in &wanted {
        let have: Vec<[u32; 3]> = own
            .clone()
            .into_iter()
            .filter(|c| c.domain == domain && c.kind == kind)
            .flat_map(|c| std::iter::repeat_n(c.position, c.count as usize))
            .collect();
        let placed = max_matching(need, &have);
        let required = need.len() as u32;
        if placed < required {
            shortfalls.push(TypeShortfall {
                domain,
                kind,
                required,
                have: have.len() as u32,
                placed,
            });
        }
    }
    TypeVerification { shortfalls }
}

/// What a Method 2 job sees of a robot: per required (domain, type), the highest position
/// it requires on each axis. Built once per decision; [`JobSight::view`] projects robots.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct JobSight {
    /// Sorted by (domain, type).
    highest: Vec<((Domain, u32), [u32; 3])>,
}

impl JobSight {
    /// The sight of a job that requires `required`.
    pub fn new<'a>(required: impl IntoIterator<Item = &'a Component>) -> Self {
        let mut highest: BTreeMap<(Domain, u32), [u32; 3]> = BTreeMap::new();
        for r in required {
            let h = highest.entry((r.domain, r.kind)).or_insert([0; 3]);
            for (axis, p) in r.position.iter().enumerate() {
                h[axis] = h[axis].max(*p);
            }
        }
        Self {
            highest: highest.into_iter().collect(),
        }
    }

    /// The robot as the job sees it: each component's position clamped, axis by axis, to
    /// the highest position the job requires of the component's (domain, type); components
    /// of types the job does not require at `[1, 1, 1]`; levels (Method 1's) at 1; entries
    /// that became alike merged, counts added. Every tower of such robots meets the job
    /// exactly when the tower of the robots themselves does (requirements are thresholds
    /// per axis, at most the clamp), and has the same type counts, so the same `θ-hat`. Id,
    /// height, ports and connectors are kept.
    pub fn view(&self, robot: &RobotSpec) -> RobotSpec {
        let mut components: Vec<Component> = robot
            .model
            .components
            .iter()
            .map(|c| {
                let seen = self
                    .highest
                    .binary_search_by(|(key, _)| key.cmp(&(c.domain, c.kind)))
                    .ok()
                    .map(|i| self.highest[i].1);
                Component {
                    domain: c.domain,
                    level: 1,
                    kind: c.kind,
                    count: c.count,
                    position: seen.map_or([1, 1, 1], |h| {
                        [0, 1, 2].map(|axis| c.position[axis].min(h[axis]))
                    }),
                }
            })
            .collect();
        components.sort_unstable_by_key(|c| (c.domain, c.kind, c.position));
        components.dedup_by(|later, kept| {
            let alike = (later.domain, later.kind, later.position)
                == (kept.domain, kept.kind, kept.position);
            if alike {
                kept.count = kept.count.saturating_add(later.count);
            }
            alike
        });
        RobotSpec {
            id: robot.id.clone(),
            battery_pct: robot.battery_pct,
            model: capmesh_protocol::RobotModel {
                name: robot.model.name.clone(),
                height_units: robot.model.height_units,
                ports: robot.model.ports,
                collaborability_level: robot.model.collaborability_level,
                collaborability_types: robot.model.collaborability_types.clone(),
                speed_units_per_s: robot.model.speed_units_per_s,
                components,
            },
        }
    }
}

/// A job's required components, grouped once by (domain, type) for checking many teams
/// against the same job: [`TypeRequirements::met_by`] answers exactly
/// `verify_types(required, own).covers()`, without building the shortfalls and, unless a
/// type is required at several different positions, without a matching or an allocation.
/// Method 2's search calls it for every tower order it tries.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct TypeRequirements {
    groups: Vec<TypeGroup>,
}

/// The required components of one (domain, type).
#[derive(Debug, Clone, PartialEq, Eq)]
struct TypeGroup {
    key: (Domain, u32),
    /// One position per physical component, as in [`verify_types`].
    need: Vec<[u32; 3]>,
    /// The least of the positions on every axis: a component that serves any of them
    /// fits it.
    least: [u32; 3],
    /// Every position is the same (so any `need.len()` fitting components serve).
    same: bool,
}

impl TypeRequirements {
    /// Groups the required components (honouring `count`).
    pub fn new<'a>(required: impl IntoIterator<Item = &'a Component>) -> Self {
        let mut wanted: BTreeMap<(Domain, u32), Vec<[u32; 3]>> = BTreeMap::new();
        for c in required {
            let list = wanted.entry((c.domain, c.kind)).or_default();
            list.extend(std::iter::repeat_n(c.position, c.count as usize));
        }
        let groups = wanted
            .into_iter()
            .map(|(key, need)| {
                let least = [0, 1, 2].map(|i| need.iter().map(|p| p[i]).min().unwrap_or(0));
                let same = need.iter().all(|p| *p == least);
                TypeGroup {
                    key,
                    need,
                    least,
                    same,
                }
            })
            .collect();
        Self { groups }
    }

    /// Per required (domain, type), the required positions (one per physical component).
    pub fn groups(&self) -> impl Iterator<Item = ((Domain, u32), &[[u32; 3]])> + '_ {
        self.groups.iter().map(|g| (g.key, g.need.as_slice()))
    }

    /// `own` meets every requirement: type, quantity and position, by a matching (the same
    /// answer as [`verify_types`]`(..).covers()`).
    pub fn met_by(&self, own: &[Component]) -> bool {
        self.groups.iter().all(|g| {
            let (domain, kind) = g.key;
            let of_type = || {
                own.iter()
                    .filter(move |c| c.domain == domain && c.kind == kind && c.count > 0)
            };
            // Every matched component fits `least`: fewer such components than required
            // components means no full matching. When all required positions are `least`,
            // enough of them is a full matching.
            let fitting: usize = of_type()
                .filter(|c| fits(g.least, c.position))
                .map(|c| c.count as usize)
                .sum();
            if fitting < g.need.len() {
                return false;
            }
            if g.same {
                return true;
            }
            let have: Vec<[u32; 3]> = of_type()
                .flat_map(|c| std::iter::repeat_n(c.position, c.count as usize))
                .collect();
            max_matching(&g.need, &have) as usize == g.need.len()
        })
    }
}

/// Size of a maximum matching of required positions to own positions (Kuhn's algorithm;
/// both sides are a handful of components).
fn max_matching(need: &[[u32; 3]], have: &[[u32; 3]]) -> u32 {
    fn augment(
        i: usize,
        need: &[[u32; 3]],
        have: &[[u32; 3]],
        seen: &mut [bool],
        owner: &mut [Option<usize>],
    ) -> bool {
        for j in 0..have.len() {
            if seen[j] || !fits(need[i], have[j]) {
                continue;
            }
            seen[j] = true;
            if owner[j].is_none_or(|k| augment(k, need, have, seen, owner)) {
                owner[j] = Some(i);
                return true;
            }
        }
        false
    }
    let mut owner = vec![None; have.len()];
    let mut matched = 0;
    for i in 0..need.len() {
        let mut seen = vec![false; have.len()];
        if augment(i, need, have, &mut seen, &mut owner) {
            matched += 1;
        }
    }
    matched
}

#[cfg(test)]
mod tests {
    use super::*;

    fn comp(domain: Domain, kind: u32, count: u32, y: u32) -> Component {
        Component {
            domain,
            level: kind,
            kind,
            count,
            position: [1, y, 1],
        }
    }

    /// Pooled counts saturate: two helpers with 2^31 grippers each still cover a job that
    /// needs one (a wrapping sum made it 0, and a feasible job infeasible).
    #[test]
    fn pooled_counts_saturate_instead_of_wrapping() {
        let half = 1u32 << 31;
        let pooled = type_counts(&[
            comp(Domain::Manipulation, 1, half, 1),
            comp(Domain::Manipulation, 1, half, 1),
        ]);
        assert_eq!(pooled[&(Domain::Manipulation, 1)], u32::MAX);
    }

    #[test]
    fn type_quantity_and_position_each_show_up() {
        let job = [
            comp(Domain::Perception, 3, 1, 1),
            comp(Domain::Manipulation, 1, 2, 1),
            comp(Domain::Locomotion, 1, 1, 8),
        ];
        let own = [
            comp(Domain::Perception, 1, 1, 3),
            comp(Domain::Manipulation, 1, 1, 3),
            comp(Domain::Locomotion, 1, 1, 1),
        ];
        let v = verify_types(&job, &own);
        let lines: Vec<String> = v.shortfalls.iter().map(ToString::to_string).collect();
        assert_eq!(
            lines,
            [
                "perception type 3: type missing (needs 1)",
                "manipulation type 1: needs 2, has 1",
                "locomotion type 1: needs 1 at the required position, 0 fit",
            ]
        );
    }

    #[test]
    fn matching_does_not_count_one_gripper_twice() {
        // Two required grippers: one high, one anywhere. One high gripper and one low one
        // meet it only if the high one goes to the high requirement.
        let job = [
            comp(Domain::Manipulation, 1, 1, 1),
            comp(Domain::Manipulation, 1, 1, 9),
        ];
        let own = [
            comp(Domain::Manipulation, 1, 1, 10),
            comp(Domain::Manipulation, 1, 1, 2),
        ];
        assert!(verify_types(&job, &own).covers());
        let low = [comp(Domain::Manipulation, 1, 2, 2)];
        assert!(!verify_types(&job, &low).covers());
    }

    #[test]
    fn matrices_and_scores() {
        let own = [
            comp(Domain::Perception, 1, 1, 3),
            comp(Domain::Perception, 2, 1, 3),
            comp(Domain::Manipulation, 1, 2, 3),
        ];
        let (t, q) = type_matrices(&type_counts(&own));
        assert_eq!(t, nalgebra::dmatrix![1, 2; 1, 0; 0, 0]);
        assert_eq!(q, nalgebra::dmatrix![1, 1; 2, 0; 0, 0]);
        let job = type_counts(&[
            comp(Domain::Perception, 1, 1, 1),
            comp(Domain::Manipulation, 1, 1, 1),
        ]);
        // Differences: perception t2 by 1, manipulation t1 by 1: distance sqrt(2).
        let expected = 1000.0 / (1.0 + 2f64.sqrt());
        assert!((score_hat(&type_counts(&own), &job) - expected).abs() < 1e-9);
        assert!((score_hat(&job, &job) - 1000.0).abs() < 1e-9);
    }

    /// The grouped requirements answer what `verify_types` answers, for one and for several
    /// required components of a type, at equal and at different positions.
    #[test]
    fn grouped_requirements_agree_with_verification() {
        let m = Domain::Manipulation;
        let jobs = [
            vec![comp(m, 1, 1, 4)],
            vec![comp(m, 1, 3, 4)],
            vec![comp(m, 1, 1, 2), comp(m, 1, 1, 5)],
            vec![
                comp(m, 1, 2, 1),
                comp(m, 1, 1, 6),
                comp(Domain::Perception, 2, 1, 3),
            ],
            vec![comp(m, 1, 0, 3)],
        ];
        let mut owns = Vec::new();
        for a in 0..6 {
            for b in 0..6 {
                owns.push(vec![
                    comp(m, 1, 1 + a % 2, 1 + a),
                    comp(m, 1, 1, 1 + b),
                    comp(Domain::Perception, 2, b % 2, 3),
                ]);
            }
        }
        for job in &jobs {
            let needs = TypeRequirements::new(job);
            for own in &owns {
                assert_eq!(
                    needs.met_by(own),
                    verify_types(job, own).covers(),
                    "{job:?} {own:?}"
                );
            }
        }
    }
}
