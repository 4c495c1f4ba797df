//! The can-io node: servo commands to drive frames, and device frames to typed samples, once per
//! 1 kHz cycle. Every frame is checked against the DBC; anything unknown, mis-sized, out of range
//! or missing is counted and never reaches the estimator as valid data.
//!
//! [`CanIo`] is the cycle's codec (frames in and out, no device); [`CanIoNode`] is the node, handed
//! the robot's channels at construction. Its read phase ([`Node::sense`]) sends the tick's sync
//! frame and publishes the devices' answers as soon as all have arrived (at the latest
//! [`ANSWER_WAIT_NS`] into the tick); its step, triggered by the servo's command, sends that
//! command, so that the drives latch it before the next sync: the sensor frames are answered
//! within their tick.

use capstep_can::channels::CanChannels;
use capstep_can::dbc::{CodecError, Dbc, DbcError};
use capstep_can::load::{Layout, LayoutError};
use capstep_can::protocol::{Decoded, DriveCommand, DriveMode, Protocol, ProtocolError, RIGHT};
use capstep_can::{CanError, Frame};
use capstep_msg::topics::{
    CAN_FRAMES, CAN_STATUS, SENSORS_FT, SENSORS_IMU, SENSORS_JOINTS, SERVO_COMMAND,
};
use capstep_msg::{
    CanFrames, CanStatus, FootWrench, Imu, JointState, MAX_FRAMES, MAX_JOINTS, ServoCommand,
};
use capstep_node::{Context, Input, Node, Output, Sensed, StepError, TICK_NS};

