//! `capstep launch PROFILE`: starts a launch profile's processes as one group on a bus of their
//! own, supervises them, and shuts them down in order.
//!
//! Every process is this same executable run as `capstep node NODE ARGS...`, so a launch needs no
//! other binary on the machine. The launcher creates an isolated bus (its prefix names the profile
//! and the launcher's pid), passes it to the children in the environment, and removes the bus's
//! files when the group is down, whatever happened.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use capstep_bus::{BusConfig, BusFilesGuard};
use serde::{Deserialize, Serialize};

use crate::registry::{NodeName, RestartPolicy};

/// How long a process gets to stop after SIGTERM before SIGKILL.
pub const STOP_GRACE: Duration = Duration::from_secs(3);
/// How often the launcher looks at its processes.
const SUPERVISE: Duration = Duration::from_millis(10);
/// Restarts allowed per process before the group is stopped.
pub const MAX_RESTARTS: u32 = 5;
/// How long the launcher waits for a process with `wait_ready` to report.
pub const READY_TIMEOUT: Duration = Duration::from_secs(20);

/// Removes a file when dropped, whatever ended the scope.
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        // Nothing to report to in a destructor; a file left names a bus that is gone, which
        // `BusConfig::read_env_file` says.
        let _ = std::fs::remove_file(&self.0);
    }
}

/// One process of a profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    /// Unique name in the profile.
    pub name: String,
    /// The node it runs (a name of the node registry, [`crate::registry`]).
    pub node: NodeName,
    /// Its arguments; `{out}` is replaced by the output directory, `{profile_dir}` by the
    /// directory of the profile file.
    #[serde(default)]
    pub args: Vec<String>,
    /// What to do when it exits.
    pub restart: RestartPolicy,
    /// Shutdown rank: lower stops first (the servo first, to its safe state).
    pub stop_order: u32,
    /// CPUs to pin it to (best effort; empty: no pinning).
    #[serde(default)]
    pub cpus: Vec<usize>,
    /// Wait before a restart \[s\] (0 to 60).
    #[serde(default)]
    pub restart_delay_s: f64,
    /// Real-time priority (SCHED_FIFO, 1 to 99; 0: normal scheduling), best effort.
    #[serde(default)]
    pub priority: u8,
    /// Start the next process only once this one reports it is set up (the recorder, so that it
    /// records from the first sample).
    #[serde(default)]
    pub wait_ready: bool,
    /// Whether the group stops when the process ends for good (it exited and is not restarted).
    /// A process the robot's control does not depend on (the recorder) is not essential: the
    /// group carries on without it.
    #[serde(default = "essential_default")]
    pub essential: bool,
}

fn essential_default() -> bool {
    true
}

/// A launch profile file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    /// Profile name (letters, digits, `-` and `_`).
    pub name: String,
    /// What it is for.
    #[serde(default)]
    pub description: String,
    /// The processes.
    #[serde(rename = "process")]
    pub processes: Vec<ProcessSpec>,
    /// The file it was read from.
    #[serde(skip)]
    pub file: PathBuf,
}

/// Why a launch could not start or did not end well.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// The profile is unreadable or invalid: the file, the key and the reason.
    #[error("{file}: {key}: {message}")]
    Profile {
        /// Path.
        file: String,
        /// Dotted key.
        key: String,
        /// Why.
        message: String,
    },
    /// A process could not be started.
    #[error("process {name}: cannot start: {message}")]
    Spawn {
        /// Process.
        name: String,
        /// OS error.
        message: String,
    },
    /// Files could not be written.
    #[error("{0}")]
    Io(String),
}

impl Profile {
    /// Reads and validates a profile.
    ///
    /// # Errors
    /// [`LaunchError::Profile`]: the file cannot be read, or [`Profile::parse`] refuses it.
    pub fn load(path: &Path) -> Result<Self, LaunchError> {
        let text = std::fs::read_to_string(path).map_err(|e| LaunchError::Profile {
            file: path.display().to_string(),
            key: "file".into(),
            message: e.to_string(),
        })?;
        Self::parse(&text, path)
    }

