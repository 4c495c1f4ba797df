//! A log written by capstep decodes with an independent reader, the Python `mcap` and
//! `mcap-ros2-support` packages, to the same field values. The test installs the two packages
//! into the build directory if Python cannot import them.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;

use capstep_msg::topics::{PLAN_PATTERN, SENSORS_IMU};
use capstep_msg::{Header, Imu, PatternPlan};
use capstep_record::{McapLog, TimeBase};

mod support;

fn python_path() -> String {
    support::python_packages(
        "pydeps",
        "import mcap, mcap_ros2",
        &["mcap", "mcap-ros2-support"],
    )
}

#[test]
fn python_reader_decodes_the_same_values() {
    let path = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("decode-{}.mcap", std::process::id()));
    let file = std::fs::File::create(&path).expect("create");
    let base = TimeBase::LOCKSTEP.unix_ns_at_zero;
    let mut log = McapLog::create(
        std::io::BufWriter::new(file),
        &BTreeMap::new(),
        TimeBase::LOCKSTEP,
    )
    .expect("log");
    let imu_ch = log.add_topic(&SENSORS_IMU).expect("imu");
    let plan_ch = log.add_topic(&PLAN_PATTERN).expect("plan");
    let imu = Imu {
        header: Header {
            tick: 42,
            stamp_ns: 123_456_789,
            seq: 7,
        },
        gyro: [0.125, -2.5, 1e-3],
        accel: [0.0, 0.0, 9.81],
    };
    let mut plan = PatternPlan {
        header: Header {
            tick: 40,
            stamp_ns: 99,
            seq: 3,
        },
        valid_from_tick: 45,
        t0: 0.04,
        first: 0.06,
        ts: 0.1,
        h_over_g: 0.77 / 9.81,
        n: 15,
        source: 1,
        contact: [true, false],
        zmp_des: [0.01, -0.11],
        ..PatternPlan::default()
    };
    plan.state0 = [[0.1, 0.2, 0.3], [-0.4, -0.5, -0.6]];
    plan.jerk[1][14] = 3.5;
    log.write(imu_ch, &imu, 1_000).expect("write imu");
    log.write(plan_ch, &plan, 2_000).expect("write plan");
    log.finish().expect("finish");

    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/decode_mcap.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&path)
        .env("PYTHONPATH", python_path())
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let msgs: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let msgs = msgs.as_array().expect("list");
    assert_eq!(msgs.len(), 3);

    // First, with the first message's time: the robot's URDF, for a viewer's 3-D panel.
    let d = &msgs[0];
    assert_eq!(d["topic"], capstep_record::scene::ROBOT_DESCRIPTION_TOPIC);
    assert_eq!(d["schema"], "std_msgs/msg/String");
    // Times on the Unix epoch, as rosbag2 writes them.
    assert_eq!(d["log_time"], base + 1_000);
    assert_eq!(d["msg"]["data"], capstep_robot::URDF);

    let m = &msgs[1];
    assert_eq!(m["profile"], "ros2");
    assert_eq!(m["topic"], "sensors/imu");
    assert_eq!(m["encoding"], "cdr");
    assert_eq!(m["schema"], "capstep_msgs/msg/Imu");
    assert_eq!(m["schema_encoding"], "ros2msg");
    assert_eq!(m["log_time"], base + 1_000);
    assert_eq!(m["publish_time"], base + 123_456_789);
    assert_eq!(m["msg"]["header"]["tick"], 42);
    assert_eq!(m["msg"]["header"]["seq"], 7);
    assert_eq!(m["msg"]["gyro"], serde_json::json!([0.125, -2.5, 1e-3]));
    assert_eq!(m["msg"]["accel"][2], 9.81);

    let p = &msgs[2]["msg"];
    assert_eq!(p["valid_from_tick"], 45);
    assert_eq!(p["n"], 15);
    assert_eq!(p["source"], 1);
    assert_eq!(p["h_over_g"], 0.77 / 9.81);
    assert_eq!(p["contact"], serde_json::json!([true, false]));
    // Two-dimensional arrays travel flat, row after row.
    assert_eq!(
        p["state0"],
        serde_json::json!([0.1, 0.2, 0.3, -0.4, -0.5, -0.6])
    );
    assert_eq!(p["jerk"].as_array().expect("jerk").len(), 64);
    assert_eq!(p["jerk"][32 + 14], 3.5);
    assert_eq!(p["zmp_des"], serde_json::json!([0.01, -0.11]));
    let _ = std::fs::remove_file(&path);
}
