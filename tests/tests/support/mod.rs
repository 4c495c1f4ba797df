//! What the process-group tests and benchmarks share: the profile of a servo chain.

/// A profile named `name` with the recorder (started first), the real servo, mocks of wbik,
/// estimator and can-io, and a pattern-gen process whose node, arguments and restart policy are
/// the TOML lines `pattern_gen`.
#[allow(dead_code)]
pub fn chain_profile(name: &str, pattern_gen: &str) -> String {
    format!(
        r#"
name = "{name}"
[[process]]
name = "recorder"
node = "recorder"
args = ["--out", "{{out}}/run.mcap"]
restart = "never"
wait_ready = true
stop_order = 9
[[process]]
name = "servo"
node = "servo"
restart = "never"
stop_order = 0
[[process]]
name = "wbik"
node = "mock"
args = ["--service", "wbik"]
restart = "never"
stop_order = 1
[[process]]
name = "pattern-gen"
{pattern_gen}
stop_order = 2
[[process]]
name = "estimator"
node = "mock"
args = ["--service", "estimator"]
restart = "never"
stop_order = 3
[[process]]
name = "can-io"
node = "mock"
args = ["--service", "can-io"]
restart = "never"
stop_order = 4
"#
    )
}

/// A `PYTHONPATH` directory under the build directory from which `import_line` works, installing
/// `packages` there with pip first if needed (the test setup of the Python cross-checks).
#[allow(dead_code)]
pub fn python_packages(dir: &str, import_line: &str, packages: &[&str]) -> String {
    use std::process::Command;
    let deps = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(dir);
    let deps = deps.display().to_string();
    let importable = || {
        Command::new("python3")
            .args(["-c", import_line])
            .env("PYTHONPATH", &deps)
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !importable() {
        let out = Command::new("python3")
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "--target",
            ])
            .arg(&deps)
            .args(packages)
            .output()
            .expect("python3 runs");
        assert!(
            out.status.success(),
            "pip install {packages:?} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            importable(),
            "`{import_line}` still fails with PYTHONPATH={deps}"
        );
    }
    deps
}

/// Runs the shipped scenario `file` (`launch/scenarios/`) in lockstep with `from` replaced by `to`
/// in its text (a shorter duration, say), into the build directory's `out`; the run and its log.
#[allow(dead_code)]
pub fn lockstep_log(
    file: &str,
    from: &str,
    to: &str,
    out: &str,
) -> (capstep_launch::runs::simrun::SimRun, Vec<u8>) {
    use capstep_launch::runs::simrun::{SimOptions, SimScenario, run_sim};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("../launch/scenarios").join(file))
        .expect("scenario")
        .replace(from, to);
    let scenario = SimScenario::parse(&text, file).expect("scenario");
    let run = run_sim(
        &scenario,
        &SimOptions {
            log: true,
            plots: true,
            lockstep: true,
            out: std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(out),
            dump_qp: None,
        },
    )
    .expect("run");
    let log = std::fs::read(run.mcap.as_ref().expect("a recorded run")).expect("log");
    (run, log)
}

/// Runs of a real-time test before it gives up waiting for the machine.
pub const REAL_TIME_ATTEMPTS: u32 = 3;

/// The report of the launch that wrote `launch.json` into `out`.
#[allow(dead_code)]
pub fn launch_report(out: &std::path::Path) -> capstep_launch::supervisor::launcher::LaunchReport {
    capstep_launch::supervisor::launcher::LaunchReport::read(out).expect("launch report")
}

/// The share of the CPU time taken from the launch that wrote `launch.json` into `out`.
#[allow(dead_code)]
pub fn steal(out: &std::path::Path) -> f64 {
    launch_report(out).steal
}

/// The file where the real-time tests say whether they could check what needs real time, one
/// JSON line per test run (`test`, `attempts`, `real_time`, `why`), read by `.ci/run` for the
/// table it prints at its end: a check that could not be made is never hidden in a pass.
pub const REAL_TIME_REPORT: &str = "real-time-checks.jsonl";

