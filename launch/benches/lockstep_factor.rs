//! The lockstep real-time factor (a benchmark, not a timed test): simulated time over wall time
//! of whole `capstep run --lockstep` runs (the loop, the summary, the plots and the log), on
//! paper-push and walk, with the log and plots as `capstep run` writes them and without either
//! (as `capstep envelope` runs them). Five rounds, the four cases interleaved in each, so that
//! the machine's drift falls on all alike; median and spread (min-max) per case. Writes its table
//! to `docs/results/lockstep-factor.md`. Rounds: `CAPSTEP_ROUNDS` (5). Run with
//! `cargo bench -p capstep-launch --bench lockstep_factor`.

use std::path::Path;
use std::time::Instant;

use capstep_common::stats::Percentiles;
use capstep_launch::results::{Table, publish};
use capstep_launch::runs::simrun::{SimOptions, SimScenario, run_sim};
use capstep_launch::supervisor::launcher::StealMeter;

const SCENARIOS: [&str; 2] = ["paper-push", "walk"];
/// (name, log, plots)
const OUTPUTS: [(&str, bool, bool); 2] = [("log and plots", true, true), ("no log", false, false)];

fn main() {
    let rounds: usize = std::env::var("CAPSTEP_ROUNDS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(5);
    let machine = capstep_launch::results::machine_description();
    println!("lockstep real-time factor, {rounds} rounds; machine: {machine}");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scenarios: Vec<SimScenario> = SCENARIOS
        .iter()
        .map(|name| {
            let path = root.join(format!("scenarios/{name}.toml"));
            SimScenario::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        })
        .collect();
    let steal = StealMeter::start();
    let mut factors = vec![vec![Vec::new(); OUTPUTS.len()]; SCENARIOS.len()];
    let mut log_mb = vec![0.0; SCENARIOS.len()];
    for round in 0..rounds {
        for (i, scenario) in scenarios.iter().enumerate() {
            for (j, &(what, log, plots)) in OUTPUTS.iter().enumerate() {
                let out = std::env::temp_dir().join(format!(
                    "capstep-bench-factor-{}-{j}-{}",
                    SCENARIOS[i],
                    std::process::id()
                ));
                let _ = std::fs::remove_dir_all(&out);
                let t0 = Instant::now();
                let run = run_sim(
                    scenario,
                    &SimOptions {
                        log,
                        plots,
                        lockstep: true,
                        out: out.clone(),
                        dump_qp: None,
                    },
                )
                .expect("run");
                let factor = run.summary.simulated_s / t0.elapsed().as_secs_f64();
                if let Some(mcap) = &run.mcap {
                    log_mb[i] = std::fs::metadata(mcap).map_or(0.0, |m| m.len() as f64 / 1e6);
                }
                println!(
                    "round {round}: {:<11} {what:<14} {factor:6.1}x",
                    SCENARIOS[i]
                );
                factors[i][j].push(factor);
                let _ = std::fs::remove_dir_all(&out);
            }
        }
    }
    let mut table = Table::new(&[
        "scenario",
        "simulated",
        "outputs",
        "median",
        "min",
        "max",
        "log",
    ]);
    for (i, scenario) in scenarios.iter().enumerate() {
        for (j, &(what, log, _)) in OUTPUTS.iter().enumerate() {
            let f = &factors[i][j];
            let p = Percentiles::of(&mut f.clone());
            let (lo, hi) = f.iter().fold((f64::INFINITY, 0.0_f64), |(lo, hi), &x| {
                (lo.min(x), hi.max(x))
            });
            table.row([
                SCENARIOS[i].to_string(),
                format!("{:.0} s", scenario.duration_s),
                what.to_string(),
                format!("{:.1}x", p.median),
                format!("{lo:.1}x"),
                format!("{hi:.1}x"),
                if log {
                    format!("{:.1} MB", log_mb[i])
                } else {
                    "none".into()
                },
            ]);
        }
    }
    println!("\n{table}");
    let body = format!(
        "Simulated time over wall time of whole lockstep runs (`run_sim`: the loop, the summary, \
         the plots and the log where asked for), {rounds} rounds with the cases interleaved.\n\n{table}"
    );
    publish(
        "lockstep-factor",
        "Lockstep real-time factor",
        "cargo bench -p capstep-launch --bench lockstep_factor",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
