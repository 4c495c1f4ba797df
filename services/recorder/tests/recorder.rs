//! The recorder process against a live bus: everything recorded until SIGTERM, and at most about a
//! second lost to `kill -9`.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use capstep_bus::{Bus, BusConfig, BusFilesGuard, Periodic, Publisher};
use capstep_msg::topics::{PLAN_PATTERN, SENSORS_IMU};
use capstep_msg::{Imu, PatternPlan};
use capstep_record::{read_topic, read_topic_until_damage};

fn start_recorder(cfg: &BusConfig, out: &std::path::Path) -> Child {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_capstep-recorder"));
    cmd.arg("--out")
        .arg(out)
        .args(["--meta", "profile=test"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (k, v) in cfg.to_env() {
        cmd.env(k, v);
    }
    cmd.spawn().expect("recorder starts")
}

fn wait_for_subscriber<T: capstep_msg::topics::TopicMessage>(p: &Publisher<T>) {
    let t0 = Instant::now();
    while p.subscriber_count() == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "recorder never subscribed"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Publishes `n` IMU samples at 1 kHz, and a plan every fifth tick.
fn publish(imu: &mut Publisher<Imu>, plan: &mut Publisher<PatternPlan>, n: u64) {
    let mut lp = Periodic::new(Duration::from_millis(1));
    for k in 1..=n {
        lp.wait();
        let m = Imu {
            gyro: [k as f64, 0.0, 0.0],
            ..Imu::default()
        };
        imu.publish(k, m).expect("imu");
        if k % 5 == 0 {
            let p = PatternPlan {
                n: 15,
                first: 0.1,
                ts: 0.1,
                valid_from_tick: k + 5,
                ..PatternPlan::default()
            };
            plan.publish(k, p).expect("plan");
        }
    }
}

fn temp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("capstep-rec-{name}-{}.mcap", std::process::id()))
}

#[test]
fn records_every_sample_until_sigterm() {
    let cfg = BusConfig::isolated("rec");
    let _files = BusFilesGuard::new(&cfg);
    let out = temp("term");
    let bus = Bus::open(&cfg, "source").expect("bus");
    let mut imu = bus.publisher(&SENSORS_IMU).expect("imu");
    let mut plan = bus.publisher(&PLAN_PATTERN).expect("plan");
    let rec = start_recorder(&cfg, &out);
    wait_for_subscriber(&imu);
    wait_for_subscriber(&plan);
    publish(&mut imu, &mut plan, 1500);
    // Give it a moment to drain, then ask it to stop.
    std::thread::sleep(Duration::from_millis(50));
    let pid = rustix::process::Pid::from_child(&rec);
    rustix::process::kill_process(pid, rustix::process::Signal::TERM).expect("SIGTERM");
    let done = rec.wait_with_output().expect("recorder exits");
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );

    let log = std::fs::read(&out).expect("log");
    let imus = read_topic(&log, &SENSORS_IMU).expect("imu read back");
    assert_eq!(imus.len(), 1500);
    for (i, l) in imus.iter().enumerate() {
        assert_eq!(l.msg.header.seq, i as u64 + 1);
        assert_eq!(l.msg.gyro[0], (i + 1) as f64);
    }
    assert_eq!(read_topic(&log, &PLAN_PATTERN).expect("plans").len(), 300);
    assert_eq!(
        capstep_record::read_metadata(&log)
            .expect("meta")
            .get("profile")
            .map(String::as_str),
        Some("test")
    );
    // The report names every topic of the table, with nothing missing.
    let report = String::from_utf8_lossy(&done.stdout);
    let lines: Vec<serde_json::Value> = report
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    assert_eq!(lines.len(), capstep_msg::topics::ALL.len());
    let imu_line = lines
        .iter()
        .find(|l| l["topic"] == "sensors/imu")
        .expect("imu line");
    assert_eq!(imu_line["recorded"], 1500);
    assert_eq!(imu_line["missing"], 0);
    let _ = std::fs::remove_file(&out);
}

#[test]
fn kill_9_loses_at_most_about_a_second() {
    let cfg = BusConfig::isolated("rec9");
    let _files = BusFilesGuard::new(&cfg);
    let out = temp("kill");
    let bus = Bus::open(&cfg, "source").expect("bus");
    let mut imu = bus.publisher(&SENSORS_IMU).expect("imu");
    let mut plan = bus.publisher(&PLAN_PATTERN).expect("plan");
    let mut rec = start_recorder(&cfg, &out);
    wait_for_subscriber(&imu);
    publish(&mut imu, &mut plan, 3000);
    rec.kill().expect("SIGKILL");
    rec.wait().expect("reaped");
    let log = std::fs::read(&out).expect("log");
    let (imus, damage) = read_topic_until_damage(&log, &SENSORS_IMU);
    // 3 s published; chunks close every second, so at least the first 1.5 s survive intact.
    assert!(
        imus.len() >= 1500,
        "recovered {} of 3000 ({damage:?})",
        imus.len()
    );
    for (i, l) in imus.iter().enumerate() {
        assert_eq!(
            l.msg.header.seq,
            i as u64 + 1,
            "in order, none lost before the damage"
        );
    }
    let _ = std::fs::remove_file(&out);
}
