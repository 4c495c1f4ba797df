//! The recorder: every topic of the table mirrored to an MCAP log ([`node`]), as a process on
//! the bus ([`shell`]) or in lockstep.

pub mod node;
pub mod shell;

pub use node::{RecorderNode, TopicReport};
pub use shell::{PROFILE_FILE_ENV, main_from_args};
