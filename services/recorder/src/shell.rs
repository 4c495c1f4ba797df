//! The recorder process: the node under the process driver, writing to a file.

use std::collections::BTreeMap;
use std::process::ExitCode;

use capstep_bus::{Bus, BusConfig, BusError, DriverOptions};
use capstep_record::{RecordError, TimeBase};

use crate::node::RecorderNode;

/// Environment variable naming the launch profile file, which the recorder stores in the log.
pub const PROFILE_FILE_ENV: &str = "CAPSTEP_PROFILE_FILE";

/// Why the recorder stopped.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A bad command line.
    #[error("{0}")]
    Usage(String),
    /// The bus.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The log.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The output file.
    #[error("{path}: {source}")]
    File {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

const USAGE: &str = "usage: capstep-recorder --out FILE.mcap [--meta KEY=VALUE|KEY=@FILE ...]";

/// The output file and the metadata of a command line.
fn parse(cli: &[String]) -> Result<(String, BTreeMap<String, String>), RunError> {
    let usage = |why: &str| RunError::Usage(format!("{why}; {USAGE}"));
    let mut out = None;
    let mut meta = BTreeMap::new();
    let mut args = cli.iter();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = Some(args.next().ok_or_else(|| usage("--out needs a file"))?),
            "--meta" => {
                let kv = args.next().ok_or_else(|| usage("--meta needs KEY=VALUE"))?;
                let (k, v) = kv
                    .split_once('=')
                    .ok_or_else(|| usage("--meta needs KEY=VALUE"))?;
                // KEY=@FILE: the value is the file's text (a configuration too long for a
                // command line).
                let v = match v.strip_prefix('@') {
                    Some(path) => {
                        std::fs::read_to_string(path).map_err(|source| RunError::File {
                            path: path.to_string(),
                            source,
                        })?
                    }
                    None => v.to_string(),
                };
                meta.insert(k.to_string(), v);
            }
            other => return Err(usage(&format!("unexpected argument {other}"))),
        }
    }
    let out = out.ok_or_else(|| usage("no --out"))?.clone();
    meta.insert("version".into(), env!("CARGO_PKG_VERSION").into());
    // The configuration of the run: the walking parameters and the launch profile.
    meta.insert(
        "walking_toml".into(),
        capstep_common::params::DEFAULT_WALKING_TOML.into(),
    );
    if let Ok(path) = std::env::var(PROFILE_FILE_ENV) {
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                meta.insert("profile_toml".into(), text);
            }
            Err(e) => tracing::warn!("recorder: profile {path}: {e}"),
        }
    }
    Ok((out, meta))
}

fn run(cli: &[String]) -> Result<(), RunError> {
    let (out, meta) = parse(cli)?;
    let cfg = BusConfig::from_env().ok_or_else(|| {
        RunError::Usage("no bus in the environment: start it with capstep launch".into())
    })?;
    let bus = Bus::open(&cfg, "recorder")?;
    // Restarted in a run: a new segment beside the first, which stays as it was.
    let segment = capstep_bus::restarts_from_env();
    let out = capstep_record::segment_path(std::path::Path::new(&out), segment)
        .display()
        .to_string();
    let mut meta = meta;
    meta.insert("segment".into(), segment.to_string());
    let file = std::fs::File::create(&out).map_err(|source| RunError::File {
        path: out.clone(),
        source,
    })?;
    let node = RecorderNode::new(
        std::io::BufWriter::new(file),
        &meta,
        TimeBase {
            unix_ns_at_zero: capstep_bus::unix_ns_at_monotonic_zero(),
        },
    )?;
    let mut node = capstep_bus::run_node(&bus, &cfg, node, DriverOptions::default())?;
    if let Some(closed) = node.take_closed() {
        closed?;
    }
    for r in node.report() {
        match serde_json::to_string(r) {
            Ok(line) => println!("{line}"),
            Err(e) => tracing::error!("recorder: report: {e}"),
        }
    }
    Ok(())
}

/// The recorder's command line: `--out FILE.mcap [--meta KEY=VALUE|KEY=@FILE ...]`.
pub fn main_from_args(args: &[String]) -> ExitCode {
    capstep_bus::exit_status("recorder", run(args), |e| matches!(e, RunError::Usage(_)))
}
