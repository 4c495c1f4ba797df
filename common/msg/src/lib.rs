//! capstep's messages and topics: the fixed-size sample types that cross process boundaries over
//! iceoryx2, the one topic table every process, the recorder and the tests read, and the ROS 2
//! schemas and CDR encoding with which every topic is mirrored to MCAP (`cdr` + `ros2msg`, so the
//! files open in Foxglove).

pub mod cdr;
pub mod topics;
pub mod types;

pub use cdr::{CdrError, CdrField, CdrReader, CdrWriter, Ros2Message};
pub use types::*;
