//! Helpers shared by capstep's integration tests.

use std::path::PathBuf;

use capstep_launch::runs::scenario::Scenario;
use capstep_msg::types::SimTruth;
use capstep_sim::scenario::{Phase, Push};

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

/// Checks that the ground truth of a run carries the scenario's `pushes` in order, each starting
/// at or after its `start_s` (within a step: a phase-triggered push waits for its phase) with its
/// force, and one that waits for a single-support phase as that phase holds: within its first
/// 50 ms (a landing's chatter about the simulator's 10 % threshold can start it a few
/// milliseconds early), only the support sole carries more than a tenth of the weight `weight_n`.
pub fn assert_pushes_as_scheduled<'a>(
    truth: impl IntoIterator<Item = &'a SimTruth>,
    pushes: &[Push],
    weight_n: f64,
) {
    let truth: Vec<&SimTruth> = truth.into_iter().collect();
    let starts: Vec<&SimTruth> = truth
        .windows(2)
        .filter(|w| w[0].push_force == [0.0; 3] && w[1].push_force != [0.0; 3])
        .map(|w| w[1])
        .collect();
    assert_eq!(starts.len(), pushes.len(), "push starts");
    for (m, p) in starts.iter().zip(pushes) {
        assert!(
            m.time >= p.start_s && m.time < p.start_s + 1.0,
            "push of {:?} at {} s",
            p.force_n,
            m.time
        );
        assert_eq!(m.push_force, p.force_n, "at {} s", m.time);
        // Loaded soles, right then left (the truth's order).
        let want = match p.phase {
            Some(Phase::RightSupport) => [true, false],
            Some(Phase::LeftSupport) => [false, true],
            _ => continue,
        };
        let held = truth
            .iter()
            .filter(|t| t.time >= m.time && t.time < m.time + 0.05)
            .any(|t| [t.sole_force[2], t.sole_force[5]].map(|f| f > 0.1 * weight_n) == want);
        assert!(held, "{:?} held after the push at {} s", p.phase, m.time);
    }
}

/// Heading of the simulator's true pelvis \[rad\].
pub fn true_yaw(t: &capstep_msg::SimTruth) -> f64 {
    let [w, x, y, z] = t.base_orientation;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// A `[[walk_request]]` at `at_s` whose one foothold puts the left foot 0.3 m to the right of the
/// support: across the other foot, which pattern-gen must refuse.
pub fn crossing_footstep_request(at_s: f64) -> String {
    format!(
        "[[walk_request]]\nat_s = {at_s}\nfootsteps = {{ frame = \"support\", footholds = [{{ x_m = 0.1, y_m = -0.3, yaw_rad = 0.0, side = \"left\" }}] }}\n"
    )
}
