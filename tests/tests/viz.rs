//! The live viewer: `capstep run --viz PORT` serves the walking group over the Foxglove WebSocket
//! protocol, and a client that shares no code with capstep (`viz_client.py`, on the Python
//! `websockets` and `mcap-ros2-support` packages) subscribes, receives and decodes the robot's
//! transforms, the markers, the robot description and a bus topic while the group runs. The test
//! installs the packages into the build directory if Python cannot import them.

use std::path::PathBuf;
use std::process::Command;

mod support;

use support::alone;

/// A port nothing else of the suite uses (the group is alone while it runs, see [`alone`]).
const PORT: u16 = 18765;

#[test]
fn a_client_receives_the_robot_and_its_markers_live_while_the_group_walks() {
    let _alone = alone();
    let deps = support::python_packages(
        "pydeps-viz",
        "import mcap, mcap_ros2, websockets",
        &["mcap", "mcap-ros2-support", "websockets"],
    );
    let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("viz-run");
    let scenario =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../launch/scenarios/walk-in-place.toml");
    let ((run, client), real_time) = support::in_real_time("viz", |_| {
        let _ = std::fs::remove_dir_all(&out);
        let run = Command::new(env!("CARGO_BIN_EXE_capstep-it"))
            .arg("run")
            .arg(&scenario)
            .args(["--out", out.to_str().expect("utf8")])
            .args(["--viz", &PORT.to_string()])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("capstep run");
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/viz_client.py");
        // Connects as soon as the server is up (within the group's start-up), listens for 3 s.
        let client = Command::new("python3")
            .arg(&script)
            .args([&PORT.to_string(), "20", "3"])
            .env("PYTHONPATH", &deps)
            .output()
            .expect("python3 runs");
        let run = run.wait_with_output().expect("capstep run ends");
        ((run, client), support::launch_report(&out))
    });
    assert!(
        !real_time || run.status.success(),
        "{}{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        client.status.success(),
        "{}",
        String::from_utf8_lossy(&client.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&client.stdout).expect("json");

    assert_eq!(r["subprotocol"], "foxglove.sdk.v1");
    assert_eq!(r["server"], "capstep");
    // Every topic of the table is advertised with its ROS 2 schema, and the scene's channels.
    let channels = r["channels"].as_object().expect("channels");
    struct Names(Vec<(&'static str, &'static str)>);
    impl capstep_msg::topics::TopicVisitor for Names {
        fn visit<T: capstep_msg::topics::TopicMessage>(
            &mut self,
            topic: &capstep_msg::topics::Topic<T>,
        ) {
            self.0.push((topic.spec.name, T::ROS_NAME));
        }
    }
    let mut names = Names(Vec::new());
    capstep_msg::topics::visit_all(&mut names);
    for (topic, schema) in names.0 {
        assert_eq!(channels[topic], schema, "{topic}");
    }
    assert_eq!(channels["/tf"], "tf2_msgs/msg/TFMessage");
    assert_eq!(channels["/markers"], "visualization_msgs/msg/MarkerArray");

    // The scene at 50 Hz, the estimate throttled to 50 Hz: about 150 each in 3 s.
    let count = |t: &str| r["received"][t].as_u64().unwrap_or(0);
    for t in ["/tf", "/markers", "state/estimate"] {
        assert!(
            (100..=175).contains(&count(t)) || !real_time && count(t) > 0,
            "{t}: {r}"
        );
    }
    assert!(count("/robot_description") >= 1, "{r}");
    assert_eq!(
        r["description_chars"].as_u64(),
        Some(capstep_robot::URDF.len() as u64)
    );
    let model = capstep_robot::RobotModel::builtin().expect("model");
    let mut frames: Vec<String> = model.links().iter().map(|l| l.name.clone()).collect();
    frames.push(capstep_record::scene::TRUTH_FRAME.to_string());
    frames.sort();
    assert_eq!(r["frames"], serde_json::json!(frames));
    for ns in [
        "com", "cp", "cp_ref", "foothold", "support", "zmp_des", "zmp_plan",
    ] {
        assert!(
            r["namespaces"]
                .as_array()
                .expect("ns")
                .iter()
                .any(|n| n == ns),
            "{ns}: {r}"
        );
    }
    // Times on the Unix epoch: the last message within a few seconds of the client's clock.
    let now = r["now_unix_ns"].as_u64().expect("now") as f64;
    let tf_time = r["last_log_time"]["/tf"].as_u64().expect("tf time") as f64;
    assert!((now - tf_time).abs() < 5e9, "{r}");
    let stamp = r["stamps"]["tf"].as_u64().expect("stamp") as f64;
    assert!((now - stamp).abs() < 5e9, "{r}");

    // The viz node's own account, and the robot walked with the viewer connected.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    assert!(!real_time || summary["fell"] == false, "{summary}");
}