    /// Validates the profile `text` of the file `path`.
    ///
    /// # Errors
    /// [`LaunchError::Profile`] naming the key and what is wrong with it.
    pub fn parse(text: &str, path: &Path) -> Result<Self, LaunchError> {
        let file = path.display().to_string();
        let err = |key: String, message: String| LaunchError::Profile {
            file: file.clone(),
            key,
            message,
        };
        use capstep_common::params::{ParamError, deserialize_table, parse_toml_table};
        let mut p: Profile =
            parse_toml_table(text)
                .and_then(deserialize_table)
                .map_err(|e| match e {
                    ParamError::Parse { key, message } => err(key, message),
                    other => err(String::new(), other.to_string()),
                })?;
        let name_ok = |s: &str| {
            !s.is_empty()
                && s.len() <= 32
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        };
        p.file = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        if !name_ok(&p.name) {
            return Err(err(
                "name".into(),
                format!("{:?}: 1 to 32 letters, digits, '-' or '_'", p.name),
            ));
        }
        if p.processes.is_empty() {
            return Err(err(
                "process".into(),
                "a profile needs at least one process".into(),
            ));
        }
        for (i, s) in p.processes.iter().enumerate() {
            if !name_ok(&s.name) {
                return Err(err(
                    format!("process[{i}].name"),
                    format!("{:?}: 1 to 32 letters, digits, '-' or '_'", s.name),
                ));
            }
            if p.processes[..i].iter().any(|o| o.name == s.name) {
                return Err(err(
                    format!("process[{i}].name"),
                    format!("{:?} is used twice", s.name),
                ));
            }
            if !(s.restart_delay_s.is_finite() && (0.0..=60.0).contains(&s.restart_delay_s)) {
                return Err(err(
                    format!("process[{i}].restart_delay_s"),
                    format!(
                        "{} is outside the allowed range [0, 60] s",
                        s.restart_delay_s
                    ),
                ));
            }
            if s.priority > 99 {
                return Err(err(
                    format!("process[{i}].priority"),
                    format!("{} is outside the allowed range [0, 99]", s.priority),
                ));
            }
            if let Some(c) = s.cpus.iter().find(|&&c| c >= 1024) {
                return Err(err(
                    format!("process[{i}].cpus"),
                    format!("{c} is not a CPU index (0..1023)"),
                ));
            }
        }
        Ok(p)
    }
}

/// How one process ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProcessReport {
    /// Name.
    pub name: String,
    /// Exit code, if it exited by itself or on SIGTERM.
    pub exit_code: Option<i32>,
    /// The signal that ended it, if one did.
    pub signal: Option<i32>,
    /// Whether it had to be killed after the grace period.
    pub killed: bool,
    /// Times it was restarted.
    pub restarts: u32,
    /// Whether it counts as failed.
    pub failed: bool,
    /// Whether it ended for good while the group ran on (a process that is not essential).
    pub given_up: bool,
    /// Starts of it that asked for SCHED_FIFO (`priority` above 0) and ran without it, as the
    /// kernel showed once it was set up ([`fifo_granted`]).
    #[serde(default)]
    pub fifo_refused: u32,
    /// Starts of it that asked for SCHED_FIFO and ended, or were stopped with the group, before
    /// they were set up: whether the kernel granted it was never seen, so it is not counted as
    /// granted.
    #[serde(default)]
    pub fifo_unverified: u32,
}

/// The file a launch's report is written to in its output directory (`capstep launch`,
/// `capstep run`'s group).
pub const REPORT_FILE: &str = "launch.json";

/// How the launch ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaunchReport {
    /// Profile.
    pub profile: String,
    /// Bus prefix used.
    pub bus_prefix: String,
    /// Why the group stopped.
    pub stopped_because: String,
    /// Per process, in profile order.
    pub processes: Vec<ProcessReport>,
    /// Whether any process failed.
    pub failed: bool,
    /// Share of the machine's CPU time that its hypervisor gave to others while the group ran
    /// (`steal` of `/proc/stat`; 0 where the kernel reports none): on a virtual machine, how much
    /// of the time the group's real-time loops could not run at all, whatever their priority.
    #[serde(default)]
    pub steal: f64,
    /// The part of `steal` that was emulated ([`crate::supervisor::contention`], `CAPSTEP_STEAL`).
    #[serde(default)]
    pub steal_emulated: f64,
}

impl LaunchReport {
    /// The report a launch wrote into its output directory `out` ([`REPORT_FILE`]).
    ///
    /// # Errors
    /// [`LaunchError::Io`]: the file is missing or is no launch report (the message names it).
    pub fn read(out: &Path) -> Result<Self, LaunchError> {
        let path = out.join(REPORT_FILE);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| LaunchError::Io(format!("{}: {e}", path.display())))?;
        serde_json::from_str(&text).map_err(|e| LaunchError::Io(format!("{}: {e}", path.display())))
    }

    /// Whether the group had real time: the machine gave it its CPUs (no more steal than
    /// [`MAX_REAL_TIME_STEAL`]) and every process that asked for SCHED_FIFO ran with it. Err says
    /// why not, in one line.
    ///
    /// # Errors
    /// The reasons the run was not real-time.
    pub fn real_time(&self) -> Result<(), String> {
        let mut why = Vec::new();
        if self.steal > MAX_REAL_TIME_STEAL {
            why.push(format!(
                "the CPU was taken away {:.0} % of the time{} (more than {:.0} %)",
                self.steal * 100.0,
                if self.steal_emulated > 0.0 {
                    format!(", {:.0} % emulated", self.steal_emulated * 100.0)
                } else {
                    String::new()
                },
                MAX_REAL_TIME_STEAL * 100.0
            ));
        }
        let refused: Vec<&str> = self
            .processes
            .iter()
            .filter(|p| p.fifo_refused > 0)
            .map(|p| p.name.as_str())
            .collect();
        if !refused.is_empty() {
            why.push(format!("SCHED_FIFO refused to {}", refused.join(", ")));
        }
        let unverified: Vec<&str> = self
            .processes
            .iter()
            .filter(|p| p.fifo_unverified > 0)
            .map(|p| p.name.as_str())
            .collect();
        if !unverified.is_empty() {
            why.push(format!(
                "SCHED_FIFO not verified for {} (a start ended before it was set up)",
                unverified.join(", ")
            ));
        }
        if why.is_empty() {
            Ok(())
        } else {
            Err(why.join("; "))
        }
    }
}

