//! Envelope points as a process group (a benchmark, not a timed test): at a few cells of
//! `capstep envelope`'s standard sweep, a push of 90 % of what the robot recovers there in
//! lockstep (measured here first), run by `capstep run` as a real-time process group
//! `CAPSTEP_RUNS` times (default 3) and once in lockstep. The group starts its walk when its
//! processes are up, so the push is phase-triggered: the 4.2 s cells are the right foot's
//! lift-off, where left single support begins (`phase = "left_support"` from 3.8 s). Run with
//! `cargo bench -p capstep-launch --bench group_envelope`; it writes
//! `docs/results/group-envelope.md`.

mod support;

use capstep_launch::experiments::envelope::{Logs, Plant, Sweep, sweep};
use capstep_launch::results::{Table, publish};
use capstep_launch::runs::simrun::{SimOptions, SimScenario, run_sim};
use capstep_launch::supervisor::launcher::{LaunchReport, StealMeter};

/// The share of the lockstep envelope pushed with.
const SHARE: f64 = 0.9;
/// The cells' push start in the standard sweep \[s\], the right foot's lift-off.
const CELL_S: f64 = 4.2;

fn main() {
    let runs = support::count_from_env("CAPSTEP_RUNS", 3);
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let base_path = root.join("push-envelope.toml");
    let base = std::fs::read_to_string(&base_path).expect("push-envelope.toml");
    let plant = Plant::load(&base_path).expect("scenario");
    let scratch = std::env::temp_dir().join(format!(
        "capstep-bench-group-envelope-{}",
        std::process::id()
    ));
    let steal = StealMeter::start();
    let mut t = Table::new(&[
        "direction, push start",
        "lockstep envelope",
        "pushed",
        "lockstep",
        "process group",
        "real time",
    ]);
    let mut summary = Vec::new();
    for (name, direction) in [
        ("backward", [-1.0, 0.0]),
        ("forward", [1.0, 0.0]),
        ("left", [0.0, 1.0]),
    ] {
        let cell = Sweep {
            starts_s: vec![CELL_S],
            ..Sweep::standard(direction)
        };
        let e = sweep(&plant, &cell, &scratch, Logs::None, &|| {}).expect("the lockstep cell");
        let envelope = e.recovered_ns[0];
        let impulse = SHARE * envelope;
        let f = impulse / cell.duration_s;
        let text = format!(
            "{base}\n[[push]]\nforce_n = [{}, {}, 0.0]\nstart_s = {}\nphase = \"left_support\"\nduration_s = {}\n",
            f * direction[0],
            f * direction[1],
            CELL_S - 0.4,
            cell.duration_s
        );
        let file = scratch.join(format!("group-envelope-{name}.toml"));
        std::fs::create_dir_all(&scratch).expect("scratch");
        std::fs::write(&file, &text).expect("scenario file");
        let scenario = SimScenario::load(&file).expect("the pushed scenario");
        let lockstep = run_sim(
            &scenario,
            &SimOptions {
                lockstep: true,
                out: scratch.join("lockstep"),
                log: false,
                plots: false,
                dump_qp: None,
            },
        )
        .expect("lockstep run");
        let (mut recovered, mut real) = (0, 0);
        for k in 0..runs {
            let (dir, _) = support::capstep_run(
                file.to_str().expect("utf8"),
                &format!("group-envelope-{name}-{k}"),
                &[],
                &[],
            );
            let s = support::summary(&dir);
            // The impulse the simulator applied, from its truth (1 ms per sample), is the one
            // asked for: the push took place.
            let log = std::fs::read(dir.join("run.mcap")).expect("the group's log");
            let truth =
                capstep_record::read_topic(&log, &capstep_msg::topics::SIM_TRUTH).expect("truth");
            let pushed: f64 = truth
                .iter()
                .map(|m| m.msg.push_force[0].hypot(m.msg.push_force[1]) * 1e-3)
                .sum();
            assert!(
                (pushed - impulse).abs() < 0.02 * impulse,
                "{name}, run {}: {pushed} N s applied, {impulse} asked",
                k + 1
            );
            recovered += usize::from(s["fell"] == false);
            real += usize::from(LaunchReport::read(&dir).is_ok_and(|r| r.real_time().is_ok()));
            println!("{name}, run {}: {}", k + 1, s["fell"]);
            let _ = std::fs::remove_dir_all(&dir);
        }
        t.row([
            format!("{name}, {CELL_S} s"),
            format!("{envelope:.1} N s"),
            format!("{impulse:.1} N s"),
            if lockstep.summary.fell {
                "fell"
            } else {
                "recovered"
            }
            .to_string(),
            format!("recovered in {recovered} of {runs}"),
            format!("{real} of {runs}"),
        ]);
        summary.push(format!(
            "{name}: {impulse:.1} N s ({:.0} % of the lockstep envelope) recovered by the group \
             in {recovered} of {runs} runs",
            SHARE * 100.0
        ));
    }
    let _ = std::fs::remove_dir_all(&scratch);
    let body = format!(
        "Cells of `capstep envelope`'s standard sweep on `push-envelope.toml` at the right foot's \
         lift-off ({CELL_S} s), pushed with {:.0} % of what the robot recovers there in lockstep \
         (measured by this benchmark), as a process group (`capstep run`, every node its own \
         real-time process, the push phase-triggered) {runs} times each (`CAPSTEP_RUNS`), and \
         once in lockstep with the same trigger.\n\n{}\n\n{t}",
        SHARE * 100.0,
        capstep_launch::results::bullets(&summary)
    );
    println!("{body}");
    publish(
        "group-envelope",
        "Envelope points as a process group",
        "cargo bench -p capstep-launch --bench group_envelope",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
