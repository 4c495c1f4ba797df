//! capstep's can-io service: the bridge between the robot's CAN channels and the bus topics.
//! [`node::CanIoNode`] is the logic (no I/O); the process shell runs it at 1 kHz on its buses.

pub mod node;

pub use node::{CanIoError, CanIoNode, CycleOutput};
