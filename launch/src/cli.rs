//! `capstep`: the project's command line (the binary is a thin shell around [`main_from_args`]),
//! on `clap`: `capstep --help` lists the commands, `capstep COMMAND --help` describes each option.
//!
//! Exit status: 0 on success, 1 when the run failed, 2 for a bad command line or file (one line
//! naming the key for a file).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};

use crate::experiments::envelope;
use crate::runs::scenario::Scenario;

/// capstep: the balance-recovery walking-pattern generator of Joe & Oh (2018) and the control
/// stack around it.
#[derive(Debug, Parser)]
#[command(name = "capstep", version, disable_help_subcommand = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The pattern generator in closed loop on the LIPM plant (offline): outputs, summary, plots.
    Pattern(PatternArgs),
    /// The simulated robot with the whole stack: a process group (default) or in one process.
    Run(RunArgs),
    /// `capstep run --single-process`.
    Sim(SimArgs),
    /// Runs a launch profile's process group under the supervisor.
    Launch(LaunchArgs),
    /// Runs one node of the registry as this process (what a launch runs in each process).
    Node(NodeArgs),
    /// Re-runs a node on a log and compares its outputs, or re-publishes recorded topics on a bus.
    Replay(ReplayArgs),
    /// Sweeps push impulses over moments of the gait: the largest recovered at each.
    Envelope(EnvelopeArgs),
    /// SIGKILLs each process of a walking group once at each of three gait phases.
    KillMatrix(KillMatrixArgs),
    /// Drives a running group from the terminal with velocity commands.
    Teleop(TeleopArgs),
}

#[derive(Debug, Args)]
struct TeleopArgs {
    /// The group's output directory (`capstep run --out`, `capstep launch --out`).
    dir: PathBuf,
    /// Walking parameters (TOML) whose `[drive]` limits the keys step within; default: the
    /// group's `walking-params.toml`, else the defaults.
    #[arg(long)]
    params: Option<PathBuf>,
    /// Seconds without a key after which the command drops to a stop.
    #[arg(long, default_value_t = 5.0, value_parser = quiet_seconds)]
    quiet: f64,
}

/// A number of seconds in (0, 3600].
fn quiet_seconds(v: &str) -> Result<f64, String> {
    seconds_up_to(v, 3600.0)
}

