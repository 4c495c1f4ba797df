//! capstep's whole-body IK. [`node::WbikNode`] is the logic (no I/O); [`shell`] runs it at 1 kHz
//! on the bus.

pub mod node;
pub mod shell;

pub use node::{WbikError, WbikNode};
pub use shell::main_from_args;
