//! Benchmarks of the runtime (not timed tests): one-hop latency over the shared-memory bus, the
//! servo's period jitter with and without the MPC process loading the machine, and the
//! recorder's throughput at the nominal rates. Run with
//! `cargo bench -p capstep-launch --bench runtime`; it prints its table and writes it to
//! `docs/results/runtime.md`.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use capstep_bus::{Bus, BusConfig, BusFilesGuard, Periodic, monotonic_ns};
use capstep_common::stats::Percentiles;
use capstep_launch::results::{Table, bullets, publish};
use capstep_launch::supervisor::launcher::{RealTimeTally, StealMeter};
use capstep_msg::topics;
use capstep_msg::{Imu, ServoStatus};
use capstep_record::read_topic;

#[path = "../../tests/tests/support/mod.rs"]
mod support;

/// Publisher in this thread, subscriber busy-polling in another, both on the iceoryx2 IPC
/// service: stamp to receipt, at 1 kHz.
fn one_hop(samples: usize) -> Vec<f64> {
    let cfg = BusConfig::isolated("bench_hop");
    let _files = BusFilesGuard::new(&cfg);
    let rx_cfg = cfg.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let rx = std::thread::spawn(move || {
        let bus = Bus::open(&rx_cfg, "rx").expect("bus");
        let mut sub = bus.subscriber(&topics::SENSORS_IMU).expect("sub");
        ready_tx.send(()).expect("ready");
        let mut lat = Vec::with_capacity(samples);
        while lat.len() < samples {
            if let Some(m) = sub.receive().expect("rx") {
                lat.push((monotonic_ns() - m.header.stamp_ns) as f64 * 1e-3);
            } else {
                std::hint::spin_loop();
            }
        }
        lat
    });
    let bus = Bus::open(&cfg, "tx").expect("bus");
    let mut publ = bus.publisher(&topics::SENSORS_IMU).expect("pub");
    ready_rx.recv().expect("subscriber up");
    while publ.subscriber_count() == 0 {
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut lp = Periodic::new(Duration::from_millis(1));
    for k in 0..samples as u64 {
        lp.wait();
        publ.publish(k, Imu::default()).expect("send");
    }
    rx.join().expect("receiver")
}

/// Runs a group for `seconds` and returns its log.
fn run_group(name: &str, pattern: &str, seconds: u32) -> (Vec<u8>, PathBuf) {
    let dir = std::env::temp_dir().join(format!("capstep-bench-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let profile = dir.join("p.toml");
    let pattern = format!("{pattern}\nrestart = \"never\"");
    std::fs::write(&profile, support::chain_profile(name, &pattern)).expect("profile");
    (launch_profile(&profile, seconds, &dir), dir)
}

/// `capstep launch PROFILE --duration SECONDS --out DIR`; returns the recorded log.
fn launch_profile(profile: &std::path::Path, seconds: u32, dir: &std::path::Path) -> Vec<u8> {
    let out = Command::new(env!("CARGO_BIN_EXE_capstep"))
        .arg("launch")
        .arg(profile)
        .args(["--duration", &seconds.to_string(), "--out"])
        .arg(dir)
        .output()
        .expect("capstep runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::read(dir.join("run.mcap")).expect("log")
}

fn servo_periods(log: &[u8]) -> Vec<f64> {
    let status: Vec<ServoStatus> = read_topic(log, &topics::SERVO_STATUS)
        .expect("status")
        .into_iter()
        .map(|l| l.msg)
        .collect();
    // Skip the first second: processes are still starting.
    status.iter().skip(1000).map(|s| s.period_us).collect()
}

fn main() {
    let steal = StealMeter::start();
    let mut t = Table::of_percentiles("measure");
    let p = |mut v: Vec<f64>| Percentiles::of(&mut v);
    t.percentiles(
        "one hop, publish to receive (iceoryx2 IPC, 1 kHz)",
        &p(one_hop(5000)),
        1,
        "us",
    );
    const SECONDS: u32 = 10;
    let (calm, calm_dir) = run_group(
        "bench_calm",
        "node = \"mock\"\nargs = [\"--service\", \"pattern-gen\"]",
        SECONDS,
    );
    let (loaded, loaded_dir) = run_group("bench_mpc", "node = \"pattern-gen\"", SECONDS);
    let a = p(servo_periods(&calm));
    let b = p(servo_periods(&loaded));
    t.percentiles("servo period, mock pattern-gen", &a, 0, "us")
        .percentiles("servo period, real MPC pattern-gen", &b, 0, "us");
    let (total, lost) = recorded(&loaded);
    let mut rt = RealTimeTally::default();
    rt.add("the mock group", &calm_dir);
    rt.add("the MPC group", &loaded_dir);
    let _ = std::fs::remove_dir_all(&calm_dir);
    let _ = std::fs::remove_dir_all(&loaded_dir);
    // Sensor to command through the real chain on the simulated robot: can-io -> estimator ->
    // pattern-gen (+5 ticks of logical execution time) -> wbik -> servo.
    let dir = std::env::temp_dir().join(format!("capstep-bench-chain-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let profile = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("profiles/sim-chain.toml");
    let log = launch_profile(&profile, SECONDS, &dir);
    t.percentiles(
        "sensor to command through the real chain on the simulated robot (can-io, estimator, \
         pattern-gen, wbik, servo; includes the plan's 5 ms of logical execution time)",
        &p(capstep_launch::replay::chain_latency_us(&log).expect("chain")),
        0,
        "us",
    );
    rt.add("the sim-chain group", &dir);
    let _ = std::fs::remove_dir_all(&dir);
    let notes = [
        rt.note(),
        format!(
            "p99 of the servo's period deviation with the MPC / with the mock: {:.2}",
            (b.p99 - 1000.0).abs().max(1.0) / (a.p99 - 1000.0).abs().max(1.0)
        ),
        format!(
            "recorder, in the group with the MPC: {:.0} messages/s, {lost} lost (sequence gaps), \
             {:.1} MB of MCAP for {SECONDS} s",
            total as f64 / f64::from(SECONDS),
            loaded.len() as f64 / 1e6
        ),
    ];
    let body = format!(
        "{SECONDS} s process groups of servo, wbik, estimator and can-io mocks, recorder, and a \
         mock or the real pattern-gen; the chain latency on the simulated robot with the \
         `sim-chain` profile (pattern-gen commanded to take no step), traced from the log: each \
         servo command names its joint targets, the targets their plan, the plan its state \
         estimate, the estimate its joint sample.\n\n{t}\n{}",
        bullets(&notes)
    );
    println!("{body}");
    publish(
        "runtime",
        "The runtime",
        "cargo bench -p capstep-launch --bench runtime",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}

/// Messages in the log, and samples lost according to the sequence numbers, over all topics.
fn recorded(log: &[u8]) -> (usize, u64) {
    let (mut total, mut lost) = (0usize, 0u64);
    macro_rules! count {
        ($($t:expr),*) => {$(
            let v = read_topic(log, &$t).expect("topic");
            total += v.len();
            lost += v
                .windows(2)
                .map(|w| w[1].msg.header.seq.saturating_sub(w[0].msg.header.seq + 1))
                .sum::<u64>();
        )*};
    }
    count!(
        topics::SENSORS_JOINTS,
        topics::SENSORS_IMU,
        topics::SENSORS_FT,
        topics::STATE_ESTIMATE,
        topics::PLAN_PATTERN,
        topics::IK_JOINTS,
        topics::SERVO_COMMAND,
        topics::SERVO_STATUS
    );
    (total, lost)
}
