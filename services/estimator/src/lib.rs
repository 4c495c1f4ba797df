//! capstep's state estimator (paper section 3.6). [`node::EstimatorNode`] is the logic (no I/O);
//! [`shell`] runs it at 1 kHz on the bus.

pub mod node;
pub mod shell;

pub use node::{EstimatorError, EstimatorNode, EstimatorParams, orientation};
pub use shell::main_from_args;
