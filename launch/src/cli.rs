//! `capstep`: the project's command line (the binary is a thin shell around [`main_from_args`]).
//!
//! ```text
//! capstep pattern SCENARIO.toml --out DIR [--dump-qp FILE]
//! capstep run SCENARIO.toml --out DIR [--lockstep] [--single-process] [--dump-qp FILE] [--viz PORT]
//! capstep sim SCENARIO.toml --out DIR [--lockstep] [--dump-qp FILE]          (capstep run --single-process)
//! capstep launch PROFILE.toml [--duration SECONDS] [--out DIR] [--viz PORT]
//! capstep node mock|recorder|servo|pattern-gen|can-io|sim|script|estimator|wbik ARGS...      (what a launch runs in each process)
//! capstep replay --node servo|pattern-gen|estimator|wbik FILE.mcap
//! capstep replay FILE.mcap --topics TOPIC,... [--speed X | --lockstep ACK_TOPIC]
//! capstep envelope SCENARIO.toml --out DIR [...]
//! capstep kill-matrix SCENARIO.toml --out DIR [--victims NAME,...] [--lift-off N]
//! ```
//! Exit status: 0 on success, 1 when the run failed, 2 for a bad command line or scenario file.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::scenario::Scenario;

const USAGE: &str = "usage: capstep pattern SCENARIO.toml --out DIR [--dump-qp FILE]
       capstep run SCENARIO.toml --out DIR [--lockstep] [--single-process] [--dump-qp FILE] [--viz PORT]
       capstep sim SCENARIO.toml --out DIR [--lockstep] [--dump-qp FILE]
       capstep launch PROFILE.toml [--duration SECONDS] [--out DIR] [--viz PORT]
       capstep node NODE ARGS...            (capstep node --list: the nodes and their arguments)
       capstep replay --node NODE FILE.mcap (a node that replays, see capstep node --list)
       capstep replay FILE.mcap --topics TOPIC,... [--speed X | --lockstep ACK_TOPIC]
       capstep envelope SCENARIO.toml --out DIR [--direction backward|forward|left|right]
                        [--from S --every S --count N] [--max NS] [--steps K] [--duration S] [--settle S]
       capstep kill-matrix SCENARIO.toml --out DIR [--victims NAME,...] [--lift-off N]";

struct PatternArgs {
    scenario: PathBuf,
    out: PathBuf,
    dump: Option<PathBuf>,
}

fn parse_pattern(args: &[String]) -> Result<PatternArgs, String> {
    let mut scenario = None;
    let mut out = None;
    let mut dump = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--out" => out = Some(PathBuf::from(it.next().ok_or("--out needs a directory")?)),
            "--dump-qp" => dump = Some(PathBuf::from(it.next().ok_or("--dump-qp needs a file")?)),
            s if s.starts_with('-') => return Err(format!("unknown option {s}")),
            s if scenario.is_none() => scenario = Some(PathBuf::from(s)),
            s => return Err(format!("unexpected argument {s}")),
        }
    }
    Ok(PatternArgs {
        scenario: scenario.ok_or("missing SCENARIO.toml")?,
        out: out.ok_or("missing --out DIR")?,
        dump,
    })
}

