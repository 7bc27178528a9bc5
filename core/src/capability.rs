//! Method 1, strength-based capability (Sec. IV): the matrix `C = [s q P]`, verification
//! (`Δq`, `P_req`, `m^p`, `b`, `q_req`, `C_req`, eq. 6-12), and the condensed vector `k` and
//! score `θ` used to pick a helper (eq. 16-18).
//!
//! Readings of the paper that this module fixes (see `docs/paper-cases.md`):
//! - `C` is always built from a component list for a given [`LevelStructure`], so robots with
//!   different level structures agree (the "synchronization mapping").
//! - `q_i` counts the components of the row's domain with level >= `s_i` (eq. 3's rule).
//! - The row position `r_i` is that of the component, among those counted in `q_i`, most
//!   distant from plane 1 (Euclidean from `[1, 1, 1]`); `0` when `q_i = 0`.
//! - `r_min` (eq. 7) is chosen among the *components* of the domain with level >= the job
//!   row's level: the one that best meets the job row (smallest ReLU shortfall), ties to the
//!   nearest (Euclidean), then the lowest coordinates. No such component: `r_min = 0`.

use capmesh_protocol::{CapabilityRow, CapabilityRows, Component, Domain, LevelStructureSpec};
use nalgebra::{DMatrix, DVector};
use std::fmt;

/// The row layout `s` of a capability matrix: (domain, level) pairs, grouped by domain with
/// levels ascending. `N = Σ_d n_d` rows (the paper's `N = D × n` when all `n_d` are equal).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LevelStructure {
    rows: Vec<(Domain, u32)>,
}

impl LevelStructure {
    /// A structure from explicit rows. Rows are sorted by domain, then level, and duplicates
    /// dropped, so any order of input gives the same matrix layout.
    pub fn new(mut rows: Vec<(Domain, u32)>) -> Self {
        rows.sort();
        rows.dedup();
        Self { rows }
    }

    /// Every domain, with the job's levels (defaults filled in).
    pub fn from_spec(spec: &LevelStructureSpec) -> Self {
        Self::new(
            Domain::ALL
                .iter()
                .flat_map(|&d| spec.levels(d).into_iter().map(move |l| (d, l)))
                .collect(),
        )
    }

    /// The rows, in matrix order.
    pub fn rows(&self) -> &[(Domain, u32)] {
        &self.rows
    }

    /// `N`, the number of rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

/// `C = [s q P]` (eq. 2) with its row layout. Integer-valued: levels, counts and planes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CapabilityMatrix {
    structure: LevelStructure,
    /// `s`, the strength vector (eq. 3).
    pub s: DVector<i64>,
    /// `q`, the quantity vector.
    pub q: DVector<i64>,
    /// `P`, the `N × 3` position matrix (eq. 4-5).
    pub p: DMatrix<i64>,
}

fn planes(p: [u32; 3]) -> [i64; 3] {
    p.map(i64::from)
}

fn dist2(a: [i64; 3], b: [i64; 3]) -> i64 {
    (0..3).map(|i| (a[i] - b[i]).pow(2)).sum()
}

/// ReLU of `job - own`, per axis (eq. 7).
fn shortfall(job: [i64; 3], own: [i64; 3]) -> [i64; 3] {
    [0, 1, 2].map(|i| (job[i] - own[i]).max(0))
}