/// Whether the launches a measurement pools had real time ([`LaunchReport::real_time`]), for the
/// notes of its results page: a figure of a loop's timing from a launch without it says more
/// about the machine than about the stack.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RealTimeTally {
    /// Launches counted.
    pub launches: usize,
    /// The launches without real time: which (its label) and why.
    pub without: Vec<(String, String)>,
}

impl RealTimeTally {
    /// Counts the launch whose output directory is `out`, labelled `label`; one without a
    /// readable report counts as without real time.
    pub fn add(&mut self, label: &str, out: &Path) {
        self.launches += 1;
        let why = match LaunchReport::read(out) {
            Ok(r) => r.real_time().err(),
            Err(e) => Some(e.to_string()),
        };
        if let Some(why) = why {
            self.without.push((label.to_string(), why));
        }
    }

    /// One line: how many of the launches had real time, and why the others had not.
    pub fn note(&self) -> String {
        let had = self.launches - self.without.len();
        let mut s = format!(
            "real time (steal within {:.0} %, SCHED_FIFO granted and verified): {had} of {} launches",
            MAX_REAL_TIME_STEAL * 100.0,
            self.launches
        );
        for (label, why) in &self.without {
            s.push_str(&format!("; not {label}: {why}"));
        }
        s
    }
}

/// The share of the CPU time a hypervisor may take during a launch ([`LaunchReport::steal`]) before
/// the group's real-time figures say more about the host than about the stack: the launcher warns
/// above it, and the real-time tests run such a group again.
pub const MAX_REAL_TIME_STEAL: f64 = 0.05;

/// The CPU time of all CPUs so far and the part of it stolen by the hypervisor [clock ticks], from
/// the first line of `/proc/stat` (None where it cannot be read).
fn cpu_times() -> Option<(u64, u64)> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let fields: Vec<u64> = stat
        .lines()
        .next()?
        .strip_prefix("cpu ")?
        .split_whitespace()
        .map(|f| f.parse().ok())
        .collect::<Option<_>>()?;
    // user nice system idle iowait irq softirq steal [guest guest_nice, counted in user]
    let total = fields.iter().take(8).sum();
    Some((total, *fields.get(7)?))
}

/// Measures the share of the machine's CPU time its hypervisor takes from its start on (`steal`
/// of `/proc/stat`; 0 where the kernel reports none).
#[derive(Debug, Clone, Copy)]
pub struct StealMeter(Option<(u64, u64)>);

impl StealMeter {
    /// From now on.
    pub fn start() -> Self {
        Self(cpu_times())
    }

    /// The share stolen since the start.
    pub fn share(&self) -> f64 {
        steal_between(self.0, cpu_times())
    }
}

/// The share of the CPU time stolen between two [`cpu_times`] readings.
fn steal_between(before: Option<(u64, u64)>, after: Option<(u64, u64)>) -> f64 {
    match (before, after) {
        (Some((t0, s0)), Some((t1, s1))) if t1 > t0 => {
            s1.saturating_sub(s0) as f64 / (t1 - t0) as f64
        }
        _ => 0.0,
    }
}

/// `SCHED_FIFO` of sched(7).
const SCHED_FIFO: u32 = 1;

/// The fields of a `/proc/PID/stat` line from field 3 (the state) on, `[0]` being field 3 of
/// proc(5): the command name, field 2, may hold spaces and parentheses, so they are counted from
/// its closing one.
fn stat_fields(stat: &str) -> Option<Vec<&str>> {
    Some(stat.rsplit_once(')')?.1.split_whitespace().collect())
}

/// The `/proc/PID/stat` line of process `pid`, None when it cannot be read (it has ended).
fn proc_stat(pid: u32) -> Option<String> {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()
}

/// The scheduling policy and real-time priority of a `/proc/PID/stat` line (fields 41 and 40).
fn policy_of_stat(stat: &str) -> Option<(u32, u32)> {
    let fields = stat_fields(stat)?;
    Some((fields.get(38)?.parse().ok()?, fields.get(37)?.parse().ok()?))
}

/// Whether process `pid`'s main thread (where the node's loop runs) has SCHED_FIFO at `priority`;
/// None when its `/proc` entry cannot be read (it has ended).
pub fn fifo_granted(pid: u32, priority: u8) -> Option<bool> {
    let (policy, rt) = policy_of_stat(&proc_stat(pid)?)?;
    Some(policy == SCHED_FIFO && rt == u32::from(priority))
}

