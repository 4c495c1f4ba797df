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
) -> (capstep_launch::simrun::SimRun, Vec<u8>) {
    use capstep_launch::simrun::{SimOptions, SimScenario, run_sim};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("../launch/scenarios").join(file))
        .expect("scenario")
        .replace(from, to);
    let scenario = SimScenario::parse(&text, file).expect("scenario");
    let run = run_sim(
        &scenario,
        &SimOptions {
            lockstep: true,
            out: std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(out),
            dump_qp: None,
        },
    )
    .expect("run");
    let log = std::fs::read(&run.mcap).expect("log");
    (run, log)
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