impl CapabilityMatrix {
    /// Builds `C` for `structure` from components (each entry's `count` is honoured).
    pub fn from_components<'a>(
        structure: &LevelStructure,
        components: impl IntoIterator<Item = &'a Component> + Clone,
    ) -> Self {
        let n = structure.len();
        let mut q = DVector::zeros(n);
        let mut p = DMatrix::zeros(n, 3);
        for (i, &(domain, level)) in structure.rows().iter().enumerate() {
            let mut best: Option<[i64; 3]> = None;
            for c in components.clone() {
                if c.domain != domain || c.level < level {
                    continue;
                }
                q[i] += i64::from(c.count);
                let pos = planes(c.position);
                let farther = match best {
                    None => true,
                    Some(b) => (dist2(pos, [1; 3]), pos) > (dist2(b, [1; 3]), b),
                };
                if farther {
                    best = Some(pos);
                }
            }
            if let Some(b) = best {
                for (j, v) in b.into_iter().enumerate() {
                    p[(i, j)] = v;
                }
            }
        }
        let s = DVector::from_iterator(n, structure.rows().iter().map(|&(_, l)| i64::from(l)));
        Self {
            structure: structure.clone(),
            s,
            q,
            p,
        }
    }

    /// A matrix given as the paper writes it, `N × 5` rows `[s q x y z]`, with the domain of
    /// each row. Used to state the worked example exactly.
    pub fn from_parts(domains: &[Domain], m: &DMatrix<i64>) -> Option<Self> {
        if m.ncols() != 5 || m.nrows() != domains.len() {
            return None;
        }
        let rows: Vec<(Domain, u32)> = domains
            .iter()
            .zip(m.column(0).iter())
            .map(|(&d, &s)| Some((d, u32::try_from(s).ok()?)))
            .collect::<Option<_>>()?;
        let structure = LevelStructure::new(rows.clone());
        if structure.rows() != rows.as_slice() {
            return None; // not grouped by domain with ascending levels
        }
        Some(Self {
            structure,
            s: m.column(0).into_owned(),
            q: m.column(1).into_owned(),
            p: m.columns(2, 3).into_owned(),
        })
    }

    /// The row layout.
    pub fn structure(&self) -> &LevelStructure {
        &self.structure
    }

    /// `[s q P]` as one `N × 5` matrix.
    pub fn matrix(&self) -> DMatrix<i64> {
        let n = self.structure.len();
        DMatrix::from_fn(n, 5, |i, j| match j {
            0 => self.s[i],
            1 => self.q[i],
            _ => self.p[(i, j - 2)],
        })
    }

    /// The matrix as `[s, q, x, y, z]` rows (for JSON and tables).
    pub fn as_rows(&self) -> Vec<[i64; 5]> {
        let m = self.matrix();
        (0..m.nrows())
            .map(|i| [0, 1, 2, 3, 4].map(|j| m[(i, j)]))
            .collect()
    }

    fn row_position(&self, i: usize) -> [i64; 3] {
        [self.p[(i, 0)], self.p[(i, 1)], self.p[(i, 2)]]
    }

    /// The wire form.
    pub fn to_wire(&self) -> CapabilityRows {
        let clamp = |v: i64| u32::try_from(v.max(0)).unwrap_or(u32::MAX);
        CapabilityRows {
            rows: self
                .structure
                .rows()
                .iter()
                .enumerate()
                .map(|(i, &(domain, level))| CapabilityRow {
                    domain,
                    level,
                    quantity: clamp(self.q[i]),
                    position: self.row_position(i).map(clamp),
                })
                .collect(),
        }
    }

    /// From the wire form; `None` when the rows are not grouped by domain with strictly
    /// ascending levels (such a message does not describe a level structure).
    pub fn from_wire(rows: &CapabilityRows) -> Option<Self> {
        let layout = || rows.rows.iter().map(|r| (r.domain, r.level));
        let structure = LevelStructure::new(layout().collect());
        if !structure.rows().iter().copied().eq(layout()) {
            return None;
        }
        let n = rows.rows.len();
        Some(Self {
            structure,
            s: DVector::from_iterator(n, rows.rows.iter().map(|r| i64::from(r.level))),
            q: DVector::from_iterator(n, rows.rows.iter().map(|r| i64::from(r.quantity))),
            p: DMatrix::from_fn(n, 3, |i, j| i64::from(rows.rows[i].position[j])),
        })
    }

    /// The condensed vector `k` (eq. 16): `k_j = s_j q_j (x_j + y_j + z_j)`.
    pub fn condensed(&self) -> DVector<i64> {
        DVector::from_fn(self.s.len(), |i, _| self.condensed_at(i))
    }

    /// `k_i`, one entry of [`CapabilityMatrix::condensed`].
    fn condensed_at(&self, i: usize) -> i64 {
        self.s[i] * self.q[i] * (self.p[(i, 0)] + self.p[(i, 1)] + self.p[(i, 2)])
    }
}

