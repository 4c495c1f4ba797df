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
    /// Forward distance of each new foothold from the support foot [m] (0: walk in place).
    pub step_length_m: f64,
    /// Lateral distance between the feet [m].
    pub step_width_m: f64,
    /// The foot that swings first.
    pub first_swing: Side,
    /// Standing time before the first weight shift [s].
    pub start_delay_s: f64,
}
