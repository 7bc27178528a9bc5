//! The working-mode decision (Fig. 3) and its outcome, shared by both methods: the
//! candidates a method scored and the one it chose. The methods fill it in
//! ([`crate::passive`], [`crate::active`]); [`crate::exchange`] runs them.

use crate::{Method, WorkingMode};
use capmesh_protocol::{JobSpec, RobotSpec};
use serde::Serialize;
use std::collections::BTreeMap;

/// One possible team the agent scored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Candidate {
    /// The mode this team would work in.
    pub mode: WorkingMode,
    /// The helpers, in the order they join (for an assembly: bottom to top).
    pub helpers: Vec<String>,
    /// For an assembly, the whole tower bottom to top, agent included; else empty.
    pub stack: Vec<String>,
    /// `θ` (eq. 17) or `θ-hat` (eq. 20).
    pub score: f64,
}

impl Candidate {
    /// The key in [`Decision::scores`]: the helper's id, or the tower joined by `+`.
    pub fn label(&self) -> String {
        if self.stack.is_empty() {
            self.helpers.join("+")
        } else {
            self.stack.join("+")
        }
    }

    /// Best first: higher score, then fewer members, then ids.
    pub(crate) fn rank(a: &Candidate, b: &Candidate) -> std::cmp::Ordering {
        b.score
            .total_cmp(&a.score)
            .then(a.helpers.len().cmp(&b.helpers.len()))
            .then_with(|| a.label().cmp(&b.label()))
    }
}

/// The agent's decision for one job.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Decision {
    /// Which method decided.
    pub method: Method,
    /// The job.
    pub job: String,
    /// The robot that received the job.
    pub agent: String,
    /// A team (possibly the agent alone) can do the job.
    pub feasible: bool,
    /// The chosen working mode, if feasible.
    pub mode: Option<WorkingMode>,
    /// The chosen helpers, in the order they join.
    pub helpers: Vec<String>,
    /// For an assembly, the tower bottom to top, agent included.
    pub stack: Vec<String>,
    /// Every scored candidate's score, by [`Candidate::label`].
    pub scores: BTreeMap<String, f64>,
    /// Every scored candidate, best first.
    pub candidates: Vec<Candidate>,
    /// `C_req` as `[s, q, x, y, z]` rows (Method 1 only).
    pub c_req: Option<Vec<[i64; 5]>>,
    /// Why the job cannot be done, naming what is missing (when infeasible).
    pub reason: Option<String>,
    /// One line on how the decision was reached.
    pub why: String,
    /// Idle neighbours that answered (grants for Method 1, replies for Method 2).
    pub responsive: usize,
    /// Teams whose capability was checked (Method 2's search effort; 0 for Method 1).
    pub teams_checked: usize,
}

impl Decision {
    /// A decision not taken yet: infeasible, no helpers.
    pub fn new(method: Method, job: &JobSpec, agent: &RobotSpec) -> Self {
        Self {
            method,
            job: job.id.clone(),
            agent: agent.id.clone(),
            feasible: false,
            mode: None,
            helpers: Vec::new(),
            stack: Vec::new(),
            scores: BTreeMap::new(),
            candidates: Vec::new(),
            c_req: None,
            reason: None,
            why: String::new(),
            responsive: 0,
            teams_checked: 0,
        }
    }

    /// Records the candidates (sorted best first) and takes the best, if any.
    pub(crate) fn choose(&mut self, mut candidates: Vec<Candidate>) -> bool {
        candidates.sort_by(Candidate::rank);
        self.scores = candidates.iter().map(|c| (c.label(), c.score)).collect();
        if let Some(best) = candidates.first() {
            self.feasible = true;
            self.mode = Some(best.mode);
            self.helpers = best.helpers.clone();
            self.stack = best.stack.clone();
        }
        self.candidates = candidates;
        self.feasible
    }

    /// Keeps only the candidates of `mode`: the experiments that compare working modes
    /// (Fig. 16) ask an agent to work in one. `Solo` drops every helper and is feasible
    /// when the agent can do the job alone (`agent_can_solo`). The scores stay those of the
    /// method; only the choice among them is narrowed.
    pub fn restrict_to(&mut self, mode: WorkingMode, agent_can_solo: bool) {
        let before = self.candidates.len();
        let kept: Vec<Candidate> = std::mem::take(&mut self.candidates)
            .into_iter()
            .filter(|c| c.mode == mode)
            .collect();
        self.feasible = false;
        self.mode = None;
        self.helpers.clear();
        self.stack.clear();
        self.reason = None;
        if mode == WorkingMode::Solo {
            self.scores.clear();
            if agent_can_solo {
                self.solo(format!(
                    "solo, as the offer asks: {} can do {} alone",
                    self.agent, self.job
                ));
            } else {
                self.infeasible(format!(
                    "the offer asks for solo, but {} cannot do {} alone",
                    self.agent, self.job
                ));
            }
            return;
        }
        if self.choose(kept) {
            self.why = format!(
                "{mode}, as the offer asks: θ = {:.1}, the best of {} {mode} candidate(s) ({} in all)",
                self.candidates[0].score,
                self.candidates.len(),
                before
            );
        } else {
            self.infeasible(format!(
                "the offer asks for {mode}, and none of the {before} candidate team(s) for {} works in it",
                self.job
            ));
        }
    }

    pub(crate) fn solo(&mut self, why: String) {
        self.feasible = true;
        self.mode = Some(WorkingMode::Solo);
        self.why = why;
    }

    pub(crate) fn infeasible(&mut self, reason: String) {
        self.feasible = false;
        self.mode = None;
        self.why = reason.clone();
        self.reason = Some(reason);
    }
}

/// Knobs of the decision, the same on the mesh and offline.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecideOptions {
    /// Largest team Method 2's assembly search builds, agent included.
    pub max_team_size: usize,
    /// Method 2's pruning: neighbours with identical hardware are one choice (the lowest id
    /// is taken), and per-team and per-layer reach and count bounds skip teams that cannot be
    /// solutions (see [`crate::active`]). The same decision either way; off only to measure
    /// the plain subset search.
    pub collapse_equivalent: bool,
    /// Method 1 with capmesh's chained favor (its own extension, off by default; see
    /// [`crate::passive`]). On the mesh a job offer's `chain` turns it on as well.
    pub chain: bool,
}

impl Default for DecideOptions {
    fn default() -> Self {
        Self {
            max_team_size: 6,
            collapse_equivalent: true,
            chain: false,
        }
    }
}