/// The similarity score `θ` (eq. 17) of a favor `C_fav` against a target (`C_job` or
/// `C_req`) with the same layout: `1000 / (1 + ‖k_fav − k_target‖)`.
pub fn score(fav: &CapabilityMatrix, target: &CapabilityMatrix) -> f64 {
    let n = fav.s.len();
    assert_eq!(n, target.s.len(), "score: the two layouts differ");
    // One vector instead of five: the same integers, the same norm.
    let d = DVector::from_fn(n, |i, _| {
        (fav.condensed_at(i) - target.condensed_at(i)) as f64
    });
    1000.0 / (1.0 + d.norm())
}

/// Where a robot (or team) falls short of one job row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Shortfall {
    /// Domain of the row.
    pub domain: Domain,
    /// Level the row asks for (at least).
    pub level: u32,
    /// Components the job asks for at that level.
    pub required: i64,
    /// Components the robot has at that level or above.
    pub have: i64,
    /// The job row's position.
    pub position: [i64; 3],
    /// `r_min`, the robot's best-fitting component position (0 = none).
    pub best_position: [i64; 3],
}

impl fmt::Display for Shortfall {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} level >= {}: ", self.domain, self.level)?;
        if self.have < self.required {
            write!(f, "needs {}, has {}", self.required, self.have)
        } else {
            write!(
                f,
                "needs position >= {:?}, best is {:?}",
                self.position, self.best_position
            )
        }
    }
}

/// The outcome of capability verification (eq. 6-12).
#[derive(Debug, Clone, PartialEq)]
pub struct Verification {
    /// `Δq` (eq. 6): missing quantities.
    pub delta_q: DVector<i64>,
    /// `P_req` (eq. 7-8): missing position per row.
    pub p_req: DMatrix<i64>,
    /// `m^p = P_req e_3` (eq. 9).
    pub m_p: DVector<i64>,
    /// `b` (eq. 10): quantity-only demand.
    pub b: DVector<i64>,
    /// `q_req` (eq. 11).
    pub q_req: DVector<i64>,
    /// `C_req = [s_job q_req P_req]` (eq. 12).
    pub c_req: CapabilityMatrix,
    /// The job rows the robot does not meet, for reasons people read.
    pub shortfalls: Vec<Shortfall>,
}

