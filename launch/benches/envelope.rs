//! The push envelope of the shipped configuration (a measurement, deterministic: any machine gives
//! the same figures, only the run time differs): `capstep envelope`'s standard sweep backward,
//! forward and to the left, on the simulated robot in lockstep (`push-envelope.toml`) and on the
//! ideal LIPM (`push-envelope-lipm.toml`), with the variants of the controller that its design
//! notes compare, and each robot cell against the LIPM with the robot's dead zone and the
//! capturability bound; then, every 45 degrees, the robot in the command's default variants (as
//! shipped, footstep adjustment off, the timing adaptation switched) and the LIPM. Run with
//! `cargo bench -p capstep-launch --bench envelope`; it writes `docs/results/envelope.md`, the
//! plots of each variant into `docs/results/envelope/` and the README's envelope section.

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use capstep_common::params::{InitialState, WalkingParams};
use capstep_launch::experiments::debris::{
    CLEARANCE_M, Cover, DebrisCell, debris_sweep, debris_table, highest_box_m,
};
use capstep_launch::experiments::envelope::{Envelope, Logs, Plant, Sweep, Variant, sweep};
use capstep_launch::experiments::envelope_plot::plot_envelopes;
use capstep_launch::results::{Table, bullets, publish, publish_readme_section, results_dir};
use capstep_launch::supervisor::launcher::StealMeter;
use capstep_sim::scenario::Foot;

const COMMAND: &str = "cargo bench -p capstep-launch --bench envelope";

/// A row: its label, the scenario file, the variant of the command it measures, and a further
/// change to the file's parameters (given the robot scenario's, for a LIPM row that takes one of
/// the robot's values).
struct Row {
    label: String,
    file: &'static str,
    variant: Variant,
    change: fn(&mut WalkingParams, &WalkingParams),
    /// Measured sideways too (the variants of the fore-aft mechanisms are not).
    sideways: bool,
}

const LIPM: &str = "push-envelope-lipm.toml";
const ROBOT: &str = "push-envelope.toml";
/// The debris sweep's gait: the robot's with a higher swing.
const DEBRIS: &str = "debris-envelope.toml";
/// Spacing of the debris sweep's rising heights \[m\].
const DEBRIS_SCAN_M: f64 = 0.005;

/// The rows; `timing` is the command's timing variant for the robot's file.
fn rows(timing: Variant) -> Vec<Row> {
    let row = |label: &str, file, variant, change, sideways| Row {
        label: label.to_string(),
        file,
        variant,
        change,
        sideways,
    };
    let same: fn(&mut WalkingParams, &WalkingParams) = |_, _| {};
    vec![
        row("LIPM, `measured`", LIPM, Variant::AsShipped, same, true),
        row(
            "LIPM, `measured`, the robot's dead zone",
            LIPM,
            Variant::AsShipped,
            |p, robot| p.cp.dead_zone_m = robot.cp.dead_zone_m,
            true,
        ),
        row(
            "LIPM, plan",
            LIPM,
            Variant::AsShipped,
            |p, _| p.mpc.initial_state = InitialState::Plan,
            true,
        ),
        row("robot, as shipped", ROBOT, Variant::AsShipped, same, true),
        row(
            &format!(
                "robot, footstep adjustment off ({})",
                Variant::AdjustmentOff.change()
            ),
            ROBOT,
            Variant::AdjustmentOff,
            same,
            true,
        ),
        row(
            "robot, massless legs (`model.swing_leg_cmp_gain_s2 = 0`)",
            ROBOT,
            Variant::AsShipped,
            |p, _| p.model.swing_leg_cmp_gain_s2 = 0.0,
            false,
        ),
        row(
            "robot, the fitted leg share (`model.swing_leg_cmp_gain_s2 = 0.007`)",
            ROBOT,
            Variant::AsShipped,
            |p, _| p.model.swing_leg_cmp_gain_s2 = 0.007,
            false,
        ),
        row(
            "robot, steps on time (`swing.max_delay_s = 0`)",
            ROBOT,
            Variant::AsShipped,
            |p, _| p.swing.max_delay_s = 0.0,
            false,
        ),
        row(
            &format!("LIPM, `measured`, {}", timing.change()),
            LIPM,
            timing,
            same,
            true,
        ),
        row(
            &format!("robot, {}", timing.change()),
            ROBOT,
            timing,
            same,
            true,
        ),
    ]
}

