//! The results pages a measuring command writes into `docs/results/`: its table under a header
//! naming the command, the commit, the date, the machine and the CPU time its hypervisor took
//! meanwhile, so that no figure of the documentation is typed in by hand.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The directory of the results pages in this source tree.
pub fn results_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/results")
}

/// The commit of the source tree (`git rev-parse --short HEAD`, with `+changes` when a tracked
/// file other than the results pages and the README differs from it: the pages a sitting writes
/// one after the other are its output, not what it measures), or `unknown` outside a git
/// checkout.
pub fn commit() -> String {
    let git = |args: &[&str]| {
        Command::new("git")
            .args(args)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match git(&["rev-parse", "--short", "HEAD"]) {
        Some(head) => {
            let changed = git(&[
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ":/",
                ":(top,exclude)docs/results",
                ":(top,exclude)README.md",
            ])
            .is_some_and(|s| !s.is_empty());
            if changed {
                format!("{head}+changes")
            } else {
                head
            }
        }
        None => "unknown".into(),
    }
}

/// The civil date (UTC) of `days` since 1970-01-01, as `YYYY-MM-DD` (the proleptic Gregorian
/// calendar, by eras of 400 years).
pub fn civil_date(days: i64) -> String {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}")
}

/// Today (UTC).
pub fn today() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    civil_date((secs / 86_400) as i64)
}

/// A results page: `title`, the header (`command`, commit, date, machine, `steal`), then `body`
/// (Markdown: the table and what it says).
pub fn page(title: &str, command: &str, steal: f64, body: &str) -> String {
    format!(
        "# {title}\n\nWritten by `{command}` at commit {} on {}; machine: {}; the hypervisor took {:.1} % of the CPU time meanwhile. Rerun the command to regenerate this page.\n\n{}\n",
        commit(),
        today(),
        machine_description(),
        steal * 100.0,
        body.trim_end()
    )
}

/// Writes `page` as `docs/results/NAME.md` and returns its path.
///
/// # Errors
/// The file cannot be written.
pub fn write(name: &str, page: &str) -> std::io::Result<PathBuf> {
    let path = results_dir().join(format!("{name}.md"));
    std::fs::write(&path, page)?;
    Ok(path)
}

/// A measuring command's last act: its page (as [`page`]) written as `docs/results/NAME.md`, and
/// where said on its output.
///
/// # Errors
/// The page cannot be written (the message names it; the measurement was printed before).
pub fn publish(
    name: &str,
    title: &str,
    command: &str,
    steal: f64,
    body: &str,
) -> Result<PathBuf, String> {
    let path = write(name, &page(title, command, steal, body))
        .map_err(|e| format!("docs/results/{name}.md not written: {e}"))?;
    println!("written to {}", path.display());
    Ok(path)
}

/// `text` with what lies between the lines `<!-- results:NAME -->` and `<!-- /results:NAME -->`
/// replaced by `body`: a measuring command's section of a hand-written page (the README).
///
/// # Errors
/// The markers are missing, out of order or repeated (the message names them).
pub fn splice(text: &str, name: &str, body: &str) -> Result<String, String> {
    let (open, close) = (
        format!("<!-- results:{name} -->\n"),
        format!("<!-- /results:{name} -->"),
    );
    let once = |m: &str| match text.matches(m).count() {
        1 => Ok(()),
        n => Err(format!(
            "the marker `{}` is there {n} times, not once",
            m.trim_end()
        )),
    };
    once(&open)?;
    once(&close)?;
    let (a, b) = (
        text.find(&open).map_or(0, |a| a + open.len()),
        text.find(&close).unwrap_or(0),
    );
    if b < a {
        return Err(format!("`{close}` comes before `{}`", open.trim_end()));
    }
    Ok(format!("{}{}\n{}", &text[..a], body.trim_end(), &text[b..]))
}

/// A measuring command's section of the README (between its markers, as [`splice`]): `body`
/// under a line naming `command`, the commit, the date and the machine.
///
/// # Errors
/// The README cannot be read or written, or lacks the markers.
pub fn publish_readme_section(name: &str, command: &str, body: &str) -> Result<PathBuf, String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let body = format!(
        "Written by `{command}` at commit {} on {}; machine: {}.\n\n{}",
        commit(),
        today(),
        machine_description(),
        body.trim_end()
    );
    let new = splice(&text, name, &body).map_err(|e| format!("{}: {e}", path.display()))?;
    std::fs::write(&path, new).map_err(|e| format!("{}: {e}", path.display()))?;
    println!("written to {} (section {name})", path.display());
    Ok(path)
}