/// Adds one line to [`REAL_TIME_REPORT`] in the build's directory for tests.
fn report_real_time(what: &str, attempts: u32, why: Option<&str>) {
    use std::io::Write;
    let line = serde_json::json!({
        "test": what,
        "attempts": attempts,
        "real_time": why.is_none(),
        "why": why,
    });
    let path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(REAL_TIME_REPORT);
    // One write of one line to a file opened for appending: tests running at once do not mix.
    let written = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|mut f| f.write_all(format!("{line}\n").as_bytes()));
    if let Err(e) = written {
        panic!("{}: {e}", path.display());
    }
}

/// A real-time run: `attempt` (its number from 1) runs a process group and returns what it
/// shows and the group's launch report ([`launch_report`]). Run again while the hypervisor took
/// the CPUs away (steal above [`capstep_launch::supervisor::launcher::MAX_REAL_TIME_STEAL`]), at most
/// [`REAL_TIME_ATTEMPTS`] times; not again when SCHED_FIFO was refused or the steal was emulated
/// (`CAPSTEP_STEAL`), which a rerun does not change. Returns the last run's result and whether it had real time
/// ([`capstep_launch::supervisor::launcher::LaunchReport::real_time`]). What holds on any machine (the data)
/// the caller checks on every run; what needs real time (the rates, the robot standing, exact
/// replays) only on one that had it. Each call adds its line to [`REAL_TIME_REPORT`], with the
/// reason when the real-time checks were not made.
#[allow(dead_code)]
pub fn in_real_time<T>(
    what: &str,
    mut attempt: impl FnMut(u32) -> (T, capstep_launch::supervisor::launcher::LaunchReport),
) -> (T, bool) {
    let mut n = 1;
    loop {
        let (r, report) = attempt(n);
        let why = match report.real_time() {
            Ok(()) => {
                report_real_time(what, n, None);
                return (r, true);
            }
            Err(why) => why,
        };
        eprintln!("{what}: run {n} of {REAL_TIME_ATTEMPTS} was not real-time: {why}");
        // A rerun changes neither a refusal of SCHED_FIFO (the machine's setting) nor the steal
        // emulated on purpose (`CAPSTEP_STEAL`): only the hypervisor's own.
        let refused = report.processes.iter().any(|p| p.fifo_refused > 0);
        let emulated = report.steal - report.steal_emulated
            <= capstep_launch::supervisor::launcher::MAX_REAL_TIME_STEAL;
        if n == REAL_TIME_ATTEMPTS || refused || emulated {
            eprintln!(
                "{what}: NOT CHECKED in real time ({why}); checked: what holds on any machine"
            );
            report_real_time(what, n, Some(&why));
            return (r, false);
        }
        n += 1;
    }
}

/// The machine held for one process group: the simulated robot's groups run SCHED_FIFO loops, and
/// on a two-core machine another group at the same time (a mock group too) starves their 1 kHz
/// loops past the drives' watchdog. An exclusive lock on one file of the build directory, so that
/// it holds across the tests of every binary and under any test runner (threads of one process
/// or a process per test); released when dropped.
#[allow(dead_code)]
pub fn alone() -> std::fs::File {
    let path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("process-groups.lock");
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .expect("lock file");
    file.lock().expect("lock");
    file
}

