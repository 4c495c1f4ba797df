//! `capstep kill-matrix`: how the process group lives through the death of each of its processes.
//!
//! Each run is `capstep run SCENARIO` (a process group, every node its own real-time process) in
//! which one process is SIGKILLed once, at a chosen moment of the gait: the moment is found on the
//! group's own bus (the plan's contact flags, the moment a foot lifts off) so that the kill lands
//! in the phase asked for whatever the group's start-up took. What the run then shows is read from
//! its files: the launch report (restarts, why the group stopped), the log (when the killed node
//! stepped again, what the servo did, what the log lost, whether a drive tripped) and the summary
//! (whether the robot fell). For the launcher itself: how long its children outlived it, and what
//! they left on the bus.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use capstep_bus::{Bus, BusConfig, TICK_NS};
use capstep_msg::topics;
use capstep_record::read_topic;
use serde::Serialize;

use capstep_can::protocol::DriveMode;
use capstep_common::servo::ServoState;

use crate::runs::simrun::SimSummary;
use crate::supervisor::launcher::{LaunchReport, group_pids, pid_of};

/// The processes of a walking group that can be killed, and the launcher (`launcher`); `none`
/// kills nothing, for the same figures of an undisturbed run.
pub const VICTIMS: [&str; 8] = [
    "none",
    "recorder",
    "estimator",
    "wbik",
    "pattern-gen",
    "servo",
    "can-io",
    "launcher",
];

/// How long a run may take to come up before it counts as failed.
const START_TIMEOUT: Duration = Duration::from_secs(30);
/// How long after the servo started (the last process of the group) the matrix joins the bus.
const SETTLE: Duration = Duration::from_millis(500);

/// A moment of the gait, counted from a foot's lift-off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Phase {
    /// 20 % into single support.
    EarlySingle,
    /// 80 % into single support.
    LateSingle,
    /// The middle of the double support that follows.
    Double,
}

impl Phase {
    /// The three phases, in gait order.
    pub const ALL: [Phase; 3] = [Phase::EarlySingle, Phase::LateSingle, Phase::Double];

    /// Its name in tables.
    pub fn name(self) -> &'static str {
        match self {
            Phase::EarlySingle => "early single support",
            Phase::LateSingle => "late single support",
            Phase::Double => "double support",
        }
    }

    /// Time after lift-off \[s\], for the walk's timing.
    fn after_lift_off_s(self, timing: &capstep_common::params::TimingParams) -> f64 {
        let (ss, ds) = (timing.single_support_s, timing.double_support_s);
        match self {
            Phase::EarlySingle => 0.2 * ss,
            Phase::LateSingle => 0.8 * ss,
            Phase::Double => ss + 0.5 * ds,
        }
    }
}

/// When to kill.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum KillAt {
    /// At `phase` of the step whose foot lifts off `lift_off`-th (from 1).
    Gait {
        /// The phase.
        phase: Phase,
        /// Which lift-off it counts from.
        lift_off: u32,
    },
    /// This long after the victim started \[ms\] (a robot standing has no gait to time by).
    AfterStart(u64),
}

