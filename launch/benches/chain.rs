//! The 1 kHz chain's latency in a process group (a benchmark, not a timed test): the robot walking
//! in place (`capstep run walk-in-place.toml`), every node its own process, with the nodes waking
//! on their trigger inputs (the design) and, in the same run for comparison, every node waking at
//! its deadline and taking what arrived (`CAPSTEP_WAKE=deadline`), can-io included (on inputs it
//! sends the servo's command as soon as it is published, before the next sync). Rounds alternate between the
//! two so that the machine's load affects both alike. Run with
//! `cargo bench -p capstep-launch --bench chain`; it prints median, p99 and max and the machine.

mod support;

use capstep_common::stats::Percentiles;

const ROUNDS: usize = 2;

struct Measured {
    /// Servo commands can-io sent in the tick they answer, and later.
    commands: [u64; 2],
    ft_to_command: Vec<f64>,
    sensor_to_command: Vec<f64>,
    servo_period: Vec<f64>,
}

fn run(wake: &str, round: usize) -> Measured {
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
    let servo =
        capstep_record::read_topic(&log, &capstep_msg::topics::SERVO_STATUS).expect("servo status");
    let status = capstep_record::read_topic(&log, &capstep_msg::topics::CAN_STATUS)
        .expect("can status")
        .last()
        .map(|s| s.msg)
        .unwrap_or_default();
    let m = Measured {
        commands: [status.commands_on_time, status.commands_late],
        ft_to_command: capstep_launch::replay::ft_to_command_us(&log).expect("log"),
        sensor_to_command: capstep_launch::replay::chain_latency_us(&log).expect("log"),
        // The first second: processes are still starting.
        servo_period: servo.iter().skip(1000).map(|s| s.msg.period_us).collect(),
    };
    let _ = std::fs::remove_dir_all(&dir);
    m
}

fn row(name: &str, mut v: Vec<f64>) -> Percentiles {
    let p = Percentiles::of(&mut v);
    println!(
        "{name:<58} {:>7} {:>9.0} {:>9.0} {:>9.0}",
        p.count, p.median, p.p99, p.max
    );
    p
}

fn main() {
    println!(
        "capstep chain latency; machine: {}",
        capstep_launch::results::machine_description()
    );
    let mut all: Vec<(&str, Vec<Measured>)> =
        vec![("trigger", Vec::new()), ("deadline", Vec::new())];
    for round in 0..ROUNDS {
        for (wake, runs) in &mut all {
            runs.push(run(wake, round));
        }
    }
    println!(
        "{:<58} {:>7} {:>9} {:>9} {:>9}  [us]",
        "measure", "samples", "median", "p99", "max"
    );
    let mut p99 = Vec::new();
    for (wake, runs) in all {
        let cat = |f: fn(&Measured) -> &Vec<f64>| {
            runs.iter()
                .flat_map(|m| f(m).iter().copied())
                .collect::<Vec<_>>()
        };
        let ft = row(
            &format!("F/T sample to servo command, wake on {wake}"),
            cat(|m| &m.ft_to_command),
        );
        row(
            &format!("joint sample to servo command (incl. 5 ms LET), {wake}"),
            cat(|m| &m.sensor_to_command),
        );
        row(&format!("servo period, {wake}"), cat(|m| &m.servo_period));
        let [on_time, late] = runs
            .iter()
            .fold([0, 0], |a, m| [a[0] + m.commands[0], a[1] + m.commands[1]]);
        println!(
            "{wake}: commands sent in the tick of the sensor frames they answer: {on_time} of {} ({:.2} %)",
            on_time + late,
            100.0 * on_time as f64 / (on_time + late).max(1) as f64
        );
        p99.push(ft.p99);
    }
    println!(
        "F/T to command p99, deadline / trigger: {:.1}",
        p99[1] / p99[0].max(1.0)
    );
}
