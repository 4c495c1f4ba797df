//! capstep's simulated robot. [`World`] is MuJoCo stepping the robot of `capstep-robot` (its MJCF
//! is written from the URDF) at 1 ms, with ground truth for tests and plots.

mod world;

pub use world::{SensorReadout, Truth, World, WorldError, WorldOptions};
