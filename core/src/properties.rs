//! Property tests of the matcher: Method 1 verification against a brute-force reading of
//! eq. 6-8, every team [`decide`] returns re-verified from scratch (both methods), and Method
//! 2's team size against an exhaustive search written here, independent of `active.rs`.
//!
//! Random robots are modelled on `orchestrator/scenarios/paper.toml`: a few components per
//! robot, levels and types mostly 1, heights 1..=5, 0..=3 ports. Fleets draw their neighbours
//! from a small pool of models, so several neighbours share a model (same hardware, other
//! id) and Method 2's class collapsing has something to collapse. Some neighbours are low on
//! battery (not idle): they decline, and the exhaustive search leaves them out too.
//!
//! Each property runs 256 cases (about a quarter of a second for the module in the dev
//! profile); set `PROPTEST_CASES` for a longer run. Failure persistence is off (no
//! `proptest-regressions/` files): proptest prints the shrunk case on failure, and a case
//! worth keeping becomes a plain test here, like [`collapsing_keeps_the_best_tower`].

use crate::capability::{self, CapabilityMatrix, LevelStructure};
use crate::WorkingMode;
use crate::{decide, DecideOptions, Decision};
use crate::{tower, types, Method};
use capmesh_protocol::model::IDLE_BATTERY_PCT;
use capmesh_protocol::{Component, Domain, JobSpec, RobotModel, RobotSpec};
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::sample::Index;
use std::collections::BTreeSet;

/// `cases` per property, unless `PROPTEST_CASES` is set (for a longer run by hand).
fn config(cases: u32) -> ProptestConfig {
    let default = ProptestConfig::default();
    ProptestConfig {
        cases: if std::env::var_os("PROPTEST_CASES").is_some() {
            default.cases
        } else {
            cases
        },
        failure_persistence: None,
        ..default
    }
}

fn domain() -> impl Strategy<Value = Domain> {
    prop::sample::select(Domain::ALL.to_vec())
}

/// 1, 2 or 3, mostly 1 (as in the paper's tables).
fn small() -> impl Strategy<Value = u32> {
    prop_oneof![3 => Just(1u32), 2 => Just(2u32), 1 => Just(3u32)]
}

// ---------------------------------------------------------------------------------------
// Property 1: Method 1 verification == brute-force coverage.
// ---------------------------------------------------------------------------------------

fn m1_component() -> impl Strategy<Value = Component> {
    (
        domain(),
        1..=3u32,
        1..=3u32,
        1..=2u32,
        [1..=6u32, 1..=6u32, 1..=6u32],
    )
        .prop_map(|(domain, level, kind, count, position)| Component {
            domain,
            level,
            kind,
            count,
            position,
        })
}

/// A job requirement: a random component, or one of the robot's own components nudged a
/// little (level and position up or down by a step or two), so that both covered and
/// just-not-covered jobs come up often.
#[derive(Debug, Clone)]
enum JobEntry {
    Fresh(Component),
    Nudged {
        pick: Index,
        level: i64,
        position: [i64; 3],
        count: u32,
    },
}

fn job_entry() -> impl Strategy<Value = JobEntry> {
    let step = || prop_oneof![4 => Just(0i64), 2 => Just(-1i64), 1 => Just(-2i64), 1 => Just(1i64)];
    prop_oneof![
        1 => m1_component().prop_map(JobEntry::Fresh),
        5 => (
            any::<Index>(),
            prop_oneof![3 => Just(0i64), 1 => Just(-1i64), 1 => Just(1i64)],
            [step(), step(), step()],
            prop_oneof![3 => Just(1u32), 1 => Just(2u32)],
        )
            .prop_map(|(pick, level, position, count)| JobEntry::Nudged {
                pick,
                level,
                position,
                count,
            }),
    ]
}

