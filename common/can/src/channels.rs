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

fn first<B: CanBus>(channels: &mut [B]) -> Result<Option<(usize, Frame)>, CanError> {
    for (c, ch) in channels.iter_mut().enumerate() {
        if let Some(f) = ch.try_recv()? {
            return Ok(Some((c, f)));
        }
    }
    Ok(None)
}

fn send_on<B: CanBus>(channels: &mut [B], channel: usize, frame: &Frame) -> Result<(), CanError> {
    match channels.get_mut(channel) {
        Some(ch) => ch.send(frame),
        None => Ok(()),
    }
}

/// The launch's shared-memory channels (the simulator and can-io as processes).
impl CanChannels for Vec<VirtualCan> {
    fn send(&mut self, channel: usize, frame: &Frame) -> Result<(), CanError> {
        send_on(self, channel, frame)
    }
    fn try_recv(&mut self) -> Result<Option<(usize, Frame)>, CanError> {
        first(self)
    }
    fn wait(&mut self, timeout: Duration) -> Result<(), CanError> {
        let refs: Vec<&VirtualCan> = self.iter().collect();
        VirtualCan::wait_any(&refs, timeout).map(|_| ())
    }
}

/// The in-process channels of one process (lockstep): a lockstep driver never waits.
impl CanChannels for Vec<LocalCan> {
    fn send(&mut self, channel: usize, frame: &Frame) -> Result<(), CanError> {
        send_on(self, channel, frame)
    }
    fn try_recv(&mut self) -> Result<Option<(usize, Frame)>, CanError> {
        first(self)
    }
    fn wait(&mut self, _: Duration) -> Result<(), CanError> {
        Ok(())
    }
}

/// The kernel's interfaces (the robot).
impl CanChannels for Vec<SocketCan> {
    fn send(&mut self, channel: usize, frame: &Frame) -> Result<(), CanError> {
        send_on(self, channel, frame)
    }
    fn try_recv(&mut self) -> Result<Option<(usize, Frame)>, CanError> {
        first(self)
    }
    fn wait(&mut self, timeout: Duration) -> Result<(), CanError> {
        // The sockets are polled: a frame takes a few tens of microseconds on the wire.
        std::thread::sleep(timeout.min(Duration::from_micros(20)));
        Ok(())
    }
}
