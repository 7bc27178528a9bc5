//! The paper's reference cases (`paper-outcomes.md`) as data: which job goes to which agent,
//! with which neighbours and method, what the paper reports, and the outcome capmesh asserts.
//! `capmesh cases` runs them all through the same decision code as `capmesh match`, and its
//! `--markdown` output is `docs/paper-cases.md`.

use anyhow::{bail, Context, Result};
use capmesh_agent::spec::Scenario;
use capmesh_core::{decide, DecideOptions, Decision, Method, WorkingMode};
use capmesh_protocol::RobotSpec;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// A file of reference cases.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseFile {
    /// The cases, in the order of `paper-outcomes.md`.
    pub cases: Vec<Case>,
}

/// One reference case, for one method.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Case {
    /// Short id, unique in the file.
    pub id: String,
    /// The paper's outcome, in words (the row of `paper-outcomes.md`).
    pub paper: String,
    /// The job id.
    pub job: String,
    /// The agent's id.
    pub agent: String,
    /// The method.
    pub method: Method,
    /// Method 1 with capmesh's chained favor (its own extension; such a case is capmesh's,
    /// not the paper's).
    #[serde(default)]
    pub chain: bool,
    /// The agent's neighbourhood; every other robot when absent.
    pub neighbours: Option<Vec<String>>,
    /// Battery overrides, robot id to percent.
    #[serde(default)]
    pub battery: BTreeMap<String, f64>,
    /// What capmesh decides (asserted by the tests).
    pub expect: Expect,
    /// Whether capmesh's outcome is the paper's; absent when the paper reports nothing for
    /// this method.
    pub agrees: Option<bool>,
    /// Why they differ, or how to read the case.
    #[serde(default)]
    pub note: String,
}

/// The asserted outcome.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expect {
    /// Feasible at all.
    pub feasible: bool,
    /// The working mode when feasible.
    pub mode: Option<WorkingMode>,
    /// The helpers, in the order they join.
    #[serde(default)]
    pub helpers: Vec<String>,
    /// For an assembly, the tower bottom to top.
    #[serde(default)]
    pub stack: Vec<String>,
    /// How many idle neighbours answered, when the paper says.
    #[serde(default)]
    pub responsive: Option<usize>,
    /// How many candidates were scored, when the paper says.
    #[serde(default)]
    pub candidates: Option<usize>,
}

impl Expect {
    /// Checks a decision against the expectation; the error says what differs.
    pub fn check(&self, d: &Decision) -> Result<(), String> {
        let got = outcome(d);
        let same = got.feasible == self.feasible
            && got.mode == self.mode
            && got.helpers == self.helpers
            && got.stack == self.stack
            && self.responsive.is_none_or(|n| n == d.responsive)
            && self.candidates.is_none_or(|n| n == d.candidates.len());
        if same {
            Ok(())
        } else {
            Err(format!(
                "expected {self:?}, got {got:?} with {} responsive and {} candidate(s) (why: {})",
                d.responsive,
                d.candidates.len(),
                d.why
            ))
        }
    }
}

/// Loads a case file.
pub fn load(path: &Path) -> Result<CaseFile> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    toml::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.to_string().trim_end()))
}

/// The robots of a case: the scenario's, with the case's battery overrides applied.
pub fn fleet_for(scenario: &Scenario, case: &Case) -> Result<Vec<RobotSpec>> {
    let mut robots = scenario.robots.clone();
    for (id, pct) in &case.battery {
        let Some(r) = robots.iter_mut().find(|r| &r.id == id) else {
            bail!(
                "case {}: battery override for unknown robot `{id}`",
                case.id
            );
        };
        r.battery_pct = *pct;
    }
    Ok(robots)
}

/// Runs one case through [`decide`].
pub fn run(scenario: &Scenario, case: &Case) -> Result<Decision> {
    let robots = fleet_for(scenario, case)?;
    let job = scenario
        .job(&case.job)
        .with_context(|| format!("case {}: unknown job `{}`", case.id, case.job))?;
    let agent = robots
        .iter()
        .find(|r| r.id == case.agent)
        .with_context(|| format!("case {}: unknown agent `{}`", case.id, case.agent))?;
    let neighbours = crate::select_neighbours(&robots, agent, case.neighbours.as_deref())
        .with_context(|| format!("case {}", case.id))?;
    let options = DecideOptions {
        chain: case.chain,
        ..DecideOptions::default()
    };
    Ok(decide(case.method, agent, &neighbours, job, &options))
}

/// The outcome a decision gives, in the shape of [`Expect`].
pub fn outcome(d: &Decision) -> Expect {
    Expect {
        feasible: d.feasible,
        mode: d.mode,
        helpers: d.helpers.clone(),
        stack: d.stack.clone(),
        responsive: None,
        candidates: None,
    }
}

/// One line of words for a decision.
pub fn summary(d: &Decision) -> String {
    match d.mode {
        None => "infeasible".into(),
        Some(WorkingMode::Solo) => "solo".into(),
        Some(WorkingMode::Assembly) => format!("assembly, tower {}", d.stack.join(" / ")),
        Some(m) => format!("{m} with {}", d.helpers.join(", ")),
    }
}

/// The markdown report: one row per case, the paper's outcome beside capmesh's.
pub fn markdown(scenario_path: &str, cases_path: &str, rows: &[(Case, Decision)]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# The paper's reference cases: the paper's outcome and capmesh's\n"
    );
    let _ = writeln!(
        out,
        "Generated by `capmesh cases --scenario {scenario_path} --cases {cases_path} --markdown`; \
         a test fails when this file is out of date. Each row runs the decision code a robot \
         runs on the mesh (`capmesh match` with the same arguments gives the same answer). \
         Readings of the paper behind these outcomes: `docs/readings.md`.\n"
    );
    let _ = writeln!(
        out,
        "| case | method | agent | job | neighbours | paper | capmesh | agrees | note |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|");
    for (case, d) in rows {
        let neighbours = match &case.neighbours {
            None => "all others".to_string(),
            Some(n) => n.join(", "),
        };
        let battery: Vec<String> = case
            .battery
            .iter()
            .map(|(id, p)| format!("{id} at {p}%"))
            .collect();
        let neighbours = if battery.is_empty() {
            neighbours
        } else {
            format!("{neighbours} ({})", battery.join(", "))
        };
        let mut capmesh = summary(d);
        if let Some(best) = d.candidates.first() {
            let _ = write!(capmesh, " (score {:.1})", best.score);
        }
        let method = if case.chain {
            format!("{} + chain", case.method)
        } else {
            case.method.to_string()
        };
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            case.id,
            method,
            case.agent,
            case.job,
            neighbours,
            case.paper,
            capmesh,
            match case.agrees {
                Some(true) => "yes",
                Some(false) => "**no**",
                None => "n/a",
            },
            case.note.replace('\n', " ")
        );
    }
    out
}
