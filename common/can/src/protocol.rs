//! The robot's bus protocol with types: what `robot.dbc` defines, bound to the robot's joints.
//!
//! Per drive (one per actuated joint): `JOINT_CMD_<J>` (can-io -> drive, 1 kHz), `JOINT_FB_<J>`
//! (drive -> can-io, 1 kHz, sent on `SYNC`) and `DRIVE_STATUS_<J>` (100 Hz). Sensors: `IMU_GYRO`,
//! `IMU_ACCEL`, `FT_R_FORCE`, `FT_R_TORQUE`, `FT_L_FORCE`, `FT_L_TORQUE` (1 kHz). `SYNC` (can-io,
//! 1 kHz) starts each cycle.

use crate::Frame;
use crate::dbc::{CodecError, Dbc, Message};

/// What a drive does with its set-point (`MODE` / `STATE`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveMode {
    /// Damped: no stiffness, velocity damping only (the safe mode).
    Damped = 0,
    /// Position control (PD on position and velocity, plus torque feed-forward).
    Position = 1,
    /// Torque control (the feed-forward alone).
    Torque = 2,
    /// Power stage off.
    Off = 3,
    /// Faulted (feedback only): the drive stays damped until re-enabled.
    Fault = 4,
}

impl DriveMode {
    /// From the raw `MODE`/`STATE` value.
    pub fn from_raw(v: f64) -> Option<Self> {
        Some(match v as u8 {
            0 => Self::Damped,
            1 => Self::Position,
            2 => Self::Torque,
            3 => Self::Off,
            4 => Self::Fault,
            _ => return None,
        })
    }
}

/// Set-point of one drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveCommand {
    /// Position \[rad\].
    pub position: f64,
    /// Velocity [rad/s].
    pub velocity: f64,
    /// Torque feed-forward [N m].
    pub torque_ff: f64,
    /// Mode (not [`DriveMode::Fault`]).
    pub mode: DriveMode,
    /// Rolling 4-bit counter, +1 per command: lets the drive see a stuck sender.
    pub counter: u8,
}

/// Feedback of one drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveFeedback {
    /// Encoder position \[rad\].
    pub position: f64,
    /// Velocity [rad/s].
    pub velocity: f64,
    /// Torque [N m].
    pub torque: f64,
    /// What the drive is doing.
    pub state: DriveMode,
    /// Rolling 4-bit counter, +1 per frame: a jump is a lost frame.
    pub counter: u8,
}

/// Health of one drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveStatus {
    /// Fault bits ([`FAULT_WATCHDOG`], ...).
    pub faults: u8,
    /// Temperature \[degC\].
    pub temperature: f64,
    /// Bus voltage \[V\].
    pub bus_voltage: f64,
    /// Time since the last command \[ms\].
    pub command_age_ms: f64,
}

/// Fault bit: no command within the watchdog time; the drive went to [`DriveMode::Damped`].
pub const FAULT_WATCHDOG: u8 = 1;
/// Fault bit: the torque limit was reached.
pub const FAULT_TORQUE_LIMIT: u8 = 2;
/// Fault bit: the position left the joint's limits.
pub const FAULT_POSITION_LIMIT: u8 = 4;

/// Which ankle.
pub const RIGHT: usize = 0;
/// Which ankle.
pub const LEFT: usize = 1;

/// A decoded frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decoded {
    /// Start of cycle `tick`.
    Sync {
        /// Bus tick (low 32 bits).
        tick: u32,
    },
    /// A drive's set-point.
    Command {
        /// Joint (dof) index.
        joint: usize,
        /// The set-point.
        command: DriveCommand,
    },
    /// A drive's feedback.
    Feedback {
        /// Joint (dof) index.
        joint: usize,
        /// The feedback.
        feedback: DriveFeedback,
    },
    /// A drive's health.
    Status {
        /// Joint (dof) index.
        joint: usize,
        /// The health.
        status: DriveStatus,
    },
    /// IMU angular velocity [rad/s].
    Gyro {
        /// x, y, z.
        value: [f64; 3],
        /// Rolling 8-bit counter.
        counter: u8,
    },
    /// IMU specific force [m/s^2].
    Accel {
        /// x, y, z.
        value: [f64; 3],
        /// Rolling 8-bit counter.
        counter: u8,
    },
    /// Ankle force \[N\].
    Force {
        /// [`RIGHT`] or [`LEFT`].
        side: usize,
        /// x, y, z.
        value: [f64; 3],
        /// Rolling 8-bit counter.
        counter: u8,
    },
    /// Ankle torque [N m].
    Torque {
        /// [`RIGHT`] or [`LEFT`].
        side: usize,
        /// x, y, z.
        value: [f64; 3],
        /// Rolling 8-bit counter.
        counter: u8,
    },
}