/// `capstep teleop DIR`.
fn teleop(a: &TeleopArgs) -> ExitCode {
    let Some(stop) = stop_on_signal("teleop") else {
        return ExitCode::from(1);
    };
    let opts = crate::teleop::TeleopOptions {
        params: a.params.clone(),
        quiet: std::time::Duration::from_secs_f64(a.quiet),
    };
    match crate::teleop::run(&a.dir, &opts, &stop) {
        Ok(r) => {
            println!(
                "capstep teleop: {} commands sent, {} stops after a quiet terminal{}",
                r.sent,
                r.quiet_stops,
                if r.group_ended {
                    "; the group ended"
                } else {
                    ""
                }
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("capstep teleop: {}: {e}", a.dir.display());
            ExitCode::from(match e {
                crate::teleop::TeleopError::Bus(_) | crate::teleop::TeleopError::Params(_) => 2,
                crate::teleop::TeleopError::Terminal(_) => 1,
            })
        }
    }
}

#[derive(Debug, Args)]
struct PatternArgs {
    /// The scenario (TOML, `launch/scenarios/`).
    scenario: PathBuf,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Writes every MPC QP of the run to this file (JSON lines).
    #[arg(long = "dump-qp", value_name = "FILE")]
    dump: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct RunArgs {
    /// The scenario (TOML, `launch/scenarios/`).
    scenario: PathBuf,
    /// Output directory (log, summary, plots, the group's profile).
    #[arg(long)]
    out: PathBuf,
    /// In one process, every node once per tick in a fixed order, bit for bit repeatable.
    #[arg(long)]
    lockstep: bool,
    /// In one process at the wall clock.
    #[arg(long = "single-process")]
    single: bool,
    /// Writes every MPC QP of the run to this file (one process only).
    #[arg(long = "dump-qp", value_name = "FILE")]
    dump: Option<PathBuf>,
    /// Adds the live viewer to the group, serving the Foxglove WebSocket protocol on this port.
    #[arg(long, value_name = "PORT")]
    viz: Option<u16>,
}

#[derive(Debug, Args)]
struct SimArgs {
    /// The scenario (TOML, `launch/scenarios/`).
    scenario: PathBuf,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Every node once per tick in a fixed order, bit for bit repeatable.
    #[arg(long)]
    lockstep: bool,
    /// Writes every MPC QP of the run to this file.
    #[arg(long = "dump-qp", value_name = "FILE")]
    dump: Option<PathBuf>,
}

/// Longest `capstep launch --duration` \[s\]: a year; without `--duration` a group runs until it is
/// stopped.
const MAX_LAUNCH_S: f64 = 365.0 * 24.0 * 3600.0;

/// A number of seconds in (0, [`MAX_LAUNCH_S`]].
fn launch_seconds(v: &str) -> Result<f64, String> {
    seconds_up_to(v, MAX_LAUNCH_S)
}

/// A number of seconds in (0, `most`].
fn seconds_up_to(v: &str, most: f64) -> Result<f64, String> {
    match v.parse::<f64>() {
        Ok(d) if d > 0.0 && d <= most => Ok(d),
        _ => Err(format!("a number of seconds in (0, {most}]")),
    }
}

#[derive(Debug, Args)]
struct LaunchArgs {
    /// The launch profile (TOML, `launch/profiles/`).
    profile: PathBuf,
    /// Stops the group after this many seconds (default: when it is stopped).
    #[arg(long, value_name = "SECONDS", value_parser = launch_seconds, allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Output directory (default: one named after the profile).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Adds the live viewer to the group, serving the Foxglove WebSocket protocol on this port.
    #[arg(long, value_name = "PORT")]
    viz: Option<u16>,
}

#[derive(Debug, Args)]
struct NodeArgs {
    /// Lists the nodes and their arguments.
    #[arg(long, exclusive = true)]
    list: bool,
    /// The node (`capstep node --list`).
    #[arg(required_unless_present = "list")]
    name: Option<String>,
    /// The node's own arguments.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    args: Vec<String>,
}

/// A replay speed in (0, 100].
fn speed(v: &str) -> Result<f64, String> {
    match v.parse::<f64>() {
        Ok(s) if s.is_finite() && s > 0.0 && s <= 100.0 => Ok(s),
        _ => Err("a speed in (0, 100]".into()),
    }
}

#[derive(Debug, Args)]
struct ReplayArgs {
    /// The log.
    file: PathBuf,
    /// Re-runs this node on the inputs it recorded consuming and compares its outputs.
    #[arg(long, conflicts_with_all = ["topics", "speed", "lockstep"])]
    node: Option<String>,
    /// Re-publishes these recorded topics on a bus whose ticks continue the log's.
    #[arg(long, value_delimiter = ',', required_unless_present = "node")]
    topics: Vec<String>,
    /// Re-publishing speed, times real time.
    #[arg(long, value_parser = speed, conflicts_with = "lockstep", allow_negative_numbers = true)]
    speed: Option<f64>,
    /// Publishes each tick once this topic acknowledges the last (a node under test in lockstep).
    #[arg(long, value_name = "ACK_TOPIC")]
    lockstep: Option<String>,
}

/// A push direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Direction {
    /// -x.
    Backward,
    /// +x.
    Forward,
    /// +y.
    Left,
    /// -y.
    Right,
    /// +x +y, at 45 degrees.
    ForwardLeft,
    /// +x -y.
    ForwardRight,
    /// -x +y.
    BackwardLeft,
    /// -x -y.
    BackwardRight,
    /// All eight, every 45 degrees.
    All,
}

impl Direction {
    /// The eight directions, every 45 degrees counter-clockwise from forward.
    const EIGHT: [Direction; 8] = [
        Direction::Forward,
        Direction::ForwardLeft,
        Direction::Left,
        Direction::BackwardLeft,
        Direction::Backward,
        Direction::BackwardRight,
        Direction::Right,
        Direction::ForwardRight,
    ];

    /// The unit vector (x, y); none for [`Direction::All`].
    fn vector(self) -> Option<[f64; 2]> {
        let d = std::f64::consts::FRAC_1_SQRT_2;
        Some(match self {
            Direction::Backward => [-1.0, 0.0],
            Direction::Forward => [1.0, 0.0],
            Direction::Left => [0.0, 1.0],
            Direction::Right => [0.0, -1.0],
            Direction::ForwardLeft => [d, d],
            Direction::ForwardRight => [d, -d],
            Direction::BackwardLeft => [-d, d],
            Direction::BackwardRight => [-d, -d],
            Direction::All => return None,
        })
    }

    /// Its name on the command line.
    fn name(self) -> String {
        clap::ValueEnum::to_possible_value(&self)
            .map_or_else(String::new, |v| v.get_name().to_string())
    }
}

#[derive(Debug, Args)]
struct EnvelopeArgs {
    /// The scenario (TOML): a LIPM (`capstep pattern`) or simulated-robot one.
    scenario: PathBuf,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// The push's directions, comma-separated (`all`: the eight, every 45 degrees).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "all")]
    direction: Vec<Direction>,
    /// The variants of the controller, comma-separated (by default as shipped, footstep
    /// adjustment off, and the step-timing adaptation switched from the file's setting).
    #[arg(long, value_enum, value_delimiter = ',')]
    variant: Vec<crate::experiments::envelope::Variant>,
    /// The first push's start (s).
    #[arg(long, default_value_t = envelope::FIRST_START_S, allow_negative_numbers = true)]
    from: f64,
    /// Between two push starts (s).
    #[arg(long, default_value_t = envelope::EVERY_S, allow_negative_numbers = true)]
    every: f64,
    /// Push starts, in 1..=100.
    #[arg(long, default_value_t = envelope::STARTS, value_parser = clap::value_parser!(u32).range(1..=100))]
    count: u32,
    /// Largest impulse tried [N s].
    #[arg(long = "max", default_value_t = envelope::MAX_IMPULSE_NS, allow_negative_numbers = true)]
    max_ns: f64,
    /// Spacing of the rising impulses [N s].
    #[arg(long = "scan", default_value_t = envelope::SCAN_NS, allow_negative_numbers = true)]
    scan_ns: f64,
    /// Bisection steps after the scan, in 0..=20 (the answer is within scan / 2^steps).
    #[arg(long, default_value_t = envelope::BISECTIONS)]
    steps: u32,
    /// The push's duration (s).
    #[arg(long, default_value_t = envelope::PUSH_S, allow_negative_numbers = true)]
    duration: f64,
    /// Time after the push (with --debris: after the touchdown on the box) to judge the
    /// recovery (s).
    #[arg(long, default_value_t = envelope::SETTLE_S, allow_negative_numbers = true)]
    settle: f64,
    /// Keep every robot run's log, summary and plots in OUT/VARIANT/DIRECTION/runs (by default
    /// only the smallest push that fell at each start is run again with its log, into
    /// OUT/VARIANT/DIRECTION/falls).
    #[arg(long)]
    keep_logs: bool,
    /// The debris sweep instead of the pushes: the highest box the robot steps onto blind and
    /// recovers from, per variant, foot and cover of the sole (writes debris.json, debris.csv).
    #[arg(long, conflicts_with_all = [
        "list", "cell", "merge", "keep_logs", "direction", "every", "count", "max_ns", "scan_ns",
        "duration",
    ])]
    debris: bool,
    /// With --debris: the feet that land on the box, comma-separated (left, right).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "left,right",
        value_parser = crate::experiments::debris::parse_foot,
        requires = "debris"
    )]
    foot: Vec<capstep_sim::scenario::Foot>,
    /// With --debris: how much of the sole the box carries, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "whole,outer,inner",
        requires = "debris"
    )]
    cover: Vec<crate::experiments::debris::Cover>,
    /// With --debris: the highest box tried [m] (by default 5 mm below the swing's apex,
    /// `swing.height_m`, the most allowed).
    #[arg(long = "max-height", requires = "debris")]
    max_height_m: Option<f64>,
    /// With --debris: spacing of the rising heights [m].
    #[arg(long = "height-scan", default_value_t = 0.005, requires = "debris")]
    height_scan_m: f64,
    /// Print the sweep's cells (one variant, direction and start each), one command line each,
    /// and run nothing.
    #[arg(long, conflicts_with_all = ["cell", "merge"])]
    list: bool,
    /// Run only cell K of the sweep (as `--list` numbers them), into OUT/cells/K.
    #[arg(long, value_name = "K", conflicts_with = "merge")]
    cell: Option<usize>,
    /// Join the cells' results in OUT/cells into the sweep's outputs in OUT, and run nothing.
    #[arg(long)]
    merge: bool,
}

