//! Checks on values that serde accepts but capmesh cannot use (a level of 0, a count of 0, a
//! battery of 140%, a job level missing from its level structure, a robot four billion units
//! tall). Every error names the field it is about, as a path like `components[1].level`,
//! which loaders prefix with where the value sits (`robots[3].`) and the file name.
//!
//! # Bounds
//! Every number is bounded to what a robot or a job can physically be (the `MAX_*` constants
//! below), far beyond the paper's fleet (levels and types 1-3, counts 1-2, heights 1-9) yet
//! small enough that no sum the decision code forms (counts pooled over a neighbourhood,
//! heights stacked in a tower, a component's height in a tower) comes near `u32::MAX`, and
//! that expanding counts into one entry per physical component stays small. The same checks
//! run on files at load and on robots and jobs that arrive in messages, so a forged message
//! is refused like a bad file.

use crate::messages::to_world::LaySite;
use crate::model::{Component, Domain, JobSpec, RobotModel, RobotSpec};
use std::collections::BTreeSet;

/// The highest strength level (Method 1) and connector level a component or robot may have.
pub const MAX_LEVEL: u32 = 16;
/// The highest type id (Method 2) of a component or connector.
pub const MAX_TYPE: u32 = 1024;
/// The most identical components one entry may stand for (`count`).
pub const MAX_COUNT: u32 = 64;
/// The most component entries of one robot, and requirements of one job.
pub const MAX_COMPONENTS: usize = 64;
/// The highest plane of a position on any axis, in units.
pub const MAX_PLANE_UNITS: u32 = 1024;
/// The tallest robot, in units.
pub const MAX_HEIGHT_UNITS: u32 = 1024;
/// The most assembly ports of a robot.
pub const MAX_PORTS: u32 = 16;
/// The most connector types of a robot.
pub const MAX_CONNECTOR_TYPES: usize = 16;
/// The most levels of one domain in a job's level structure.
pub const MAX_LEVELS_PER_DOMAIN: usize = MAX_LEVEL as usize;
/// The fastest robot on flat floor, in units per second.
pub const MAX_SPEED_UNITS_PER_S: f64 = 100.0;
/// The longest id or name, in bytes.
pub const MAX_ID_BYTES: usize = 64;

/// `value <= max`, or an error about the field `field()` names (built only on failure: robots
/// arriving in messages are checked on every round).
fn at_most<F: Into<String>>(
    field: impl FnOnce() -> F,
    value: u64,
    max: u64,
) -> Result<(), SpecError> {
    if value > max {
        return Err(SpecError::new(
            field(),
            format!("must be at most {max} (is {value})"),
        ));
    }
    Ok(())
}

fn check_id(field: &str, id: &str) -> Result<(), SpecError> {
    if id.trim().is_empty() {
        return Err(SpecError::new(field, "must not be empty"));
    }
    if id.len() > MAX_ID_BYTES {
        return Err(SpecError::new(
            field,
            format!("must be at most {MAX_ID_BYTES} bytes (is {})", id.len()),
        ));
    }
    Ok(())
}

/// A value that is out of range or inconsistent, with the path of the field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {problem}")]
pub struct SpecError {
    /// Path of the offending field, e.g. `components[2].level`.
    pub field: String,
    /// What is wrong with it.
    pub problem: String,
}

impl SpecError {
    /// An error about `field`.
    pub fn new(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            problem: problem.into(),
        }
    }

    /// The same error, one level deeper in a document (`prefix.field`).
    pub fn within(self, prefix: &str) -> Self {
        let field = if self.field.is_empty() {
            prefix.to_string()
        } else {
            format!("{prefix}.{}", self.field)
        };
        Self { field, ..self }
    }
}

/// `list[index]` as a field path, formatted only when an error names it.
struct Entry<'a>(&'a str, usize);

impl std::fmt::Display for Entry<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}[{}]", self.0, self.1)
    }
}

/// Checks `list[index]` (`components` of a robot, `requirements` of a job). Field names are
/// built only for an error.
fn check_component(c: &Component, list: &str, index: usize, is_job: bool) -> Result<(), SpecError> {
    let path = Entry(list, index);
    if c.level == 0 {
        return Err(SpecError::new(format!("{path}.level"), "must be >= 1"));
    }
    if c.kind == 0 {
        return Err(SpecError::new(format!("{path}.type"), "must be >= 1"));
    }
    if c.count == 0 {
        return Err(SpecError::new(format!("{path}.count"), "must be >= 1"));
    }
    at_most(|| format!("{path}.level"), c.level.into(), MAX_LEVEL.into())?;
    at_most(|| format!("{path}.type"), c.kind.into(), MAX_TYPE.into())?;
    at_most(|| format!("{path}.count"), c.count.into(), MAX_COUNT.into())?;
    for p in c.position {
        at_most(
            || format!("{path}.position"),
            p.into(),
            MAX_PLANE_UNITS.into(),
        )?;
    }
    if c.position.contains(&0) {
        let what = if is_job {
            "planes start at 1 (use 1 for \"no constraint\")"
        } else {
            "planes start at 1 (0 means \"no component\")"
        };
        return Err(SpecError::new(format!("{path}.position"), what));
    }
    Ok(())
}

