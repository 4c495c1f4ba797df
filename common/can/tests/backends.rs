//! The two bus backends: the shared-memory virtual bus with several nodes, and SocketCAN where the
//! kernel has it.

use capstep_bus::{Bus, BusConfig, BusFilesGuard};
use capstep_can::socketcan_bus::SocketCan;
use capstep_can::virtual_bus::{RECEIVE_QUEUE, VirtualCan};
use capstep_can::{CanBus, Frame};

fn frame(id: u32, b: u8) -> Frame {
    Frame::from_bytes(id, &[b; 8]).expect("frame")
}

#[test]
fn every_other_node_hears_a_frame_and_the_sender_does_not() {
    let cfg = BusConfig::isolated("vcan-nodes");
    let _files = BusFilesGuard::new(&cfg);
    let bus = Bus::open(&cfg, "vcan-nodes").expect("bus");
    let mut a = VirtualCan::open(&bus, "can0").expect("a");
    let mut b = VirtualCan::open(&bus, "can0").expect("b");
    let mut c = VirtualCan::open(&bus, "can0").expect("c");
    let mut other = VirtualCan::open(&bus, "can1").expect("other channel");
    for k in 0..10u8 {
        a.send(&frame(0x100 + u32::from(k), k)).expect("send");
    }
    b.send(&frame(0x180, 0xaa)).expect("send");
    let drain = |bus: &mut VirtualCan| {
        let mut got = Vec::new();
        while let Some(f) = bus.try_recv().expect("recv") {
            got.push(f);
        }
        got
    };
    let at_a = drain(&mut a);
    let at_b = drain(&mut b);
    let at_c = drain(&mut c);
    assert_eq!(at_a, vec![frame(0x180, 0xaa)]);
    assert_eq!(at_b.len(), 10);
    assert_eq!(at_b[3], frame(0x103, 3), "in send order");
    assert_eq!(at_c.len(), 11);
    assert!(drain(&mut other).is_empty(), "channels are separate");
    assert_eq!((a.dropped, b.dropped, c.dropped), (0, 0, 0));
    assert_eq!(a.name(), "can0");
}

#[test]
fn a_node_that_does_not_read_loses_its_oldest_frames_and_counts_them() {
    let cfg = BusConfig::isolated("vcan-overflow");
    let _files = BusFilesGuard::new(&cfg);
    let bus = Bus::open(&cfg, "vcan-overflow").expect("bus");
    let mut a = VirtualCan::open(&bus, "can0").expect("a");
    let mut b = VirtualCan::open(&bus, "can0").expect("b");
    let sent = RECEIVE_QUEUE + 44;
    for k in 0..sent {
        a.send(&frame(0x100, k as u8)).expect("send");
    }
    let mut got = 0;
    while b.try_recv().expect("recv").is_some() {
        got += 1;
    }
    assert_eq!(got, RECEIVE_QUEUE);
    // The first frame seen is the oldest kept; the ones before it were never counted as seen,
    // so the loss shows from the next frame from that sender on.
    a.send(&frame(0x100, 0)).expect("send");
    assert!(b.try_recv().expect("recv").is_some());
    assert_eq!(b.dropped, 0, "no gap after the first frame seen");
    for _ in 0..RECEIVE_QUEUE + 10 {
        a.send(&frame(0x100, 1)).expect("send");
    }
    while b.try_recv().expect("recv").is_some() {}
    assert_eq!(b.dropped, 10);
}

#[test]
fn a_node_sleeps_in_a_wait_set_until_a_frame_arrives() {
    let cfg = BusConfig::isolated("vcan-wait");
    let _files = BusFilesGuard::new(&cfg);
    let bus = Bus::open(&cfg, "vcan-wait").expect("bus");
    let mut rx0 = VirtualCan::open(&bus, "can0").expect("rx0");
    let rx1 = VirtualCan::open(&bus, "can1").expect("rx1");
    let t0 = std::time::Instant::now();
    assert!(
        !VirtualCan::wait_any(&[&rx0, &rx1], std::time::Duration::from_millis(30)).expect("wait")
    );
    assert!(
        t0.elapsed() >= std::time::Duration::from_millis(25),
        "slept until the timeout"
    );
    let tx_cfg = cfg.clone();
    let sender = std::thread::spawn(move || {
        let bus = Bus::open(&tx_cfg, "vcan-wait-tx").expect("bus");
        let mut tx = VirtualCan::open(&bus, "can0").expect("tx");
        std::thread::sleep(std::time::Duration::from_millis(50));
        tx.send(&frame(0x10, 1)).expect("send");
        std::thread::sleep(std::time::Duration::from_millis(200));
    });
    let t0 = std::time::Instant::now();
    assert!(VirtualCan::wait_any(&[&rx0, &rx1], std::time::Duration::from_secs(5)).expect("wait"));
    let waited = t0.elapsed();
    assert!(
        waited < std::time::Duration::from_secs(2),
        "woken by the frame, not the timeout: {waited:?}"
    );
    assert_eq!(rx0.try_recv().expect("recv"), Some(frame(0x10, 1)));
    sender.join().expect("sender");
}