/// Process `pid`'s state letter (field 3 of its `/proc/PID/stat`: `R`, `S`, `Z` ...), None when it
/// is gone.
pub fn process_state(pid: u32) -> Option<char> {
    stat_fields(&proc_stat(pid)?)?.first()?.chars().next()
}

struct Running {
    spec: ProcessSpec,
    child: Option<Child>,
    /// The child's pidfd, readable once it exits (none on a kernel without pidfds).
    pidfd: Option<rustix::fd::OwnedFd>,
    restart_at: Option<Instant>,
    restarts: u32,
    last_status: Option<ExitStatus>,
    killed: bool,
    failed: bool,
    given_up: bool,
    /// The current start asked for SCHED_FIFO and has not been looked at yet.
    fifo_unchecked: bool,
    fifo_refused: u32,
    fifo_unverified: u32,
}

impl Running {
    /// A process of `spec` just started as `child`.
    fn started(spec: ProcessSpec, child: Child) -> Self {
        Running {
            fifo_unchecked: spec.priority > 0,
            spec,
            pidfd: pidfd_of(&child),
            child: Some(child),
            restart_at: None,
            restarts: 0,
            last_status: None,
            killed: false,
            failed: false,
            given_up: false,
            fifo_refused: 0,
            fifo_unverified: 0,
        }
    }

    /// Once the current start is set up (its ready file written), whether the kernel gave it the
    /// SCHED_FIFO it asked for; a refusal is counted and said.
    fn check_fifo(&mut self, out: &Path) {
        let Some(child) = self.child.as_ref().filter(|_| self.fifo_unchecked) else {
            return;
        };
        if !out.join("ready").join(&self.spec.name).exists() {
            return;
        }
        self.fifo_unchecked = false;
        match fifo_granted(child.id(), self.spec.priority) {
            Some(true) => {}
            Some(false) => {
                self.fifo_refused += 1;
                tracing::warn!(
                    "capstep launch: {} asked for SCHED_FIFO {} and runs without it (it needs root, CAP_SYS_NICE or an rtprio limit): its loop is not real-time",
                    self.spec.name,
                    self.spec.priority
                );
            }
            // Gone between its ready file and the look.
            None => self.fifo_unverified += 1,
        }
    }

    /// The current start is over (it exited, or the group stops): if its grant was never looked
    /// at, it is counted as unverified.
    fn close_fifo(&mut self) {
        if std::mem::take(&mut self.fifo_unchecked) {
            self.fifo_unverified += 1;
        }
    }
}

/// What a process's exit means: a restart scheduled, the process given up, or the group's end
/// (the reason returned).
fn on_exit(p: &mut Running, status: ExitStatus) -> Option<String> {
    p.last_status = Some(status);
    let restart = match p.spec.restart {
        RestartPolicy::Never => false,
        RestartPolicy::OnFailure => !status.success(),
        RestartPolicy::Always => true,
    };
    if restart && p.restarts < MAX_RESTARTS {
        p.restarts += 1;
        tracing::warn!(
            "capstep launch: {} exited ({status}); restart {} of {MAX_RESTARTS}",
            p.spec.name,
            p.restarts
        );
        p.restart_at = Some(Instant::now() + Duration::from_secs_f64(p.spec.restart_delay_s));
        None
    } else if !p.spec.essential {
        p.failed = !status.success();
        p.given_up = true;
        tracing::warn!(
            "capstep launch: {} exited ({status}); the group carries on without it",
            p.spec.name
        );
        None
    } else {
        p.failed = !status.success();
        Some(format!("{} exited ({status})", p.spec.name))
    }
}

/// A pidfd of `child`, if the kernel has them.
fn pidfd_of(child: &Child) -> Option<rustix::fd::OwnedFd> {
    let pid = rustix::process::Pid::from_raw(child.id() as i32)?;
    rustix::process::pidfd_open(pid, rustix::process::PidfdFlags::empty()).ok()
}

/// Waits up to `timeout`, or until a process exits: a restart starts at once, not at the next
/// look (each process's pidfd becomes readable when it exits).
fn wait_for_an_exit(procs: &[Running], timeout: Duration) {
    let mut fds: Vec<rustix::event::PollFd<'_>> = procs
        .iter()
        .filter_map(|p| p.pidfd.as_ref())
        .map(|fd| rustix::event::PollFd::new(fd, rustix::event::PollFlags::IN))
        .collect();
    let ts = rustix::time::Timespec {
        tv_sec: timeout.as_secs() as _,
        tv_nsec: timeout.subsec_nanos() as _,
    };
    // Without a pidfd (an old kernel), or interrupted: the timeout's sleep, as a poll would.
    if fds.is_empty() || rustix::event::poll(&mut fds, Some(&ts)).is_err() {
        std::thread::sleep(timeout);
    }
}