/// Why the DBC does not fit the robot.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("robot.dbc: {0}")]
pub struct ProtocolError(pub String);

/// The physical range of each sensor signal (x, y, z; low, high) as the DBC declares it: what a
/// sensor sample can hold, so what a consumer of samples from shared memory may take.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorRanges {
    /// Angular velocity [rad/s].
    pub gyro: [[f64; 2]; 3],
    /// Specific force [m/s^2].
    pub accel: [[f64; 2]; 3],
    /// Ankle force, [`RIGHT`] and [`LEFT`] \[N\].
    pub force: [[[f64; 2]; 3]; 2],
    /// Ankle torque, [`RIGHT`] and [`LEFT`] [N m].
    pub torque: [[[f64; 2]; 3]; 2],
}

impl SensorRanges {
    /// The ranges of the sensor messages of `dbc` (`IMU_GYRO`, `IMU_ACCEL`, `FT_{R,L}_FORCE`,
    /// `FT_{R,L}_TORQUE`; signals `X`, `Y`, `Z`).
    ///
    /// # Errors
    /// [`ProtocolError`] naming the message or signal missing.
    pub fn of(dbc: &Dbc<'_>) -> Result<Self, ProtocolError> {
        let ranges = |name: &str| -> Result<[[f64; 2]; 3], ProtocolError> {
            let m = dbc
                .messages
                .iter()
                .find(|m| m.name == name)
                .ok_or_else(|| ProtocolError(format!("no message {name}")))?;
            let mut r = [[0.0; 2]; 3];
            for (axis, s) in ["X", "Y", "Z"].iter().enumerate() {
                let sig = m
                    .signals
                    .iter()
                    .find(|g| g.name == *s)
                    .ok_or_else(|| ProtocolError(format!("{name}: no signal {s}")))?;
                r[axis] = [sig.min, sig.max];
            }
            Ok(r)
        };
        let mut force = [[[0.0; 2]; 3]; 2];
        let mut torque = [[[0.0; 2]; 3]; 2];
        for (side, s) in [(RIGHT, "R"), (LEFT, "L")] {
            force[side] = ranges(&format!("FT_{s}_FORCE"))?;
            torque[side] = ranges(&format!("FT_{s}_TORQUE"))?;
        }
        Ok(Self {
            gyro: ranges("IMU_GYRO")?,
            accel: ranges("IMU_ACCEL")?,
            force,
            torque,
        })
    }

    /// The ranges of the robot's bus description ([`crate::ROBOT_DBC`]).
    ///
    /// # Errors
    /// [`ProtocolError`]: the description does not parse or lacks a sensor signal.
    pub fn robot() -> Result<Self, ProtocolError> {
        let dbc = Dbc::parse(crate::ROBOT_DBC).map_err(|e| ProtocolError(e.to_string()))?;
        Self::of(&dbc)
    }

    /// Whether every component of `v` lies in its range (a NaN does not).
    pub fn holds(ranges: &[[f64; 2]; 3], v: &[f64; 3]) -> bool {
        v.iter()
            .zip(ranges)
            .all(|(x, [lo, hi])| (*lo..=*hi).contains(x))
    }
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    Sync,
    Command(usize),
    Feedback(usize),
    Status(usize),
    Gyro,
    Accel,
    Force(usize),
    Torque(usize),
}

/// The protocol bound to a robot's joints.
#[derive(Debug, Clone)]
pub struct Protocol {
    dbc: Dbc<'static>,
    /// By 11-bit id: the message's index in the DBC and what it is.
    by_id: Vec<Option<(usize, Kind)>>,
    command: Vec<usize>,
    feedback: Vec<usize>,
    status: Vec<usize>,
    sync: usize,
    gyro: usize,
    accel: usize,
    force: [usize; 2],
    torque: [usize; 2],
}