#[derive(Debug, Args)]
struct KillMatrixArgs {
    /// The scenario (TOML) of the walking group.
    scenario: PathBuf,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// The processes to kill (default: every one, and the launcher).
    #[arg(long, value_delimiter = ',', value_parser = victim)]
    victims: Vec<String>,
    /// The step whose lift-off the phases are taken from, in 1..=100.
    #[arg(long = "lift-off", default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=100))]
    lift_off: u32,
}

/// A process the kill matrix can kill.
fn victim(v: &str) -> Result<String, String> {
    use crate::experiments::killmatrix::VICTIMS;
    if VICTIMS.contains(&v) {
        Ok(v.to_string())
    } else {
        Err(format!("one of {}", VICTIMS.join(", ")))
    }
}

fn pattern(args: &PatternArgs) -> ExitCode {
    let scenario = match Scenario::load(&args.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("capstep pattern: {e}");
            return ExitCode::from(2);
        }
    };
    match crate::runs::pattern::run_pattern(&scenario, &args.out, args.dump.as_deref()) {
        Ok(run) => {
            let s = &run.summary;
            println!("scenario      {}", s.scenario);
            println!(
                "outcome       {}",
                match s.fell_at_s {
                    Some(t) => format!("FELL at {t:.2} s (capture point no longer capturable)"),
                    None => "recovered / no fall".to_string(),
                }
            );
            println!("simulated     {:.2} s, {} ticks", s.simulated_s, s.ticks);
            println!(
                "max CP error  x {:.3} m, y {:.3} m",
                s.max_cp_error_m[0], s.max_cp_error_m[1]
            );
            println!(
                "max footstep adjustment  x {:.3} m, y {:.3} m",
                s.footstep_adjustment_max_m[0], s.footstep_adjustment_max_m[1]
            );
            println!(
                "ZMP outside allowed region  {:.2e} m; outside soles {:.2e} m",
                s.max_zmp_violation_m, s.max_support_violation_m
            );
            println!(
                "MPC tick      median {:.0} us, p99 {:.0} us, max {:.0} us; QP failures {}",
                s.mpc_solve_us.median, s.mpc_solve_us.p99, s.mpc_solve_us.max, s.qp_failures
            );
            if s.region_share_min < 1.0 {
                println!(
                    "turned feet   the inner boxes kept {:.1} % of the ZMP regions on average, {:.1} % at least",
                    100.0 * s.region_share_mean,
                    100.0 * s.region_share_min
                );
            }
            println!("output        {}", args.out.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("capstep pattern: {e}");
            ExitCode::from(1)
        }
    }
}

/// A flag that Ctrl-C and SIGTERM raise, for a process group to stop in order; `None` (reported)
/// if the handler cannot be installed.
fn stop_on_signal(cmd: &str) -> Option<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    match ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed)) {
        Ok(()) => Some(stop),
        Err(e) => {
            eprintln!("capstep {cmd}: cannot handle signals: {e}");
            None
        }
    }
}