impl RobotModel {
    /// Checks ranges: height >= 1, levels/types >= 1, positions >= 1, collaborability given
    /// for an assemblable model.
    pub fn validate(&self) -> Result<(), SpecError> {
        check_id("name", &self.name)?;
        if self.height_units == 0 {
            return Err(SpecError::new("height_units", "must be >= 1"));
        }
        at_most(
            || "height_units",
            self.height_units.into(),
            MAX_HEIGHT_UNITS.into(),
        )?;
        at_most(|| "ports", self.ports.into(), MAX_PORTS.into())?;
        at_most(
            || "collaborability_level",
            self.collaborability_level.into(),
            MAX_LEVEL.into(),
        )?;
        at_most(
            || "collaborability_types",
            self.collaborability_types.len() as u64,
            MAX_CONNECTOR_TYPES as u64,
        )?;
        if let Some(&t) = self.collaborability_types.iter().find(|&&t| t > MAX_TYPE) {
            at_most(|| "collaborability_types", t.into(), MAX_TYPE.into())?;
        }
        at_most(
            || "components",
            self.components.len() as u64,
            MAX_COMPONENTS as u64,
        )?;
        if !(self.speed_units_per_s.is_finite()
            && (0.0..=MAX_SPEED_UNITS_PER_S).contains(&self.speed_units_per_s))
        {
            return Err(SpecError::new(
                "speed_units_per_s",
                format!("must be a finite number within 0..={MAX_SPEED_UNITS_PER_S}"),
            ));
        }
        if self.ports > 0 && self.collaborability_level == 0 {
            return Err(SpecError::new(
                "collaborability_level",
                "an assemblable robot needs a level >= 1",
            ));
        }
        if self.collaborability_types.contains(&0) {
            return Err(SpecError::new("collaborability_types", "types start at 1"));
        }
        for (i, c) in self.components.iter().enumerate() {
            check_component(c, "components", i, false)?;
        }
        Ok(())
    }
}

impl RobotSpec {
    /// Checks the id, the battery range and the model.
    pub fn validate(&self) -> Result<(), SpecError> {
        check_id("id", &self.id)?;
        if !(0.0..=100.0).contains(&self.battery_pct) {
            return Err(SpecError::new("battery_pct", "must be within 0..=100"));
        }
        self.model.validate()
    }
}

impl crate::messages::to_robot::WhatBecameOf {
    /// Checks the job's id (as a job's own id is checked): a question about an empty or
    /// oversized id is answered with a refusal, never looked up.
    pub fn validate(&self) -> Result<(), SpecError> {
        check_id("job", &self.job)
    }
}

impl JobSpec {
    /// Checks the id, the requirements, and that the level structure is ascending and holds
    /// every level a requirement names (otherwise that requirement would vanish from `C_job`).
    pub fn validate(&self) -> Result<(), SpecError> {
        check_id("id", &self.id)?;
        if self.requirements.is_empty() {
            return Err(SpecError::new("requirements", "a job requires something"));
        }
        at_most(
            || "requirements",
            self.requirements.len() as u64,
            MAX_COMPONENTS as u64,
        )?;
        for d in Domain::ALL {
            let levels = self.levels.levels(d);
            at_most(
                || format!("levels.{d}"),
                levels.len() as u64,
                MAX_LEVELS_PER_DOMAIN as u64,
            )?;
            if let Some(&l) = levels.iter().find(|&&l| l > MAX_LEVEL) {
                at_most(|| format!("levels.{d}"), l.into(), MAX_LEVEL.into())?;
            }
            if levels.contains(&0) {
                return Err(SpecError::new(format!("levels.{d}"), "levels start at 1"));
            }
            if levels.windows(2).any(|w| w[0] >= w[1]) {
                return Err(SpecError::new(
                    format!("levels.{d}"),
                    "levels must be strictly ascending",
                ));
            }
        }
        for (i, c) in self.requirements.iter().enumerate() {
            check_component(c, "requirements", i, true)?;
            if !self.levels.levels(c.domain).contains(&c.level) {
                return Err(SpecError::new(
                    format!("requirements[{i}].level"),
                    format!("level {} is not in levels.{}", c.level, c.domain),
                ));
            }
        }
        if let Some(task) = &self.task {
            if task.boxes == 0 {
                return Err(SpecError::new(
                    "task.boxes",
                    "a task moves at least one box",
                ));
            }
            if task.boxes > MAX_TASK_BOXES {
                return Err(SpecError::new(
                    "task.boxes",
                    format!("at most {MAX_TASK_BOXES} boxes per task"),
                ));
            }
            if task.hot_boxes > task.boxes {
                return Err(SpecError::new(
                    "task.hot_boxes",
                    format!(
                        "more hot boxes ({}) than boxes ({})",
                        task.hot_boxes, task.boxes
                    ),
                ));
            }
            if !(task.table_height_units.is_finite()
                && (0.0..=f64::from(MAX_HEIGHT_UNITS)).contains(&task.table_height_units))
            {
                return Err(SpecError::new(
                    "task.table_height_units",
                    format!("must be a finite height within 0..={MAX_HEIGHT_UNITS}"),
                ));
            }
        }
        Ok(())
    }
}

impl LaySite {
    /// Checks the job (as a job offer's is checked) and that it has a task to lay out, and
    /// the robot it stands near.
    pub fn validate(&self) -> Result<(), SpecError> {
        self.job.validate().map_err(|e| e.within("job"))?;
        if self.job.task.is_none() {
            return Err(SpecError::new(
                "job.task",
                "a site is laid out for a job with a task (boxes, table height)",
            ));
        }
        if let Some(near) = &self.near {
            check_id("near", near)?;
        }
        Ok(())
    }
}

/// The most boxes one task may move (the job's site travels in one message).
pub const MAX_TASK_BOXES: u32 = 64;

/// Fails on the first id that appears twice, naming `what[index].id`.
pub fn unique_ids<'a>(what: &str, ids: impl IntoIterator<Item = &'a str>) -> Result<(), SpecError> {
    let mut seen = BTreeSet::new();
    for (i, id) in ids.into_iter().enumerate() {
        if !seen.insert(id) {
            return Err(SpecError::new(
                format!("{what}[{i}].id"),
                format!("duplicate id `{id}`"),
            ));
        }
    }
    Ok(())
}
