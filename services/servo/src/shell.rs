//! The servo process: the node under the process driver, every tick, waking on its joint
//! targets.

use std::process::ExitCode;

use capstep_bus::{Bus, BusConfig, BusError, DriverOptions};

use crate::node::{ServoNode, joint_limits};

/// Runs the servo `node` until the process is asked to stop (or for `max_ticks`).
///
/// # Errors
/// [`BusError`]: a port could not be created or a transfer failed.
pub fn run(
    bus: &Bus,
    config: &BusConfig,
    node: ServoNode,
    max_ticks: Option<u64>,
) -> Result<(), BusError> {
    let options = DriverOptions {
        max_ticks,
        ..DriverOptions::default()
    };
    capstep_bus::run_node(bus, config, node, options).map(|_| ())
}

/// The servo's command line (no arguments), on the bus named by the environment.
pub fn main_from_args(args: &[String]) -> ExitCode {
    if !args.is_empty() {
        tracing::error!("servo: takes no arguments");
        return ExitCode::from(2);
    }
    let Some(cfg) = BusConfig::from_env() else {
        tracing::error!("servo: no bus in the environment: start it with capstep launch");
        return ExitCode::from(2);
    };
    let model = match capstep_robot::RobotModel::builtin() {
        Ok(m) => m,
        Err(e) => {
            tracing::error!("servo: robot model: {e}");
            return ExitCode::FAILURE;
        }
    };
    let node = ServoNode::new(joint_limits(&model));
    match Bus::open(&cfg, "servo").and_then(|bus| run(&bus, &cfg, node, None)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("servo: {e}");
            ExitCode::FAILURE
        }
    }
}
