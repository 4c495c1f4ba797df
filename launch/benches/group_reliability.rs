//! How reliably the process group recovers the paper's pushes (a benchmark, not a timed test):
//! `capstep run launch/scenarios/paper-push.toml`, every node its own real-time process, run
//! `CAPSTEP_RUNS` times (default 10) one after the other; each run's outcome (recovered or fell,
//! and when) and the count. Run with `cargo bench -p capstep-launch --bench group_reliability`.

use std::path::PathBuf;
use std::process::Command;

fn main() {
    let runs: usize = std::env::var("CAPSTEP_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_default();
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!("paper-push as a process group, {runs} runs; machine: {cpu}, {cores} cores");
    let scenario = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/paper-push.toml");
    let mut recovered = 0;
    for k in 0..runs {
        let dir = std::env::temp_dir().join(format!(
            "capstep-bench-reliability-{k}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        let out = Command::new(env!("CARGO_BIN_EXE_capstep"))
            .arg("run")
            .arg(&scenario)
            .arg("--out")
            .arg(&dir)
            .output()
            .expect("capstep runs");
        let summary: Option<serde_json::Value> = std::fs::read_to_string(dir.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        let line = match (&summary, out.status.success()) {
            (Some(s), true) if s["fell"] == false => {
                recovered += 1;
                "recovered".to_string()
            }
            (Some(s), _) => format!("fell at {} s", s["fell_at_s"]),
            (None, _) => format!(
                "no summary: {}",
                String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            ),
        };
        let missed = summary
            .as_ref()
            .map_or(serde_json::Value::Null, |s| s["servo_missed_ticks"].clone());
        println!("run {:>2}: {line} (servo missed ticks: {missed})", k + 1);
        let _ = std::fs::remove_dir_all(&dir);
    }
    println!("recovered {recovered} of {runs}");
}
