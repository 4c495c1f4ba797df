//! The can-io process: the node on the robot's CAN channels under the process driver.

use std::process::ExitCode;

use capstep_bus::{Bus, BusConfig, BusError, DriverOptions};
use capstep_can::CanError;
use capstep_can::channels::CanChannels;
use capstep_can::dbc::Dbc;
use capstep_can::load::Layout;
use capstep_can::socketcan_bus::SocketCan;
use capstep_can::virtual_bus::VirtualCan;

use crate::node::{CanIoError, CanIoNode};

/// Which CAN backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// The shared-memory virtual bus of the launch (the simulator).
    Virtual,
    /// The kernel's SocketCAN interfaces named in `buses.toml` (the robot).
    SocketCan,
}

/// Why can-io stopped.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Setup.
    #[error(transparent)]
    Node(#[from] CanIoError),
    /// The topic bus.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// A CAN channel.
    #[error(transparent)]
    Can(#[from] CanError),
    /// The robot model.
    #[error(transparent)]
    Model(#[from] capstep_robot::ModelError),
}

/// The robot's channels of the shipped layout on `backend`.
fn open(bus: &Bus, backend: Backend) -> Result<Box<dyn CanChannels>, RunError> {
    let dbc = Dbc::parse(capstep_can::ROBOT_DBC).map_err(CanIoError::from)?;
    let layout = Layout::robot(&dbc).map_err(CanIoError::from)?;
    let names = layout.channels.iter().map(|c| c.name.as_str());
    Ok(match backend {
        Backend::Virtual => Box::new(
            names
                .map(|n| VirtualCan::open(bus, n))
                .collect::<Result<Vec<_>, _>>()?,
        ),
        Backend::SocketCan => Box::new(names.map(SocketCan::open).collect::<Result<Vec<_>, _>>()?),
    })
}

/// Runs can-io until asked to stop (or for `max_ticks`): [`CanIoNode`] under
/// [`capstep_bus::run_node`]. Woken on its trigger (the default), the sync goes out at the
/// deadline, the answers are published when complete and the servo's command goes out as soon as
/// it is published; waking at deadlines (`CAPSTEP_WAKE=deadline`), the command sent is the newest
/// at the deadline, a tick after the sensor frames it answers.
pub fn run(
    bus: &Bus,
    config: &BusConfig,
    backend: Backend,
    max_ticks: Option<u64>,
) -> Result<(), RunError> {
    let model = capstep_robot::RobotModel::builtin()?;
    let names: Vec<&str> = model.joints().map(|j| j.name.as_str()).collect();
    let node = CanIoNode::new(&names, open(bus, backend)?)?;
    capstep_bus::run_node(
        bus,
        config,
        node,
        DriverOptions {
            max_ticks,
            ..DriverOptions::default()
        },
    )?;
    Ok(())
}

/// `capstep node can-io [--socketcan]`: on the bus named by the environment, over the virtual CAN
/// bus (default) or the SocketCAN interfaces of `buses.toml`.
pub fn main_from_args(args: &[String]) -> ExitCode {
    let backend = match args {
        [] => Backend::Virtual,
        [a] if a == "--socketcan" => Backend::SocketCan,
        _ => {
            tracing::error!("can-io: usage: can-io [--socketcan]");
            return ExitCode::from(2);
        }
    };
    let Some(cfg) = BusConfig::from_env() else {
        tracing::error!("can-io: no bus in the environment: start it with capstep launch");
        return ExitCode::from(2);
    };
    match Bus::open(&cfg, "can-io")
        .map_err(RunError::from)
        .and_then(|bus| run(&bus, &cfg, backend, None))
    {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("can-io: {e}");
            ExitCode::FAILURE
        }
    }
}
