//! The simulator and script processes.
//!
//! `sim`: the robot on the launch's virtual CAN bus, paced by the bus: it steps when can-io's sync
//! frame arrives and publishes the ground truth. `script`: the scenario's joint
//! targets as the servo's commands, at 1 kHz (open-loop tests without a walking controller).

use std::path::PathBuf;
use std::process::ExitCode;

use capstep_bus::{Bus, BusConfig, BusError, DriverOptions};
use capstep_can::CanError;
use capstep_can::dbc::Dbc;
use capstep_can::load::Layout;
use capstep_can::virtual_bus::VirtualCan;
use capstep_robot::RobotModel;

use crate::node::{SimError, SimNode};
use crate::scenario::{ScenarioError, SimScenario};
use crate::script::{Script, ScriptNode};

/// Why a process stopped.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The scenario file.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The simulated robot.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The topic bus.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// A CAN channel.
    #[error(transparent)]
    Can(#[from] CanError),
    /// The robot model.
    #[error(transparent)]
    Model(#[from] capstep_robot::ModelError),
    /// The script's postures.
    #[error("script: {0}")]
    Script(#[from] capstep_robot::LegIkError),
    /// The scenario drives the robot with the walking controller, not a script.
    #[error("the scenario has no [script] (it walks with the controller)")]
    NoScript,
}

/// Runs the simulator until asked to stop: [`SimNode`] on the launch's virtual CAN channels
/// under the process driver, paced by can-io's sync frames.
pub fn run_sim(bus: &Bus, config: &BusConfig, scenario: &SimScenario) -> Result<(), RunError> {
    let model = RobotModel::builtin()?;
    let dbc = Dbc::parse(capstep_can::ROBOT_DBC).map_err(SimError::from)?;
    let layout = Layout::robot(&dbc).map_err(SimError::from)?;
    let channels = layout
        .channels
        .iter()
        .map(|c| VirtualCan::open(bus, &c.name))
        .collect::<Result<Vec<_>, _>>()?;
    let node = SimNode::new(&model, scenario, Box::new(channels))?;
    capstep_bus::run_node(bus, config, node, DriverOptions::default())?;
    Ok(())
}

/// Runs the scenario's script (as servo commands at 1 kHz) under the process driver until asked
/// to stop.
pub fn run_script(bus: &Bus, config: &BusConfig, scenario: &SimScenario) -> Result<(), RunError> {
    let model = RobotModel::builtin()?;
    let crate::scenario::Driver::Script(script_config) = scenario.driver else {
        return Err(RunError::NoScript);
    };
    let script = Script::new(
        &model,
        script_config,
        scenario.initial.com_height_m,
        scenario.initial.half_width_m,
    )?;
    capstep_bus::run_node(
        bus,
        config,
        ScriptNode::new(script),
        DriverOptions::default(),
    )?;
    Ok(())
}

fn main_with(
    name: &str,
    args: &[String],
    f: impl FnOnce(&Bus, &BusConfig, &SimScenario) -> Result<(), RunError>,
) -> ExitCode {
    let scenario = match args {
        [flag, file] if flag == "--scenario" => PathBuf::from(file),
        _ => {
            tracing::error!("{name}: usage: {name} --scenario FILE.toml");
            return ExitCode::from(2);
        }
    };
    let scenario = match SimScenario::load(&scenario) {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("{name}: {e}");
            return ExitCode::from(2);
        }
    };
    let Some(cfg) = BusConfig::from_env() else {
        tracing::error!("{name}: no bus in the environment: start it with capstep launch");
        return ExitCode::from(2);
    };
    match Bus::open(&cfg, name)
        .map_err(RunError::from)
        .and_then(|bus| f(&bus, &cfg, &scenario))
    {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{name}: {e}");
            ExitCode::FAILURE
        }
    }
}

/// `capstep node sim --scenario FILE.toml`.
pub fn sim_main(args: &[String]) -> ExitCode {
    main_with("sim", args, run_sim)
}

/// `capstep node script --scenario FILE.toml`.
pub fn script_main(args: &[String]) -> ExitCode {
    main_with("script", args, run_script)
}
