//! `capstep pattern SCENARIO.toml --out DIR [--dump-qp FILE]`: a scenario on the ideal LIPM
//! ([`super::offline`]), its reports and plots written ([`super::report`]).

use std::io::Write;
use std::path::Path;

use capstep_common::pattern::{PatternGenerator, TickOutput};

use super::offline::{self, dump_qp};
use super::output::{ReportError, create, io};
use super::report;
use super::scenario::Scenario;

/// Why `capstep pattern` did not finish.
#[derive(Debug, thiserror::Error)]
pub enum PatternRunError {
    /// The closed loop stopped (the pattern generator refused, or the QP dump failed).
    #[error(transparent)]
    Run(#[from] offline::RunError),
    /// An output file could not be written.
    #[error(transparent)]
    Output(#[from] ReportError),
}

/// Runs a scenario file and writes its outputs to `out`; optionally dumps every QP to `dump`.
///
/// # Errors
/// [`PatternRunError`]: the run stopped, or an output could not be written.
pub fn run_pattern(
    scenario: &Scenario,
    out: &Path,
    dump: Option<&Path>,
) -> Result<offline::Run, PatternRunError> {
    let mut writer = match dump {
        Some(p) => Some((p, create(p)?)),
        None => None,
    };
    let run = match writer.as_mut() {
        Some((_, w)) => {
            let mut obs = |tick: u64, t: f64, pg: &PatternGenerator, o: &TickOutput| {
                dump_qp(w, tick, t, pg, o.source).map_err(|e| e.to_string())
            };
            offline::run(scenario, Some(&mut obs))
        }
        None => offline::run(scenario, None),
    }?;
    if let Some((p, mut w)) = writer {
        w.flush().map_err(io(p))?;
    }
    report::write_all(&run, out)?;
    Ok(run)
}
