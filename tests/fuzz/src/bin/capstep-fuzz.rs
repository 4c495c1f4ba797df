//! `capstep-fuzz TARGET|all [--inputs N] [--seed S] [--jobs J]`: runs fuzz targets and reports,
//! per target, the inputs run, the crashes and the first crashing input; exits 1 if one crashed.
//! With `--jobs J`, J threads share the inputs, thread j from seed S + j.

use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = || {
        let names: Vec<&str> = capstep_fuzz::TARGETS.iter().map(|t| t.name).collect();
        eprintln!(
            "usage: capstep-fuzz {}|all [--inputs N] [--seed S] [--jobs J]",
            names.join("|")
        );
        ExitCode::from(2)
    };
    let Some(which) = args.first() else {
        return usage();
    };
    let (mut inputs, mut seed, mut jobs) = (100_000u64, 1u64, 1u64);
    let mut it = args[1..].iter();
    while let Some(a) = it.next() {
        let v = it.next().and_then(|v| v.parse::<f64>().ok());
        match (a.as_str(), v) {
            ("--inputs", Some(n)) if (1.0..=1e12).contains(&n) => inputs = n as u64,
            ("--seed", Some(s)) if (0.0..1.8e19).contains(&s) => seed = s as u64,
            ("--jobs", Some(j)) if (1.0..=256.0).contains(&j) && j.fract() == 0.0 => {
                jobs = j as u64;
            }
            _ => return usage(),
        }
    }
    let targets: Vec<_> = if which == "all" {
        capstep_fuzz::TARGETS.iter().collect()
    } else {
        match capstep_fuzz::target(which) {
            Some(t) => vec![t],
            None => return usage(),
        }
    };
    // Crashes are counted and the first one shown: the hook's report of each would drown that.
    std::panic::set_hook(Box::new(|_| {}));
    let mut crashed = false;
    println!(
        "{:<12} {:>12} {:>8} {:>9}  about",
        "target", "inputs", "crashes", "seconds"
    );
    for t in targets {
        let t0 = std::time::Instant::now();
        let r = capstep_fuzz::fuzz_jobs(t, inputs, seed, jobs);
        println!(
            "{:<12} {:>12} {:>8} {:>9.1}  {}",
            r.target,
            r.inputs,
            r.crashes,
            t0.elapsed().as_secs_f64(),
            t.about
        );
        if let Some((input, msg)) = r.first_crash {
            crashed = true;
            println!(
                "  first crash: {msg}\n  input ({} bytes): {input:?}",
                input.len()
            );
        }
    }
    let peak = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM"))
                .map(str::to_string)
        })
        .unwrap_or_default();
    println!("peak memory: {}", peak.trim_start_matches("VmHWM:").trim());
    if crashed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
