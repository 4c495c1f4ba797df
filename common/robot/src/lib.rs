//! The robot model of capstep: one URDF (`robot.urdf`) is the single source of kinematic and
//! inertial truth. This crate reads it into a [`RobotModel`] and computes forward kinematics,
//! Jacobians, the whole-body centre of mass and the analytic inverse kinematics of each leg, and
//! writes the MJCF model the simulator loads, so the simulated robot is the same robot.
//!
//! Conventions: SI units, world frame z up, x forward, y left. The floating base is the pelvis;
//! its pose is an [`nalgebra::Isometry3`]; joint positions are in the order of
//! [`RobotModel::joints`] (the URDF's order of its revolute joints).

mod ik;
mod mjcf;
mod model;

pub use ik::{LegIk, LegIkError, Side, leg_ik, stand};
pub use mjcf::{MjcfOptions, to_mjcf};
pub use model::{Collision, Joint, Link, ModelError, RobotModel, Shape, Stance};

/// The robot's URDF, compiled in.
pub const URDF: &str = include_str!("../robot.urdf");
