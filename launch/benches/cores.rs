//! Where the 1 kHz chain runs (a benchmark, not a timed test). In each round, alternating: three
//! 1 kHz SCHED_FIFO sleep loops free to move between the cores, the same three on the last core;
//! `capstep run walk-in-place.toml`'s group as shipped (no process pinned), the same with the 1 kHz
//! chain (simulator, can-io, estimator, wbik, servo) on the last core and the rest on the others,
//! and with the simulator alone on the last core (profiles' `cpus`). The missed ticks and the
//! p99 period of the loops and of the servo, pooled over the rounds, and the groups' falls. Rounds: `CAPSTEP_ROUNDS` (2). Each round runs quiet and under emulated steal of half of
//! every CPU (a SCHED_FIFO 99 thread per CPU spinning in bursts, as a hypervisor that takes the
//! CPUs away would). Run with `cargo bench -p capstep-launch --bench cores`; it writes
//! `docs/results/cores.md`.

mod support;

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use capstep_common::stats::Percentiles;
use capstep_launch::results::{Table, publish};
use capstep_launch::runs::group::{group_duration, group_profile, read_segments, summary_from_log};
use capstep_launch::runs::simrun::SimScenario;
use capstep_launch::supervisor::contention::{Contention, ENV_STEAL};
use capstep_launch::supervisor::launcher::{RealTimeTally, StealMeter};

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
    let periods = support::servo_periods(log);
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
    steal: Option<f64>,
    tag: &str,
    last: Option<usize>,
    on_last: impl Fn(&str) -> bool,
    rt: &mut RealTimeTally,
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
        .envs(steal.map(|f| (ENV_STEAL, f.to_string())))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .expect("capstep runs");
    let wall = started.elapsed().as_secs_f64();
    let log = read_segments(&dir.join("run.mcap")).unwrap_or_default();
    let mut r = servo(&log, scenario, wall);
    r.2 |= !status.success();
    if steal.is_none() {
        rt.add(tag, &dir);
    }
    let _ = std::fs::remove_dir_all(&dir);
    r
}

/// The emulated steal of the second condition.
const STEAL: f64 = 0.5;

fn main() {
    let rounds = support::count_from_env("CAPSTEP_ROUNDS", 2);
    let scenario = SimScenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/walk-in-place.toml"),
    )
    .expect("scenario");
    let columns = [
        "loops free",
        "loops on one core",
        "group unpinned (shipped)",
        "chain on one core",
        "simulator alone on one core",
    ];
    let last = std::thread::available_parallelism().map_or(1, |n| n.get()) - 1;
    let host = StealMeter::start();
    let mut rt = RealTimeTally::default();
    // Per condition and column: missed ticks, falls, periods.
    let mut cells: [[(u64, usize, Vec<f64>); 5]; 2] = Default::default();
    for round in 0..rounds {
        for (c, steal) in [None, Some(STEAL)].into_iter().enumerate() {
            for (i, cell) in cells[c].iter_mut().enumerate() {
                let tag = format!("{c}-{i}-{round}");
                let (p, missed, fell) = match i {
                    0 | 1 => {
                        // The launcher takes the emulated share during a group's run; the loops
                        // alone take it here.
                        let _contention = steal.map(|f| {
                            Contention::start(f, capstep_launch::supervisor::contention::VM_BURSTS)
                                .expect("contention")
                        });
                        let (p, m) = loops((i == 1).then_some(last));
                        (p, m, false)
                    }
                    2 => group(&scenario, steal, &tag, None, |_| false, &mut rt),
                    3 => group(
                        &scenario,
                        steal,
                        &tag,
                        Some(last),
                        |node| CHAIN.contains(&node),
                        &mut rt,
                    ),
                    _ => group(
                        &scenario,
                        steal,
                        &tag,
                        Some(last),
                        |node| node == "sim",
                        &mut rt,
                    ),
                };
                println!(
                    "round {round}, steal {:.0} %: {:<28} missed {missed:>6}{}",
                    steal.unwrap_or(0.0) * 100.0,
                    columns[i],
                    if fell { "  FELL" } else { "" }
                );
                cell.0 += missed;
                cell.1 += usize::from(fell);
                cell.2.extend(p);
            }
        }
    }
    let mut header = vec!["condition"];
    header.extend(columns);
    let mut t = Table::new(&header);
    for (c, name) in ["quiet".to_string(), format!("`CAPSTEP_STEAL={STEAL}`")]
        .into_iter()
        .enumerate()
    {
        let mut row = vec![name];
        for (i, (missed, fell, periods)) in cells[c].iter_mut().enumerate() {
            let p = Percentiles::of(periods);
            row.push(if i < 2 {
                format!("{missed} (p99 {:.0} us)", p.p99)
            } else {
                format!("{missed} (p99 {:.0} us), {fell} falls", p.p99)
            });
        }
        t.row(row);
    }
    let body = format!(
        "Missed ticks of the periodic threads, pooled over {rounds} rounds, alternating in one run: \
         {LOOPS} 1 kHz SCHED_FIFO sleep loops of {LOOP_S} s free to move and on the last core, \
         and the servo of `capstep run walk-in-place.toml`'s group unpinned as shipped, with the \
         1 kHz chain (simulator, can-io, estimator, wbik, servo) on the last core, and with the \
         simulator alone on it; quiet and under emulated steal (`CAPSTEP_STEAL`, a SCHED_FIFO 99 \
         spinner per CPU). A cell: the missed ticks over the rounds (the {LOOPS} loops have {} ticks a round \
         together, a group's servo one a millisecond of its run), and the p99 of the periods (the \
         servo's after its first second).\n\n{t}\n- quiet, {}\n",
        (LOOP_S * 1000.0) as usize * LOOPS,
        rt.note()
    );
    println!("{body}");
    publish(
        "cores",
        "Cores",
        "cargo bench -p capstep-launch --bench cores",
        host.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