fn pattern(args: &[String]) -> ExitCode {
    let args = match parse_pattern(args) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("capstep pattern: {e}\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    let scenario = match Scenario::load(&args.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("capstep pattern: {e}");
            return ExitCode::from(2);
        }
    };
    match crate::run_pattern(&scenario, &args.out, args.dump.as_deref()) {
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
fn run(cmd: &str, args: &[String]) -> ExitCode {
    use crate::run::{RunMode, run, run_group, screen};
    use crate::simrun::SimScenario;
    let mut scenario = None;
    let mut out = None;
    let (mut lockstep, mut single) = (false, cmd == "sim");
    let mut dump = None;
    let mut viz = None;
    let mut it = args.iter();
    let usage = |e: &str| {
        eprintln!("capstep {cmd}: {e}\n{USAGE}");
        ExitCode::from(2)
    };
    while let Some(a) = it.next() {
        match a.as_str() {
            "--out" => match it.next() {
                Some(d) => out = Some(PathBuf::from(d)),
                None => return usage("--out needs a directory"),
            },
            "--lockstep" => lockstep = true,
            "--single-process" if cmd == "run" => single = true,
            "--dump-qp" => match it.next() {
                Some(f) => dump = Some(PathBuf::from(f)),
                None => return usage("--dump-qp needs a file"),
            },
            "--viz" => match it.next().and_then(|p| p.parse::<u16>().ok()) {
                Some(p) => viz = Some(p),
                None => return usage("--viz needs a port in [0, 65535]"),
            },
            s if s.starts_with('-') => return usage(&format!("unknown option {s}")),
            s if scenario.is_none() => scenario = Some(PathBuf::from(s)),
            s => return usage(&format!("unexpected argument {s}")),
        }
    }
    let (Some(scenario), Some(out)) = (scenario, out) else {
        return usage("needs SCENARIO.toml and --out DIR");
    };
    let scenario = match SimScenario::load(&scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("capstep {cmd}: {e}");
            return ExitCode::from(2);
        }
    };
    let mode = match (lockstep, single) {
        (true, _) => RunMode::Lockstep,
        (false, true) => RunMode::SingleProcess,
        (false, false) => RunMode::ProcessGroup,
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
        run_group(&scenario, &out, viz, stop)
    } else {
        run(&scenario, mode, &out, dump.as_deref())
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

/// Longest `capstep launch --duration` [s]: a year; without `--duration` a group runs until it is
/// stopped.
const MAX_LAUNCH_S: f64 = 365.0 * 24.0 * 3600.0;

fn launch(args: &[String]) -> ExitCode {
    use crate::launcher::{self, Profile};
    let mut profile = None;
    let mut duration = None;
    let mut out = None;
    let mut viz = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--viz" => match it.next().and_then(|p| p.parse::<u16>().ok()) {
                Some(p) => viz = Some(p),
                None => {
                    eprintln!("capstep launch: --viz needs a port in [0, 65535]\n{USAGE}");
                    return ExitCode::from(2);
                }
            },
            "--duration" => match it.next().and_then(|d| d.parse::<f64>().ok()) {
                Some(d) if d > 0.0 && d <= MAX_LAUNCH_S => {
                    duration = Some(std::time::Duration::from_secs_f64(d))
                }
                _ => {
                    eprintln!(
                        "capstep launch: --duration needs a number of seconds in (0, {MAX_LAUNCH_S}]\n{USAGE}"
                    );
                    return ExitCode::from(2);
                }
            },
            "--out" => match it.next() {
                Some(d) => out = Some(PathBuf::from(d)),
                None => {
                    eprintln!("capstep launch: --out needs a directory\n{USAGE}");
                    return ExitCode::from(2);
                }
            },
            s if profile.is_none() && !s.starts_with('-') => profile = Some(PathBuf::from(s)),
            s => {
                eprintln!("capstep launch: unexpected argument {s}\n{USAGE}");
                return ExitCode::from(2);
            }
        }
    }
    let Some(path) = profile else {
        eprintln!("capstep launch: missing PROFILE.toml\n{USAGE}");
        return ExitCode::from(2);
    };
    let mut profile = match Profile::load(&path) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("capstep launch: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(port) = viz {
        let p = crate::run::viz_process(port);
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
    let out = out.unwrap_or_else(|| launcher::default_out(&profile));
    let Some(stop) = stop_on_signal("launch") else {
        return ExitCode::from(1);
    };
    match launcher::launch(&profile, duration, &out, stop) {
        Ok(report) => {
            // Reported, and the launch's outcome stands.
            let _ = write_json("launch", &out.join("launch.json"), &report);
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
fn republish(file: &str, log: &[u8], rest: &[String]) -> ExitCode {
    let mut topics = Vec::new();
    let mut speed = 1.0;
    let mut lockstep = None;
    let mut it = rest.iter();
    while let Some(a) = it.next() {
        match (a.as_str(), it.next()) {
            ("--topics", Some(t)) => topics = t.split(',').map(str::to_string).collect(),
            ("--lockstep", Some(t)) => lockstep = Some(t.clone()),
            ("--speed", Some(s)) => match s.parse::<f64>() {
                Ok(v) if v.is_finite() && v > 0.0 && v <= 100.0 => speed = v,
                _ => {
                    eprintln!("capstep replay: --speed must be in (0, 100]");
                    return ExitCode::from(2);
                }
            },
            _ => {
                eprintln!("capstep replay: {USAGE}");
                return ExitCode::from(2);
            }
        }
    }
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
    let republisher = match crate::replay::Republisher::new(log, &bus, &topics) {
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

fn replay(args: &[String]) -> ExitCode {
    let (node, file, rest) = match args {
        [flag, node, file] if flag == "--node" => (Some(node), file, &[][..]),
        [file, rest @ ..] if !file.starts_with('-') => (None, file, rest),
        _ => {
            eprintln!("capstep replay: {USAGE}");
            return ExitCode::from(2);
        }
    };
    let log = match std::fs::read(file) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("capstep replay: {file}: {e}");
            return ExitCode::from(2);
        }
    };
    let Some(node) = node else {
        return republish(file, &log, rest);
    };
    match crate::replay::replay_node(node, &log) {
        Ok(report) => {
            println!("{}", serde_json::to_string(&report).unwrap_or_default());
            if report.bit_exact() {
                ExitCode::SUCCESS
            } else {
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
                ExitCode::from(1)
            }
        }
        Err(e) => {
            eprintln!("capstep replay: {file}: {e}");
            ExitCode::from(2)
        }
    }
}

/// `capstep envelope SCENARIO.toml --out DIR [--direction D] [--from S --every S --count N]
/// [--max NS] [--steps K] [--duration S] [--settle S]`.
fn envelope(args: &[String]) -> ExitCode {
    use crate::envelope::{Plant, Sweep, sweep, table};
    let usage = |e: &str| {
        eprintln!("capstep envelope: {e}\n{USAGE}");
        ExitCode::from(2)
    };
    let mut scenario = None;
    let mut out = None;
    let mut direction = [-1.0, 0.0];
    let (mut from, mut every, mut count) = (4.0, 0.2, 8usize);
    let mut s = Sweep {
        starts_s: Vec::new(),
        direction,
        duration_s: 0.2,
        max_impulse_ns: 120.0,
        steps: 6,
        settle_s: 3.0,
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let flag = a.as_str();
        if matches!(
            flag,
            "--from" | "--every" | "--count" | "--max" | "--steps" | "--duration" | "--settle"
        ) {
            let Some(v) = it
                .next()
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| v.is_finite())
            else {
                return usage(&format!("{flag} needs a number"));
            };
            match flag {
                "--from" => from = v,
                "--every" => every = v,
                "--count" => count = v.max(0.0) as usize,
                "--max" => s.max_impulse_ns = v,
                "--steps" => s.steps = v.clamp(0.0, 64.0) as u32,
                "--duration" => s.duration_s = v,
                _ => s.settle_s = v,
            }
            continue;
        }
        match flag {
            "--out" => match it.next() {
                Some(d) => out = Some(PathBuf::from(d)),
                None => return usage("--out needs a directory"),
            },
            "--direction" => {
                direction = match it.next().map(String::as_str) {
                    Some("backward") => [-1.0, 0.0],
                    Some("forward") => [1.0, 0.0],
                    Some("left") => [0.0, 1.0],
                    Some("right") => [0.0, -1.0],
                    _ => return usage("--direction is backward, forward, left or right"),
                };
            }
            o if o.starts_with('-') => return usage(&format!("unknown option {o}")),
            o if scenario.is_none() => scenario = Some(PathBuf::from(o)),
            o => return usage(&format!("unexpected argument {o}")),
        }
    }
    let (Some(scenario), Some(out)) = (scenario, out) else {
        return usage("needs SCENARIO.toml and --out DIR");
    };
    if !(1..=100).contains(&count) || every.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return usage("--count must lie in 1..=100 and --every be positive");
    }
    s.direction = direction;
    s.starts_s = (0..count).map(|k| from + k as f64 * every).collect();
    let plant = match Plant::load(&scenario) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("capstep envelope: {e}");
            return ExitCode::from(2);
        }
    };
    if let Err(e) = std::fs::create_dir_all(&out) {
        eprintln!("capstep envelope: {}: {e}", out.display());
        return ExitCode::from(1);
    }
    let e = match sweep(&plant, &s, &out.join("runs")) {
        Ok(e) => e,
        Err(crate::envelope::EnvelopeError::Settings(m)) => return usage(&m),
        Err(e) => {
            eprintln!("capstep envelope: {e}");
            return ExitCode::from(1);
        }
    };
    if let Err(code) = write_json("envelope", &out.join("envelope.json"), &e) {
        return code;
    }
    let _ = std::fs::remove_dir_all(out.join("runs"));
    println!("{}", table(&e));
    ExitCode::SUCCESS
}

