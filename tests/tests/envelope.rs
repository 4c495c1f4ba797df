//! `capstep envelope`: the rising scan and its bisection bracket the recovery boundary, checked
//! the way a user would reproduce a cell: a scenario file with the push written out, run by
//! `capstep pattern` (not the sweep's own construction of its runs); and the command writes its
//! table and refuses bad options. The search itself is unit-tested in `envelope.rs`.

use std::process::Command;

use capstep_launch::experiments::envelope::{Logs, Plant, Sweep, Variant, sweep};
use capstep_tests::scenario_path;

/// The `envelope.json` the command wrote into `out`.
fn envelope_json(out: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("envelope.json")).expect("envelope.json");
    serde_json::from_str(&text).expect("json")
}

/// `capstep envelope SCENARIO --out OUT`, to be given its options.
fn envelope(scenario: &std::path::Path, out: &std::path::Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_capstep-it"));
    c.arg("envelope").arg(scenario).arg("--out").arg(out);
    c
}

/// Whether the LIPM walk of `push-envelope-lipm.toml` falls under a backward push of
/// `impulse_ns` over 0.2 s from `start_s`, run for 3 s after the push, through a scenario file
/// and the command line.
fn falls_with(impulse_ns: f64, start_s: f64) -> bool {
    let base = std::fs::read_to_string(scenario_path("push-envelope-lipm.toml")).expect("scenario");
    let (before, after) = base
        .split_once("duration_s = 16.0")
        .expect("the base's duration");
    let text = format!(
        "{before}duration_s = {}{after}\n[[disturbance]]\nkind = \"push\"\nforce_n = [{}, 0.0, 0.0]\nstart_s = {start_s}\nduration_s = 0.2\n",
        start_s + 3.2,
        -impulse_ns / 0.2
    );
    let dir = std::env::temp_dir().join(format!(
        "capstep-envelope-cell-{}-{start_s}-{impulse_ns}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).expect("dir");
    let file = dir.join("cell.toml");
    std::fs::write(&file, text).expect("scenario file");
    let res = Command::new(env!("CARGO_BIN_EXE_capstep-it"))
        .arg("pattern")
        .arg(&file)
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("capstep pattern");
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary"))
            .expect("json");
    let _ = std::fs::remove_dir_all(&dir);
    summary["fell"].as_bool().expect("fell")
}

#[test]
fn the_envelope_brackets_the_largest_recovered_push() {
    let plant = Plant::load(&scenario_path("push-envelope-lipm.toml")).expect("scenario");
    assert_eq!(plant.kind(), "lipm");
    let s = Sweep {
        variant: Variant::AsShipped,
        starts_s: vec![4.0, 4.6],
        direction: [-1.0, 0.0],
        duration_s: 0.2,
        max_impulse_ns: 120.0,
        scan_ns: 7.5,
        steps: 2,
        settle_s: 3.0,
    };
    let dir = std::env::temp_dir().join(format!("capstep-envelope-{}", std::process::id()));
    let e = sweep(&plant, &s, &dir, Logs::Falls, &|| {}).expect("sweep");
    assert_eq!(e.recovered_ns.len(), 2);
    let resolution = 7.5 / 4.0;
    for (&t, &v) in s.starts_s.iter().zip(&e.recovered_ns) {
        assert!(v > 0.0 && v < 120.0, "{t}: {v}");
        // Every impulse of the rising grid below the answer is recovered, not only the answer.
        let below: Vec<f64> = (1..)
            .map(|k| 7.5 * f64::from(k))
            .take_while(|j| *j <= v)
            .collect();
        assert!(!below.is_empty(), "{t}: {v}");
        for j in below {
            assert!(!falls_with(j, t), "{j} N s at {t} s is recovered");
        }
        assert!(!falls_with(v, t), "{v} N s at {t} s is recovered");
        assert!(
            falls_with(v + resolution, t),
            "{} N s at {t} s falls",
            v + resolution
        );
    }
    // The controller never recovers more than the LIPM's capturability bound allows.
    for (&v, b) in e.recovered_ns.iter().zip(&e.bound_ns) {
        let b = b.expect("a planned walk has a bound");
        assert!(v <= b, "recovered {v} N s above the bound {b} N s");
    }
    // Late in single support a push is recovered by a larger step: the envelope depends on phase.
    assert!(
        e.recovered_ns[1] > e.recovered_ns[0],
        "{:?}",
        e.recovered_ns
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_command_writes_its_table_and_refuses_bad_options() {
    let out = std::env::temp_dir().join(format!("capstep-envelope-cli-{}", std::process::id()));
    let scenario = scenario_path("push-envelope-lipm.toml");
    let res = envelope(&scenario, &out)
        .args(["--count", "2", "--steps", "2", "--direction", "left"])
        .output()
        .expect("runs");
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    assert!(String::from_utf8_lossy(&res.stdout).contains("push start [s]"));
    let json: serde_json::Value = envelope_json(&out);
    assert_eq!(json[0]["recovered_ns"].as_array().map(Vec::len), Some(2));
    assert_eq!(json[0]["bound_ns"].as_array().map(Vec::len), Some(2));
    assert!(String::from_utf8_lossy(&res.stdout).contains("capturability bound"));
    assert_eq!(json[0]["sweep"]["direction"][1], 1.0);
    // By default three variants: as shipped, footstep adjustment off, and the file's timing
    // adaptation (off) switched on, each its own envelope with its own heat map.
    let variants: Vec<&str> = json
        .as_array()
        .expect("a list")
        .iter()
        .map(|e| e["sweep"]["variant"].as_str().expect("a variant"))
        .collect();
    assert_eq!(variants, ["as-shipped", "adjustment-off", "timing-on"]);
    for v in &variants {
        let bytes = std::fs::read(out.join(format!("heat_map-{v}.png"))).expect(v);
        assert!(bytes.starts_with(b"\x89PNG"), "{v}");
    }
    // A variant with the parameters of one before it is measured once, and said so.
    let _ = std::fs::remove_dir_all(&out);
    let res = envelope(&scenario, &out)
        .args([
            "--count",
            "1",
            "--steps",
            "0",
            "--scan",
            "30",
            "--direction",
            "left",
        ])
        .args(["--variant", "as-shipped,timing-off"])
        .output()
        .expect("runs");
    assert!(res.status.success());
    assert!(
        String::from_utf8_lossy(&res.stderr)
            .contains("timing-off has the parameters of as-shipped"),
        "{res:?}"
    );
    assert_eq!(envelope_json(&out).as_array().map(Vec::len), Some(1));
    // Several directions in one run, `all` the eight every 45 degrees: one table each, one
    // envelope each in the JSON, one CSV row per direction and start, the plots.
    let _ = std::fs::remove_dir_all(&out);
    let res = envelope(&scenario, &out)
        .args(["--count", "1", "--steps", "0", "--scan", "30"])
        .args(["--direction", "forward-left,all", "--variant", "as-shipped"])
        .output()
        .expect("runs");
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let json: serde_json::Value = envelope_json(&out);
    let dirs: Vec<[f64; 2]> = json
        .as_array()
        .expect("a list")
        .iter()
        .map(|e| [0, 1].map(|k| e["sweep"]["direction"][k].as_f64().expect("x, y")))
        .collect();
    assert_eq!(dirs.len(), 8, "forward-left once, then the seven others");
    for (k, d) in dirs.iter().enumerate() {
        assert!((d[0].hypot(d[1]) - 1.0).abs() < 1e-12, "{d:?}");
        let angle = d[1].atan2(d[0]).to_degrees();
        assert!(dirs[..k].iter().all(|e| e != d), "{d:?} twice");
        assert!(
            (angle / 45.0 - (angle / 45.0).round()).abs() < 1e-9,
            "{angle}"
        );
    }
    let csv = std::fs::read_to_string(out.join("envelope.csv")).expect("csv");
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 8, "{csv}");
    assert!(rows[0].starts_with("as-shipped,forward-left,"), "{csv}");
    let stdout = String::from_utf8_lossy(&res.stdout);
    assert_eq!(stdout.matches("capturability bound").count(), 8, "{stdout}");
    for png in ["polar-as-shipped.png", "heat_map-as-shipped.png"] {
        let bytes = std::fs::read(out.join(png)).expect(png);
        assert!(bytes.starts_with(b"\x89PNG"), "{png}");
    }
    for bad in [
        vec!["--direction", "up"],
        vec!["--variant", "stiffer"],
        vec!["--steps", "21"],
        vec!["--scan", "0"],
        vec!["--scan", "200"],
        vec!["--max", "-5"],
        vec!["--wobble"],
    ] {
        let res = envelope(&scenario, &out).args(&bad).output().expect("runs");
        assert_eq!(res.status.code(), Some(2), "{bad:?}");
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// One start of the robot's backward sweep, as shipped, in a few runs: impulses by 30 N s up to
/// 60, one bisection.
const ROBOT_CELL: [&str; 14] = [
    "--from",
    "4.0",
    "--count",
    "1",
    "--max",
    "60",
    "--scan",
    "30",
    "--steps",
    "1",
    "--direction",
    "backward",
    "--variant",
    "as-shipped",
];

/// On the robot the search writes no log; the smallest push that fell at each start is run
/// again with its log into `falls/`, and `--keep-logs` keeps every run's in `runs/`.
#[test]
fn the_robot_sweep_keeps_the_fall_that_bounds_each_cell_and_every_run_when_asked() {
    let scenario = scenario_path("push-envelope.toml");
    let sweep_into = |out: &std::path::Path, keep: bool| {
        let mut c = envelope(&scenario, out);
        c.args(ROBOT_CELL);
        if keep {
            c.arg("--keep-logs");
        }
        let res = c.output().expect("runs");
        let said = String::from_utf8_lossy(&res.stderr);
        assert!(res.status.success(), "{said}");
        // The falling runs' warnings go to the output directory's runs.log, not the terminal.
        assert!(!said.contains("WARN"), "{said}");
        let lines = std::fs::read_to_string(out.join("runs.log")).expect("runs.log");
        assert!(
            lines.contains("WARN"),
            "the falls' diagnostics are kept: {lines}"
        );
        let json: serde_json::Value = envelope_json(out);
        let dirs = |sub: &str| -> Vec<std::path::PathBuf> {
            let mut d: Vec<_> = std::fs::read_dir(out.join("as-shipped/backward").join(sub))
                .map(|d| d.flatten().map(|e| e.path()).collect())
                .unwrap_or_default();
            d.sort();
            d
        };
        (json, dirs("runs"), dirs("falls"))
    };
    let out = std::env::temp_dir().join(format!("capstep-envelope-logs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let (json, runs, falls) = sweep_into(&out, false);
    let fell = json[0]["fell_ns"][0].as_f64().expect("a push fell");
    let recovered = json[0]["recovered_ns"][0].as_f64().expect("recovered");
    // The bracket's top: one bisection of the 30 N s scan above the answer.
    assert!((fell - recovered - 15.0).abs() < 1e-9, "{json}");
    assert!(runs.is_empty(), "no run's log kept: {runs:?}");
    assert!(
        !out.join("as-shipped/backward/scratch").exists(),
        "the scratch is removed"
    );
    assert_eq!(falls.len(), 1, "{falls:?}");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(falls[0].join("summary.json")).expect("summary"),
    )
    .expect("json");
    assert_eq!(summary["fell"], true, "{summary}");
    let log = std::fs::read(falls[0].join("run.mcap")).expect("the fall's log");
    let pushes = capstep_record::read_topic(&log, &capstep_msg::topics::SIM_TRUTH)
        .expect("truth")
        .iter()
        .filter(|t| t.msg.push_force[0] != 0.0)
        .count();
    assert!(pushes > 0, "the log holds the push");
    assert!(
        falls[0].to_string_lossy().contains(&format!("{fell:.6}Ns")),
        "{falls:?}"
    );
    let _ = std::fs::remove_dir_all(&out);
    // Every run kept: one directory per impulse tried, each with its log.
    let (json, runs, falls) = sweep_into(&out, true);
    assert_eq!(
        runs.len() as u64,
        json[0]["runs"].as_u64().expect("runs"),
        "{runs:?}"
    );
    assert!(
        runs.iter().all(|d| d.join("run.mcap").is_file()),
        "{runs:?}"
    );
    assert_eq!(falls.len(), 1);
    // A cell of a sweep that keeps every log is done once its logs are there too: run again, it
    // is not made again.
    let cell = |out: &std::path::Path| {
        envelope(&scenario, out)
            .args(ROBOT_CELL)
            .args(["--keep-logs", "--cell", "0"])
            .output()
            .expect("runs")
    };
    let first = cell(&out);
    assert!(first.status.success(), "{first:?}");
    assert!(
        out.join("cells/0/as-shipped/backward/runs").is_dir(),
        "the cell's logs"
    );
    let again = cell(&out);
    assert!(
        String::from_utf8_lossy(&again.stdout).contains("done already"),
        "{again:?}"
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// Past one machine: `--list` prints one command line per cell, each runs alone (here two at a
/// time, as `xargs -P` would), and `--merge` joins them into the `envelope.json` and
/// `envelope.csv` one run of the whole sweep writes, to the byte.
#[test]
fn the_cells_run_apart_and_merge_into_the_whole_sweep() {
    let scenario = scenario_path("push-envelope-lipm.toml");
    let base = std::env::temp_dir().join(format!("capstep-envelope-cells-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let sweep = |out: &std::path::Path, extra: &[&str]| {
        envelope(&scenario, out)
            .args([
                "--direction",
                "left,forward",
                "--variant",
                "as-shipped,adjustment-off",
                "--count",
                "2",
                "--steps",
                "0",
            ])
            // Starts whose decimals a JSON round trip may change in the last bit.
            .args(["--from", "4.1", "--every", "0.3"])
            .args(extra)
            .output()
            .expect("runs")
    };
    let (whole, apart) = (base.join("whole"), base.join("apart"));
    assert!(sweep(&whole, &[]).status.success());
    let listed = sweep(&apart, &["--list"]);
    assert!(listed.status.success());
    let lines: Vec<String> = String::from_utf8_lossy(&listed.stdout)
        .lines()
        .map(str::to_string)
        .collect();
    assert_eq!(
        lines.len(),
        8,
        "two variants, two directions, two starts: {lines:?}"
    );
    assert!(!apart.join("cells").exists(), "--list runs nothing");
    std::thread::scope(|s| {
        for pair in lines.chunks(4) {
            s.spawn(move || {
                for line in pair {
                    let res = Command::new("sh").args(["-c", line]).output().expect("sh");
                    assert!(
                        res.status.success(),
                        "{line}: {}",
                        String::from_utf8_lossy(&res.stderr)
                    );
                }
            });
        }
    });
    // A cell run again with its results in place is not made again (a list rerun resumes).
    let again = Command::new("sh")
        .args(["-c", &lines[1]])
        .output()
        .expect("sh");
    assert!(again.status.success());
    assert!(
        String::from_utf8_lossy(&again.stdout).contains("done already"),
        "{again:?}"
    );
    // Not all cells there: said, nothing written.
    let third = apart.join("cells").join("3");
    let kept = base.join("cell-3");
    std::fs::rename(&third, &kept).expect("move a cell away");
    let res = sweep(&apart, &["--merge"]);
    assert_eq!(res.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&res.stderr).contains("no cell 3"),
        "{res:?}"
    );
    assert!(!apart.join("envelope.json").exists());
    std::fs::rename(&kept, &third).expect("move it back");
    // Cells of another sweep than the command line's: refused.
    let other = sweep(&apart, &["--max", "90", "--merge"]);
    assert_eq!(other.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&other.stderr).contains("another sweep"),
        "{other:?}"
    );
    assert!(sweep(&apart, &["--merge"]).status.success());
    for file in ["envelope.json", "envelope.csv"] {
        let (a, b) = (
            std::fs::read(whole.join(file)).expect("whole"),
            std::fs::read(apart.join(file)).expect("merged"),
        );
        assert!(a == b, "{file} differs");
    }
    // Footstep adjustment pays on the LIPM: without it some cell recovers less, none more, so
    // the variant reached the runs.
    let json = envelope_json(&whole);
    let list = json.as_array().expect("a list");
    assert_eq!(list.len(), 4);
    let mut less = 0;
    for (shipped, off) in list[..2].iter().zip(&list[2..]) {
        assert_eq!(shipped["sweep"]["variant"], "as-shipped");
        assert_eq!(off["sweep"]["variant"], "adjustment-off");
        assert_eq!(shipped["sweep"]["direction"], off["sweep"]["direction"]);
        let cells = |e: &serde_json::Value| -> Vec<f64> {
            e["recovered_ns"]
                .as_array()
                .expect("cells")
                .iter()
                .map(|v| v.as_f64().expect("N s"))
                .collect()
        };
        for (a, b) in cells(shipped).into_iter().zip(cells(off)) {
            assert!(b <= a, "{json}");
            less += usize::from(b < a);
        }
    }
    assert!(less > 0, "{json}");
    // A cell that is not in the sweep, or two modes at once: a bad command line.
    assert_eq!(sweep(&apart, &["--cell", "8"]).status.code(), Some(2));
    assert_eq!(sweep(&apart, &["--list", "--merge"]).status.code(), Some(2));
    let _ = std::fs::remove_dir_all(&base);
}

/// `--debris`: the highest box the robot steps onto blind per foot and cover, with the lowest
/// that fell kept with its log. With the foot pressed on down to the plan's height
/// (`swing.early_contact_height_m = 0`), a box under the outer part of the sole (the paper's, the
/// foot rolling inward) is recovered lower than one under the whole sole.
#[test]
fn the_debris_sweep_finds_the_highest_box_per_cover_and_refuses_bad_options() {
    let out = std::env::temp_dir().join(format!("capstep-envelope-debris-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).expect("dir");
    let scenario = out.join("pressed.toml");
    std::fs::write(
        &scenario,
        std::fs::read_to_string(scenario_path("push-envelope.toml")).expect("scenario")
            + "\n[params.swing]\nearly_contact_height_m = 0.0\n",
    )
    .expect("scenario file");
    let res = envelope(&scenario, &out)
        .args(["--debris", "--variant", "as-shipped", "--foot", "left"])
        .args([
            "--cover",
            "whole,outer",
            "--max-height",
            "0.045",
            "--height-scan",
            "0.0225",
        ])
        .args(["--steps", "0"])
        .output()
        .expect("runs");
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let text = std::fs::read_to_string(out.join("debris.json")).expect("debris.json");
    let json: serde_json::Value = serde_json::from_str(&text).expect("json");
    let cells = json.as_array().expect("a list");
    assert_eq!(cells.len(), 2, "{json}");
    let height = |k: usize| cells[k]["recovered_m"].as_f64().expect("m");
    assert_eq!(cells[0]["cell"]["cover"], "whole");
    assert_eq!(cells[1]["cell"]["cover"], "outer");
    assert_eq!(
        height(0),
        0.045,
        "the whole sole carries the highest box: {json}"
    );
    assert!(cells[0]["fell_m"].is_null(), "{json}");
    assert!(height(1) < height(0), "{json}");
    let fell = cells[1]["fell_m"].as_f64().expect("a box fell");
    let falls = out
        .join("as-shipped/left-outer/falls")
        .join(format!("height-{fell:.4}m"));
    assert!(falls.join("run.mcap").is_file(), "{falls:?}");
    let csv = std::fs::read_to_string(out.join("debris.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(String::from_utf8_lossy(&res.stdout).contains("highest box recovered"));
    for (bad, said) in [
        // Above the swing's apex less its clearance.
        (vec!["--debris", "--max-height", "0.05"], "swing.height_m"),
        (vec!["--foot", "left"], "--debris"),
        (vec!["--debris", "--foot", "middle"], "not a foot"),
        (vec!["--debris", "--settle", "0"], "settle time 0 s"),
        (vec!["--debris", "--steps", "21"], "21 bisection steps"),
        (vec!["--debris", "--list"], "--list"),
        (vec!["--debris", "--direction", "left"], "--direction"),
    ] {
        let res = envelope(&scenario, &out).args(&bad).output().expect("runs");
        assert_eq!(res.status.code(), Some(2), "{bad:?}");
        let stderr = String::from_utf8_lossy(&res.stderr);
        assert!(stderr.contains(said), "{bad:?}: {stderr}");
    }
    let lipm = envelope(&scenario_path("push-envelope-lipm.toml"), &out)
        .arg("--debris")
        .output()
        .expect("runs");
    assert_eq!(lipm.status.code(), Some(2), "{lipm:?}");
    assert!(
        String::from_utf8_lossy(&lipm.stderr).contains("LIPM"),
        "{lipm:?}"
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// On the ideal LIPM, a push that no controller with the gait's fixed timing can capture (above
/// the capturability bound of fixed timing) is captured once steps may land sooner
/// (`timing.adaptation`), and still within the bound of the adaptation's own limits.
#[test]
fn steps_brought_forward_capture_a_push_beyond_the_bound_of_fixed_timing() {
    let base = scenario_path("push-envelope-lipm.toml");
    let dir = std::env::temp_dir().join(format!("capstep-envelope-timing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let s = Sweep {
        variant: Variant::AsShipped,
        starts_s: vec![4.0],
        direction: [-1.0, 0.0],
        duration_s: 0.2,
        max_impulse_ns: 120.0,
        scan_ns: 3.75,
        steps: 1,
        settle_s: 3.0,
    };
    let plant = Plant::load(&base).expect("scenario");
    assert!(
        !plant.params().timing.adaptation,
        "the file's timing is fixed"
    );
    let run = |variant: Variant| {
        let s = Sweep {
            variant,
            ..s.clone()
        };
        sweep(&plant, &s, &dir.join(variant.name()), Logs::None, &|| {}).expect("sweep")
    };
    let (fixed, adapted) = (run(Variant::AsShipped), run(Variant::TimingOn));
    let fixed_bound = fixed.bound_ns[0].expect("bound");
    let adapted_bound = adapted.bound_ns[0].expect("bound");
    assert!(
        fixed.recovered_ns[0] <= fixed_bound,
        "{} {fixed_bound}",
        fixed.recovered_ns[0]
    );
    assert!(
        adapted.recovered_ns[0] > 1.1 * fixed_bound,
        "recovered {} N s with steps brought forward, fixed timing's bound {fixed_bound} N s",
        adapted.recovered_ns[0]
    );
    assert!(
        adapted.recovered_ns[0] <= adapted_bound,
        "{} {adapted_bound}",
        adapted.recovered_ns[0]
    );
    let _ = std::fs::remove_dir_all(&dir);
}
