//! The robot's CAN channels as one device: what a node at the CAN bus (can-io, the simulated
//! robot) is handed at construction. Frames are sent on a channel and received from all of them;
//! the drivers wait on the device between a node's reads.

use std::time::Duration;

use crate::local_bus::LocalCan;
use crate::socketcan_bus::SocketCan;
use crate::virtual_bus::VirtualCan;
use crate::{CanBus, CanError, Frame};

/// The channels of `buses.toml`, numbered as in the layout.
pub trait CanChannels {
    /// Queues `frame` on channel `channel` (a channel the device does not have: dropped).
    ///
    /// # Errors
    /// [`CanError`] when the channel is gone.
    fn send(&mut self, channel: usize, frame: &Frame) -> Result<(), CanError>;

    /// The next received frame and its channel: the lowest-numbered channel's first, so that one
    /// read takes each channel's frames in their order.
    ///
    /// # Errors
    /// [`CanError`] when a channel is gone.
    fn try_recv(&mut self) -> Result<Option<(usize, Frame)>, CanError>;

    /// Sleeps until a frame may have arrived, at most `timeout`.
    ///
    /// # Errors
    /// [`CanError`] when the wait fails.
    fn wait(&mut self, timeout: Duration) -> Result<(), CanError>;
}

/// How a node waits on a set of channels of one kind.
pub trait WaitAny: Sized {
    /// Sleeps until a frame may have arrived on one of `channels`, at most `timeout`.
    ///
    /// # Errors
    /// [`CanError`] when the wait fails.
    fn wait_any(channels: &mut [Self], timeout: Duration) -> Result<(), CanError>;
}

/// The launch's shared-memory channels (the simulator and can-io as processes): an iceoryx2 wait
/// set over them.
impl WaitAny for VirtualCan {
    fn wait_any(channels: &mut [Self], timeout: Duration) -> Result<(), CanError> {
        let refs: Vec<&VirtualCan> = channels.iter().collect();
        VirtualCan::wait_any(&refs, timeout).map(|_| ())
    }
}

/// The in-process channels of one process: a lockstep driver never waits.
impl WaitAny for LocalCan {
    fn wait_any(_: &mut [Self], _: Duration) -> Result<(), CanError> {
        Ok(())
    }
}

/// The kernel's interfaces (the robot): polled, as a frame takes a few tens of microseconds on
/// the wire.
impl WaitAny for SocketCan {
    fn wait_any(_: &mut [Self], timeout: Duration) -> Result<(), CanError> {
        std::thread::sleep(timeout.min(Duration::from_micros(20)));
        Ok(())
    }
}

impl<B: CanBus + WaitAny> CanChannels for Vec<B> {
    fn send(&mut self, channel: usize, frame: &Frame) -> Result<(), CanError> {
        match self.get_mut(channel) {
            Some(ch) => ch.send(frame),
            None => Ok(()),
        }
    }

    fn try_recv(&mut self) -> Result<Option<(usize, Frame)>, CanError> {
        for (c, ch) in self.iter_mut().enumerate() {
            if let Some(f) = ch.try_recv()? {
                return Ok(Some((c, f)));
            }
        }
        Ok(None)
    }

    fn wait(&mut self, timeout: Duration) -> Result<(), CanError> {
        B::wait_any(self, timeout)
    }
}