/// The current pid of the group's process `name` (`{out}/pids/NAME`), once it has started.
pub fn pid_of(out: &Path, name: &str) -> Option<i32> {
    std::fs::read_to_string(out.join("pids").join(name))
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// The current pids of the group's processes started so far.
pub fn group_pids(out: &Path) -> Vec<i32> {
    std::fs::read_dir(out.join("pids"))
        .map(|d| {
            d.flatten()
                .filter_map(|e| std::fs::read_to_string(e.path()).ok()?.trim().parse().ok())
                .collect()
        })
        .unwrap_or_default()
}

fn spawn(
    spec: &ProcessSpec,
    restarts: u32,
    bus: &BusConfig,
    out: &Path,
    profile_file: &Path,
) -> Result<Child, LaunchError> {
    let exe = std::env::current_exe().map_err(|e| LaunchError::Spawn {
        name: spec.name.clone(),
        message: e.to_string(),
    })?;
    let out_s = out.display().to_string();
    let profile_dir = profile_file
        .parent()
        .map_or_else(|| ".".to_string(), |d| d.display().to_string());
    // Every process says when it is set up: the launcher waits for those with `wait_ready`,
    // and looks at the others' scheduling then.
    let ready = out.join("ready").join(&spec.name);
    let _ = std::fs::remove_file(&ready);
    std::fs::create_dir_all(out.join("ready")).map_err(|e| LaunchError::Spawn {
        name: spec.name.clone(),
        message: format!("ready directory: {e}"),
    })?;
    let mut cmd = Command::new(exe);
    cmd.arg("node")
        .arg(spec.node.name())
        .args(spec.args.iter().map(|a| {
            a.replace("{out}", &out_s)
                .replace("{profile_dir}", &profile_dir)
        }))
        .env("CAPSTEP_PROCESS", &spec.name)
        .env(ENV_LAUNCHER_PID, std::process::id().to_string())
        .env(capstep_bus::ENV_RESTARTS, restarts.to_string());
    cmd.env(capstep_bus::ENV_READY_FILE, &ready);
    cmd.env(capstep_bus::ENV_RT_PRIORITY, spec.priority.to_string());
    cmd.env(capstep_recorder::PROFILE_FILE_ENV, profile_file);
    for (k, v) in bus.to_env() {
        cmd.env(k, v);
    }
    // A process's standard output (reports, progress) goes to {out}/logs/NAME.log, so that the
    // launcher's own output stays readable; errors stay on the launcher's standard error.
    let logs = out.join("logs");
    let log = std::fs::create_dir_all(&logs)
        .and_then(|_| {
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(logs.join(format!("{}.log", spec.name)))
        })
        .map_err(|e| LaunchError::Spawn {
            name: spec.name.clone(),
            message: format!("log file: {e}"),
        })?;
    cmd.stdout(log);
    let child = cmd.spawn().map_err(|e| LaunchError::Spawn {
        name: spec.name.clone(),
        message: e.to_string(),
    })?;
    // Operators and tests find a process by name: {out}/pids/NAME holds its current pid.
    let pids = out.join("pids");
    let written = std::fs::create_dir_all(&pids)
        .and_then(|_| std::fs::write(pids.join(&spec.name), child.id().to_string()));
    if let Err(e) = written {
        tracing::warn!("capstep launch: {}: pid file not written: {e}", spec.name);
    }
    if !spec.cpus.is_empty() {
        let mut set = rustix::thread::CpuSet::new();
        for &c in &spec.cpus {
            set.set(c);
        }
        let pid = rustix::process::Pid::from_child(&child);
        if let Err(e) = rustix::thread::sched_setaffinity(Some(pid), &set) {
            tracing::warn!(
                "capstep launch: {}: CPU affinity {:?} not applied: {e}",
                spec.name,
                spec.cpus
            );
        }
    }
    Ok(child)
}

/// Environment variable with the launcher's pid, set for every process it starts.
pub const ENV_LAUNCHER_PID: &str = "CAPSTEP_LAUNCHER_PID";

/// In a process the launcher started: asks the kernel for SIGTERM when the launcher dies, so that
/// the launcher's death (even by SIGKILL) takes its group down and no child keeps running at
/// real-time priority. Returns false when the launcher is already gone (the process should then
/// stop at once). Outside a launch it does nothing.
pub fn bind_to_launcher() -> bool {
    let Some(launcher) = launcher_pid() else {
        return true;
    };
    if let Err(e) =
        rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM))
    {
        tracing::warn!("the launcher's death will not stop this process: {e}");
    }
    // Set before the check: a launcher that dies after it still sends the signal.
    is_parent(launcher)
}

/// The pid of the launcher that started this process ([`ENV_LAUNCHER_PID`]), if one did.
fn launcher_pid() -> Option<i32> {
    std::env::var(ENV_LAUNCHER_PID).ok()?.parse().ok()
}

/// Whether `pid` is this process's parent (an orphan's parent is another process).
fn is_parent(pid: i32) -> bool {
    rustix::process::getppid().map(|p| p.as_raw_pid()) == Some(pid)
}