/// `capstep kill-matrix SCENARIO.toml --out DIR [--victims NAME,...] [--lift-off N]`: each victim
/// SIGKILLed once at each gait phase of the `N`-th step (default 2) of a process-group run.
fn kill_matrix(args: &[String]) -> ExitCode {
    use crate::killmatrix::{KillAt, Phase, VICTIMS, kill_run, table};
    let usage = |e: &str| {
        eprintln!("capstep kill-matrix: {e}\n{USAGE}");
        ExitCode::from(2)
    };
    let (mut scenario, mut out) = (None, None);
    let mut victims: Vec<String> = VICTIMS.iter().map(|v| v.to_string()).collect();
    let mut lift_off = 2u32;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--out" => match it.next() {
                Some(d) => out = Some(PathBuf::from(d)),
                None => return usage("--out needs a directory"),
            },
            "--victims" => {
                let Some(list) = it.next() else {
                    return usage("--victims needs a list");
                };
                victims = list.split(',').map(str::to_string).collect();
                if let Some(v) = victims.iter().find(|v| !VICTIMS.contains(&v.as_str())) {
                    return usage(&format!(
                        "--victims: {v} is not one of {}",
                        VICTIMS.join(", ")
                    ));
                }
            }
            "--lift-off" => match it.next().and_then(|v| v.parse().ok()) {
                Some(n @ 1..=100) => lift_off = n,
                _ => return usage("--lift-off needs a step number in 1..=100"),
            },
            o if o.starts_with('-') => return usage(&format!("unknown option {o}")),
            o if scenario.is_none() => scenario = Some(PathBuf::from(o)),
            o => return usage(&format!("unexpected argument {o}")),
        }
    }
    let (Some(scenario), Some(out)) = (scenario, out) else {
        return usage("needs SCENARIO.toml and --out DIR");
    };
    if let Err(e) = capstep_sim::scenario::SimScenario::load(&scenario) {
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
        crate::machine_description()
    );
    let mut reports = Vec::new();
    for victim in &victims {
        for phase in Phase::ALL {
            let at = KillAt::Gait { phase, lift_off };
            let dir = out.join(format!("{victim}-{phase:?}").to_lowercase());
            match kill_run(&exe, &scenario, &dir, victim, at) {
                Ok(r) => {
                    println!(
                        "{}",
                        table(std::slice::from_ref(&r)).lines().last().unwrap_or("")
                    );
                    reports.push(r);
                }
                Err(e) => {
                    eprintln!("capstep kill-matrix: {victim} at {}: {e}", phase.name());
                    return ExitCode::from(1);
                }
            }
        }
    }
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