impl Verification {
    /// `ΔC = [s, 0]`: the robot can do the job alone (Sec. IV-C).
    pub fn covers(&self) -> bool {
        self.delta_q.iter().all(|&v| v == 0) && self.p_req.iter().all(|&v| v == 0)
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

/// Verifies a robot (or team), given by its components, against `C_job` (eq. 6-12). The
/// robot's own `C_self` is built for the job's structure first.
pub fn verify<'a>(
    job: &CapabilityMatrix,
    components: impl IntoIterator<Item = &'a Component> + Clone,
) -> Verification {
    let rows = job.structure().rows();
    let of_row = |i: usize| {
        let (domain, level) = rows[i];
        components
            .clone()
            .into_iter()
            .filter(move |c| c.domain == domain && c.level >= level)
    };
    // `q` of `C_self` (the only part of it verification reads), as `from_components` counts.
    let q_self = DVector::from_fn(rows.len(), |i, _| {
        of_row(i).map(|c| i64::from(c.count)).sum::<i64>()
    });
    verify_with(job, &q_self, |i| of_row(i).map(|c| planes(c.position)))
}

/// Verifies a robot given only as a matrix `C_self` (as in the paper's worked example):
/// `r_min` is then chosen among `C_self`'s rows of the same domain at a level no lower than
/// the job row's. `None` if the two layouts differ.
pub fn verify_matrix(job: &CapabilityMatrix, own: &CapabilityMatrix) -> Option<Verification> {
    if job.structure() != own.structure() {
        return None;
    }
    Some(verify_with(job, &own.q, |i| {
        let (domain, level) = job.structure().rows()[i];
        own.structure()
            .rows()
            .iter()
            .enumerate()
            .filter(move |&(r, &(d, l))| d == domain && l >= level && own.q[r] > 0)
            .map(|(r, _)| own.row_position(r))
    }))
}

fn verify_with<I: IntoIterator<Item = [i64; 3]>>(
    job: &CapabilityMatrix,
    q_self: &DVector<i64>,
    candidates: impl Fn(usize) -> I,
) -> Verification {
    let n = job.structure().len();
    assert_eq!(q_self.len(), n, "verify: the two layouts differ");
    // eq. 6
    let delta_q = DVector::from_fn(n, |i, _| (job.q[i] - q_self[i]).max(0));
    // eq. 7-8
    let mut p_req = DMatrix::zeros(n, 3);
    let mut r_mins = vec![[0i64; 3]; n];
    for i in 0..n {
        if job.q[i] == 0 {
            continue;
        }
        let r_job = job.row_position(i);
        let r_min = candidates(i)
            .into_iter()
            .min_by_key(|&r| (shortfall(r_job, r).iter().sum::<i64>(), dist2(r, r_job), r))
            .unwrap_or([0; 3]);
        r_mins[i] = r_min;
        for (j, v) in shortfall(r_job, r_min).into_iter().enumerate() {
            p_req[(i, j)] = v;
        }
    }
    // eq. 9
    let m_p = DVector::from_fn(n, |i, _| p_req[(i, 0)] + p_req[(i, 1)] + p_req[(i, 2)]);
    let bin = |v: i64| i64::from(v > 0);
    // eq. 10
    let b = DVector::from_fn(n, |i, _| {
        delta_q[i] * i64::from(bin(delta_q[i]) == 1 && bin(m_p[i]) == 0)
    });
    // eq. 11
    let q_req = DVector::from_fn(n, |i, _| job.q[i] * bin(m_p[i]) + b[i]);
    // eq. 12
    let c_req = CapabilityMatrix {
        structure: job.structure().clone(),
        s: job.s.clone(),
        q: q_req.clone(),
        p: p_req.clone(),
    };
    let shortfalls = (0..n)
        .filter(|&i| delta_q[i] > 0 || m_p[i] > 0)
        .map(|i| {
            let (domain, level) = job.structure().rows()[i];
            Shortfall {
                domain,
                level,
                required: job.q[i],
                have: q_self[i],
                position: job.row_position(i),
                best_position: r_mins[i],
            }
        })
        .collect();
    Verification {
        delta_q,
        p_req,
        m_p,
        b,
        q_req,
        c_req,
        shortfalls,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::dmatrix;

    fn worked_example() -> (CapabilityMatrix, CapabilityMatrix) {
        let domains = [Domain::Perception, Domain::Perception];
        let job = dmatrix![1, 1, 1, 4, 1; 2, 0, 0, 0, 0];
        let own = dmatrix![1, 1, 2, 3, 2; 2, 0, 0, 0, 0];
        (
            CapabilityMatrix::from_parts(&domains, &job).unwrap(),
            CapabilityMatrix::from_parts(&domains, &own).unwrap(),
        )
    }

    /// Eq. 13-15, step by step.
    #[test]
    fn worked_example_reproduces_eq_13_to_15() {
        let (job, own) = worked_example();
        let v = verify_matrix(&job, &own).unwrap();
        assert_eq!(v.delta_q, DVector::from_vec(vec![0, 0]), "eq. 13");
        assert_eq!(v.p_req, dmatrix![0, 1, 0; 0, 0, 0], "eq. 14");
        assert_eq!(v.m_p, DVector::from_vec(vec![1, 0]), "m^p");
        assert_eq!(v.b, DVector::from_vec(vec![0, 0]), "b");
        assert_eq!(v.q_req, DVector::from_vec(vec![1, 0]), "q_req");
        assert_eq!(
            v.c_req.matrix(),
            dmatrix![1, 1, 0, 1, 0; 2, 0, 0, 0, 0],
            "eq. 15"
        );
        assert!(!v.covers());
    }

    /// The same example, with the agent given as its component list: the matrix built from
    /// components is the paper's `C_self`, and verification gives the same `C_req`.
    #[test]
    fn worked_example_from_components() {
        let (job, own) = worked_example();
        let sensor = Component {
            domain: Domain::Perception,
            level: 1,
            kind: 1,
            count: 1,
            position: [2, 3, 2],
        };
        let built = CapabilityMatrix::from_components(job.structure(), [&sensor]);
        assert_eq!(built, own);
        let v = verify(&job, [&sensor]);
        assert_eq!(v.c_req.matrix(), dmatrix![1, 1, 0, 1, 0; 2, 0, 0, 0, 0]);
        assert_eq!(v.shortfalls.len(), 1);
        assert_eq!(v.shortfalls[0].best_position, [2, 3, 2]);
    }

    #[test]
    fn quantity_counts_higher_levels_and_positions_take_the_farthest() {
        let structure =
            LevelStructure::new(vec![(Domain::Manipulation, 1), (Domain::Manipulation, 2)]);
        let comps = [
            Component {
                domain: Domain::Manipulation,
                level: 2,
                kind: 2,
                count: 1,
                position: [1, 2, 1],
            },
            Component {
                domain: Domain::Manipulation,
                level: 1,
                kind: 1,
                count: 2,
                position: [1, 5, 1],
            },
        ];
        let c = CapabilityMatrix::from_components(&structure, &comps);
        assert_eq!(c.matrix(), dmatrix![1, 3, 1, 5, 1; 2, 1, 1, 2, 1]);
        assert_eq!(c.condensed(), DVector::from_vec(vec![21, 8]));
    }

    #[test]
    fn missing_component_is_a_quantity_only_demand() {
        let structure = LevelStructure::new(vec![(Domain::Perception, 1), (Domain::Perception, 3)]);
        let job_comp = Component {
            domain: Domain::Perception,
            level: 3,
            kind: 3,
            count: 1,
            position: [1, 1, 1],
        };
        let job = CapabilityMatrix::from_components(&structure, [&job_comp]);
        let own = Component {
            domain: Domain::Perception,
            level: 1,
            kind: 1,
            count: 1,
            position: [1, 3, 1],
        };
        let v = verify(&job, [&own]);
        // The level-1 row is met; the level-3 row is missing entirely: r_min = 0, so
        // P_req = r_job and the row is demanded in full.
        assert_eq!(v.delta_q, DVector::from_vec(vec![0, 1]));
        assert_eq!(v.c_req.as_rows(), vec![[1, 0, 0, 0, 0], [3, 1, 1, 1, 1]]);
        assert!(v
            .describe()
            .contains("perception level >= 3: needs 1, has 0"));
    }

    #[test]
    fn wire_round_trip_and_scores() {
        let (job, own) = worked_example();
        assert_eq!(CapabilityMatrix::from_wire(&job.to_wire()).unwrap(), job);
        assert!((score(&job, &job) - 1000.0).abs() < 1e-9);
        // k_job = [6, 0], k_self = [7, 0]: distance 1.
        assert!((score(&own, &job) - 500.0).abs() < 1e-9);
    }
}
