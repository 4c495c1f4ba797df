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
//! Run with `cargo bench -p capstep-launch --bench closed_loop`; it prints its table and writes it
//! to `docs/results/closed-loop.md`, and the two runs' directories under `target/bench-closed-loop/`.

mod support;

use std::path::{Path, PathBuf};

use capstep_common::stats::Percentiles;
use capstep_launch::results::{Table, bullets, publish};
use capstep_launch::runs::group::{RunMode, run};
use capstep_launch::runs::simrun::SimScenario;
use capstep_launch::supervisor::launcher::{RealTimeTally, StealMeter};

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
    let steal = StealMeter::start();
    let mut t = Table::of_percentiles("measure");

    let lockstep = run(&scenario, RunMode::Lockstep, &out("lockstep"), None).expect("lockstep run");
    let s = &lockstep.summary;
    assert!(!s.fell, "the lockstep run fell: {s:?}");
    t.percentiles(
        "lockstep: estimator per 1 kHz tick",
        &s.controller_us.estimator,
        1,
        "us",
    )
    .percentiles(
        "lockstep: pattern generator per 200 Hz tick (CP control + both QPs)",
        &s.mpc_tick_us,
        1,
        "us",
    )
    .percentiles(
        "lockstep: whole-body IK with the stabilizer per 1 kHz tick",
        &s.controller_us.wbik,
        1,
        "us",
    )
    .percentiles(
        "lockstep: servo decision per 1 kHz tick",
        &s.controller_us.servo,
        1,
        "us",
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
    t.percentiles(
        "process group: pattern generator per 200 Hz tick, in its process",
        &g.mpc_tick_us,
        1,
        "us",
    )
    .percentiles(
        "process group: servo loop period",
        &g.servo_period_us,
        1,
        "us",
    );
    let (lone, missed) = lone_loop(10.0);
    t.percentiles(
        "machine alone: lone 1 kHz SCHED_FIFO loop period",
        &lone,
        1,
        "us",
    );
    let notes = [
        format!(
            "servo p99 period in the group / the lone loop's: {:.2}",
            g.servo_period_us.p99 / lone.p99.max(1e-9)
        ),
        format!(
            "pattern generator's median in its process / in lockstep: {:.1}x",
            g.mpc_tick_us.median / s.mpc_tick_us.median.max(1e-9)
        ),
        format!(
            "missed ticks: the servo {} of {}, the lone loop {missed} of {}",
            g.servo_missed_ticks, g.servo_period_us.count, lone.count
        ),
        {
            let mut rt = RealTimeTally::default();
            rt.add("the group", &dir);
            rt.note()
        },
        format!(
            "the group {} the pushes; CAN frames missing: {}",
            if g.fell { "fell during" } else { "recovered" },
            g.can_frames_missing
        ),
    ];
    let body = format!(
        "`{}` ({} s simulated) in lockstep, then `capstep run` of the same scenario as a process \
         group, then a lone 1 kHz SCHED_FIFO sleep loop with nothing else running, for scale; one \
         run.\n\n{t}\n{}",
        scenario.name,
        scenario.duration_s,
        bullets(&notes)
    );
    println!("{body}");
    publish(
        "closed-loop",
        "The closed loop on the paper-push scenario",
        "cargo bench -p capstep-launch --bench closed_loop",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