/// A Markdown table, as a results page and the terminal show it: rows of cells, every row as wide
/// as the header (a short row is padded, a `|` in a cell escaped; a row wider than the header is
/// a mistake of the measuring code, whose cells a Markdown reader would drop, and panics).
#[derive(Debug, Clone, Default)]
pub struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    /// A table with these column names.
    pub fn new(header: &[&str]) -> Self {
        Self {
            header: header.iter().map(|h| h.to_string()).collect(),
            rows: Vec::new(),
        }
    }

    /// The columns of a table of timings: `what`, samples, median, p99, max.
    pub fn of_percentiles(what: &str) -> Self {
        Self::new(&[what, "samples", "median", "p99", "max"])
    }

    /// Appends a row.
    ///
    /// # Panics
    /// The row has more cells than the header.
    pub fn row<S: ToString>(&mut self, cells: impl IntoIterator<Item = S>) -> &mut Self {
        let mut r: Vec<String> = cells.into_iter().map(|c| c.to_string()).collect();
        assert!(
            r.len() <= self.header.len(),
            "a row of {} cells in a table of {} columns ({:?})",
            r.len(),
            self.header.len(),
            self.header
        );
        r.resize(self.header.len(), String::new());
        self.rows.push(r);
        self
    }

    /// Appends `name`'s samples, median, p99 and max, with `decimals` and the `unit`.
    pub fn percentiles(
        &mut self,
        name: &str,
        p: &capstep_common::stats::Percentiles,
        decimals: usize,
        unit: &str,
    ) -> &mut Self {
        let v = |x: f64| format!("{x:.decimals$} {unit}").trim_end().to_string();
        self.row([
            name.to_string(),
            p.count.to_string(),
            v(p.median),
            v(p.p99),
            v(p.max),
        ])
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether it has no rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

impl std::fmt::Display for Table {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let line = |cells: &[String]| {
            let cells: Vec<String> = cells.iter().map(|c| c.replace('|', "\\|")).collect();
            format!("| {} |", cells.join(" | "))
        };
        writeln!(f, "{}", line(&self.header))?;
        writeln!(f, "|{}", " --- |".repeat(self.header.len()))?;
        for r in &self.rows {
            writeln!(f, "{}", line(r))?;
        }
        Ok(())
    }
}

/// Lines as a Markdown list.
pub fn bullets<S: AsRef<str>>(lines: &[S]) -> String {
    lines
        .iter()
        .map(|l| format!("- {}\n", l.as_ref()))
        .collect()
}

/// The machine, for benchmark reports: CPU model and number of cores.
pub fn machine_description() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("{cpu}, {cores} cores")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates_of_known_days() {
        assert_eq!(civil_date(0), "1970-01-01");
        assert_eq!(civil_date(59), "1970-03-01");
        // A leap day, the turn of the century that is a leap year, and days before the epoch.
        assert_eq!(civil_date(11_016), "2000-02-29");
        assert_eq!(civil_date(11_017), "2000-03-01");
        assert_eq!(civil_date(20_811), "2026-12-24");
        assert_eq!(civil_date(-1), "1969-12-31");
    }

    #[test]
    fn a_page_names_its_command_and_machine() {
        let p = page("T", "cargo bench x", 0.012, "| a |\n");
        assert!(p.starts_with("# T\n\nWritten by `cargo bench x` at commit "));
        assert!(p.contains(&machine_description()));
        assert!(p.contains("took 1.2 %"));
        assert!(p.ends_with("| a |\n"));
    }

    #[test]
    fn a_section_replaces_what_lies_between_its_markers_only() {
        let text = "intro\n<!-- results:e -->\nold\nlines\n<!-- /results:e -->\nend\n";
        assert_eq!(
            splice(text, "e", "new\n").as_deref(),
            Ok("intro\n<!-- results:e -->\nnew\n<!-- /results:e -->\nend\n")
        );
        // Twice gives the same: the markers stay.
        let once = splice(text, "e", "new").expect("spliced");
        assert_eq!(splice(&once, "e", "new"), Ok(once.clone()));
        for bad in [
            "no markers\n",
            "<!-- results:e -->\nx\n",
            "<!-- /results:e -->\n<!-- results:e -->\n",
            "<!-- results:e -->\n<!-- results:e -->\n<!-- /results:e -->",
        ] {
            let e = splice(bad, "e", "new").expect_err(bad);
            assert!(e.contains("results:e"), "{e}");
        }
        assert!(splice(text, "other", "x").is_err());
    }

    #[test]
    fn a_table_pads_short_rows_and_escapes_bars() {
        let mut t = Table::new(&["a", "b"]);
        t.row(["1"]).row(["x|y", "2"]);
        assert_eq!(
            t.to_string(),
            "| a | b |\n| --- | --- |\n| 1 |  |\n| x\\|y | 2 |\n"
        );
        assert_eq!(t.len(), 2);
        let p = capstep_common::stats::Percentiles::of(&mut [1.0, 2.0, 3.0]);
        let mut t = Table::of_percentiles("what");
        t.percentiles("p", &p, 1, "us");
        assert!(
            t.to_string()
                .ends_with("| p | 3 | 2.0 us | 3.0 us | 3.0 us |\n")
        );
        let wide = std::panic::catch_unwind(|| Table::new(&["a"]).row(["1", "2"]).len());
        assert!(wide.is_err(), "a row wider than the header is refused");
        assert_eq!(bullets(&["one", "two"]), "- one\n- two\n");
    }
}
