//! capstep's state estimator (paper section 3.6). [`node::EstimatorNode`] is the logic (no I/O).

pub mod node;

pub use node::{EstimatorNode, EstimatorParams, orientation};
