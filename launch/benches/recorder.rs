//! The recorder under load (a benchmark, not a timed test): the recorder process on a bus of its
//! own, every periodic topic of the table (but `node/steps`, where the recorder writes its own
//! records) published at its nominal rate, then at ten times it,
//! for a few seconds each. Reported: samples published and recorded, samples lost (by the
//! sequence numbers), and the recorder's CPU time per second of wall time (from `/proc`). Run
//! with `cargo bench -p capstep-launch --bench recorder`; it writes `docs/results/recorder.md`.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use capstep_bus::{Bus, BusConfig, BusFilesGuard, Periodic, Publisher, TICK_NS};
use capstep_launch::results::{Table, publish};
use capstep_launch::supervisor::launcher::StealMeter;
use capstep_msg::topics::{self, Topic, TopicMessage, TopicVisitor};

const SECONDS: u64 = 8;

/// A sample of `T` that passes the topic's range checks.
fn sample<T: TopicMessage>() -> T {
    let mut m = T::default();
    let any = &mut m as &mut dyn std::any::Any;
    if let Some(p) = any.downcast_mut::<capstep_msg::PatternPlan>() {
        p.n = 15;
        p.ts = 0.1;
        p.first = 0.1;
        p.valid_from_tick = u64::MAX;
    } else if let Some(l) = any.downcast_mut::<capstep_msg::LogRecord>() {
        *l = capstep_msg::LogRecord::new(4, "bench", "load");
    }
    m
}

/// One periodic topic being published.
trait Load {
    /// Publishes `factor` samples if `tick` is one of the topic's.
    fn tick(&mut self, tick: u64, factor: u64) -> u64;
}

struct TopicLoad<T: TopicMessage> {
    publisher: Publisher<T>,
    every: u64,
}

impl<T: TopicMessage> Load for TopicLoad<T> {
    fn tick(&mut self, tick: u64, factor: u64) -> u64 {
        if !tick.is_multiple_of(self.every) {
            return 0;
        }
        for _ in 0..factor {
            self.publisher
                .publish(tick, sample::<T>())
                .expect("publish");
        }
        factor
    }
}

struct Open<'a> {
    bus: &'a Bus,
    loads: Vec<Box<dyn Load>>,
}

impl TopicVisitor for Open<'_> {
    fn visit<T: TopicMessage>(&mut self, topic: &Topic<T>) {
        // `node/steps` is left out: the recorder writes its own records there.
        if topic.spec.rate_hz <= 0.0 || topic.spec.name == topics::NODE_STEPS.spec.name {
            return;
        }
        self.loads.push(Box::new(TopicLoad {
            publisher: self.bus.publisher(topic).expect("publisher"),
            every: (1000.0 / topic.spec.rate_hz).round().max(1.0) as u64,
        }));
    }
}

/// CPU time of process `pid` so far \[s\] (user + system, from /proc).
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("stat");
    let after = stat.rsplit_once(')').expect("comm").1;
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 of the line (utime, stime), counted after the command name.
    let ticks: f64 = f[11].parse::<f64>().expect("utime") + f[12].parse::<f64>().expect("stime");
    // /proc counts in USER_HZ, 100 per second on Linux whatever the kernel's tick.
    ticks / 100.0
}

struct Measured {
    published: u64,
    recorded: u64,
    missing: u64,
    cpu_share: f64,
}

fn run(factor: u64) -> Measured {
    let cfg = BusConfig::isolated("recbench");
    let _files = BusFilesGuard::new(&cfg);
    let out = std::env::temp_dir().join(format!(
        "capstep-bench-recorder-{factor}-{}.mcap",
        std::process::id()
    ));
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_capstep"));
    cmd.args(["node", "recorder", "--out"])
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
    for (k, v) in cfg.to_env() {
        cmd.env(k, v);
    }
    let ready = std::env::temp_dir().join(format!("capstep-bench-recorder-ready-{factor}"));
    let _ = std::fs::remove_file(&ready);
    cmd.env(capstep_bus::ENV_READY_FILE, &ready);
    let mut rec = cmd.spawn().expect("recorder");
    let t0 = Instant::now();
    while !ready.exists() {
        assert!(t0.elapsed() < Duration::from_secs(20), "recorder not ready");
        std::thread::sleep(Duration::from_millis(5));
    }
    let bus = Bus::open(&cfg, "load").expect("bus");
    let mut open = Open {
        bus: &bus,
        loads: Vec::new(),
    };
    topics::visit_all(&mut open);
    let cpu0 = cpu_s(rec.id());
    let wall0 = Instant::now();
    let mut lp = Periodic::new(Duration::from_nanos(TICK_NS));
    let mut published = 0;
    for _ in 0..SECONDS * 1000 {
        let tick = lp.wait();
        for l in &mut open.loads {
            published += l.tick(tick, factor);
        }
    }
    // Measured while loaded, before the recorder drains and closes its log.
    let cpu_share = (cpu_s(rec.id()) - cpu0) / wall0.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(100));
    let pid = rustix::process::Pid::from_child(&rec);
    rustix::process::kill_process(pid, rustix::process::Signal::TERM).expect("SIGTERM");
    let mut recorded = 0;
    let mut missing = 0;
    for line in BufReader::new(rec.stdout.take().expect("stdout")).lines() {
        let v: serde_json::Value = serde_json::from_str(&line.expect("line")).expect("json");
        if v["topic"] == "node/steps" || v["topic"] == "log" {
            continue; // the recorder's own records and diagnostics
        }
        recorded += v["recorded"].as_u64().expect("recorded");
        missing += v["missing"].as_u64().expect("missing");
    }
    assert!(rec.wait().expect("recorder ends").success());
    let _ = std::fs::remove_file(&out);
    Measured {
        published,
        recorded,
        missing,
        cpu_share,
    }
}

fn main() {
    let steal = StealMeter::start();
    let mut t = Table::new(&["rate", "published", "recorded", "lost", "recorder CPU"]);
    for factor in [1, 10] {
        let m = run(factor);
        t.row([
            format!("{factor}x nominal ({} samples/s)", m.published / SECONDS),
            m.published.to_string(),
            m.recorded.to_string(),
            m.missing.to_string(),
            format!("{:.1} % of a core", 100.0 * m.cpu_share),
        ]);
    }
    let body = format!(
        "The recorder process on a bus of its own, every periodic topic of the table but \
         `node/steps` published at its nominal rate and at ten times it, {SECONDS} s each; CPU \
         time from `/proc` while loaded.\n\n{t}"
    );
    println!("{body}");
    publish(
        "recorder",
        "The recorder under load",
        "cargo bench -p capstep-launch --bench recorder",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
