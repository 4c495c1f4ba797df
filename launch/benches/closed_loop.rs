//! Benchmark report of the closed loop (not a timed test), on the paper's push scenario
//! (`launch/scenarios/paper-push.toml`, three pushes while walking in place):
//!
//! 1. the single-process lockstep run: compute time per call of the estimator, the pattern
//!    generator (CP control and both MPC QPs), the whole-body IK with the stabilizer and the servo;
//! 2. the same scenario as a process group (`capstep run`, every node its own SCHED_FIFO process):
//!    the pattern generator's compute time in its process, the servo's loop period and missed
//!    ticks;
//! 3. for scale, a lone 1 kHz SCHED_FIFO sleep loop measured in the same run: what the machine
//!    alone does to a periodic thread's period, without any of the stack.
//!
//! Run with `cargo bench -p capstep-launch --bench closed_loop`; it prints median, p99 and max
//! and the machine, and writes the two runs' directories under `target/bench-closed-loop/`.

mod support;

use std::path::{Path, PathBuf};

use capstep_common::stats::Percentiles;
use capstep_launch::runs::group::{RunMode, run};
use capstep_launch::runs::simrun::SimScenario;

fn row(name: &str, p: &Percentiles) {
    println!(
        "{name:<52} {:>7} {:>10.1} {:>10.1} {:>10.1}  us",
        p.count, p.median, p.p99, p.max
    );
}

/// Period of a lone thread sleeping to 1 ms deadlines at SCHED_FIFO 85 (the servo's priority),
/// for `seconds`.
fn lone_loop(seconds: f64) -> (Percentiles, u64) {
    std::thread::spawn(move || {
        let (mut periods, missed) = support::sleep_loop(85, seconds, None);
        (Percentiles::of(&mut periods), missed)
    })
    .join()
    .expect("loop thread")
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scenario = SimScenario::load(&root.join("scenarios/paper-push.toml")).expect("scenario");
    let out = |name: &str| -> PathBuf {
        let d = root.join("../target/bench-closed-loop").join(name);
        let _ = std::fs::remove_dir_all(&d);
        d
    };
    println!(
        "machine: {}",
        capstep_launch::results::machine_description()
    );
    println!(
        "scenario: {} ({} s simulated)",
        scenario.name, scenario.duration_s
    );
    println!(
        "{:<52} {:>7} {:>10} {:>10} {:>10}",
        "", "count", "median", "p99", "max"
    );

    let lockstep = run(&scenario, RunMode::Lockstep, &out("lockstep"), None).expect("lockstep run");
    let s = &lockstep.summary;
    assert!(!s.fell, "the lockstep run fell: {s:?}");
    row(
        "lockstep: estimator per 1 kHz tick",
        &s.controller_us.estimator,
    );
    row(
        "lockstep: pattern generator per 200 Hz tick (CP + 2 QPs)",
        &s.mpc_tick_us,
    );
    row(
        "lockstep: whole-body IK + stabilizer per 1 kHz tick",
        &s.controller_us.wbik,
    );
    row(
        "lockstep: servo decision per 1 kHz tick",
        &s.controller_us.servo,
    );

    // The group's processes are `capstep node ...` of the running executable: run the capstep
    // command, not this benchmark, as the launcher.
    let dir = out("process-group");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_capstep"))
        .arg("run")
        .arg(root.join("scenarios/paper-push.toml"))
        .arg("--out")
        .arg(&dir)
        .stdout(std::process::Stdio::null())
        .status()
        .expect("capstep run");
    assert!(status.success(), "capstep run failed");
    let g: capstep_launch::runs::simrun::SimSummary =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary"))
            .expect("summary.json");
    let g = &g;
    row(
        "process group: pattern generator per 200 Hz tick",
        &g.mpc_tick_us,
    );
    row("process group: servo loop period", &g.servo_period_us);
    println!(
        "process group: servo missed ticks {} of {}; fell: {}; CAN frames missing {}",
        g.servo_missed_ticks, g.servo_period_us.count, g.fell, g.can_frames_missing
    );

    let (lone, missed) = lone_loop(10.0);
    row("machine alone: lone 1 kHz SCHED_FIFO loop period", &lone);
    println!("machine alone: missed ticks {missed} of {}", lone.count);
    println!(
        "servo p99 period / lone loop p99 period: {:.2}",
        g.servo_period_us.p99 / lone.p99.max(1e-9)
    );
}
