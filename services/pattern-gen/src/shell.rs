//! The pattern-gen process: the node under the process driver, every 5 ms. For tests it can
//! stall: `--stall-ms X --stall-every N` sleeps X ms every N ticks, as a slow solve would.

use std::process::ExitCode;

use capstep_bus::{Bus, BusConfig, DriverOptions};
use capstep_common::Side;
use capstep_common::footstep::WalkRequest;
use capstep_common::params::WalkingParams;
use capstep_common::pattern::PatternError;

use crate::node::PatternGenNode;

/// Options of the process.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// The walk.
    pub walk: WalkRequest,
    /// The walking controller's parameters.
    pub params: WalkingParams,
    /// Stall length \[ms\] (0: none).
    pub stall_ms: u64,
    /// Stall every this many 200 Hz ticks.
    pub stall_every: u64,
    /// The bus tick of the walk's time 0 (`None`: its first step).
    pub walk_origin_tick: Option<u64>,
}

/// Why the pattern-gen process stopped.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The walk or the parameters were refused.
    #[error(transparent)]
    Walk(#[from] PatternError),
    /// The bus.
    #[error(transparent)]
    Bus(#[from] capstep_bus::BusError),
}

/// Runs the generator until the process is asked to stop.
///
/// # Errors
/// [`RunError`]: the walk is refused, or the bus failed.
pub fn run(bus: &Bus, config: &BusConfig, opts: &Options) -> Result<(), RunError> {
    let mut node = PatternGenNode::with_params(&opts.params, &opts.walk)?;
    if let Some(origin) = opts.walk_origin_tick {
        node = node.with_origin(origin);
    }
    let options = DriverOptions {
        stall_ms: opts.stall_ms,
        stall_every: opts.stall_every,
        ..DriverOptions::default()
    };
    capstep_bus::run_node(bus, config, node, options)?;
    Ok(())
}

const USAGE: &str = "usage: [--params FILE.toml] [--steps N] [--step-length M] [--step-width M] [--first-swing left|right] [--start-delay S] [--walk-origin-tick T] [--stall-ms X --stall-every N]";

/// The command line: `[--params FILE.toml] [--steps N] [--step-length M] [--step-width M]
/// [--first-swing left|right] [--start-delay S] [--walk-origin-tick T] [--stall-ms X
/// --stall-every N]`. `--params` names a walking-parameter file: keys it does not give keep the
/// values of `common/config/walking.toml`. `--walk-origin-tick` puts the walk's time 0 at a bus
/// tick (by default it is the first step's), so that a restarted process resumes the walk.
pub fn main_from_args(args: &[String]) -> ExitCode {
    let mut opts = Options {
        walk: WalkRequest {
            steps: 1000,
            step_length_m: 0.0,
            step_width_m: 0.22,
            first_swing: Side::Left,
            start_delay_s: 1.0,
        },
        params: WalkingParams::paper(),
        stall_ms: 0,
        stall_every: 0,
        walk_origin_tick: None,
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let v = it.next();
        let ok = match (a.as_str(), v) {
            ("--params", Some(v)) => match capstep_bus::walking_params_file(v) {
                Ok(p) => {
                    opts.params = p;
                    true
                }
                Err(e) => {
                    tracing::error!("pattern-gen: {e}");
                    return ExitCode::from(2);
                }
            },
            ("--steps", Some(v)) => v.parse().map(|x| opts.walk.steps = x).is_ok(),
            ("--step-length", Some(v)) => v.parse().map(|x| opts.walk.step_length_m = x).is_ok(),
            ("--step-width", Some(v)) => v.parse().map(|x| opts.walk.step_width_m = x).is_ok(),
            ("--start-delay", Some(v)) => v.parse().map(|x| opts.walk.start_delay_s = x).is_ok(),
            ("--first-swing", Some(v)) => match v.as_str() {
                "left" => {
                    opts.walk.first_swing = Side::Left;
                    true
                }
                "right" => {
                    opts.walk.first_swing = Side::Right;
                    true
                }
                _ => false,
            },
            ("--stall-ms", Some(v)) => v.parse().map(|x| opts.stall_ms = x).is_ok(),
            ("--stall-every", Some(v)) => v.parse().map(|x| opts.stall_every = x).is_ok(),
            ("--walk-origin-tick", Some(v)) => {
                v.parse().map(|x| opts.walk_origin_tick = Some(x)).is_ok()
            }
            _ => false,
        };
        if !ok {
            tracing::error!("pattern-gen: bad argument {a}: {USAGE}");
            return ExitCode::from(2);
        }
    }
    let Some(cfg) = BusConfig::from_env() else {
        tracing::error!("pattern-gen: no bus in the environment: start it with capstep launch");
        return ExitCode::from(2);
    };
    let result = Bus::open(&cfg, "pattern-gen")
        .map_err(RunError::from)
        .and_then(|bus| run(&bus, &cfg, &opts));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("pattern-gen: {e}");
            ExitCode::FAILURE
        }
    }
}