/// The shipped Foxglove layout names only channels of the log, fields of their schemas (with
/// their indices in range), the URDF's links and the scene's frames, and places every panel.
#[allow(dead_code)]
pub fn the_layout_names_what_the_log_holds(log: &[u8]) {
    let model = capstep_robot::RobotModel::builtin().expect("model");
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/foxglove/capstep.json");
    let layout: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("layout")).expect("JSON");
    let summary = mcap::Summary::read(log)
        .expect("summary")
        .expect("a summary");
    let channel = |topic: &str| {
        summary
            .channels
            .values()
            .find(|c| c.topic == topic)
            .unwrap_or_else(|| panic!("the layout names {topic}, which the log lacks"))
            .clone()
    };
    // `type name` lines of a ros2msg definition, up to its first nested type.
    let fields = |c: &mcap::Channel| -> Vec<(String, String)> {
        let schema = c.schema.as_ref().expect("schema");
        let text = String::from_utf8_lossy(&schema.data).into_owned();
        text.lines()
            .take_while(|l| !l.starts_with("==="))
            .filter_map(|l| {
                let mut w = l.split_whitespace();
                Some((w.next()?.to_string(), w.next()?.to_string()))
            })
            .collect()
    };
    let panels = layout["configById"].as_object().expect("panels");
    let mut plotted = 0;
    for (id, config) in panels {
        if id.starts_with("Plot!") {
            for p in config["paths"].as_array().expect("paths") {
                let value = p["value"].as_str().expect("path");
                let (topic, rest) = value.split_once('.').expect("topic.field");
                let (field, index) = rest
                    .strip_suffix(']')
                    .and_then(|r| r.split_once('['))
                    .expect("field[i]");
                let index: usize = index.parse().expect("index");
                let c = channel(topic);
                let (ty, _) = fields(&c)
                    .into_iter()
                    .find(|(_, n)| n == field)
                    .unwrap_or_else(|| panic!("{value}: no field {field} in {topic}"));
                let len: usize = ty
                    .split_once('[')
                    .and_then(|(_, n)| n.strip_suffix(']')?.parse().ok())
                    .unwrap_or_else(|| panic!("{value}: {ty} is not a fixed array"));
                assert!(index < len, "{value}: {ty}");
                plotted += 1;
            }
        } else if id.starts_with("3D!") {
            for topic in config["topics"].as_object().expect("topics").keys() {
                channel(topic);
            }
            let links: Vec<&str> = model.links().iter().map(|l| l.name.as_str()).collect();
            assert!(links.contains(&config["followTf"].as_str().expect("followTf")));
            for layer in config["layers"].as_object().expect("layers").values() {
                match layer["layerId"].as_str() {
                    Some("foxglove.Urdf") => {
                        let c = channel(layer["topic"].as_str().expect("topic"));
                        assert_eq!(c.topic, capstep_record::scene::ROBOT_DESCRIPTION_TOPIC);
                    }
                    Some("foxglove.Grid") => {
                        assert_eq!(layer["frameId"], capstep_record::scene::WORLD_FRAME);
                    }
                    other => panic!("layer {other:?}"),
                }
            }
        } else if id.starts_with("Teleop!") {
            // The panel publishes on the one topic viz takes, and each button asks for a speed
            // within the limits (a Twist viz accepts, of the panel's schema and encoding).
            assert_eq!(config["topic"], capstep_viz::cmd_vel::CMD_VEL_TOPIC);
            let rate = config["publishRate"].as_f64().expect("publishRate");
            let timeout = capstep_common::params::WalkingParams::paper()
                .drive
                .command_timeout_s;
            assert!(rate * timeout >= 2.0, "{rate} Hz holds a command");
            for button in ["upButton", "downButton", "leftButton", "rightButton"] {
                let b = &config[button];
                let (kind, axis) = b["field"]
                    .as_str()
                    .and_then(|f| f.split_once('-'))
                    .expect("field");
                let mut twist = serde_json::json!({
                    "linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                    "angular": {"x": 0.0, "y": 0.0, "z": 0.0}
                });
                twist[kind][axis] = b["value"].clone();
                let m = capstep_viz::cmd_vel::ClientMessage {
                    topic: capstep_viz::cmd_vel::CMD_VEL_TOPIC.into(),
                    encoding: "json".into(),
                    schema_name: "geometry_msgs/Twist".into(),
                    payload: twist.to_string().into_bytes(),
                };
                let v = capstep_viz::cmd_vel::velocity_command(
                    &m,
                    &capstep_common::params::WalkingParams::paper(),
                )
                .unwrap_or_else(|e| panic!("{button}: {e}"));
                assert!(!v.is_stop(), "{button} moves the robot");
            }
        } else {
            panic!("panel {id}");
        }
    }
    assert!(plotted >= 8, "{plotted} paths");
    // The arrangement places every panel once, and only those.
    fn leaves<'a>(node: &'a serde_json::Value, out: &mut Vec<&'a str>) {
        match node {
            serde_json::Value::String(id) => out.push(id),
            n => {
                leaves(&n["first"], out);
                leaves(&n["second"], out);
            }
        }
    }
    let mut placed = Vec::new();
    leaves(&layout["layout"], &mut placed);
    placed.sort_unstable();
    let mut ids: Vec<&str> = panels.keys().map(String::as_str).collect();
    ids.sort_unstable();
    assert_eq!(placed, ids);
}