/// In a process the launcher started, as it ends: if the launcher is gone (so nobody else will),
/// waits up to a second for the group's other processes to end and removes the bus's files once
/// none runs. Every process of an orphaned group does this; whichever ends last finds the bus
/// empty, and removing twice is harmless.
pub fn clean_up_if_orphaned() {
    if launcher_pid().is_none_or(is_parent) {
        return;
    }
    let Some(bus) = BusConfig::from_env() else {
        return;
    };
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(1) {
        match bus.has_live_nodes() {
            Ok(true) => std::thread::sleep(Duration::from_millis(5)),
            Ok(false) => {
                if let Err(e) = bus.remove_files() {
                    tracing::warn!("the launcher is gone and its bus's files remain: {e}");
                }
                return;
            }
            Err(e) => {
                tracing::warn!("the launcher is gone and its bus's files remain: {e}");
                return;
            }
        }
    }
}

fn terminate(child: &Child) {
    let pid = rustix::process::Pid::from_child(child);
    let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
}

/// Runs `profile` until `duration` passes, a termination signal arrives, or a process ends the
/// group; writes into `out`.
pub fn launch(
    profile: &Profile,
    duration: Option<Duration>,
    out: &Path,
    stop: Arc<AtomicBool>,
) -> Result<LaunchReport, LaunchError> {
    std::fs::create_dir_all(out).map_err(|e| LaunchError::Io(format!("{}: {e}", out.display())))?;
    let contention = crate::supervisor::contention::Contention::from_env()
        .map_err(|e| LaunchError::Io(e.to_string()))?;
    let steal_meter = StealMeter::start();
    let bus = BusConfig::isolated(&profile.name);
    let _files = BusFilesGuard::new(&bus);
    // The bus is the launch's own: a private root, and the shared-memory segment every node
    // opens created here and closed to other users before any process starts.
    let private = bus
        .create_private_root()
        .and_then(|()| capstep_bus::Bus::open(&bus, "launcher").map(drop))
        .and_then(|()| bus.restrict_shm_files());
    private.map_err(|e| LaunchError::Io(e.to_string()))?;
    // `cd OUT && iox2 service list` inspects the running group; `capstep teleop OUT` joins it
    // through `OUT/bus.env`, which goes with the group.
    bus.write_iox2_config(out)
        .map_err(|e| LaunchError::Io(e.to_string()))?;
    let env_file = bus
        .write_env_file(out)
        .map_err(|e| LaunchError::Io(e.to_string()))?;
    let _env_file = RemoveOnDrop(env_file);
    let mut procs: Vec<Running> = Vec::new();
    for spec in &profile.processes {
        let mut child = match spawn(spec, 0, &bus, out, &profile.file) {
            Ok(c) => c,
            Err(e) => {
                shutdown(&mut procs);
                return Err(e);
            }
        };
        if spec.wait_ready {
            let ready = out.join("ready").join(&spec.name);
            let t0 = Instant::now();
            while !ready.exists() {
                let gone = matches!(child.try_wait(), Ok(Some(_)));
                if gone || t0.elapsed() > READY_TIMEOUT {
                    let _ = child.kill();
                    let _ = child.wait();
                    shutdown(&mut procs);
                    return Err(LaunchError::Spawn {
                        name: spec.name.clone(),
                        message: if gone {
                            "exited before it was ready".into()
                        } else {
                            format!("not ready after {} s", READY_TIMEOUT.as_secs())
                        },
                    });
                }
                std::thread::sleep(SUPERVISE);
            }
        }
        procs.push(Running::started(spec.clone(), child));
    }
    let start = Instant::now();
    let reason = loop {
        if stop.load(Ordering::Relaxed) {
            break "termination signal".to_string();
        }
        if duration.is_some_and(|d| start.elapsed() >= d) {
            break "duration elapsed".to_string();
        }
        let mut end = None;
        for p in &mut procs {
            // An exit first, so that a restart without delay follows in the same pass.
            // Its ready file may have come since the last look: look while it can be seen
            // (`/proc` keeps an exited child until it is reaped).
            p.check_fifo(out);
            if let Some(Ok(Some(status))) = p.child.as_mut().map(Child::try_wait) {
                p.close_fifo();
                p.child = None;
                p.pidfd = None;
                if let Some(r) = on_exit(p, status) {
                    end = Some(r);
                    break;
                }
            }
            if p.restart_at.is_some_and(|at| Instant::now() >= at) {
                p.restart_at = None;
                match spawn(&p.spec, p.restarts, &bus, out, &profile.file) {
                    Ok(c) => {
                        p.pidfd = pidfd_of(&c);
                        p.child = Some(c);
                        p.fifo_unchecked = p.spec.priority > 0;
                    }
                    Err(e) => {
                        p.failed = true;
                        end = Some(e.to_string());
                        break;
                    }
                }
            }
        }
        if let Some(r) = end {
            break r;
        }
        for p in &mut procs {
            p.check_fifo(out);
        }
        wait_for_an_exit(&procs, SUPERVISE);
    };
    for p in &mut procs {
        p.check_fifo(out);
        p.close_fifo();
    }
    shutdown(&mut procs);
    let processes: Vec<ProcessReport> = procs
        .iter()
        .map(|p| ProcessReport {
            name: p.spec.name.clone(),
            exit_code: p.last_status.and_then(|s| s.code()),
            signal: p.last_status.and_then(|s| {
                use std::os::unix::process::ExitStatusExt;
                s.signal()
            }),
            killed: p.killed,
            restarts: p.restarts,
            failed: p.failed,
            given_up: p.given_up,
            fifo_refused: p.fifo_refused,
            fifo_unverified: p.fifo_unverified,
        })
        .collect();
    let failed = processes.iter().any(|p| p.failed);
    let steal_emulated = contention.as_ref().map_or(0.0, |c| c.share());
    drop(contention);
    let steal = steal_meter.share() + steal_emulated;
    if steal > MAX_REAL_TIME_STEAL {
        tracing::warn!(
            "capstep launch: the CPUs were taken away {:.0} % of the time while the group ran ({:.0} % emulated): its real-time loops lost that much",
            steal * 100.0,
            steal_emulated * 100.0
        );
    }
    Ok(LaunchReport {
        profile: profile.name.clone(),
        bus_prefix: bus.prefix().to_string(),
        stopped_because: reason,
        processes,
        failed,
        steal,
        steal_emulated,
    })
}

