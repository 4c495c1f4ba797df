//! How reliably the process group recovers the paper's pushes (a benchmark, not a timed test):
//! `capstep run launch/scenarios/paper-push.toml`, every node its own real-time process, run
//! `CAPSTEP_RUNS` times (default 10) one after the other; each run's outcome (recovered or fell,
//! and when) and the count. Run with `cargo bench -p capstep-launch --bench group_reliability`; it writes
//! `docs/results/group-reliability.md`.

mod support;

use capstep_launch::results::{Table, publish};
use capstep_launch::supervisor::launcher::StealMeter;

fn main() {
    let runs: usize = std::env::var("CAPSTEP_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let steal = StealMeter::start();
    let mut t = Table::new(&["run", "outcome", "servo missed ticks", "servo ticks"]);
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
            (false, _) => format!("fell at {} s", s["fell_at_s"]),
            (true, _) => format!(
                "no summary: {}",
                String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            ),
        };
        t.row([
            (k + 1).to_string(),
            outcome,
            s["servo_missed_ticks"].to_string(),
            s["servo_period_us"]["count"].to_string(),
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
    );
}
