//! The can-io process: the node on the robot's CAN channels and the bus, once per 1 kHz tick.

use std::process::ExitCode;
use std::time::Duration;

use capstep_bus::{Bus, BusConfig, BusError, Periodic, TICK_NS};
use capstep_can::dbc::Dbc;
use capstep_can::load::Layout;
use capstep_can::socketcan_bus::SocketCan;
use capstep_can::virtual_bus::VirtualCan;
use capstep_can::{CanBus, CanError};
use capstep_msg::topics;

use crate::node::{CanIoError, CanIoNode};

/// A servo command older than this is not forwarded: the drives' watchdogs then take over.
pub const MAX_COMMAND_AGE_TICKS: u64 = 5;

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

/// Runs can-io until asked to stop (or for `max_ticks`). Each tick: the devices' answers to the
/// previous sync become that tick's samples, then the newest servo command goes out with the
/// next sync.
pub fn run(
    bus: &Bus,
    config: &BusConfig,
    backend: Backend,
    max_ticks: Option<u64>,
) -> Result<(), RunError> {
    let model = capstep_robot::RobotModel::builtin()?;
    let names: Vec<&str> = model.joints().map(|j| j.name.as_str()).collect();
    let mut node = CanIoNode::new(&names)?;
    let dbc = Dbc::parse(capstep_can::ROBOT_DBC).map_err(CanIoError::from)?;
    let layout = Layout::robot(&dbc).map_err(CanIoError::from)?;
    let mut channels: Vec<Box<dyn CanBus>> = Vec::new();
    for c in &layout.channels {
        channels.push(match backend {
            Backend::Virtual => Box::new(VirtualCan::open(bus, &c.name)?),
            Backend::SocketCan => Box::new(SocketCan::open(&c.name)?),
        });
    }
    let mut joints = bus.publisher(&topics::SENSORS_JOINTS)?;
    let mut imu = bus.publisher(&topics::SENSORS_IMU)?;
    let mut ft = bus.publisher(&topics::SENSORS_FT)?;
    let mut frames = bus.publisher(&topics::CAN_FRAMES)?;
    let mut status = bus.publisher(&topics::CAN_STATUS)?;
    let mut commands = bus
        .subscriber(&topics::SERVO_COMMAND)?
        .max_age(config, MAX_COMMAND_AGE_TICKS);
    capstep_bus::realtime_setup_from_env();
    capstep_bus::signal_ready();
    let mut lp = Periodic::aligned(config.epoch_ns(), Duration::from_nanos(TICK_NS));
    let start = config.tick_now();
    let mut last_command = None;
    let mut previous: Option<u64> = None;
    let mut out = Vec::new();
    while bus.wait(Duration::ZERO) {
        let tick = lp.wait();
        if max_ticks.is_some_and(|m| tick.saturating_sub(start) >= m) {
            break;
        }
        for (c, ch) in channels.iter_mut().enumerate() {
            while let Some(f) = ch.try_recv()? {
                node.receive(c, &f);
            }
        }
        if let Some(p) = previous {
            let o = node.finish_cycle();
            joints.publish(p, o.joints)?;
            if let Some(m) = o.imu {
                imu.publish(p, m)?;
            }
            if let Some(m) = o.ft {
                ft.publish(p, m)?;
            }
            for f in o.frames {
                frames.publish(p, f)?;
            }
            status.publish(p, o.status)?;
        }
        if let Some(c) = commands.latest()? {
            last_command = Some(c);
        }
        let fresh =
            last_command.filter(|c| tick.saturating_sub(c.header.tick) <= MAX_COMMAND_AGE_TICKS);
        out.clear();
        node.start_cycle(tick, fresh.as_ref(), &mut out);
        for (c, f) in &out {
            channels[*c].send(f)?;
        }
        previous = Some(tick);
    }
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
