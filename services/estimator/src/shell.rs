//! The estimator process: the node under the process driver, every tick.

use std::process::ExitCode;

use capstep_bus::{Bus, BusConfig, DriverOptions};
use capstep_common::params::WalkingParams;

use crate::node::{EstimatorNode, EstimatorParams};

/// Why the estimator process stopped.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The robot model.
    #[error(transparent)]
    Model(#[from] capstep_robot::ModelError),
    /// The node cannot be built.
    #[error(transparent)]
    Node(#[from] crate::node::EstimatorError),
    /// The bus.
    #[error(transparent)]
    Bus(#[from] capstep_bus::BusError),
}

/// Runs the estimator until asked to stop.
///
/// # Errors
/// [`RunError`]: the model, the filter or the bus.
pub fn run(bus: &Bus, config: &BusConfig, walking: &WalkingParams) -> Result<(), RunError> {
    let model = capstep_robot::RobotModel::builtin()?;
    let node = EstimatorNode::new(&model, EstimatorParams::for_walking(walking))?;
    capstep_bus::run_node(bus, config, node, DriverOptions::default())?;
    Ok(())
}

/// `capstep node estimator [--params FILE.toml]`, on the bus named by the environment; the CoM
/// height of the capture point's omega is the walking parameters' (`--params`: a walking-parameter
/// file whose missing keys keep the values of `common/config/walking.toml`).
pub fn main_from_args(args: &[String]) -> ExitCode {
    capstep_bus::run_with_walking_params("estimator", args, run)
}
