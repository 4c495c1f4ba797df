//! What the process-group benchmarks share.

use std::path::PathBuf;
use std::process::{Command, Output};

/// The count the environment variable `var` gives (runs, rounds), else `default`.
#[allow(dead_code)]
pub fn count_from_env(var: &str, default: usize) -> usize {
    std::env::var(var)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// `capstep run SCENARIO [ARGS]` (a file of `launch/scenarios/`) as a process group into a fresh
/// directory named after `tag`, with `env` set; returns the directory and the command's output.
#[allow(dead_code)]
pub fn capstep_run(
    scenario: &str,
    tag: &str,
    env: &[(&str, &str)],
    args: &[&str],
) -> (PathBuf, Output) {
    let dir = std::env::temp_dir().join(format!("capstep-bench-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(scenario);
    let out = Command::new(env!("CARGO_BIN_EXE_capstep"))
        .arg("run")
        .arg(&path)
        .arg("--out")
        .arg(&dir)
        .args(args)
        .envs(env.iter().copied())
        .output()
        .expect("capstep runs");
    (dir, out)
}

/// The `summary.json` of a run's directory, or null.
// Each benchmark compiles this module on its own, and not every one reads the summary.
#[allow(dead_code)]
pub fn summary(dir: &std::path::Path) -> serde_json::Value {
    std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null)
}

/// The servo's periods \[us\] in a group's log, after its first second (the processes are still
/// starting then); none from a log that cannot be read.
#[allow(dead_code)]
pub fn servo_periods(log: &[u8]) -> Vec<f64> {
    capstep_record::read_topic(log, &capstep_msg::topics::SERVO_STATUS)
        .map(|s| s.iter().skip(1000).map(|m| m.msg.period_us).collect())
        .unwrap_or_default()
}

/// Periods \[us\] and missed ticks of the calling thread sleeping to 1 ms deadlines at SCHED_FIFO
/// `priority` for `seconds`, on CPU `cpu` if given (either refused: said, and run without).
#[allow(dead_code)]
pub fn sleep_loop(priority: u8, seconds: f64, cpu: Option<usize>) -> (Vec<f64>, u64) {
    use std::time::{Duration, Instant};
    if let Some(c) = cpu {
        let mut set = rustix::thread::CpuSet::new();
        set.set(c);
        if let Err(e) = rustix::thread::sched_setaffinity(None, &set) {
            eprintln!("a sleep loop runs unpinned: {e}");
        }
    }
    if let Err(e) = capstep_bus::set_thread_fifo(priority) {
        eprintln!("a sleep loop runs at normal priority: {e}");
    }
    let mut periodic = capstep_bus::Periodic::new(Duration::from_millis(1));
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let mut last = Instant::now();
    let mut periods = Vec::new();
    while Instant::now() < end {
        periodic.wait();
        let now = Instant::now();
        periods.push((now - last).as_secs_f64() * 1e6);
        last = now;
    }
    periods.remove(0);
    (periods, periodic.missed())
}
