//! capstep's whole-body IK. [`node::WbikNode`] is the logic (no I/O).

pub mod node;

pub use node::{WbikError, WbikNode};