fn realise(entry: &JobEntry, robot: &[Component]) -> Component {
    match entry {
        JobEntry::Nudged {
            pick,
            level,
            position,
            count,
        } if !robot.is_empty() => {
            let base = pick.get(robot);
            let clamp = |v: i64, hi: i64| u32::try_from(v.clamp(1, hi)).unwrap_or(1);
            Component {
                domain: base.domain,
                level: clamp(i64::from(base.level) + level, 3),
                kind: base.kind,
                count: *count,
                position: [0, 1, 2].map(|j| clamp(i64::from(base.position[j]) + position[j], 6)),
            }
        }
        JobEntry::Nudged { count, .. } => Component {
            domain: Domain::Perception,
            level: 1,
            kind: 1,
            count: *count,
            position: [1, 1, 1],
        },
        JobEntry::Fresh(c) => c.clone(),
    }
}

/// The robot covers the job, read off `C_job` row by row: enough components of the row's
/// domain at the row's level or above, and one of them no lower than the row's position on
/// every axis.
fn brute_covers(c_job: &CapabilityMatrix, robot: &[Component]) -> bool {
    c_job
        .structure()
        .rows()
        .iter()
        .enumerate()
        .all(|(i, &(domain, level))| {
            let q_job = c_job.q[i];
            if q_job <= 0 {
                return true;
            }
            let row = [c_job.p[(i, 0)], c_job.p[(i, 1)], c_job.p[(i, 2)]];
            let eligible: Vec<&Component> = robot
                .iter()
                .filter(|c| c.domain == domain && c.level >= level)
                .collect();
            let have: i64 = eligible.iter().map(|c| i64::from(c.count)).sum();
            have >= q_job
                && eligible
                    .iter()
                    .any(|c| (0..3).all(|j| i64::from(c.position[j]) >= row[j]))
        })
}

proptest! {
    #![proptest_config(config(256))]

    #[test]
    fn method1_verify_is_brute_force_coverage(
        robot in vec(m1_component(), 0..=5),
        entries in vec(job_entry(), 1..=3),
    ) {
        let job: Vec<Component> = entries.iter().map(|e| realise(e, &robot)).collect();
        let structure = LevelStructure::from_spec(&Default::default());
        let c_job = CapabilityMatrix::from_components(&structure, &job);

        // C_job itself: q counts the job's components at the row's level or above, and the
        // row's position is one of theirs (0 when there are none).
        for (i, &(domain, level)) in structure.rows().iter().enumerate() {
            let counted: Vec<&Component> =
                job.iter().filter(|c| c.domain == domain && c.level >= level).collect();
            let q: i64 = counted.iter().map(|c| i64::from(c.count)).sum();
            prop_assert_eq!(c_job.q[i], q, "q_job of row {}", i);
            let row = [c_job.p[(i, 0)], c_job.p[(i, 1)], c_job.p[(i, 2)]];
            if counted.is_empty() {
                prop_assert_eq!(row, [0; 3]);
            } else {
                prop_assert!(counted.iter().any(|c| c.position.map(i64::from) == row));
            }
        }

        let v = capability::verify(&c_job, &robot);
        let zero = v.delta_q.iter().all(|&x| x == 0) && v.p_req.iter().all(|&x| x == 0);
        let expected = brute_covers(&c_job, &robot);
        prop_assert_eq!(zero, expected, "Δq = {:?}, P_req = {:?}", v.delta_q, v.p_req);
        prop_assert_eq!(v.covers(), expected);
        prop_assert_eq!(v.shortfalls.is_empty(), expected);
    }
}

// ---------------------------------------------------------------------------------------
// Small random fleets and jobs (properties 2 and 3).
// ---------------------------------------------------------------------------------------

#[derive(Debug, Clone)]
struct Fleet {
    agent: RobotSpec,
    neighbours: Vec<RobotSpec>,
}

impl Fleet {
    fn neighbour_refs(&self) -> Vec<&RobotSpec> {
        self.neighbours.iter().collect()
    }

