//! Helpers shared by capstep's integration tests.

use std::path::PathBuf;

use capstep_launch::scenario::Scenario;
use capstep_msg::types::SimTruth;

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

/// Checks that the ground truth of a paper-push run (`launch/scenarios/paper-push.toml`) carries
/// its three pushes in order, each starting after the file's `start_s` (within a step) and, as
/// its phase trigger asks, while a foot is up: one sole carries load, the other less than a tenth
/// of the weight `weight_n`.
pub fn assert_paper_pushes<'a>(truth: impl IntoIterator<Item = &'a SimTruth>, weight_n: f64) {
    let truth: Vec<&SimTruth> = truth.into_iter().collect();
    let starts: Vec<&SimTruth> = truth
        .windows(2)
        .filter(|w| w[0].push_force[0] == 0.0 && w[1].push_force[0] < 0.0)
        .map(|w| w[1])
        .collect();
    assert_eq!(starts.len(), 3, "push starts");
    for (m, (after, force)) in starts
        .iter()
        .zip([(4.6, -132.5), (10.2, -127.0), (15.8, -148.5)])
    {
        assert!(m.time > after && m.time < after + 1.0, "push at {}", m.time);
        assert!((m.push_force[0] - force).abs() < 1e-9, "{:?}", m.push_force);
        let loaded = [m.sole_force[2], m.sole_force[5]].map(|f| f > 0.1 * weight_n);
        assert_ne!(
            loaded[0], loaded[1],
            "one foot up at {}: {:?}",
            m.time, m.sole_force
        );
    }
}