/// `capstep run` (a process group unless `--single-process` or `--lockstep`) and `capstep sim`
/// (one process: `capstep run --single-process`).
fn run(cmd: &str, a: &RunArgs) -> ExitCode {
    use crate::runs::group::{RunMode, run, run_group, screen};
    use crate::runs::simrun::SimScenario;
    let usage = |e: &str| {
        eprintln!("capstep {cmd}: {e}");
        ExitCode::from(2)
    };
    let (out, dump, viz) = (&a.out, &a.dump, a.viz);
    let mode = match (a.lockstep, a.single) {
        (true, _) => RunMode::Lockstep,
        (false, true) => RunMode::SingleProcess,
        (false, false) => RunMode::ProcessGroup,
    };
    let scenario = match SimScenario::load(&a.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("capstep {cmd}: {e}");
            return ExitCode::from(2);
        }
    };
    if scenario.ideal.any() && mode == RunMode::ProcessGroup {
        return usage(
            "[ideal] needs --lockstep or --single-process (the whole stack in one process)",
        );
    }
    if viz.is_some() && mode != RunMode::ProcessGroup {
        return usage("--viz needs the process group (not --lockstep or --single-process)");
    }
    if dump.is_some() && mode == RunMode::ProcessGroup {
        return usage(
            "--dump-qp needs --lockstep or --single-process (the MPC runs in this process)",
        );
    }
    let result = if mode == RunMode::ProcessGroup {
        // Ctrl-C stops the group cleanly (its log is closed and summarised).
        let Some(stop) = stop_on_signal(cmd) else {
            return ExitCode::from(1);
        };
        run_group(&scenario, out, viz, stop)
    } else {
        run(&scenario, mode, out, dump.as_deref())
    };
    match result {
        Ok(r) => {
            println!("{}", screen(&r));
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("capstep {cmd}: {e}");
            ExitCode::from(1)
        }
    }
}

fn launch(a: &LaunchArgs) -> ExitCode {
    use crate::supervisor::launcher::{self, Profile};
    let path = &a.profile;
    let duration = a.duration.map(std::time::Duration::from_secs_f64);
    let mut profile = match Profile::load(path) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("capstep launch: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(port) = a.viz {
        let p = crate::runs::group::viz_process(port, None);
        if profile.processes.iter().any(|q| q.name == p.name) {
            eprintln!(
                "capstep launch: --viz: {} already has a process named {}",
                path.display(),
                p.name
            );
            return ExitCode::from(2);
        }
        profile.processes.push(p);
    }
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| launcher::default_out(&profile));
    let Some(stop) = stop_on_signal("launch") else {
        return ExitCode::from(1);
    };
    match launcher::launch(&profile, duration, &out, stop) {
        Ok(report) => {
            // Reported, and the launch's outcome stands.
            let _ = write_json(
                "launch",
                &out.join(crate::supervisor::launcher::REPORT_FILE),
                &report,
            );
            println!(
                "profile {}: stopped ({}); {}",
                report.profile,
                report.stopped_because,
                if report.failed {
                    "a process FAILED"
                } else {
                    "all processes ended cleanly"
                }
            );
            for p in &report.processes {
                let ended = match (p.exit_code, p.signal) {
                    (Some(c), _) => c.to_string(),
                    (None, Some(sig)) => format!("signal {sig}"),
                    (None, None) => "-".to_string(),
                };
                println!(
                    "  {:<16} exit {:>4} restarts {} {}{}",
                    p.name,
                    ended,
                    p.restarts,
                    if p.failed { "FAILED" } else { "ok" },
                    if p.killed {
                        " (killed: no exit within the grace period after SIGTERM)"
                    } else {
                        ""
                    }
                );
            }
            if report.failed {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            }
        }
        Err(e) => {
            eprintln!("capstep launch: {e}");
            ExitCode::from(1)
        }
    }
}

/// `capstep replay FILE.mcap --topics a,b [--speed X]`: re-publishes recorded topics on a new
/// bus whose ticks continue the log's, and prints the environment that lets live services join.
fn republish(file: &str, log: &[u8], a: &ReplayArgs) -> ExitCode {
    let topics = &a.topics;
    let speed = a.speed.unwrap_or(1.0);
    let lockstep = a.lockstep.clone();
    let from_launch = capstep_bus::BusConfig::from_env();
    let cfg = from_launch
        .clone()
        .unwrap_or_else(|| capstep_bus::BusConfig::isolated("replay"));
    let _files = from_launch
        .is_none()
        .then(|| capstep_bus::BusFilesGuard::new(&cfg));
    let bus = match capstep_bus::Bus::open(&cfg, "replay") {
        Ok(b) => b,
        Err(e) => {
            eprintln!("capstep replay: {e}");
            return ExitCode::from(1);
        }
    };
    let republisher = match crate::replay::Republisher::new(log, &bus, topics) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("capstep replay: {file}: {e}");
            return ExitCode::from(2);
        }
    };
    // The log's first tick is now: live services that join count ticks on from the log's.
    let start = capstep_bus::monotonic_ns();
    let cfg = match from_launch {
        Some(c) => c,
        None => cfg.with_tick_at(republisher.first_tick(), start),
    };
    for (k, v) in cfg.to_env() {
        println!("export {k}={v}");
    }
    let done = match lockstep {
        None => republisher.run(start, speed),
        Some(topic) => match crate::replay::Ack::new(&bus, &topic) {
            Ok(ack) => republisher.run_lockstep(ack, std::time::Duration::from_secs(5)),
            Err(e) => {
                eprintln!("capstep replay: --lockstep: {e}");
                return ExitCode::from(2);
            }
        },
    };
    match done {
        Ok(done) => {
            for (t, n) in done {
                println!("replayed {t}: {n} messages");
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("capstep replay: {e}");
            ExitCode::from(1)
        }
    }
}