    fn idle_neighbour(&self, id: &str) -> Option<&RobotSpec> {
        self.neighbours
            .iter()
            .find(|n| n.id == id && n.battery_pct > IDLE_BATTERY_PCT)
    }
}

/// Plane 1 mostly, sometimes 2 (the `x` and `z` axes).
fn plane() -> impl Strategy<Value = u32> {
    prop_oneof![4 => Just(1u32), 1 => Just(2u32)]
}

/// A model like those of paper.toml: mostly one component per domain (level and type mostly
/// 1, grippers sometimes two), heads and grippers at the top plane or a little lower, wheels
/// at the bottom plane, now and then one extra component.
fn model() -> impl Strategy<Value = RobotModel> {
    // (level, type, count, x, planes below the top, z)
    let part = || {
        (
            small(),
            small(),
            prop_oneof![3 => Just(1u32), 1 => Just(2u32)],
            plane(),
            prop_oneof![3 => Just(0u32), 1 => 1..=3u32],
            plane(),
        )
    };
    (
        1..=5u32,
        prop_oneof![1 => Just(0u32), 2 => Just(1u32), 3 => Just(2u32), 2 => Just(3u32)],
        1..=3u32,
        prop::sample::subsequence(vec![1u32, 2, 3], 1..=3),
        [
            prop::option::weighted(0.8, part()),
            prop::option::weighted(0.8, part()),
            prop::option::weighted(0.7, part()),
        ],
        vec((domain(), part()), 0..=1),
    )
        .prop_map(|(height, ports, level, types, per_domain, extra)| {
            let components = Domain::ALL
                .into_iter()
                .zip(per_domain)
                .filter_map(|(d, part)| part.map(|p| (d, p)))
                .chain(extra)
                .map(|(domain, (level, kind, count, x, below, z))| {
                    let y = match domain {
                        Domain::Locomotion => 1,
                        _ => height.saturating_sub(below).max(1),
                    };
                    Component {
                        domain,
                        level,
                        kind,
                        count,
                        position: [x, y, z],
                    }
                })
                .collect();
            RobotModel {
                name: String::new(),
                height_units: height,
                ports,
                collaborability_level: level,
                collaborability_types: types,
                speed_units_per_s: 1.0,
                components,
            }
        })
}

fn battery() -> impl Strategy<Value = f64> {
    prop_oneof![6 => Just(100.0), 1 => Just(IDLE_BATTERY_PCT), 1 => Just(20.0)]
}

/// The agent and up to six neighbours drawn from a pool of up to four models (so duplicates
/// are common), with ids `N0..N6` shuffled so that id order, list order and the agent's place
/// among them vary. The agent is mostly given a free port (two or more ports), so that
/// assembly is often possible.
fn fleet() -> impl Strategy<Value = Fleet> {
    (
        vec(model(), 1..=4),
        any::<Index>(),
        prop::bool::weighted(0.7),
        vec((any::<Index>(), battery()), 0..=6),
        Just((0..7).collect::<Vec<usize>>()).prop_shuffle(),
    )
        .prop_map(|(mut models, agent_pick, free_port, picks, ids)| {
            for (i, m) in models.iter_mut().enumerate() {
                m.name = format!("T{i}");
            }
            let mut agent = RobotSpec {
                id: format!("N{}", ids[6]),
                battery_pct: 100.0,
                model: agent_pick.get(&models).clone(),
            };
            if free_port {
                agent.model.ports = agent.model.ports.max(2);
            }
            let neighbours = picks
                .iter()
                .zip(&ids)
                .map(|((pick, battery), id)| RobotSpec {
                    id: format!("N{id}"),
                    battery_pct: *battery,
                    model: pick.get(&models).clone(),
                })
                .collect();
            Fleet { agent, neighbours }
        })
}

/// One requirement of a fleet job: mostly a component some robot of the fleet has (same
/// domain and type, level sometimes one lower), asked for at plane 1, at the robot's own
/// height or higher (a reach that may need a tower); sometimes a random one, which the
/// fleet may lack altogether.
#[derive(Debug, Clone)]
enum Need {
    Fresh(Component),
    Pick {
        pick: Index,
        lower_level: bool,
        count: u32,
        reach: u32,
    },
}

