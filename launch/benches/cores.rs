//! Where the 1 kHz chain runs (a benchmark, not a timed test). In each round, alternating: three
//! 1 kHz SCHED_FIFO sleep loops free to move between the cores, the same three on the last core;
//! `capstep run walk-in-place.toml`'s group as shipped (no process pinned), the same with the 1 kHz
//! chain (simulator, can-io, estimator, wbik, servo) on the last core and the rest on the others,
//! and with the simulator alone on the last core (profiles' `cpus`). The period (median, p99,
//! max) and missed ticks of the loops and of the servo, pooled over the rounds, and the groups'
//! falls. Rounds: `CAPSTEP_ROUNDS` (3). With `CAPSTEP_STEAL=F` (0 to 0.9), a SCHED_FIFO 99 thread
//! on every CPU spins for a share F of the time in bursts of 1.5-4.5 ms, as a hypervisor that takes
//! the CPUs away would. Run with `cargo bench -p capstep-launch --bench cores`.

mod support;

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use capstep_common::stats::Percentiles;
use capstep_launch::runs::group::{group_duration, group_profile, read_segments, summary_from_log};
use capstep_launch::runs::simrun::SimScenario;
use capstep_launch::supervisor::contention::Contention;

const LOOPS: usize = 3;
/// The nodes of the 1 kHz chain in the walking group.
const CHAIN: [&str; 5] = ["sim", "can-io", "estimator", "wbik", "servo"];
const LOOP_S: f64 = 3.0;

/// Periods \[us\] and missed ticks of `LOOPS` threads sleeping to 1 ms deadlines at SCHED_FIFO 85
/// (the servo's priority) for `LOOP_S`, all on CPU `on` if given.
fn loops(on: Option<usize>) -> (Vec<f64>, u64) {
    let threads: Vec<_> = (0..LOOPS)
        .map(|_| std::thread::spawn(move || support::sleep_loop(85, LOOP_S, on)))
        .collect();
    threads
        .into_iter()
        .map(|t| t.join().expect("loop thread"))
        .fold((Vec::new(), 0), |(mut p, m), (q, n)| {
            p.extend(q);
            (p, m + n)
        })
}

/// The servo's periods \[us\] after its first second, its missed ticks and whether the robot fell,
/// of the group whose log is `log`.
fn servo(log: &[u8], scenario: &SimScenario, wall_s: f64) -> (Vec<f64>, u64, bool) {
    let periods = capstep_record::read_topic(log, &capstep_msg::topics::SERVO_STATUS)
        .map(|s| s.iter().skip(1000).map(|m| m.msg.period_us).collect())
        .unwrap_or_default();
    let summary = capstep_launch::runs::outcome::RunSamples::of_log(log)
        .map_err(capstep_launch::runs::group::RunError::from)
        .and_then(|samples| summary_from_log(log, &samples, scenario, wall_s));
    match summary {
        Ok(s) => (periods, s.servo_missed_ticks, s.fell),
        Err(e) => {
            eprintln!("no summary: {e}");
            (periods, 0, true)
        }
    }
}

/// `capstep run`'s group of `scenario` (`capstep launch` of its profile), with the processes whose
/// node `on_last` names pinned to CPU `last` and the others to the CPUs below it; `last` None: no
/// process pinned, as shipped.
fn group(
    scenario: &SimScenario,
    tag: &str,
    last: Option<usize>,
    on_last: impl Fn(&str) -> bool,
) -> (Vec<f64>, u64, bool) {
    let dir = std::env::temp_dir().join(format!("capstep-bench-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut profile = group_profile(scenario, None);
    if let Some(last) = last {
        for p in &mut profile.processes {
            p.cpus = if on_last(p.node.name()) {
                vec![last]
            } else {
                (0..last).collect()
            };
        }
    }
    capstep_launch::runs::group::write_group(scenario, &dir, &profile).expect("group files");
    let started = Instant::now();
    let status = Command::new(env!("CARGO_BIN_EXE_capstep"))
        .arg("launch")
        .arg(dir.join("profile.toml"))
        .arg("--duration")
        .arg(group_duration(scenario).as_secs_f64().to_string())
        .arg("--out")
        .arg(&dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .expect("capstep runs");
    let wall = started.elapsed().as_secs_f64();
    let log = read_segments(&dir.join("run.mcap")).unwrap_or_default();
    let mut r = servo(&log, scenario, wall);
    r.2 |= !status.success();
    let _ = std::fs::remove_dir_all(&dir);
    r
}

fn main() {
    println!(
        "where the 1 kHz chain runs; machine: {}",
        capstep_launch::results::machine_description()
    );
    let rounds: usize = std::env::var("CAPSTEP_ROUNDS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(3);
    let scenario = SimScenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/walk-in-place.toml"),
    )
    .expect("scenario");
    // Per row: periods, missed ticks, falls.
    let mut rows: [(&str, Vec<f64>, u64, usize); 5] = [
        ("3 loops, free to move", Vec::new(), 0, 0),
        ("3 loops, on the last core", Vec::new(), 0, 0),
        ("walking group: servo, unpinned (shipped)", Vec::new(), 0, 0),
        ("walking group: servo, chain on one core", Vec::new(), 0, 0),
        (
            "walking group: servo, sim alone on a core",
            Vec::new(),
            0,
            0,
        ),
    ];
    let last = std::thread::available_parallelism().map_or(1, |n| n.get()) - 1;
    if let Ok(share) = std::env::var(capstep_launch::supervisor::contention::ENV_STEAL) {
        println!("emulated steal: {share} of every CPU");
    }
    for round in 0..rounds {
        for (i, row) in rows.iter_mut().enumerate() {
            let (p, missed, fell) = match i {
                0 | 1 => {
                    // The launcher takes CAPSTEP_STEAL's share during a group's run; the loops
                    // alone take it here.
                    let _contention = Contention::from_env().expect("CAPSTEP_STEAL");
                    let (p, m) = loops((i == 1).then_some(last));
                    (p, m, false)
                }
                2 => group(&scenario, &format!("shipped-{round}"), None, |_| false),
                3 => group(&scenario, &format!("chain-{round}"), Some(last), |node| {
                    CHAIN.contains(&node)
                }),
                _ => group(
                    &scenario,
                    &format!("sim-alone-{round}"),
                    Some(last),
                    |node| node == "sim",
                ),
            };
            println!(
                "round {round}: {:<42} missed {missed:>6}{}",
                row.0,
                if fell { "  FELL" } else { "" }
            );
            row.1.extend(p);
            row.2 += missed;
            row.3 += usize::from(fell);
        }
    }
    println!(
        "{:<42} {:>7} {:>9} {:>9} {:>9} {:>7} {:>5}",
        "period [us]", "samples", "median", "p99", "max", "missed", "fell"
    );
    for (name, periods, missed, fell) in &mut rows {
        let p = Percentiles::of(periods);
        println!(
            "{name:<42} {:>7} {:>9.1} {:>9.1} {:>9.1} {:>7} {:>5}",
            p.count, p.median, p.p99, p.max, missed, fell
        );
    }
}
