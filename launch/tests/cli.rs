//! The `capstep pattern` command end to end: files written, errors reported, QP dump checkable.

use std::path::{Path, PathBuf};
use std::process::Command;

fn capstep() -> Command {
    Command::new(env!("CARGO_BIN_EXE_capstep"))
}

/// `capstep pattern SCENARIO --out OUT [--dump-qp DUMP]`.
fn pattern(scenario: &Path, out: &Path, dump: Option<&Path>) -> std::process::Output {
    let mut cmd = capstep();
    cmd.arg("pattern").arg(scenario).arg("--out").arg(out);
    if let Some(dump) = dump {
        cmd.arg("--dump-qp").arg(dump);
    }
    cmd.output().expect("runs")
}

/// `pattern` that must succeed.
fn pattern_ok(scenario: &Path, out: &Path, dump: Option<&Path>) -> std::process::Output {
    let res = pattern(scenario, out, dump);
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    res
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("capstep-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

const SHORT: &str = r#"
name = "short-push"
duration_s = 4.0
[walk]
steps = 4
step_length_m = 0.0
step_width_m = 0.22
first_swing = "left"
start_delay_s = 0.5
[plant]
zmp = "stabilizer"
[[disturbance]]
kind = "push"
force_n = [-120.0, 40.0, 0.0]
start_s = 1.5
duration_s = 0.2
# The ideal LIPM plant: re-planned from its measured state, a dead zone above its undisturbed error.
[params.mpc]
initial_state = "measured"
[params.cp]
dead_zone_m = 0.01
"#;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write scenario");
    p
}

#[test]
fn pattern_writes_summary_timeseries_and_plots() {
    let dir = temp_dir("ok");
    let scenario = write(&dir, "s.toml", SHORT);
    let out = dir.join("out");
    let res = pattern_ok(&scenario, &out, None);
    let stdout = String::from_utf8_lossy(&res.stdout);
    assert!(stdout.contains("recovered"), "{stdout}");

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(summary["fell"], false);
    assert_eq!(summary["qp_failures"], 0);
    for key in [
        "max_zmp_violation_m",
        "footholds",
        "mpc_solve_us",
        "max_cp_error_m",
    ] {
        assert!(!summary[key].is_null(), "{key} missing");
    }
    let solve = &summary["mpc_solve_us"];
    assert_eq!(solve["count"], 800);
    assert!(solve["median"].as_f64().expect("median") > 0.0);
    assert!(solve["p99"].as_f64() >= solve["median"].as_f64());
    let footholds = summary["footholds"].as_array().expect("array");
    assert_eq!(footholds.len(), 6);
    assert!(footholds[2]["reference"].is_array() && footholds[2]["adjusted"].is_array());

    let csv = std::fs::read_to_string(out.join("timeseries.csv")).expect("csv");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    for col in [
        "t",
        "com_x",
        "cp_y",
        "zmp_ref_x",
        "zmp_des_y",
        "zmp_x",
        "support_lo_y",
        "left_x",
        "right_y",
    ] {
        assert!(header.contains(&col), "{col} missing from {header:?}");
    }
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 800);
    assert!(rows.iter().all(|r| r.split(',').count() == header.len()));

    for plot in [
        "zmp_x",
        "zmp_y",
        "feet_com_x",
        "feet_com_y",
        "cp_error_x",
        "cp_error_y",
    ] {
        let bytes = std::fs::read(out.join(format!("{plot}.png"))).expect("png");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{plot}.png is a PNG");
        assert!(bytes.len() > 10_000, "{plot}.png has content");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn assert_refused(text: &str, key: &str) {
    let dir = temp_dir("bad");
    let scenario = write(&dir, "bad.toml", text);
    let res = pattern(&scenario, &dir.join("o"), None);
    assert_eq!(res.status.code(), Some(2));
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(err.contains("bad.toml") && err.contains(key), "{err}");
    assert!(
        !dir.join("o").exists(),
        "nothing written for a refused scenario"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_scenarios_get_one_line_naming_the_key_and_exit_2() {
    assert_refused(&SHORT.replace("steps = 4", "steps = -4"), "walk.steps");
    assert_refused(
        &SHORT.replace(
            "initial_state = \"measured\"",
            "initial_state = \"measured\"\nalpha = -1.0",
        ),
        "params.mpc.alpha",
    );
    assert_refused(
        &SHORT.replace("zmp = \"stabilizer\"", "zmp = \"magic\""),
        "plant.zmp",
    );
    assert_refused(
        &SHORT.replace("duration_s = 0.2", "duration_s = -0.2"),
        "disturbance[0].duration_s",
    );
    assert_refused(
        &SHORT.replace("start_delay_s = 0.5", "start_delay_s = 0.5\nspeed = 3"),
        "speed",
    );
}

#[test]
fn usage_errors_exit_2() {
    let res = capstep().args(["pattern"]).output().expect("runs");
    assert_eq!(res.status.code(), Some(2));
    let res = capstep().args(["fly"]).output().expect("runs");
    assert_eq!(res.status.code(), Some(2));
    let res = capstep()
        .args(["pattern", "/nonexistent/s.toml", "--out", "/tmp/x"])
        .output()
        .expect("runs");
    assert_eq!(res.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&res.stderr).contains("/nonexistent/s.toml"));
    // [ideal] needs the whole stack in one process.
    let dir = temp_dir("ideal");
    let stand = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/walk-in-place.toml"),
    )
    .expect("scenario");
    let ideal = write(
        &dir,
        "ideal.toml",
        &format!("{stand}\n[ideal]\nstate = true\n"),
    );
    let res = capstep()
        .args(["run", ideal.to_str().expect("path"), "--out"])
        .arg(dir.join("o"))
        .output()
        .expect("runs");
    assert_eq!(res.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&res.stderr).contains("[ideal]"));
    assert!(!dir.join("o").exists(), "no group started");
    let _ = std::fs::remove_dir_all(&dir);
    // A duration no clock can hold is a usage error, not a panic.
    for d in ["1e20", "inf", "NaN", "0", "-3"] {
        let res = capstep()
            .args(["launch", "/nonexistent/p.toml", "--duration", d])
            .output()
            .expect("runs");
        assert_eq!(res.status.code(), Some(2), "--duration {d}");
        assert!(
            String::from_utf8_lossy(&res.stderr).contains("--duration"),
            "--duration {d}"
        );
    }
}

