//! `capstep-fuzz TARGET|all [--inputs N] [--seed S] [--jobs J] [--publish]`: runs fuzz targets
//! and reports, per target, the inputs run, the crashes, the time, the peak memory and the first
//! crashing input; exits 1 if one crashed. With `--jobs J`, J threads share the inputs, thread j
//! from seed S + j. With `--publish`, the table is also written to `docs/results/fuzzing.md`.

use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = || {
        let names: Vec<&str> = capstep_fuzz::TARGETS.iter().map(|t| t.name).collect();
        eprintln!(
            "usage: capstep-fuzz {}|all [--inputs N] [--seed S] [--jobs J] [--publish]",
            names.join("|")
        );
        ExitCode::from(2)
    };
    let Some(which) = args.first() else {
        return usage();
    };
    let (mut inputs, mut seed, mut jobs) = (100_000u64, 1u64, 1u64);
    let publish = args.iter().any(|a| a == "--publish");
    let mut it = args[1..].iter().filter(|a| *a != "--publish");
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
    if publish && which != "all" {
        // The page is the table of every target.
        eprintln!("capstep-fuzz: --publish needs all targets (`capstep-fuzz all ... --publish`)");
        return ExitCode::from(2);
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
    let steal = capstep_launch::supervisor::launcher::StealMeter::start();
    let mut table = capstep_launch::results::Table::new(&[
        "target",
        "inputs",
        "seed",
        "jobs",
        "crashes",
        "time",
        "peak memory",
        "about",
    ]);
    for t in targets {
        reset_peak_memory();
        let t0 = std::time::Instant::now();
        let r = capstep_fuzz::fuzz_jobs(t, inputs, seed, jobs);
        table.row([
            format!("`{}`", r.target),
            r.inputs.to_string(),
            seed.to_string(),
            jobs.to_string(),
            r.crashes.to_string(),
            format!("{:.1} s", t0.elapsed().as_secs_f64()),
            peak_memory(),
            t.about.to_string(),
        ]);
        println!("{}", table.to_string().lines().last().unwrap_or(""));
        if let Some((input, msg)) = r.first_crash {
            crashed = true;
            println!(
                "  first crash: {msg}\n  input ({} bytes): {input:?}",
                input.len()
            );
        }
    }
    println!("{table}");
    if publish {
        let body = format!(
            "Every target of `capstep-fuzz` on {inputs} inputs from seed {seed} on {jobs} \
             thread(s): each target's seeds, then mutations of them; a crash is a panic. The peak \
             memory is the process's resident peak while the target ran, counted from its \
             resident size when the target began (what the allocator kept of the targets before \
             counts too).\n\n{table}"
        );
        if let Err(e) = capstep_launch::results::publish(
            "fuzzing",
            "Fuzzing",
            &format!(
                "cargo run --release -p capstep-fuzz -- all --inputs {inputs} --seed {seed} --jobs {jobs} --publish"
            ),
            steal.share(),
            &body,
        ) {
            eprintln!("capstep-fuzz: {e}");
            return ExitCode::FAILURE;
        }
    }
    if crashed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

/// Resets the process's resident-set peak (`VmHWM`), so that the next reading is one target's;
/// a kernel that refuses leaves the peak of the whole run, which the reading then is.
fn reset_peak_memory() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The process's resident-set peak since the last reset, as `/proc` gives it (`12345 kB`).
fn peak_memory() -> String {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .map(|v| v.trim().to_string())
        })
        .unwrap_or_else(|| "-".into())
}
