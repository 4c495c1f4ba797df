//! The estimator process: the node under the process driver, every tick.

use std::process::ExitCode;

use capstep_bus::{Bus, BusConfig, DriverOptions};
use capstep_common::params::WalkingParams;

use crate::node::{EstimatorNode, EstimatorParams};

/// Runs the estimator until asked to stop.
///
/// # Errors
/// One line saying what failed (the bus, the model or the filter).
pub fn run(bus: &Bus, config: &BusConfig, walking: &WalkingParams) -> Result<(), String> {
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let model = capstep_robot::RobotModel::builtin().map_err(|x| e(&x))?;
    let node =
        EstimatorNode::new(&model, EstimatorParams::for_walking(walking)).map_err(|x| e(&x))?;
    capstep_bus::run_node(bus, config, node, DriverOptions::default())
        .map(|_| ())
        .map_err(|x| e(&x))
}

/// `capstep node estimator [--params FILE.toml]`, on the bus named by the environment; the CoM
/// height of the capture point's omega is the walking parameters' (`--params`: a walking-parameter
/// file whose missing keys keep the values of `common/config/walking.toml`).
pub fn main_from_args(args: &[String]) -> ExitCode {
    capstep_bus::run_with_walking_params("estimator", args, run)
}
