//! capstep's configuration: the walking controller's parameters ([`params`], parsed from TOML
//! with serde and validated with messages that name the key and the allowed range) and the
//! vocabulary they and a walk request are written in ([`Axis`], [`Side`], [`WalkRequest`]). The crates below the algorithms
//! (messages, bus, CAN) read these, never the algorithm crate.

use serde::{Deserialize, Serialize};

pub mod params;

/// A horizontal axis. The LIPM and the MPC are decoupled per axis (paper section 2.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// Sagittal, forward.
    X,
    /// Lateral, to the left.
    Y,
}

impl Axis {
    /// Both axes, x first.
    pub const BOTH: [Axis; 2] = [Axis::X, Axis::Y];

    /// 0 for x, 1 for y.
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
        }
    }

    /// Lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            Axis::X => "x",
            Axis::Y => "y",
        }
    }
}

/// A foot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// Left foot.
    Left,
    /// Right foot.
    Right,
}

impl Side {
    /// The other foot.
    pub fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }

    /// 0 for the left foot, 1 for the right: the order of every (left, right) pair.
    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }

    /// +1 for the left foot, -1 for the right: the sign of the lateral step this foot takes away
    /// from the other. It is the alpha of eq. 14, written for y pointing left.
    pub fn lateral_sign(self) -> f64 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }

    /// Lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// What the robot is asked to walk.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WalkRequest {
    /// Number of steps. The last one brings the feet side by side.
    pub steps: usize,
    /// Forward distance of each new foothold from the support foot \[m\] (0: walk in place).
    pub step_length_m: f64,
    /// Lateral distance between the feet \[m\].
    pub step_width_m: f64,
    /// The foot that swings first.
    pub first_swing: Side,
    /// Standing time before the first weight shift \[s\].
    pub start_delay_s: f64,
}

/// A velocity command for the walk: held until the next one, and until `drive.command_timeout_s`
/// after it came, then the robot stops with its feet side by side. In the frame of the support
/// foot: x forward, y left, yaw counter-clockwise.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VelocityCommand {
    /// Forward speed [m/s].
    pub vx_mps: f64,
    /// Leftward speed [m/s].
    pub vy_mps: f64,
    /// Turning rate, counter-clockwise [rad/s].
    pub yaw_rate_rps: f64,
}

impl VelocityCommand {
    /// Whether every component is exactly zero: the command to stop.
    pub fn is_stop(&self) -> bool {
        self.vx_mps == 0.0 && self.vy_mps == 0.0 && self.yaw_rate_rps == 0.0
    }
}

/// The frame a footstep list's footholds are written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FootholdFrame {
    /// The world (the plan's frame).
    #[default]
    World,
    /// The foot the robot stands on when the list is taken (the last foot to land): x along
    /// its sole, y to its left.
    Support,
}

/// One foothold of a footstep list.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FootholdRequest {
    /// Sole centre, x \[m\].
    pub x_m: f64,
    /// Sole centre, y \[m\].
    pub y_m: f64,
    /// Heading of the sole, counter-clockwise from x \[rad\].
    pub yaw_rad: f64,
    /// Which foot lands there.
    pub side: Side,
}

/// Largest number of footholds one footstep list may hold (the `plan/walk` message's capacity).
pub const MAX_LIST_FOOTHOLDS: usize = 32;

/// An explicit list of footholds, stepped on in order; the feet alternate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FootstepList {
    /// The frame of the footholds.
    #[serde(default)]
    pub frame: FootholdFrame,
    /// The footholds, at most [`MAX_LIST_FOOTHOLDS`].
    pub footholds: Vec<FootholdRequest>,
}

/// What a walk request asks for: one of the three forms that `plan/walk` carries.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum Walk {
    /// A number of straight steps of one length and width ([`WalkRequest`]).
    Steps(WalkRequest),
    /// A velocity command.
    Velocity(VelocityCommand),
    /// An explicit list of footholds.
    Footsteps(FootstepList),
}

impl From<WalkRequest> for Walk {
    fn from(w: WalkRequest) -> Self {
        Walk::Steps(w)
    }
}
