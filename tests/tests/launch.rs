//! `capstep launch` with process groups of mocks: data end to end into MCAP, supervision, ordered
//! shutdown, and nothing left in /dev/shm.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use capstep_launch::experiments::killmatrix::{KillAt, KillReport, Phase, ended, kill_run};
use capstep_msg::topics;
use capstep_record::read_topic;

mod support;
use support::{alone, in_real_time, launch_report, steal};

/// Runs one of the simulated robot's shipped profiles for `seconds`, alone (see [`alone`]), in
/// real time if the machine gives it ([`in_real_time`]); returns its output directory, its log,
/// the lock and whether it ran in real time.
fn run_realtime_profile(name: &str, seconds: u32) -> (PathBuf, Vec<u8>, std::fs::File, bool) {
    let alone = alone();
    let ((out, log), real_time) = in_real_time(name, |_| {
        let out = temp_dir(name.trim_end_matches(".toml"));
        let res = launch(
            &profile(name),
            &[
                "--duration",
                &seconds.to_string(),
                "--out",
                out.to_str().expect("utf8"),
            ],
        );
        assert!(
            res.status.success(),
            "{}\n{}\n{}",
            String::from_utf8_lossy(&res.stderr),
            String::from_utf8_lossy(&res.stdout),
            process_logs(&out)
        );
        let log = std::fs::read(out.join("run.mcap")).expect("run.mcap");
        let report = launch_report(&out);
        ((out, log), report)
    });
    (out, log, alone, real_time)
}

/// What the group's processes wrote to `DIR/logs`, for a failure's message.
fn process_logs(out: &Path) -> String {
    let Ok(dir) = std::fs::read_dir(out.join("logs")) else {
        return "(no process logs)".into();
    };
    dir.flatten()
        .map(|e| {
            let text = std::fs::read_to_string(e.path()).unwrap_or_default();
            format!("--- {}\n{text}", e.file_name().to_string_lossy())
        })
        .collect()
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("capstep-launch-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

fn profile(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../launch/profiles")
        .join(name)
}

fn launch(profile: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_capstep-it"))
        .arg("launch")
        .arg(profile)
        .args(extra)
        .output()
        .expect("capstep runs")
}

fn report(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("launch.json")).expect("launch.json"))
        .expect("json")
}

