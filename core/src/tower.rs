//! Towers: robots stacked in Assembly mode (Sec. V-C, VII-A): which robots may connect, the
//! available ports `A_P` (eq. 19), and the capability of a "tower-like" assembly, so any
//! tower can be verified against the job from scratch.
//!
//! The tower model, as capmesh reads the paper:
//! - members stand on top of each other, bottom to top; the bottom one is the only one on
//!   the ground (`g = 1`) and the only one whose locomotion works;
//! - each member's components are shifted up (`y`) by the heights of the members below;
//! - ports: the ground contact takes one port of the bottom member (the `g` term of eq. 19),
//!   every joint takes one port of each side, so the bottom and middle members use two and
//!   the top member one; a member never uses more ports than it has;
//! - adjacent members must share a connector standard (collaborability).
//!
//! Among the orders that are valid and meet the job, the preferred one puts members with
//! more ports, then taller ones, lower (ties by the rest of the hardware, then by id): the
//! sturdiest base. Ids only order robots of identical hardware, so swapping a member for an
//! identical robot never changes the tower's shape (Method 2 relies on this when it treats
//! identical neighbours as one class).

use crate::Method;
use capmesh_protocol::{Component, Domain, RobotSpec};

/// Two robots share a connector standard (the collaborability reading of
/// `paper-outcomes.md`): levels `1..=lv` for Method 1, listed types for Method 2.
pub fn compatible(a: &RobotSpec, b: &RobotSpec, method: Method) -> bool {
    connectors_meet(
        method,
        (
            a.model.collaborability_level,
            &a.model.collaborability_types,
        ),
        (
            b.model.collaborability_level,
            &b.model.collaborability_types,
        ),
    )
}

/// [`compatible`] on the bare connector facts `(level, types)` of each side, as a neighbour
/// receives them in a favor request.
pub fn connectors_meet(method: Method, a: (u32, &[u32]), b: (u32, &[u32])) -> bool {
    match method {
        // The sets 1..=a and 1..=b meet whenever both are non-empty.
        Method::Passive => a.0 >= 1 && b.0 >= 1,
        Method::Active => a.1.iter().any(|t| b.1.contains(t)),
    }
}

/// `A_P = Σ P_i − 2(f − 1) − g` (eq. 19) for a team of `f` members with `g = 1`.
pub fn available_ports<'a>(members: impl IntoIterator<Item = &'a RobotSpec>) -> i64 {
    let (sum, f) = members.into_iter().fold((0i64, 0i64), |(s, f), r| {
        (s + i64::from(r.model.ports), f + 1)
    });
    sum - 2 * (f - 1) - 1
}

/// A team member's component, in the team's frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TeamComponent {
    /// Index of the member in the tower (0 = bottom).
    pub level_in_tower: usize,
    /// The component, with `y` shifted by the heights below.
    pub component: Component,
    /// False for the locomotion of members off the ground.
    pub usable: bool,
}

/// The components of a tower, bottom to top, in the team's frame (`team_from_component`).
pub fn tower_components(tower: &[&RobotSpec]) -> Vec<TeamComponent> {
    let mut out = Vec::new();
    let mut below_units = 0;
    for (i, robot) in tower.iter().enumerate() {
        for c in &robot.model.components {
            let mut shifted = c.clone();
            shifted.position[1] = shifted.position[1].saturating_add(below_units);
            out.push(TeamComponent {
                level_in_tower: i,
                usable: i == 0 || c.domain != Domain::Locomotion,
                component: shifted,
            });
        }
        below_units = below_units.saturating_add(robot.model.height_units);
    }
    out
}

/// The components a tower can use (what its capability is built from).
pub fn usable_components(tower: &[&RobotSpec]) -> Vec<Component> {
    let mut out = Vec::new();
    usable_components_into(tower, &mut out);
    out
}

/// [`usable_components`] into a buffer (cleared first), which [`arrange`] reuses across the
/// orders it tries: the filter of [`tower_components`] without building it.
fn usable_components_into(tower: &[&RobotSpec], out: &mut Vec<Component>) {
    out.clear();
    let mut below_units = 0;
    for (i, robot) in tower.iter().enumerate() {
        for c in &robot.model.components {
            if i == 0 || c.domain != Domain::Locomotion {
                let mut shifted = c.clone();
                shifted.position[1] = shifted.position[1].saturating_add(below_units);
                out.push(shifted);
            }
        }
        below_units = below_units.saturating_add(robot.model.height_units);
    }
}

