//! What the process-group benchmarks share.

use std::path::PathBuf;
use std::process::{Command, Output};

/// `capstep run SCENARIO [ARGS]` (a file of `launch/scenarios/`) as a process group into a fresh
/// directory named after `tag`, with `env` set; returns the directory and the command's output.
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
