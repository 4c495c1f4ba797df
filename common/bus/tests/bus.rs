//! The bus over iceoryx2: delivery, validation, gaps, isolation, cleanup, and restart after
//! `kill -9` of a publishing process.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use capstep_bus::{Bus, BusConfig, BusFilesGuard, Periodic};
use capstep_msg::topics::{PLAN_PATTERN, SENSORS_IMU, SERVO_COMMAND, SERVO_STATUS};
use capstep_msg::{Imu, PatternPlan, ServoStatus};

/// A plan computed at `tick` that passes the range checks.
fn plan(tick: u64) -> PatternPlan {
    PatternPlan {
        n: 15,
        first: 0.1,
        ts: 0.1,
        valid_from_tick: tick + 5,
        ..PatternPlan::default()
    }
}

fn imu(v: f64) -> Imu {
    Imu {
        gyro: [v, 0.0, 0.0],
        ..Imu::default()
    }
}

#[test]
fn samples_arrive_stamped_in_order() {
    let cfg = BusConfig::isolated("order");
    let _cfg_files = BusFilesGuard::new(&cfg);
    {
        let bus = Bus::open(&cfg, "order").expect("bus");
        let mut publ = bus.publisher(&SENSORS_IMU).expect("publisher");
        let mut sub = bus.subscriber(&SENSORS_IMU).expect("subscriber");
        for k in 0..5 {
            let h = publ.publish(100 + k, imu(k as f64)).expect("send");
            assert_eq!(h.seq, k + 1);
        }
        for k in 0..5 {
            let m = sub.receive().expect("receive").expect("a sample");
            assert_eq!(m.header.tick, 100 + k);
            assert_eq!(m.header.seq, k + 1);
            assert_eq!(m.gyro[0], k as f64);
        }
        assert_eq!(sub.receive().expect("receive"), None);
        assert_eq!(sub.stats().accepted, 5);
        assert_eq!(sub.stats().missing, 0);
    }
    cfg.remove_files().expect("cleanup");
}

#[test]
fn non_finite_samples_are_rejected_and_counted() {
    let cfg = BusConfig::isolated("nan");
    let _cfg_files = BusFilesGuard::new(&cfg);
    {
        let bus = Bus::open(&cfg, "nan").expect("bus");
        let mut publ = bus.publisher(&SENSORS_IMU).expect("publisher");
        let mut sub = bus.subscriber(&SENSORS_IMU).expect("subscriber");
        publ.publish(1, imu(1.0)).expect("send");
        publ.publish(2, imu(f64::NAN)).expect("send");
        publ.publish(3, imu(f64::INFINITY)).expect("send");
        publ.publish(4, imu(4.0)).expect("send");
        let a = sub.receive().expect("rx").expect("first");
        let b = sub.receive().expect("rx").expect("second valid");
        assert_eq!((a.header.tick, b.header.tick), (1, 4));
        assert_eq!(sub.stats().rejected_non_finite, 2);
        assert_eq!(sub.stats().missing, 0);
    }
    cfg.remove_files().expect("cleanup");
}

#[test]
fn a_slow_subscriber_loses_its_oldest_samples_and_counts_them() {
    let cfg = BusConfig::isolated("overflow");
    let _cfg_files = BusFilesGuard::new(&cfg);
    {
        let bus = Bus::open(&cfg, "overflow").expect("bus");
        let mut publ = bus.publisher(&SENSORS_IMU).expect("publisher");
        let mut sub = bus.subscriber(&SENSORS_IMU).expect("subscriber");
        let buffer = SENSORS_IMU.spec.buffer as u64;
        // Gaps are counted between samples received: first one sample, then a burst of 20.
        publ.publish(0, imu(0.0)).expect("send");
        assert!(sub.receive().expect("rx").is_some());
        for k in 0..20 {
            publ.publish(k, imu(0.0)).expect("never blocks");
        }
        let mut got = Vec::new();
        while let Some(m) = sub.receive().expect("rx") {
            got.push(m.header.seq);
        }
        assert_eq!(got, ((21 - buffer + 1)..=21).collect::<Vec<_>>());
        assert_eq!(sub.stats().missing, 20 - buffer);
        // The recorder's subscriber keeps them all.
        let mut rec = bus.recording_subscriber(&SENSORS_IMU).expect("recorder");
        for k in 0..20 {
            publ.publish(k, imu(0.0)).expect("send");
        }
        let mut n = 0;
        while rec.receive().expect("rx").is_some() {
            n += 1;
        }
        assert_eq!(n, 20);
    }
    cfg.remove_files().expect("cleanup");
}