/// A tower order is physically possible: ports suffice at every position and neighbours in
/// the stack share a connector. A single robot is always a valid "tower".
pub fn tower_valid(tower: &[&RobotSpec], method: Method) -> bool {
    let f = tower.len();
    if f <= 1 {
        return true;
    }
    let ports_ok = tower
        .iter()
        .enumerate()
        .all(|(i, r)| r.model.ports >= crate::rules::ports_needed(i + 1 < f));
    ports_ok && tower.windows(2).all(|w| compatible(w[0], w[1], method))
}

/// The largest team [`arrange`] tries every order of; larger teams only get the preferred
/// order (8! = 40320 orders is already more than a decision should spend).
pub const MAX_PERMUTED_MEMBERS: usize = 7;

/// Finds a tower order of `members` that is valid and for which `meets` holds on the usable
/// components; returns the order (indices into `members`, bottom to top), preferred first.
pub fn arrange(
    members: &[&RobotSpec],
    method: Method,
    meets: impl Fn(&[Component]) -> bool,
) -> Option<Vec<usize>> {
    let mut base: Vec<usize> = (0..members.len()).collect();
    // Ports, height, hardware, id; the hardware key is only built for ties on the first two.
    base.sort_by(|&a, &b| {
        let (ra, rb) = (&members[a].model, &members[b].model);
        rb.ports
            .cmp(&ra.ports)
            .then(rb.height_units.cmp(&ra.height_units))
            .then_with(|| hardware_key(members[a]).cmp(&hardware_key(members[b])))
            .then_with(|| members[a].id.cmp(&members[b].id))
    });
    let f = members.len();
    let robots: Vec<&RobotSpec> = base.iter().map(|&i| members[i]).collect();
    let mut components = Vec::new();
    if f <= 1 || f > MAX_PERMUTED_MEMBERS {
        // One order only: a single robot, or a team too large to permute.
        usable_components_into(&robots, &mut components);
        return (tower_valid(&robots, method) && meets(&components)).then_some(base);
    }

    // The orders are tried in lexicographic order of `perm` (positions in `base`), and the
    // first valid one that meets the job is returned. Two shortcuts skip only orders that
    // cannot be that first one:
    // - an invalid prefix (a member without the ports its position needs, or two adjacent
    //   members without a common connector) makes every order that starts with it invalid:
    //   all of them are skipped at once;
    // - an order that puts a robot before an identical one that comes earlier in `base` has
    //   an identical twin (the two swapped), which is lexicographically smaller and gives the
    //   same tower: it was tried first, with the same answer.
    let mut compat = [[false; MAX_PERMUTED_MEMBERS]; MAX_PERMUTED_MEMBERS];
    let mut twin = [None; MAX_PERMUTED_MEMBERS];
    for a in 0..f {
        for b in 0..f {
            compat[a][b] = compatible(robots[a], robots[b], method);
        }
        twin[a] = (0..a).rev().find(|&b| same_hardware(robots[a], robots[b]));
    }
    let first_bad = |perm: &[usize]| {
        let mut placed = 0u32; // bit `a`: robot `a` is below `pos`
        for (pos, &a) in perm.iter().enumerate() {
            let used = if pos + 1 == f { 1 } else { 2 };
            if robots[a].model.ports < used
                || (pos > 0 && !compat[perm[pos - 1]][a])
                || twin[a].is_some_and(|b| placed & (1 << b) == 0)
            {
                return Some(pos);
            }
            placed |= 1 << a;
        }
        None
    };
    let mut perm: Vec<usize> = (0..f).collect();
    let mut tower: Vec<&RobotSpec> = Vec::with_capacity(f);
    loop {
        match first_bad(&perm) {
            Some(pos) => {
                // The last order with this prefix; the next permutation leaves the prefix.
                perm[pos + 1..].sort_unstable_by(|a, b| b.cmp(a));
            }
            None => {
                tower.clear();
                tower.extend(perm.iter().map(|&a| robots[a]));
                usable_components_into(&tower, &mut components);
                if meets(&components) {
                    return Some(perm.iter().map(|&a| base[a]).collect());
                }
            }
        }
        if !next_permutation(&mut perm) {
            return None;
        }
    }
}