fn replay(a: &ReplayArgs) -> ExitCode {
    let file = &a.file.display().to_string();
    let log = match std::fs::read(file) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("capstep replay: {file}: {e}");
            return ExitCode::from(2);
        }
    };
    let Some(node) = &a.node else {
        return republish(file, &log, a);
    };
    match crate::registry::replay_node(node, &log) {
        Ok(report) => {
            println!("{}", serde_json::to_string(&report).unwrap_or_default());
            if report.bit_exact() {
                ExitCode::SUCCESS
            } else {
                if report.mismatches > 0 || report.not_replayed == 0 {
                    eprintln!(
                        "capstep replay: {node}: {} of {} outputs differ{}",
                        report.mismatches,
                        report.compared,
                        report
                            .first_mismatch
                            .as_deref()
                            .map(|m| format!("; first at {m}"))
                            .unwrap_or_default()
                    );
                }
                if let Some(why) = &report.first_not_replayed {
                    eprintln!(
                        "capstep replay: {node}: {} steps not replayed, the log cannot give their \
                         inputs as offered; first at {why}",
                        report.not_replayed
                    );
                }
                ExitCode::from(1)
            }
        }
        Err(e) => {
            eprintln!("capstep replay: {file}: {e}");
            ExitCode::from(2)
        }
    }
}

/// `capstep envelope`: the largest impulse recovered at each push start, per variant and
/// direction.
fn envelope(a: &EnvelopeArgs) -> ExitCode {
    use crate::experiments::envelope::{Logs, Plant, Sweep, Variant, sweep};
    let usage = |e: &str| {
        eprintln!("capstep envelope: {e}");
        ExitCode::from(2)
    };
    if !(a.every > 0.0 && a.every.is_finite() && a.from.is_finite()) {
        return usage("--every must be positive and --from a number");
    }
    let plant = match Plant::load(&a.scenario) {
        Ok(p) => p,
        Err(e) => return usage(&e.to_string()),
    };
    let mut directions: Vec<Direction> = Vec::new();
    for d in a.direction.iter().flat_map(|d| match d {
        Direction::All => Direction::EIGHT.to_vec(),
        d => vec![*d],
    }) {
        if !directions.contains(&d) {
            directions.push(d);
        }
    }
    // A variant whose parameters are those of one before it is measured once.
    let asked = if a.variant.is_empty() {
        Variant::standard(plant.params())
    } else {
        a.variant.clone()
    };
    let mut variants: Vec<(Variant, capstep_common::params::WalkingParams)> = Vec::new();
    for v in asked {
        let mut p = *plant.params();
        v.apply(&mut p);
        match variants.iter().find(|(_, q)| *q == p) {
            Some((same, _)) if *same != v => eprintln!(
                "capstep envelope: {} has the parameters of {} in this file; measured once, as {}",
                v.name(),
                same.name(),
                same.name()
            ),
            Some(_) => {}
            None => variants.push((v, p)),
        }
    }
    if a.debris {
        let variants: Vec<_> = variants.iter().map(|(v, _)| *v).collect();
        return debris(a, &plant, &variants);
    }
    let mut starts: Vec<f64> = (0..a.count)
        .map(|k| a.from + f64::from(k) * a.every)
        .collect();
    // Every cell one deterministic command line: this one with `--cell K`.
    let groups: Vec<(Variant, Direction)> = variants
        .iter()
        .flat_map(|&(v, _)| directions.iter().map(move |&d| (v, d)))
        .collect();
    let cells: Vec<(Variant, Direction, f64)> = groups
        .iter()
        .flat_map(|&(v, d)| starts.iter().map(move |&t| (v, d, t)))
        .collect();
    if a.list {
        let this: Vec<String> = std::env::args()
            .filter(|x| x != "--list")
            .map(|x| shell_word(&x))
            .collect();
        for k in 0..cells.len() {
            println!("{} --cell {k}", this.join(" "));
        }
        return ExitCode::SUCCESS;
    }
    let mut out = a.out.clone();
    let mut groups = groups;
    if let Some(k) = a.cell {
        let Some(&(v, d, t)) = cells.get(k) else {
            return usage(&format!(
                "--cell {k}: the sweep has cells 0 to {}",
                cells.len().saturating_sub(1)
            ));
        };
        (groups, starts) = (vec![(v, d)], vec![t]);
        out = out.join("cells").join(k.to_string());
    }
    let sweep_of = |(variant, direction): (Variant, Direction), starts_s: Vec<f64>| Sweep {
        variant,
        starts_s,
        direction: direction.vector().unwrap_or([1.0, 0.0]),
        duration_s: a.duration,
        max_impulse_ns: a.max_ns,
        scan_ns: a.scan_ns,
        steps: a.steps,
        settle_s: a.settle,
    };
    let out = &out;
    if a.merge {
        let expected: Vec<Sweep> = cells
            .iter()
            .map(|&(v, d, t)| sweep_of((v, d), vec![t]))
            .collect();
        let keys: Vec<(Variant, [f64; 2])> = groups
            .iter()
            .map(|&(v, d)| (v, d.vector().unwrap_or([1.0, 0.0])))
            .collect();
        return match merge_cells(out, &expected, plant.name(), &keys) {
            Ok(envelopes) => {
                let named: Vec<(String, crate::experiments::envelope::Envelope)> = groups
                    .iter()
                    .map(|&(_, d)| d.name())
                    .zip(envelopes)
                    .collect();
                write_envelopes(out, &named, None)
            }
            Err(e) => {
                eprintln!("capstep envelope: --merge: {e}");
                ExitCode::from(1)
            }
        };
    }
    if let Err(e) = std::fs::create_dir_all(out) {
        eprintln!("capstep envelope: {}: {e}", out.display());
        return ExitCode::from(1);
    }
    let done = a.cell.is_some()
        && groups.first().is_some_and(|&g| {
            let logs = group_dir(out, g);
            cell_done(
                out,
                &logs,
                &plant,
                &sweep_of(g, starts.clone()),
                a.keep_logs,
            )
        });
    if done {
        println!(
            "done already: {} (a cell's results are not made again)",
            out.join("envelope.json").display()
        );
        return ExitCode::SUCCESS;
    }
    // The runs' diagnostics (a falling robot's many) go to a file; the terminal shows progress.
    let Some(lines) = diagnostics_into(out) else {
        return ExitCode::from(1);
    };
    let logs = if a.keep_logs { Logs::All } else { Logs::Falls };
    let progress = Progress::new(groups.len() * starts.len(), starts.len());
    let progress = || progress.one_done();
    let mut envelopes = Vec::new();
    for &(v, d) in &groups {
        let logs_dir = group_dir(out, (v, d));
        match sweep(
            &plant,
            &sweep_of((v, d), starts.clone()),
            &logs_dir,
            logs,
            &progress,
        ) {
            Ok(e) => envelopes.push((d.name(), e)),
            Err(crate::experiments::envelope::EnvelopeError::Settings(m)) => return usage(&m),
            Err(e) => {
                eprintln!(
                    "\ncapstep envelope: {e} (the runs' diagnostics: {})",
                    lines.display()
                );
                return ExitCode::from(1);
            }
        }
    }
    if plant.kind() == "robot"
        && envelopes
            .iter()
            .any(|(_, e)| e.fell_ns.iter().any(Option::is_some))
    {
        println!(
            "the smallest push that fell at each start, with its log: {}",
            out.join("VARIANT/DIRECTION/falls").display()
        );
    }
    write_envelopes(out, &envelopes, Some(&lines))
}

