//! The push envelope of the shipped configuration (a measurement, deterministic: any machine gives
//! the same figures, only the run time differs): `capstep envelope`'s standard sweep backward,
//! forward and to the left, on the simulated robot in lockstep (`push-envelope.toml`) and on the
//! ideal LIPM (`push-envelope-lipm.toml`), with the variants of the controller that its design
//! notes compare, and each robot cell against the LIPM with the robot's dead zone and the
//! capturability bound; then the robot as shipped every 45 degrees. Run with
//! `cargo bench -p capstep-launch --bench envelope`; it writes `docs/results/envelope.md`.

use std::path::Path;
use std::time::Instant;

use capstep_common::params::{InitialState, WalkingParams};
use capstep_launch::experiments::envelope::{Envelope, Logs, Plant, Sweep, sweep};
use capstep_launch::results::{Table, bullets, publish};
use capstep_launch::supervisor::launcher::StealMeter;

/// A row: its label, the scenario file, and the change to the file's parameters (given the robot
/// scenario's, for a LIPM row that takes one of the robot's values).
struct Row {
    label: &'static str,
    file: &'static str,
    change: fn(&mut WalkingParams, &WalkingParams),
    /// Measured sideways too (the variants of the fore-aft mechanisms are not).
    sideways: bool,
}

const ROWS: &[Row] = &[
    Row {
        label: "LIPM, `measured`",
        file: "push-envelope-lipm.toml",
        change: |_, _| {},
        sideways: true,
    },
    Row {
        label: "LIPM, `measured`, the robot's dead zone",
        file: "push-envelope-lipm.toml",
        change: |p, robot| p.cp.dead_zone_m = robot.cp.dead_zone_m,
        sideways: true,
    },
    Row {
        label: "LIPM, plan",
        file: "push-envelope-lipm.toml",
        change: |p, _| p.mpc.initial_state = InitialState::Plan,
        sideways: true,
    },
    Row {
        label: "robot, as shipped",
        file: "push-envelope.toml",
        change: |_, _| {},
        sideways: true,
    },
    Row {
        label: "robot, massless legs (`model.swing_leg_cmp_gain_s2 = 0`)",
        file: "push-envelope.toml",
        change: |p, _| p.model.swing_leg_cmp_gain_s2 = 0.0,
        sideways: false,
    },
    Row {
        label: "robot, the fitted leg share (`model.swing_leg_cmp_gain_s2 = 0.007`)",
        file: "push-envelope.toml",
        change: |p, _| p.model.swing_leg_cmp_gain_s2 = 0.007,
        sideways: false,
    },
    Row {
        label: "robot, steps on time (`swing.max_delay_s = 0`)",
        file: "push-envelope.toml",
        change: |p, _| p.swing.max_delay_s = 0.0,
        sideways: false,
    },
    Row {
        label: "LIPM, `measured`, steps brought forward (`timing.adaptation = true`)",
        file: "push-envelope-lipm.toml",
        change: |p, _| p.timing.adaptation = true,
        sideways: true,
    },
    Row {
        label: "robot, steps brought forward (`timing.adaptation = true`)",
        file: "push-envelope.toml",
        change: |p, _| p.timing.adaptation = true,
        sideways: true,
    },
];