fn need() -> impl Strategy<Value = Need> {
    prop_oneof![
        1 => (domain(), small(), small(), (plane(), 1..=9u32, plane())).prop_map(
            |(domain, level, kind, (x, y, z))| Need::Fresh(Component {
                domain,
                level,
                kind,
                count: 1,
                position: [x, y, z],
            })
        ),
        8 => (
            any::<Index>(),
            prop::bool::weighted(0.2),
            prop_oneof![5 => Just(1u32), 1 => Just(2u32)],
            prop_oneof![2 => Just(0u32), 1 => Just(1u32), 1 => 2..=6u32],
        )
            .prop_map(|(pick, lower_level, count, reach)| Need::Pick {
                pick,
                lower_level,
                count,
                reach,
            }),
    ]
}

fn job_for(fleet: &Fleet, needs: &[Need]) -> JobSpec {
    let pool: Vec<&Component> = std::iter::once(&fleet.agent)
        .chain(&fleet.neighbours)
        .flat_map(|r| &r.model.components)
        .collect();
    let requirements = needs
        .iter()
        .map(|need| match need {
            Need::Pick {
                pick,
                lower_level,
                count,
                reach,
            } if !pool.is_empty() => {
                let c = *pick.get(&pool);
                let y = match (c.domain, reach) {
                    (Domain::Locomotion, _) | (_, 0) => 1,
                    (_, r) => c.position[1] + r - 1,
                };
                Component {
                    domain: c.domain,
                    level: if *lower_level {
                        c.level.saturating_sub(1).max(1)
                    } else {
                        c.level
                    },
                    kind: c.kind,
                    count: *count,
                    position: [1, y, 1],
                }
            }
            Need::Pick { count, .. } => Component {
                domain: Domain::Perception,
                level: 1,
                kind: 1,
                count: *count,
                position: [1, 1, 1],
            },
            Need::Fresh(c) => c.clone(),
        })
        .collect();
    JobSpec {
        id: "job".into(),
        description: String::new(),
        levels: Default::default(),
        requirements,
        task: None,
    }
}

/// A fleet and a job for it.
fn fleet_and_job() -> impl Strategy<Value = (Fleet, JobSpec)> {
    (fleet(), vec(need(), 1..=4)).prop_map(|(fleet, needs)| {
        let job = job_for(&fleet, &needs);
        (fleet, job)
    })
}

/// The job's requirements are met by these components, in the method's own terms.
fn meets(method: Method, job: &JobSpec, components: &[Component]) -> bool {
    match method {
        Method::Passive => {
            let structure = LevelStructure::from_spec(&job.levels);
            let c_job = CapabilityMatrix::from_components(&structure, &job.requirements);
            capability::verify(&c_job, components).covers()
        }
        Method::Active => types::verify_types(&job.requirements, components).covers(),
    }
}

// ---------------------------------------------------------------------------------------
// Property 2: every returned team does the job, rebuilt from scratch.
// ---------------------------------------------------------------------------------------

