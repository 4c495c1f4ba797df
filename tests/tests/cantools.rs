//! The frames of a recorded run decode to the same values with an independent decoder: the
//! Python `cantools` package reading `robot.dbc` (installed into the build directory by the test).

mod support;

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

use capstep_can::Frame;
use capstep_can::dbc::Dbc;
use capstep_msg::topics::CAN_FRAMES;
use capstep_record::read_topic;

#[test]
fn cantools_decodes_recorded_frames_to_the_same_values() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let (_, log) = support::lockstep_log(
        "step-in-place-open-loop.toml",
        "duration_s = 12.0",
        "duration_s = 0.3",
        "cantools-run",
    );
    let mut frames = Vec::new();
    for f in read_topic(&log, &CAN_FRAMES).expect("frames") {
        let m = f.msg;
        for k in 0..m.count as usize {
            let len = usize::from(m.len[k]);
            frames.push(Frame::from_bytes(m.id[k], &m.data[k][..len]).expect("frame"));
        }
    }
    assert!(frames.len() > 300 * 30, "{} frames", frames.len());

    let deps = support::python_packages("pydeps-cantools", "import cantools", &["cantools"]);
    let dbc_path = root.join("../common/can/robot.dbc");
    let mut child = Command::new("python3")
        .arg(root.join("tests/decode_frames.py"))
        .arg(&dbc_path)
        .env("PYTHONPATH", &deps)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3");
    let mut input = String::new();
    for f in &frames {
        let hex: String = f.data().iter().map(|b| format!("{b:02x}")).collect();
        input.push_str(&format!("{:x} {hex}\n", f.id()));
    }
    let mut stdin = child.stdin.take().expect("stdin");
    let writer = std::thread::spawn(move || stdin.write_all(input.as_bytes()));
    let output = child.wait_with_output().expect("decoder");
    writer.join().expect("writer").expect("write");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&output.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("json"))
        .collect();
    assert_eq!(lines.len(), frames.len());

    let dbc = Dbc::parse(capstep_can::ROBOT_DBC).expect("dbc");
    let mut compared = 0;
    for (f, py) in frames.iter().zip(&lines) {
        let m = dbc.by_id(f.id()).expect("known id");
        assert_eq!(py["name"], m.name);
        let ours = m.decode(f).expect("decode");
        for (s, v) in m.signals.iter().zip(&ours) {
            let theirs = py["values"][s.name].as_f64().expect("value");
            assert!(
                (theirs - v).abs() <= 1e-9 * v.abs().max(1.0),
                "{}.{}: {v} vs {theirs}",
                m.name,
                s.name
            );
            compared += 1;
        }
    }
    assert!(compared > frames.len() * 3);
}
