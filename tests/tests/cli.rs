//! The `capstep` command line: every subcommand describes itself and each of its options, a bad
//! command line exits 2 with the reason.

use std::process::Command;

fn capstep(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_capstep-it"))
        .args(args)
        .output()
        .expect("capstep runs")
}

/// The subcommands `capstep --help` lists.
fn subcommands() -> Vec<String> {
    let out = capstep(&["--help"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect()
}

#[test]
fn every_subcommand_describes_each_of_its_options() {
    let subs = subcommands();
    for want in [
        "pattern",
        "run",
        "sim",
        "launch",
        "node",
        "replay",
        "envelope",
        "kill-matrix",
    ] {
        assert!(subs.iter().any(|s| s == want), "{want} in {subs:?}");
    }
    for sub in &subs {
        let out = capstep(&[sub, "-h"]);
        assert!(out.status.success(), "{sub}");
        let help = String::from_utf8_lossy(&out.stdout);
        assert!(help.contains(&format!("Usage: capstep {sub}")), "{help}");
        // Each option's line carries a description after its name.
        for line in help.lines().filter(|l| l.trim_start().starts_with("--")) {
            let described = line
                .trim_start()
                .split_once("  ")
                .is_some_and(|(_, d)| !d.trim().is_empty());
            assert!(described, "{sub}: {line}");
        }
    }
}

#[test]
fn a_bad_command_line_exits_2_with_the_reason() {
    for (args, reason) in [
        (&["bogus"][..], "unrecognized subcommand"),
        (&["launch", "p.toml", "--duration", "1e20"], "--duration"),
        (&["run", "s.toml"], "--out"),
        (&["run", "s.toml", "--out", "d", "--viz", "99999"], "--viz"),
        (
            &["envelope", "s.toml", "--out", "d", "--direction", "up"],
            "--direction",
        ),
        (
            &["kill-matrix", "s.toml", "--out", "d", "--victims", "kernel"],
            "--victims",
        ),
        (&["replay", "log.mcap"], "--topics"),
    ] {
        let out = capstep(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("error:") && err.contains(reason),
            "{args:?}: {err}"
        );
    }
}

#[test]
fn the_topic_page_lists_every_topic_with_its_type() {
    let page = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/topics.md"),
    )
    .expect("docs/topics.md");
    struct Check<'a>(&'a str, Vec<String>);
    impl capstep_msg::topics::TopicVisitor for Check<'_> {
        fn visit<T: capstep_msg::topics::TopicMessage>(
            &mut self,
            topic: &capstep_msg::topics::Topic<T>,
        ) {
            let row = format!("| `{}` | `{}` |", topic.spec.name, T::ROS_NAME);
            if !self.0.contains(&row) {
                self.1.push(row);
            }
        }
    }
    let mut check = Check(&page, Vec::new());
    capstep_msg::topics::visit_all(&mut check);
    assert!(
        check.1.is_empty(),
        "missing from docs/topics.md: {:?}",
        check.1
    );
}
