//! The robot's backend: a Linux SocketCAN interface in CAN FD mode (frames sent with bit-rate
//! switching). Bit rates are the interface's (set with `ip link`), not this process's.

use crate::{CanBus, CanError, Frame};
use socketcan::id::FdFlags;
use socketcan::{CanAnyFrame, CanFdFrame, CanFdSocket, EmbeddedFrame, Id, Socket, StandardId};

/// One SocketCAN interface.
pub struct SocketCan {
    socket: CanFdSocket,
    name: String,
    /// Frames received that are not data frames of the protocol (remote, error, extended id).
    pub ignored: u64,
}

impl std::fmt::Debug for SocketCan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCan")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl SocketCan {
    /// Opens interface `name` (e.g. `can0`) non-blocking.
    ///
    /// # Errors
    /// [`CanError::Socket`] when the kernel has no such interface or no CAN support.
    pub fn open(name: &str) -> Result<Self, CanError> {
        let err = |e: std::io::Error| CanError::Socket {
            interface: name.to_string(),
            message: e.to_string(),
        };
        let socket = CanFdSocket::open(name).map_err(err)?;
        socket.set_nonblocking(true).map_err(err)?;
        Ok(Self {
            socket,
            name: name.to_string(),
            ignored: 0,
        })
    }

    fn err(&self, message: String) -> CanError {
        CanError::Socket {
            interface: self.name.clone(),
            message,
        }
    }
}

impl CanBus for SocketCan {
    fn send(&mut self, frame: &Frame) -> Result<(), CanError> {
        let id = StandardId::new(frame.id() as u16)
            .filter(|_| frame.id() <= 0x7ff)
            .ok_or_else(|| self.err(format!("id 0x{:x} is not an 11-bit id", frame.id())))?;
        let fd = CanFdFrame::with_flags(id, frame.data(), FdFlags::BRS)
            .ok_or_else(|| self.err(format!("{} bytes do not form a CAN FD frame", frame.len())))?;
        match self.socket.write_frame(&fd) {
            Ok(()) => Ok(()),
            Err(e) => Err(self.err(e.to_string())),
        }
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, CanError> {
        loop {
            let any = match self.socket.read_frame() {
                Ok(f) => f,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) => return Err(self.err(e.to_string())),
            };
            let (id, data) = match &any {
                CanAnyFrame::Normal(f) => (f.id(), f.data()),
                CanAnyFrame::Fd(f) => (f.id(), f.data()),
                _ => {
                    self.ignored += 1;
                    continue;
                }
            };
            let Id::Standard(sid) = id else {
                self.ignored += 1;
                continue;
            };
            match Frame::from_bytes(u32::from(sid.as_raw()), data) {
                Some(frame) => return Ok(Some(frame)),
                None => self.ignored += 1,
            }
        }
    }

    fn name(&self) -> &str {
        &self.name
    }
}