/// SocketCAN needs a kernel with CAN (the `can` and `vcan` modules) and an interface. Where there
/// is none, the test says so and passes without checking anything else.
#[test]
fn socketcan_round_trip_where_the_kernel_has_can() {
    let name = std::env::var("CAPSTEP_TEST_CAN_IFACE").unwrap_or_else(|_| "vcan0".into());
    let mut tx = match SocketCan::open(&name) {
        Ok(s) => s,
        Err(e) => {
            eprintln!(
                "skipped: no SocketCAN interface {name} on this machine ({e}); set CAPSTEP_TEST_CAN_IFACE to a CAN FD capable interface to run it"
            );
            return;
        }
    };
    let mut rx = SocketCan::open(&name).expect("second socket");
    let f = frame(0x123, 0x5a);
    tx.send(&f).expect("send");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(1);
    loop {
        if let Some(got) = rx.try_recv().expect("recv") {
            assert_eq!(got, f);
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "frame did not arrive on {name}"
        );
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}

const STOP_CHILD: &str = "CAPSTEP_TEST_STOP_CHILD";

/// Helper process for `a_node_asleep_in_its_wait_set_stops_on_sigterm`: waits on a channel no one
/// sends on, as the simulator does once can-io has stopped, until asked to stop. It polls its wait
/// set back to back, so that SIGTERM almost always lands where the wait set, not `Bus::wait`,
/// takes it from iceoryx2 (the race that now and then left the simulator running after SIGTERM).
#[test]
#[ignore = "helper process, started by a_node_asleep_in_its_wait_set_stops_on_sigterm"]
fn child_asleep_in_a_wait_set() {
    if std::env::var(STOP_CHILD).is_err() {
        return;
    }
    let cfg = BusConfig::from_env().expect("bus from env");
    let bus = Bus::open(&cfg, "sleeper").expect("bus");
    let ch = VirtualCan::open(&bus, "can0").expect("channel");
    println!("ready");
    while bus.wait(std::time::Duration::ZERO) {
        VirtualCan::wait_any(&[&ch], std::time::Duration::ZERO).expect("wait");
    }
}

#[test]
fn a_node_asleep_in_its_wait_set_stops_on_sigterm() {
    use std::io::BufRead;
    use std::time::{Duration, Instant};
    let cfg = BusConfig::isolated("vcan-stop");
    let _files = BusFilesGuard::new(&cfg);
    let mut cmd = std::process::Command::new(std::env::current_exe().expect("test binary"));
    cmd.args([
        "--ignored",
        "--exact",
        "child_asleep_in_a_wait_set",
        "--nocapture",
    ])
    .env(STOP_CHILD, "1")
    .stdout(std::process::Stdio::piped())
    .stderr(std::process::Stdio::null());
    for (k, v) in cfg.to_env() {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("spawn child");
    // Its output is read to the end, so that it never writes into a closed pipe.
    let out = child.stdout.take().expect("stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if line.contains("ready") {
                let _ = tx.send(());
            }
        }
    });
    assert!(
        rx.recv_timeout(Duration::from_secs(20)).is_ok(),
        "the child came up"
    );
    // In its wait set almost all the time from now on: that is where SIGTERM finds it.
    std::thread::sleep(Duration::from_millis(200));
    let pid = child.id().to_string();
    let sent = std::process::Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .expect("kill");
    assert!(sent.success());
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break Some(s);
        }
        if t0.elapsed() > Duration::from_secs(3) {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let _ = reader.join();
    assert!(
        status.is_some_and(|s| s.success()),
        "the child left its loop and exited cleanly: {status:?}"
    );
}
