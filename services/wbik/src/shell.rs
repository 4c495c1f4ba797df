//! The wbik process: at 1 kHz, the plans and the ankle F/T samples that arrived in, this tick's
//! joint targets out (none while no plan covers the tick: the servo then holds).

use std::process::ExitCode;
use std::time::Duration;

use capstep_bus::{Bus, BusConfig, Periodic, TICK_NS};
use capstep_common::params::WalkingParams;
use capstep_msg::topics;

use crate::node::{WbikError, WbikNode};

/// Runs wbik until asked to stop; `unsolved` counts the ticks without targets.
///
/// # Errors
/// One line saying what failed (the bus, the model or the standing posture).
pub fn run(bus: &Bus, config: &BusConfig, walking: &WalkingParams) -> Result<(), String> {
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let model = capstep_robot::RobotModel::builtin().map_err(|x| e(&x))?;
    let mut node = WbikNode::standing(&model, walking).map_err(|x| e(&x))?;
    let mut plans = bus.subscriber(&topics::PLAN_PATTERN).map_err(|x| e(&x))?;
    let mut wrenches = bus.subscriber(&topics::SENSORS_FT).map_err(|x| e(&x))?;
    let mut out = bus.publisher(&topics::IK_JOINTS).map_err(|x| e(&x))?;
    capstep_bus::realtime_setup_from_env();
    let mut lp = Periodic::aligned(config.epoch_ns(), Duration::from_nanos(TICK_NS));
    let mut unsolved = 0u64;
    while bus.wait(Duration::ZERO) {
        let tick = lp.wait();
        while let Some(p) = plans.receive().map_err(|x| e(&x))? {
            node.on_plan(&p);
        }
        while let Some(w) = wrenches.receive().map_err(|x| e(&x))? {
            node.on_wrench(&w);
        }
        match node.step(tick) {
            Ok(t) => {
                out.publish(tick, t).map_err(|x| e(&x))?;
            }
            Err(WbikError::NoPlan(_)) => {}
            Err(other) => {
                unsolved += 1;
                if unsolved.is_power_of_two() {
                    eprintln!("wbik: tick {tick}: {other} ({unsolved} ticks so far)");
                }
            }
        }
    }
    Ok(())
}

/// `capstep node wbik [--params FILE.toml]`, on the bus named by the environment. `--params` names
/// a walking-parameter file (the sole and the stabilizer are read from it): keys it does not give
/// keep the values of `common/config/walking.toml`.
pub fn main_from_args(args: &[String]) -> ExitCode {
    capstep_bus::run_with_walking_params("wbik", args, run)
}
