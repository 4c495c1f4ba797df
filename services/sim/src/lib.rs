//! capstep's simulated robot: MuJoCo stepping the robot of `capstep-robot` (its MJCF is written
//! from the URDF) at 1 ms, with drives and sensors that speak the robot's CAN protocol.
//!
//! - [`World`]: the physics, sensors and ground truth.
//! - [`drive::Drive`]: a joint drive (PD position loop, torque mode, watchdog, safe mode).
//! - [`node::SimRobot`]: the robot on its bus (frames in, frames out); [`node::SimNode`]: the node.
//! - [`scenario`]: initial state, pushes, debris; [`params`]: the documented defaults.
//! - [`script::Script`]: open-loop joint targets (stand, step in place).
//! - [`shell`]: the `sim` and `script` processes.

pub mod drive;
pub mod node;
pub mod params;
pub mod scenario;
pub mod script;
pub mod shell;
mod world;

pub use world::{Obstacle, SensorReadout, Truth, World, WorldError, WorldOptions};
