//! `capstep`: the project's command.
//!
//! ```text
//! capstep pattern SCENARIO.toml --out DIR [--dump-qp FILE]
//! ```
//! Exit status: 0 on success, 1 when the run failed, 2 for a bad command line or scenario file.

use std::path::PathBuf;
use std::process::ExitCode;

use capstep_launch::scenario::Scenario;

const USAGE: &str = "usage: capstep pattern SCENARIO.toml --out DIR [--dump-qp FILE]";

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
    match capstep_launch::run_pattern(&scenario, &args.out, args.dump.as_deref()) {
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

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("pattern") => pattern(&args[1..]),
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