const LAYOUTS: [(&str, &[&str]); 7] = [
    ("SYNC", &["TICK"]),
    (
        "JOINT_CMD_",
        &["POSITION", "VELOCITY", "TORQUE_FF", "MODE", "COUNTER"],
    ),
    (
        "JOINT_FB_",
        &["POSITION", "VELOCITY", "TORQUE", "STATE", "COUNTER"],
    ),
    (
        "DRIVE_STATUS_",
        &["FAULTS", "TEMPERATURE", "BUS_VOLTAGE", "COMMAND_AGE"],
    ),
    ("IMU_", &["X", "Y", "Z", "COUNTER"]),
    ("FT_", &["X", "Y", "Z", "COUNTER"]),
    ("", &[]),
];

impl Protocol {
    /// Binds the DBC to the joints `joints` (URDF names, dof order): each needs its three drive
    /// messages, named after it in upper case.
    ///
    /// # Errors
    /// [`ProtocolError`] naming the missing message or the signal that is not where expected.
    pub fn new(dbc: Dbc<'static>, joints: &[&str]) -> Result<Self, ProtocolError> {
        let find = |name: &str| -> Result<usize, ProtocolError> {
            let i = dbc
                .messages
                .iter()
                .position(|m| m.name == name)
                .ok_or_else(|| ProtocolError(format!("no message {name}")))?;
            let m = &dbc.messages[i];
            let (_, signals) = LAYOUTS
                .iter()
                .find(|(prefix, _)| name.starts_with(prefix))
                .ok_or_else(|| ProtocolError(format!("{name}: unknown kind")))?;
            let names: Vec<&str> = m.signals.iter().map(|s| s.name).collect();
            if names != *signals {
                return Err(ProtocolError(format!(
                    "{name}: signals {names:?}, expected {signals:?}"
                )));
            }
            Ok(i)
        };
        let mut by_id = vec![None; 0x800];
        let mut put = |i: usize, kind: Kind| by_id[dbc.messages[i].id as usize] = Some((i, kind));
        let sync = find("SYNC")?;
        put(sync, Kind::Sync);
        let mut command = Vec::new();
        let mut feedback = Vec::new();
        let mut status = Vec::new();
        for (j, name) in joints.iter().enumerate() {
            let up = name.to_uppercase();
            command.push(find(&format!("JOINT_CMD_{up}"))?);
            feedback.push(find(&format!("JOINT_FB_{up}"))?);
            status.push(find(&format!("DRIVE_STATUS_{up}"))?);
            put(command[j], Kind::Command(j));
            put(feedback[j], Kind::Feedback(j));
            put(status[j], Kind::Status(j));
        }
        let gyro = find("IMU_GYRO")?;
        let accel = find("IMU_ACCEL")?;
        put(gyro, Kind::Gyro);
        put(accel, Kind::Accel);
        let force = [find("FT_R_FORCE")?, find("FT_L_FORCE")?];
        let torque = [find("FT_R_TORQUE")?, find("FT_L_TORQUE")?];
        for side in [RIGHT, LEFT] {
            put(force[side], Kind::Force(side));
            put(torque[side], Kind::Torque(side));
        }
        Ok(Self {
            dbc,
            by_id,
            command,
            feedback,
            status,
            sync,
            gyro,
            accel,
            force,
            torque,
        })
    }

