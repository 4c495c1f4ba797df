//! capstep's servo: [`node::ServoNode`] is the logic (no I/O: follows the joint targets while a
//! plan is valid, holds safely otherwise, within the joints' limits); [`shell`] runs it as a
//! process at 1 kHz.

pub mod node;
pub mod shell;

pub use node::*;
pub use shell::{main_from_args, run};