/// `capstep envelope --debris`: the highest box recovered per variant, foot and cover.
fn debris(
    a: &EnvelopeArgs,
    plant: &crate::experiments::envelope::Plant,
    variants: &[crate::experiments::envelope::Variant],
) -> ExitCode {
    use crate::experiments::debris::{DebrisCell, debris_csv, debris_sweep, debris_table};
    use crate::experiments::envelope::EnvelopeError;
    let max_height_m = a
        .max_height_m
        .unwrap_or_else(|| crate::experiments::debris::highest_box_m(plant.params()));
    let mut cells = Vec::new();
    for &variant in variants {
        for &foot in &a.foot {
            for &cover in &a.cover {
                let cell = DebrisCell {
                    variant,
                    foot,
                    cover,
                    from_s: a.from,
                    max_height_m,
                    scan_m: a.height_scan_m,
                    steps: a.steps,
                    settle_s: a.settle,
                };
                if !cells.contains(&cell) {
                    cells.push(cell);
                }
            }
        }
    }
    let out = &a.out;
    if let Err(e) = std::fs::create_dir_all(out) {
        eprintln!("capstep envelope: {}: {e}", out.display());
        return ExitCode::from(1);
    }
    let Some(lines) = diagnostics_into(out) else {
        return ExitCode::from(1);
    };
    let progress = Progress::new(cells.len(), 1);
    let progress = || progress.one_done();
    let results = match debris_sweep(plant, &cells, out, &progress) {
        Ok(r) => r,
        Err(EnvelopeError::Settings(m)) => {
            eprintln!("capstep envelope: {m}");
            return ExitCode::from(2);
        }
        Err(e) => {
            eprintln!(
                "capstep envelope: {e} (the runs' diagnostics: {})",
                lines.display()
            );
            return ExitCode::from(1);
        }
    };
    if let Err(code) = write_results(out, "debris", &results, &debris_csv(&results)) {
        return code;
    }
    println!("{}", debris_table(&results));
    println!(
        "debris.json and debris.csv in {}; the lowest box that fell in each cell, with its log, in \
         {}; the runs' diagnostics in {}",
        out.display(),
        out.join("VARIANT/FOOT-COVER/falls").display(),
        lines.display()
    );
    ExitCode::SUCCESS
}

/// The runs' diagnostics (a falling robot's many) into `out/runs.log`, not the terminal; its
/// path, or none (said) if it cannot be created.
fn diagnostics_into(out: &std::path::Path) -> Option<std::path::PathBuf> {
    let lines = out.join("runs.log");
    match std::fs::File::create(&lines) {
        Ok(f) => {
            capstep_bus::diagnostics::lines_to(f);
            Some(lines)
        }
        Err(e) => {
            eprintln!("capstep envelope: {}: {e}", lines.display());
            None
        }
    }
}