#[test]
fn late_subscribers_get_the_last_plan() {
    let cfg = BusConfig::isolated("history");
    let _cfg_files = BusFilesGuard::new(&cfg);
    {
        let bus = Bus::open(&cfg, "history").expect("bus");
        let mut publ = bus.publisher(&PLAN_PATTERN).expect("publisher");
        publ.publish(7, plan(7)).expect("send");
        publ.publish(8, plan(8)).expect("send");
        let mut sub = bus.subscriber(&PLAN_PATTERN).expect("late subscriber");
        // History is delivered on the publisher's next update.
        publ.publish(9, plan(9)).expect("send");
        let ticks: Vec<u64> = std::iter::from_fn(|| sub.receive().expect("rx"))
            .map(|m| m.header.tick)
            .collect();
        assert!(ticks.ends_with(&[9]), "{ticks:?}");
        assert!(
            ticks.contains(&8),
            "the last plan before subscribing arrives: {ticks:?}"
        );
        assert!(!ticks.contains(&7));
    }
    cfg.remove_files().expect("cleanup");
}

#[test]
fn the_drive_commands_have_one_writer_and_a_second_is_refused_naming_the_topic() {
    let cfg = BusConfig::isolated("one-writer");
    let _files = BusFilesGuard::new(&cfg);
    let bus = Bus::open(&cfg, "one-writer").expect("bus");
    let other = Bus::open(&cfg, "other").expect("second node");
    let first = bus.publisher(&SERVO_COMMAND).expect("the servo");
    let Err(err) = other.publisher(&SERVO_COMMAND) else {
        panic!("a second writer of servo/command was accepted");
    };
    let err = err.to_string();
    assert!(
        err.contains("servo/command") && err.contains("already has its 1 publisher"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
    // Other topics take the table's count: two writers on the status.
    let _a = bus.publisher(&SERVO_STATUS).expect("one");
    let _b = other.publisher(&SERVO_STATUS).expect("two");
    assert!(other.publisher(&SERVO_STATUS).is_err(), "a third");
    // Once the writer is gone another may take its place.
    drop(first);
    other.publisher(&SERVO_COMMAND).expect("the next writer");
}

#[test]
fn two_buses_do_not_see_each_other() {
    let a = BusConfig::isolated("iso");
    let _a_files = BusFilesGuard::new(&a);
    let b = BusConfig::isolated("iso");
    let _b_files = BusFilesGuard::new(&b);
    assert_ne!(a, b);
    {
        let bus_a = Bus::open(&a, "a").expect("bus a");
        let bus_b = Bus::open(&b, "b").expect("bus b");
        let mut pa = bus_a.publisher(&SERVO_STATUS).expect("pub a");
        let mut sb = bus_b.subscriber(&SERVO_STATUS).expect("sub b");
        let mut sa = bus_a.subscriber(&SERVO_STATUS).expect("sub a");
        pa.publish(1, ServoStatus::default()).expect("send");
        assert!(sa.receive().expect("rx").is_some());
        assert!(sb.receive().expect("rx").is_none());
    }
    a.remove_files().expect("cleanup a");
    b.remove_files().expect("cleanup b");
}

#[test]
fn removing_the_files_leaves_nothing_behind() {
    let cfg = BusConfig::isolated("clean");
    let _cfg_files = BusFilesGuard::new(&cfg);
    {
        let bus = Bus::open(&cfg, "clean").expect("bus");
        let mut p = bus.publisher(&SENSORS_IMU).expect("publisher");
        let _s = bus.subscriber(&SENSORS_IMU).expect("subscriber");
        p.publish(1, imu(1.0)).expect("send");
        assert!(!cfg.shm_files().is_empty(), "the bus lives in /dev/shm");
        assert!(cfg.root().exists());
    }
    cfg.remove_files().expect("cleanup");
    assert!(cfg.shm_files().is_empty(), "{:?}", cfg.shm_files());
    assert!(!cfg.root().exists());
}

#[test]
fn a_group_is_found_from_its_env_file_while_its_bus_lives() {
    let cfg = BusConfig::isolated("envfile");
    let _cfg_files = BusFilesGuard::new(&cfg);
    let dir = cfg.root().with_extension("out");
    std::fs::create_dir_all(&dir).expect("dir");
    cfg.write_env_file(&dir).expect("write");
    // No bus yet: its root does not exist.
    let why = BusConfig::read_env_file(&dir).expect_err("not running");
    assert!(why.to_string().contains("has ended"), "{why}");
    cfg.create_private_root().expect("root");
    assert_eq!(BusConfig::read_env_file(&dir).expect("running"), cfg);
    std::fs::write(
        dir.join(capstep_bus::ENV_FILE),
        "export CAPSTEP_BUS_PREFIX=x\n",
    )
    .expect("w");
    let why = BusConfig::read_env_file(&dir).expect_err("incomplete");
    assert!(why.to_string().contains("CAPSTEP_BUS_ROOT"), "{why}");
    let _ = std::fs::remove_dir_all(&dir);
    let why = BusConfig::read_env_file(&dir).expect_err("no file");
    assert!(why.to_string().contains("bus.env"), "{why}");
}

const CHILD: &str = "CAPSTEP_BUS_TEST_CHILD";

/// Helper process for `a_killed_publisher_is_cleaned_up_and_replaced`: publishes IMU samples on
/// the bus named by the environment until killed.
#[test]
#[ignore = "helper process, started by a_killed_publisher_is_cleaned_up_and_replaced"]
fn child_publisher() {
    if std::env::var(CHILD).is_err() {
        return;
    }
    let cfg = BusConfig::from_env().expect("bus from env");
    let bus = Bus::open(&cfg, "child").expect("bus");
    let mut p = bus.publisher(&SENSORS_IMU).expect("publisher");
    let mut loop_ = Periodic::new(Duration::from_millis(1));
    loop {
        let k = loop_.wait();
        p.publish(k, imu(1.0)).expect("send");
    }
}

fn spawn_child(cfg: &BusConfig) -> std::process::Child {
    let mut cmd = Command::new(std::env::current_exe().expect("test binary"));
    cmd.args(["--ignored", "--exact", "child_publisher", "--nocapture"])
        .env(CHILD, "1")
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    for (k, v) in cfg.to_env() {
        cmd.env(k, v);
    }
    cmd.spawn().expect("spawn child")
}

fn receive_from_child(sub: &mut capstep_bus::Subscriber<Imu>) -> Imu {
    let t0 = Instant::now();
    loop {
        if let Some(m) = sub.receive().expect("rx") {
            return m;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no sample from the child"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn a_killed_publisher_is_cleaned_up_and_replaced() {
    let cfg = BusConfig::isolated("kill9");
    let _cfg_files = BusFilesGuard::new(&cfg);
    {
        let bus = Bus::open(&cfg, "parent").expect("bus");
        let mut sub = bus.subscriber(&SENSORS_IMU).expect("subscriber");
        let mut child = spawn_child(&cfg);
        let first = receive_from_child(&mut sub);
        assert!(first.header.seq >= 1);
        child.kill().expect("SIGKILL");
        child.wait().expect("reaped");
        while sub.receive().expect("rx").is_some() {}

        // A new node cleans up the dead one; a new publisher process takes over.
        let _again = Bus::open(&cfg, "parent2").expect("bus after kill -9");
        let mut dead = 0;
        iceoryx2::node::Node::<iceoryx2::prelude::ipc::Service>::list(
            &cfg.iceoryx().expect("config"),
            |n| {
                if matches!(n, iceoryx2::node::NodeState::Dead(_)) {
                    dead += 1;
                }
                iceoryx2::prelude::CallbackProgression::Continue
            },
        )
        .expect("list");
        assert_eq!(dead, 0, "dead node left after cleanup");
        let mut child = spawn_child(&cfg);
        let m = receive_from_child(&mut sub);
        assert!(
            m.header.seq <= 1000,
            "a fresh publisher: seq {}",
            m.header.seq
        );
        child.kill().expect("SIGKILL");
        child.wait().expect("reaped");
    }
    // The dead child's files are still there: the owner of the bus removes them.
    cfg.remove_files().expect("cleanup");
    assert!(cfg.shm_files().is_empty());
}

#[test]
fn periodic_loop_keeps_its_phase_and_counts_missed_periods() {
    let epoch = capstep_bus::monotonic_ns();
    let mut p = Periodic::aligned(epoch, Duration::from_millis(2));
    let first = p.wait();
    assert!(first >= 1);
    // The deadline of period k is epoch + 2k ms: waking up is never early.
    assert!(capstep_bus::monotonic_ns() >= epoch + first * 2_000_000);
    std::thread::sleep(Duration::from_millis(9));
    let k = p.wait();
    // At least three periods passed while sleeping; they are skipped, not run in a burst.
    assert!(p.missed() >= 3, "missed {}", p.missed());
    assert_eq!(k, first + 1 + p.missed());
    assert_eq!(p.wait(), k + 1);
}

#[test]
fn realtime_setup_is_best_effort() {
    // Priority 0 asks for nothing.
    let r = capstep_bus::realtime_setup(0);
    assert!(!r.memory_locked && r.fifo_priority.is_none());
    // SCHED_FIFO on a thread of its own: granted where permitted, and then really in force.
    let granted = std::thread::spawn(|| {
        let ok = capstep_bus::set_thread_fifo(10).is_ok();
        let policy = thread_priority::unix::thread_schedule_policy().ok();
        (ok, policy)
    })
    .join()
    .expect("thread");
    if granted.0 {
        assert_eq!(
            granted.1,
            Some(thread_priority::unix::ThreadSchedulePolicy::Realtime(
                thread_priority::unix::RealtimeThreadSchedulePolicy::Fifo
            ))
        );
    } else {
        eprintln!("SCHED_FIFO not permitted here: the setup reported it and went on");
    }
}

#[test]
fn out_of_range_samples_are_rejected_and_counted() {
    let cfg = BusConfig::isolated("range");
    let _files = BusFilesGuard::new(&cfg);
    let bus = Bus::open(&cfg, "range").expect("bus");
    let mut publ = bus
        .publisher(&capstep_msg::topics::SENSORS_JOINTS)
        .expect("publisher");
    let mut sub = bus
        .subscriber(&capstep_msg::topics::SENSORS_JOINTS)
        .expect("subscriber");
    let bad = capstep_msg::JointState {
        count: 40,
        ..capstep_msg::JointState::default()
    };
    publ.publish(1, bad).expect("send");
    publ.publish(2, capstep_msg::JointState::default())
        .expect("send");
    let m = sub.receive().expect("rx").expect("the valid one");
    assert_eq!(m.header.tick, 2);
    assert_eq!(sub.stats().rejected_out_of_range, 1);
}

/// The `iox2` tool of the pinned iceoryx2 version (`cargo install iceoryx2-cli --version 0.10.0`,
/// which `.ci/run` does) lists the services of an isolated bus from the configuration the bus
/// writes. Where the tool is not installed the test says so and checks only the file.
#[test]
fn the_iox2_tool_lists_the_services_of_an_isolated_bus() {
    let cfg = BusConfig::isolated("iox2");
    let _files = BusFilesGuard::new(&cfg);
    let bus = Bus::open(&cfg, "iox2").expect("bus");
    let _publ = bus.publisher(&SENSORS_IMU).expect("publisher");
    let dir = std::env::temp_dir().join(format!("capstep-iox2-{}", std::process::id()));
    let path = cfg.write_iox2_config(&dir).expect("config");
    let text = std::fs::read_to_string(&path).expect("read");
    assert!(
        text.contains(cfg.prefix()),
        "the file names the bus's prefix"
    );
    let home = std::env::var("HOME").unwrap_or_default();
    let iox2 = ["iox2".to_string(), format!("{home}/.cargo/bin/iox2")]
        .into_iter()
        .find(|p| {
            Command::new(p)
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success())
        });
    let Some(iox2) = iox2 else {
        eprintln!(
            "skipped: the iox2 tool is not installed (cargo install iceoryx2-cli --version 0.10.0)"
        );
        let _ = std::fs::remove_dir_all(&dir);
        return;
    };
    let out = Command::new(&iox2)
        .args(["service", "list"])
        .current_dir(&dir)
        .stdout(Stdio::piped())
        .output()
        .expect("iox2 runs");
    let listed = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        listed.contains("sensors/imu"),
        "iox2 lists the bus's service: {listed}"
    );
    // Another bus's services are not in the list.
    assert!(!listed.contains("servo/status"), "{listed}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_subscriber_with_a_freshness_limit_refuses_old_samples() {
    // A bus whose clock is at tick 1000 now, so that a sample 50 ticks old exists.
    let cfg = BusConfig::isolated("fresh").with_tick_at(1000, capstep_bus::monotonic_ns());
    let _files = BusFilesGuard::new(&cfg);
    let bus = Bus::open(&cfg, "fresh").expect("bus");
    let mut publ = bus.publisher(&SENSORS_IMU).expect("publisher");
    let mut sub = bus
        .subscriber(&SENSORS_IMU)
        .expect("subscriber")
        .max_age(&cfg, 5);
    let now = cfg.tick_now();
    assert!(now >= 1000);
    publ.publish(now - 50, imu(1.0)).expect("old");
    publ.publish(now, imu(2.0)).expect("fresh");
    let got = sub.receive().expect("rx").expect("the fresh one");
    assert_eq!(got.gyro[0], 2.0);
    assert!(sub.receive().expect("rx").is_none());
    assert_eq!(sub.stats().rejected_stale, 1);
    assert_eq!(sub.stats().accepted, 1);
}