/// Why a kill run could not be made or read.
#[derive(Debug, thiserror::Error)]
pub enum KillError {
    /// The group could not be started or did not come up.
    #[error("{0}")]
    Start(String),
    /// Its bus could not be joined to time the kill.
    #[error("joining the group's bus: {0}")]
    Bus(#[from] capstep_bus::BusError),
    /// A file of the run.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The run's log.
    #[error(transparent)]
    Log(#[from] capstep_record::RecordError),
    /// The run's log could not be put together.
    #[error(transparent)]
    Run(#[from] crate::runs::group::RunError),
}

fn file_err(path: &Path, e: impl std::fmt::Display) -> KillError {
    KillError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// What one kill run showed.
#[derive(Debug, Clone, Serialize)]
pub struct KillReport {
    /// The process killed (`launcher`: the launcher).
    pub victim: String,
    /// When it was killed.
    pub at: KillAt,
    /// Bus tick of the kill.
    pub killed_at_tick: u64,
    /// The simulator's time at the kill \[s\].
    pub killed_at_s: Option<f64>,
    /// Why the group stopped (the launch report), or `None` where the launcher was the victim.
    pub stopped_because: Option<String>,
    /// Times the victim was restarted.
    pub restarts: u32,
    /// From the kill to the first step of the victim's next life \[ms\] (the recorder: to the first
    /// sample of its next segment).
    pub back_after_ms: Option<f64>,
    /// Ticks in which the servo held (no valid plan or targets), from the kill to the run's end.
    pub servo_held_ticks: u64,
    /// Ticks the servo's loop missed (its deadline passed before it ran), from the kill on.
    pub servo_missed_ticks: u64,
    /// Ticks from the last servo status logged before the kill on that the log has no servo
    /// status of: the servo away or late, or the log short of them (a recorder killed loses what
    /// it had not written yet) [ticks = ms].
    pub lost_ticks: u64,
    /// Whether a drive tripped its watchdog.
    pub drive_tripped: bool,
    /// Whether the robot fell, and when \[s\] (`None`: no summary, the run did not finish).
    pub fell: Option<bool>,
    /// When it fell \[s\].
    pub fell_at_s: Option<f64>,
    /// Steps the robot took.
    pub steps_taken: Option<u64>,
    /// The launcher: how long its last child outlived it \[ms\].
    pub children_gone_ms: Option<f64>,
    /// The launcher: files of the group left in `/dev/shm` and its bus root afterwards.
    pub left_on_bus: Option<usize>,
}

/// The output directory of the matrix's cell of `victim` at `phase`, under `out`.
pub fn cell_dir(out: &Path, victim: &str, phase: Phase) -> PathBuf {
    out.join(format!("{victim}-{phase:?}").to_lowercase())
}

/// A cell of the matrix that could not be run.
#[derive(Debug, thiserror::Error)]
#[error("{victim} at {phase}: {source}")]
pub struct CellError {
    /// The process to be killed.
    pub victim: String,
    /// The gait phase.
    pub phase: &'static str,
    /// Why.
    pub source: KillError,
}

/// The matrix: each of `victims` killed once at each gait phase ([`Phase::ALL`]) of the
/// `lift_off`-th step of a run of `scenario` (a run per cell, in `out/VICTIM-PHASE`), each
/// report handed to `each` as it comes.
///
/// # Errors
/// The first cell that failed, with the victim and the phase.
pub fn matrix(
    exe: &Path,
    scenario: &Path,
    out: &Path,
    victims: &[String],
    lift_off: u32,
    mut each: impl FnMut(&KillReport),
) -> Result<Vec<KillReport>, CellError> {
    let mut reports = Vec::new();
    for victim in victims {
        for phase in Phase::ALL {
            let at = KillAt::Gait { phase, lift_off };
            let r = kill_run(exe, scenario, &cell_dir(out, victim, phase), victim, at).map_err(
                |source| CellError {
                    victim: victim.clone(),
                    phase: phase.name(),
                    source,
                },
            )?;
            each(&r);
            reports.push(r);
        }
    }
    Ok(reports)
}

/// One kill: runs `scenario` as a process group (`exe run SCENARIO --out OUT`, `exe` being the
/// `capstep` executable) and SIGKILLs `victim` `at` the moment asked.
///
/// # Errors
/// [`KillError`]: the group did not start, its bus or its files could not be read.
pub fn kill_run(
    exe: &Path,
    scenario: &Path,
    out: &Path,
    victim: &str,
    at: KillAt,
) -> Result<KillReport, KillError> {
    let _ = std::fs::remove_dir_all(out);
    std::fs::create_dir_all(out).map_err(|e| file_err(out, e))?;
    let walking = capstep_sim::scenario::SimScenario::load(scenario)
        .map_err(|e| KillError::Start(e.to_string()))?
        .walking;
    // Its output into a file, read when it is over: a pipe nobody reads until then could fill.
    let output_path = out.join("capstep-run.txt");
    let output = std::fs::File::create(&output_path).map_err(|e| file_err(&output_path, e))?;
    let mut run = Command::new(exe)
        .arg("run")
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(output)
        .spawn()
        .map_err(|e| KillError::Start(format!("{}: {e}", exe.display())))?;
    let killed = kill_when_due(&mut run, out, victim, at, &walking.timing);
    let killed = match killed {
        Ok(k) => k,
        Err(e) => {
            let _ = run.kill();
            let _ = run.wait();
            return Err(e);
        }
    };
    if victim == "launcher" {
        return Ok(launcher_outcome(&mut run, at, killed));
    }
    run.wait().map_err(|e| KillError::Start(e.to_string()))?;
    let report = LaunchReport::read(out).map_err(|e| {
        let said = std::fs::read_to_string(&output_path).unwrap_or_default();
        KillError::Start(format!("{e}; capstep run: {}", said.trim()))
    })?;
    let restarts = report
        .processes
        .iter()
        .find(|p| p.name == victim)
        .map_or(0, |p| p.restarts);
    // None when the run did not get as far as its summary.
    let summary: Option<SimSummary> = std::fs::read_to_string(out.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let log = crate::runs::group::read_segments(&out.join("run.mcap"))?;
    let back_after_ms = if victim == "recorder" {
        recorder_back_after(out, killed.tick)?
    } else {
        node_back_after(&log, victim, killed.tick)?
    };
    let servo = read_topic(&log, &topics::SERVO_STATUS)?;
    let after: Vec<_> = servo
        .iter()
        .filter(|s| s.msg.header.tick >= killed.tick)
        .collect();
    let servo_held_ticks = after
        .iter()
        .filter(|s| s.msg.state == ServoState::Holding.code())
        .count() as u64;
    // The loop's count of missed ticks grows within a life and starts again with the next.
    let servo_missed_ticks = after
        .windows(2)
        .map(|w| match w[1].msg.header.seq {
            1 => w[1].msg.missed_ticks,
            _ => w[1].msg.missed_ticks.saturating_sub(w[0].msg.missed_ticks),
        })
        .sum();
    // From the last status before the kill: a recorder killed loses what it had not written.
    let from = servo
        .iter()
        .rposition(|s| s.msg.header.tick < killed.tick)
        .unwrap_or(0);
    let lost_ticks = match (servo.get(from), servo.last()) {
        (Some(a), Some(b)) => {
            (b.msg.header.tick - a.msg.header.tick + 1).saturating_sub((servo.len() - from) as u64)
        }
        _ => 0,
    };
    let killed_at_s = read_topic(&log, &topics::SIM_TRUTH)?
        .iter()
        .find(|t| t.msg.header.tick >= killed.tick)
        .map(|t| t.msg.time);
    let drive_tripped = read_topic(&log, &topics::SENSORS_JOINTS)?.iter().any(|j| {
        let n = (j.msg.count as usize).min(capstep_msg::MAX_JOINTS);
        j.msg.drive_state[..n].contains(&(DriveMode::Fault as u8))
    });
    Ok(KillReport {
        victim: victim.to_string(),
        at,
        killed_at_tick: killed.tick,
        killed_at_s,
        stopped_because: Some(report.stopped_because),
        restarts,
        back_after_ms,
        servo_held_ticks,
        servo_missed_ticks,
        lost_ticks,
        drive_tripped,
        fell: summary.as_ref().map(|s| s.fell),
        fell_at_s: summary.as_ref().and_then(|s| s.fell_at_s),
        steps_taken: summary.as_ref().map(|s| s.steps_taken),
        children_gone_ms: None,
        left_on_bus: None,
    })
}

/// The kill itself: the victim's pid, the bus, and the tick it died at.
struct Kill {
    tick: u64,
    bus: BusConfig,
    /// Every process of the group when it was killed (the launcher's children).
    children: Vec<i32>,
}

/// Waits for the group, then for the moment `at`, and SIGKILLs `victim` (the launcher: `run`).
fn kill_when_due(
    run: &mut Child,
    out: &Path,
    victim: &str,
    at: KillAt,
    timing: &capstep_common::params::TimingParams,
) -> Result<Kill, KillError> {
    let t0 = Instant::now();
    // The servo is the last process of the group: once it runs, all do.
    let servo = loop {
        if let Some(p) = pid_of(out, "servo") {
            break p;
        }
        if let Ok(Some(status)) = run.try_wait() {
            return Err(KillError::Start(format!(
                "capstep run ended before its group was up: {status}"
            )));
        }
        if t0.elapsed() > START_TIMEOUT {
            return Err(KillError::Start("the group did not come up".into()));
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    // Read until the servo runs the executable (the pid exists a moment before its environment).
    let bus = loop {
        if let Some(bus) = bus_of(servo) {
            break bus;
        }
        if t0.elapsed() > START_TIMEOUT {
            return Err(KillError::Start(
                "the servo has no bus in its environment".into(),
            ));
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let due_tick = match at {
        KillAt::AfterStart(ms) => {
            std::thread::sleep(Duration::from_millis(ms));
            bus.tick_now()
        }
        KillAt::Gait { phase, lift_off } => {
            // Joining once the group is set up, so as not to add a node to its start.
            std::thread::sleep(SETTLE);
            let lifted = lift_off_tick(&bus, lift_off, run)?;
            lifted + capstep_node::ticks(phase.after_lift_off_s(timing))
        }
    };
    while bus.tick_now() < due_tick {
        let left = (due_tick - bus.tick_now()) * TICK_NS;
        std::thread::sleep(Duration::from_nanos(left.min(1_000_000)));
    }
    let children = group_pids(out);
    let tick = bus.tick_now();
    if victim == "none" {
        return Ok(Kill {
            tick,
            bus,
            children,
        });
    }
    let pid = if victim == "launcher" {
        run.id() as i32
    } else {
        pid_of(out, victim)
            .ok_or_else(|| KillError::Start(format!("no process {victim} in the group")))?
    };
    let pid = rustix::process::Pid::from_raw(pid)
        .ok_or_else(|| KillError::Start(format!("{victim}: pid {pid}")))?;
    rustix::process::kill_process(pid, rustix::process::Signal::KILL)
        .map_err(|e| KillError::Start(format!("SIGKILL {victim}: {e}")))?;
    Ok(Kill {
        tick,
        bus,
        children,
    })
}

/// The bus a process of the group runs on, from its environment.
fn bus_of(pid: i32) -> Option<BusConfig> {
    let environ = std::fs::read(format!("/proc/{pid}/environ")).ok()?;
    let vars: Vec<(String, String)> = environ
        .split(|&b| b == 0)
        .filter_map(|kv| {
            let kv = String::from_utf8_lossy(kv);
            let (k, v) = kv.split_once('=')?;
            Some((k.to_string(), v.to_string()))
        })
        .collect();
    BusConfig::from_lookup(|k| {
        vars.iter()
            .find(|(name, _)| name == k)
            .map(|(_, v)| v.clone())
    })
}

/// The bus tick at which pattern-gen's plan lifts a foot off for the `n`-th time (from 1).
fn lift_off_tick(bus: &BusConfig, n: u32, run: &mut Child) -> Result<u64, KillError> {
    let node = Bus::open(bus, "kill-matrix")?;
    let mut plans = node.subscriber(&topics::PLAN_PATTERN)?;
    let mut seen = 0;
    let mut both_down = false;
    let t0 = Instant::now();
    loop {
        while let Some(p) = plans.receive_unchecked()? {
            let single = p.contact[0] != p.contact[1];
            if single && both_down {
                seen += 1;
                if seen >= n {
                    return Ok(p.header.tick);
                }
            }
            both_down = p.contact == [true, true];
        }
        if let Ok(Some(status)) = run.try_wait() {
            return Err(KillError::Start(format!(
                "capstep run ended before lift-off {n}: {status}"
            )));
        }
        if t0.elapsed() > START_TIMEOUT {
            return Err(KillError::Start(format!("no lift-off {n} in the plans")));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// From the kill to the first step of `node`'s next life \[ms\], from its step records.
fn node_back_after(log: &[u8], node: &str, killed: u64) -> Result<Option<f64>, KillError> {
    let steps = read_topic(log, &topics::NODE_STEPS)?;
    Ok(steps
        .iter()
        .find(|s| s.msg.header.seq == 1 && s.msg.header.tick > killed && s.msg.node() == node)
        .map(|s| (s.msg.header.tick - killed) as f64 * TICK_NS as f64 * 1e-6))
}

/// From the kill to the first servo status of the recorder's next segment \[ms\].
fn recorder_back_after(out: &Path, killed: u64) -> Result<Option<f64>, KillError> {
    let path = capstep_record::segment_path(&out.join("run.mcap"), 1);
    let Ok(second) = std::fs::read(&path) else {
        return Ok(None);
    };
    let (after, _) = capstep_record::read_topic_until_damage(&second, &topics::SERVO_STATUS);
    Ok(after
        .first()
        .map(|s| s.msg.header.tick.saturating_sub(killed) as f64 * TICK_NS as f64 * 1e-6))
}

/// Whether process `pid` has ended (gone, or a zombie not yet reaped).
pub fn ended(pid: i32) -> bool {
    u32::try_from(pid)
        .ok()
        .and_then(crate::supervisor::launcher::process_state)
        .is_none_or(|state| state == 'Z')
}

/// The files of bus `bus` still in `/dev/shm` and in its root.
pub fn left_on_bus(bus: &BusConfig) -> usize {
    let in_root = std::fs::read_dir(bus.root()).map_or(0, |d| d.count());
    bus.shm_files().len() + in_root + usize::from(bus.root().exists())
}

/// The launcher killed: how long its children outlived it, and what they left.
fn launcher_outcome(run: &mut Child, at: KillAt, killed: Kill) -> KillReport {
    let _ = run.wait();
    let t0 = Instant::now();
    // Waited for up to ten seconds: the requirement is one, and a longer wait shows by how much.
    while !killed.children.iter().all(|&p| ended(p)) && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let children_gone_ms = t0.elapsed().as_secs_f64() * 1e3;
    KillReport {
        victim: "launcher".into(),
        at,
        killed_at_tick: killed.tick,
        killed_at_s: None,
        stopped_because: None,
        restarts: 0,
        back_after_ms: None,
        servo_held_ticks: 0,
        servo_missed_ticks: 0,
        lost_ticks: 0,
        drive_tripped: false,
        fell: None,
        fell_at_s: None,
        steps_taken: None,
        children_gone_ms: Some(children_gone_ms),
        left_on_bus: Some(left_on_bus(&killed.bus)),
    }
}

/// The matrix as a Markdown table.
pub fn table(reports: &[KillReport]) -> String {
    let mut t = crate::results::Table::new(&[
        "killed",
        "when (simulated time)",
        "restarts",
        "back after [ms]",
        "servo held [ticks]",
        "servo missed [ticks]",
        "no servo status [ticks]",
        "drive tripped",
        "fell",
        "group stopped because",
    ]);
    for r in reports {
        let when = match r.at {
            KillAt::Gait { phase, .. } => phase.name().to_string(),
            KillAt::AfterStart(ms) => format!("{ms} ms after start"),
        } + &r
            .killed_at_s
            .map_or(String::new(), |t| format!(" ({t:.2} s)"));
        let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.0}"));
        if r.victim == "launcher" {
            t.row([
                "launcher".to_string(),
                when,
                "-".into(),
                format!("children gone after {} ms", opt(r.children_gone_ms)),
                "-".into(),
                "-".into(),
                "-".into(),
                "-".into(),
                "-".into(),
                format!("{} files left on the bus", r.left_on_bus.unwrap_or(0)),
            ]);
            continue;
        }
        let fell = match (r.fell, r.fell_at_s) {
            (Some(true), Some(t)) if r.killed_at_s.is_some_and(|k| t < k) => {
                format!("yes, at {t:.2} s, before the kill")
            }
            (Some(true), Some(t)) => format!("yes, at {t:.2} s"),
            (Some(false), _) => "no".into(),
            _ => "no summary".into(),
        };
        t.row([
            r.victim.clone(),
            when,
            r.restarts.to_string(),
            opt(r.back_after_ms),
            r.servo_held_ticks.to_string(),
            r.servo_missed_ticks.to_string(),
            r.lost_ticks.to_string(),
            if r.drive_tripped { "yes" } else { "no" }.to_string(),
            fell,
            r.stopped_because.as_deref().unwrap_or("-").to_string(),
        ]);
    }
    t.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(victim: &str, killed_at_s: Option<f64>, fell: Option<(bool, f64)>) -> KillReport {
        KillReport {
            victim: victim.into(),
            at: KillAt::Gait {
                phase: Phase::LateSingle,
                lift_off: 2,
            },
            killed_at_tick: 3000,
            killed_at_s,
            stopped_because: Some("duration elapsed".into()),
            restarts: 1,
            back_after_ms: Some(312.4),
            servo_held_ticks: 7,
            servo_missed_ticks: 2,
            lost_ticks: 0,
            drive_tripped: false,
            fell: fell.map(|f| f.0),
            fell_at_s: fell.map(|f| f.1),
            steps_taken: Some(6),
            children_gone_ms: None,
            left_on_bus: None,
        }
    }

    #[test]
    fn the_table_says_when_a_fall_came_before_the_kill() {
        let rows = table(&[
            report("servo", Some(3.0), Some((false, 0.0))),
            report("estimator", Some(3.0), Some((true, 2.5))),
            report("wbik", Some(3.0), Some((true, 4.1))),
            report("sim", Some(3.0), None),
        ]);
        let lines: Vec<&str> = rows.lines().collect();
        assert_eq!(lines.len(), 6, "{rows}");
        assert!(lines[2].starts_with("| servo | late single support (3.00 s) | 1 | 312 | 7 | 2 | 0 | no | no | duration elapsed |"), "{}", lines[2]);
        assert!(
            lines[3].contains("yes, at 2.50 s, before the kill"),
            "{}",
            lines[3]
        );
        assert!(lines[4].contains("| yes, at 4.10 s |"), "{}", lines[4]);
        assert!(lines[5].contains("no summary"), "{}", lines[5]);
        // Every row has the header's columns.
        let columns = lines[0].matches('|').count();
        assert!(
            lines.iter().all(|l| l.matches('|').count() == columns),
            "{rows}"
        );
    }

    #[test]
    fn the_launcher_s_row_says_how_long_its_children_outlived_it() {
        let mut r = report("launcher", None, None);
        r.at = KillAt::AfterStart(1500);
        r.children_gone_ms = Some(41.7);
        r.left_on_bus = Some(0);
        let rows = table(&[r]);
        let row = rows.lines().nth(2).expect("row");
        assert_eq!(
            row,
            "| launcher | 1500 ms after start | - | children gone after 42 ms | - | - | - | - | - | 0 files left on the bus |"
        );
    }

    #[test]
    fn a_process_has_ended_when_it_is_gone_or_a_zombie() {
        assert!(!ended(std::process::id() as i32));
        assert!(ended(-1));
        let mut child = std::process::Command::new("true").spawn().expect("true");
        let pid = child.id() as i32;
        // Not yet reaped: a zombie once it exits.
        let t0 = Instant::now();
        while !ended(pid) && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(
            crate::supervisor::launcher::process_state(pid as u32),
            Some('Z')
        );
        child.wait().expect("reaped");
        assert!(ended(pid));
    }
}