/// The cells done and the time left, on a terminal one line kept up to date, elsewhere a line
/// every `every` cells.
struct Progress {
    total: usize,
    every: usize,
    finished: std::sync::atomic::AtomicUsize,
    started: std::time::Instant,
    terminal: bool,
}

impl Progress {
    fn new(total: usize, every: usize) -> Self {
        Self {
            total,
            every: every.max(1),
            finished: std::sync::atomic::AtomicUsize::new(0),
            started: std::time::Instant::now(),
            terminal: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        }
    }

    fn one_done(&self) {
        let n = self
            .finished
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed)
            + 1;
        let spent = self.started.elapsed().as_secs_f64();
        let left = spent / n as f64 * self.total.saturating_sub(n) as f64;
        let line = format!(
            "{n} of {} cells, {spent:.0} s, about {left:.0} s left",
            self.total
        );
        if self.terminal {
            eprint!("\rcapstep envelope: {line} ");
            if n == self.total {
                eprintln!();
            }
        } else if n.is_multiple_of(self.every) {
            eprintln!("capstep envelope: {line}");
        }
    }
}

/// Where the runs of a variant and direction keep their logs under `out`: apart, since their runs
/// share start times and impulses.
fn group_dir(
    out: &std::path::Path,
    (v, d): (crate::experiments::envelope::Variant, Direction),
) -> std::path::PathBuf {
    out.join(v.name()).join(d.name())
}

/// A sweep's results as `out/STEM.json` and `out/STEM.csv`.
fn write_results<T: serde::Serialize>(
    out: &std::path::Path,
    stem: &str,
    json: &T,
    csv: &str,
) -> Result<(), ExitCode> {
    write_json("envelope", &out.join(format!("{stem}.json")), json)?;
    let csv_path = out.join(format!("{stem}.csv"));
    std::fs::write(&csv_path, csv).map_err(|e| {
        eprintln!("capstep envelope: {}: {e}", csv_path.display());
        ExitCode::from(1)
    })
}

/// Writes the envelopes' JSON, CSV, plots (per variant) and tables into `out`.
fn write_envelopes(
    out: &std::path::Path,
    envelopes: &[(String, crate::experiments::envelope::Envelope)],
    lines: Option<&std::path::Path>,
) -> ExitCode {
    use crate::experiments::envelope::{csv, table};
    let named: Vec<_> = envelopes.iter().map(|(n, e)| (n.as_str(), e)).collect();
    let list: Vec<_> = envelopes.iter().map(|(_, e)| e).collect();
    if let Err(code) = write_results(out, "envelope", &list, &csv(&named)) {
        return code;
    }
    // Not one of an earlier run's variants beside this run's.
    for stale in std::fs::read_dir(out).into_iter().flatten().flatten() {
        let name = stale.file_name().to_string_lossy().into_owned();
        if (name.starts_with("polar-") || name.starts_with("heat_map-")) && name.ends_with(".png") {
            let _ = std::fs::remove_file(stale.path());
        }
    }
    let mut variants = Vec::new();
    for (name, e) in &named {
        println!("{name}: {}\n", table(e));
        if !variants.contains(&e.sweep.variant) {
            variants.push(e.sweep.variant);
        }
    }
    for v in variants {
        let mine: Vec<_> = named
            .iter()
            .filter(|(_, e)| e.sweep.variant == v)
            .copied()
            .collect();
        if let Err(e) = crate::experiments::envelope_plot::plot_envelopes(&mine, v, out) {
            eprintln!("capstep envelope: {e}");
            return ExitCode::from(1);
        }
    }
    println!(
        "envelope.json, envelope.csv and the plots in {}{}",
        out.display(),
        lines.map_or(String::new(), |l| format!(
            "; the runs' diagnostics in {}",
            l.display()
        ))
    );
    ExitCode::SUCCESS
}

/// The cells `--cell` wrote into `out/cells/K`, joined per variant and direction ([`merge`]).
///
/// [`merge`]: crate::experiments::envelope::merge
fn merge_cells(
    out: &std::path::Path,
    expected: &[crate::experiments::envelope::Sweep],
    scenario: &str,
    groups: &[(crate::experiments::envelope::Variant, [f64; 2])],
) -> Result<Vec<crate::experiments::envelope::Envelope>, String> {
    use crate::experiments::envelope::{Envelope, merge};
    let mut cells = Vec::new();
    for k in 0..expected.len() {
        let file = out.join("cells").join(k.to_string()).join("envelope.json");
        let text = std::fs::read_to_string(&file)
            .map_err(|e| format!("no cell {k}: {}: {e}", file.display()))?;
        let list: Vec<Envelope> =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", file.display()))?;
        match <[Envelope; 1]>::try_from(list) {
            Ok([e]) => cells.push(e),
            Err(list) => {
                return Err(format!(
                    "{}: {} envelopes, a cell has one",
                    file.display(),
                    list.len()
                ));
            }
        }
    }
    merge(&cells, expected, scenario, groups)
}

