//! The layers of the code, checked where the compiler does not check them.
//!
//! - The crates below the algorithms (messages, bus, CAN, node model, record, robot model,
//!   configuration) never depend on the algorithm crate, `capstep-common`: they read the
//!   configuration crate instead.
//! - In the `capstep` command's library (`launch/src/`), a module uses only the layers below it,
//!   in the order its `lib.rs` lists them, and the files of one folder form no import circle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

#[test]
fn the_lower_crates_do_not_import_the_algorithm_crate() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for krate in ["msg", "bus", "can", "node", "record", "robot", "config"] {
        let manifest = root.join("common").join(krate).join("Cargo.toml");
        let text = std::fs::read_to_string(&manifest).expect("manifest");
        let deps: Vec<&str> = text.lines().filter(|l| l.starts_with("capstep-")).collect();
        assert!(
            !deps.iter().any(|l| l.starts_with("capstep-common")),
            "common/{krate} depends on the algorithm crate: {deps:?}"
        );
    }
}

/// A module's path in the crate (`["runs", "simrun"]`; the crate root is empty).
type ModPath = Vec<String>;

/// The module a source file holds, from its path under `src/`.
fn module_of(rel: &Path) -> ModPath {
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let file = parts.pop().expect("a file name");
    match file.as_str() {
        "lib.rs" | "main.rs" | "mod.rs" => {}
        f => parts.push(f.trim_end_matches(".rs").to_string()),
    }
    parts
}

/// The code of a file without its comments (doc links are no dependency).
fn code(text: &str) -> String {
    text.lines()
        .map(|l| l.split_once("//").map_or(l, |(c, _)| c))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Every path a file's code names after `crate::` or `super::`, resolved from `module`, with the
/// braces of `use crate::{a, b::c}` expanded (one level).
fn referenced_paths(module: &[String], text: &str) -> Vec<ModPath> {
    let code = code(text);
    let mut out = Vec::new();
    for (prefix, base) in [
        ("crate::", Vec::new()),
        ("super::", module[..module.len().saturating_sub(1)].to_vec()),
    ] {
        let mut rest = code.as_str();
        while let Some(i) = rest.find(prefix) {
            let before = rest[..i].chars().next_back();
            rest = &rest[i + prefix.len()..];
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let tail: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':' || *c == '{')
                .collect();
            let (head, grouped) = match tail.split_once('{') {
                Some((h, _)) => {
                    let close = rest.find('}').unwrap_or(rest.len());
                    let inner = &rest[rest.find('{').unwrap_or(0) + 1..close];
                    (h.to_string(), inner.split(',').map(str::trim).collect())
                }
                None => (tail, vec![""]),
            };
            for g in grouped {
                let mut p = base.clone();
                p.extend(
                    head.split("::")
                        .chain(g.split("::"))
                        .filter(|s| !s.is_empty() && *s != "self" && *s != "*")
                        .map(str::to_string),
                );
                out.push(p);
            }
        }
    }
    out
}

/// Which module uses which: for every file, the deepest known module of each path it names.
fn edges(files: &BTreeMap<ModPath, String>) -> BTreeSet<(ModPath, ModPath)> {
    let mut e = BTreeSet::new();
    for (m, text) in files {
        for p in referenced_paths(m, text) {
            let target = (0..=p.len())
                .rev()
                .map(|n| p[..n].to_vec())
                .find(|q| files.contains_key(q))
                .unwrap_or_default();
            if !target.is_empty() && &target != m {
                e.insert((m.clone(), target));
            }
        }
    }
    e
}

/// The top-level modules in the order the crate root's doc lists its layers (`//! - [`name`]`).
fn layers(root_text: &str) -> Vec<String> {
    root_text
        .lines()
        .filter_map(|l| l.strip_prefix("//! - [`"))
        .filter_map(|l| l.split_once('`').map(|(n, _)| n.to_string()))
        .collect()
}

