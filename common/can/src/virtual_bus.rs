//! The shared-memory virtual CAN bus: one iceoryx2 channel per CAN channel, on the isolated bus of
//! a launch or test. Every node on it receives what every other node sends, in send order per
//! sender, and never its own frames; a node that does not read for a while loses its oldest
//! frames (counted), as a controller's receive FIFO would.

use crate::{CanBus, CanError, Frame};
use capstep_bus::{Bus, Channel};
use iceoryx2::prelude::ZeroCopySend;
use std::sync::atomic::{AtomicU32, Ordering};

/// Frames one node may have waiting before the oldest is dropped: several milliseconds of a
/// channel's traffic.
pub const RECEIVE_QUEUE: usize = 256;
/// Nodes on one channel at most.
pub const MAX_NODES: usize = 16;

/// A frame on the shared-memory channel, with who sent it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("capstep/VirtualCanFrame/v1")]
pub struct WireFrame {
    /// Sender's endpoint id (process id and a counter).
    pub sender: u64,
    /// Sender's sequence number, +1 per frame: a jump is a dropped frame.
    pub seq: u64,
    /// The frame.
    pub frame: Frame,
}

static ENDPOINTS: AtomicU32 = AtomicU32::new(0);

/// One node on a virtual CAN channel.
#[derive(Debug)]
pub struct VirtualCan {
    channel: Channel<WireFrame>,
    me: u64,
    seq: u64,
    last_seen: Vec<(u64, u64)>,
    /// Frames other nodes sent that this node never received (queue overflow).
    pub dropped: u64,
}

impl VirtualCan {
    /// Joins channel `name` (e.g. `can0`) of `bus`.
    ///
    /// # Errors
    /// [`CanError::Shm`] when the shared-memory service cannot be opened.
    pub fn open(bus: &Bus, name: &str) -> Result<Self, CanError> {
        let channel = bus.channel::<WireFrame>(&format!("can/{name}"), RECEIVE_QUEUE, MAX_NODES)?;
        let me = (u64::from(std::process::id()) << 32)
            | u64::from(ENDPOINTS.fetch_add(1, Ordering::Relaxed));
        Ok(Self {
            channel,
            me,
            seq: 0,
            last_seen: Vec::new(),
            dropped: 0,
        })
    }
}

impl VirtualCan {
    /// Sleeps until a frame was sent on any of `buses` or `timeout` passed (an iceoryx2 wait
    /// set); true if one was. The frame may be this node's own, which `try_recv` then skips.
    ///
    /// # Errors
    /// [`CanError::Shm`] when the wait set fails.
    pub fn wait_any(buses: &[&VirtualCan], timeout: std::time::Duration) -> Result<bool, CanError> {
        let channels: Vec<&Channel<WireFrame>> = buses.iter().map(|b| &b.channel).collect();
        Ok(Channel::wait_any(&channels, timeout)?)
    }
}

impl CanBus for VirtualCan {
    fn send(&mut self, frame: &Frame) -> Result<(), CanError> {
        self.seq += 1;
        self.channel.send(WireFrame {
            sender: self.me,
            seq: self.seq,
            frame: *frame,
        })?;
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, CanError> {
        while let Some(w) = self.channel.receive()? {
            if w.sender == self.me {
                continue;
            }
            match self.last_seen.iter_mut().find(|(s, _)| *s == w.sender) {
                Some((_, last)) => {
                    self.dropped += w.seq.saturating_sub(*last + 1);
                    *last = w.seq;
                }
                None => self.last_seen.push((w.sender, w.seq)),
            }
            return Ok(Some(w.frame));
        }
        Ok(None)
    }

    fn name(&self) -> &str {
        self.channel.name().trim_start_matches("can/")
    }
}
