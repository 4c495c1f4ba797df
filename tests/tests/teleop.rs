//! Driving a running process group: `capstep teleop OUT` through its standard input, then a client
//! that shares no code with capstep (`teleop_client.py`, on the Python `websockets` package)
//! publishing Twists on `/cmd_vel` as Foxglove's Teleop panel does, to the viz node of the same
//! group (`capstep run launch/scenarios/drive.toml --viz PORT`). The walk's change is read back
//! from the group's log, and every replayable node re-run on the log reproduces its outputs bit
//! for bit.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use capstep_msg::topics;
use capstep_msg::{WALK_IDS_TELEOP, WALK_IDS_VIZ};
use capstep_record::read_topic;

mod support;
use support::{alone, in_real_time, launch_report};

/// A port nothing else of the suite uses (the group is alone while it runs, see [`alone`]).
const PORT: u16 = 18766;
/// The teleop phase: three presses of `w` (half the forward limit, 0.15 m/s), held this long.
const FORWARD_S: f64 = 7.0;
/// The client's turning rate [rad/s] and how long it sends it.
const YAW_RATE: f64 = 0.12;
const TURN_S: f64 = 6.0;

/// What one run of the group showed.
struct Driven {
    out: PathBuf,
    teleop_screen: String,
    teleop_status: std::process::ExitStatus,
    client: serde_json::Value,
    run_ok: bool,
    run_screen: String,
}