/// Files of a finished launch still in /dev/shm.
fn leftovers(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(Result::ok)
                .map(|e| e.file_name().to_string_lossy().to_string())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

macro_rules! assert_contiguous {
    ($log:expr, $topic:expr, $min:expr) => {{
        let msgs = read_topic($log, &$topic).expect("topic in the log");
        assert!(
            msgs.len() >= $min,
            "{}: {} samples",
            $topic.spec.name,
            msgs.len()
        );
        for w in msgs.windows(2) {
            assert_eq!(
                w[1].msg.header.seq,
                w[0].msg.header.seq + 1,
                "{}: gap",
                $topic.spec.name
            );
            assert!(w[1].msg.header.tick > w[0].msg.header.tick);
        }
        msgs.len()
    }};
}

#[test]
fn mock_all_records_every_topic_and_leaves_nothing_behind() {
    let _alone = alone();
    let out = temp_dir("mock-all");
    let res = launch(
        &profile("mock-all.toml"),
        &["--duration", "2", "--out", out.to_str().expect("utf8")],
    );
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let r = report(&out);
    assert_eq!(r["failed"], false);
    assert_eq!(r["stopped_because"], "duration elapsed");
    assert_eq!(r["processes"].as_array().expect("list").len(), 6);

    let log = std::fs::read(out.join("run.mcap")).expect("run.mcap");
    // Two seconds at 1 kHz and 200 Hz, less the start-up of the processes.
    assert_contiguous!(&log, topics::SENSORS_JOINTS, 1000);
    assert_contiguous!(&log, topics::SENSORS_IMU, 1000);
    assert_contiguous!(&log, topics::SENSORS_FT, 1000);
    assert_contiguous!(&log, topics::STATE_ESTIMATE, 1000);
    assert_contiguous!(&log, topics::IK_JOINTS, 1000);
    assert_contiguous!(&log, topics::SERVO_COMMAND, 1000);
    assert_contiguous!(&log, topics::SERVO_STATUS, 1000);
    let plans = read_topic(&log, &topics::PLAN_PATTERN).expect("plans");
    assert!(plans.len() >= 200, "{} plans", plans.len());
    // Logical execution time: a plan from tick k is valid from tick k + 5.
    assert!(
        plans
            .iter()
            .all(|p| p.msg.valid_from_tick == p.msg.header.tick + 5)
    );
    assert!(
        read_topic(&log, &topics::PLAN_WALK)
            .expect("walk channel")
            .is_empty()
    );
    let meta = capstep_record::read_metadata(&log).expect("meta");
    assert_eq!(meta.get("profile").map(String::as_str), Some("mock-all"));
    assert!(
        meta.get("profile_toml")
            .is_some_and(|t| t.contains("name = \"mock-all\""))
    );
    assert!(
        meta.get("walking_toml")
            .is_some_and(|t| t.contains("beta = 200000.0"))
    );

    // Nothing lost, by the recorder's count, on the topics many nodes publish too (each counted
    // by its own numbering).
    let counts = std::fs::read_to_string(out.join("logs/recorder.log")).expect("recorder.log");
    let counts: Vec<serde_json::Value> = counts
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    for topic in [topics::NODE_STEPS.spec.name, topics::SERVO_STATUS.spec.name] {
        let c = counts
            .iter()
            .find(|c| c["topic"] == topic)
            .unwrap_or_else(|| panic!("{topic} in the recorder's report"));
        assert!(c["recorded"].as_u64().expect("recorded") > 1000, "{c}");
        assert_eq!(c["missing"], 0, "{c}");
    }
    let prefix = r["bus_prefix"].as_str().expect("prefix");
    assert!(leftovers(prefix).is_empty(), "{:?}", leftovers(prefix));
    let _ = std::fs::remove_dir_all(&out);
}

fn write_profile(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("p.toml");
    std::fs::write(&p, text).expect("profile");
    p
}

const ONE_BAD_PROCESS: &str = r#"
name = "bad-process"
[[process]]
name = "imu"
node = "mock"
args = ["--service", "can-io"]
restart = "never"
stop_order = 0
[[process]]
name = "broken"
node = "mock"
args = ["--service", "no-such-service"]
restart = "RESTART"
stop_order = 1
"#;

#[test]
fn a_failed_process_stops_the_group_and_fails_the_launch() {
    let _alone = alone();
    let dir = temp_dir("fail");
    let p = write_profile(&dir, &ONE_BAD_PROCESS.replace("RESTART", "never"));
    let res = launch(
        &p,
        &["--duration", "20", "--out", dir.to_str().expect("utf8")],
    );
    assert_eq!(
        res.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&res.stdout)
    );
    let r = report(&dir);
    assert_eq!(r["failed"], true);
    assert!(
        r["stopped_because"]
            .as_str()
            .expect("reason")
            .starts_with("broken exited")
    );
    assert_eq!(r["processes"][1]["exit_code"], 2);
    assert_eq!(
        r["processes"][0]["failed"], false,
        "the healthy one stopped cleanly"
    );
    assert!(leftovers(r["bus_prefix"].as_str().expect("prefix")).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_process_that_keeps_failing_is_restarted_then_given_up() {
    let _alone = alone();
    let dir = temp_dir("restart");
    let p = write_profile(&dir, &ONE_BAD_PROCESS.replace("RESTART", "on-failure"));
    let res = launch(
        &p,
        &["--duration", "20", "--out", dir.to_str().expect("utf8")],
    );
    assert_eq!(res.status.code(), Some(1));
    let r = report(&dir);
    assert_eq!(
        r["processes"][1]["restarts"],
        capstep_launch::supervisor::launcher::MAX_RESTARTS
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_process_that_is_not_essential_is_given_up_and_the_group_runs_on() {
    let _alone = alone();
    let dir = temp_dir("given-up");
    let text = ONE_BAD_PROCESS.replace("\"RESTART\"", "\"on-failure\"\nessential = false");
    let p = write_profile(&dir, &text);
    let res = launch(
        &p,
        &["--duration", "1.5", "--out", dir.to_str().expect("utf8")],
    );
    let r = report(&dir);
    // It failed (exit 1 says so), but the group ran its time.
    assert_eq!(res.status.code(), Some(1), "{r}");
    assert_eq!(r["stopped_because"], "duration elapsed", "{r}");
    let broken = &r["processes"][1];
    assert_eq!(
        broken["restarts"],
        capstep_launch::supervisor::launcher::MAX_RESTARTS
    );
    assert_eq!(
        (&broken["given_up"], &broken["failed"]),
        (&true.into(), &true.into())
    );
    assert_eq!(r["processes"][0]["failed"], false);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `capstep launch mock-all.toml` into `dir` with no duration, in the background.
fn spawn_mock_all(dir: &Path) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_capstep-it"))
        .arg("launch")
        .arg(profile("mock-all.toml"))
        .args(["--out", dir.to_str().expect("utf8")])
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("capstep runs")
}

#[test]
fn sigterm_shuts_the_group_down_in_order() {
    let _alone = alone();
    let dir = temp_dir("term");
    let mut child = spawn_mock_all(&dir);
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let pid = rustix::process::Pid::from_child(&child);
    rustix::process::kill_process(pid, rustix::process::Signal::TERM).expect("SIGTERM");
    let status = child.wait().expect("exits");
    assert!(status.success());
    let r = report(&dir);
    assert_eq!(r["stopped_because"], "termination signal");
    assert_eq!(r["failed"], false);
    // The recorder stopped last and closed its file: it reads back completely.
    let log = std::fs::read(dir.join("run.mcap")).expect("run.mcap");
    assert_contiguous!(&log, topics::SERVO_STATUS, 100);
    assert!(leftovers(r["bus_prefix"].as_str().expect("prefix")).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The CPUs process `name` of the launch writing into `dir` may run on (its pid from
/// `dir/pids`, its set from `/proc`).
fn cpus_of(dir: &Path, name: &str) -> Vec<usize> {
    let pid = std::fs::read_to_string(dir.join("pids").join(name)).expect("pid file");
    let status =
        std::fs::read_to_string(format!("/proc/{}/status", pid.trim())).expect("/proc status");
    let list = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .expect("Cpus_allowed_list")
        .trim();
    list.split(',')
        .flat_map(|r| {
            let (a, b) = r.split_once('-').unwrap_or((r, r));
            let (a, b): (usize, usize) = (a.parse().expect("cpu"), b.parse().expect("cpu"));
            a..=b
        })
        .collect()
}

/// A process whose profile names CPUs (the servo) runs on them, every other on all of the
/// launcher's, and so does each new life of it.
#[test]
fn a_process_runs_on_the_cpus_its_profile_names() {
    let _alone = alone();
    let dir = temp_dir("placement");
    let all: Vec<usize> = (0..rustix::thread::CpuSet::MAX_CPU)
        .filter(|&c| {
            rustix::thread::sched_getaffinity(None)
                .expect("affinity")
                .is_set(c)
        })
        .collect();
    let last = *all.last().expect("a CPU");
    let text = support::chain_profile(
        "placement",
        "node = \"mock\"\nargs = [\"--service\", \"pattern-gen\"]\nrestart = \"never\"",
    )
    .replace(
        "name = \"servo\"\nnode = \"servo\"\nrestart = \"never\"",
        &format!("name = \"servo\"\nnode = \"servo\"\nrestart = \"always\"\ncpus = [{last}]"),
    );
    assert!(text.contains("cpus = ["), "{text}");
    let mut child = Command::new(env!("CARGO_BIN_EXE_capstep-it"))
        .arg("launch")
        .arg(write_profile(
            &dir,
            &text.replace("{out}", dir.to_str().expect("utf8")),
        ))
        .args(["--out", dir.to_str().expect("utf8")])
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("capstep runs");
    std::thread::sleep(std::time::Duration::from_millis(1500));
    assert_eq!(cpus_of(&dir, "servo"), [last]);
    for name in ["recorder", "wbik", "estimator", "can-io", "pattern-gen"] {
        assert_eq!(cpus_of(&dir, name), all, "{name}");
    }
    // Its next life too.
    let pid: i32 = std::fs::read_to_string(dir.join("pids/servo"))
        .expect("pid")
        .trim()
        .parse()
        .expect("pid");
    rustix::process::kill_process(
        rustix::process::Pid::from_raw(pid).expect("pid > 0"),
        rustix::process::Signal::KILL,
    )
    .expect("SIGKILL");
    std::thread::sleep(std::time::Duration::from_millis(1000));
    let again: i32 = std::fs::read_to_string(dir.join("pids/servo"))
        .expect("pid")
        .trim()
        .parse()
        .expect("pid");
    assert_ne!(again, pid, "the servo was restarted");
    assert_eq!(cpus_of(&dir, "servo"), [last]);
    let pid = rustix::process::Pid::from_child(&child);
    rustix::process::kill_process(pid, rustix::process::Signal::TERM).expect("SIGTERM");
    assert!(child.wait().expect("exits").success());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_launch_is_private_and_its_killed_launcher_takes_the_group_down_within_a_second() {
    let _alone = alone();
    let dir = temp_dir("killed");
    let mut launcher = spawn_mock_all(&dir);
    // Every process of the group started.
    let t0 = std::time::Instant::now();
    let pids = loop {
        let pids = capstep_launch::supervisor::launcher::group_pids(&dir);
        if pids.len() == 6 {
            break pids;
        }
        assert!(
            t0.elapsed().as_secs() < 20,
            "the group did not start: {pids:?}"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    std::thread::sleep(std::time::Duration::from_millis(500));
    assert!(pids.iter().all(|&p| !ended(p)), "the group runs");
    // While it runs: a private bus root, and no file of the launch that another user may write
    // (or, in /dev/shm and the root, read).
    let prefix = format!("capstep_mock_all_{}_0_", launcher.id());
    let roots: Vec<PathBuf> = std::fs::read_dir(capstep_bus::SHM_DIR)
        .expect("tmp")
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name().is_some_and(|n| {
                n.to_string_lossy()
                    .starts_with(&format!("cs-mock_all-{}-0-", launcher.id()))
            })
        })
        .collect();
    assert_eq!(roots.len(), 1, "{roots:?}");
    let root = roots[0].clone();
    use std::os::unix::fs::PermissionsExt;
    let mode = |p: &Path| std::fs::metadata(p).map_or(0, |m| m.permissions().mode() & 0o777);
    assert_eq!(mode(&root), 0o700, "{}", root.display());
    let mut files = leftovers(&prefix)
        .into_iter()
        .map(|n| Path::new("/dev/shm").join(n))
        .collect::<Vec<_>>();
    assert!(!files.is_empty());
    for f in &files {
        assert_eq!(mode(f) & 0o077, 0, "{} is {:o}", f.display(), mode(f));
    }
    fn walk(d: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            }
            out.push(p);
        }
    }
    files.clear();
    walk(&root, &mut files);
    walk(&dir, &mut files);
    for f in &files {
        assert_eq!(mode(f) & 0o022, 0, "{} is {:o}", f.display(), mode(f));
    }
    launcher.kill().expect("SIGKILL");
    launcher.wait().expect("reaped");
    let killed = std::time::Instant::now();
    while !pids.iter().all(|&p| ended(p)) {
        assert!(
            killed.elapsed() < std::time::Duration::from_secs(1),
            "still running 1 s after the launcher died: {:?}",
            pids.iter().filter(|&&p| !ended(p)).collect::<Vec<_>>()
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    // The last of them removed the bus's files, which the launcher could not.
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    assert!(!root.exists(), "{} left", root.display());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_profile_names_the_key_and_exits_2() {
    let dir = temp_dir("badprofile");
    let p = write_profile(&dir, &ONE_BAD_PROCESS.replace("RESTART", "sometimes"));
    let res = launch(&p, &[]);
    assert_eq!(res.status.code(), Some(2));
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(
        err.contains("p.toml") && err.contains("process[1].restart"),
        "{err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1);
    let p = write_profile(
        &dir,
        &ONE_BAD_PROCESS
            .replace("\"broken\"", "\"imu\"")
            .replace("RESTART", "never"),
    );
    let err = String::from_utf8_lossy(&launch(&p, &[]).stderr).to_string();
    assert!(
        err.contains("process[1].name") && err.contains("twice"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_simulated_robot_stands_as_a_process_group_over_its_can_bus() {
    let (out, log, _alone, real_time) = run_realtime_profile("sim-stand.toml", 3);
    // can-io publishes what the simulator answers over the virtual CAN bus, every tick (in real
    // time; on any machine, with no gap in the numbering).
    let min = if real_time { 1500 } else { 1 };
    let joints = assert_contiguous!(&log, topics::SENSORS_JOINTS, min);
    assert_contiguous!(&log, topics::SENSORS_IMU, min);
    assert_contiguous!(&log, topics::SENSORS_FT, min);
    let truth = read_topic(&log, &topics::SIM_TRUTH).expect("truth");
    assert!(
        truth
            .windows(2)
            .all(|w| w[1].msg.header.tick > w[0].msg.header.tick)
    );
    let status = read_topic(&log, &topics::CAN_STATUS).expect("status");
    let st = status.last().expect("status").msg;
    assert_eq!(st.unknown_id + st.wrong_length + st.out_of_range, 0);
    let prefix = report(&out)["bus_prefix"]
        .as_str()
        .expect("prefix")
        .to_string();
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    if real_time {
        // One physics step per sync frame: as many as can-io's cycles (a late answer arrives a
        // cycle late, but none is skipped).
        assert!(
            truth.len() + 20 >= joints,
            "{} truth samples for {joints} joint samples",
            truth.len()
        );
        // Standing on the drives from 1 s to 2 s of simulated time (the group's shutdown stops
        // the script first, after which the drives' watchdogs let the robot sink): the soles
        // carry the weight, nothing else touches.
        let window: Vec<_> = truth
            .iter()
            .map(|t| t.msg)
            .filter(|t| t.time >= 1.0 && t.time < 2.0)
            .collect();
        assert!(window.len() > 500, "{} samples in the window", window.len());
        let load = window
            .iter()
            .map(|t| t.sole_force[2] + t.sole_force[5])
            .sum::<f64>()
            / window.len() as f64;
        assert!(
            (load - 83.0 * 9.81).abs() < 0.02 * 83.0 * 9.81,
            "load {load} N"
        );
        assert!(
            window
                .iter()
                .all(|t| t.base_position[2] > 0.8 && !t.other_contact)
        );
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_real_chain_runs_as_a_process_group_and_its_latency_can_be_traced() {
    let (out, log, _alone, real_time) = run_realtime_profile("sim-chain.toml", 3);
    // Every stage published: sensors from can-io, estimates, plans, targets and commands (at
    // their rates in real time; on any machine, with no gap in the numbering).
    let (estimates, targets) = if real_time { (1000, 500) } else { (1, 1) };
    assert_contiguous!(&log, topics::STATE_ESTIMATE, estimates);
    assert_contiguous!(&log, topics::IK_JOINTS, targets);
    let plans = read_topic(&log, &topics::PLAN_PATTERN).expect("plans");
    // A command follows targets computed from a plan computed from an estimate of a joint
    // sample: at least the plan's 5 ticks of logical execution time later.
    let lat = capstep_launch::replay::chain_latency_us(&log).expect("chain");
    let (same, total) = capstep_launch::replay::commands_answering_their_tick(&log).expect("log");
    let status = read_topic(&log, &topics::CAN_STATUS)
        .expect("status")
        .last()
        .map(|s| s.msg)
        .expect("a status");
    if real_time {
        assert!(
            plans.iter().filter(|p| p.msg.estimate_seq > 0).count() > 200,
            "{} plans",
            plans.len()
        );
        assert!(lat.len() > 500, "{} traced commands", lat.len());
        let mut sorted = lat.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        assert!((5000.0..20_000.0).contains(&median), "median {median} us");
        // The stabilizer's chain runs within the tick: can-io publishes the answers to the tick's
        // sync in that tick, wbik and the servo wake on them, and can-io sends the command before
        // the next sync. (Waking at deadlines, no command answers its own tick's frames.)
        assert!(
            total > 500 && same > total / 2,
            "{same} of {total} commands"
        );
        // can-io's own count agrees: most commands go out in the tick they answer (with the
        // nodes waking at their deadlines, none would). How many are late on a loaded machine
        // is the chain benchmark's measure, not this test's.
        assert!(
            status.commands_on_time > status.commands_late,
            "{} commands sent in their tick, {} later",
            status.commands_on_time,
            status.commands_late
        );
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// What the paper-push group's run shows in real time: recovered, walking, stepping for the
/// pushes, its loops at their rates, and the pushes reaching the robot as scheduled.
fn real_time_outcome(summary: &serde_json::Value, out: &Path, scenario: &Path) {
    assert_eq!(
        summary["fell"],
        false,
        "{summary} (steal {:.3})",
        steal(out)
    );
    assert!(
        summary["simulated_s"].as_f64().expect("time") > 23.0,
        "{summary}"
    );
    assert!(
        summary["steps_taken"].as_u64().expect("steps") >= 20,
        "{summary}"
    );
    assert!(
        summary["max_cp_error_m"].as_f64().expect("cp") > 0.04,
        "{summary}"
    );
    // Footholds moved for the pushes (undisturbed walking moves them by at most 2 mm).
    assert!(
        summary["footstep_adjustment_max_m"].as_f64().expect("dF") > 0.01,
        "{summary}"
    );
    // Timing of the real loops: a plan every 5 ms, a servo tick every millisecond.
    assert!(
        summary["mpc_tick_us"]["count"].as_u64().expect("n") > 4000,
        "{summary}"
    );
    assert!(
        summary["servo_period_us"]["count"].as_u64().expect("n") > 20_000,
        "{summary}"
    );
    let median = summary["servo_period_us"]["median"]
        .as_f64()
        .expect("median");
    assert!((900.0..1100.0).contains(&median), "{summary}");
    let log = std::fs::read(out.join("run.mcap")).expect("run.mcap");
    // The three pushes reached the robot, each as a foot lifted.
    let truth = read_topic(&log, &topics::SIM_TRUTH).expect("truth");
    let weight = summary["weight_n"].as_f64().expect("weight");
    let pushes = capstep_launch::runs::simrun::SimScenario::load(scenario)
        .expect("scenario")
        .events
        .pushes;
    capstep_tests::assert_pushes_as_scheduled(truth.iter().map(|m| &m.msg), &pushes, weight);
}

/// Scenario 2, the paper's three pushes, as a real process group (`capstep run`, every node its
/// own process in realtime): the robot recovers, and each node re-run on the inputs it recorded
/// reproduces its outputs bit for bit (on any run; the recovery in real time).
#[test]
fn the_paper_pushes_are_recovered_by_the_process_group_and_every_node_replays_bit_for_bit() {
    let _alone = alone();
    let scenario =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../launch/scenarios/paper-push.toml");
    let ((out, res), real_time) = in_real_time("paper-push", |_| {
        let out = temp_dir("run-paper-push");
        let res = Command::new(env!("CARGO_BIN_EXE_capstep-it"))
            .arg("run")
            .arg(&scenario)
            .args(["--out", out.to_str().expect("utf8")])
            .output()
            .expect("capstep run");
        let report = launch_report(&out);
        ((out, res), report)
    });
    let screen = String::from_utf8_lossy(&res.stdout);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .unwrap_or_else(|e| panic!("{e}: {screen}{}", String::from_utf8_lossy(&res.stderr)));
    assert_eq!(summary["mode"], "process-group");
    // The summary carries the launch's account of the CPU the hypervisor took.
    assert_eq!(summary["machine_steal"].as_f64(), Some(steal(&out)));
    if real_time {
        assert!(
            res.status.success(),
            "{screen}{}",
            String::from_utf8_lossy(&res.stderr)
        );
        assert!(
            screen.contains("process-group") && screen.contains("recovered"),
            "{screen}"
        );
        real_time_outcome(&summary, &out, &scenario);
    }
    for name in ["zmp_x", "zmp_y", "feet_com_x", "feet_com_y", "cp_x", "cp_y"] {
        let png = std::fs::read(out.join(format!("{name}.png"))).expect("png");
        assert!(png.starts_with(b"\x89PNG"), "{name}.png");
    }
    let log = std::fs::read(out.join("run.mcap")).expect("run.mcap");
    // The log opens in Foxglove with the shipped layout, its times on the Unix epoch (the
    // realtime clock of this run, not the machine's boot).
    support::the_layout_names_what_the_log_holds(&log);
    let base = capstep_record::read_time_base(&log).expect("time base");
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_nanos() as f64;
    let truth = read_topic(&log, &topics::SIM_TRUTH).expect("truth");
    let first = truth.first().expect("truth").msg.header.stamp_ns;
    assert!(
        (now - base.unix(first) as f64).abs() < 600e9,
        "the run began within the last ten minutes: {base:?}"
    );
    // Each replay is exact on any run, real time or not (the step records name the samples
    // each input took, dropped ones around them or not); in real time it covers the whole run
    // (over 4000 of the slowest nodes' 5 ms periods), though a node behind its deadlines (the
    // recorder, which runs at no real-time priority, on a loaded machine) ran fewer steps in it.
    for node in capstep_launch::registry::replayable() {
        let r = capstep_launch::registry::replay_node(node, &log).expect("replay");
        assert!(r.bit_exact(), "{node}: {r:?}");
        if real_time {
            assert!(r.periods > 4000, "{node}: {r:?}");
        }
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// Runs `scenario` as a process group (`capstep run`) into a fresh `out_name` and SIGKILLs
/// `victim` `at` the moment asked (`capstep kill-matrix`'s run, [`kill_run`]), in real time if
/// the machine gives it ([`in_real_time`]); checks that the group ran its whole duration.
/// Returns the run's directory, what the kill showed and whether it ran in real time.
fn run_group_and_kill(
    scenario: &Path,
    out_name: &str,
    victim: &str,
    at: KillAt,
) -> (PathBuf, KillReport, bool) {
    let ((out, r), real_time) = in_real_time(&format!("{victim} killed"), |_| {
        let out = temp_dir(out_name);
        let exe = Path::new(env!("CARGO_BIN_EXE_capstep-it"));
        let r = kill_run(exe, scenario, &out, victim, at).expect("the kill run");
        assert_eq!(
            r.stopped_because.as_deref(),
            Some("duration elapsed"),
            "{r:?}\n{}",
            process_logs(&out)
        );
        let report = launch_report(&out);
        ((out, r), report)
    });
    (out, r, real_time)
}

/// The drives' watchdog of the walking scenarios' process groups \[ticks\] (`[sim] drives`).
const WATCHDOG_TICKS: u64 = 300;

/// The walking scenario standing still (no step) as a process group, written into `dir`.
fn standing_under_the_controller(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).expect("dir");
    let text = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../launch/scenarios/walk-in-place.toml"),
    )
    .expect("scenario")
    .replace("steps = 6", "steps = 0")
    .replace("duration_s = 8.0", "duration_s = 5.0");
    let scenario = dir.join("stand-controlled.toml");
    std::fs::write(&scenario, text).expect("write");
    scenario
}

/// can-io, the estimator and wbik each SIGKILLed while the robot stands under the whole
/// controller as a process group: each is restarted while the others bridge it (the drives latch
/// their last command, pattern-gen plans from its own plan, the servo holds) and steps again
/// before the drives' watchdog (300 ms here) would trip, no drive trips, and the robot stays up.
/// (A restart takes about 50 to 120 ms on the development VM.)
#[test]
fn killed_controllers_are_restarted_before_the_drives_watchdog_and_the_standing_robot_stays_up() {
    let _alone = alone();
    let dir = temp_dir("run-kill-controllers-scenario");
    let scenario = standing_under_the_controller(&dir);
    for victim in ["can-io", "estimator", "wbik"] {
        let out_name = format!("run-kill-{victim}");
        let (out, r, real_time) =
            run_group_and_kill(&scenario, &out_name, victim, KillAt::AfterStart(2500));
        assert_eq!(r.restarts, 1, "{r:?}");
        let back = r.back_after_ms.expect("a second life");
        eprintln!("{victim}: stepping again {back} ms after the kill");
        if real_time {
            assert_eq!(r.fell, Some(false), "{r:?} (steal {:.3})", steal(&out));
            assert!(
                back < WATCHDOG_TICKS as f64,
                "{victim}: back after {back} ms"
            );
            assert!(!r.drive_tripped, "{victim}: a drive tripped its watchdog");
        }
        let _ = std::fs::remove_dir_all(&out);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// pattern-gen SIGKILLed late in a single support while the robot walks in place as a process
/// group, and restarted only after 0.4 s (`faults.restart_delay_s`, a slow restart on a loaded
/// machine): meanwhile wbik follows the last plan, the swing foot landing along the plan's feet
/// ahead; restarted, pattern-gen takes the walk up where the bus clock has it (its walk's time
/// counts from a bus tick, `--walk-origin-tick`), from the robot it measures. The robot walks its
/// six steps and does not fall. (With the feet held where the last plan left them, it fell
/// after restarts 350 ms after the kill.)
#[test]
fn a_killed_pattern_gen_takes_the_walk_up_where_the_clock_has_it() {
    let _alone = alone();
    let dir = temp_dir("run-kill-pattern-gen-scenario");
    let text = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../launch/scenarios/walk-in-place.toml"),
    )
    .expect("scenario");
    let scenario = dir.join("walk-slow-restart.toml");
    std::fs::write(
        &scenario,
        format!("{text}\n[faults]\nrestart_delay_s = 0.4\n"),
    )
    .expect("write");
    let at = KillAt::Gait {
        phase: Phase::LateSingle,
        lift_off: 2,
    };
    let (out, r, real_time) =
        run_group_and_kill(&scenario, "run-kill-pattern-gen", "pattern-gen", at);
    assert_eq!(r.restarts, 1, "{r:?}");
    let back = r.back_after_ms.expect("a second life");
    assert!(back >= 400.0, "{r:?}");
    if real_time {
        assert_eq!(
            (r.fell, r.steps_taken),
            (Some(false), Some(6)),
            "{r:?} (steal {:.3})",
            steal(&out)
        );
        assert!(!r.drive_tripped, "{r:?}");
    }
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The servo killed (SIGKILL) while the robot stands under the whole controller as a process
/// group: restarted before the drives' watchdog would trip (they latch its last command
/// meanwhile, and none trips), the new servo takes over from the posture it measures at its
/// start and follows again, and the robot does not fall.
#[test]
fn a_killed_servo_is_restarted_before_the_drives_watchdog_and_the_standing_robot_stays_up() {
    let _alone = alone();
    let dir = temp_dir("run-kill-servo-scenario");
    let scenario = standing_under_the_controller(&dir);
    let at = KillAt::AfterStart(2500);
    let (out, r, real_time) = run_group_and_kill(&scenario, "run-kill-servo", "servo", at);
    assert_eq!(r.restarts, 1, "{r:?}");
    if real_time {
        assert_eq!(r.fell, Some(false), "{r:?} (steal {:.3})", steal(&out));
        assert!(!r.drive_tripped, "a drive tripped its watchdog");
    }
    let log = capstep_launch::runs::group::read_segments(&out.join("run.mcap")).expect("log");
    let commands = read_topic(&log, &topics::SERVO_COMMAND).expect("commands");
    // The new life numbers its commands from 1 again.
    let k = commands
        .iter()
        .rposition(|c| c.msg.header.seq == 1)
        .expect("a second life");
    assert!(k > 0, "the first life's commands are logged");
    // Until it has measured a posture the new life is inactive (mode 0: can-io sends the drives
    // nothing, they keep what they latched); its first active command takes over from the
    // posture it measured, holding it or following from it (its targets are already coming) at
    // most one tick's speed limit away.
    let a = k + commands[k..]
        .iter()
        .position(|c| c.msg.mode != 0)
        .expect("an active command of the new life");
    assert!(commands[k..a].iter().all(|c| c.msg.joints_seq == 0));
    let (last, first) = (&commands[k - 1].msg, &commands[a].msg);
    let gap = first.header.tick - last.header.tick;
    eprintln!("servo: commanding the drives again {gap} ticks after its last command");
    assert!(
        !real_time || gap < WATCHDOG_TICKS,
        "restarted {gap} ticks after its last command"
    );
    let joints = read_topic(&log, &topics::SENSORS_JOINTS).expect("joints");
    let measured = joints
        .iter()
        .find(|j| j.msg.header.seq == first.joints_seq)
        .expect("the joint sample it used");
    let off = (0..13)
        .map(|k| (first.position[k] - measured.msg.position[k]).abs())
        .fold(0.0, f64::max);
    assert!(matches!(first.mode, 1 | 2), "{first:?}");
    assert!(off < 0.01, "{off} rad from the posture measured");
    assert!(
        !real_time || commands[k..].iter().any(|c| c.msg.mode == 1),
        "following again"
    );
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The recorder killed (SIGKILL) while the robot walks in place as a process group: the group
/// carries on, the recorder is restarted into a new segment that loses nothing, at most about
/// half a second of the log is lost, the same servo goes on following, and the robot does not
/// fall.
#[test]
fn a_killed_recorder_is_restarted_into_a_new_segment_and_control_carries_on() {
    let _alone = alone();
    let scenario =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../launch/scenarios/walk-in-place.toml");
    let at = KillAt::Gait {
        phase: Phase::EarlySingle,
        lift_off: 2,
    };
    let (out, r, real_time) = run_group_and_kill(&scenario, "run-kill-recorder", "recorder", at);
    assert_eq!(r.restarts, 1, "{r:?}");
    assert!(
        !real_time || r.fell == Some(false),
        "{r:?} (steal {:.3})",
        steal(&out)
    );
    // Two segments; the first ends where the recorder was killed, the second runs to the end.
    let first = std::fs::read(out.join("run.mcap")).expect("segment 0");
    let second = std::fs::read(out.join("run.1.mcap")).expect("segment 1");
    let (before, _) = capstep_record::read_topic_until_damage(&first, &topics::SERVO_STATUS);
    let after = read_topic(&second, &topics::SERVO_STATUS).expect("segment 1 is whole");
    let (last, next) = (
        before.last().expect("status before").msg.header,
        after.first().expect("status after").msg.header,
    );
    // The same servo throughout (its numbering goes on), and what the log lost is short.
    assert!(next.seq > last.seq, "{last:?} {next:?}");
    assert!(
        !real_time || next.tick - last.tick <= 700,
        "lost {} ticks",
        next.tick - last.tick
    );
    // The new segment lost nothing: every servo status from its first on, in order. (Whether the
    // servo held for a tick is not the recorder's doing: a stall of this machine does that with
    // or without a kill.)
    for w in after.windows(2) {
        assert_eq!(
            w[1].msg.header.seq,
            w[0].msg.header.seq + 1,
            "a gap in segment 1"
        );
    }
    assert!(
        !real_time || after.iter().any(|s| s.msg.state == 1),
        "the servo follows its plans after the kill"
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// What a group log's step records show of the queues of `nodes`: samples dropped between two
/// steps (a step's first sample of an input more than one after the step before's last), and
/// steps whose queue dropped samples between two of its reads (an input offered in two runs of
/// one publisher).
fn queue_drops(log: &[u8], nodes: &[&str]) -> (u64, u64) {
    use std::collections::HashMap;
    let records = read_topic(log, &topics::NODE_STEPS).expect("records");
    let mut last: HashMap<(String, u32), u64> = HashMap::new();
    let (mut between, mut within) = (0, 0);
    for r in records.iter().map(|r| &r.msg) {
        let node = r.node();
        if !nodes.contains(&node.as_str()) {
            continue;
        }
        let runs = (0..r.runs as usize).map(|k| {
            let seq = r.run_first_seq[k];
            (r.run_port[k], seq, seq + u64::from(r.run_count[k]) - 1)
        });
        let mut in_step: HashMap<u32, u64> = HashMap::new();
        for (port, first, end) in runs {
            // A publisher that restarted numbers from 1: not a drop.
            if let Some(&prev) = in_step.get(&port) {
                within += u64::from(first > prev + 1);
            } else if let Some(&prev) = last.get(&(node.clone(), port))
                && first > prev + 1
                && r.header.seq > 1
            {
                between += first - prev - 1;
            }
            in_step.insert(port, end);
            last.insert((node.clone(), port), end);
        }
    }
    (between, within)
}

/// A walk in place as a process group under heavy load, and every replayable node replays bit
/// for bit on its log, on every run of the test, real time or not: emulated contention takes
/// 30 % of every CPU in SCHED_FIFO 99 bursts longer than a 1 kHz input's queue lasts, and the
/// estimator, wbik and the servo in turn are held off their CPU (SIGSTOP) for longer than that
/// again and again, so that their queues drop samples between steps (checked) and, when a hold
/// falls between two reads of a step, within one (by chance, counted and printed; the runner's
/// and the replay driver's unit tests make that case on purpose).
#[test]
fn a_group_under_heavy_load_replays_bit_for_bit_on_every_node() {
    use capstep_launch::supervisor::contention::{Bursts, Contention};
    use capstep_launch::supervisor::launcher::pid_of;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::time::Duration;
    let _alone = alone();
    // The queue of a 1 kHz input lasts its buffer in ticks of 1 ms.
    let queue_ms = topics::SENSORS_JOINTS.spec.buffer as u64;
    let bursts = Bursts {
        shortest: Duration::from_millis(queue_ms + 2),
        longest: Duration::from_millis(2 * queue_ms + 4),
    };
    let contention = match Contention::start(0.3, bursts) {
        Ok(c) => Some(c),
        Err(e) => {
            eprintln!("NOT LOADED by SCHED_FIFO bursts ({e}); the holds by SIGSTOP still are");
            None
        }
    };
    let out = temp_dir("loaded-replay");
    let scenario =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../launch/scenarios/walk-in-place.toml");
    let run = Command::new(env!("CARGO_BIN_EXE_capstep-it"))
        .arg("run")
        .arg(&scenario)
        .args(["--out", out.to_str().expect("utf8")])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("capstep run");
    let done = Arc::new(AtomicBool::new(false));
    let holder = {
        let (done, out) = (done.clone(), out.clone());
        std::thread::spawn(move || {
            let victims = ["estimator", "wbik", "servo"];
            let mut holds = 0u64;
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(97));
                let victim = victims[holds as usize % victims.len()];
                let Some(raw) = pid_of(&out, victim) else {
                    continue;
                };
                // The process of the group, not one that took its number after it ended.
                let ours = std::fs::read(format!("/proc/{raw}/cmdline"))
                    .is_ok_and(|c| c.split(|&b| b == 0).any(|a| a == victim.as_bytes()));
                let Some(pid) = rustix::process::Pid::from_raw(raw).filter(|_| ours) else {
                    continue;
                };
                // 1.5 to 3.5 queues long.
                let hold = queue_ms * 3 / 2 + holds * 7 % (2 * queue_ms);
                let stop = rustix::process::Signal::STOP;
                if rustix::process::kill_process(pid, stop).is_ok() {
                    std::thread::sleep(Duration::from_millis(hold));
                    let _ = rustix::process::kill_process(pid, rustix::process::Signal::CONT);
                    holds += 1;
                }
            }
            holds
        })
    };
    let res = run.wait_with_output().expect("the run ends");
    done.store(true, Ordering::Relaxed);
    let holds = holder.join().expect("holder");
    let taken = contention.map(|c| c.cpu_time());
    let log = std::fs::read(out.join("run.mcap")).unwrap_or_else(|e| {
        panic!(
            "run.mcap: {e}\n{}\n{}",
            String::from_utf8_lossy(&res.stderr),
            process_logs(&out)
        )
    });
    let (between, within) = queue_drops(&log, &["estimator", "wbik", "servo"]);
    eprintln!(
        "{holds} holds, emulated contention {taken:?}; queues dropped {between} samples between \
         steps, and within {within} steps"
    );
    assert!(holds > 30, "the nodes were held {holds} times");
    assert!(
        between > 0,
        "the holds outlasted the queues: {between} samples dropped"
    );
    for node in capstep_launch::registry::replayable() {
        let r = capstep_launch::registry::replay_node(node, &log).expect("replay");
        assert!(r.bit_exact(), "{node}: {r:?}");
        assert!(r.periods > 1000, "{node}: {r:?}");
    }
    let _ = std::fs::remove_dir_all(&out);
}
