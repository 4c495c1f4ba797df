//! The servo loop does not depend on the MPC: with pattern-gen stalling (30 ms sleeps) and then
//! killed with SIGKILL, the servo keeps its 1 kHz ticks, holds safely once the last plan's horizon
//! is over, and follows again when pattern-gen is back. Compared with the same group without
//! stalls, in one test run.

use std::process::Command;
use std::time::Duration;

use capstep_msg::topics;
use capstep_record::read_topic;

mod support;

struct Run {
    /// (tick, state, reason) of every servo status, in order.
    status: Vec<(u64, u8, u8)>,
    /// (tick, valid_from, valid_until) of every plan.
    plans: Vec<(u64, u64, u64)>,
    report: capstep_launch::supervisor::launcher::LaunchReport,
}

fn run_group(name: &str, stall: &str, seconds: f64, kill_after: Option<f64>) -> Run {
    let _alone = support::alone();
    let dir = std::env::temp_dir().join(format!("capstep-servo-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let profile = dir.join("p.toml");
    let pattern_gen = format!(
        "node = \"pattern-gen\"\nargs = [{stall}]\nrestart = \"on-failure\"\nrestart_delay_s = 2.5"
    );
    std::fs::write(
        &profile,
        support::chain_profile("servo-indep", &pattern_gen),
    )
    .expect("profile");
    let mut child = Command::new(env!("CARGO_BIN_EXE_capstep-it"))
        .arg("launch")
        .arg(&profile)
        .args(["--duration", &seconds.to_string(), "--out"])
        .arg(&dir)
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("capstep runs");
    if let Some(after) = kill_after {
        std::thread::sleep(Duration::from_secs_f64(after));
        let pid: i32 = std::fs::read_to_string(dir.join("pids/pattern-gen"))
            .expect("pid file")
            .trim()
            .parse()
            .expect("pid");
        let pid = rustix::process::Pid::from_raw(pid).expect("pid > 0");
        rustix::process::kill_process(pid, rustix::process::Signal::KILL).expect("SIGKILL");
    }
    assert!(
        child.wait().expect("exits").success(),
        "launch failed in {}",
        dir.display()
    );
    let log = std::fs::read(dir.join("run.mcap")).expect("log");
    let status = read_topic(&log, &topics::SERVO_STATUS)
        .expect("status")
        .iter()
        .map(|l| (l.msg.header.tick, l.msg.state, l.msg.reason))
        .collect();
    let plans = read_topic(&log, &topics::PLAN_PATTERN)
        .expect("plans")
        .iter()
        .map(|l| {
            let w = capstep_servo::plan_window(&l.msg);
            (l.msg.header.tick, w.valid_from, w.valid_until)
        })
        .collect();
    let report = support::launch_report(&dir);
    let _ = std::fs::remove_dir_all(&dir);
    Run {
        status,
        plans,
        report,
    }
}

/// Ticks the servo skipped: gaps in the tick sequence of its status, once it has started.
fn missed(status: &[(u64, u8, u8)]) -> u64 {
    status.windows(2).map(|w| w[1].0 - w[0].0 - 1).sum()
}

fn first_tick_after(status: &[(u64, u8, u8)], after: u64, state: u8) -> Option<u64> {
    status
        .iter()
        .find(|(t, s, _)| *t > after && *s == state)
        .map(|(t, _, _)| *t)
}

/// Reason code of a hold for want of a valid plan.
const NO_PLAN: u8 = 1;

/// Ticks after `after` at which the servo held for want of a valid plan.
fn plan_holds(status: &[(u64, u8, u8)], after: u64) -> Vec<u64> {
    status
        .iter()
        .filter(|(t, s, r)| *t > after && *s == 2 && *r == NO_PLAN)
        .map(|(t, _, _)| *t)
        .collect()
}

#[test]
fn servo_keeps_ticking_holds_and_resumes_while_pattern_gen_stalls_and_dies() {
    let ((calm, hard), real_time) = support::in_real_time("servo independence", |_| {
        let calm = run_group("calm", "\"--steps\", \"1000\"", 6.0, None);
        let hard = run_group(
            "hard",
            "\"--stall-ms\", \"30\", \"--stall-every\", \"20\"",
            8.0,
            Some(2.5),
        );
        // Real time if both runs had it.
        let report = if calm.report.real_time().is_err() {
            calm.report.clone()
        } else {
            hard.report.clone()
        };
        ((calm, hard), report)
    });
    // What holds on any machine: pattern-gen was killed once and restarted, the group did not
    // fail, and the servo, however late its ticks, held once the last plan's horizon was over,
    // never followed past it, and followed the new plans.
    let pg = hard
        .report
        .processes
        .iter()
        .find(|p| p.name == "pattern-gen")
        .expect("pattern-gen");
    assert_eq!(pg.restarts, 1);
    assert!(!hard.report.failed);
    let gap = hard
        .plans
        .windows(2)
        .find(|w| w[1].0 - w[0].0 > 1000)
        .expect("a gap in the plans: pattern-gen was killed");
    let (last_before, _, horizon_end) = gap[0];
    let (back, back_valid_from, _) = gap[1];
    let follows = first_tick_after(&hard.status, 0, 1).expect("follows");
    let holds = plan_holds(&hard.status, follows);
    let hold = *holds.first().expect("holds once the last plan ran out");
    assert!(hold > horizon_end, "hold at {hold}, horizon {horizon_end}");
    // Never following a plan past its horizon (the first hold's status may come late when this
    // machine stalls the servo's process: then no status at all is recorded in between).
    assert!(
        !hard
            .status
            .iter()
            .any(|(t, st, _)| *t > horizon_end && *t < back_valid_from && *st == 1),
        "followed past the horizon {horizon_end}"
    );
    assert!(
        last_before < hold && back > hold,
        "pattern-gen was gone when the hold began"
    );
    assert!(
        first_tick_after(&hard.status, back_valid_from, 1).is_some(),
        "follows again"
    );
    if !real_time {
        return;
    }
    // The servo ran its 1 kHz loop throughout; stalls and the kill cost it no extra ticks beyond
    // the scheduling noise of the calm run on this machine.
    assert!(calm.status.len() > 4000 && hard.status.len() > 6000);
    let (m_calm, m_hard) = (missed(&calm.status), missed(&hard.status));
    // This machine itself skips ticks (a plain 1 ms sleep loop here loses 5-45 ms every few hundred
    // milliseconds, more when it is busy), so the runs are compared by rate, with room for that
    // noise: a servo that waited for pattern-gen would lose a third of its ticks to the 30 ms
    // stalls every 100 ms, and 2.5 s in one piece to the kill.
    let rate = |m: u64, r: &Run| m as f64 / r.status.len() as f64;
    assert!(
        rate(m_hard, &hard) <= 4.0 * rate(m_calm, &calm) + 0.05 && rate(m_hard, &hard) < 0.2,
        "missed ticks: {m_hard} of {} with stalls and kill, {m_calm} of {} without",
        hard.status.len(),
        calm.status.len()
    );
    let longest = hard
        .status
        .windows(2)
        .map(|w| w[1].0 - w[0].0 - 1)
        .max()
        .unwrap_or(0);
    assert!(longest < 200, "the servo stopped for {longest} ticks");
    // Without stalls the servo never lacked a plan once it had one. (It may hold briefly for
    // stale joint targets when this machine delays the IK mock; that is the other safety.)
    let started = first_tick_after(&calm.status, 0, 1).expect("calm run follows");
    assert!(plan_holds(&calm.status, started).is_empty());

    // It holds for want of a plan until the new plans are valid and have arrived, and not after:
    // the restarted generator's first plans (cold solver, and this machine's stalls of up to
    // ~70 ms) may reach the servo some ticks after their valid tick.
    let last_hold = *holds.last().expect("holds");
    assert!(
        last_hold < back_valid_from + 100,
        "still no plan at {last_hold}, plans valid from {back_valid_from}"
    );
    // Following at the end: over the last half second (one status may be a brief hold for stale
    // IK targets, when this machine delays the mock, as above).
    let tail: Vec<u8> = hard.status.iter().rev().take(500).map(|s| s.1).collect();
    let following = tail.iter().filter(|&&st| st == 1).count();
    assert!(
        tail.len() == 500 && following >= 450,
        "following at the end: {following} of the last {} statuses",
        tail.len()
    );
}
