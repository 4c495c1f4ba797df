//! `capstep pattern SCENARIO.toml --out DIR [--dump-qp FILE]`: a scenario on the ideal LIPM
//! ([`super::offline`]), its reports and plots written ([`super::report`]).

use std::io::Write;
use std::path::Path;

use capstep_common::pattern::{PatternGenerator, TickOutput};

use super::offline::{self, dump_qp};
use super::output::create;
use super::report;
use super::scenario::Scenario;

/// Runs a scenario file and writes its outputs to `out`; optionally dumps every QP to `dump`.
pub fn run_pattern(
    scenario: &Scenario,
    out: &Path,
    dump: Option<&Path>,
) -> Result<offline::Run, String> {
    let mut writer = match dump {
        Some(p) => Some(create(p).map_err(|e| e.to_string())?),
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
