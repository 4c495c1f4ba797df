//! The `capstep` command's library: scenario files, the offline closed loop of `capstep pattern`,
//! and the files it writes.

pub mod cli;
pub mod contention;
pub mod envelope;
pub mod killmatrix;
pub mod launcher;
pub mod offline;
pub mod outcome;
pub mod plot;
pub mod registry;
pub mod replay;
pub mod report;
pub mod results;
pub mod run;
pub mod scenario;
pub mod simrun;
pub mod teleop;

use std::io::Write;
use std::path::Path;

use capstep_common::Axis;
use capstep_common::pattern::{PatternGenerator, PlanSource, TickOutput};
use serde::Serialize;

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

/// One line of `--dump-qp`: the QP of one axis at one tick, as dense data.
#[derive(Debug, Serialize)]
pub struct QpDumpLine<'a> {
    /// Tick index.
    pub tick: u64,
    /// Time \[s\].
    pub t: f64,
    /// "x" or "y".
    pub axis: &'static str,
    /// Number of ZMP samples N; the first N variables are Z, the rest dF.
    pub horizon: usize,
    /// The problem `min 1/2 v'Hv + f'v  s.t.  A v <= b` (eq. 11-14, 23).
    #[serde(flatten)]
    pub qp: &'a capstep_common::mpc::DenseQp,
    /// The solver that produced `solution` (`active-set` or `clarabel`).
    pub solver: &'static str,
    /// The solver's primal solution v.
    pub solution: &'a [f64],
    /// The solver's multipliers of the rows of A (for checking the KKT conditions).
    pub multipliers: &'a [f64],
    /// How the tick's plan was obtained.
    pub status: &'a str,
}

/// Writes the tick's two QPs as JSON lines to `w`.
pub fn dump_qp(
    w: &mut impl Write,
    tick: u64,
    t: f64,
    pg: &PatternGenerator,
    source: PlanSource,
) -> std::io::Result<()> {
    let source = format!("{source:?}");
    let qps = pg.dense_problems();
    let sols = pg.raw_solutions();
    for axis in Axis::BOTH {
        let a = axis.index();
        let line = QpDumpLine {
            tick,
            t,
            axis: axis.name(),
            horizon: pg.params().mpc.horizon_steps,
            qp: &qps[a],
            solver: pg.params().mpc.solver.name(),
            solution: &sols[a].0,
            multipliers: &sols[a].1,
            status: &source,
        };
        serde_json::to_writer(&mut *w, &line)?;
        writeln!(w)?;
    }
    Ok(())
}

/// Runs a scenario file and writes its outputs to `out`; optionally dumps every QP to `dump`.
pub fn run_pattern(
    scenario: &scenario::Scenario,
    out: &Path,
    dump: Option<&Path>,
) -> Result<offline::Run, String> {
    let mut writer = match dump {
        Some(p) => Some(report::create(p).map_err(|e| e.to_string())?),
        None => None,
    };
    let run = match writer.as_mut() {
        Some(w) => {
            let mut obs = |tick: u64, t: f64, pg: &PatternGenerator, o: &TickOutput| {
                dump_qp(w, tick, t, pg, o.source).map_err(|e| e.to_string())
            };
            offline::run(scenario, Some(&mut obs))
        }
        None => offline::run(scenario, None),
    }
    .map_err(|e| e.to_string())?;
    if let Some(mut w) = writer {
        w.flush().map_err(|e| e.to_string())?;
    }
    report::write_all(&run, out).map_err(|e| e.to_string())?;
    Ok(run)
}