fn wait_for(what: &str, within: Duration, mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(t0.elapsed() < within, "{what} within {within:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn drive_once(scenario: &Path, out: &Path, deps: &str) -> Driven {
    let _ = std::fs::remove_dir_all(out);
    let exe = env!("CARGO_BIN_EXE_capstep-it");
    let group = Command::new(exe)
        .arg("run")
        .arg(scenario)
        .args(["--out", out.to_str().expect("utf8")])
        .args(["--viz", &PORT.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("capstep run");
    wait_for("the group's bus.env", Duration::from_secs(60), || {
        out.join(capstep_bus::ENV_FILE).exists()
    });
    let mut teleop = Command::new(exe)
        .arg("teleop")
        .arg(out)
        .args(["--quiet", "60"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("capstep teleop");
    let mut keys = teleop.stdin.take().expect("stdin");
    let (lines_tx, lines) = std::sync::mpsc::channel::<String>();
    let screen = teleop.stdout.take().expect("stdout");
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(screen).lines().map_while(Result::ok) {
            all.push_str(&line);
            all.push('\n');
            let _ = lines_tx.send(line);
        }
        all
    });
    // Keys count once pattern-gen plans.
    let t0 = Instant::now();
    loop {
        let line = lines
            .recv_timeout(Duration::from_secs(30))
            .expect("teleop sees pattern-gen plan");
        if line.contains("pattern-gen is planning") {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(30));
    }
    keys.write_all(b"www").expect("keys");
    keys.flush().expect("flush");
    std::thread::sleep(Duration::from_secs_f64(FORWARD_S));
    keys.write_all(b" ").expect("stop");
    keys.flush().expect("flush");
    std::thread::sleep(Duration::from_secs(3));
    // The end of the input quits (with a stop).
    drop(keys);
    let teleop_status = teleop.wait().expect("teleop ends");
    let teleop_screen = reader.join().expect("screen");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/teleop_client.py");
    let client = Command::new("python3")
        .arg(&script)
        .args([
            &PORT.to_string(),
            "10",
            &TURN_S.to_string(),
            &YAW_RATE.to_string(),
        ])
        .env("PYTHONPATH", deps)
        .output()
        .expect("python3 runs");
    assert!(
        client.status.success(),
        "{}",
        String::from_utf8_lossy(&client.stderr)
    );
    let client: serde_json::Value = serde_json::from_slice(&client.stdout).expect("json");
    let run = group.wait_with_output().expect("capstep run ends");
    Driven {
        out: out.to_path_buf(),
        teleop_screen,
        teleop_status,
        client,
        run_ok: run.status.success(),
        run_screen: format!(
            "{}{}",
            String::from_utf8_lossy(&run.stdout),
            String::from_utf8_lossy(&run.stderr)
        ),
    }
}

#[test]
fn teleop_and_a_foxglove_teleop_client_drive_a_running_group_and_every_node_replays_bit_for_bit() {
    let _alone = alone();
    let deps = support::python_packages("pydeps-viz", "import websockets", &["websockets"]);
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("teleop");
    std::fs::create_dir_all(&dir).expect("dir");
    // drive.toml for 34 s, with a footstep list that crosses the feet at 2 s: refused.
    let text = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../launch/scenarios/drive.toml"),
    )
    .expect("drive.toml")
    .replace("duration_s = 600.0", "duration_s = 34.0");
    let crossing = capstep_tests::crossing_footstep_request(2.0);
    let scenario = dir.join("drive-test.toml");
    std::fs::write(&scenario, format!("{text}\n{crossing}")).expect("scenario");
    let out = dir.join("run");
    let (d, real_time) = in_real_time("teleop", |_| {
        let d = drive_once(&scenario, &out, &deps);
        let report = launch_report(&d.out);
        (d, report)
    });
    assert!(!real_time || d.run_ok, "{}", d.run_screen);
    assert!(d.teleop_status.success(), "{}", d.teleop_screen);
    // The screen showed the command.
    assert!(
        d.teleop_screen.contains("drive: vx +0.150 m/s"),
        "{}",
        d.teleop_screen
    );
    // Stopped twice: by the space key, and by the end of the input.
    assert_eq!(
        d.teleop_screen.matches("stop: vx +0.000").count(),
        2,
        "{}",
        d.teleop_screen
    );
    // The server offers client publishing in the Teleop panel's encodings.
    let caps = d.client["capabilities"].as_array().expect("capabilities");
    assert!(caps.iter().any(|c| c == "clientPublish"), "{}", d.client);
    let encodings = d.client["encodings"].as_array().expect("encodings");
    for e in ["json", "cdr"] {
        assert!(encodings.iter().any(|x| x == e), "{}", d.client);
    }

    let log = capstep_launch::runs::group::read_segments(&d.out.join("run.mcap")).expect("log");
    let walks: Vec<capstep_msg::WalkCommand> = read_topic(&log, &topics::PLAN_WALK)
        .expect("walks")
        .into_iter()
        .map(|m| m.msg)
        .collect();
    // Each request once (pattern-gen announces the walk it takes under the request's number).
    let from = |lo: u64, hi: u64| -> Vec<[f64; 3]> {
        let mut ids = std::collections::BTreeMap::new();
        for w in walks.iter().filter(|w| (lo..hi).contains(&w.id)) {
            assert_eq!(w.kind, 1, "a velocity command: {w:?}");
            ids.insert(w.id, w.velocity);
        }
        ids.into_values().collect()
    };
    let teleop = from(WALK_IDS_TELEOP, WALK_IDS_VIZ);
    let forward = [0.15, 0.0, 0.0];
    // Held by repeats (a quarter of the command timeout apart) while the key's command stood.
    let held = teleop.iter().filter(|v| **v == forward).count();
    assert!(held >= 20, "{held} of {teleop:?}");
    assert_eq!(teleop.last(), Some(&[0.0; 3]), "{teleop:?}");
    let turn = [0.0, 0.0, YAW_RATE];
    let viz = from(WALK_IDS_VIZ, u64::MAX);
    // One command per Twist accepted (at most one per 10 ms step); none of the refused.
    assert!(viz.len() >= 40, "{viz:?}");
    assert!(viz.iter().all(|v| *v == turn), "{viz:?}");

    // pattern-gen followed each, in order, and a lapsed command stopped it.
    let plans = read_topic(&log, &topics::PLAN_PATTERN).expect("plans");
    let first = |v: [f64; 3]| {
        plans
            .iter()
            .position(|p| p.msg.velocity_command == v)
            .unwrap_or_else(|| panic!("no plan follows {v:?}"))
    };
    let (fwd_at, turn_at) = (first(forward), first(turn));
    assert!(fwd_at < turn_at);
    let last = &plans.last().expect("plans").msg;
    assert_eq!(last.velocity_command, [0.0; 3], "stopped");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(d.out.join("summary.json")).expect("summary"),
    )
    .expect("json");
    // Only the client's command lapsed (teleop's was held by its repeats, then stopped).
    assert_eq!(summary["velocity_commands_timed_out"], 1, "{summary}");
    // The crossing list was refused, said in the log and counted.
    assert_eq!(summary["walk_requests_refused"], 1, "{summary}");
    let records = read_topic(&log, &topics::LOG).expect("log records");
    let said = |node: &str, what: &str| {
        records
            .iter()
            .any(|r| r.msg.node() == node && r.msg.text().contains(what))
    };
    assert!(said("pattern-gen", "refused"), "pattern-gen's refusal");
    // viz refused the message on another topic, the malformed one and the one out of range.
    assert!(said("viz", "refused"), "viz's refusals");
    let viz_report = std::fs::read_to_string(d.out.join("logs/viz.log")).expect("viz.log");
    let cmd_vel: serde_json::Value = viz_report
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|r| r["topic"] == "/cmd_vel")
        .unwrap_or_else(|| panic!("viz's report: {viz_report}"));
    assert_eq!(cmd_vel["refused"], 3, "{cmd_vel}");
    assert_eq!(
        cmd_vel["sent"].as_u64(),
        Some(viz.len() as u64),
        "{cmd_vel}"
    );

    if real_time {
        assert_eq!(summary["fell"], false, "{summary}");
        // Walked forward under teleop and turned under the client's Twists.
        let truth = read_topic(&log, &topics::SIM_TRUTH).expect("truth");
        let t_fwd = plans[fwd_at].msg.header.tick;
        let t_turn = plans[turn_at].msg.header.tick;
        let at = |tick: u64| {
            &truth
                .iter()
                .find(|t| t.msg.header.tick >= tick)
                .expect("truth")
                .msg
        };
        let (a, b) = (at(t_fwd), at(t_turn));
        assert!(b.com[0] - a.com[0] > 0.5, "{:?} -> {:?}", a.com, b.com);
        let yaw = capstep_tests::true_yaw;
        let end = &truth.last().expect("truth").msg;
        assert!(yaw(end) - yaw(b) > 0.3, "turned {}", yaw(end) - yaw(b));
    }
    // Exact on any run, real time or not.
    for node in capstep_launch::registry::replayable() {
        let r = capstep_launch::registry::replay_node(node, &log).expect("replay");
        assert!(r.bit_exact(), "{node}: {r:?}");
    }
    let _ = std::fs::remove_dir_all(&d.out);
}
