//! capstep's CAN layer.
//!
//! - [`Frame`]: one CAN frame (11-bit id, up to 8 data bytes; the robot's channels run CAN FD
//!   with bit-rate switching, but every message fits 8 bytes).
//! - [`dbc`]: the robot's bus protocol lives in `robot.dbc`; frames are encoded and decoded from
//!   it, and [`protocol::Protocol`] gives it types (drive commands and feedback, IMU, F/T, sync).
//! - [`load`]: the channels of `buses.toml`, which messages travel on which, and each channel's
//!   load from the DBC's sizes and cycle times; a layout over 80 % is refused.
//! - [`CanBus`]: the bus trait, with [`virtual_bus::VirtualCan`] (shared memory, several nodes on
//!   one bus: the simulator's and can-io's processes, and the tests), [`local_bus::LocalCan`]
//!   (the same within one process) and [`socketcan_bus::SocketCan`] (the robot).

pub mod channels;
pub mod dbc;
pub mod load;
pub mod local_bus;
pub mod protocol;
pub mod socketcan_bus;
pub mod virtual_bus;

use iceoryx2::prelude::ZeroCopySend;

/// The robot's bus protocol, compiled in.
pub const ROBOT_DBC: &str = include_str!("../robot.dbc");
/// The robot's CAN channels, compiled in.
pub const BUSES_TOML: &str = include_str!("../buses.toml");

/// Largest payload of a frame \[bytes\].
pub const MAX_DATA: usize = 8;

/// One CAN frame.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("capstep/CanFrame/v1")]
pub struct Frame {
    id: u32,
    len: u8,
    data: [u8; MAX_DATA],
}

impl Frame {
    /// A frame of `len` zero bytes (`len` is capped at [`MAX_DATA`]; the DBC allows no more).
    pub fn new(id: u32, len: usize) -> Self {
        Self {
            id,
            len: len.min(MAX_DATA) as u8,
            data: [0; MAX_DATA],
        }
    }

    /// A frame with these bytes; `None` if there are more than [`MAX_DATA`].
    pub fn from_bytes(id: u32, bytes: &[u8]) -> Option<Self> {
        if bytes.len() > MAX_DATA {
            return None;
        }
        let mut f = Self::new(id, bytes.len());
        f.data[..bytes.len()].copy_from_slice(bytes);
        Some(f)
    }

    /// Identifier.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// Data length \[bytes\].
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// Whether the frame carries no data.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The data bytes.
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len()]
    }

    /// The data bytes, writable.
    pub fn data_mut(&mut self) -> &mut [u8] {
        let n = self.len();
        &mut self.data[..n]
    }

    /// The data as one little-endian word (byte k in bits 8k..8k+8), zero beyond the length.
    pub fn word(&self) -> u64 {
        u64::from_le_bytes(self.data) & Self::len_mask(self.len())
    }

    /// Sets the data from one little-endian word; the bits beyond the length are dropped.
    pub fn set_word(&mut self, word: u64) {
        self.data = (word & Self::len_mask(self.len())).to_le_bytes();
    }

    fn len_mask(len: usize) -> u64 {
        if len >= MAX_DATA {
            !0
        } else {
            (1u64 << (8 * len)) - 1
        }
    }
}

/// Why a bus operation failed.
#[derive(Debug, thiserror::Error)]
pub enum CanError {
    /// The shared-memory bus failed.
    #[error(transparent)]
    Shm(#[from] capstep_bus::BusError),
    /// The kernel's CAN interface failed (or does not exist).
    #[error("SocketCAN {interface}: {message}")]
    Socket {
        /// Interface name.
        interface: String,
        /// What the kernel said.
        message: String,
    },
}

/// A CAN channel as a node on it sees it: frames it sends reach every other node; it receives the
/// frames of the others, never its own.
pub trait CanBus {
    /// Queues one frame for transmission; never blocks.
    ///
    /// # Errors
    /// [`CanError`] when the bus is gone.
    fn send(&mut self, frame: &Frame) -> Result<(), CanError>;

    /// The next received frame, if one is waiting; never blocks.
    ///
    /// # Errors
    /// [`CanError`] when the bus is gone.
    fn try_recv(&mut self) -> Result<Option<Frame>, CanError>;

    /// Channel name.
    fn name(&self) -> &str;
}
