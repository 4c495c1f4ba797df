//! Every QP the pattern generator solved in the shipped scenarios, re-solved from its dump
//! (`--dump-qp`) by Clarabel: the active-set solver's objective within 1e-6 relative of
//! Clarabel's, and its solution within 1e-9 of every constraint. The LIPM scenarios of
//! `capstep pattern` and the robot's paper-push and walk scenarios in lockstep.

use std::path::{Path, PathBuf};

use capstep_common::mpc::DenseQp;
use capstep_launch::runs::simrun::{SimOptions, SimScenario, run_sim};
use capstep_tests::{load_scenario, scenario_path};
use serde::Deserialize;

#[derive(Deserialize)]
struct Line {
    tick: u64,
    axis: String,
    horizon: usize,
    solver: String,
    solution: Vec<f64>,
    status: String,
    #[serde(flatten)]
    qp: DenseQp,
}

fn dump_path(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("qp-dumps");
    std::fs::create_dir_all(&d).expect("dir");
    d.join(name)
}

/// Checks every line of `dump`; returns how many QPs were compared and how many had an active
/// constraint.
fn cross_check(dump: &Path) -> (usize, usize) {
    let text = std::fs::read_to_string(dump).expect("dump");
    let (mut compared, mut constrained) = (0, 0);
    for line in text.lines() {
        let l: Line = serde_json::from_str(line).expect("dump line");
        assert_eq!(l.solver, "active-set");
        assert_eq!(l.horizon, 15);
        if l.status != "Solved" {
            continue;
        }
        let reference =
            l.qp.solve_with_clarabel()
                .expect("Clarabel solves the dumped QP");
        let (fast, slow) = (l.qp.objective(&l.solution), l.qp.objective(&reference));
        assert!(
            (fast - slow).abs() <= 1e-6 * slow.abs().max(1.0),
            "{} tick {} {}: objective {fast} vs Clarabel {slow}",
            dump.display(),
            l.tick,
            l.axis
        );
        let violation = l.qp.max_violation(&l.solution);
        assert!(
            violation <= 1e-9,
            "{} tick {} {}: a row violated by {violation}",
            dump.display(),
            l.tick,
            l.axis
        );
        // A constraint is active when the solution lies on it.
        constrained += usize::from(l.qp.tightest_row(&l.solution) > -1e-7);
        compared += 1;
    }
    (compared, constrained)
}

#[test]
fn every_lipm_qp_matches_clarabel() {
    for name in ["paper-push-lipm.toml", "paper-fig7.toml"] {
        let scenario = load_scenario(name);
        let dump = dump_path(&format!("{name}.jsonl"));
        let out = dump_path(&format!("{name}-out"));
        capstep_launch::runs::pattern::run_pattern(&scenario, &out, Some(&dump))
            .expect("pattern run");
        let ticks =
            (scenario.duration_s / scenario.params.timing.control_period_s).round() as usize;
        let (compared, constrained) = cross_check(&dump);
        assert!(
            compared >= 2 * ticks - 2,
            "{name}: {compared} of {} QPs solved",
            2 * ticks
        );
        assert!(
            constrained > compared / 20,
            "{name}: {constrained} constrained QPs"
        );
    }
}

#[test]
fn every_robot_qp_matches_clarabel() {
    for name in ["paper-push.toml", "walk.toml"] {
        let scenario = SimScenario::load(&scenario_path(name)).expect("scenario");
        let dump = dump_path(&format!("robot-{name}.jsonl"));
        let run = run_sim(
            &scenario,
            &SimOptions {
                log: true,
                plots: true,
                lockstep: true,
                out: dump_path(&format!("robot-{name}-out")),
                dump_qp: Some(dump.clone()),
            },
        )
        .expect("run");
        assert!(!run.summary.fell, "{name} fell");
        assert_eq!(run.summary.mpc_solver, "active-set");
        let (compared, constrained) = cross_check(&dump);
        let plans = (run.summary.simulated_s / 0.005) as usize;
        assert!(
            compared + 4 >= 2 * plans,
            "{name}: {compared} QPs for {plans} plans"
        );
        assert!(constrained > 0, "{name}: no constrained QP");
    }
}