/// Whether `out` holds the results of the one-start sweep `sweep` on `plant` (a cell run before,
/// so that rerunning the list resumes it), with every run's logs in `logs` if `keep_logs`.
fn cell_done(
    out: &std::path::Path,
    logs: &std::path::Path,
    plant: &crate::experiments::envelope::Plant,
    sweep: &crate::experiments::envelope::Sweep,
    keep_logs: bool,
) -> bool {
    use crate::experiments::envelope::{Envelope, same_sweep};
    // Only the robot's runs keep logs.
    if keep_logs && plant.kind() == "robot" && !logs.join("runs").is_dir() {
        return false;
    }
    std::fs::read_to_string(out.join("envelope.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Vec<Envelope>>(&t).ok())
        .is_some_and(|list| {
            list.len() == 1 && same_sweep(&list[0].sweep, sweep) && list[0].scenario == plant.name()
        })
}

/// `s` as one word of a POSIX shell's command line.
fn shell_word(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=,:+@".contains(c));
    if plain {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// `capstep kill-matrix`: each victim SIGKILLed once at each gait phase of the `--lift-off`-th
/// step of a process-group run.
fn kill_matrix(a: &KillMatrixArgs) -> ExitCode {
    use crate::experiments::killmatrix::{VICTIMS, matrix, table};
    let victims: Vec<String> = if a.victims.is_empty() {
        VICTIMS.iter().map(|v| v.to_string()).collect()
    } else {
        a.victims.clone()
    };
    let (scenario, out, lift_off) = (&a.scenario, &a.out, a.lift_off);
    if let Err(e) = capstep_sim::scenario::SimScenario::load(scenario) {
        eprintln!("capstep kill-matrix: {e}");
        return ExitCode::from(2);
    }
    let exe = match std::env::current_exe() {
        Ok(e) => e,
        Err(e) => {
            eprintln!("capstep kill-matrix: this executable: {e}");
            return ExitCode::from(1);
        }
    };
    println!(
        "kill matrix of {}; machine: {}",
        scenario.display(),
        crate::results::machine_description()
    );
    let each = |r: &crate::experiments::killmatrix::KillReport| {
        println!(
            "{}",
            table(std::slice::from_ref(r)).lines().last().unwrap_or("")
        );
    };
    let reports = match matrix(&exe, scenario, out, &victims, lift_off, each) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("capstep kill-matrix: {e}");
            return ExitCode::from(1);
        }
    };
    if let Err(code) = write_json("kill-matrix", &out.join("kill-matrix.json"), &reports) {
        return code;
    }
    println!("{}", table(&reports));
    ExitCode::SUCCESS
}

/// Writes `value` as pretty JSON to `path`; a failure is said in one line and is exit status 1.
fn write_json(
    cmd: &str,
    path: &std::path::Path,
    value: &impl serde::Serialize,
) -> Result<(), ExitCode> {
    let json = serde_json::to_string_pretty(value).unwrap_or_default();
    std::fs::write(path, json + "\n").map_err(|err| {
        eprintln!("capstep {cmd}: {}: {err}", path.display());
        ExitCode::from(1)
    })
}

fn node(a: &NodeArgs) -> ExitCode {
    if a.list {
        for n in crate::registry::NODES {
            let replays = if n.replay.is_some() { " (replays)" } else { "" };
            println!(
                "{:<12} {}{replays}\n{:<12} args: {}",
                n.name, n.about, "", n.args
            );
        }
        return ExitCode::SUCCESS;
    }
    match a.name.as_deref().and_then(crate::registry::find) {
        Some(entry) => {
            if !crate::supervisor::launcher::bind_to_launcher() {
                tracing::error!("the launcher that started this process is gone");
                return ExitCode::FAILURE;
            }
            // At its real-time priority from the start, so that a process (restarted, taking
            // over) sets up without competing with the normal ones; its driver asks again.
            capstep_bus::realtime_setup_from_env();
            let code = (entry.main)(&a.args);
            crate::supervisor::launcher::clean_up_if_orphaned();
            code
        }
        None => {
            eprintln!(
                "capstep node: unknown node {} (one of {})",
                a.name.as_deref().unwrap_or(""),
                crate::registry::names()
            );
            ExitCode::from(2)
        }
    }
}

/// The `capstep` command with `args` (the words after the program name).
pub fn main_from_args(args: &[String]) -> ExitCode {
    // Diagnostics through `tracing`, named after the node a process runs.
    let process = match (args.first().map(String::as_str), args.get(1)) {
        (Some("node"), Some(n)) => crate::registry::find(n).map_or("capstep", |e| e.name),
        _ => "capstep",
    };
    capstep_bus::diagnostics::init(process);
    let cli = match Cli::try_parse_from(
        std::iter::once("capstep".to_string()).chain(args.iter().cloned()),
    ) {
        Ok(c) => c,
        Err(e) => {
            // Help and the version go to stdout with status 0; a bad command line to stderr
            // with status 2.
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    match &cli.command {
        Command::Pattern(a) => pattern(a),
        Command::Run(a) => run("run", a),
        Command::Sim(a) => run(
            "sim",
            &RunArgs {
                scenario: a.scenario.clone(),
                out: a.out.clone(),
                lockstep: a.lockstep,
                single: true,
                dump: a.dump.clone(),
                viz: None,
            },
        ),
        Command::Launch(a) => launch(a),
        Command::Node(a) => node(a),
        Command::Replay(a) => replay(a),
        Command::Envelope(a) => envelope(a),
        Command::KillMatrix(a) => kill_matrix(a),
        Command::Teleop(a) => teleop(a),
    }
}
