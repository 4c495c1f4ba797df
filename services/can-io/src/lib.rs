//! capstep's can-io service: the bridge between the robot's CAN channels and the bus topics.
//! [`node::CanIoNode`] is the logic (no I/O); [`shell`] runs it at 1 kHz on its buses.

pub mod node;
pub mod shell;

pub use node::{CanIoError, CanIoNode, CycleOutput};
pub use shell::{Backend, main_from_args, run};
