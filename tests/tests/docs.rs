//! The documentation's links hold: every relative link of the README, the contributing guide, the
//! changelog and `docs/` names a file that exists and, with `#anchor`, a heading of it; every page
//! of `docs/` is in the book's `SUMMARY.md` (mdBook builds only the pages listed there, and turns a
//! link to any other into a dead one).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The links `[text](target)` of a Markdown text, outside code.
fn links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut fenced = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        // Inline code holds no links.
        let prose: String = line.split('`').step_by(2).collect::<Vec<_>>().join(" ");
        let mut rest = prose.as_str();
        while let Some(i) = rest.find("](") {
            rest = &rest[i + 2..];
            if let Some(end) = rest.find(')') {
                out.push(rest[..end].to_string());
                rest = &rest[end..];
            }
        }
    }
    out
}

/// A heading's anchor as mdBook and code hosts make it: lower case, spaces to hyphens, other
/// punctuation dropped.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// The anchors of a Markdown text's headings.
fn anchors(text: &str) -> BTreeSet<String> {
    let mut fenced = false;
    text.lines()
        .filter(|l| {
            if l.trim_start().starts_with("```") {
                fenced = !fenced;
            }
            !fenced
        })
        .filter_map(|l| l.strip_prefix('#'))
        .map(|h| slug(h.trim_start_matches('#').replace('`', "").as_str()))
        .collect()
}

/// What is wrong with the relative links of `file` (its text `text`).
fn broken_links(file: &Path, text: &str) -> Vec<String> {
    let mut bad = Vec::new();
    for link in links(text) {
        if link.contains("://") || link.starts_with("mailto:") {
            continue;
        }
        let (path, anchor) = match link.split_once('#') {
            Some((p, a)) => (p, Some(a)),
            None => (link.as_str(), None),
        };
        let target = if path.is_empty() {
            file.to_path_buf()
        } else {
            file.parent().unwrap_or(Path::new(".")).join(path)
        };
        if !target.exists() {
            bad.push(format!("{}: {link}: no such file", file.display()));
            continue;
        }
        if let Some(a) = anchor
            && target.extension().is_some_and(|e| e == "md")
        {
            let text = std::fs::read_to_string(&target).unwrap_or_default();
            if !anchors(&text).contains(a) {
                bad.push(format!("{}: {link}: no such heading", file.display()));
            }
        }
    }
    bad
}

fn pages(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("docs") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            // The built book.
            if !p.ends_with("book") {
                pages(&p, out);
            }
        } else if p.extension().is_some_and(|x| x == "md") {
            out.push(p);
        }
    }
}

#[test]
fn every_link_of_the_documentation_holds_and_every_page_is_in_the_book() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let docs = root.join("docs");
    let mut files = vec![
        root.join("README.md"),
        root.join("CONTRIBUTING.md"),
        root.join("CHANGELOG.md"),
    ];
    pages(&docs, &mut files);
    assert!(files.len() > 30, "the documentation is missing: {files:?}");
    let mut bad = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).expect("page");
        bad.extend(broken_links(f, &text));
    }
    let summary = std::fs::read_to_string(docs.join("SUMMARY.md")).expect("SUMMARY.md");
    bad.extend(unlisted(&docs, &files, &summary));
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// The pages of `docs` among `files` that the book's `summary` does not list.
fn unlisted(docs: &Path, files: &[PathBuf], summary: &str) -> Vec<String> {
    let listed: BTreeSet<String> = links(summary).into_iter().collect();
    files
        .iter()
        .filter_map(|f| f.strip_prefix(docs).ok())
        .map(|rel| rel.to_string_lossy().into_owned())
        .filter(|rel| rel != "SUMMARY.md" && !listed.contains(rel))
        .map(|rel| format!("docs/{rel} is not in docs/SUMMARY.md"))
        .collect()
}

#[test]
fn a_page_missing_from_the_summary_is_found() {
    let docs = Path::new("/d");
    let files = [
        docs.join("a.md"),
        docs.join("b/c.md"),
        docs.join("SUMMARY.md"),
    ];
    let summary = "# Summary\n\n- [A](a.md)\n    - [C](b/c.md)\n";
    assert!(unlisted(docs, &files, summary).is_empty());
    assert_eq!(
        unlisted(docs, &files, "- [A](a.md)\n"),
        ["docs/b/c.md is not in docs/SUMMARY.md"]
    );
}

#[test]
fn a_dead_link_and_a_missing_heading_are_found() {
    let dir = std::env::temp_dir().join(format!("capstep-docs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let page = dir.join("a.md");
    std::fs::write(&page, "# A page\n\n## The `x` part\n").expect("page");
    let text = "[ok](a.md#the-x-part) [self](#a-page) `[code](nowhere.md)`\n\
                [gone](b.md) [heading](a.md#no-part) [web](https://example.org/x)\n\
                ```\n[fenced](nowhere.md)\n```\n";
    let bad = broken_links(&page, text);
    assert_eq!(bad.len(), 2, "{bad:?}");
    assert!(bad[0].ends_with("b.md: no such file"), "{bad:?}");
    assert!(bad[1].ends_with("a.md#no-part: no such heading"), "{bad:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
