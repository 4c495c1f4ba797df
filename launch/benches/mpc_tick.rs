//! Benchmark of one 200 Hz pattern-generator tick (both axes' QP build and Clarabel solve, CP
//! control, footstep bookkeeping), measured on every tick of the paper's push scenario in closed
//! loop, with footstep adjustment (N = 15, m = 2) and without (N = 15, m = 0) in the same run.
//!
//! `cargo bench -p capstep-launch --bench mpc_tick` prints median, p99 and max per configuration,
//! the ratio of the medians, and the machine.

use std::path::PathBuf;

use capstep_common::stats::Percentiles;
use capstep_launch::offline;
use capstep_launch::scenario::Scenario;

const ROUNDS: usize = 5;

/// Per-tick wall times of one closed-loop run [us].
fn run_tick_samples(scenario: &Scenario) -> Vec<f64> {
    match offline::run(scenario, None) {
        Ok(run) => run.tick_us,
        Err(e) => {
            eprintln!("mpc_tick: {e}");
            std::process::exit(1);
        }
    }
}

fn main() {
    // `cargo bench` passes --bench; a filter argument is accepted and ignored.
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/paper-push-lipm.toml");
    let scenario = match Scenario::load(&path) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("mpc_tick: {e}");
            std::process::exit(1);
        }
    };
    // Without adjustment the robot falls at the third push; the run stops half a second later.
    let mut fixed = scenario.clone();
    fixed.params.mpc.footstep_adjustment = false;
    // Warm up caches and the allocator.
    let _ = run_tick_samples(&scenario);

    let mut with = Vec::new();
    let mut without = Vec::new();
    for _ in 0..ROUNDS {
        with.extend(run_tick_samples(&scenario));
        without.extend(run_tick_samples(&fixed));
    }
    let a = Percentiles::of(&mut with);
    let b = Percentiles::of(&mut without);
    println!(
        "pattern-generator tick (both axes: QP build + Clarabel solve), {} s of the push scenario x {ROUNDS}",
        scenario.duration_s
    );
    println!("machine: {}", capstep_launch::machine_description());
    println!(
        "{:<34} {:>8} {:>10} {:>10} {:>10}",
        "configuration", "ticks", "median us", "p99 us", "max us"
    );
    for (name, p) in [
        ("footstep adjustment (N=15, m=2)", a),
        ("fixed footsteps (N=15, m=0)", b),
    ] {
        println!(
            "{:<34} {:>8} {:>10.1} {:>10.1} {:>10.1}",
            name, p.count, p.median, p.p99, p.max
        );
    }
    println!(
        "median ratio adjustment / fixed: {:.2}",
        a.median / b.median
    );
    println!(
        "share of the 5 ms period at p99: {:.1} %",
        a.p99 / 5000.0 * 100.0
    );
}