fn node(args: &[String]) -> ExitCode {
    if args.first().is_some_and(|a| a == "--list") {
        for n in crate::registry::NODES {
            let replays = if n.replay.is_some() { " (replays)" } else { "" };
            println!(
                "{:<12} {}{replays}\n{:<12} args: {}",
                n.name, n.about, "", n.args
            );
        }
        return ExitCode::SUCCESS;
    }
    match args.first().and_then(|n| crate::registry::find(n)) {
        Some(entry) => {
            if !crate::launcher::bind_to_launcher() {
                tracing::error!("the launcher that started this process is gone");
                return ExitCode::FAILURE;
            }
            // At its real-time priority from the start, so that a process (restarted, taking
            // over) sets up without competing with the normal ones; its driver asks again.
            capstep_bus::realtime_setup_from_env();
            let code = (entry.main)(&args[1..]);
            crate::launcher::clean_up_if_orphaned();
            code
        }
        None => {
            eprintln!("capstep node: unknown node\n{USAGE}");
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
    match args.first().map(String::as_str) {
        Some("pattern") => pattern(&args[1..]),
        Some("launch") => launch(&args[1..]),
        Some(cmd @ ("run" | "sim")) => run(cmd, &args[1..]),
        Some("node") => node(&args[1..]),
        Some("replay") => replay(&args[1..]),
        Some("envelope") => envelope(&args[1..]),
        Some("kill-matrix") => kill_matrix(&args[1..]),
        Some("--help") | Some("-h") | Some("help") => {
            println!("{USAGE}");
            ExitCode::SUCCESS
        }
        Some(other) => {
            eprintln!("capstep: unknown command {other}\n{USAGE}");
            ExitCode::from(2)
        }
        None => {
            eprintln!("{USAGE}");
            ExitCode::from(2)
        }
    }
}