    /// The DBC.
    pub fn dbc(&self) -> &Dbc<'static> {
        &self.dbc
    }

    /// Number of drives.
    pub fn joints(&self) -> usize {
        self.command.len()
    }

    /// Index in the DBC of the message with this id.
    pub fn message_index(&self, id: u32) -> Option<usize> {
        self.by_id
            .get(id as usize)
            .copied()
            .flatten()
            .map(|(i, _)| i)
    }

    fn msg(&self, i: usize) -> &Message<'static> {
        &self.dbc.messages[i]
    }

    /// The sync frame of `tick`.
    pub fn sync(&self, tick: u64) -> Frame {
        // The 32-bit field wraps after 49 days of 1 kHz ticks; the low bits are what matters.
        let value = f64::from(tick as u32);
        self.msg(self.sync)
            .encode(&[value])
            .unwrap_or_else(|_| Frame::new(self.msg(self.sync).id, self.msg(self.sync).size))
    }

    /// A drive's command frame.
    ///
    /// # Errors
    /// [`CodecError::OutOfRange`] for a value the frame cannot carry.
    pub fn command(&self, joint: usize, c: &DriveCommand) -> Result<Frame, CodecError> {
        self.msg(self.command[joint]).encode(&[
            c.position,
            c.velocity,
            c.torque_ff,
            f64::from(c.mode as u8),
            f64::from(c.counter & 0xf),
        ])
    }

    /// A drive's feedback frame; values beyond the frame's range saturate, as the device's do.
    ///
    /// # Errors
    /// [`CodecError::OutOfRange`] for a non-finite value.
    pub fn feedback(&self, joint: usize, f: &DriveFeedback) -> Result<Frame, CodecError> {
        self.msg(self.feedback[joint]).encode_saturating(&[
            f.position,
            f.velocity,
            f.torque,
            f64::from(f.state as u8),
            f64::from(f.counter & 0xf),
        ])
    }

    /// A drive's status frame (saturating).
    ///
    /// # Errors
    /// [`CodecError::OutOfRange`] for a non-finite value.
    pub fn status(&self, joint: usize, s: &DriveStatus) -> Result<Frame, CodecError> {
        self.msg(self.status[joint]).encode_saturating(&[
            f64::from(s.faults),
            s.temperature,
            s.bus_voltage,
            s.command_age_ms.min(65535.0),
        ])
    }

    fn vector(&self, i: usize, v: &[f64; 3], counter: u8) -> Result<Frame, CodecError> {
        self.msg(i)
            .encode_saturating(&[v[0], v[1], v[2], f64::from(counter)])
    }

    /// The IMU's gyro frame.
    ///
    /// # Errors
    /// [`CodecError::OutOfRange`] for a non-finite value (values beyond the range saturate).
    pub fn gyro(&self, v: &[f64; 3], counter: u8) -> Result<Frame, CodecError> {
        self.vector(self.gyro, v, counter)
    }

    /// The IMU's accelerometer frame.
    ///
    /// # Errors
    /// [`CodecError::OutOfRange`] for an acceleration beyond the sensor's range.
    pub fn accel(&self, v: &[f64; 3], counter: u8) -> Result<Frame, CodecError> {
        self.vector(self.accel, v, counter)
    }

    /// An ankle's force frame.
    ///
    /// # Errors
    /// [`CodecError::OutOfRange`] for a non-finite value (values beyond the range saturate).
    pub fn force(&self, side: usize, v: &[f64; 3], counter: u8) -> Result<Frame, CodecError> {
        self.vector(self.force[side], v, counter)
    }

    /// An ankle's torque frame.
    ///
    /// # Errors
    /// [`CodecError::OutOfRange`] for a non-finite value (values beyond the range saturate).
    pub fn torque(&self, side: usize, v: &[f64; 3], counter: u8) -> Result<Frame, CodecError> {
        self.vector(self.torque[side], v, counter)
    }

    /// Decodes any frame of the protocol.
    ///
    /// # Errors
    /// [`CodecError::UnknownId`], [`CodecError::WrongLength`] or [`CodecError::OutOfRange`]
    /// (including a mode or state value the protocol does not define).
    pub fn decode(&self, frame: &Frame) -> Result<Decoded, CodecError> {
        let (i, kind) = self
            .by_id
            .get(frame.id() as usize)
            .copied()
            .flatten()
            .ok_or(CodecError::UnknownId(frame.id()))?;
        let m = self.msg(i);
        let mut v = [0.0; 5];
        m.decode_into(frame, &mut v[..m.signals.len()])?;
        let mode = |x: f64, signal: &'static str, max: f64| {
            DriveMode::from_raw(x)
                .filter(|_| x <= max)
                .ok_or(CodecError::OutOfRange {
                    message: m.name,
                    signal,
                    value: x,
                    min: 0.0,
                    max,
                })
        };
        Ok(match kind {
            Kind::Sync => Decoded::Sync { tick: v[0] as u32 },
            Kind::Command(joint) => Decoded::Command {
                joint,
                command: DriveCommand {
                    position: v[0],
                    velocity: v[1],
                    torque_ff: v[2],
                    mode: mode(v[3], "MODE", 3.0)?,
                    counter: v[4] as u8,
                },
            },
            Kind::Feedback(joint) => Decoded::Feedback {
                joint,
                feedback: DriveFeedback {
                    position: v[0],
                    velocity: v[1],
                    torque: v[2],
                    state: mode(v[3], "STATE", 4.0)?,
                    counter: v[4] as u8,
                },
            },
            Kind::Status(joint) => Decoded::Status {
                joint,
                status: DriveStatus {
                    faults: v[0] as u8,
                    temperature: v[1],
                    bus_voltage: v[2],
                    command_age_ms: v[3],
                },
            },
            Kind::Gyro => Decoded::Gyro {
                value: [v[0], v[1], v[2]],
                counter: v[3] as u8,
            },
            Kind::Accel => Decoded::Accel {
                value: [v[0], v[1], v[2]],
                counter: v[3] as u8,
            },
            Kind::Force(side) => Decoded::Force {
                side,
                value: [v[0], v[1], v[2]],
                counter: v[3] as u8,
            },
            Kind::Torque(side) => Decoded::Torque {
                side,
                value: [v[0], v[1], v[2]],
                counter: v[3] as u8,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const JOINTS: [&str; 13] = [
        "r_hip_yaw",
        "r_hip_roll",
        "r_hip_pitch",
        "r_knee",
        "r_ankle_pitch",
        "r_ankle_roll",
        "l_hip_yaw",
        "l_hip_roll",
        "l_hip_pitch",
        "l_knee",
        "l_ankle_pitch",
        "l_ankle_roll",
        "waist_yaw",
    ];

    fn protocol() -> Protocol {
        Protocol::new(Dbc::parse(crate::ROBOT_DBC).expect("dbc"), &JOINTS).expect("protocol")
    }

    #[test]
    fn every_kind_round_trips() {
        let p = protocol();
        let c = DriveCommand {
            position: -0.412_345,
            velocity: 1.25,
            torque_ff: -12.5,
            mode: DriveMode::Position,
            counter: 9,
        };
        let f = p.command(3, &c).expect("encode");
        let Decoded::Command {
            joint: 3,
            command: back,
        } = p.decode(&f).expect("decode")
        else {
            panic!("not joint 3's command")
        };
        // Within half a step of the position's resolution.
        assert!((back.position - c.position).abs() <= 0.5e-6);
        assert_eq!((back.velocity, back.torque_ff), (c.velocity, c.torque_ff));
        assert_eq!((back.mode, back.counter), (c.mode, c.counter));
        let fb = DriveFeedback {
            position: 1.0,
            velocity: -2.0,
            torque: 100.0,
            state: DriveMode::Damped,
            counter: 15,
        };
        let f = p.feedback(12, &fb).expect("encode");
        assert_eq!(
            p.decode(&f).expect("decode"),
            Decoded::Feedback {
                joint: 12,
                feedback: fb
            }
        );
        let f = p.force(LEFT, &[1.5, -2.5, 800.0], 200).expect("encode");
        assert_eq!(
            p.decode(&f).expect("decode"),
            Decoded::Force {
                side: LEFT,
                value: [1.5, -2.5, 800.0],
                counter: 200
            }
        );
        assert_eq!(
            p.decode(&p.sync(70_000)).expect("sync"),
            Decoded::Sync { tick: 70_000 }
        );
    }

    #[test]
    fn bad_frames_are_errors_not_values() {
        let p = protocol();
        assert_eq!(
            p.decode(&Frame::new(0x7ff, 8)),
            Err(CodecError::UnknownId(0x7ff))
        );
        let good = p.gyro(&[0.1, 0.2, 0.3], 1).expect("gyro");
        let short = Frame::from_bytes(good.id(), &good.data()[..6]).expect("short");
        assert!(matches!(
            p.decode(&short),
            Err(CodecError::WrongLength { .. })
        ));
        // A state value the protocol does not define (15).
        let mut bad = p
            .feedback(
                0,
                &DriveFeedback {
                    position: 0.0,
                    velocity: 0.0,
                    torque: 0.0,
                    state: DriveMode::Position,
                    counter: 0,
                },
            )
            .expect("fb");
        bad.data_mut()[7] |= 0x0f;
        assert!(matches!(
            p.decode(&bad),
            Err(CodecError::OutOfRange {
                signal: "STATE",
                ..
            })
        ));
        // A sensor saturates; a non-finite reading is refused.
        let sat = p.gyro(&[40.0, 0.0, 0.0], 0).expect("saturates");
        let Decoded::Gyro { value, .. } = p.decode(&sat).expect("decode") else {
            panic!("gyro")
        };
        assert!((value[0] - 32.767).abs() < 1e-9);
        assert!(p.gyro(&[f64::NAN, 0.0, 0.0], 0).is_err());
        assert!(Protocol::new(Dbc::parse(crate::ROBOT_DBC).expect("dbc"), &["r_elbow"]).is_err());
    }
}
