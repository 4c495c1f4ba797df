//! The simulated robot on its CAN bus: drives that latch commands and answer the sync frame, an
//! IMU and two F/T sensors with noise and latency, and the world's pushes and debris.
//!
//! [`SimRobot`] is the robot, frames in and frames out; [`SimNode`] is the node, handed the CAN
//! channels at construction: its read phase ([`Node::sense`]) takes the frames, runs the physics
//! for each tick synced (and for ticks can-io skipped, so that simulated time keeps to the bus's),
//! answers, and publishes the ground truth and the scenario's walk requests as they fall due.

use crate::drive::Drive;
use crate::params::SimParams;
use crate::scenario::{Faults, Foot, Initial, Phase, SimScenario, Wire, WorldEvents};
use crate::world::{Obstacle, SensorReadout, Truth, World, WorldError, WorldOptions};
use capstep_can::Frame;
use capstep_can::channels::CanChannels;
use capstep_can::dbc::Dbc;
use capstep_can::load::{Layout, LayoutError};
use capstep_can::protocol::{Decoded, LEFT, Protocol, ProtocolError, RIGHT};
use capstep_msg::topics::{PLAN_WALK, SIM_TRUTH};
use capstep_msg::{MAX_OBSTACLES, SimTruth, WalkCommand};
use capstep_node::{Context, Node, Output, Sensed, StepError};
use capstep_robot::{LegIkError, RobotModel};
use nalgebra::Isometry3;
use std::collections::VecDeque;

