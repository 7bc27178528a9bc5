//! Robots, fleets and jobs parsed from TOML text, with errors that name the file and the
//! field. A *scenario* holds robot models (rows of Tables II/III), the robots built from
//! them and the jobs; a *robot* file holds one [`RobotSpec`] (what `capmesh-agent` runs).
//! Reading the files is the agent's (`capmesh_agent::spec::load_scenario`, `load_robot`):
//! this module only parses and validates what it is given.

use capmesh_protocol::validate::{unique_ids, SpecError};
use capmesh_protocol::{JobSpec, RobotModel, RobotSpec};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// A fleet and its jobs.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Scenario name.
    pub name: String,
    /// Robots, in file order.
    pub robots: Vec<RobotSpec>,
    /// Jobs, in file order.
    pub jobs: Vec<JobSpec>,
    /// Which robot receives which job when the scenario is simulated, in order.
    pub injections: Vec<Injection>,
    /// The runs `capmesh experiment efficiency` compares (Fig. 16): each a job given to an
    /// agent and asked to work in one mode.
    pub efficiency: Vec<Injection>,
}

/// One job given to one robot in a simulation.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Injection {
    /// The job's id.
    pub job: String,
    /// The robot that receives it (the agent).
    pub agent: String,
    /// The method it matches with.
    pub method: capmesh_protocol::Method,
    /// Method 1 with capmesh's chained favor (its own extension, off by default: see
    /// [`crate::passive`]).
    #[serde(default)]
    pub chain: bool,
    /// Work only in this mode (experiments); absent: Fig. 3 decides.
    #[serde(default)]
    pub mode: Option<capmesh_protocol::WorkingMode>,
}

