//! capstep's pattern generator: [`node::PatternGenNode`] is the logic (no I/O, capture-point
//! control and the footstep-adjusting MPC at 200 Hz); [`shell`] runs it as a process.

pub mod node;
pub mod shell;

pub use capstep_msg::{walk_message, walk_request};
pub use node::*;
pub use shell::{Options, RunError, main_from_args, run};