/// Everything about two robots that [`tower_valid`] and a tower's components depend on is
/// the same (ids aside).
pub(crate) fn same_hardware(a: &RobotSpec, b: &RobotSpec) -> bool {
    let (a, b) = (&a.model, &b.model);
    a.ports == b.ports
        && a.height_units == b.height_units
        && a.collaborability_level == b.collaborability_level
        && a.collaborability_types == b.collaborability_types
        && a.components == b.components
}

/// A component as `(domain, level, type, position, count)`, comparable.
pub(crate) type ComponentKey = (Domain, u32, u32, [u32; 3], u32);

/// [`hardware_key`]'s value.
pub(crate) type HardwareKey = (u32, Vec<u32>, Vec<ComponentKey>);

/// A robot's hardware apart from ports and height, in a canonical form (connector types
/// sorted, components sorted): the tie-break of [`arrange`] before ids, so that the order it
/// prefers never depends on the ids of robots whose hardware differs.
pub(crate) fn hardware_key(r: &RobotSpec) -> HardwareKey {
    let mut types = r.model.collaborability_types.clone();
    types.sort_unstable();
    types.dedup();
    let mut components: Vec<_> = r
        .model
        .components
        .iter()
        .map(|c| (c.domain, c.level, c.kind, c.position, c.count))
        .collect();
    components.sort_unstable();
    (r.model.collaborability_level, types, components)
}

