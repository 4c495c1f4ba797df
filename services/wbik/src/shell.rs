//! The wbik process: the node under the process driver, every tick.

use std::process::ExitCode;

use capstep_bus::{Bus, BusConfig, DriverOptions};
use capstep_common::params::WalkingParams;

use crate::node::WbikNode;

/// Why the wbik process stopped.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The robot model.
    #[error(transparent)]
    Model(#[from] capstep_robot::ModelError),
    /// The standing posture or a link of the model.
    #[error(transparent)]
    Wbik(#[from] crate::node::WbikError),
    /// The bus.
    #[error(transparent)]
    Bus(#[from] capstep_bus::BusError),
}

/// Runs wbik until asked to stop.
///
/// # Errors
/// [`RunError`]: the model, the standing posture or the bus.
pub fn run(bus: &Bus, config: &BusConfig, walking: &WalkingParams) -> Result<(), RunError> {
    let model = capstep_robot::RobotModel::builtin()?;
    let node = WbikNode::from_params(&model, walking)?;
    capstep_bus::run_node(bus, config, node, DriverOptions::default())?;
    Ok(())
}

/// `capstep node wbik [--params FILE.toml]`, on the bus named by the environment. `--params` names
/// a walking-parameter file (the sole and the stabilizer are read from it): keys it does not give
/// keep the values of `common/config/walking.toml`.
pub fn main_from_args(args: &[String]) -> ExitCode {
    capstep_bus::run_with_walking_params("wbik", args, run)
}
