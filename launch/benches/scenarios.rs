//! The shipped walking scenarios' outcomes on the simulated robot with the whole controller
//! (`launch/scenarios/`, `capstep run --lockstep`), from each run's summary: whether and when it
//! fell, the steps taken, the largest CP error the MPC acted on, the largest footstep adjustment
//! and how far and how late the feet landed against the plan. Deterministic: any machine gives the
//! same outcomes. Run with `cargo bench -p capstep-launch --bench scenarios`; it writes
//! `docs/results/scenarios.md`.

use std::path::Path;

use capstep_launch::results::{Table, publish};
use capstep_launch::runs::simrun::{SimOptions, SimScenario, SimSummary, run_sim};
use capstep_launch::supervisor::launcher::StealMeter;

/// The walking scenarios, with what each shows.
const SCENARIOS: &[(&str, &str)] = &[
    ("walk", "ten straight steps"),
    ("walk-in-place", "stepping in place"),
    ("walk-stop", "a walk stopped on command"),
    ("walk-turn", "a turning footstep walk"),
    ("walk-circle", "a velocity walk around a circle"),
    ("walk-velocity", "velocity commands"),
    ("walk-footsteps", "a footstep list"),
    ("paper-push", "the paper's three pushes (Figure 9)"),
    ("paper-push-no-adjust", "the same, footstep adjustment off"),
    ("push-turning", "a push while turning"),
    ("paper-debris", "the paper's debris, blind (Figure 11)"),
];

fn summary(scenario: &SimScenario, out: &Path) -> SimSummary {
    run_sim(
        scenario,
        &SimOptions {
            lockstep: true,
            out: out.to_path_buf(),
            log: false,
            plots: false,
            dump_qp: None,
        },
    )
    .unwrap_or_else(|e| panic!("{}: {e}", scenario.name))
    .summary
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let scratch =
        std::env::temp_dir().join(format!("capstep-bench-scenarios-{}", std::process::id()));
    let steal = StealMeter::start();
    let mut t = Table::new(&[
        "scenario",
        "what",
        "outcome",
        "steps",
        "largest CP error",
        "largest footstep adjustment",
        "touchdowns: largest miss, time error",
    ]);
    let mut runs: Vec<(SimScenario, String)> = SCENARIOS
        .iter()
        .map(|(name, what)| {
            let s = SimScenario::load(&root.join(format!("{name}.toml")))
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            (s, what.to_string())
        })
        .collect();
    // The stabilizer's share of the debris: the same walk without its damping control.
    let mut no_stabilizer = runs
        .iter()
        .find(|(s, _)| s.name == "paper-debris")
        .expect("paper-debris")
        .0
        .clone();
    no_stabilizer.walking.stabilizer.force_damping_gain = 0.0;
    no_stabilizer.walking.stabilizer.torque_damping_gain = 0.0;
    runs.push((
        no_stabilizer,
        "the same, the stabilizer's gains at 0".to_string(),
    ));
    let mut bus_loads = std::collections::BTreeMap::new();
    for (k, (scenario, what)) in runs.iter().enumerate() {
        let s = summary(scenario, &scratch.join(k.to_string()));
        // The channels' loads come from the DBC and the layout, not from the run.
        assert!(
            bus_loads.is_empty() || bus_loads == s.bus_load,
            "{}: bus loads {:?} differ from {bus_loads:?}",
            scenario.name,
            s.bus_load
        );
        bus_loads.clone_from(&s.bus_load);
        let outcome = match s.fell_at_s {
            Some(at) => format!("fell at {at:.1} s"),
            None => "no fall".to_string(),
        };
        let td = &s.touchdown_error;
        t.row([
            format!("`{}`", scenario.name),
            what.clone(),
            outcome,
            s.steps_taken.to_string(),
            format!("{:.3} m", s.max_cp_error_m),
            format!("{:.3} m", s.footstep_adjustment_max_m),
            format!(
                "{:.1} mm, {:.0} ms (of {})",
                td.max_m * 1e3,
                td.max_time_error_s * 1e3,
                td.count
            ),
        ]);
        println!("{}", t.to_string().lines().last().unwrap_or(""));
    }
    let _ = std::fs::remove_dir_all(&scratch);
    let loads = bus_loads
        .iter()
        .map(|(c, l)| format!("{c} {:.1} %", l * 100.0))
        .collect::<Vec<_>>()
        .join(", ");
    let body = format!(
        "The walking scenarios of `launch/scenarios/` (the bench's list), as \
         `capstep run --lockstep` runs them, \
         from its summary (`fell_at_s`, `steps_taken`, `max_cp_error_m`, \
         `footstep_adjustment_max_m`, `touchdown_error`). The CP error is the filtered error the \
         MPC acted on, taken against the support; a touchdown's miss is the step taken against \
         the step planned, its time error the true touchdown less the planned one.\n\n{t}\n\
         - the CAN channels' loads at the DBC's cycle times, worst-case bit stuffing (`bus_load`): \
         {loads}\n"
    );
    println!("{body}");
    publish(
        "scenarios",
        "Scenario results",
        "cargo bench -p capstep-launch --bench scenarios",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
