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
pub use capstep_config::params;
pub mod pattern;
pub mod plane;
pub mod qp;
pub mod servo;
pub mod stabilizer;
pub mod stats;
pub mod swing;
pub mod timing;
pub mod walk;

pub use capstep_config::{Axis, Side};
