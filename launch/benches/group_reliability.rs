//! How reliably the process group recovers the paper's pushes (a benchmark, not a timed test):
//! `capstep run launch/scenarios/paper-push.toml`, every node its own real-time process, run
//! `CAPSTEP_RUNS` times (default 10) one after the other; each run's outcome (recovered or fell,
//! and when) and the count. Run with `cargo bench -p capstep-launch --bench group_reliability`.

mod support;

fn main() {
    let runs: usize = std::env::var("CAPSTEP_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    println!(
        "paper-push as a process group, {runs} runs; machine: {}",
        capstep_launch::results::machine_description()
    );
    let mut recovered = 0;
    for k in 0..runs {
        let (dir, out) =
            support::capstep_run("paper-push.toml", &format!("reliability-{k}"), &[], &[]);
        let s = support::summary(&dir);
        let line = match (s.is_null(), out.status.success()) {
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
        println!(
            "run {:>2}: {line} (servo missed ticks: {})",
            k + 1,
            s["servo_missed_ticks"]
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
    println!("recovered {recovered} of {runs}");
}
