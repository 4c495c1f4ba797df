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

/// The code of a file without its comments and string literals (doc links and text are no
/// dependency).
fn code(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '/' if chars.peek() == Some(&'/') => {
                for c in chars.by_ref() {
                    if c == '\n' {
                        out.push('\n');
                        break;
                    }
                }
            }
            '/' if chars.peek() == Some(&'*') => {
                let mut last = ' ';
                for c in chars.by_ref() {
                    if last == '*' && c == '/' {
                        break;
                    }
                    last = c;
                }
                out.push(' ');
            }
            '"' => {
                let mut escaped = false;
                for c in chars.by_ref() {
                    match (escaped, c) {
                        (false, '\\') => escaped = true,
                        (false, '"') => break,
                        _ => escaped = false,
                    }
                }
                out.push_str("\"\"");
            }
            // A char literal that is a quote or a brace would unbalance what follows.
            '\'' => {
                let rest: String = chars.clone().take(3).collect();
                if rest.starts_with("\\'") || rest.starts_with("\\\\") {
                    chars.nth(2);
                } else if rest.chars().nth(1) == Some('\'') {
                    chars.nth(1);
                } else {
                    out.push(c);
                    continue;
                }
                out.push_str("' '");
            }
            c => out.push(c),
        }
    }
    out
}

/// The inline modules (`mod NAME { ... }`) of a file's code: each one's name and its byte range.
fn inline_modules(code: &str) -> Vec<(String, std::ops::Range<usize>)> {
    let bytes = code.as_bytes();
    let mut found = Vec::new();
    let mut at = 0;
    while let Some(k) = code[at..].find("mod ") {
        let start = at + k;
        at = start + 4;
        if start > 0 && (bytes[start - 1].is_ascii_alphanumeric() || bytes[start - 1] == b'_') {
            continue;
        }
        let name: String = code[at..]
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        let after = code[at + name.len()..].trim_start();
        if name.is_empty() || !after.starts_with('{') {
            continue;
        }
        let open = code.len() - after.len();
        let mut depth = 0;
        let mut end = code.len();
        for (i, b) in bytes.iter().enumerate().skip(open) {
            match b {
                b'{' => depth += 1,
                b'}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = i;
                        break;
                    }
                }
                _ => {}
            }
        }
        found.push((name, open..end));
    }
    found
}

/// The paths of a use tree at the start of `rest` (`a::b`, `a::{b, c::{d, e}}`), each as
/// segments; `self` and globs name the module before them.
fn use_tree(rest: &str) -> Vec<Vec<String>> {
    let rest = rest.trim_start();
    let head: String = rest
        .chars()
        .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':' || c.is_whitespace())
        .collect();
    let mut prefix: Vec<String> = head
        .split("::")
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::to_string)
        .collect();
    // An identifier followed by something else than `::` ends the path.
    if let Some(last) = head.split("::").last()
        && last.trim().contains(char::is_whitespace)
    {
        let first_word = last.split_whitespace().next().unwrap_or("").to_string();
        prefix.pop();
        prefix.push(first_word);
        return vec![clean(prefix)];
    }
    let after = &rest[head.len()..];
    let opens_group = head.trim().is_empty() || head.trim_end().ends_with("::");
    if !opens_group || !after.starts_with('{') {
        return vec![clean(prefix)];
    }
    // The group: split at the commas of its own level.
    let mut depth = 0;
    let mut items = Vec::new();
    let mut from = 1;
    for (i, c) in after.char_indices() {
        match c {
            '{' => depth += 1,
            '}' => {
                depth -= 1;
                if depth == 0 {
                    items.push(&after[from..i]);
                    break;
                }
            }
            ',' if depth == 1 => {
                items.push(&after[from..i]);
                from = i + 1;
            }
            _ => {}
        }
    }
    items
        .into_iter()
        .filter(|item| !item.trim().is_empty())
        .flat_map(|item| {
            use_tree(item).into_iter().map(|tail| {
                let mut p = prefix.clone();
                p.extend(tail);
                clean(p)
            })
        })
        .collect()
}

fn clean(p: Vec<String>) -> Vec<String> {
    p.into_iter()
        .filter(|s| !s.is_empty() && s != "self" && s != "*")
        .collect()
}

/// Every path a file's code names after `crate::` or `super::` (`super::super::` ...), resolved
/// from the module it is in (the file's, or an inline module's within it), use groups expanded.
fn referenced_paths(module: &[String], text: &str) -> Vec<ModPath> {
    let code = code(text);
    let inline = inline_modules(&code);
    let mut out = Vec::new();
    let mut at = 0;
    while let Some(k) = code[at..].find(['c', 's']) {
        let start = at + k;
        at = start + 1;
        let before = code[..start].chars().next_back();
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
            continue;
        }
        let rest = &code[start..];
        let (base, tail) = if let Some(t) = rest.strip_prefix("crate::") {
            (Vec::new(), t)
        } else if rest.starts_with("super::") {
            let mut here: Vec<String> = module.to_vec();
            here.extend(
                inline
                    .iter()
                    .filter(|(_, r)| r.contains(&start))
                    .map(|(n, _)| n.clone()),
            );
            let mut t = rest;
            while let Some(next) = t.strip_prefix("super::") {
                here.pop();
                t = next;
            }
            (here, t)
        } else {
            continue;
        };
        for p in use_tree(tail) {
            let mut full = base.clone();
            full.extend(p);
            out.push(full);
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
    let rank = |m: &ModPath| {
        m.first()
            .and_then(|top| order.iter().position(|n| n == top))
    };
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
            "// crate::top::a in a comment is no use\n/* nor crate::top::a here */\n\
             fn f() { let s = \"crate::top::a\"; let c = '\"'; }\n\
             #[cfg(test)]\nmod tests {\n    use super::f;\n    use super::super::super::low::g;\n}",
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

    // Within `mod tests` of top::b, `super::` is top::b itself and `super::super::super::` the
    // crate root: a use of low, none of the folder top.
    let e = edges(&clean);
    assert!(e.contains(&(vec!["top".into(), "b".into()], vec!["low".into()])));
    assert!(!e.iter().any(|(_, to)| to == &vec!["top".to_string()]));

    let mut nested = clean.clone();
    nested.insert(
        vec!["top".into(), "b".into()],
        "use crate::{low::{x, y}, top::{c, a::f}};".into(),
    );
    assert_eq!(
        violations(&nested),
        ["import circle: top::a -> top::b -> top::a"]
    );

    let mut inner_upward = clean.clone();
    inner_upward.insert(
        vec!["low".into()],
        "mod inner {\n    use super::super::top::a::Thing;\n}".into(),
    );
    assert_eq!(
        violations(&inner_upward),
        ["low uses top::a, a layer above it"]
    );

    let mut unlisted = clean;
    unlisted.insert(vec!["extra".into()], String::new());
    assert_eq!(violations(&unlisted).len(), 1);
}
