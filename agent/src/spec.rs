//! Loading robots, fleets and jobs from TOML files, with errors that name the file and the
//! field. A *scenario* file holds robot models (rows of Tables II/III), the robots built from
//! them and the jobs; a *robot* file holds one [`RobotSpec`] (what `capmesh-agent` runs).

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
}

/// Why a file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read.
    #[error("{path}: cannot read: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not TOML, or a field is missing or of the wrong kind. The message (from the TOML
    /// parser) names the field and the line.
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

fn read(path: &Path) -> Result<String, LoadError> {
    std::fs::read_to_string(path).map_err(|source| LoadError::Read {
        path: path.to_path_buf(),
        source,
    })
}

fn parse<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T, LoadError> {
    toml::from_str(text).map_err(|e| LoadError::Parse {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })
}

/// Loads and validates a scenario file.
pub fn load_scenario(path: &Path) -> Result<Scenario, LoadError> {
    parse_scenario(path, &read(path)?)
}

/// Parses and validates scenario text; `path` only labels errors.
pub fn parse_scenario(path: &Path, text: &str) -> Result<Scenario, LoadError> {
    let file: ScenarioFile = parse(path, text)?;
    let invalid = |error: SpecError| LoadError::Invalid {
        path: path.to_path_buf(),
        error,
    };
    unique_ids("models", file.models.iter().map(|m| m.name.as_str()))
        .map_err(|e| invalid(SpecError { field: e.field.replace(".id", ".name"), ..e }))?;
    for (i, m) in file.models.iter().enumerate() {
        m.validate().map_err(|e| invalid(e.within(&format!("models[{i}]"))))?;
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
        j.validate().map_err(|e| invalid(e.within(&format!("jobs[{i}]"))))?;
    }
    Ok(Scenario {
        name: file.name,
        robots,
        jobs: file.jobs,
    })
}

/// Loads and validates a robot file (one [`RobotSpec`]).
pub fn load_robot(path: &Path) -> Result<RobotSpec, LoadError> {
    let robot: RobotSpec = parse(path, &read(path)?)?;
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
}
