//! The simulator and script processes.
//!
//! `sim`: the robot on the launch's virtual CAN bus, paced by the bus: it steps when can-io's sync
//! frame arrives (realtime mode) and publishes the ground truth. `script`: the scenario's joint
//! targets as the servo's commands, at 1 kHz (open-loop tests without a walking controller).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use capstep_bus::{Bus, BusConfig, BusError, DriverOptions};
use capstep_can::dbc::Dbc;
use capstep_can::load::Layout;
use capstep_can::virtual_bus::VirtualCan;
use capstep_can::{CanBus, CanError};
use capstep_msg::topics;
use capstep_robot::RobotModel;

use crate::node::{SimError, SimNode};
use crate::scenario::{ScenarioError, SimScenario, Wire};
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

/// Largest number of ticks the simulator steps without a sync to catch up with the bus (1 s).
pub const MAX_COAST_TICKS: u64 = 1000;

/// Runs the simulator until asked to stop: waits for sync frames, steps, answers.
pub fn run_sim(bus: &Bus, scenario: &SimScenario) -> Result<(), RunError> {
    let model = RobotModel::builtin()?;
    let mut sim = SimNode::new(
        &model,
        scenario.params,
        &scenario.initial,
        scenario.events.clone(),
    )?;
    let dbc = Dbc::parse(capstep_can::ROBOT_DBC).map_err(SimError::from)?;
    let layout = Layout::robot(&dbc).map_err(SimError::from)?;
    let mut channels = Vec::new();
    for c in &layout.channels {
        channels.push(VirtualCan::open(bus, &c.name)?);
    }
    let mut truth = bus.publisher(&topics::SIM_TRUTH)?;
    // The scenario's walk requests, sent as an operator would when simulated time reaches them.
    let mut walk = if scenario.walk_requests.is_empty() {
        None
    } else {
        Some(bus.publisher(&topics::PLAN_WALK)?)
    };
    let commands = scenario.walk_commands();
    let mut requests = commands.iter().peekable();
    let mut wire = Wire::new(scenario.faults.clone());
    let silent = scenario
        .faults
        .silent_drive
        .as_deref()
        .and_then(|n| model.dof(n));
    capstep_bus::signal_ready();
    let mut out = Vec::new();
    while bus.wait(Duration::ZERO) {
        // Each sync frame arrives on every channel; a late simulator may find several ticks.
        let mut syncs = Vec::new();
        for ch in channels.iter_mut() {
            while let Some(f) = ch.try_recv()? {
                if let Some(t) = sim.handle(&f)
                    && !syncs.contains(&t)
                {
                    syncs.push(t);
                }
            }
        }
        if syncs.is_empty() {
            // Nothing to do until the next frame: sleep in a wait set on the channels.
            let refs: Vec<&VirtualCan> = channels.iter().collect();
            VirtualCan::wait_any(&refs, Duration::from_millis(10))?;
            continue;
        }
        syncs.sort_unstable();
        // Physics does not wait for the controller: ticks for which can-io sent no sync (it was
        // late and skipped them) are stepped too, on the drives' latched commands, so simulated
        // time keeps to the bus's as a real robot's does. Only synced ticks are answered.
        let newest = syncs[syncs.len() - 1];
        let from = sim.last_tick().map_or(syncs[0], |t| {
            (t + 1).max(newest.saturating_sub(MAX_COAST_TICKS))
        });
        for tick in from..=newest {
            let answered = syncs.binary_search(&tick).is_ok();
            let t = sim.world().time();
            sim.silenced.drives = silent
                .filter(|_| t >= scenario.faults.silent_from_s)
                .into_iter()
                .collect();
            out.clear();
            if answered {
                sim.cycle(tick, &mut out);
            } else {
                sim.coast(tick);
            }
            for (c, f) in &out {
                if let Some(f) = wire.pass(*f) {
                    channels[*c].send(&f)?;
                }
            }
            truth.publish(tick, sim.truth())?;
            if let Some(walk) = walk.as_mut() {
                let t = sim.world().time();
                while let Some((_, m)) = requests.next_if(|(at_s, _)| *at_s <= t) {
                    walk.publish(tick, *m)?;
                }
            }
        }
    }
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
    main_with("sim", args, |bus, _, s| run_sim(bus, s))
}

/// `capstep node script --scenario FILE.toml`.
pub fn script_main(args: &[String]) -> ExitCode {
    main_with("script", args, run_script)
}