/// Lexicographic next permutation; false after the last one.
fn next_permutation(p: &mut [usize]) -> bool {
    let Some(i) = p.windows(2).rposition(|w| w[0] < w[1]) else {
        return false;
    };
    let j = p.iter().rposition(|&x| x > p[i]).unwrap_or(i + 1);
    p.swap(i, j);
    p[i + 1..].reverse();
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use capmesh_protocol::RobotModel;

    fn robot(id: &str, height: u32, ports: u32, types: &[u32]) -> RobotSpec {
        RobotSpec {
            id: id.into(),
            battery_pct: 100.0,
            model: RobotModel {
                name: id.into(),
                height_units: height,
                ports,
                collaborability_level: 1,
                collaborability_types: types.to_vec(),
                speed_units_per_s: 1.0,
                components: vec![
                    Component {
                        domain: Domain::Manipulation,
                        level: 1,
                        kind: 1,
                        count: 1,
                        position: [1, height, 1],
                    },
                    Component {
                        domain: Domain::Locomotion,
                        level: 1,
                        kind: 1,
                        count: 1,
                        position: [1, 1, 1],
                    },
                ],
            },
        }
    }

    /// Heights add up without wrapping: a gripper on top of a robot as tall as `u32` allows
    /// is as high as `u32` allows, not at y = 2 (files cannot hold such a robot; a sum in
    /// code must not wrap all the same).
    #[test]
    fn tower_heights_saturate_instead_of_wrapping() {
        let (tall, top) = (robot("T", u32::MAX, 2, &[1]), robot("M", 3, 2, &[1]));
        let lifted = usable_components(&[&tall, &top]);
        let gripper = lifted
            .iter()
            .filter(|c| c.domain == Domain::Manipulation)
            .map(|c| c.position[1])
            .max();
        assert_eq!(gripper, Some(u32::MAX));
        assert!(tower_components(&[&tall, &top])
            .iter()
            .all(|c| c.component.position[1] >= 1));
    }

    #[test]
    fn eq_19_available_ports() {
        let (m, o, l, s) = (
            robot("M", 3, 2, &[1]),
            robot("O", 2, 1, &[1]),
            robot("L", 5, 3, &[1]),
            robot("S", 2, 1, &[1]),
        );
        assert_eq!(
            available_ports([&s]),
            0,
            "S2 alone: no port left to assemble"
        );
        assert_eq!(available_ports([&m, &o]), 0);
        assert_eq!(available_ports([&m, &l, &s]), 1);
    }

    #[test]
    fn tower_shifts_heights_and_grounds_locomotion() {
        let (l, m) = (robot("L", 5, 3, &[1]), robot("M", 3, 2, &[1]));
        let comps = tower_components(&[&l, &m]);
        let top_gripper = comps
            .iter()
            .find(|c| c.level_in_tower == 1 && c.component.domain == Domain::Manipulation)
            .unwrap();
        assert_eq!(top_gripper.component.position, [1, 8, 1]);
        let up_wheels = comps
            .iter()
            .find(|c| c.level_in_tower == 1 && c.component.domain == Domain::Locomotion)
            .unwrap();
        assert!(!up_wheels.usable);
        assert_eq!(usable_components(&[&l, &m]).len(), 3);
    }

    #[test]
    fn ports_and_connectors_constrain_orders() {
        let (m, s, o) = (
            robot("M", 3, 2, &[1, 3]),
            robot("S", 2, 1, &[1]),
            robot("O", 2, 1, &[3]),
        );
        assert!(tower_valid(&[&m, &s], Method::Active));
        assert!(
            !tower_valid(&[&s, &m], Method::Active),
            "a one-port base has no port for the joint"
        );
        assert!(
            !tower_valid(&[&m, &s, &o], Method::Active),
            "one-port middle"
        );
        assert!(!tower_valid(&[&s, &o], Method::Active));
        // Reach 9 with M, L, S: only orders with S on top get there.
        let l = robot("L", 5, 3, &[1]);
        let reach9 = |c: &[Component]| {
            c.iter()
                .any(|c| c.domain == Domain::Manipulation && c.position[1] >= 9)
        };
        let order = arrange(&[&m, &l, &s], Method::Active, reach9).unwrap();
        assert_eq!(order, vec![1, 0, 2], "L at the base, then M, S on top");
    }

    #[test]
    fn permutations_are_exhaustive() {
        let mut p = vec![0, 1, 2, 3];
        let mut n = 1;
        while next_permutation(&mut p) {
            n += 1;
        }
        assert_eq!(n, 24);
        assert_eq!(p, vec![3, 2, 1, 0]);
    }

    /// `arrange` as it was written first: every order in turn, the first valid one that
    /// meets the job.
    fn arrange_by_every_order(
        members: &[&RobotSpec],
        method: Method,
        meets: impl Fn(&[Component]) -> bool,
    ) -> Option<Vec<usize>> {
        let mut base: Vec<usize> = (0..members.len()).collect();
        base.sort_by_cached_key(|&i| {
            let r = members[i];
            (
                std::cmp::Reverse(r.model.ports),
                std::cmp::Reverse(r.model.height_units),
                hardware_key(r),
                r.id.clone(),
            )
        });
        let mut perm: Vec<usize> = (0..base.len()).collect();
        loop {
            let order: Vec<usize> = perm.iter().map(|&i| base[i]).collect();
            let tower: Vec<&RobotSpec> = order.iter().map(|&i| members[i]).collect();
            if tower_valid(&tower, method) && meets(&usable_components(&tower)) {
                return Some(order);
            }
            if members.len() > MAX_PERMUTED_MEMBERS || !next_permutation(&mut perm) {
                return None;
            }
        }
    }

    /// Skipping invalid prefixes and orders that only swap identical robots returns the
    /// order trying every order returns, twins and one-port members included.
    #[test]
    fn shortcuts_find_the_same_order() {
        let kinds = [
            robot("L", 5, 3, &[1, 2]),
            robot("M", 3, 2, &[1, 3]),
            robot("S", 2, 1, &[1]),
            robot("O", 2, 1, &[3]),
            robot("T", 1, 2, &[2]),
        ];
        let mut teams = 0;
        // Every team of 1 to 5 members drawn (with repeats) from the kinds, as ids r0, r1, ...
        for size in 1..=5u32 {
            for code in 0..kinds.len().pow(size) {
                let mut c = code;
                let team: Vec<RobotSpec> = (0..size)
                    .map(|i| {
                        let mut r = kinds[c % kinds.len()].clone();
                        c /= kinds.len();
                        r.id = format!("r{}", (i * 7) % size);
                        r
                    })
                    .collect();
                let refs: Vec<&RobotSpec> = team.iter().collect();
                for y in [1, 6, 9, 12, 14] {
                    let reach = |c: &[Component]| {
                        c.iter()
                            .filter(|c| c.domain == Domain::Manipulation && c.position[1] >= y)
                            .count()
                            >= 2
                    };
                    for method in [Method::Active, Method::Passive] {
                        assert_eq!(
                            arrange(&refs, method, reach),
                            arrange_by_every_order(&refs, method, reach),
                            "{:?} reach {y}",
                            refs.iter().map(|r| &r.model.name).collect::<Vec<_>>()
                        );
                    }
                }
                teams += 1;
            }
        }
        assert_eq!(teams, 5 + 25 + 125 + 625 + 3125);
    }
}
