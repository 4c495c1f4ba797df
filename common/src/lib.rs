//! capstep's pure algorithm code: no I/O, no clock, no globals.
//!
//! The walking-pattern generator of Joe & Oh (2018), "Balance recovery through model predictive
//! control based on capture point dynamics for biped walking robot": capture-point control
//! (eq. 15-20) produces a desired ZMP, and a model predictive controller (eq. 3-14, 21-23) tracks it
//! while moving the next footholds within ZMP and step-length limits.
//!
//! Conventions: SI units; world frame with x forward, y left, z up.

pub mod capture;
pub mod cp_control;
pub mod filter;
pub mod footstep;
pub mod lipm;
pub mod mpc;
pub mod params;
pub mod pattern;
pub mod qp;
pub mod servo;
pub mod stabilizer;
pub mod stats;
pub mod swing;

use serde::{Deserialize, Serialize};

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
