//! How reliably the process group recovers the paper's pushes (a benchmark, not a timed test):
//! `capstep run launch/scenarios/paper-push.toml`, every node its own real-time process, run
//! `CAPSTEP_RUNS` times (default 10) one after the other; each run's outcome (recovered or fell,
//! and when) and the count. Run with `cargo bench -p capstep-launch --bench group_reliability`; it writes
//! `docs/results/group-reliability.md`.

mod support;

use capstep_launch::results::{Table, publish};
use capstep_launch::supervisor::launcher::{LaunchReport, StealMeter};

fn main() {
    let runs = support::count_from_env("CAPSTEP_RUNS", 10);
    let steal = StealMeter::start();
    let mut t = Table::new(&[
        "run",
        "outcome",
        "servo missed ticks",
        "servo periods",
        "real time",
    ]);
    let mut recovered = 0;
    for k in 0..runs {
        let (dir, out) =
            support::capstep_run("paper-push.toml", &format!("reliability-{k}"), &[], &[]);
        let s = support::summary(&dir);
        let outcome = match (s.is_null(), out.status.success()) {
            (false, true) if s["fell"] == false => {
                recovered += 1;
                "recovered".to_string()
            }
            (false, _) => match s["fell_at_s"].as_f64() {
                Some(at) => format!("fell at {at:.2} s"),
                None => format!("no fall, but the run failed ({})", out.status),
            },
            (true, _) => format!(
                "no summary: {}",
                String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            ),
        };
        let number = |v: &serde_json::Value| v.as_u64().map_or("-".to_string(), |n| n.to_string());
        t.row([
            (k + 1).to_string(),
            outcome,
            number(&s["servo_missed_ticks"]),
            number(&s["servo_period_us"]["count"]),
            match LaunchReport::read(&dir).map(|r| r.real_time()) {
                Ok(Ok(())) => "yes".to_string(),
                Ok(Err(why)) => format!("no: {why}"),
                Err(e) => format!("no report: {e}"),
            },
        ]);
        println!("{}", t.to_string().lines().last().unwrap_or(""));
        let _ = std::fs::remove_dir_all(&dir);
    }
    let body = format!(
        "`capstep run launch/scenarios/paper-push.toml`, every node its own real-time process, \
         {runs} runs one after the other (`CAPSTEP_RUNS`). Recovered in {recovered} of \
         {runs}.\n\n{t}"
    );
    println!("{body}");
    publish(
        "group-reliability",
        "The paper's pushes as a process group, run after run",
        "cargo bench -p capstep-launch --bench group_reliability",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
