//! The viz node: what the recorder writes, served live over the Foxglove WebSocket protocol
//! ([`node`], the algorithm, behind a [`node::VizSink`]; [`shell`], the process with the `foxglove`
//! crate's server as the sink).

pub mod cmd_vel;
pub mod node;
pub mod shell;

pub use node::{VizNode, VizOptions, VizReport, VizSink};
pub use shell::main_from_args;