/// Why the simulated robot cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// MuJoCo world.
    #[error(transparent)]
    World(#[from] WorldError),
    /// The initial posture is unreachable.
    #[error("initial posture: {0}")]
    Posture(#[from] LegIkError),
    /// The DBC does not fit the robot.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// The DBC text is broken.
    #[error(transparent)]
    Dbc(#[from] capstep_can::dbc::DbcError),
    /// The channel layout is refused.
    #[error(transparent)]
    Layout(#[from] LayoutError),
    /// `faults.silent_drive` names no joint of the robot.
    #[error("faults.silent_drive: {0} is not a joint of the robot")]
    UnknownJoint(String),
}

/// Deterministic Gaussian noise (xorshift64* and Box-Muller): the same seed, the same log.
#[derive(Debug, Clone)]
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let x = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d);
        ((x >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn gauss(&mut self, sigma: f64) -> f64 {
        if sigma == 0.0 {
            return 0.0;
        }
        let (u, v) = (self.uniform(), self.uniform());
        sigma * (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// Fault injection for tests: a drive or sensor that stops answering.
#[derive(Debug, Clone, Default)]
pub struct Silenced {
    /// Drives (dof index) that send nothing.
    pub drives: Vec<usize>,
    /// The IMU sends nothing.
    pub imu: bool,
}

/// The simulated robot, frames in and frames out.
pub struct SimRobot {
    world: World,
    drives: Vec<Drive>,
    protocol: Protocol,
    routes: Vec<Vec<usize>>,
    params: SimParams,
    events: WorldEvents,
    push_started: Vec<Option<f64>>,
    debris_placed: Vec<bool>,
    noise: Noise,
    history: VecDeque<SensorReadout>,
    readout: SensorReadout,
    counter_imu: u8,
    counter_ft: u8,
    last_tick: Option<u64>,
    push: [f64; 3],
    mass: f64,
    /// The state [`Self::reset`] returns to: pelvis pose, joint positions, drives.
    start: (Isometry3<f64>, Vec<f64>, Vec<Drive>),
    /// Faults injected by tests.
    pub silenced: Silenced,
    /// Frames that decoded but are not for a device of the robot (feedback of another robot).
    pub ignored_frames: u64,
    /// Frames that did not decode.
    pub bad_frames: u64,
}

impl std::fmt::Debug for SimRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimRobot")
            .field("last_tick", &self.last_tick)
            .finish_non_exhaustive()
    }
}

impl SimRobot {
    /// The robot standing in its initial posture, drives damped until commanded.
    ///
    /// # Errors
    /// [`SimError`] when the world, the posture or the bus description is unusable.
    pub fn new(
        robot: &RobotModel,
        params: SimParams,
        initial: &Initial,
        events: WorldEvents,
    ) -> Result<Self, SimError> {
        let world = World::new(
            robot,
            &WorldOptions {
                timestep_s: params.physics.timestep_s,
                armature: vec![params.drives.armature_kgm2; robot.dof_count()],
                friction: params.physics.friction,
                obstacles: events
                    .debris
                    .iter()
                    .take(MAX_OBSTACLES)
                    .map(|d| Obstacle { size: d.size_m })
                    .collect(),
            },
        )?;
        let names: Vec<&str> = robot.joints().map(|j| j.name.as_str()).collect();
        let dbc = Dbc::parse(capstep_can::ROBOT_DBC)?;
        let layout = Layout::robot(&dbc)?;
        let protocol = Protocol::new(dbc, &names)?;
        let drives = robot
            .joints()
            .map(|j| Drive::new(params.drive(), j.effort, j.lower, j.upper))
            .collect();
        let (pelvis, q) = capstep_robot::stand(robot, initial.com_height_m, initial.half_width_m)?;
        let mut node = Self {
            world,
            drives: Vec::new(),
            protocol,
            routes: layout.routes,
            push_started: Vec::new(),
            debris_placed: Vec::new(),
            noise: Noise(0),
            params,
            events,
            history: VecDeque::new(),
            readout: SensorReadout::default(),
            counter_imu: 0,
            counter_ft: 0,
            last_tick: None,
            push: [0.0; 3],
            mass: robot.total_mass(),
            start: (pelvis, q, drives),
            silenced: Silenced::default(),
            ignored_frames: 0,
            bad_frames: 0,
        };
        node.reset();
        Ok(node)
    }

    /// Back to the state [`Self::new`] made: the robot standing in its initial posture at time
    /// 0, drives damped, the scenario's events not yet happened, sensors' noise from its seed,
    /// counters and injected faults cleared. Cheaper than a new robot: the MuJoCo model, the bus
    /// description and the posture's IK are kept.
    pub fn reset(&mut self) {
        let (pelvis, q, drives) = &self.start;
        self.world.reset();
        self.world.set_configuration(pelvis, q);
        self.drives.clone_from(drives);
        self.push_started = vec![None; self.events.pushes.len()];
        self.debris_placed = vec![false; self.events.debris.len()];
        self.noise = Noise(self.params.sensors.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
        self.history.clear();
        self.readout = SensorReadout::default();
        self.counter_imu = 0;
        self.counter_ft = 0;
        self.last_tick = None;
        self.push = [0.0; 3];
        self.silenced = Silenced::default();
        self.ignored_frames = 0;
        self.bad_frames = 0;
    }

    /// The MuJoCo world (for tests and the truth topic).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The protocol.
    pub fn protocol(&self) -> &Protocol {
        &self.protocol
    }

    /// Takes one frame off the bus: commands are latched by their drive; a sync frame of a tick
    /// not yet run returns that tick (the caller then runs [`Self::cycle`]).
    pub fn handle(&mut self, frame: &Frame) -> Option<u64> {
        match self.protocol.decode(frame) {
            Ok(Decoded::Sync { tick }) => {
                let tick = u64::from(tick);
                // The sync frame travels on every channel: run each tick once.
                if self.last_tick.is_some_and(|t| tick <= t) {
                    return None;
                }
                Some(tick)
            }
            Ok(Decoded::Command { joint, command }) => {
                self.drives[joint].on_command(command);
                None
            }
            Ok(_) => {
                self.ignored_frames += 1;
                None
            }
            Err(_) => {
                self.bad_frames += 1;
                None
            }
        }
    }

    /// Whether `frame` is a drive command.
    pub fn is_command(&self, frame: &Frame) -> bool {
        matches!(self.protocol.decode(frame), Ok(Decoded::Command { .. }))
    }

    fn phase(&self, truth: &Truth) -> Phase {
        let loaded = |k: usize| truth.sole_force[k][2] > 0.1 * self.mass * 9.81;
        match (loaded(RIGHT), loaded(LEFT)) {
            (true, false) => Phase::RightSupport,
            (false, true) => Phase::LeftSupport,
            _ => Phase::DoubleSupport,
        }
    }

    /// The last tick stepped, if any.
    pub fn last_tick(&self) -> Option<u64> {
        self.last_tick
    }

    /// Runs tick `tick`: the drives' torques, the scenario's push and debris, one physics step,
    /// then the devices' frames (channel index, frame) appended to `out`.
    pub fn cycle(&mut self, tick: u64, out: &mut Vec<(usize, Frame)>) {
        self.coast(tick);
        self.emit(tick, out);
    }

    /// Runs tick `tick` without a sync: the physics goes on under the drives' latched commands and
    /// no device answers (their rolling counters do not advance).
    pub fn coast(&mut self, tick: u64) {
        self.last_tick = Some(tick);
        let t = self.world.time();
        // The drives run on their own encoders (noise-free, no bus in between).
        self.world.read_sensors(&mut self.readout);
        let tau: Vec<f64> = self
            .drives
            .iter_mut()
            .enumerate()
            .map(|(j, d)| d.torque(self.readout.q[j], self.readout.qd[j], tick))
            .collect();
        self.world.set_torques(&tau);
        let truth = self.world.truth();
        let phase = self.phase(&truth);
        self.push = self.events.force_at(t, phase, &mut self.push_started);
        self.world.set_pelvis_force(self.push);
        for k in 0..self.events.debris.len().min(MAX_OBSTACLES) {
            let d = self.events.debris[k];
            if self.debris_placed[k] || t < d.at_s {
                continue;
            }
            let [x, y] = match (d.position_m, d.under) {
                (Some(p), _) => p,
                (None, Some(foot)) => {
                    let name = match foot {
                        Foot::Right => "r_sole",
                        Foot::Left => "l_sole",
                    };
                    let p = self
                        .world
                        .body_pose(name)
                        .map_or([0.0; 3], |p| p.translation.vector.into());
                    [p[0] + d.offset_m[0], p[1] + d.offset_m[1]]
                }
                (None, None) => continue,
            };
            self.debris_placed[k] = self.world.place_obstacle(k, x, y);
        }
        self.world.step();
        let mut now = SensorReadout::default();
        self.world.read_sensors(&mut now);
        self.history.push_front(now);
        let s = &self.params.sensors;
        let keep = 1 + s
            .joint_latency_ticks
            .max(s.imu_latency_ticks)
            .max(s.ft_latency_ticks) as usize;
        self.history.truncate(keep);
    }

    fn delayed(&self, ticks: u32) -> &SensorReadout {
        let k = (ticks as usize).min(self.history.len().saturating_sub(1));
        &self.history[k]
    }

    fn route(&self, frame: &Frame) -> usize {
        self.protocol
            .message_index(frame.id())
            .and_then(|i| self.routes[i].first().copied())
            .unwrap_or(0)
    }

    fn emit(&mut self, tick: u64, out: &mut Vec<(usize, Frame)>) {
        let s = self.params.sensors;
        let joints = self.delayed(s.joint_latency_ticks).clone();
        for j in 0..self.drives.len() {
            if self.silenced.drives.contains(&j) {
                continue;
            }
            let q = joints.q[j] + self.noise.gauss(s.joint_position_noise_rad);
            let qd = joints.qd[j] + self.noise.gauss(s.joint_velocity_noise_radps);
            let fb = self.drives[j].feedback(q, qd);
            if let Ok(f) = self.protocol.feedback(j, &fb) {
                out.push((self.route(&f), f));
            }
            if tick % 10 == j as u64 % 10 {
                let st = self.drives[j].status(tick);
                if let Ok(f) = self.protocol.status(j, &st) {
                    out.push((self.route(&f), f));
                }
            }
        }
        let imu = self.delayed(s.imu_latency_ticks).clone();
        self.counter_imu = self.counter_imu.wrapping_add(1);
        if !self.silenced.imu {
            let mut g = imu.gyro;
            let mut a = imu.accel;
            for k in 0..3 {
                g[k] += self.noise.gauss(s.gyro_noise_radps);
                a[k] += self.noise.gauss(s.accel_noise_mps2);
            }
            g[2] += s.gyro_yaw_bias_radps;
            for f in [
                self.protocol.gyro(&g, self.counter_imu),
                self.protocol.accel(&a, self.counter_imu),
            ]
            .into_iter()
            .flatten()
            {
                out.push((self.route(&f), f));
            }
        }
        let ft = self.delayed(s.ft_latency_ticks).clone();
        self.counter_ft = self.counter_ft.wrapping_add(1);
        for side in [RIGHT, LEFT] {
            let mut f = ft.ft_force[side];
            let mut m = ft.ft_torque[side];
            for k in 0..3 {
                f[k] += self.noise.gauss(s.force_noise_n);
                m[k] += self.noise.gauss(s.torque_noise_nm);
            }
            for frame in [
                self.protocol.force(side, &f, self.counter_ft),
                self.protocol.torque(side, &m, self.counter_ft),
            ]
            .into_iter()
            .flatten()
            {
                out.push((self.route(&frame), frame));
            }
        }
    }

    /// Ground truth now, as the `sim/truth` message (header left for the publisher).
    pub fn truth(&self) -> SimTruth {
        let t = self.world.truth();
        let mut msg = SimTruth {
            time: t.time,
            base_position: t.base_position,
            base_orientation: t.base_orientation,
            base_linear_velocity: t.base_linear_velocity,
            base_angular_velocity: t.base_angular_velocity,
            com: t.com,
            com_velocity: t.com_velocity,
            other_contact: t.other_contact,
            push_force: self.push,
            ..SimTruth::default()
        };
        msg.sole_force[..3].copy_from_slice(&t.sole_force[RIGHT]);
        msg.sole_force[3..].copy_from_slice(&t.sole_force[LEFT]);
        for (side, name) in [(RIGHT, "r_sole"), (LEFT, "l_sole")] {
            if let Some(p) = self.world.body_pose(name) {
                msg.sole_position[3 * side..3 * side + 3]
                    .copy_from_slice(p.translation.vector.as_slice());
            }
        }
        for (k, (size, centre)) in self
            .world
            .placed_obstacles()
            .enumerate()
            .take(MAX_OBSTACLES)
        {
            msg.obstacles[k] = [size[0], size[1], size[2], centre[0], centre[1], centre[2]];
            msg.obstacle_count = k as u32 + 1;
        }
        msg
    }

    /// The drives (for tests).
    pub fn drives(&self) -> &[Drive] {
        &self.drives
    }

    /// Frames that failed to decode.
    pub fn codec_errors(&self) -> u64 {
        self.bad_frames
    }
}

/// Largest number of ticks the simulator steps without a sync to catch up with the bus (1 s).
pub const MAX_COAST_TICKS: u64 = 1000;

/// How long into its tick the simulated robot waits for can-io's sync \[ns\]: all of it but a
/// margin, so that a late sync is answered as soon as it arrives.
pub const SYNC_WAIT_NS: u64 = capstep_node::TICK_NS * 19 / 20;

capstep_node::ports! {
    /// The simulated robot's outputs.
    pub struct SimOutputs {
        /// Ground truth, every tick stepped.
        truth: Output<SimTruth>,
        /// The scenario's walk requests, sent as an operator would when their time comes.
        walk: Output<WalkCommand>,
    }
}

/// The simulated robot as a node on its CAN channels.
pub struct SimNode {
    robot: SimRobot,
    channels: Box<dyn CanChannels>,
    wire: Wire,
    faults: Faults,
    silent: Option<usize>,
    /// The walk requests and the ticks they fall due at.
    requests: Vec<(u64, WalkCommand)>,
    next_request: usize,
    syncs: Vec<u64>,
    out: Vec<(usize, Frame)>,
}

impl std::fmt::Debug for SimNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimNode")
            .field("robot", &self.robot)
            .finish_non_exhaustive()
    }
}

impl SimNode {
    /// The robot of `scenario` (its parameters, stance, world events, faults and walk requests)
    /// on `channels`.
    ///
    /// # Errors
    /// [`SimError`] when the world, the posture, the bus description or a fault is unusable.
    pub fn new(
        model: &RobotModel,
        scenario: &SimScenario,
        channels: Box<dyn CanChannels>,
    ) -> Result<Self, SimError> {
        let silent = match &scenario.faults.silent_drive {
            Some(name) => Some(
                model
                    .dof(name)
                    .ok_or_else(|| SimError::UnknownJoint(name.clone()))?,
            ),
            None => None,
        };
        Ok(Self {
            robot: SimRobot::new(
                model,
                scenario.params,
                &scenario.initial,
                scenario.events.clone(),
            )?,
            channels,
            wire: Wire::new(scenario.faults.clone()),
            faults: scenario.faults.clone(),
            silent,
            requests: scenario
                .walk_commands()
                .into_iter()
                .map(|(at_s, m)| ((at_s * 1000.0).round() as u64, m))
                .collect(),
            next_request: 0,
            syncs: Vec::new(),
            out: Vec::new(),
        })
    }

    /// Runs `tick` (answering if it was synced), publishes its truth and the requests due.
    fn run_tick(
        &mut self,
        tick: u64,
        answered: bool,
        out: &mut SimOutputs,
    ) -> Result<(), StepError> {
        let t = self.robot.world().time();
        self.robot.silenced.drives = self
            .silent
            .filter(|_| t >= self.faults.silent_from_s)
            .into_iter()
            .collect();
        self.out.clear();
        if answered {
            self.robot.cycle(tick, &mut self.out);
        } else {
            self.robot.coast(tick);
        }
        for (c, f) in &self.out {
            if let Some(f) = self.wire.pass(*f) {
                self.channels.send(*c, &f)?;
            }
        }
        out.truth.push_for_tick(tick, self.robot.truth());
        while let Some((_, m)) = self
            .requests
            .get(self.next_request)
            .filter(|(at, _)| *at <= tick)
        {
            out.walk.push_for_tick(tick, *m);
            self.next_request += 1;
        }
        Ok(())
    }
}

impl Node for SimNode {
    type Inputs = ();
    type Outputs = SimOutputs;

    fn name(&self) -> &'static str {
        "sim"
    }

    fn ports(&self) -> ((), SimOutputs) {
        (
            (),
            SimOutputs {
                truth: Output::new(&SIM_TRUTH),
                walk: Output::new(&PLAN_WALK),
            },
        )
    }

    fn senses(&self) -> bool {
        true
    }

    fn sense_window_ns(&self) -> u64 {
        SYNC_WAIT_NS
    }

    fn sense(
        &mut self,
        _: &Context<'_>,
        last: bool,
        out: &mut SimOutputs,
    ) -> Result<Sensed, StepError> {
        // Commands stop reaching the drives from `faults.commands_stop_s` (their watchdogs fire)
        // until `faults.commands_resume_s`.
        let t = self.robot.world().time();
        let cut = self.faults.commands_stop_s.is_some_and(|s| t >= s)
            && self.faults.commands_resume_s.is_none_or(|r| t < r);
        while let Some((_, f)) = self.channels.try_recv()? {
            if cut && self.robot.is_command(&f) {
                continue;
            }
            // The sync frame arrives on every channel; a late simulator may find several ticks.
            if let Some(t) = self.robot.handle(&f)
                && !self.syncs.contains(&t)
            {
                self.syncs.push(t);
            }
        }
        if self.syncs.is_empty() {
            return Ok(if last { Sensed::Done } else { Sensed::Waiting });
        }
        self.syncs.sort_unstable();
        // Physics does not wait for the controller: ticks for which can-io sent no sync (it was
        // late and skipped them) are stepped too, on the drives' latched commands, as a real
        // robot's are. Only synced ticks are answered.
        let newest = self.syncs[self.syncs.len() - 1];
        let from = self.robot.last_tick().map_or(self.syncs[0], |t| {
            (t + 1).max(newest.saturating_sub(MAX_COAST_TICKS))
        });
        let mut syncs = std::mem::take(&mut self.syncs);
        for tick in from..=newest {
            self.run_tick(tick, syncs.binary_search(&tick).is_ok(), out)?;
        }
        syncs.clear();
        self.syncs = syncs;
        Ok(Sensed::Done)
    }

    fn wait_device(&mut self, timeout: std::time::Duration) -> Result<(), StepError> {
        Ok(self.channels.wait(timeout)?)
    }

    fn step(&mut self, _: &Context<'_>, _: &(), _: &mut SimOutputs) -> Result<(), StepError> {
        Ok(())
    }
}
