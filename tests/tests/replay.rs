//! Record a run, then re-run nodes on the recorded inputs: the outputs match bit for bit, and an
//! altered log is caught.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use capstep_msg::topics;

mod support;
use capstep_record::{McapLog, read_topic};

fn capstep() -> Command {
    Command::new(env!("CARGO_BIN_EXE_capstep-it"))
}

fn record(dir: &Path) -> PathBuf {
    let profile = dir.join("p.toml");
    let text = support::chain_profile(
        "replay",
        "node = \"pattern-gen\"\nargs = [\"--steps\", \"6\", \"--step-length\", \"0.1\"]\nrestart = \"never\"",
    );
    std::fs::write(&profile, text).expect("profile");
    let out = capstep()
        .arg("launch")
        .arg(&profile)
        .args(["--duration", "3", "--out"])
        .arg(dir)
        .output()
        .expect("launch");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    dir.join("run.mcap")
}

fn replay(node: &str, log: &Path) -> (Option<i32>, serde_json::Value) {
    let out = capstep()
        .args(["replay", "--node", node])
        .arg(log)
        .output()
        .expect("replay");
    let report = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (out.status.code(), report)
}

#[test]
fn recorded_nodes_replay_bit_for_bit_and_an_altered_log_is_caught() {
    let _alone = support::alone();
    let dir = std::env::temp_dir().join(format!("capstep-replay-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let log = record(&dir);

    for node in ["servo", "pattern-gen"] {
        let (code, report) = replay(node, &log);
        assert_eq!(code, Some(0), "{node}: {report}");
        assert_eq!(report["mismatches"], 0);
        assert!(
            report["compared"].as_u64().expect("count") > 300,
            "{node}: {report}"
        );
    }

    // The same log with one servo command changed by one bit of one position.
    let bytes = std::fs::read(&log).expect("log");
    let mut commands = read_topic(&bytes, &topics::SERVO_COMMAND).expect("commands");
    let k = commands.len() / 2;
    commands[k].msg.position[0] = f64::from_bits(commands[k].msg.position[0].to_bits() ^ 1);
    let plans = read_topic(&bytes, &topics::PLAN_PATTERN).expect("plans");
    let targets = read_topic(&bytes, &topics::IK_JOINTS).expect("targets");
    let joints = read_topic(&bytes, &topics::SENSORS_JOINTS).expect("joints");
    let steps = read_topic(&bytes, &topics::NODE_STEPS).expect("steps");
    let status = read_topic(&bytes, &topics::SERVO_STATUS).expect("status");
    let altered = dir.join("altered.mcap");
    let file = std::fs::File::create(&altered).expect("create");
    let base = capstep_record::read_time_base(&bytes).expect("base");
    let mut out =
        McapLog::create(std::io::BufWriter::new(file), &BTreeMap::new(), base).expect("log");
    let cp = out.add_topic(&topics::PLAN_PATTERN).expect("plan");
    let ct = out.add_topic(&topics::IK_JOINTS).expect("ik");
    let cc = out.add_topic(&topics::SERVO_COMMAND).expect("cmd");
    let cj = out.add_topic(&topics::SENSORS_JOINTS).expect("joints");
    let cs = out.add_topic(&topics::NODE_STEPS).expect("steps");
    for s in &steps {
        out.write(cs, &s.msg, s.log_time_ns).expect("write");
    }
    let cst = out.add_topic(&topics::SERVO_STATUS).expect("status");
    for s in &status {
        out.write(cst, &s.msg, s.log_time_ns).expect("write");
    }
    for j in &joints {
        out.write(cj, &j.msg, j.log_time_ns).expect("write");
    }
    for p in &plans {
        out.write(cp, &p.msg, p.log_time_ns).expect("write");
    }
    for t in &targets {
        out.write(ct, &t.msg, t.log_time_ns).expect("write");
    }
    for c in &commands {
        out.write(cc, &c.msg, c.log_time_ns).expect("write");
    }
    out.finish().expect("finish");
    let (code, report) = replay("servo", &altered);
    assert_eq!(code, Some(1), "{report}");
    assert_eq!(report["mismatches"], 1);
    let (code, _) = replay("planner", &altered);
    assert_eq!(code, Some(2), "unknown node");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `capstep replay FILE --topics ...` re-publishes the plans and joint targets on a bus whose
/// ticks continue the log's; a live servo joins it and follows them.
/// Re-publishes the plans and joint targets of a recorded run (with `extra` replay options) to a
/// live servo started on the replay's bus; returns whether the servo followed them and how long
/// the replay took.
fn live_servo_against(extra: &[&str], name: &str) -> (bool, std::time::Duration) {
    use std::io::{BufRead, BufReader};
    let _alone = support::alone();
    let dir = std::env::temp_dir().join(format!("capstep-live-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let log = record(&dir);
    let started = std::time::Instant::now();
    let mut replayer = capstep()
        .arg("replay")
        .arg(&log)
        .args(["--topics", "plan/pattern,ik/joints"])
        .args(extra)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("replay runs");
    let mut lines = BufReader::new(replayer.stdout.take().expect("stdout")).lines();
    let mut env = Vec::new();
    for _ in 0..3 {
        let line = lines.next().expect("an export line").expect("utf8");
        let (k, v) = line
            .strip_prefix("export ")
            .and_then(|kv| kv.split_once('='))
            .expect("export K=V");
        env.push((k.to_string(), v.to_string()));
    }
    let mut servo = capstep();
    servo
        .args(["node", "servo"])
        .envs(env.iter().map(|(k, v)| (k, v)));
    let mut servo = servo.spawn().expect("servo runs");
    let cfg = capstep_bus::BusConfig::from_lookup(|k| {
        env.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone())
    })
    .expect("the replay's bus");
    let bus = capstep_bus::Bus::open(&cfg, "watcher").expect("bus");
    let mut status = bus.subscriber(&topics::SERVO_STATUS).expect("status");
    let t0 = std::time::Instant::now();
    let mut followed = false;
    while t0.elapsed() < std::time::Duration::from_secs(10) && !followed {
        while let Some(s) = status.receive().expect("rx") {
            followed |= s.state == 1;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let ok = replayer.wait().expect("replay ends").success();
    let took = started.elapsed();
    servo.kill().expect("stop servo");
    servo.wait().expect("reaped");
    assert!(ok, "the replay succeeded: {rest:?}");
    assert!(
        rest.iter().any(|l| l.starts_with("replayed plan/pattern")),
        "{rest:?}"
    );
    drop(bus);
    let _ = std::fs::remove_dir_all(&dir);
    (followed, took)
}

#[test]
fn a_live_servo_runs_against_a_replayed_log() {
    let (followed, _) = live_servo_against(&[], "timed");
    assert!(followed, "the live servo followed the replayed plans");
}

#[test]
fn a_lockstep_replay_goes_at_the_pace_of_the_live_node() {
    // Each recorded tick waits for the servo's command of that tick; the servo runs on its own
    // 1 kHz clock, so the replay cannot run ahead of it (the log holds close to 3 s).
    let (followed, took) = live_servo_against(&["--lockstep", "servo/command"], "lockstep");
    assert!(followed, "the live servo followed the replayed plans");
    assert!(
        took > std::time::Duration::from_millis(2000),
        "replay took {took:?}"
    );
}

/// A walk requested on `plan/walk` while pattern-gen stands, a second one while it walks (taken
/// after the step under way), and a third in the second's last weight shift (taken when it ends,
/// from its last footholds), under the lockstep driver: the replay offers each request at the
/// step that took it and reproduces every plan and announcement bit for bit; on a log that lacks
/// one of the requests the replay says from which step it cannot go on.
#[test]
fn a_walk_taken_from_the_topic_replays_bit_for_bit() {
    use capstep_common::Side;
    use capstep_common::footstep::WalkRequest;
    use capstep_node::lockstep::Lockstep;
    use capstep_pattern_gen::{PatternGenNode, walk_message};
    use capstep_recorder::RecorderNode;
    let standing = WalkRequest {
        steps: 0,
        step_length_m: 0.0,
        step_width_m: 0.22,
        first_swing: Side::Right,
        start_delay_s: 1.0,
    };
    let walk = WalkRequest {
        steps: 4,
        step_length_m: 0.1,
        start_delay_s: 0.3,
        ..standing
    };
    let second = WalkRequest { steps: 2, ..walk };
    let third = WalkRequest {
        step_length_m: 0.05,
        ..second
    };
    let mut ls = Lockstep::new(false);
    ls.add(PatternGenNode::new(&standing).expect("node"))
        .expect("add");
    let operator = ls.publisher(&topics::PLAN_WALK).expect("operator");
    let recorder = ls
        .add(
            RecorderNode::new(
                std::io::Cursor::new(Vec::new()),
                &BTreeMap::new(),
                capstep_record::TimeBase::LOCKSTEP,
            )
            .expect("log"),
        )
        .expect("recorder");
    // No estimates: the generator plans from its own previous plans.
    let schedule = [(1100, &walk), (2100, &second), (4700, &third)];
    for tick in 0..10_100u64 {
        for (id, (at, w)) in (1u64..).zip(schedule) {
            if tick == at {
                ls.publish(&operator, tick, walk_message(id, &(*w).into()));
            }
        }
        ls.step(tick);
    }
    ls.finish();
    let log = ls
        .node_mut(&recorder)
        .take_closed()
        .expect("closed")
        .expect("log written")
        .into_inner();
    let plans = read_topic(&log, &topics::PLAN_PATTERN).expect("plans");
    assert!(
        plans.iter().any(|p| p.msg.contact != [true, true]),
        "it walked"
    );
    let walk_ticks: std::collections::BTreeSet<u64> =
        plans.iter().map(|p| p.msg.walk_tick).collect();
    assert_eq!(
        walk_ticks.len(),
        3,
        "standing, the first walk continued by the second, the third: {walk_ticks:?}"
    );
    let r = capstep_launch::registry::replay_node("pattern-gen", &log).expect("replay");
    assert!(r.bit_exact(), "{r:?}");
    assert!(
        r.compared >= 2 * plans.len(),
        "plans and step records: {r:?}"
    );

    // The same log without the operator's second request.
    let base = capstep_record::read_time_base(&log).expect("base");
    let mut altered =
        McapLog::create(std::io::Cursor::new(Vec::new()), &BTreeMap::new(), base).expect("log");
    let cw = altered.add_topic(&topics::PLAN_WALK).expect("walk");
    let mut dropped = false;
    for w in read_topic(&log, &topics::PLAN_WALK).expect("walks") {
        if w.msg.id == 2 && !dropped {
            dropped = true;
            continue;
        }
        altered.write(cw, &w.msg, w.log_time_ns).expect("write");
    }
    let cp = altered.add_topic(&topics::PLAN_PATTERN).expect("plan");
    for p in &plans {
        altered.write(cp, &p.msg, p.log_time_ns).expect("write");
    }
    let cs = altered.add_topic(&topics::NODE_STEPS).expect("steps");
    for s in read_topic(&log, &topics::NODE_STEPS).expect("steps") {
        altered.write(cs, &s.msg, s.log_time_ns).expect("write");
    }
    let altered = altered.finish().expect("finish").into_inner();
    let r = capstep_launch::registry::replay_node("pattern-gen", &altered).expect("replay");
    // The step that took it is not replayed, nor the rest of the node's life, and the report
    // says where and why instead of counting mismatches that would follow from it.
    assert!(!r.bit_exact(), "{r:?}");
    assert_eq!(r.mismatches, 0, "{r:?}");
    let why = r
        .first_not_replayed
        .as_deref()
        .expect("a step not replayed");
    assert!(
        why.contains("tick 2100") && why.contains("plan/walk") && why.contains("lacks"),
        "{why}"
    );
    let after: usize = read_topic(&log, &topics::NODE_STEPS)
        .expect("steps")
        .iter()
        .filter(|s| s.msg.node() == "pattern-gen" && s.msg.header.tick >= 2100)
        .count();
    assert_eq!(r.not_replayed, after, "{r:?}");
}