/// The LIPM row each robot cell is compared with: the same dead zone.
const REFERENCE: usize = 1;
/// The robot as shipped.
const SHIPPED: usize = 3;
/// The robot without footstep adjustment.
const NO_ADJUSTMENT: usize = 4;
/// The robot with the timing adaptation switched: its bound is the one of its own limits.
const TIMING: usize = 9;
/// The LIPM as shipped (its own file's parameters).
const LIPM_SHIPPED: usize = 0;
/// The robot's rows in the command's default variants, in its order, then the LIPM's as shipped:
/// measured every 45 degrees, with their short names for the README.
const EVERY_DIRECTION: [(usize, &str); 4] = [
    (SHIPPED, "robot as shipped"),
    (NO_ADJUSTMENT, "adjustment off"),
    (TIMING, "timing switched"),
    (LIPM_SHIPPED, "LIPM"),
];

/// The eight directions, counter-clockwise from forward, as `capstep envelope` names them.
fn eight() -> [(&'static str, [f64; 2]); 8] {
    let d = std::f64::consts::FRAC_1_SQRT_2;
    [
        ("forward", [1.0, 0.0]),
        ("forward-left", [d, d]),
        ("left", [0.0, 1.0]),
        ("backward-left", [-d, d]),
        ("backward", [-1.0, 0.0]),
        ("backward-right", [-d, -d]),
        ("right", [0.0, -1.0]),
        ("forward-right", [d, -d]),
    ]
}

fn weakest(v: impl IntoIterator<Item = f64>) -> f64 {
    v.into_iter().fold(f64::INFINITY, f64::min)
}

fn bounds(e: &Envelope) -> Vec<f64> {
    e.bound_ns
        .iter()
        .map(|b| b.expect("a planned walk has a bound"))
        .collect()
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let scratch =
        std::env::temp_dir().join(format!("capstep-bench-envelope-{}", std::process::id()));
    let load = |file: &str| Plant::load(&root.join(file)).expect("scenario");
    let robot = *load(ROBOT).params();
    let lipm = *load(LIPM).params();
    let standard = Variant::standard(&robot);
    let rows = rows(standard[2]);
    for ((k, _), v) in EVERY_DIRECTION[..3].iter().zip(&standard) {
        assert_eq!(rows[*k].variant, *v, "the rows of the command's variants");
    }
    let steal = StealMeter::start();
    let started = Instant::now();
    // Each row's envelope per direction, measured once.
    let mut measured: HashMap<(usize, String), Envelope> = HashMap::new();
    let mut measure = |k: usize, name: &str, direction: [f64; 2]| -> Envelope {
        measured
            .entry((k, name.to_string()))
            .or_insert_with(|| {
                let row = &rows[k];
                let mut plant = load(row.file);
                (row.change)(plant.params_mut(), &robot);
                let s = Sweep {
                    variant: row.variant,
                    ..Sweep::standard(direction)
                };
                let e = sweep(&plant, &s, &scratch, Logs::None, &|| {})
                    .unwrap_or_else(|e| panic!("{}: {e}", row.label));
                println!(
                    "{name}, {}: {:?} ({} runs, {:.0} s so far)",
                    row.label,
                    e.recovered_ns,
                    e.runs,
                    started.elapsed().as_secs_f64()
                );
                e
            })
            .clone()
    };
    let mut sections = Vec::new();
    let mut summary = Vec::new();
    for (title, name, direction) in [
        ("Backward", "backward", [-1.0, 0.0]),
        ("Forward", "forward", [1.0, 0.0]),
        ("To the left", "left", [0.0, 1.0]),
    ] {
        let s = Sweep::standard(direction);
        let mut header = vec!["plant, MPC start".to_string()];
        header.extend(s.starts_s.iter().map(|t| format!("{t:.1}")));
        let header: Vec<&str> = header.iter().map(String::as_str).collect();
        let mut t = Table::new(&header);
        let mut row_of = |k: usize| -> Option<Envelope> {
            (direction[1] == 0.0 || rows[k].sideways).then(|| measure(k, name, direction))
        };
        let all: Vec<Option<Envelope>> = (0..rows.len()).map(&mut row_of).collect();
        for (row, e) in rows.iter().zip(&all) {
            if let Some(e) = e {
                let mut cells = vec![row.label.clone()];
                cells.extend(e.recovered_ns.iter().map(|v| format!("{v:.1}")));
                t.row(cells);
            }
        }
        let get = |k: usize| all[k].as_ref().expect("measured in every direction");
        let (shipped, reference, timing) = (get(SHIPPED), get(REFERENCE), get(TIMING));
        let bound = bounds(shipped);
        let mut cells = vec!["capturability bound (LIPM, the robot's limits)".to_string()];
        cells.extend(bound.iter().map(|v| format!("{v:.1}")));
        t.row(cells);
        let mut cells = vec![format!(
            "capturability bound, {} (its limits)",
            standard[2].change()
        )];
        cells.extend(bounds(timing).iter().map(|v| format!("{v:.1}")));
        t.row(cells);
        let mut cells = vec!["robot as shipped / bound".to_string()];
        cells.extend(
            shipped
                .recovered_ns
                .iter()
                .zip(&bound)
                .map(|(r, b)| format!("{:.0} %", 100.0 * r / b.max(1e-9))),
        );
        t.row(cells);
        let worst = weakest(
            shipped
                .recovered_ns
                .iter()
                .zip(&bound)
                .map(|(r, b)| r / b.max(1e-9)),
        );
        let ratios: Vec<f64> = shipped
            .recovered_ns
            .iter()
            .zip(&reference.recovered_ns)
            .map(|(r, l)| r / l.max(1e-9))
            .collect();
        let (lo, hi) = (
            weakest(ratios.iter().copied()),
            ratios.iter().copied().fold(0.0_f64, f64::max),
        );
        let (least, at) = shipped.recovered_ns.iter().zip(&s.starts_s).fold(
            (f64::INFINITY, 0.0),
            |m, (&v, &t)| if v < m.0 { (v, t) } else { m },
        );
        summary.push(format!(
            "{title}: the robot as shipped recovers at least {least:.1} N s (at {at:.1} s), {:.0} \
             to {:.0} % of the LIPM with the robot's dead zone cell by cell, and at least {:.0} % \
             of the capturability bound",
            lo * 100.0,
            hi * 100.0,
            worst * 100.0
        ));
        let count = |better: bool| {
            timing
                .recovered_ns
                .iter()
                .zip(&shipped.recovered_ns)
                .filter(|(a, r)| if better { a > r } else { a < r })
                .count()
        };
        summary.push(format!(
            "{title}, {}: the robot recovers at least {:.1} N s (as shipped {least:.1}), more \
             than as shipped at {} phases of {n}, less at {}",
            standard[2].change(),
            weakest(timing.recovered_ns.iter().copied()),
            count(true),
            count(false),
            n = shipped.recovered_ns.len()
        ));
        sections.push(format!("## {title}\n\n{t}"));
    }
    // Every 45 degrees: the robot in the command's default variants, and the LIPM.
    let plots = results_dir().join("envelope");
    std::fs::create_dir_all(&plots).expect("docs/results/envelope");
    let mut header = vec!["direction".to_string()];
    header.extend(
        Sweep::standard([1.0, 0.0])
            .starts_s
            .iter()
            .map(|t| format!("{t:.1}")),
    );
    header.push("weakest".into());
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    let mut weakest_rows: Vec<Vec<String>> = Vec::new();
    let mut shares = Vec::new();
    for (j, &(k, _)) in EVERY_DIRECTION.iter().enumerate() {
        let mut all = Table::new(&header);
        let mut named: Vec<(&str, Envelope)> = Vec::new();
        let mut share = f64::INFINITY;
        for (name, direction) in eight() {
            let e = measure(k, name, direction);
            let mut cells = vec![name.to_string()];
            for (v, b) in e.recovered_ns.iter().zip(bounds(&e)) {
                share = share.min(v / b.max(1e-9));
                cells.push(format!("{v:.1} ({:.0} %)", 100.0 * v / b.max(1e-9)));
            }
            cells.push(format!("{:.1}", weakest(e.recovered_ns.iter().copied())));
            all.row(cells);
            named.push((name, e));
        }
        shares.push(share);
        for (i, (_, e)) in named.iter().enumerate() {
            if j == 0 {
                weakest_rows.push(vec![named[i].0.to_string()]);
            }
            weakest_rows[i].push(format!("{:.1}", weakest(e.recovered_ns.iter().copied())));
        }
        let row = &rows[k];
        let plotted = if row.file == ROBOT {
            let refs: Vec<(&str, &Envelope)> = named.iter().map(|(n, e)| (*n, e)).collect();
            plot_envelopes(&refs, row.variant, &plots).unwrap_or_else(|e| panic!("{e}"));
            let v = row.variant.name();
            format!(
                " Plots: [polar](envelope/polar-{v}.png), [heat map](envelope/heat_map-{v}.png)."
            )
        } else {
            String::new()
        };
        summary.push(format!(
            "Every 45 degrees, {}: at least {:.1} N s in the weakest cell, at least {:.0} % of \
             the capturability bound of its parameters in every cell",
            row.label,
            weakest(
                named
                    .iter()
                    .flat_map(|(_, e)| e.recovered_ns.iter().copied())
            ),
            share * 100.0
        ));
        sections.push(format!(
            "## Every 45 degrees: {}\n\nEach cell the impulse recovered [N s] and its share of \
             the capturability bound of the row's parameters.{plotted}\n\n{all}",
            row.label
        ));
    }
    // The bounds' weakest phase per direction, beside the rows.
    for (i, (name, direction)) in eight().into_iter().enumerate() {
        for k in [SHIPPED, TIMING] {
            weakest_rows[i].push(format!(
                "{:.1}",
                weakest(bounds(&measure(k, name, direction)))
            ));
        }
    }
    // Blind debris: the shipped gait (apex 5 cm) and the debris sweep's (9 cm), each variant.
    let mut debris_sections = Vec::new();
    let mut debris_lines = Vec::new();
    for file in [ROBOT, DEBRIS] {
        let plant = load(file);
        let (apex, highest) = (plant.params().swing.height_m, highest_box_m(plant.params()));
        let mut cells = Vec::new();
        for &variant in &standard {
            for foot in [Foot::Left, Foot::Right] {
                for cover in [Cover::Whole, Cover::Outer, Cover::Inner] {
                    cells.push(DebrisCell {
                        variant,
                        foot,
                        cover,
                        from_s: Sweep::standard([1.0, 0.0]).starts_s[0],
                        max_height_m: highest,
                        scan_m: DEBRIS_SCAN_M,
                        steps: 1,
                        settle_s: Sweep::standard([1.0, 0.0]).settle_s,
                    });
                }
            }
        }
        let results =
            debris_sweep(&plant, &cells, &scratch, &|| {}).unwrap_or_else(|e| panic!("{e}"));
        println!(
            "debris on {file}: {} ({:.0} s so far)",
            debris_table(&results),
            started.elapsed().as_secs_f64()
        );
        let mut t = Table::new(&["variant, foot", "whole sole", "outer part", "inner part"]);
        for &variant in &standard {
            for (foot, name) in [(Foot::Left, "left"), (Foot::Right, "right")] {
                let mut cells = vec![format!("{}, {name} foot", variant.name())];
                for cover in [Cover::Whole, Cover::Outer, Cover::Inner] {
                    let r = results
                        .iter()
                        .find(|r| {
                            r.cell.variant == variant
                                && r.cell.foot == foot
                                && r.cell.cover == cover
                        })
                        .expect("every cell measured");
                    cells.push(format!("{:.1}", 100.0 * r.recovered_m));
                }
                t.row(cells);
            }
        }
        let lowest = |cover: Cover| {
            weakest(
                results
                    .iter()
                    .filter(|r| r.cell.variant == Variant::AsShipped && r.cell.cover == cover)
                    .map(|r| 100.0 * r.recovered_m),
            )
        };
        debris_lines.push(format!(
            "Blind debris on `{file}` (swing apex {:.0} cm, {:.1} cm the most tried): as shipped, \
             at least {:.1} cm under the whole sole, {:.1} cm under its outer part, {:.1} cm \
             under its inner part",
            100.0 * apex,
            100.0 * highest,
            lowest(Cover::Whole),
            lowest(Cover::Outer),
            lowest(Cover::Inner)
        ));
        debris_sections.push(format!(
            "### On `{file}` (swing apex {:.0} cm)\n\n{t}",
            100.0 * apex
        ));
    }
    summary.extend(debris_lines.iter().cloned());
    sections.push(format!(
        "## Blind debris\n\n`capstep envelope --debris`: the highest box [cm] the robot steps \
         onto blind and recovers from, rising by {:.1} cm to {:.1} cm below the swing's apex with 1 \
         bisection, the box appearing under the swinging foot at the apex of its first swing from \
         {} s and the run judged {} s after that touchdown.\n\n{}",
        100.0 * DEBRIS_SCAN_M,
        100.0 * CLEARANCE_M,
        Sweep::standard([1.0, 0.0]).starts_s[0],
        Sweep::standard([1.0, 0.0]).settle_s,
        debris_sections.join("\n")
    ));
    let _ = std::fs::remove_dir_all(&scratch);
    let s = Sweep::standard([1.0, 0.0]);
    let elapsed = started.elapsed().as_secs_f64();
    let method = format!(
        "A push of {} s at the pelvis (the robot) or the CoM (the LIPM), impulses rising by {} N \
         s to {} N s with {} bisection, judged {} s after the push, at 8 push starts from {} s \
         every {:.1} s (two gait cycles). The robot on `{ROBOT}` (the simulated robot, in lockstep), \
         the LIPM on `{LIPM}` (the ideal plant, legs without mass); a variant row changes the one \
         parameter it names. The capturability bound is computed, not simulated: the largest \
         impulse from which some steps within the limits still capture the LIPM with the plan's \
         timing (`capstep_common::capture::impulse_bound`), or with the steps landing after any \
         single support from `timing.single_support_min_s` to T_SSP. The CP dead zone \
         (`cp.dead_zone_m`) is {} m on the robot, {} m on the LIPM. The sweep is deterministic; \
         it took {elapsed:.0} s on this machine.",
        s.duration_s,
        s.scan_ns,
        s.max_impulse_ns,
        s.steps,
        s.settle_s,
        s.starts_s[0],
        s.starts_s[1] - s.starts_s[0],
        robot.cp.dead_zone_m,
        lipm.cp.dead_zone_m,
    );
    let body = format!(
        "The largest impulse recovered [N s] per push start [s], `capstep envelope`'s standard \
         sweep. {method}\n\n{}\n{}",
        bullets(&summary),
        sections.join("\n")
    );
    println!("{body}");
    publish("envelope", "Push envelope", COMMAND, steal.share(), &body)
        .unwrap_or_else(|e| panic!("{e}"));
    // The README's section: the weakest phase per direction of each, and the shipped plots.
    let mut head = vec!["direction".to_string()];
    head.extend(EVERY_DIRECTION.iter().map(|&(_, short)| short.to_string()));
    head.push("bound".into());
    head.push("bound, timing switched".into());
    let head: Vec<&str> = head.iter().map(String::as_str).collect();
    let mut t = Table::new(&head);
    for r in weakest_rows {
        t.row(r);
    }
    let mut share_line = Vec::new();
    for (&(k, short), s) in EVERY_DIRECTION.iter().zip(&shares) {
        share_line.push(format!("{short} ({}): {:.0} %", rows[k].label, s * 100.0));
    }
    let v = Variant::AsShipped.name();
    let readme = format!(
        "The smallest impulse recovered over the 8 push starts [N s], per direction, and the \
         smallest capturability bound over them. {method} The smallest share, in any cell, of the \
         bound of its own parameters:\n\n{}\nEvery cell: [the envelope page](docs/results/envelope.md).\n\n{t}\n\
         ![The robot as shipped: the impulse recovered per direction at the weakest and \
         strongest phase, and the bound](docs/results/envelope/polar-{v}.png)\n\
         ![The robot as shipped: each cell's impulse and share of the \
         bound](docs/results/envelope/heat_map-{v}.png)\n\n{}",
        bullets(&share_line),
        bullets(&debris_lines)
    );
    publish_readme_section("envelope", COMMAND, &readme).unwrap_or_else(|e| panic!("{e}"));
}
