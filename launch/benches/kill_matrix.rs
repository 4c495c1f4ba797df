//! The kill matrix of the walking group (a measurement of the process group, on this machine):
//! `capstep kill-matrix launch/scenarios/walk-in-place.toml`, every process and the launcher
//! SIGKILLed once at each of three gait phases of the second step, a run per cell. Run with
//! `cargo bench -p capstep-launch --bench kill_matrix`; it writes `docs/results/kill-matrix.md`.

use std::path::Path;

use capstep_launch::experiments::killmatrix::{Phase, VICTIMS, cell_dir, matrix, table};
use capstep_launch::results::{bullets, publish};
use capstep_launch::supervisor::launcher::{RealTimeTally, StealMeter};

/// The step whose lift-off the phases are taken from (`capstep kill-matrix --lift-off`).
const LIFT_OFF: u32 = 2;

fn main() {
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/walk-in-place.toml");
    let out = std::env::temp_dir().join(format!("capstep-bench-kill-{}", std::process::id()));
    let victims: Vec<String> = VICTIMS.iter().map(|v| v.to_string()).collect();
    let steal = StealMeter::start();
    let reports = matrix(
        Path::new(env!("CARGO_BIN_EXE_capstep")),
        &scenario,
        &out,
        &victims,
        LIFT_OFF,
        |r| {
            println!(
                "{}",
                table(std::slice::from_ref(r)).lines().last().unwrap_or("")
            )
        },
    )
    .unwrap_or_else(|e| panic!("kill matrix: {e}"));
    let mut rt = RealTimeTally::default();
    for victim in victims.iter().filter(|v| *v != "launcher") {
        for phase in Phase::ALL {
            rt.add(
                &format!("{victim} at {}", phase.name()),
                &cell_dir(&out, victim, phase),
            );
        }
    }
    let _ = std::fs::remove_dir_all(&out);
    let nodes: Vec<_> = reports.iter().filter(|r| r.victim != "launcher").collect();
    let falls = nodes.iter().filter(|r| r.fell != Some(false)).count();
    let tripped = nodes.iter().filter(|r| r.drive_tripped).count();
    let slowest = nodes
        .iter()
        .filter_map(|r| r.back_after_ms.map(|ms| (ms, &r.victim)))
        .fold(
            (0.0, None),
            |m, (ms, v)| if ms > m.0 { (ms, Some(v)) } else { m },
        );
    let notes = [
        rt.note(),
        format!(
            "{falls} of {} runs fell (or left no summary); a drive tripped in {tripped}",
            nodes.len()
        ),
        format!(
            "the slowest return: {} back {:.0} ms after its kill",
            slowest.1.map_or("-", |v| v.as_str()),
            slowest.0
        ),
        format!(
            "the launcher's children were gone within {:.0} ms, leaving {} files on the bus",
            reports
                .iter()
                .filter_map(|r| r.children_gone_ms)
                .fold(0.0, f64::max),
            reports.iter().filter_map(|r| r.left_on_bus).sum::<usize>()
        ),
    ];
    let body = format!(
        "Each process of the walking group (`walk-in-place.toml` as a process group) SIGKILLed once \
         at three phases of its step {LIFT_OFF} ([`capstep kill-matrix`](../commands/kill-matrix.md)), \
         and runs killing nothing for comparison; one run per cell. \"Back after\" is from the \
         kill to the first step of the victim's next life (the recorder: to the first sample of \
         its next segment).\n\n{}\n{}",
        bullets(&notes),
        table(&reports)
    );
    println!("{body}");
    publish(
        "kill-matrix",
        "Kill matrix",
        "cargo bench -p capstep-launch --bench kill_matrix",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
