//! The walking group with a CPU hog (a benchmark, not a timed test): `capstep run
//! walk-in-place.toml` as a process group, alternately alone and with a thread busy-looping at
//! normal priority on one of the cores, two rounds each; the servo's period (median, p99, max)
//! and missed ticks of both in one run, then paper-push with the hog. Run with
//! `cargo bench -p capstep-launch --bench cpu_hog`; it prints its table and writes it to
//! `docs/results/cpu-hog.md`.

mod support;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use capstep_common::stats::Percentiles;
use capstep_launch::results::{Table, bullets, publish};
use capstep_launch::supervisor::launcher::{RealTimeTally, StealMeter};

const ROUNDS: usize = 2;

/// A thread spinning at normal priority on the last core until `stop`.
fn hog(stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let mut set = rustix::thread::CpuSet::new();
        set.set(cores - 1);
        if let Err(e) = rustix::thread::sched_setaffinity(None, &set) {
            eprintln!("the hog runs unpinned: {e}");
        }
        let mut n = 0u64;
        while !stop.load(Ordering::Relaxed) {
            n = std::hint::black_box(n.wrapping_add(1));
        }
        n
    })
}

/// Runs `scenario` as a group; returns the servo's periods \[us\] after its first second, its
/// missed ticks and whether the robot fell.
fn run(scenario: &str, tag: &str, round: usize, rt: &mut RealTimeTally) -> (Vec<f64>, u64, bool) {
    let (dir, out) = support::capstep_run(scenario, &format!("hog-{tag}-{round}"), &[], &[]);
    let summary = support::summary(&dir);
    let fell = !out.status.success() || summary["fell"] != false;
    let log = std::fs::read(dir.join("run.mcap")).unwrap_or_default();
    let periods = support::servo_periods(&log);
    let missed = summary["servo_missed_ticks"].as_u64().unwrap_or(0);
    rt.add(&format!("{tag} {}", round + 1), &dir);
    let _ = std::fs::remove_dir_all(&dir);
    (periods, missed, fell)
}

fn main() {
    let steal = StealMeter::start();
    let mut rt = RealTimeTally::default();
    let mut alone = (Vec::new(), 0, 0);
    let mut hogged = (Vec::new(), 0, 0);
    for round in 0..ROUNDS {
        for (with_hog, acc) in [(false, &mut alone), (true, &mut hogged)] {
            let stop = Arc::new(AtomicBool::new(false));
            let h = with_hog.then(|| hog(stop.clone()));
            let (p, missed, fell) = run(
                "walk-in-place.toml",
                if with_hog { "hog" } else { "alone" },
                round,
                &mut rt,
            );
            stop.store(true, Ordering::Relaxed);
            if let Some(h) = h {
                let _ = h.join();
            }
            acc.0.extend(p);
            acc.1 += missed;
            acc.2 += usize::from(fell);
        }
    }
    let mut t = Table::new(&[
        "servo period",
        "samples",
        "median",
        "p99",
        "max",
        "missed ticks",
        "falls or failed runs",
    ]);
    let mut p99 = [0.0; 2];
    for (i, (name, acc)) in [
        ("walking in place, alone", &mut alone),
        ("walking in place, with the hog", &mut hogged),
    ]
    .into_iter()
    .enumerate()
    {
        let p = Percentiles::of(&mut acc.0);
        p99[i] = p.p99;
        t.row([
            name.to_string(),
            p.count.to_string(),
            format!("{:.1} us", p.median),
            format!("{:.0} us", p.p99),
            format!("{:.0} us", p.max),
            acc.1.to_string(),
            format!("{} of {ROUNDS}", acc.2),
        ]);
    }
    let stop = Arc::new(AtomicBool::new(false));
    let h = hog(stop.clone());
    let (_, missed, fell) = run("paper-push.toml", "paper-push", 0, &mut rt);
    stop.store(true, Ordering::Relaxed);
    let _ = h.join();
    let notes = [
        format!("p99 with the hog / alone: {:.2}", p99[1] / p99[0].max(1e-9)),
        format!(
            "paper-push with the hog: {} (the servo missed {missed} ticks)",
            if fell { "fell" } else { "recovered" }
        ),
        rt.note(),
    ];
    let body = format!(
        "Walk-in-place as a group, {ROUNDS} rounds alone and {ROUNDS} with a thread busy-looping \
         at normal priority on the last core, alternating, the servo's periods after its first \
         second; then paper-push with the hog.\n\n{t}\n{}",
        bullets(&notes)
    );
    println!("{body}");
    publish(
        "cpu-hog",
        "The walking group with a CPU hog",
        "cargo bench -p capstep-launch --bench cpu_hog",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
