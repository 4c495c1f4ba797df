//! capstep's can-io service: the bridge between the robot's CAN channels and the bus topics.
//! [`node::CanIoNode`] is the node (its channels handed to it); [`shell`] runs it at 1 kHz.

pub mod node;
pub mod shell;

pub use node::{ANSWER_WAIT_NS, CanIo, CanIoError, CanIoNode, CycleOutput, MAX_COMMAND_AGE_TICKS};
pub use shell::{Backend, main_from_args, run};