/// Why can-io cannot start.
#[derive(Debug, thiserror::Error)]
pub enum CanIoError {
    /// The DBC text is broken.
    #[error(transparent)]
    Dbc(#[from] DbcError),
    /// The DBC does not fit the robot.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// The channel layout is refused.
    #[error(transparent)]
    Layout(#[from] LayoutError),
    /// More joints than a message carries.
    #[error("{0} joints, a joint message carries at most {MAX_JOINTS}")]
    TooManyJoints(usize),
}

/// The samples of one cycle.
#[derive(Debug, Clone, Default)]
pub struct CycleOutput {
    /// Joint feedback (always; joints whose frame is missing are marked not fresh).
    pub joints: JointState,
    /// The IMU, when both its frames arrived.
    pub imu: Option<Imu>,
    /// Both F/T sensors, when all four frames arrived.
    pub ft: Option<FootWrench>,
    /// Counters.
    pub status: CanStatus,
    /// The cycle's raw frames, in samples of at most [`MAX_FRAMES`].
    pub frames: Vec<CanFrames>,
}

/// Direction of a raw frame in [`CanFrames`]: received by can-io.
pub const RECEIVED: u8 = 0;
/// Sent by can-io.
pub const SENT: u8 = 1;

/// A servo command older than this is not forwarded: the drives' watchdogs then take over.
pub const MAX_COMMAND_AGE_TICKS: u64 = 5;

/// How long into its tick can-io waits for the devices' answers to the tick's sync before it
/// publishes what arrived \[ns\].
pub const ANSWER_WAIT_NS: u64 = TICK_NS * 7 / 10;

/// can-io's cycle: the codec between the servo's commands, the frames and the samples.
#[derive(Debug)]
pub struct CanIo {
    protocol: Protocol,
    routes: Vec<Vec<usize>>,
    joints: JointState,
    imu: Imu,
    imu_parts: u8,
    ft: FootWrench,
    ft_parts: u8,
    status: CanStatus,
    counters: Vec<Option<u8>>,
    command_counter: u8,
    log: Vec<(u8, u8, Frame)>,
}

fn gap(last: &mut Option<u8>, now: u8, modulo: u16) -> u64 {
    let g = last.map_or(0, |l| (u16::from(now) + modulo - u16::from(l) - 1) % modulo);
    *last = Some(now);
    u64::from(g)
}

impl CanIo {
    /// can-io for a robot with these joints (URDF names, dof order), on the shipped DBC and
    /// channel layout.
    ///
    /// # Errors
    /// [`CanIoError`] when the bus description does not fit.
    pub fn new(joints: &[&str]) -> Result<Self, CanIoError> {
        if joints.len() > MAX_JOINTS {
            return Err(CanIoError::TooManyJoints(joints.len()));
        }
        let dbc = Dbc::parse(capstep_can::ROBOT_DBC)?;
        let layout = Layout::robot(&dbc)?;
        let n_messages = dbc.messages.len();
        let protocol = Protocol::new(dbc, joints)?;
        let js = JointState {
            count: joints.len() as u32,
            ..JointState::default()
        };
        Ok(Self {
            protocol,
            routes: layout.routes,
            joints: js,
            imu: Imu::default(),
            imu_parts: 0,
            ft: FootWrench::default(),
            ft_parts: 0,
            status: CanStatus::default(),
            counters: vec![None; n_messages],
            command_counter: 0,
            log: Vec::new(),
        })
    }

    /// The protocol.
    pub fn protocol(&self) -> &Protocol {
        &self.protocol
    }

    fn send(&mut self, frame: Frame, out: &mut Vec<(usize, Frame)>) {
        let routes = self
            .protocol
            .message_index(frame.id())
            .map(|i| self.routes[i].clone())
            .unwrap_or_default();
        for c in routes {
            out.push((c, frame));
            self.log.push((c as u8, SENT, frame));
            self.status.frames_sent += 1;
        }
    }

    /// One command frame per drive from the servo's command (none if there is no command: the
    /// drives' watchdogs then take them to their safe mode; the drives latch it until the next
    /// sync). Appends (channel, frame) to `out`.
    pub fn send_command(&mut self, command: Option<&ServoCommand>, out: &mut Vec<(usize, Frame)>) {
        let n = self.protocol.joints();
        // An inactive servo (mode 0: nothing measured yet, as a restarted one at its start)
        // commands nothing: the drives keep what they latched, and their watchdogs damp them.
        let Some(c) = command.filter(|c| c.mode != 0) else {
            return;
        };
        if c.count as usize != n {
            self.status.unsendable += n as u64;
            return;
        }
        self.command_counter = (self.command_counter + 1) & 0xf;
        // Following (1) and holding (2) are both position control; re-enabling (3) switches the
        // power stage off, which clears a tripped watchdog.
        let mode = match c.mode {
            1 | 2 => DriveMode::Position,
            _ => DriveMode::Off,
        };
        for j in 0..n {
            let dc = DriveCommand {
                position: c.position[j],
                velocity: c.velocity[j],
                torque_ff: 0.0,
                mode,
                counter: self.command_counter,
            };
            match self.protocol.command(j, &dc) {
                Ok(f) => self.send(f, out),
                Err(_) => self.status.unsendable += 1,
            }
        }
    }

    /// The sync frame of cycle `tick` on every channel: the devices run the tick and answer.
    pub fn send_sync(&mut self, tick: u64, out: &mut Vec<(usize, Frame)>) {
        let sync = self.protocol.sync(tick);
        self.send(sync, out);
    }

    /// Whether every expected answer of the cycle arrived (each joint, both IMU and all four F/T
    /// frames).
    pub fn cycle_complete(&self) -> bool {
        let n = self.protocol.joints();
        self.joints.fresh[..n].iter().all(|&f| f) && self.imu_parts == 3 && self.ft_parts == 0xf
    }

    /// Counts a servo command sent in the tick it was computed for (`on_time`) or later.
    pub fn count_command(&mut self, on_time: bool) {
        if on_time {
            self.status.commands_on_time += 1;
        } else {
            self.status.commands_late += 1;
        }
    }

    /// A frame received on `channel`.
    pub fn receive(&mut self, channel: usize, frame: &Frame) {
        self.status.frames_received += 1;
        self.log.push((channel as u8, RECEIVED, *frame));
        let decoded = match self.protocol.decode(frame) {
            Ok(d) => d,
            Err(CodecError::UnknownId(_)) => {
                self.status.unknown_id += 1;
                return;
            }
            Err(CodecError::WrongLength { .. }) => {
                self.status.wrong_length += 1;
                return;
            }
            Err(_) => {
                self.status.out_of_range += 1;
                return;
            }
        };
        let index = self.protocol.message_index(frame.id()).unwrap_or(0);
        match decoded {
            Decoded::Feedback { joint, feedback } => {
                self.status.counter_gaps += gap(&mut self.counters[index], feedback.counter, 16);
                let j = &mut self.joints;
                j.position[joint] = feedback.position;
                j.velocity[joint] = feedback.velocity;
                j.effort[joint] = feedback.torque;
                j.drive_state[joint] = feedback.state as u8;
                j.fresh[joint] = true;
            }
            Decoded::Status { joint, status } => {
                self.status.drive_faults[joint] = status.faults;
            }
            Decoded::Gyro { value, counter } => {
                self.status.counter_gaps += gap(&mut self.counters[index], counter, 256);
                self.imu.gyro = value;
                self.imu_parts |= 1;
            }
            Decoded::Accel { value, counter } => {
                self.status.counter_gaps += gap(&mut self.counters[index], counter, 256);
                self.imu.accel = value;
                self.imu_parts |= 2;
            }
            Decoded::Force {
                side,
                value,
                counter,
            } => {
                self.status.counter_gaps += gap(&mut self.counters[index], counter, 256);
                self.put_wrench(side, 0, &value);
            }
            Decoded::Torque {
                side,
                value,
                counter,
            } => {
                self.status.counter_gaps += gap(&mut self.counters[index], counter, 256);
                self.put_wrench(side, 3, &value);
            }
            // Commands and sync from another master on the bus: not for can-io.
            Decoded::Command { .. } | Decoded::Sync { .. } => {}
        }
    }

    /// Stores the force (`at` 0) or torque (`at` 3) of one ankle and marks that frame received.
    fn put_wrench(&mut self, side: usize, at: usize, value: &[f64; 3]) {
        let w = if side == RIGHT {
            &mut self.ft.right
        } else {
            &mut self.ft.left
        };
        w[at..at + 3].copy_from_slice(value);
        self.ft_parts |= (1 + at as u8 / 3) << (2 * side);
    }

    /// Ends the cycle: the samples for the devices' answers received since its start. Headers
    /// are left for the publisher to stamp.
    pub fn finish_cycle(&mut self) -> CycleOutput {
        let n = self.protocol.joints();
        let missing_joints = self.joints.fresh[..n].iter().filter(|f| !**f).count() as u64;
        let missing_imu = u64::from(2 - self.imu_parts.count_ones().min(2));
        let missing_ft = u64::from(4 - self.ft_parts.count_ones().min(4));
        self.status.missing += missing_joints + missing_imu + missing_ft;
        let out = CycleOutput {
            joints: self.joints,
            imu: (self.imu_parts == 3).then_some(self.imu),
            ft: (self.ft_parts == 0xf).then_some(self.ft),
            status: self.status,
            frames: self
                .log
                .chunks(MAX_FRAMES)
                .map(|chunk| {
                    let mut m = CanFrames {
                        count: chunk.len() as u32,
                        ..CanFrames::default()
                    };
                    for (k, (c, d, f)) in chunk.iter().enumerate() {
                        m.channel[k] = *c;
                        m.direction[k] = *d;
                        m.id[k] = f.id();
                        m.len[k] = f.len() as u8;
                        m.data[k][..f.len()].copy_from_slice(f.data());
                    }
                    m
                })
                .collect(),
        };
        self.log.clear();
        self.joints.fresh = [false; MAX_JOINTS];
        self.imu_parts = 0;
        self.ft_parts = 0;
        out
    }
}

capstep_node::ports! {
    /// can-io's inputs.
    pub struct CanIoInputs {
        /// The servo's command (its trigger).
        command: Input<ServoCommand>,
    }
}

capstep_node::ports! {
    /// can-io's outputs: the devices' samples, every frame, the counters.
    pub struct CanIoOutputs {
        /// Joint feedback, every tick.
        joints: Output<JointState>,
        /// The IMU, when both its frames arrived.
        imu: Output<Imu>,
        /// Both F/T sensors, when all four frames arrived.
        ft: Output<FootWrench>,
        /// The cycle's raw frames, both directions.
        frames: Output<CanFrames>,
        /// Counters, every tick.
        status: Output<CanStatus>,
    }
}

/// The can-io node on its channels.
pub struct CanIoNode {
    io: CanIo,
    channels: Box<dyn CanChannels>,
    /// The tick whose sync went out.
    synced: Option<u64>,
    /// The newest command received.
    last_command: Option<ServoCommand>,
    out: Vec<(usize, Frame)>,
}

impl std::fmt::Debug for CanIoNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CanIoNode")
            .field("io", &self.io)
            .field("synced", &self.synced)
            .finish_non_exhaustive()
    }
}

