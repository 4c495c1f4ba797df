//! Helpers shared by capstep's integration tests.

use std::path::PathBuf;

use capstep_launch::scenario::Scenario;

/// Path of a shipped scenario file, `launch/scenarios/NAME`.
pub fn scenario_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("launch")
        .join("scenarios")
        .join(name)
}

/// Loads a shipped scenario file, panicking with the loader's message if it is invalid.
pub fn load_scenario(name: &str) -> Scenario {
    match Scenario::load(&scenario_path(name)) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}
