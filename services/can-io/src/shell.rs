//! The can-io process: the node on the robot's CAN channels and the bus, once per 1 kHz tick.

use std::process::ExitCode;
use std::time::Duration;

use capstep_bus::{Bus, BusConfig, BusError, Periodic, TICK_NS, monotonic_ns};
use capstep_can::dbc::Dbc;
use capstep_can::load::Layout;
use capstep_can::socketcan_bus::SocketCan;
use capstep_can::virtual_bus::VirtualCan;
use capstep_can::{CanBus, CanError};
use capstep_msg::topics;

use capstep_msg::ServoCommand;

use crate::node::{CanIoError, CanIoNode, CycleOutput};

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

/// How long into its tick can-io waits for the devices' answers to the tick's sync before it
/// publishes what arrived [ns].
pub const ANSWER_WAIT_NS: u64 = TICK_NS * 7 / 10;

/// The robot's CAN channels on one backend.
enum Channels {
    Virtual(Vec<VirtualCan>),
    Socket(Vec<SocketCan>),
}

impl Channels {
    fn open(bus: &Bus, layout: &Layout, backend: Backend) -> Result<Self, RunError> {
        Ok(match backend {
            Backend::Virtual => Channels::Virtual(
                layout
                    .channels
                    .iter()
                    .map(|c| VirtualCan::open(bus, &c.name))
                    .collect::<Result<_, _>>()?,
            ),
            Backend::SocketCan => Channels::Socket(
                layout
                    .channels
                    .iter()
                    .map(|c| SocketCan::open(&c.name))
                    .collect::<Result<_, _>>()?,
            ),
        })
    }

    fn get(&mut self, c: usize) -> Option<&mut dyn CanBus> {
        match self {
            Channels::Virtual(v) => v.get_mut(c).map(|b| b as &mut dyn CanBus),
            Channels::Socket(v) => v.get_mut(c).map(|b| b as &mut dyn CanBus),
        }
    }

    fn len(&self) -> usize {
        match self {
            Channels::Virtual(v) => v.len(),
            Channels::Socket(v) => v.len(),
        }
    }

    fn send(&mut self, out: &[(usize, capstep_can::Frame)]) -> Result<(), CanError> {
        for (c, f) in out {
            if let Some(ch) = self.get(*c) {
                ch.send(f)?;
            }
        }
        Ok(())
    }

    fn receive_into(&mut self, node: &mut CanIoNode) -> Result<(), CanError> {
        for c in 0..self.len() {
            if let Some(ch) = self.get(c) {
                while let Some(f) = ch.try_recv()? {
                    node.receive(c, &f);
                }
            }
        }
        Ok(())
    }

    /// Sleeps until a frame may have arrived, at most `timeout`.
    fn wait(&self, timeout: Duration) -> Result<(), CanError> {
        match self {
            Channels::Virtual(v) => {
                let refs: Vec<&VirtualCan> = v.iter().collect();
                VirtualCan::wait_any(&refs, timeout)?;
            }
            // The kernel's sockets are polled: a frame takes a few tens of microseconds on the wire.
            Channels::Socket(_) => std::thread::sleep(timeout.min(Duration::from_micros(20))),
        }
        Ok(())
    }
}

/// Runs can-io until asked to stop (or for `max_ticks`). Each tick, woken by its inputs
/// ([`capstep_bus::wake_on_triggers_from_env`]): the sync frame goes out at the deadline, the
/// devices' answers become the tick's samples as soon as all have arrived (at the latest
/// [`ANSWER_WAIT_NS`] in), and the servo's command computed from them goes out as soon as it is
/// published (at the latest [`capstep_bus::TRIGGER_WAIT_NS`] in, then the newest fresh one), so
/// that the drives latch it before the next sync: the sensor frames are answered within their
/// tick. Waking at deadlines (`CAPSTEP_WAKE=deadline`), each tick publishes the answers to the
/// previous sync and sends the newest command with the next.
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
    let mut channels = Channels::open(bus, &layout, backend)?;
    let mut joints = bus.publisher(&topics::SENSORS_JOINTS)?;
    let mut imu = bus.publisher(&topics::SENSORS_IMU)?;
    let mut ft = bus.publisher(&topics::SENSORS_FT)?;
    let mut frames = bus.publisher(&topics::CAN_FRAMES)?;
    let mut status = bus.publisher(&topics::CAN_STATUS)?;
    let mut commands = bus
        .subscriber(&topics::SERVO_COMMAND)?
        .max_age(config, MAX_COMMAND_AGE_TICKS);
    let command_arrived = bus.listener(&topics::SERVO_COMMAND.spec)?;
    let on_inputs = capstep_bus::wake_on_triggers_from_env()?;
    capstep_bus::realtime_setup_from_env();
    capstep_bus::signal_ready();
    let mut lp = Periodic::aligned(config.epoch_ns(), Duration::from_nanos(TICK_NS));
    let start = config.tick_now();
    let mut last_command: Option<ServoCommand> = None;
    let mut previous: Option<u64> = None;
    let mut out = Vec::new();
    let mut publish = |o: CycleOutput, tick: u64| -> Result<(), RunError> {
        joints.publish(tick, o.joints)?;
        if let Some(m) = o.imu {
            imu.publish(tick, m)?;
        }
        if let Some(m) = o.ft {
            ft.publish(tick, m)?;
        }
        for f in o.frames {
            frames.publish(tick, f)?;
        }
        status.publish(tick, o.status)?;
        Ok(())
    };
    while bus.wait(Duration::ZERO) {
        let tick = lp.wait();
        if max_ticks.is_some_and(|m| tick.saturating_sub(start) >= m) {
            break;
        }
        let deadline = lp.deadline_ns(tick);
        let fresh = |last: &Option<ServoCommand>| {
            last.filter(|c| tick.saturating_sub(c.header.tick) <= MAX_COMMAND_AGE_TICKS)
        };
        if !on_inputs {
            channels.receive_into(&mut node)?;
            if let Some(p) = previous {
                publish(node.finish_cycle(), p)?;
            }
            if let Some(c) = commands.latest()? {
                last_command = Some(c);
            }
            let command = fresh(&last_command);
            if command.is_some() {
                // Sent with the next sync, a tick after the sensor frames it answers.
                node.count_command(false);
            }
            out.clear();
            node.start_cycle(tick, command.as_ref(), &mut out);
            channels.send(&out)?;
            previous = Some(tick);
            continue;
        }
        out.clear();
        node.send_sync(tick, &mut out);
        channels.send(&out)?;
        // The devices' answers to this sync.
        let answers_by = deadline + ANSWER_WAIT_NS;
        loop {
            channels.receive_into(&mut node)?;
            let now = monotonic_ns();
            if node.cycle_complete() || now >= answers_by {
                break;
            }
            channels.wait(Duration::from_nanos(answers_by - now))?;
        }
        publish(node.finish_cycle(), tick)?;
        // The servo's command computed from them.
        let command_by = deadline + capstep_bus::TRIGGER_WAIT_NS;
        loop {
            command_arrived.drain()?;
            if let Some(c) = commands.latest()? {
                last_command = Some(c);
            }
            let now = monotonic_ns();
            if last_command.is_some_and(|c| c.header.tick >= tick) || now >= command_by {
                break;
            }
            command_arrived.wait(Duration::from_nanos(command_by - now))?;
        }
        let command = fresh(&last_command);
        if let Some(c) = &command {
            node.count_command(c.header.tick >= tick);
        }
        out.clear();
        node.send_command(command.as_ref(), &mut out);
        channels.send(&out)?;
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