/// The LIPM row each robot cell is compared with: the same dead zone.
const REFERENCE: usize = 1;
/// The robot as shipped.
const SHIPPED: usize = 3;
/// The robot with steps brought forward: its bound is the one of the adaptation's limits.
const ADAPTED: usize = 8;

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let scratch =
        std::env::temp_dir().join(format!("capstep-bench-envelope-{}", std::process::id()));
    let load = |file: &str| Plant::load(&root.join(file)).expect("scenario");
    let robot = *load("push-envelope.toml").params_mut();
    let lipm = *load("push-envelope-lipm.toml").params_mut();
    let steal = StealMeter::start();
    let started = Instant::now();
    let mut sections = Vec::new();
    let mut summary = Vec::new();
    // The shipped robot's envelope per direction, for the table of all eight.
    let mut shipped: Vec<([f64; 2], Envelope)> = Vec::new();
    for (name, direction) in [
        ("Backward", [-1.0, 0.0]),
        ("Forward", [1.0, 0.0]),
        ("To the left", [0.0, 1.0]),
    ] {
        let s = Sweep::standard(direction);
        let mut header = vec!["plant, MPC start".to_string()];
        header.extend(s.starts_s.iter().map(|t| format!("{t:.1}")));
        let header: Vec<&str> = header.iter().map(String::as_str).collect();
        let mut t = Table::new(&header);
        let mut measured: Vec<Option<Envelope>> = Vec::new();
        for row in ROWS {
            if direction[1] != 0.0 && !row.sideways {
                measured.push(None);
                continue;
            }
            let mut plant = load(row.file);
            (row.change)(plant.params_mut(), &robot);
            let e = sweep(&plant, &s, &scratch, Logs::None, &|| {})
                .unwrap_or_else(|e| panic!("{}: {e}", row.label));
            let mut cells = vec![row.label.to_string()];
            cells.extend(e.recovered_ns.iter().map(|v| format!("{v:.1}")));
            t.row(cells);
            println!(
                "{name}, {}: {:?} ({} runs, {:.0} s so far)",
                row.label,
                e.recovered_ns,
                e.runs,
                started.elapsed().as_secs_f64()
            );
            measured.push(Some(e));
        }
        let (robot, lipm) = (
            measured[SHIPPED].as_ref().expect("shipped row"),
            measured[REFERENCE].as_ref().expect("reference row"),
        );
        shipped.push((direction, robot.clone()));
        // The capturability bound of the shipped robot's LIPM, and each cell's share of it.
        let bound: Vec<f64> = robot
            .bound_ns
            .iter()
            .map(|b| b.expect("the shipped walk has a bound"))
            .collect();
        let mut cells = vec!["capturability bound (LIPM, the robot's limits)".to_string()];
        cells.extend(bound.iter().map(|v| format!("{v:.1}")));
        t.row(cells);
        let adapted = measured[ADAPTED].as_ref().expect("adapted row");
        let mut cells = vec![
            "capturability bound, steps brought forward (`timing.adaptation`'s limits)".to_string(),
        ];
        cells.extend(
            adapted
                .bound_ns
                .iter()
                .map(|b| format!("{:.1}", b.expect("the adapted walk has a bound"))),
        );
        t.row(cells);
        let mut cells = vec!["robot as shipped / bound".to_string()];
        cells.extend(
            robot
                .recovered_ns
                .iter()
                .zip(&bound)
                .map(|(r, b)| format!("{:.0} %", 100.0 * r / b.max(1e-9))),
        );
        t.row(cells);
        let worst = robot
            .recovered_ns
            .iter()
            .zip(&bound)
            .map(|(r, b)| r / b.max(1e-9))
            .fold(f64::INFINITY, f64::min);
        let ratios: Vec<f64> = robot
            .recovered_ns
            .iter()
            .zip(&lipm.recovered_ns)
            .map(|(r, l)| r / l.max(1e-9))
            .collect();
        let (lo, hi) = ratios
            .iter()
            .fold((f64::INFINITY, 0.0_f64), |(lo, hi), &r| {
                (lo.min(r), hi.max(r))
            });
        let weakest =
            robot
                .recovered_ns
                .iter()
                .zip(&s.starts_s)
                .fold(
                    (f64::INFINITY, 0.0),
                    |m, (&v, &t)| if v < m.0 { (v, t) } else { m },
                );
        summary.push(format!(
            "{name}: the robot as shipped recovers at least {:.1} N s (at {:.1} s), {:.0} to {:.0} % \
             of the LIPM with the robot's dead zone cell by cell, and at least {:.0} % of the \
             capturability bound",
            weakest.0,
            weakest.1,
            lo * 100.0,
            hi * 100.0,
            worst * 100.0
        ));
        let (robot_min, adapted_min) = [robot, adapted]
            .map(|e| e.recovered_ns.iter().copied().fold(f64::INFINITY, f64::min))
            .into();
        let better = adapted
            .recovered_ns
            .iter()
            .zip(&robot.recovered_ns)
            .filter(|(a, r)| a > r)
            .count();
        let worse = adapted
            .recovered_ns
            .iter()
            .zip(&robot.recovered_ns)
            .filter(|(a, r)| a < r)
            .count();
        summary.push(format!(
            "{name}, steps brought forward: the robot recovers at least {adapted_min:.1} N s \
             (as shipped {robot_min:.1}), more than as shipped at {better} phases of {n}, less \
             at {worse}",
            n = robot.recovered_ns.len()
        ));
        sections.push(format!("## {name}\n\n{t}"));
    }
    // Every 45 degrees, the robot as shipped: the directions not measured above as well.
    let d = std::f64::consts::FRAC_1_SQRT_2;
    let eight = [
        ("forward", [1.0, 0.0]),
        ("forward-left", [d, d]),
        ("left", [0.0, 1.0]),
        ("backward-left", [-d, d]),
        ("backward", [-1.0, 0.0]),
        ("backward-right", [-d, -d]),
        ("right", [0.0, -1.0]),
        ("forward-right", [d, -d]),
    ];
    let standard = Sweep::standard([1.0, 0.0]);
    let mut header = vec!["direction".to_string()];
    header.extend(standard.starts_s.iter().map(|t| format!("{t:.1}")));
    header.push("weakest".into());
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    let mut all = Table::new(&header);
    let shipped_plant = load(ROWS[SHIPPED].file);
    let mut weakest_share = f64::INFINITY;
    for (name, direction) in eight {
        let e = match shipped.iter().find(|(d, _)| *d == direction) {
            Some((_, e)) => e.clone(),
            None => {
                let mut plant = shipped_plant.clone();
                (ROWS[SHIPPED].change)(plant.params_mut(), &robot);
                let e = sweep(
                    &plant,
                    &Sweep::standard(direction),
                    &scratch,
                    Logs::None,
                    &|| {},
                )
                .unwrap_or_else(|e| panic!("{name}: {e}"));
                println!(
                    "{name}, robot as shipped: {:?} ({:.0} s so far)",
                    e.recovered_ns,
                    started.elapsed().as_secs_f64()
                );
                e
            }
        };
        let mut cells = vec![name.to_string()];
        let mut weakest = f64::INFINITY;
        for (v, b) in e.recovered_ns.iter().zip(&e.bound_ns) {
            let b = b.expect("the shipped walk has a bound");
            weakest_share = weakest_share.min(v / b.max(1e-9));
            weakest = weakest.min(*v);
            cells.push(format!("{v:.1} ({:.0} %)", 100.0 * v / b.max(1e-9)));
        }
        cells.push(format!("{weakest:.1}"));
        all.row(cells);
    }
    summary.push(format!(
        "Every 45 degrees, the robot as shipped recovers at least {:.0} % of the capturability \
         bound in every cell",
        weakest_share * 100.0
    ));
    sections.push(format!(
        "## Every 45 degrees\n\nThe robot as shipped, each cell the impulse recovered [N s] and \
         its share of the capturability bound.\n\n{all}"
    ));
    let _ = std::fs::remove_dir_all(&scratch);
    let s = Sweep::standard([1.0, 0.0]);
    let body = format!(
        "The largest impulse recovered [N s] per push start [s], `capstep envelope`'s standard \
         sweep: a push of {} s at the pelvis (the robot) or the CoM (the LIPM), impulses rising by \
         {} N s to {} N s with {} bisection, judged {} s after the push. The robot rows on \
         `push-envelope.toml` (the simulated robot, in lockstep), the LIPM rows on \
         `push-envelope-lipm.toml` (the ideal plant, legs without mass); a variant row changes \
         the one parameter it names. The capturability bound is computed, not simulated: the largest \
         impulse from which some steps within the limits still capture the LIPM with the plan's \
         timing (`capstep_common::capture::impulse_bound`), or with the steps landing after any \
         single support from `timing.single_support_min_s` to T_SSP. The CP dead zone \
         (`cp.dead_zone_m`) is {} m on the robot, {} m on the LIPM. The sweep is deterministic; it took {:.0} s on this \
         machine.\n\n{}\n{}",
        s.duration_s,
        s.scan_ns,
        s.max_impulse_ns,
        s.steps,
        s.settle_s,
        robot.cp.dead_zone_m,
        lipm.cp.dead_zone_m,
        started.elapsed().as_secs_f64(),
        bullets(&summary),
        sections.join("\n")
    );
    println!("{body}");
    publish(
        "envelope",
        "Push envelope",
        "cargo bench -p capstep-launch --bench envelope",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