/// Why a file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read.
    #[error("{path}: cannot read: {cause}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// Not TOML, or a field is missing or of the wrong kind. The message names the field
    /// (its path in the document) and the parser's message points at the line.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        message: String,
    },
    /// A value is out of range or inconsistent.
    #[error("{path}: {error}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field and the problem.
        error: SpecError,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioFile {
    name: String,
    #[serde(default)]
    #[allow(dead_code)] // documentation for people reading the file
    description: String,
    models: Vec<RobotModel>,
    robots: Vec<RobotEntry>,
    #[serde(default)]
    jobs: Vec<JobSpec>,
    #[serde(default)]
    injections: Vec<Injection>,
    #[serde(default)]
    efficiency: Vec<Injection>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotEntry {
    id: String,
    model: String,
    #[serde(default = "full_battery")]
    battery_pct: f64,
}

fn full_battery() -> f64 {
    100.0
}

/// The most characters of one line of a parse error: the parser quotes the offending line,
/// which in a hostile file can be megabytes long.
pub const EXCERPT_CHARS: usize = 120;

/// The parser's message with every line cut to [`EXCERPT_CHARS`]: a quoted source line is
/// cut around the parser's caret (`^`), so the excerpt still shows what is wrong there.
fn excerpt(message: &str) -> String {
    let caret = message
        .lines()
        .filter(|l| l.trim_start().starts_with('|'))
        .find_map(|l| l.find('^'));
    message
        .lines()
        .map(|line| shorten(line, caret))
        .collect::<Vec<_>>()
        .join("\n")
}

fn shorten(line: &str, caret: Option<usize>) -> String {
    if line.chars().count() <= EXCERPT_CHARS {
        return line.to_string();
    }
    // Keep the gutter (`12 | `), then a window of the rest around the caret's column.
    let gutter = line.find("| ").map_or(0, |i| i + 2).min(EXCERPT_CHARS / 4);
    let half = (EXCERPT_CHARS - gutter) / 2;
    let from = caret.map_or(gutter, |c| c.saturating_sub(half).max(gutter));
    let head: String = line.chars().take(gutter).collect();
    let window: String = line
        .chars()
        .skip(from)
        .take(EXCERPT_CHARS - gutter)
        .collect();
    let before = if from > gutter { "…" } else { "" };
    format!("{head}{before}{window}…")
}

/// Deserializes TOML, naming the field an error is about (`models[0].components[2].level`)
/// before the parser's own message, which points at the line (cut to an excerpt).
fn parse<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T, LoadError> {
    serde_path_to_error::deserialize(toml::Deserializer::new(text)).map_err(|e| {
        let field = shorten(&e.path().to_string(), None);
        let message = excerpt(e.into_inner().to_string().trim_end());
        LoadError::Parse {
            path: path.to_path_buf(),
            message: if field.is_empty() || field == "." {
                message
            } else {
                format!("{field}: {message}")
            },
        }
    })
}

/// Parses and validates scenario text; `path` only labels errors.
pub fn parse_scenario(path: &Path, text: &str) -> Result<Scenario, LoadError> {
    let file: ScenarioFile = parse(path, text)?;
    let invalid = |error: SpecError| LoadError::Invalid {
        path: path.to_path_buf(),
        error,
    };
    unique_ids("models", file.models.iter().map(|m| m.name.as_str())).map_err(|e| {
        invalid(SpecError {
            field: e.field.replace(".id", ".name"),
            ..e
        })
    })?;
    for (i, m) in file.models.iter().enumerate() {
        m.validate()
            .map_err(|e| invalid(e.within(&format!("models[{i}]"))))?;
    }
    unique_ids("robots", file.robots.iter().map(|r| r.id.as_str())).map_err(invalid)?;
    let mut robots = Vec::with_capacity(file.robots.len());
    for (i, entry) in file.robots.iter().enumerate() {
        let model = file
            .models
            .iter()
            .find(|m| m.name == entry.model)
            .ok_or_else(|| {
                invalid(SpecError::new(
                    format!("robots[{i}].model"),
                    format!("unknown model `{}`", entry.model),
                ))
            })?;
        let robot = RobotSpec {
            id: entry.id.clone(),
            battery_pct: entry.battery_pct,
            model: model.clone(),
        };
        robot
            .validate()
            .map_err(|e| invalid(e.within(&format!("robots[{i}]"))))?;
        robots.push(robot);
    }
    unique_ids("jobs", file.jobs.iter().map(|j| j.id.as_str())).map_err(invalid)?;
    for (i, j) in file.jobs.iter().enumerate() {
        j.validate()
            .map_err(|e| invalid(e.within(&format!("jobs[{i}]"))))?;
    }
    for (what, list) in [
        ("injections", &file.injections),
        ("efficiency", &file.efficiency),
    ] {
        for (i, inj) in list.iter().enumerate() {
            if !file.jobs.iter().any(|j| j.id == inj.job) {
                return Err(invalid(SpecError::new(
                    format!("{what}[{i}].job"),
                    format!("unknown job `{}`", inj.job),
                )));
            }
            if !robots.iter().any(|r| r.id == inj.agent) {
                return Err(invalid(SpecError::new(
                    format!("{what}[{i}].agent"),
                    format!("unknown robot `{}`", inj.agent),
                )));
            }
        }
    }
    Ok(Scenario {
        name: file.name,
        robots,
        jobs: file.jobs,
        injections: file.injections,
        efficiency: file.efficiency,
    })
}

/// Parses and validates a robot file's text (one [`RobotSpec`]); `path` only labels errors.
pub fn parse_robot(path: &Path, text: &str) -> Result<RobotSpec, LoadError> {
    let robot: RobotSpec = parse(path, text)?;
    robot.validate().map_err(|error| LoadError::Invalid {
        path: path.to_path_buf(),
        error,
    })?;
    Ok(robot)
}

impl Scenario {
    /// The robot with this id.
    pub fn robot(&self, id: &str) -> Option<&RobotSpec> {
        self.robots.iter().find(|r| r.id == id)
    }

    /// The job with this id.
    pub fn job(&self, id: &str) -> Option<&JobSpec> {
        self.jobs.iter().find(|j| j.id == id)
    }

    /// The job with this id, or a message for people naming the scenario file (`origin`)
    /// and the jobs it has.
    pub fn require_job(&self, id: &str, origin: &Path) -> Result<&JobSpec, String> {
        self.job(id).ok_or_else(|| {
            let ids: Vec<&str> = self.jobs.iter().map(|j| j.id.as_str()).collect();
            format!(
                "no job `{id}` in {} (jobs: {})",
                origin.display(),
                ids.join(", ")
            )
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn workspace(rel: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
    }

    fn load_scenario(path: &Path) -> Result<Scenario, LoadError> {
        parse_scenario(path, &std::fs::read_to_string(path).unwrap())
    }

    fn load_robot(path: &Path) -> Result<RobotSpec, LoadError> {
        parse_robot(path, &std::fs::read_to_string(path).unwrap())
    }

    /// The paper's scenario, for the unit tests of every module.
    pub(crate) fn paper_scenario() -> Scenario {
        load_scenario(&workspace("orchestrator/scenarios/paper.toml")).unwrap()
    }

    #[test]
    fn paper_scenario_loads_with_its_ids() {
        let s = load_scenario(&workspace("orchestrator/scenarios/paper.toml")).unwrap();
        let ids: Vec<&str> = s.robots.iter().map(|r| r.id.as_str()).collect();
        assert_eq!(
            ids,
            ["B1", "B2", "L1", "M1", "M2", "M3", "S1", "S2", "O1", "O2", "O3", "O4"]
        );
        let jobs: Vec<&str> = s.jobs.iter().map(|j| j.id.as_str()).collect();
        assert_eq!(
            jobs,
            ["job1", "job2", "job3a", "job3b", "job3c", "job4", "job5"]
        );
        assert!(!s.robot("B1").unwrap().is_assemblable());
        assert_eq!(s.robot("L1").unwrap().model.ports, 3);
    }

    #[test]
    fn robot_files_match_the_scenario_robots() {
        // deploy/robots/ holds one file per robot of the paper's fleet, each equal to it.
        let s = load_scenario(&workspace("orchestrator/scenarios/paper.toml")).unwrap();
        for r in &s.robots {
            let path = workspace(&format!("deploy/robots/{}.toml", r.id));
            let robot = load_robot(&path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(&robot, r, "{}", path.display());
        }
        let files = std::fs::read_dir(workspace("deploy/robots"))
            .unwrap()
            .count();
        assert_eq!(
            files,
            s.robots.len(),
            "deploy/robots/ has a file of no paper robot"
        );
    }

    #[test]
    fn robot_file_errors_name_the_field() {
        let path = Path::new("robot.toml");
        let text = std::fs::read_to_string(workspace("deploy/robots/M1.toml")).unwrap();
        let err = |t: &str| {
            let robot: Result<RobotSpec, _> = parse(path, t);
            match robot {
                Err(e) => e.to_string(),
                Ok(r) => match r.validate() {
                    Err(e) => format!("{}: {e}", path.display()),
                    Ok(()) => panic!("accepted: {t}"),
                },
            }
        };
        let e = err(&text.replace("battery_pct = 100.0", "battery_pct = 140.0"));
        assert_eq!(e, "robot.toml: battery_pct: must be within 0..=100");
        let e = err(&text.replace("ports = 2\n", "ports = 2\nwheels = 4\n"));
        assert!(e.contains("unknown field `wheels`"), "{e}");
        let e = err(&text.replace(
            "position = [1, 3, 1] },\n  { domain = \"manipulation\"",
            "position = [1, 0, 1] },\n  { domain = \"manipulation\"",
        ));
        assert!(e.contains("components[0].position"), "{e}");
    }

    /// Absurd numbers that TOML accepts are refused, naming the field (each once tried:
    /// a requirement count of 2^32 - 1 made Method 2 allocate 51 GB; a robot of that height
    /// lifted its partner's gripper to y = 2).
    #[test]
    fn numbers_out_of_bounds_are_refused_naming_the_field() {
        let text = std::fs::read_to_string(workspace("orchestrator/scenarios/paper.toml")).unwrap();
        let err = |from: &str, to: &str| {
            assert!(text.contains(from), "{from}");
            parse_scenario(Path::new("p.toml"), &text.replacen(from, to, 1))
                .unwrap_err()
                .to_string()
        };
        let e = err("height_units = 5", "height_units = 4294967295");
        assert!(e.contains(".height_units: must be at most 1024"), "{e}");
        let e = err("count = 2", "count = 4294967295");
        assert!(e.contains(".count: must be at most 64"), "{e}");
        let e = err("ports = 3", "ports = 4000000000");
        assert!(e.contains(".ports: must be at most 16"), "{e}");
        let job = r#"
            name = "t"
            models = []
            robots = []
            [[jobs]]
            id = "j"
            requirements = [{ domain = "manipulation", level = 1, type = 1, count = 4294967295, position = [1, 1, 1] }]
        "#;
        let e = parse_scenario(Path::new("t.toml"), job)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "t.toml: jobs[0].requirements[0].count: must be at most 64 (is 4294967295)"
        );
    }

    /// A 10 MB line quoted by the parser becomes an excerpt: the error stays short and still
    /// shows the line, the column and what is wrong there.
    #[test]
    fn parse_errors_quote_a_short_excerpt() {
        let long = format!("name = \"{}\" oops", "x".repeat(10_000_000));
        let e = parse_scenario(Path::new("t.toml"), &long)
            .unwrap_err()
            .to_string();
        assert!(e.len() < 1_000, "{} bytes: {}", e.len(), &e[..200]);
        assert!(e.contains("line 1"), "{e}");
        assert!(e.contains("oops"), "{e}");
    }

    #[test]
    fn job_levels_must_hold_every_requirement() {
        let text = r#"
            name = "t"
            models = []
            robots = []
            [[jobs]]
            id = "j"
            levels = { perception = [1, 2] }
            requirements = [{ domain = "perception", level = 3, type = 3, position = [1, 1, 1] }]
        "#;
        let e = parse_scenario(Path::new("t.toml"), text)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "t.toml: jobs[0].requirements[0].level: level 3 is not in levels.perception"
        );
        let dup = text.replace(
            "[[jobs]]",
            "[[jobs]]\nid = \"j\"\nrequirements = []\n[[jobs]]",
        );
        let e = parse_scenario(Path::new("t.toml"), &dup)
            .unwrap_err()
            .to_string();
        assert!(e.contains("jobs[1].id: duplicate id `j`"), "{e}");
    }
}
