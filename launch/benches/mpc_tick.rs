//! Benchmark of one 200 Hz pattern-generator tick (both axes' QP build and solve, CP control,
//! footstep bookkeeping), measured on every tick of the paper's push scenario in closed loop:
//! the active-set solver and Clarabel, each with footstep adjustment (N = 15, m = 2) and without
//! (N = 15, m = 0), and the active-set solver on a walk that turns all along (`turn-lipm.toml`:
//! the MPC in each support's frame, turned regions and step bounds as inner boxes), interleaved
//! in the same run.
//!
//! `cargo bench -p capstep-launch --bench mpc_tick` prints median, p99 and max per configuration,
//! the ratios Clarabel / active-set and turning / straight, and the machine, and writes them to
//! `docs/results/mpc-tick.md`.

use std::path::PathBuf;

use capstep_common::params::QpSolverKind;
use capstep_common::stats::Percentiles;
use capstep_launch::results::{Table, bullets, publish};
use capstep_launch::runs::offline;
use capstep_launch::runs::scenario::Scenario;

const ROUNDS: usize = 5;

/// Per-tick wall times of one closed-loop run \[us\].
fn run_tick_samples(scenario: &Scenario) -> Vec<f64> {
    match offline::run(scenario, None) {
        Ok(run) => run.tick_us,
        Err(e) => {
            eprintln!("mpc_tick: {e}");
            std::process::exit(1);
        }
    }
}

fn load(name: &str) -> Scenario {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(name);
    match Scenario::load(&path) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("mpc_tick: {e}");
            std::process::exit(1);
        }
    }
}

fn main() {
    // `cargo bench` passes --bench; a filter argument is accepted and ignored.
    let scenario = load("paper-push-lipm.toml");
    let turning = load("turn-lipm.toml");
    // Without adjustment the robot falls at the third push; the run stops half a second later.
    let configs: Vec<(String, Scenario)> = [QpSolverKind::ActiveSet, QpSolverKind::Clarabel]
        .into_iter()
        .flat_map(|solver| {
            [true, false].map(|adjust| {
                let mut s = scenario.clone();
                s.params.mpc.solver = solver;
                s.params.mpc.footstep_adjustment = adjust;
                let m = if adjust {
                    "adjustment, N=15 m=2"
                } else {
                    "fixed feet, N=15 m=0"
                };
                (format!("{} ({m})", solver.name()), s)
            })
        })
        .chain(std::iter::once((
            "active-set, turning (adjustment, N=15 m=2)".to_string(),
            turning.clone(),
        )))
        .collect();
    let steal = capstep_launch::supervisor::launcher::StealMeter::start();
    // Warm up caches and the allocator.
    for (_, s) in &configs {
        let _ = run_tick_samples(s);
    }
    let mut samples = vec![Vec::new(); configs.len()];
    for _ in 0..ROUNDS {
        for (k, (_, s)) in configs.iter().enumerate() {
            samples[k].extend(run_tick_samples(s));
        }
    }
    let p: Vec<Percentiles> = samples.iter_mut().map(|v| Percentiles::of(v)).collect();
    println!(
        "pattern-generator tick (both axes: QP build + solve, CP control), {} s of the push scenario and {} s of the turning walk x {ROUNDS}",
        scenario.duration_s, turning.duration_s
    );
    println!(
        "machine: {}",
        capstep_launch::results::machine_description()
    );
    let mut table = Table::of_percentiles("configuration");
    for ((name, _), p) in configs.iter().zip(&p) {
        table.percentiles(name, p, 1, "us");
    }
    let mut ratios = Vec::new();
    for (k, what) in [(0, "with adjustment"), (1, "fixed feet")] {
        ratios.push(format!(
            "Clarabel / active-set, {what}: median {:.1}x, p99 {:.1}x",
            p[k + 2].median / p[k].median,
            p[k + 2].p99 / p[k].p99
        ));
    }
    ratios.push(format!(
        "turning, unpushed / straight with the pushes (active-set, adjustment): median {:.2}x, p99 {:.2}x",
        p[4].median / p[0].median,
        p[4].p99 / p[0].p99
    ));
    ratios.push(format!(
        "share of the 5 ms period at p99 (active-set, adjustment): {:.2} %",
        p[0].p99 / 5000.0 * 100.0
    ));
    println!("{table}");
    for r in &ratios {
        println!("{r}");
    }
    let body = format!(
        "One 200 Hz pattern-generator tick (both axes: QP build and solve, CP control, footstep \
         bookkeeping) on every tick of `paper-push-lipm.toml` ({} s) and `turn-lipm.toml` ({} s) in \
         closed loop, {ROUNDS} rounds, the configurations interleaved.\n\n{table}\n{}\n",
        scenario.duration_s,
        turning.duration_s,
        bullets(&ratios)
    );
    publish(
        "mpc-tick",
        "The MPC tick",
        "cargo bench -p capstep-launch --bench mpc_tick",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
