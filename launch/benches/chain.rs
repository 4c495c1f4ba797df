//! The 1 kHz chain's latency in a process group (a benchmark, not a timed test): the robot walking
//! in place (`capstep run walk-in-place.toml`), every node its own process, with the nodes waking
//! on their trigger inputs (the design) and, in the same run for comparison, every node waking at
//! its deadline and taking what arrived (`CAPSTEP_WAKE=deadline`), can-io included (on inputs it
//! sends the servo's command as soon as it is published, before the next sync). Rounds alternate between the
//! two so that the machine's load affects both alike. Run with
//! `cargo bench -p capstep-launch --bench chain`; it prints its table and writes it to
//! `docs/results/chain.md`.

mod support;

use capstep_common::stats::Percentiles;
use capstep_launch::results::{Table, bullets, publish};
use capstep_launch::supervisor::launcher::{RealTimeTally, StealMeter};

const ROUNDS: usize = 2;

struct Measured {
    /// Servo commands can-io sent in the tick they answer, and later.
    commands: [u64; 2],
    ft_to_command: Vec<f64>,
    sensor_to_command: Vec<f64>,
    servo_period: Vec<f64>,
}

fn run(wake: &str, round: usize, rt: &mut RealTimeTally) -> Measured {
    let (dir, out) = support::capstep_run(
        "walk-in-place.toml",
        &format!("chain-{wake}-{round}"),
        &[(capstep_bus::ENV_WAKE, wake)],
        &[],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let log = std::fs::read(dir.join("run.mcap")).expect("log");
    let status = capstep_record::read_topic(&log, &capstep_msg::topics::CAN_STATUS)
        .expect("can status")
        .last()
        .map(|s| s.msg)
        .unwrap_or_default();
    let m = Measured {
        commands: [status.commands_on_time, status.commands_late],
        ft_to_command: capstep_launch::replay::ft_to_command_us(&log).expect("log"),
        sensor_to_command: capstep_launch::replay::chain_latency_us(&log).expect("log"),
        servo_period: support::servo_periods(&log),
    };
    rt.add(&format!("{wake} {}", round + 1), &dir);
    let _ = std::fs::remove_dir_all(&dir);
    m
}

fn main() {
    let steal = StealMeter::start();
    let mut rt = RealTimeTally::default();
    let mut all: Vec<(&str, Vec<Measured>)> =
        vec![("inputs", Vec::new()), ("deadlines", Vec::new())];
    for round in 0..ROUNDS {
        for (wake, runs) in &mut all {
            let env = if *wake == "inputs" {
                "trigger"
            } else {
                "deadline"
            };
            runs.push(run(env, round, &mut rt));
        }
    }
    let mut t = Table::of_percentiles("measure");
    let mut notes = Vec::new();
    let mut ft = Vec::new();
    for (wake, runs) in all {
        let cat = |f: fn(&Measured) -> &Vec<f64>| {
            let mut v: Vec<f64> = runs.iter().flat_map(|m| f(m).iter().copied()).collect();
            Percentiles::of(&mut v)
        };
        let p = cat(|m| &m.ft_to_command);
        t.percentiles(
            &format!(
                "F/T sample to the servo command using it (can-io, wbik, servo), wake on {wake}"
            ),
            &p,
            0,
            "us",
        )
        .percentiles(
            &format!("joint sample to servo command through pattern-gen (incl. 5 ms LET), {wake}"),
            &cat(|m| &m.sensor_to_command),
            0,
            "us",
        )
        .percentiles(
            &format!("servo period, {wake}"),
            &cat(|m| &m.servo_period),
            0,
            "us",
        );
        // Waking at deadlines, a command "on time" answers older frames: the count says
        // something only waking on inputs.
        if wake == "inputs" {
            let [on_time, late] = runs
                .iter()
                .fold([0, 0], |a, m| [a[0] + m.commands[0], a[1] + m.commands[1]]);
            notes.push(format!(
                "waking on inputs: {on_time} of {} commands ({:.1} %) went out in the tick of the sensor frames they answer",
                on_time + late,
                100.0 * on_time as f64 / (on_time + late).max(1) as f64
            ));
        }
        ft.push(p);
    }
    notes.push(rt.note());
    notes.push(format!(
        "F/T to command, deadlines / inputs: median {:.1}x, p99 {:.1}x",
        ft[1].median / ft[0].median.max(1.0),
        ft[1].p99 / ft[0].p99.max(1.0)
    ));
    let body = format!(
        "`capstep run walk-in-place.toml`, every node its own process; {ROUNDS} runs waking on \
         inputs and {ROUNDS} waking at deadlines (`CAPSTEP_WAKE=deadline`), alternating in one \
         run; traced from the logs, the servo's periods after its first second.\n\n{t}\n{}",
        bullets(&notes)
    );
    println!("{body}");
    publish(
        "chain",
        "The 1 kHz chain in a process group",
        "cargo bench -p capstep-launch --bench chain",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
