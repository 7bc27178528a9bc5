//! Checks on values that serde accepts but capmesh cannot use (a level of 0, a count of 0, a
//! battery of 140%, a job level missing from its level structure). Every error names the
//! field it is about, as a path like `components[1].level`, which loaders prefix with where
//! the value sits (`robots[3].`) and the file name.

use crate::model::{Component, Domain, JobSpec, RobotModel, RobotSpec};
use std::collections::BTreeSet;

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

fn check_component(c: &Component, path: &str, is_job: bool) -> Result<(), SpecError> {
    if c.level == 0 {
        return Err(SpecError::new(format!("{path}.level"), "must be >= 1"));
    }
    if c.kind == 0 {
        return Err(SpecError::new(format!("{path}.type"), "must be >= 1"));
    }
    if c.count == 0 {
        return Err(SpecError::new(format!("{path}.count"), "must be >= 1"));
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
        if self.name.trim().is_empty() {
            return Err(SpecError::new("name", "must not be empty"));
        }
        if self.height_units == 0 {
            return Err(SpecError::new("height_units", "must be >= 1"));
        }
        if !(self.speed_units_per_s.is_finite() && self.speed_units_per_s >= 0.0) {
            return Err(SpecError::new(
                "speed_units_per_s",
                "must be a finite number >= 0",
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
            check_component(c, &format!("components[{i}]"), false)?;
        }
        Ok(())
    }
}

impl RobotSpec {
    /// Checks the id, the battery range and the model.
    pub fn validate(&self) -> Result<(), SpecError> {
        if self.id.trim().is_empty() {
            return Err(SpecError::new("id", "must not be empty"));
        }
        if !(0.0..=100.0).contains(&self.battery_pct) {
            return Err(SpecError::new("battery_pct", "must be within 0..=100"));
        }
        self.model.validate()
    }
}

impl JobSpec {
    /// Checks the id, the requirements, and that the level structure is ascending and holds
    /// every level a requirement names (otherwise that requirement would vanish from `C_job`).
    pub fn validate(&self) -> Result<(), SpecError> {
        if self.id.trim().is_empty() {
            return Err(SpecError::new("id", "must not be empty"));
        }
        if self.requirements.is_empty() {
            return Err(SpecError::new("requirements", "a job requires something"));
        }
        for d in Domain::ALL {
            let levels = self.levels.levels(d);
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
            let path = format!("requirements[{i}]");
            check_component(c, &path, true)?;
            if !self.levels.levels(c.domain).contains(&c.level) {
                return Err(SpecError::new(
                    format!("{path}.level"),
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
            if !(task.table_height_units.is_finite() && task.table_height_units >= 0.0) {
                return Err(SpecError::new(
                    "task.table_height_units",
                    "must be a finite height, 0 or more",
                ));
            }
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
