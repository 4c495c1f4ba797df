//! The wbik process: the node under the process driver, every tick.

use std::process::ExitCode;

use capstep_bus::{Bus, BusConfig, DriverOptions};
use capstep_common::params::WalkingParams;

use crate::node::WbikNode;

/// Runs wbik until asked to stop.
///
/// # Errors
/// One line saying what failed (the bus, the model or the standing posture).
pub fn run(bus: &Bus, config: &BusConfig, walking: &WalkingParams) -> Result<(), String> {
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let model = capstep_robot::RobotModel::builtin().map_err(|x| e(&x))?;
    let node = WbikNode::from_params(&model, walking).map_err(|x| e(&x))?;
    capstep_bus::run_node(bus, config, node, DriverOptions::default())
        .map(|_| ())
        .map_err(|x| e(&x))
}

/// `capstep node wbik [--params FILE.toml]`, on the bus named by the environment. `--params` names
/// a walking-parameter file (the sole and the stabilizer are read from it): keys it does not give
/// keep the values of `common/config/walking.toml`.
pub fn main_from_args(args: &[String]) -> ExitCode {
    capstep_bus::run_with_walking_params("wbik", args, run)
}