/// Every dumped QP is checked against its own KKT conditions, from the dump alone.
#[test]
fn dumped_qps_satisfy_their_kkt_conditions() {
    let dir = temp_dir("dump");
    let scenario = write(
        &dir,
        "s.toml",
        &SHORT.replace("duration_s = 4.0", "duration_s = 2.5"),
    );
    let dump = dir.join("qp.jsonl");
    pattern_ok(&scenario, &dir.join("out"), Some(&dump));
    let text = std::fs::read_to_string(&dump).expect("dump");
    let mut lines = 0;
    let mut active = 0;
    for line in text.lines() {
        let q: serde_json::Value = serde_json::from_str(line).expect("json line");
        let vecf = |v: &serde_json::Value| -> Vec<f64> {
            v.as_array()
                .expect("array")
                .iter()
                .map(|x| x.as_f64().expect("f64"))
                .collect()
        };
        let h: Vec<Vec<f64>> = q["h"].as_array().expect("h").iter().map(vecf).collect();
        let a: Vec<Vec<f64>> = q["a"].as_array().expect("a").iter().map(vecf).collect();
        let (f, b, x, z) = (
            vecf(&q["f"]),
            vecf(&q["b"]),
            vecf(&q["solution"]),
            vecf(&q["multipliers"]),
        );
        let n = x.len();
        assert_eq!(q["horizon"], 15);
        assert_eq!(h.len(), n);
        assert_eq!(a.len(), b.len());
        assert_eq!(z.len(), b.len());
        let scale = h.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        for r in 0..n {
            let g: f64 = (0..n).map(|c| h[r][c] * x[c]).sum::<f64>()
                + f[r]
                + (0..a.len()).map(|i| a[i][r] * z[i]).sum::<f64>();
            assert!(
                g.abs() < 1e-6 * scale,
                "stationarity, tick {} row {r}: {g}",
                q["tick"]
            );
        }
        for i in 0..a.len() {
            let slack = b[i] - (0..n).map(|c| a[i][c] * x[c]).sum::<f64>();
            assert!(
                slack > -1e-8,
                "feasibility, tick {} row {i}: {slack}",
                q["tick"]
            );
            assert!(z[i] >= 0.0);
            assert!((z[i] * slack).abs() < 1e-6 * scale, "complementarity");
            if z[i] > 1e-3 * scale {
                active += 1;
            }
        }
        lines += 1;
    }
    // 2.5 s at 200 Hz, two axes; the push makes constraints bind.
    assert_eq!(lines, 1000);
    assert!(active > 100, "constraints were active in {active} rows");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn capstep_sim_runs_a_scenario_and_refuses_bad_ones_naming_the_key() {
    let dir = temp_dir("sim");
    let stand = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/stand.toml"),
    )
    .expect("stand.toml")
    .replace("duration_s = 10.0", "duration_s = 0.2");
    let good = write(&dir, "stand.toml", &stand);
    let out = dir.join("o");
    let res = capstep()
        .args([
            "sim",
            good.to_str().expect("path"),
            "--out",
            out.to_str().expect("path"),
            "--lockstep",
        ])
        .output()
        .expect("runs");
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    assert!(String::from_utf8_lossy(&res.stdout).contains("no fall"));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    for key in [
        "fell",
        "contact_force_sum_n",
        "sim_realtime_factor",
        "can_frames_rejected",
    ] {
        assert!(summary.get(key).is_some(), "{key}");
    }
    assert!(out.join("run.mcap").exists());
    for (text, key) in [
        (
            stand.replace("half_width_m = 0.11", "half_width_m = 0.5"),
            "initial.half_width_m",
        ),
        (
            stand.replace("[script]", "[sim]\ndrives = { kp = -3.0 }\n[script]"),
            "sim.drives.kp",
        ),
        (
            format!("{stand}\n[[push]]\nforce_n = [1.0, 0.0]\nstart_s = 0.1\nduration_s = 0.1\n"),
            "push[0].force_n",
        ),
        (
            stand.replace("kind = \"stand\"", "kind = \"dance\""),
            "script.kind",
        ),
    ] {
        let bad = write(&dir, "bad.toml", &text);
        let res = capstep()
            .args([
                "sim",
                bad.to_str().expect("path"),
                "--out",
                dir.join("b").to_str().expect("path"),
            ])
            .output()
            .expect("runs");
        assert_eq!(res.status.code(), Some(2), "{key}");
        let err = String::from_utf8_lossy(&res.stderr);
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
        assert!(
            err.contains("bad.toml") && err.contains(key),
            "{key}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