/// Stops the processes in `stop_order`: SIGTERM, then SIGKILL after [`STOP_GRACE`].
fn shutdown(procs: &mut [Running]) {
    let mut order: Vec<usize> = (0..procs.len()).collect();
    order.sort_by_key(|&i| procs[i].spec.stop_order);
    for i in order {
        let p = &mut procs[i];
        let Some(mut child) = p.child.take() else {
            continue;
        };
        terminate(&child);
        let t0 = Instant::now();
        let status = loop {
            match child.try_wait() {
                Ok(Some(s)) => break Some(s),
                Ok(None) if t0.elapsed() < STOP_GRACE => std::thread::sleep(SUPERVISE),
                _ => {
                    let _ = child.kill();
                    p.killed = true;
                    break child.wait().ok();
                }
            }
        };
        p.last_status = status;
        // Stopped on request: a clean exit, or death by our SIGTERM, is not a failure.
        let by_term = status.is_some_and(|s| {
            use std::os::unix::process::ExitStatusExt;
            s.success() || s.signal() == Some(15)
        });
        if p.killed || !by_term {
            p.failed = true;
        }
    }
}

/// Where `capstep launch` writes when `--out` is not given.
pub fn default_out(profile: &Profile) -> PathBuf {
    PathBuf::from("out").join(&profile.name)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A supervised process `name` asking for SCHED_FIFO `priority` (0: nothing), running
    /// `sh -c SCRIPT`.
    fn running(name: &str, script: &str, priority: u8) -> Running {
        let child = Command::new("sh")
            .args(["-c", script])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("sh");
        let spec = ProcessSpec {
            name: name.into(),
            node: NodeName::of("servo").expect("servo"),
            args: Vec::new(),
            restart: RestartPolicy::Never,
            stop_order: 0,
            cpus: Vec::new(),
            restart_delay_s: 0.0,
            priority,
            wait_ready: false,
            essential: true,
        };
        Running::started(spec, child)
    }

    #[test]
    fn a_grant_is_counted_refused_once_seen_and_unverified_when_never_seen() {
        let out = std::env::temp_dir().join(format!("capstep-fifo-{}", std::process::id()));
        std::fs::create_dir_all(out.join("ready")).expect("ready directory");
        // Set up (its ready file written) at normal priority: refused, and counted once.
        let mut set_up = running("set-up", "exec sleep 5", 85);
        std::fs::write(out.join("ready/set-up"), "").expect("ready file");
        set_up.check_fifo(&out);
        set_up.check_fifo(&out);
        set_up.close_fifo();
        assert_eq!((set_up.fifo_refused, set_up.fifo_unverified), (1, 0));
        // Ended before its ready file: never seen, so not verified (and not refused).
        let mut early = running("early", "exit 3", 85);
        let status = early.child.as_mut().expect("child").wait().expect("exit");
        assert_eq!(status.code(), Some(3));
        early.check_fifo(&out);
        early.close_fifo();
        assert_eq!((early.fifo_refused, early.fifo_unverified), (0, 1));
        // Set up, then gone (reaped) before the look: its grant was never seen.
        let mut gone = running("gone", "exit 0", 85);
        std::fs::write(out.join("ready/gone"), "").expect("ready file");
        let _ = gone.child.as_mut().expect("child").wait();
        gone.check_fifo(&out);
        gone.close_fifo();
        assert_eq!((gone.fifo_refused, gone.fifo_unverified), (0, 1));
        // A process that asks for nothing is never counted.
        let mut plain = running("plain", "exit 0", 0);
        let _ = plain.child.as_mut().expect("child").wait();
        plain.check_fifo(&out);
        plain.close_fifo();
        assert_eq!((plain.fifo_refused, plain.fifo_unverified), (0, 0));
        if let Some(c) = set_up.child.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn a_tally_says_which_launches_had_no_real_time() {
        let out = std::env::temp_dir().join(format!("capstep-tally-{}", std::process::id()));
        let (good, bad) = (out.join("good"), out.join("bad"));
        for d in [&good, &bad] {
            std::fs::create_dir_all(d).expect("dir");
        }
        let report = |steal: f64| LaunchReport {
            profile: "p".into(),
            bus_prefix: "b".into(),
            stopped_because: "duration elapsed".into(),
            processes: Vec::new(),
            failed: false,
            steal,
            steal_emulated: 0.0,
        };
        for (d, steal) in [(&good, 0.0), (&bad, 0.5)] {
            let json = serde_json::to_string(&report(steal)).expect("json");
            std::fs::write(d.join(REPORT_FILE), json).expect("report");
        }
        let mut t = RealTimeTally::default();
        t.add("round 1", &good);
        t.add("round 2", &bad);
        t.add("round 3", &out.join("missing"));
        assert_eq!(t.launches, 3);
        let labels: Vec<&str> = t.without.iter().map(|(l, _)| l.as_str()).collect();
        assert_eq!(labels, ["round 2", "round 3"]);
        assert!(t.note().starts_with("real time (steal within 5 %, SCHED_FIFO granted and verified): 1 of 3 launches; not round 2: the CPU was taken away 50 %"), "{}", t.note());
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn the_steal_is_the_stolen_share_of_the_cpu_time_between_two_readings() {
        assert_eq!(steal_between(Some((1000, 10)), Some((1400, 110))), 0.25);
        assert_eq!(steal_between(Some((1000, 10)), Some((1400, 10))), 0.0);
        // Unreadable, or no time passed: nothing known to be stolen.
        assert_eq!(steal_between(None, Some((1400, 110))), 0.0);
        assert_eq!(steal_between(Some((1000, 10)), Some((1000, 10))), 0.0);
        // This machine's reading, if it has /proc/stat: totals that grow, steal within them.
        if let Some((total, steal)) = cpu_times() {
            assert!(steal <= total);
        }
    }

    #[test]
    fn the_policy_is_read_past_a_command_name_with_spaces_and_parentheses() {
        // Fields 3 to 52 of proc(5), the policy (41) 1 and the real-time priority (40) 85.
        let mut fields: Vec<String> = (3..=52).map(|f| (f * 10).to_string()).collect();
        fields[40 - 3] = "85".into();
        fields[41 - 3] = "1".into();
        let line = format!("4242 (a (b) c) {}", fields.join(" "));
        assert_eq!(policy_of_stat(&line), Some((1, 85)));
        assert_eq!(policy_of_stat("4242 (short) S 1 2"), None);
        // This process runs at normal priority (the test harness asks for no other): not
        // SCHED_FIFO, whatever the priority asked.
        assert_eq!(fifo_granted(std::process::id(), 85), Some(false));
        assert_eq!(fifo_granted(u32::MAX, 85), None);
    }

    #[test]
    fn a_run_is_real_time_unless_the_cpu_was_taken_or_fifo_refused() {
        let process = |name: &str, fifo_refused| ProcessReport {
            name: name.into(),
            exit_code: Some(0),
            signal: None,
            killed: false,
            restarts: 0,
            failed: false,
            given_up: false,
            fifo_refused,
            fifo_unverified: 0,
        };
        let mut r = LaunchReport {
            profile: "p".into(),
            bus_prefix: "b".into(),
            stopped_because: "duration elapsed".into(),
            processes: vec![process("sim", 0), process("servo", 0)],
            failed: false,
            steal: 0.02,
            steal_emulated: 0.0,
        };
        assert_eq!(r.real_time(), Ok(()));
        r.steal = 0.3;
        r.steal_emulated = 0.25;
        let why = r.real_time().expect_err("steal");
        assert!(
            why.contains("30 %") && why.contains("25 % emulated"),
            "{why}"
        );
        r.steal = 0.0;
        r.processes[1].fifo_refused = 1;
        assert_eq!(
            r.real_time(),
            Err("SCHED_FIFO refused to servo".to_string())
        );
        r.processes[1].fifo_refused = 0;
        r.processes[0].fifo_unverified = 1;
        assert_eq!(
            r.real_time(),
            Err("SCHED_FIFO not verified for sim (a start ended before it was set up)".to_string())
        );
        // An older report without the new fields reads as granted.
        let old = r#"{"profile":"p","bus_prefix":"b","stopped_because":"x","failed":false,
            "processes":[{"name":"sim","exit_code":0,"signal":null,"killed":false,"restarts":0,
            "failed":false,"given_up":false}]}"#;
        let old: LaunchReport = serde_json::from_str(old).expect("old report");
        assert_eq!(old.real_time(), Ok(()));
    }
}