impl CanIoNode {
    /// can-io for a robot with these joints (URDF names, dof order) on `channels` (numbered as
    /// in the shipped layout).
    ///
    /// # Errors
    /// [`CanIoError`] when the bus description does not fit.
    pub fn new(joints: &[&str], channels: Box<dyn CanChannels>) -> Result<Self, CanIoError> {
        Ok(Self {
            io: CanIo::new(joints)?,
            channels,
            synced: None,
            last_command: None,
            out: Vec::new(),
        })
    }

    fn send_out(&mut self) -> Result<(), CanError> {
        for (c, f) in self.out.drain(..) {
            self.channels.send(c, &f)?;
        }
        Ok(())
    }
}

impl Node for CanIoNode {
    type Inputs = CanIoInputs;
    type Outputs = CanIoOutputs;

    fn name(&self) -> &'static str {
        "can-io"
    }

    fn ports(&self) -> (CanIoInputs, CanIoOutputs) {
        (
            CanIoInputs {
                command: Input::new(&SERVO_COMMAND)
                    .max_age(MAX_COMMAND_AGE_TICKS)
                    .latest_only()
                    .trigger(),
            },
            CanIoOutputs {
                joints: Output::new(&SENSORS_JOINTS),
                imu: Output::new(&SENSORS_IMU),
                ft: Output::new(&SENSORS_FT),
                frames: Output::new(&CAN_FRAMES),
                status: Output::new(&CAN_STATUS),
            },
        )
    }

    fn senses(&self) -> bool {
        true
    }

    fn sense_window_ns(&self) -> u64 {
        ANSWER_WAIT_NS
    }

    fn sense(
        &mut self,
        ctx: &Context<'_>,
        last: bool,
        out: &mut CanIoOutputs,
    ) -> Result<Sensed, StepError> {
        if self.synced != Some(ctx.tick) {
            self.synced = Some(ctx.tick);
            self.io.send_sync(ctx.tick, &mut self.out);
            self.send_out()?;
        }
        while let Some((c, f)) = self.channels.try_recv()? {
            self.io.receive(c, &f);
        }
        if !(last || self.io.cycle_complete()) {
            return Ok(Sensed::Waiting);
        }
        let o = self.io.finish_cycle();
        out.joints.push(o.joints);
        if let Some(m) = o.imu {
            out.imu.push(m);
        }
        if let Some(m) = o.ft {
            out.ft.push(m);
        }
        for f in o.frames {
            out.frames.push(f);
        }
        out.status.push(o.status);
        Ok(Sensed::Done)
    }

    fn wait_device(&mut self, timeout: std::time::Duration) -> Result<(), StepError> {
        Ok(self.channels.wait(timeout)?)
    }

    /// Sends the newest fresh command (none: the drives' watchdogs take over); its frames are
    /// logged with the next tick's.
    fn step(
        &mut self,
        ctx: &Context<'_>,
        inputs: &CanIoInputs,
        _: &mut CanIoOutputs,
    ) -> Result<(), StepError> {
        if let Some(c) = inputs.command.latest() {
            self.last_command = Some(*c);
        }
        let fresh = self
            .last_command
            .filter(|c| ctx.tick.saturating_sub(c.header.tick) <= MAX_COMMAND_AGE_TICKS);
        if let Some(c) = &fresh {
            self.io.count_command(c.header.tick >= ctx.tick);
            self.io.send_command(Some(c), &mut self.out);
            self.send_out()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstep_can::protocol::{DriveFeedback, LEFT};

    /// The robot's joints, in dof order.
    fn joint_names() -> Vec<String> {
        let model = capstep_robot::RobotModel::builtin().expect("model");
        model.joints().map(|j| j.name.clone()).collect()
    }

    fn node() -> CanIo {
        let names = joint_names();
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        CanIo::new(&names).expect("can-io")
    }

    /// Every device's frames of one cycle, with counters `k`.
    fn devices(p: &Protocol, k: u8) -> Vec<Frame> {
        let mut f: Vec<Frame> = (0..p.joints())
            .map(|j| {
                p.feedback(
                    j,
                    &DriveFeedback {
                        position: 0.01 * j as f64,
                        velocity: 0.0,
                        torque: 1.0,
                        state: DriveMode::Position,
                        counter: k & 0xf,
                    },
                )
                .expect("fb")
            })
            .collect();
        f.push(p.gyro(&[0.0, 0.0, 0.1], k).expect("gyro"));
        f.push(p.accel(&[0.0, 0.0, 9.81], k).expect("accel"));
        for side in [RIGHT, LEFT] {
            f.push(p.force(side, &[0.0, 0.0, 400.0], k).expect("force"));
            f.push(p.torque(side, &[0.0, 1.0, 0.0], k).expect("torque"));
        }
        f
    }

    #[test]
    fn a_complete_cycle_gives_fresh_samples_and_counts_nothing() {
        let mut node = node();
        let cmd = ServoCommand {
            count: 13,
            mode: 1,
            ..ServoCommand::default()
        };
        let mut out = Vec::new();
        node.send_command(Some(&cmd), &mut out);
        node.send_sync(7, &mut out);
        // 13 commands on their leg's channel (or can2 for the waist) and the sync on all 3.
        assert_eq!(out.len(), 13 + 3);
        for f in devices(&node.protocol, 1) {
            node.receive(0, &f);
        }
        let o = node.finish_cycle();
        assert!(o.joints.fresh[..13].iter().all(|&f| f));
        assert!((o.joints.position[12] - 0.12).abs() < 1e-6);
        assert_eq!(o.ft.expect("ft").left[2], 400.0);
        assert!(o.imu.is_some());
        let s = o.status;
        assert_eq!(
            (
                s.missing,
                s.unknown_id,
                s.wrong_length,
                s.out_of_range,
                s.counter_gaps
            ),
            (0, 0, 0, 0, 0)
        );
        let raw: u32 = o.frames.iter().map(|f| f.count).sum();
        assert_eq!(raw as usize, 16 + 19, "every frame mirrored");
    }

    #[test]
    fn bad_and_missing_frames_are_counted_and_never_fresh() {
        let mut node = node();
        let p = node.protocol.clone();
        let mut frames = devices(&p, 1);
        for f in &frames {
            node.receive(0, f);
        }
        node.finish_cycle();
        frames = devices(&p, 3); // counter jumps by 2: one frame of each device lost
        // The knee's feedback dropped, the IMU gyro mis-sized, an unknown id, the waist
        // feedback corrupted into an undefined state.
        let model = capstep_robot::RobotModel::builtin().expect("model");
        let knee = model.dof("r_knee").expect("knee");
        let waist_dof = model.dof("waist_yaw").expect("waist");
        let hip = model.dof("r_hip_yaw").expect("hip");
        frames.remove(knee);
        let gyro = frames.iter().position(|f| f.id() == 0x50).expect("gyro");
        frames[gyro] = Frame::from_bytes(0x50, &frames[gyro].data()[..5]).expect("short");
        frames.push(Frame::new(0x7aa, 8));
        let waist_id = p.dbc().by_name("JOINT_FB_WAIST_YAW").expect("waist").id;
        let waist = frames
            .iter()
            .position(|f| f.id() == waist_id)
            .expect("waist");
        frames[waist].data_mut()[7] = 0xff;
        for f in &frames {
            node.receive(1, f);
        }
        let o = node.finish_cycle();
        assert!(!o.joints.fresh[knee], "knee not fresh");
        assert!(!o.joints.fresh[waist_dof], "corrupted waist not fresh");
        assert!(o.joints.fresh[hip]);
        assert!(o.imu.is_none(), "incomplete IMU not published");
        assert!(o.ft.is_some());
        let s = o.status;
        assert_eq!(s.unknown_id, 1);
        assert_eq!(s.wrong_length, 1);
        assert_eq!(s.out_of_range, 1);
        // knee + waist + gyro missing in this cycle.
        assert_eq!(s.missing, 3);
        // 11 drives + accel + 4 F/T frames each skipped one counter value.
        assert_eq!(s.counter_gaps, 16);
    }

    #[test]
    fn no_command_no_drive_frames_and_wrong_counts_are_refused() {
        let mut node = node();
        let mut out = Vec::new();
        node.send_command(None, &mut out);
        node.send_sync(1, &mut out);
        assert_eq!(out.len(), 3, "sync only: the drives' watchdogs take over");
        out.clear();
        let cmd = ServoCommand {
            count: 12,
            mode: 1,
            ..ServoCommand::default()
        };
        node.send_command(Some(&cmd), &mut out);
        node.send_sync(2, &mut out);
        assert_eq!(out.len(), 3);
        assert_eq!(node.finish_cycle().status.unsendable, 13);
        let mut far = ServoCommand {
            count: 13,
            mode: 1,
            ..ServoCommand::default()
        };
        far.position[0] = 100.0;
        out.clear();
        node.send_command(Some(&far), &mut out);
        node.send_sync(3, &mut out);
        assert_eq!(out.len(), 12 + 3, "the unsendable command is not sent");
    }
}
