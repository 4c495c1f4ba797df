//! The estimator process: at 1 kHz, every sensor sample that arrived in, the estimate out.

use std::process::ExitCode;
use std::time::Duration;

use capstep_bus::{Bus, BusConfig, Periodic, TICK_NS};
use capstep_common::params::WalkingParams;
use capstep_msg::topics;

use crate::node::{EstimatorNode, EstimatorParams};

/// Runs the estimator until asked to stop.
///
/// # Errors
/// One line saying what failed (the bus, the model or the filter).
pub fn run(bus: &Bus, config: &BusConfig, walking: &WalkingParams) -> Result<(), String> {
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let model = capstep_robot::RobotModel::builtin().map_err(|x| e(&x))?;
    let mut node =
        EstimatorNode::new(&model, EstimatorParams::for_walking(walking)).map_err(|x| e(&x))?;
    let mut joints = bus.subscriber(&topics::SENSORS_JOINTS).map_err(|x| e(&x))?;
    let mut imu = bus.subscriber(&topics::SENSORS_IMU).map_err(|x| e(&x))?;
    let mut ft = bus.subscriber(&topics::SENSORS_FT).map_err(|x| e(&x))?;
    let mut out = bus.publisher(&topics::STATE_ESTIMATE).map_err(|x| e(&x))?;
    capstep_bus::realtime_setup_from_env();
    let mut lp = Periodic::aligned(config.epoch_ns(), Duration::from_nanos(TICK_NS));
    let mut seen_joints = false;
    while bus.wait(Duration::ZERO) {
        let tick = lp.wait();
        while let Some(m) = joints.receive().map_err(|x| e(&x))? {
            node.on_joints(&m);
            seen_joints = true;
        }
        while let Some(m) = imu.receive().map_err(|x| e(&x))? {
            node.on_imu(&m);
        }
        while let Some(m) = ft.receive().map_err(|x| e(&x))? {
            node.on_ft(&m);
        }
        // Nothing to estimate from before the first joint sample.
        if seen_joints {
            out.publish(tick, node.step()).map_err(|x| e(&x))?;
        }
    }
    Ok(())
}

/// `capstep node estimator [--params FILE.toml]`, on the bus named by the environment; the CoM
/// height of the capture point's omega is the walking parameters' (`--params`: a walking-parameter
/// file whose missing keys keep the values of `common/config/walking.toml`).
pub fn main_from_args(args: &[String]) -> ExitCode {
    capstep_bus::run_with_walking_params("estimator", args, run)
}
