//! What a viewer (Foxglove's 3-D panel) reads from a log, checked with readers that share no code
//! with capstep: the Python `mcap` and `mcap-ros2-support` packages decode the transforms and the
//! markers, `yourdfpy` computes the forward kinematics of the URDF the log carries, and each
//! link's transform must match it. The test installs the packages into the build directory if
//! Python cannot import them.

use std::process::Command;

use capstep_launch::runs::simrun::{SimOptions, SimScenario, run_sim};
use capstep_record::TimeBase;
use capstep_record::scene::{MARKERS_SCHEMA_NAME, SCENE_PERIOD_TICKS, TF_SCHEMA_NAME, TRUTH_FRAME};

mod support;

/// Walking in place, pushed while walking, a box on the ground beside the feet.
const SCENARIO: &str = r#"
name = "viewer"
description = "Walk in place, a push at 1.6 s, a box beside the feet"
duration_s = 2.5

[initial]
com_height_m = 0.77
half_width_m = 0.11

[walk]
steps = 4
step_length_m = 0.0
step_width_m = 0.22
first_swing = "left"
start_delay_s = 0.5

[[push]]
force_n = [-60.0, 0.0, 0.0]
start_s = 1.6
duration_s = 0.1

[[debris]]
size_m = [0.12, 0.12, 0.03]
at_s = 0.2
position_m = [0.5, 0.3]
"#;

#[test]
fn transforms_follow_the_urdf_and_markers_their_samples() {
    let scenario = SimScenario::parse(SCENARIO, "viewer.toml").expect("scenario");
    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer");
    let _ = std::fs::remove_dir_all(&out);
    let run = run_sim(
        &scenario,
        &SimOptions {
            log: true,
            plots: true,
            lockstep: true,
            out,
            dump_qp: None,
        },
    )
    .expect("run");
    assert!(!run.summary.fell, "{:?}", run.summary);
    let model = capstep_robot::RobotModel::builtin().expect("model");
    let joints: Vec<&str> = model.joints().map(|j| j.name.as_str()).collect();

    // Installed without their optional extras (trimesh's would be some hundred megabytes).
    let deps = support::python_packages(
        "pydeps-scene",
        "import mcap, mcap_ros2, yourdfpy, zstandard",
        &[
            "--no-deps",
            "mcap",
            "mcap-ros2-support",
            "zstandard",
            "lz4",
            "yourdfpy",
            "trimesh",
            "numpy",
            "lxml",
            "six",
        ],
    );
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/check_scene.py");
    let py = Command::new("python3")
        .arg(&script)
        .arg(run.mcap.as_ref().expect("a recorded run"))
        .arg(joints.join(","))
        .env("PYTHONPATH", deps)
        .output()
        .expect("python3 runs");
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&py.stdout).expect("json");
    let num = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k}: {r}"));

    // Times on the Unix epoch: the lockstep base plus simulated time.
    assert_eq!(
        r["time_base"].as_u64(),
        Some(TimeBase::LOCKSTEP.unix_ns_at_zero)
    );
    assert!(r["tf_first_log_time"].as_u64() >= Some(TimeBase::LOCKSTEP.unix_ns_at_zero));

    // At 100 Hz, over the run.
    assert_eq!(r["tf_schema"], serde_json::json!([TF_SCHEMA_NAME]));
    let rate = (num("tf_messages") - 1.0) / num("tf_span_s");
    let want = 1000.0 / SCENE_PERIOD_TICKS as f64;
    assert!((rate - want).abs() < 1.0, "{rate} Hz");
    assert!(num("tf_span_s") > 2.4, "{r}");

    // Every link of the URDF is a frame, each below its URDF parent, placed as the URDF's
    // kinematics place it; the base as estimated, the truth beside it.
    let mut frames: Vec<String> = model.links().iter().map(|l| l.name.clone()).collect();
    frames.push(TRUTH_FRAME.to_string());
    frames.sort();
    assert_eq!(r["frames"], serde_json::json!(frames));
    assert_eq!(r["links_without_parent"], serde_json::json!([]));
    let per_message = model.all_joints().len() as f64;
    assert_eq!(num("link_transforms"), per_message * num("tf_messages"));
    assert!(num("link_max_error") < 1e-6, "{r}");
    assert_eq!(num("base_transforms"), num("tf_messages"));
    assert!(num("base_max_error") < 1e-6, "{r}");
    assert_eq!(num("truth_transforms"), num("tf_messages"));
    assert!(num("truth_max_error") < 1e-9, "{r}");

    // Markers: every quantity drawn, each where its sample puts it.
    assert_eq!(r["marker_schema"], serde_json::json!([MARKERS_SCHEMA_NAME]));
    assert_eq!(num("marker_messages"), num("tf_messages"));
    let namespaces = [
        "com",
        "cp",
        "cp_ref",
        "debris",
        "foothold",
        "foothold_ref",
        "push",
        "support",
        "zmp_des",
        "zmp_plan",
    ];
    assert_eq!(r["namespaces"], serde_json::json!(namespaces));
    assert!(num("marker_max_error") < 1e-6, "{r}");
    assert_eq!(num("support_checked"), num("marker_messages"));
    // The push lasts 0.1 s: 10 arrows at 100 Hz.
    assert!((9.0..=11.0).contains(&num("push_arrows")), "{r}");
    assert!(num("debris_boxes") > 0.9 * num("marker_messages"), "{r}");
    assert!(
        num("footholds_adjusted_max_m") > 0.001,
        "the push moved a foothold: {r}"
    );

    support::the_layout_names_what_the_log_holds(
        &std::fs::read(run.mcap.as_ref().expect("a recorded run")).expect("log"),
    );
}
