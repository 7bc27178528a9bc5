//! Loading robots, fleets and jobs from TOML files. The parsing and validation are the
//! core's ([`capmesh_core::spec`], re-exported here); this module reads the files, so a
//! read error names the file just as a parse error names the file and the field.

pub use capmesh_core::spec::*;
use capmesh_protocol::RobotSpec;
use std::path::Path;

fn read(path: &Path) -> Result<String, LoadError> {
    std::fs::read_to_string(path).map_err(|cause| LoadError::Read {
        path: path.to_path_buf(),
        cause,
    })
}

/// Loads and validates a scenario file.
pub fn load_scenario(path: &Path) -> Result<Scenario, LoadError> {
    parse_scenario(path, &read(path)?)
}

/// Loads and validates a robot file (one [`RobotSpec`]).
pub fn load_robot(path: &Path) -> Result<RobotSpec, LoadError> {
    parse_robot(path, &read(path)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_file_is_named() {
        let e = load_robot(Path::new("/nonexistent/robot.toml")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("/nonexistent/robot.toml: cannot read"),
            "{e}"
        );
    }
}
