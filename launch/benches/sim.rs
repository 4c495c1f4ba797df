//! Benchmarks of the simulated robot on its bus (not timed tests): the simulator's real-time
//! factor in lockstep, can-io's frame throughput, and the virtual CAN bus latency of one frame
//! between two threads. Run with `cargo bench -p capstep-launch --bench sim`; it prints its
//! table and writes it to `docs/results/sim.md`.

use std::time::{Duration, Instant};

use capstep_bus::{Bus, BusConfig, BusFilesGuard, monotonic_ns};
use capstep_can::virtual_bus::VirtualCan;
use capstep_can::{CanBus, Frame};
use capstep_can_io::CanIo;
use capstep_common::stats::Percentiles;
use capstep_launch::results::{Table, publish};
use capstep_launch::runs::simrun::{SimOptions, SimScenario, run_sim};
use capstep_launch::supervisor::launcher::StealMeter;
use capstep_msg::topics::CAN_FRAMES;
use capstep_record::read_topic;

fn scenario(name: &str, seconds: f64) -> SimScenario {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(name);
    let text = std::fs::read_to_string(&path).expect("scenario");
    let text = text
        .lines()
        .map(|l| {
            if l.starts_with("duration_s") {
                format!("duration_s = {seconds}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    SimScenario::parse(&text, name).expect("scenario")
}

/// One frame from a thread to another over the shared-memory virtual bus, stamp to receipt.
fn frame_latency(samples: usize) -> Vec<f64> {
    let cfg = BusConfig::isolated("bench_vcan");
    let _files = BusFilesGuard::new(&cfg);
    let rx_cfg = cfg.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let rx = std::thread::spawn(move || {
        let bus = Bus::open(&rx_cfg, "rx").expect("bus");
        let mut can = VirtualCan::open(&bus, "can0").expect("can");
        ready_tx.send(()).expect("ready");
        let mut lat = Vec::with_capacity(samples);
        while lat.len() < samples {
            match can.try_recv().expect("rx") {
                Some(f) => {
                    let sent = u64::from_le_bytes(f.data().try_into().expect("8 bytes"));
                    lat.push((monotonic_ns() - sent) as f64 * 1e-3);
                }
                None => std::hint::spin_loop(),
            }
        }
        lat
    });
    let bus = Bus::open(&cfg, "tx").expect("bus");
    let mut can = VirtualCan::open(&bus, "can0").expect("can");
    ready_rx.recv().expect("receiver up");
    std::thread::sleep(Duration::from_millis(20));
    for _ in 0..samples {
        std::thread::sleep(Duration::from_micros(200));
        let f = Frame::from_bytes(0x180, &monotonic_ns().to_le_bytes()).expect("frame");
        can.send(&f).expect("send");
    }
    rx.join().expect("receiver")
}

fn main() {
    let steal = StealMeter::start();
    let mut t = Table::of_percentiles("measure");
    let p = |mut v: Vec<f64>| Percentiles::of(&mut v);

    let tmp = std::env::temp_dir().join(format!("capstep-bench-sim-{}", std::process::id()));
    let mut factors = Vec::new();
    let mut ticks = Vec::new();
    for k in 0..5 {
        let run = run_sim(
            &scenario("step-in-place-open-loop.toml", 4.0),
            &SimOptions {
                log: true,
                plots: true,
                lockstep: true,
                out: tmp.join(format!("rtf-{k}")),
                dump_qp: None,
            },
        )
        .expect("run");
        factors.push(run.summary.sim_realtime_factor);
        ticks.push(run.summary.tick_us.median);
    }
    t.percentiles(
        "lockstep real-time factor, 4 s open-loop step in place (runs)",
        &p(factors),
        1,
        "x",
    )
    .percentiles(
        "lockstep tick: every node (estimator, script, can-io, the simulated robot, recorder; run medians)",
        &p(ticks),
        1,
        "us",
    );

    // can-io's decoding of a recorded run's device frames.
    let run = run_sim(
        &scenario("step-in-place-open-loop.toml", 2.0),
        &SimOptions {
            log: true,
            plots: true,
            lockstep: true,
            out: tmp.join("frames"),
            dump_qp: None,
        },
    )
    .expect("run");
    let log = std::fs::read(run.mcap.as_ref().expect("a recorded run")).expect("log");
    let mut frames = Vec::new();
    for m in read_topic(&log, &CAN_FRAMES).expect("frames") {
        for k in 0..m.msg.count as usize {
            if m.msg.direction[k] == 0 {
                let f = Frame::from_bytes(m.msg.id[k], &m.msg.data[k][..usize::from(m.msg.len[k])])
                    .expect("frame");
                frames.push((usize::from(m.msg.channel[k]), f));
            }
        }
    }
    let names = capstep_robot::RobotModel::builtin().expect("model");
    let names: Vec<&str> = names.joints().map(|j| j.name.as_str()).collect();
    let mut node = CanIo::new(&names).expect("can-io");
    let per_tick = frames.len() / 2000;
    let mut rates = Vec::new();
    let mut cycles = Vec::new();
    for _ in 0..20 {
        let t0 = Instant::now();
        for chunk in frames.chunks(per_tick.max(1)) {
            let c0 = Instant::now();
            for (c, f) in chunk {
                node.receive(*c, f);
            }
            std::hint::black_box(node.finish_cycle());
            cycles.push(c0.elapsed().as_secs_f64() * 1e6);
        }
        rates.push(frames.len() as f64 / t0.elapsed().as_secs_f64() / 1e6);
    }
    t.percentiles(
        "can-io decode throughput, recorded device frames (passes)",
        &p(rates),
        1,
        "Mframe/s",
    )
    .percentiles(
        &format!("can-io cycle: {per_tick} device frames in, the tick's samples out"),
        &p(cycles),
        1,
        "us",
    )
    .percentiles(
        "virtual CAN frame latency, thread to thread",
        &p(frame_latency(20_000)),
        1,
        "us",
    );
    let _ = std::fs::remove_dir_all(&tmp);
    let body = format!(
        "The simulated robot in lockstep (the open-loop step in place, 5 runs), can-io decoding \
         the device frames a run recorded (20 passes), and one frame over the shared-memory \
         virtual CAN bus between two threads. For the real-time factor and the throughput, the \
         samples are the runs or passes, so p99 is the best of them.\n\n{t}"
    );
    println!("{body}");
    publish(
        "sim",
        "The simulated robot on its bus",
        "cargo bench -p capstep-launch --bench sim",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