/// What breaks the layering: a module using one listed above it, a top-level module the list
/// lacks, and circles among the files of one folder.
fn violations(files: &BTreeMap<ModPath, String>) -> Vec<String> {
    let order = layers(files.get(&Vec::new()).map_or("", String::as_str));
    let mut bad = Vec::new();
    let rank = |m: &ModPath| order.iter().position(|n| *n == m[0]);
    for m in files.keys().filter(|m| m.len() == 1) {
        if rank(m).is_none() {
            bad.push(format!(
                "{} is not among the layers of lib.rs ({order:?})",
                m[0]
            ));
        }
    }
    let edges = edges(files);
    for (from, to) in &edges {
        if let (Some(a), Some(b)) = (rank(from), rank(to))
            && a > b
        {
            bad.push(format!(
                "{} uses {}, a layer above it",
                from.join("::"),
                to.join("::")
            ));
        }
    }
    // Circles among siblings: the files of one folder, by depth-first search.
    let siblings: BTreeMap<&ModPath, Vec<&ModPath>> =
        edges.iter().fold(BTreeMap::new(), |mut g, (from, to)| {
            if from.len() == to.len()
                && from.len() > 1
                && from[..from.len() - 1] == to[..to.len() - 1]
            {
                g.entry(from).or_default().push(to);
            }
            g
        });
    fn visit<'a>(
        n: &'a ModPath,
        g: &BTreeMap<&'a ModPath, Vec<&'a ModPath>>,
        stack: &mut Vec<&'a ModPath>,
        done: &mut BTreeSet<&'a ModPath>,
        bad: &mut Vec<String>,
    ) {
        if let Some(i) = stack.iter().position(|s| *s == n) {
            let circle: Vec<String> = stack[i..]
                .iter()
                .chain([&n])
                .map(|m| m.join("::"))
                .collect();
            bad.push(format!("import circle: {}", circle.join(" -> ")));
            return;
        }
        if !done.insert(n) {
            return;
        }
        stack.push(n);
        for m in g.get(n).into_iter().flatten() {
            visit(m, g, stack, done, bad);
        }
        stack.pop();
    }
    let mut done = BTreeSet::new();
    for n in siblings.keys() {
        visit(n, &siblings, &mut Vec::new(), &mut done, &mut bad);
    }
    bad
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("source folder") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn the_command_library_is_layered_without_circles() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/src");
    let mut paths = Vec::new();
    rust_files(&src, &mut paths);
    let files: BTreeMap<ModPath, String> = paths
        .iter()
        .filter(|p| !p.ends_with("main.rs"))
        .map(|p| {
            let rel = p.strip_prefix(&src).expect("under src");
            (module_of(rel), std::fs::read_to_string(p).expect("source"))
        })
        .collect();
    assert!(
        layers(&files[&Vec::new()]).len() >= 5,
        "lib.rs lists no layers"
    );
    assert!(
        edges(&files).len() > 20,
        "too few uses found: the scan is broken"
    );
    let bad = violations(&files);
    assert!(bad.is_empty(), "launch/src: {}", bad.join("; "));
}

fn synthetic(files: &[(&str, &str)]) -> BTreeMap<ModPath, String> {
    files
        .iter()
        .map(|(p, t)| (module_of(Path::new(p)), t.to_string()))
        .collect()
}

#[test]
fn a_use_of_a_higher_layer_and_a_circle_are_found() {
    let root = "//! - [`top`]: a.\n//! - [`low`]: b.\npub mod top;\npub mod low;\n";
    let clean = synthetic(&[
        ("lib.rs", root),
        ("top/mod.rs", "pub mod a; pub mod b;"),
        (
            "top/a.rs",
            "use super::b::Thing; use crate::low::{x, y::Z};",
        ),
        (
            "top/b.rs",
            "// crate::top::a in a comment is no use\nfn f() {}",
        ),
        ("low.rs", "fn g() {}"),
    ]);
    assert_eq!(violations(&clean), Vec::<String>::new());

    let mut upward = clean.clone();
    upward.insert(vec!["low".into()], "use crate::top::a::Thing;".into());
    assert_eq!(violations(&upward), ["low uses top::a, a layer above it"]);

    let mut circle = clean.clone();
    circle.insert(
        vec!["top".into(), "b".into()],
        "use crate::{low::x, top::a::f};".into(),
    );
    assert_eq!(
        violations(&circle),
        ["import circle: top::a -> top::b -> top::a"]
    );

    let mut unlisted = clean;
    unlisted.insert(vec!["extra".into()], String::new());
    assert_eq!(violations(&unlisted).len(), 1);
}
