//! `capstep run SCENARIO.toml --out DIR [--lockstep] [--single-process]`: the whole stack against
//! the simulated robot.
//!
//! By default every node is its own process, as on the robot: the simulator, can-io, the
//! estimator, the pattern generator, the whole-body IK, the servo and the recorder, launched as a
//! process group from a profile written into `DIR` (so `capstep launch DIR/profile.toml` runs the
//! same group again). `--single-process` runs the same nodes in one process, paced by the wall
//! clock; `--lockstep` runs them there tick after tick as fast as they go (deterministic: two runs
//! give the same log bit for bit).
//!
//! Either way `DIR` receives `run.mcap`, the plots and `summary.json`; the summary of a process
//! group is computed from its log.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use capstep_common::Side;
use capstep_common::stats::Percentiles;
use capstep_msg::topics;
use capstep_record::read_topic;
use capstep_sim::scenario::Driver;

use crate::registry::NodeName;
use crate::runs::outcome::Outcome;
use crate::runs::simrun::{
    ControllerTiming, PlanMetrics, SimOptions, SimRun, SimRunError, SimScenario, SimSummary,
    run_sim,
};
use crate::supervisor::launcher::{self, ProcessSpec, Profile};

/// How the stack runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunMode {
    /// Every node in its own process, in real time.
    ProcessGroup,
    /// All nodes in one process, in real time.
    SingleProcess,
    /// All nodes in one process, tick after tick.
    Lockstep,
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The single-process run.
    #[error(transparent)]
    Sim(#[from] SimRunError),
    /// The process group.
    #[error(transparent)]
    Launch(#[from] launcher::LaunchError),
    /// The group's log could not be read.
    #[error(transparent)]
    Log(#[from] capstep_record::RecordError),
    /// The scenario asks for what a process group cannot do.
    #[error("{0}")]
    Unsupported(&'static str),
    /// The group's files.
    #[error("{path}: {message}")]
    Output {
        /// File.
        path: PathBuf,
        /// What failed.
        message: String,
    },
}

/// Time the group runs beyond the scenario's duration, for its processes to come up \[s\].
const STARTUP_S: f64 = 1.0;

/// The bus tick at which a group's walk counts its time from (`--walk-origin-tick`): after the
/// processes are up (within 0.2 s of the launcher's epoch as a rule), and fixed, so that a
/// restarted pattern-gen takes the walk up where the clock has it.
pub const WALK_ORIGIN_TICK: u64 = 200;

/// Runs `scenario` in `mode`, writing into `out` (and, in one process, every QP into `dump_qp`).
///
/// # Errors
/// [`RunError`]: the run or its outputs failed.
pub fn run(
    scenario: &SimScenario,
    mode: RunMode,
    out: &Path,
    dump_qp: Option<&Path>,
) -> Result<SimRun, RunError> {
    match mode {
        RunMode::SingleProcess | RunMode::Lockstep => Ok(run_sim(
            scenario,
            &SimOptions {
                log: true,
                plots: true,
                lockstep: mode == RunMode::Lockstep,
                out: out.to_path_buf(),
                dump_qp: dump_qp.map(Path::to_path_buf),
            },
        )?),
        RunMode::ProcessGroup => run_group(scenario, out, None, Arc::new(AtomicBool::new(false))),
    }
}

fn output_err(path: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::Output {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// The process `name` running node `node` of the registry, with the registry's priority,
/// shutdown rank and readiness for it.
fn process(name: &str, node: &str, args: &[String]) -> ProcessSpec {
    // Every name used here is a registry entry (the test of the group profile runs them all).
    let node = NodeName::of(node).unwrap_or_else(|| unreachable!("{node} is in the registry"));
    let e = node.entry();
    ProcessSpec {
        name: name.into(),
        node,
        args: args.to_vec(),
        restart: e.restart,
        stop_order: e.stop_order,
        cpus: Vec::new(),
        restart_delay_s: 0.0,
        priority: e.priority,
        wait_ready: e.wait_ready,
        essential: e.essential,
    }
}

/// The live viewer (the `viz` node) serving on `port` of the local host, checking the velocity
/// commands of its clients against the walking parameters in `params` (a path of the profile;
/// `None`: the defaults).
pub fn viz_process(port: u16, params: Option<&str>) -> ProcessSpec {
    let mut args = vec!["--port".to_string(), port.to_string()];
    if let Some(p) = params {
        args.extend(["--params".to_string(), p.to_string()]);
    }
    process("viz", "viz", &args)
}

/// The process group of `scenario`, whose files (`scenario.toml`, `walking-params.toml`) are in
/// the profile's directory; with `viz`, the live viewer on that port.
pub fn group_profile(scenario: &SimScenario, viz: Option<u16>) -> Profile {
    let s = |v: &str| v.to_string();
    let scenario_arg = [s("--scenario"), s("{profile_dir}/scenario.toml")];
    let params_arg = [s("--params"), s("{profile_dir}/walking-params.toml")];
    let mut processes = vec![
        process(
            "recorder",
            "recorder",
            &[
                s("--out"),
                s("{out}/run.mcap"),
                s("--meta"),
                s("scenario=@{profile_dir}/scenario.toml"),
                s("--meta"),
                format!(
                    "{}=@{{profile_dir}}/walking-params.toml",
                    crate::replay::WALKING_PARAMS_KEY
                ),
                s("--meta"),
                s("mode=process-group"),
            ],
        ),
        process("sim", "sim", &scenario_arg),
        process("can-io", "can-io", &[]),
    ];
    match &scenario.driver {
        Driver::Script(_) => {
            processes.push(process("script", "script", &scenario_arg));
        }
        Driver::Walk(w) => {
            let mut walk = params_arg.to_vec();
            walk.extend([
                s("--steps"),
                w.steps.to_string(),
                s("--step-length"),
                w.step_length_m.to_string(),
                s("--step-width"),
                w.step_width_m.to_string(),
                s("--first-swing"),
                s(match w.first_swing {
                    Side::Left => "left",
                    Side::Right => "right",
                }),
                s("--start-delay"),
                w.start_delay_s.to_string(),
                s("--walk-origin-tick"),
                WALK_ORIGIN_TICK.to_string(),
            ]);
            processes.extend([
                process("estimator", "estimator", &params_arg),
                process("pattern-gen", "pattern-gen", &walk),
                process("wbik", "wbik", &params_arg),
                process("servo", "servo", &[]),
            ]);
        }
    }
    processes.extend(viz.map(|port| viz_process(port, Some(&params_arg[1]))));
    for p in &mut processes {
        p.restart_delay_s = scenario.faults.restart_delay_s;
    }
    Profile {
        name: format!("run-{}", scenario.name)
            .chars()
            .filter(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '_')
            .take(32)
            .collect(),
        description: format!("capstep run {}: {}", scenario.name, scenario.description),
        processes,
        file: PathBuf::new(),
    }
}

/// Writes `profile`, a process group of `scenario`, into `out` with the files it names
/// (`scenario.toml`, `walking-params.toml`) as `profile.toml`; returns it as read back.
///
/// # Errors
/// [`RunError`]: a file cannot be written, or the profile does not read back.
pub fn write_group(
    scenario: &SimScenario,
    out: &Path,
    profile: &Profile,
) -> Result<Profile, RunError> {
    std::fs::create_dir_all(out).map_err(|e| output_err(out, e))?;
    let write = |name: &str, text: &str| {
        let path = out.join(name);
        std::fs::write(&path, text).map_err(|e| output_err(&path, e))
    };
    write("scenario.toml", &scenario.text)?;
    write("walking-params.toml", &scenario.walking.to_toml_string())?;
    let text = toml::to_string(profile).map_err(|e| output_err(out, e))?;
    write("profile.toml", &text)?;
    Ok(Profile::load(&out.join("profile.toml"))?)
}

/// How long `scenario`'s process group runs: its duration and the processes' start-up.
pub fn group_duration(scenario: &SimScenario) -> Duration {
    Duration::from_secs_f64(scenario.duration_s + STARTUP_S)
}

/// Runs the process group of `scenario` (with `viz`, the live viewer on that port) for its
/// duration (or until `stop`), then summarises its
/// log. Its processes are `capstep node ...` of the running executable (as for
/// [`launcher::launch`]): call it from the `capstep` command, not from another program.
///
/// # Errors
/// [`RunError`]: the group could not be launched, a process failed, or the log is unreadable.
pub fn run_group(
    scenario: &SimScenario,
    out: &Path,
    viz: Option<u16>,
    stop: Arc<AtomicBool>,
) -> Result<SimRun, RunError> {
    if scenario.ideal.any() {
        return Err(RunError::Unsupported(
            "[ideal] needs the whole stack in one process (--lockstep or --single-process)",
        ));
    }
    let profile = write_group(scenario, out, &group_profile(scenario, viz))?;
    let started = Instant::now();
    let report = launcher::launch(&profile, Some(group_duration(scenario)), out, stop)?;
    let wall = started.elapsed().as_secs_f64();
    let report_path = out.join(launcher::REPORT_FILE);
    let json = serde_json::to_string_pretty(&report).map_err(|e| output_err(&report_path, e))?;
    std::fs::write(&report_path, json + "\n").map_err(|e| output_err(&report_path, e))?;
    if report.failed {
        let failed: Vec<&str> = report
            .processes
            .iter()
            .filter(|p| p.failed)
            .map(|p| p.name.as_str())
            .collect();
        return Err(output_err(
            &report_path,
            format!(
                "process group failed ({}): {}",
                report.stopped_because,
                failed.join(", ")
            ),
        ));
    }
    let mcap = out.join("run.mcap");
    let log = read_segments(&mcap)?;
    let samples = crate::runs::outcome::RunSamples::of_log(&log)?;
    let mut summary = summary_from_log(&log, &samples, scenario, wall)?;
    summary.machine_steal = report.steal;
    if matches!(scenario.driver, Driver::Walk(_)) {
        // The run's own parameters, recorded in its log.
        let params = crate::replay::walking_params(&log).map_err(|e| output_err(out, e))?;
        crate::runs::plot::plot_sim(&samples, &params, out).map_err(|e| output_err(out, e))?;
    }
    let path = out.join("summary.json");
    let json = serde_json::to_string_pretty(&summary).map_err(|e| output_err(&path, e))?;
    std::fs::write(&path, json + "\n").map_err(|e| output_err(&path, e))?;
    Ok(SimRun {
        summary,
        mcap: Some(mcap),
    })
}

/// The log of a group run: `run.mcap`, or, when the recorder was restarted during the run, its
/// segments merged into one (each read up to its damage, which is reported).
///
/// # Errors
/// A segment cannot be read, or the merged log cannot be written.
pub fn read_segments(mcap: &Path) -> Result<Vec<u8>, RunError> {
    let paths = capstep_record::segments(mcap);
    let mut logs = Vec::with_capacity(paths.len());
    for p in &paths {
        logs.push(std::fs::read(p).map_err(|e| output_err(p, e))?);
    }
    match logs.len() {
        0 => Err(output_err(mcap, "no log was written")),
        1 => Ok(logs.remove(0)),
        _ => {
            let merged = capstep_record::merge_segments(&logs).map_err(|e| output_err(mcap, e))?;
            for (i, e) in merged.damaged {
                tracing::warn!("{}: read up to its damage: {e}", paths[i].display());
            }
            Ok(merged.log)
        }
    }
}

/// The summary of a process group's run from its log and the log's `samples`
/// ([`crate::runs::outcome::RunSamples::of_log`]), over the scenario's duration from the simulator's
/// first tick. Compute times of the estimator, wbik and servo are not in the log
/// (zero counts); the pattern generator's are (`compute_us` of its plans).
///
/// # Errors
/// The log cannot be read.
pub fn summary_from_log(
    log: &[u8],
    samples: &crate::runs::outcome::RunSamples,
    scenario: &SimScenario,
    wall_s: f64,
) -> Result<SimSummary, RunError> {
    let model = capstep_robot::RobotModel::builtin().map_err(SimRunError::from)?;
    let weight = model.total_mass() * 9.81;
    let truth: Vec<_> = samples
        .truth
        .iter()
        .filter(|t| t.time <= scenario.duration_s)
        .copied()
        .collect();
    let last_tick = truth.last().map_or(0, |t| t.header.tick);
    let first_tick = truth.first().map_or(0, |t| t.header.tick);
    let mut outcome = Outcome::new(weight, scenario.initial.com_height_m);
    let by_tick: BTreeMap<u64, &capstep_msg::SimTruth> =
        truth.iter().map(|t| (t.header.tick, t)).collect();
    for t in &truth {
        outcome.add_truth(t);
    }
    let in_run = |tick: u64| (first_tick..=last_tick).contains(&tick);
    for e in &samples.estimates {
        if let Some(t) = by_tick.get(&e.header.tick) {
            outcome.add_estimate(e, t);
        }
    }
    let joints = read_topic(log, &topics::SENSORS_JOINTS)?;
    let ticks = truth.len() as u64;
    // Ticks of the run without a sample of the topic.
    fn missing<T: capstep_msg::topics::TopicMessage>(
        msgs: &[capstep_record::Logged<T>],
        ticks: u64,
        in_run: impl Fn(u64) -> bool,
    ) -> u64 {
        let seen = msgs.iter().filter(|m| in_run(m.msg.header().tick)).count() as u64;
        ticks.saturating_sub(seen)
    }
    let stale_joints = joints
        .iter()
        .filter(|j| in_run(j.msg.header.tick))
        .filter(|j| {
            let n = (j.msg.count as usize).min(capstep_msg::MAX_JOINTS);
            !j.msg.fresh[..n].iter().all(|&f| f)
        })
        .count() as u64;
    let sample_gaps = [
        stale_joints + missing(&joints, ticks, in_run),
        missing(&read_topic(log, &topics::SENSORS_IMU)?, ticks, in_run),
        missing(&read_topic(log, &topics::SENSORS_FT)?, ticks, in_run),
    ];
    let status = read_topic(log, &topics::CAN_STATUS)?
        .last()
        .map(|m| m.msg)
        .unwrap_or_default();
    let servo = read_topic(log, &topics::SERVO_STATUS)?;
    let mut periods: Vec<f64> = servo
        .iter()
        .filter(|s| in_run(s.msg.header.tick))
        .skip(1)
        .map(|s| s.msg.period_us)
        .collect();
    let plans = PlanMetrics::of(samples, weight, outcome.fell_at_s.unwrap_or(f64::INFINITY));
    let mut compute: Vec<f64> = samples
        .plans
        .iter()
        .filter(|p| in_run(p.header.tick))
        .map(|p| p.compute_us)
        .collect();
    // The soles' load over the last second.
    let last_second = &truth[truth.len().saturating_sub(1000)..];
    let layout = crate::runs::simrun::bus_layout()?;
    Ok(SimSummary {
        scenario: scenario.name.clone(),
        mode: "process-group".into(),
        fell: outcome.fell_at_s.is_some(),
        fell_at_s: outcome.fell_at_s,
        simulated_s: truth.last().map_or(0.0, |t| t.time),
        ticks,
        contact_force_sum_n: last_second
            .iter()
            .map(|t| t.sole_force[2] + t.sole_force[5])
            .sum::<f64>()
            / last_second.len().max(1) as f64,
        weight_n: weight,
        sim_realtime_factor: truth.last().map_or(0.0, |t| t.time) / wall_s.max(1e-9),
        can_frames_rejected: status.unknown_id + status.wrong_length + status.out_of_range,
        can_frames_missing: status.missing,
        can_counter_gaps: status.counter_gaps,
        can_commands_on_time_late: [status.commands_on_time, status.commands_late],
        sample_gaps,
        max_sole_height_m: outcome.max_sole_height_m,
        push_impulses_ns: scenario.events.impulses(),
        tick_us: Percentiles::default(),
        bus_load: layout
            .loads
            .iter()
            .map(|l| (l.name.clone(), l.load))
            .collect(),
        estimator: outcome.accuracy(),
        steps_taken: outcome.steps_taken,
        max_cp_offset_m: outcome.max_cp_offset_m,
        max_cp_error_m: plans.max_cp_error_m,
        footstep_adjustment_max_m: plans.footstep_adjustment_max_m,
        touchdown_error: plans.touchdowns,
        mpc_tick_us: Percentiles::of(&mut compute),
        mpc_solver: plans.solver.into(),
        mpc_fallback_plans: plans.fallback_plans,
        mpc_time_limits: plans.time_limits,
        walk_requests_refused: plans.walks_refused,
        velocity_commands_timed_out: plans.commands_timed_out,
        servo_period_us: Percentiles::of(&mut periods),
        servo_missed_ticks: servo.last().map_or(0, |s| s.msg.missed_ticks),
        machine_steal: 0.0,
        ft_to_command_us: Percentiles::of(&mut crate::replay::ft_to_command_us(log)?),
        controller_us: ControllerTiming::default(),
    })
}

/// The one-screen summary of a run.
pub fn screen(run: &SimRun) -> String {
    let s = &run.summary;
    let mut lines = vec![
        format!("scenario      {} ({})", s.scenario, s.mode),
        format!(
            "outcome       {}",
            match s.fell_at_s {
                Some(t) => format!("FELL at {t:.2} s"),
                None => "recovered: no fall".into(),
            }
        ),
        format!(
            "simulated     {:.2} s, {:.1}x real time{}",
            s.simulated_s,
            s.sim_realtime_factor,
            if s.machine_steal >= 0.01 {
                format!(
                    "; the hypervisor took {:.0} % of the CPU",
                    s.machine_steal * 100.0
                )
            } else {
                String::new()
            }
        ),
    ];
    if s.max_cp_error_m > 0.0 || s.steps_taken > 0 {
        lines.push(format!(
            "walking       {} steps; largest CP error {:.3} m; footholds moved up to {:.3} m",
            s.steps_taken, s.max_cp_error_m, s.footstep_adjustment_max_m
        ));
    }
    if !s.push_impulses_ns.is_empty() {
        let p: Vec<String> = s
            .push_impulses_ns
            .iter()
            .map(|i| format!("{i:.1}"))
            .collect();
        lines.push(format!("pushes        {} N s", p.join(", ")));
    }
    if s.walk_requests_refused + s.velocity_commands_timed_out > 0 {
        lines.push(format!(
            "walk requests {} refused (said in the log), {} velocity commands lapsed",
            s.walk_requests_refused, s.velocity_commands_timed_out
        ));
    }
    let t = |p: &Percentiles| {
        format!(
            "median {:.0} / p99 {:.0} / max {:.0} us",
            p.median, p.p99, p.max
        )
    };
    if s.mpc_tick_us.count > 0 {
        lines.push(format!(
            "MPC tick      {} ({}; {} fallback plans, {} solves out of time)",
            t(&s.mpc_tick_us),
            s.mpc_solver,
            s.mpc_fallback_plans,
            s.mpc_time_limits
        ));
    }
    if s.servo_period_us.count > 0 {
        lines.push(format!(
            "servo period  {}; {} missed ticks",
            t(&s.servo_period_us),
            s.servo_missed_ticks
        ));
    }
    if s.ft_to_command_us.count > 0 {
        let [on_time, late] = s.can_commands_on_time_late;
        lines.push(format!(
            "F/T->command  {}; commands sent in their tick {on_time}, later {late}",
            t(&s.ft_to_command_us)
        ));
    }
    lines.push(format!(
        "estimator     CoM error max {:.3} m, rms {:.3} m (from the feet: rms {:.3} m); tilt max {:.3} rad; heading max {:.4} rad, at the end {:+.4} rad",
        s.estimator.com_max_m,
        s.estimator.com_rms_m,
        s.estimator.com_from_feet_rms_m,
        s.estimator.tilt_max_rad,
        s.estimator.yaw_max_rad,
        s.estimator.yaw_last_rad
    ));
    lines.push(format!(
        "bus           {} frames rejected, {} missing, {} counter gaps; sample gaps joints/imu/ft {:?}",
        s.can_frames_rejected, s.can_frames_missing, s.can_counter_gaps, s.sample_gaps
    ));
    lines.push(format!(
        "contact force {:.1} N over the last second (m g = {:.1} N)",
        s.contact_force_sum_n, s.weight_n
    ));
    if let Some(mcap) = &run.mcap {
        lines.push(format!("output        {}", mcap.display()));
    }
    lines.join("\n")
}
