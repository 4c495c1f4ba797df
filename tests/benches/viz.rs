//! The live viewer's cost to the servo (a benchmark, not a timed test): `capstep run
//! walk-in-place.toml` as a process group, alternately without the viz node and with it serving a
//! connected client of the protocol (`tests/tests/viz_client.py`, subscribed to the transforms,
//! the markers, the robot description and the estimate for the whole walk), two rounds each; the
//! servo's period (median, p99, max) and missed ticks of both in one run, and their p99 ratio. Run
//! with `cargo bench -p capstep-tests --bench viz`; it writes `docs/results/viz.md`.

#[path = "../tests/support/mod.rs"]
mod support;

use std::path::PathBuf;
use std::process::Command;

use capstep_common::stats::Percentiles;
use capstep_launch::results::{Table, bullets, publish};
use capstep_launch::supervisor::launcher::{RealTimeTally, StealMeter};

const ROUNDS: usize = 2;
const PORT: u16 = 18766;

/// One group run; returns the servo's periods \[us\] after its first second, its missed ticks,
/// whether the robot fell, and what the client received (none without the viewer).
fn run(
    viz: bool,
    round: usize,
    pythonpath: &str,
    rt: &mut RealTimeTally,
) -> (Vec<f64>, u64, bool, serde_json::Value) {
    let dir = std::env::temp_dir().join(format!(
        "capstep-bench-viz-{viz}-{round}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    let scenario =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../launch/scenarios/walk-in-place.toml");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_capstep-it"));
    cmd.arg("run").arg(&scenario).arg("--out").arg(&dir);
    if viz {
        cmd.args(["--viz", &PORT.to_string()]);
    }
    let group = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("capstep runs");
    let client = viz.then(|| {
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/viz_client.py");
        // Listens for the walk's 8 s from its first transform.
        let out = Command::new("python3")
            .arg(&script)
            .args([&PORT.to_string(), "20", "8"])
            .env("PYTHONPATH", pythonpath)
            .output()
            .expect("python3 runs");
        serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null)
    });
    let out = group.wait_with_output().expect("capstep run ends");
    let summary: serde_json::Value = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    let fell = !out.status.success() || summary["fell"] != false;
    let log = std::fs::read(dir.join("run.mcap")).unwrap_or_default();
    let periods = capstep_record::read_topic(&log, &capstep_msg::topics::SERVO_STATUS)
        .map(|s| s.iter().skip(1000).map(|m| m.msg.period_us).collect())
        .unwrap_or_default();
    let missed = summary["servo_missed_ticks"].as_u64().unwrap_or(0);
    rt.add(
        &format!("{} {}", if viz { "viewer" } else { "no viewer" }, round + 1),
        &dir,
    );
    let _ = std::fs::remove_dir_all(&dir);
    (
        periods,
        missed,
        fell,
        client.unwrap_or(serde_json::Value::Null),
    )
}

fn main() {
    let steal = StealMeter::start();
    let mut rt = RealTimeTally::default();
    let pythonpath = support::python_packages(
        "pydeps-viz",
        "import mcap, mcap_ros2, websockets",
        &["mcap", "mcap-ros2-support", "websockets"],
    );
    let mut without = (Vec::new(), 0, 0);
    let mut with = (Vec::new(), 0, 0);
    let mut received = Vec::new();
    for round in 0..ROUNDS {
        for (viz, acc) in [(false, &mut without), (true, &mut with)] {
            let _alone = support::alone();
            let (p, missed, fell, client) = run(viz, round, &pythonpath, &mut rt);
            acc.0.extend(p);
            acc.1 += missed;
            acc.2 += usize::from(fell);
            if viz {
                received.push(client["received"].clone());
            }
        }
    }
    let mut t = Table::new(&[
        "servo period",
        "samples",
        "median",
        "p99",
        "max",
        "missed ticks",
        "falls or failed runs",
    ]);
    let mut p99 = [0.0; 2];
    for (i, (name, acc)) in [
        ("walking in place, no viewer", &mut without),
        ("walking in place, viewer with a client", &mut with),
    ]
    .into_iter()
    .enumerate()
    {
        let p = Percentiles::of(&mut acc.0);
        p99[i] = p.p99;
        t.row([
            name.to_string(),
            p.count.to_string(),
            format!("{:.1} us", p.median),
            format!("{:.0} us", p.p99),
            format!("{:.0} us", p.max),
            acc.1.to_string(),
            format!("{} of {ROUNDS}", acc.2),
        ]);
    }
    let mut notes = vec![
        format!(
            "p99 with the viewer / without: {:.2}",
            p99[1] / p99[0].max(1e-9)
        ),
        rt.note(),
    ];
    for (round, r) in received.iter().enumerate() {
        notes.push(format!("the client received, round {}: `{r}`", round + 1));
    }
    let body = format!(
        "Walk in place as a process group, without the viewer and with it serving a client \
         subscribed to `/tf`, `/markers`, `/robot_description` and `state/estimate` for the whole \
         walk, {ROUNDS} rounds each, alternating; the servo's periods after its first \
         second.\n\n{t}\n{}",
        bullets(&notes)
    );
    println!("{body}");
    publish(
        "viz",
        "The servo with a viewer client",
        "cargo bench -p capstep-tests --bench viz",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
