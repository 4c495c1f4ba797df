//! Files a run leaves in its output directory: `summary.json`, `timeseries.csv`, the plots.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::offline::{Row, Run};
use super::output::{ReportError, create, io};

/// Column names of `timeseries.csv`, in order.
pub fn csv_header() -> Vec<String> {
    let mut h = vec!["t".to_string()];
    for axis in ["x", "y"] {
        for col in [
            "com",
            "com_vel",
            "cp",
            "cp_ref",
            "cp_error",
            "dz",
            "zmp_ref",
            "zmp_des",
            "zmp",
            "plant_zmp",
            "region_lo",
            "region_hi",
            "support_lo",
            "support_hi",
        ] {
            h.push(format!("{col}_{axis}"));
        }
    }
    for foot in ["left", "right"] {
        for axis in ["x", "y", "z"] {
            h.push(format!("{foot}_{axis}"));
        }
    }
    h.extend(["push_x".into(), "push_y".into(), "plan_source".into()]);
    h
}

fn csv_row(r: &Row) -> String {
    let mut v = vec![format!("{:.4}", r.t)];
    for a in 0..2 {
        for x in [
            r.com[a],
            r.com_vel[a],
            r.cp[a],
            r.cp_ref[a],
            r.cp_error[a],
            r.dz[a],
            r.zmp_ref[a],
            r.zmp_des[a],
            r.zmp[a],
            r.plant_zmp[a],
            r.region_lo[a],
            r.region_hi[a],
            r.support_lo[a],
            r.support_hi[a],
        ] {
            v.push(format!("{x:.9}"));
        }
    }
    for x in r.left.iter().chain(&r.right).chain(&r.push) {
        v.push(format!("{x:.9}"));
    }
    v.push(format!("{:?}", r.source));
    v.join(",")
}

/// Writes `summary.json`, `timeseries.csv` and the plots into `dir` (created if missing).
pub fn write_all(run: &Run, dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut written = Vec::new();

    let path = dir.join("summary.json");
    let mut f = create(&path)?;
    serde_json::to_writer_pretty(&mut f, &run.summary).map_err(|e| ReportError::Io {
        path: path.clone(),
        source: e.into(),
    })?;
    writeln!(f).and_then(|_| f.flush()).map_err(io(&path))?;
    written.push(path);

    let path = dir.join("timeseries.csv");
    let mut f = create(&path)?;
    writeln!(f, "{}", csv_header().join(",")).map_err(io(&path))?;
    for r in &run.rows {
        writeln!(f, "{}", csv_row(r)).map_err(io(&path))?;
    }
    f.flush().map_err(io(&path))?;
    written.push(path);

    written.extend(super::plot::plot_all(run, dir)?);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_and_rows_have_the_same_width() {
        let row = Row::default();
        assert_eq!(csv_row(&row).split(',').count(), csv_header().len());
    }
}