fn check_decision(
    method: Method,
    fleet: &Fleet,
    job: &JobSpec,
    d: &Decision,
    chain: bool,
) -> Result<(), TestCaseError> {
    let agent = &fleet.agent;
    let agent_meets = meets(method, job, &agent.model.components);
    prop_assert_eq!(d.feasible, d.mode.is_some());

    // Members: idle neighbours, never the agent, never twice.
    let mut seen = BTreeSet::new();
    for id in &d.helpers {
        prop_assert!(id != &agent.id, "the agent is listed as a member");
        prop_assert!(seen.insert(id.clone()), "member {} twice", id);
        prop_assert!(
            fleet.idle_neighbour(id).is_some(),
            "member {} is not an idle neighbour",
            id
        );
    }

    match d.mode {
        None => {
            prop_assert!(d.helpers.is_empty() && d.stack.is_empty());
        }
        Some(WorkingMode::Solo) => {
            prop_assert!(d.helpers.is_empty() && d.stack.is_empty());
            prop_assert!(agent_meets, "solo, but the agent cannot do the job");
        }
        Some(mode @ (WorkingMode::Partnership | WorkingMode::Subcontract)) => {
            prop_assert_eq!(d.helpers.len(), 1);
            prop_assert!(d.stack.is_empty());
            let helper = fleet.idle_neighbour(&d.helpers[0]).unwrap();
            prop_assert!(
                meets(method, job, &helper.model.components),
                "{:?} with {}, which cannot do the job alone",
                mode,
                helper.id
            );
            prop_assert_eq!(mode == WorkingMode::Partnership, agent_meets);
        }
        Some(WorkingMode::Assembly) => {
            prop_assert!(d.stack.len() >= 2, "an assembly of {:?}", d.stack);
            if method == Method::Passive && !chain {
                prop_assert_eq!(d.stack.len(), 2, "Method 1 joins one helper");
            }
            let mut ids = BTreeSet::new();
            for id in &d.stack {
                prop_assert!(ids.insert(id.as_str()), "{} twice in the stack", id);
            }
            prop_assert!(
                ids.contains(agent.id.as_str()),
                "the agent is not in the tower"
            );
            let without_agent: Vec<&String> =
                d.stack.iter().filter(|id| **id != agent.id).collect();
            prop_assert_eq!(without_agent, d.helpers.iter().collect::<Vec<_>>());
            let tower: Vec<&RobotSpec> = d
                .stack
                .iter()
                .map(|id| {
                    if *id == agent.id {
                        agent
                    } else {
                        fleet.idle_neighbour(id).unwrap()
                    }
                })
                .collect();
            prop_assert!(
                tower::tower_valid(&tower, method),
                "invalid tower {:?}",
                d.stack
            );
            prop_assert!(tower::available_ports(tower.iter().copied()) >= 0);
            let comps = tower::usable_components(&tower);
            prop_assert!(
                meets(method, job, &comps),
                "the tower {:?} cannot do the job",
                d.stack
            );
            prop_assert!(
                !agent_meets,
                "an assembly although the agent can do the job alone"
            );
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(config(256))]

    #[test]
    fn returned_teams_do_the_job((fleet, job) in fleet_and_job()) {
        let neighbours = fleet.neighbour_refs();
        for method in [Method::Passive, Method::Active] {
            let d = decide(method, &fleet.agent, &neighbours, &job, &DecideOptions::default());
            check_decision(method, &fleet, &job, &d, false)?;
        }
    }

    /// Method 1 with capmesh's chained favor: every team it returns does the job, and every
    /// team the paper's Method 1 finds, it finds too.
    #[test]
    fn chained_method1_teams_do_the_job((fleet, job) in fleet_and_job()) {
        let neighbours = fleet.neighbour_refs();
        let plain = decide(Method::Passive, &fleet.agent, &neighbours, &job, &DecideOptions::default());
        let options = DecideOptions { chain: true, ..DecideOptions::default() };
        let chained = decide(Method::Passive, &fleet.agent, &neighbours, &job, &options);
        check_decision(Method::Passive, &fleet, &job, &chained, true)?;
        if plain.feasible {
            prop_assert_eq!(
                (plain.mode, &plain.helpers, &plain.stack),
                (chained.mode, &chained.helpers, &chained.stack)
            );
        } else if chained.feasible {
            prop_assert!(chained.helpers.len() >= 2, "{:?}", chained);
        }
    }
}

// ---------------------------------------------------------------------------------------
// Property 3: Method 2 returns a smallest team (exhaustive search), collapsing loses nothing.
// ---------------------------------------------------------------------------------------

/// Tries every order of `members[from..]` (with `members[..from]` fixed) until `accept`
/// holds for one.
fn any_order<'r>(
    members: &mut [&'r RobotSpec],
    from: usize,
    accept: &impl Fn(&[&'r RobotSpec]) -> bool,
) -> bool {
    if from == members.len() {
        return accept(members);
    }
    for i in from..members.len() {
        members.swap(from, i);
        let found = any_order(members, from + 1, accept);
        members.swap(from, i);
        if found {
            return true;
        }
    }
    false
}

/// The fewest helpers of any Method 2 solution, layer by layer: 1 for a single idle
/// neighbour that can do the job alone, 0 for the agent alone, k for the agent stacked with
/// k assemblable idle neighbours in some valid order. `None`: no solution within
/// `max_team_size` robots.
fn exhaustive_min_helpers(fleet: &Fleet, job: &JobSpec, max_team_size: usize) -> Option<usize> {
    let ok = |comps: &[Component]| types::verify_types(&job.requirements, comps).covers();
    let agent = &fleet.agent;
    let idle: Vec<&RobotSpec> = fleet
        .neighbours
        .iter()
        .filter(|n| n.battery_pct > IDLE_BATTERY_PCT)
        .collect();
    if idle.iter().any(|n| ok(&n.model.components)) {
        return Some(1);
    }
    if ok(&agent.model.components) {
        return Some(0);
    }
    if agent.model.ports == 0 || tower::available_ports([agent]) < 1 {
        return None;
    }
    let helpers: Vec<&RobotSpec> = idle.into_iter().filter(|n| n.model.ports > 0).collect();
    let accept = |tower: &[&RobotSpec]| {
        tower::tower_valid(tower, Method::Active)
            && tower::available_ports(tower.iter().copied()) >= 0
            && ok(&tower::usable_components(tower))
    };
    let max_helpers = max_team_size.saturating_sub(1).min(helpers.len());
    for k in 1..=max_helpers {
        for mask in 0u32..(1 << helpers.len()) {
            if mask.count_ones() as usize != k {
                continue;
            }
            let mut members = vec![agent];
            members.extend(
                (0..helpers.len())
                    .filter(|i| mask & (1 << i) != 0)
                    .map(|i| helpers[i]),
            );
            if any_order(&mut members, 0, &accept) {
                return Some(k);
            }
        }
    }
    None
}

/// Method 2 decides as the exhaustive search does: feasible exactly when some team is, with
/// a smallest team, and the same choice (mode, helpers, tower) and best score as the
/// unpruned subset search.
fn method2_decides_as_the_exhaustive_search(
    fleet: &Fleet,
    job: &JobSpec,
) -> Result<(), TestCaseError> {
    let neighbours = fleet.neighbour_refs();
    let options = DecideOptions::default();
    let d = decide(Method::Active, &fleet.agent, &neighbours, job, &options);
    let min = exhaustive_min_helpers(fleet, job, options.max_team_size);
    prop_assert_eq!(
        d.feasible,
        min.is_some(),
        "exhaustive minimum {:?}; {}",
        min,
        d.why
    );
    if let Some(min) = min {
        prop_assert_eq!(
            d.helpers.len(),
            min,
            "{:?} {:?}; {}",
            d.mode,
            d.helpers,
            d.why
        );
    }
    let unpruned = DecideOptions {
        collapse_equivalent: false,
        ..Default::default()
    };
    let full = decide(Method::Active, &fleet.agent, &neighbours, job, &unpruned);
    prop_assert_eq!(full.mode, d.mode);
    prop_assert_eq!(&full.helpers, &d.helpers);
    prop_assert_eq!(&full.stack, &d.stack);
    prop_assert_eq!(
        full.candidates.first().map(|c| c.score),
        d.candidates.first().map(|c| c.score)
    );
    Ok(())
}

/// Fleets where no two robots are alike, as real ones are (every robot's positions differ a
/// little): each neighbour's components moved by its own offsets on each axis.
fn distinct_fleet_and_job() -> impl Strategy<Value = (Fleet, JobSpec)> {
    (fleet_and_job(), vec((0u32..3, 0u32..3, 0u32..3), 16)).prop_map(
        |((mut fleet, job), offsets)| {
            for (i, n) in fleet.neighbours.iter_mut().enumerate() {
                let (dx, dy, dz) = offsets[i % offsets.len()];
                let lift = u32::try_from(i).unwrap_or(0) % 3;
                for c in &mut n.model.components {
                    c.position[0] += dx;
                    c.position[1] += dy.min(lift);
                    c.position[2] += dz + lift;
                }
            }
            (fleet, job)
        },
    )
}

proptest! {
    #![proptest_config(config(256))]

    #[test]
    fn method2_team_is_a_smallest_one((fleet, job) in fleet_and_job()) {
        method2_decides_as_the_exhaustive_search(&fleet, &job)?;
    }

    /// The same on fleets where no two robots are alike: the search over robots as the job
    /// sees them (job views, classes, bounds) still decides as the exhaustive one.
    #[test]
    fn method2_on_distinct_fleets_decides_as_the_exhaustive_search((fleet, job) in distinct_fleet_and_job()) {
        method2_decides_as_the_exhaustive_search(&fleet, &job)?;
    }
}

/// The shrunk counter-example `method2_team_is_a_smallest_one` found, kept as a plain test:
/// two neighbours of identical hardware, `N0` and `N5`, either of which can stack with the
/// agent `N4` to give the three perception sensors the job asks for. Which one sits at the
/// bottom decides whose (unneeded) wheels count in `θ-hat`; when `tower::arrange` broke the
/// (ports, height) tie by id, `N0` went below the agent and `N5` above it, so the two
/// "interchangeable" teams scored 500 and 1000 and class collapsing (which only tries `N0`)
/// lost the better one.
#[test]
fn collapsing_keeps_the_best_tower() {
    let sensor = Component {
        domain: Domain::Perception,
        level: 1,
        kind: 1,
        count: 1,
        position: [1, 3, 1],
    };
    let wheels = Component {
        domain: Domain::Locomotion,
        position: [1, 1, 1],
        ..sensor.clone()
    };
    let robot = |id: &str, components: Vec<Component>| RobotSpec {
        id: id.into(),
        battery_pct: 100.0,
        model: RobotModel {
            name: "N".into(),
            height_units: 3,
            ports: 2,
            collaborability_level: 1,
            collaborability_types: vec![2],
            speed_units_per_s: 1.0,
            components,
        },
    };
    let agent = robot("N4", vec![sensor.clone()]);
    let twin = vec![sensor.clone(), wheels, sensor.clone()];
    let (low, high) = (robot("N0", twin.clone()), robot("N5", twin));
    let job = JobSpec {
        id: "job".into(),
        description: String::new(),
        levels: Default::default(),
        requirements: vec![
            Component {
                position: [1, 1, 1],
                ..sensor
            };
            3
        ],
        task: None,
    };
    let mut outcomes = Vec::new();
    for collapse_equivalent in [true, false] {
        let options = DecideOptions {
            collapse_equivalent,
            ..Default::default()
        };
        let d = decide(Method::Active, &agent, &[&low, &high], &job, &options);
        assert_eq!(d.mode, Some(WorkingMode::Assembly), "{}", d.why);
        outcomes.push((d.helpers, d.stack, d.candidates[0].score));
    }
    assert_eq!(outcomes[0], outcomes[1], "collapsed vs unpruned search");
    // Both put the agent at the bottom (its hardware sorts first), either twin on top.
    let (members, stack, score) = &outcomes[0];
    assert_eq!(
        (members.as_slice(), stack.as_slice()),
        (
            &["N0".to_string()][..],
            &["N4".to_string(), "N0".to_string()][..]
        )
    );
    assert!((score - 1000.0).abs() < 1e-9);
}
