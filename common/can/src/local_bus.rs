//! The in-process CAN bus: the nodes of one process (the simulator and can-io run by `capstep run
//! --lockstep` or `--single-process`) on one channel, without shared memory. It keeps the virtual
//! bus's semantics: every node receives what every other node sends, in send order, never its
//! own frames, and a node that does not read loses its oldest frames beyond
//! [`crate::virtual_bus::RECEIVE_QUEUE`] (counted), so a run sees the same frames in the same
//! order as on [`crate::virtual_bus::VirtualCan`], without an iceoryx2 sample per frame.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;

use crate::virtual_bus::RECEIVE_QUEUE;
use crate::{CanBus, CanError, Frame};

#[derive(Debug, Default)]
struct Hub {
    /// One receive queue per node.
    queues: Vec<VecDeque<Frame>>,
    /// Frames each node lost to a full queue.
    dropped: Vec<u64>,
}

/// One channel of the in-process bus; [`LocalChannel::join`] gives its nodes.
#[derive(Debug, Clone, Default)]
pub struct LocalChannel {
    name: String,
    hub: Rc<RefCell<Hub>>,
}

impl LocalChannel {
    /// A channel named `name` (e.g. `can0`) with no node yet.
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_string(),
            hub: Rc::default(),
        }
    }

    /// A new node on the channel: it receives what is sent from now on.
    pub fn join(&self) -> LocalCan {
        let mut hub = self.hub.borrow_mut();
        hub.queues.push(VecDeque::with_capacity(RECEIVE_QUEUE));
        hub.dropped.push(0);
        LocalCan {
            name: self.name.clone(),
            hub: Rc::clone(&self.hub),
            me: hub.queues.len() - 1,
        }
    }
}

/// One node on a [`LocalChannel`].
#[derive(Debug)]
pub struct LocalCan {
    name: String,
    hub: Rc<RefCell<Hub>>,
    me: usize,
}

impl LocalCan {
    /// Frames other nodes sent that this node never received (its queue was full).
    pub fn dropped(&self) -> u64 {
        self.hub.borrow().dropped[self.me]
    }
}

impl CanBus for LocalCan {
    fn send(&mut self, frame: &Frame) -> Result<(), CanError> {
        let mut hub = self.hub.borrow_mut();
        let Hub { queues, dropped } = &mut *hub;
        for (k, q) in queues.iter_mut().enumerate() {
            if k == self.me {
                continue;
            }
            if q.len() == RECEIVE_QUEUE {
                q.pop_front();
                dropped[k] += 1;
            }
            q.push_back(*frame);
        }
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, CanError> {
        Ok(self.hub.borrow_mut().queues[self.me].pop_front())
    }

    fn name(&self) -> &str {
        &self.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u32, b: u8) -> Frame {
        let mut f = Frame::new(id, 1);
        f.data_mut()[0] = b;
        f
    }

    #[test]
    fn every_other_node_receives_in_order_and_never_its_own() {
        let ch = LocalChannel::new("can0");
        let (mut a, mut b, mut c) = (ch.join(), ch.join(), ch.join());
        let other = LocalChannel::new("can1");
        let mut d = other.join();
        a.send(&frame(1, 1)).expect("send");
        a.send(&frame(1, 2)).expect("send");
        b.send(&frame(2, 3)).expect("send");
        let drain = |n: &mut LocalCan| {
            let mut v = Vec::new();
            while let Some(f) = n.try_recv().expect("recv") {
                v.push(f.data()[0]);
            }
            v
        };
        assert_eq!(drain(&mut a), vec![3]);
        assert_eq!(drain(&mut b), vec![1, 2]);
        assert_eq!(drain(&mut c), vec![1, 2, 3]);
        assert!(drain(&mut d).is_empty(), "another channel hears nothing");
        assert_eq!(a.name(), "can0");
    }

    #[test]
    fn a_node_that_does_not_read_loses_its_oldest_frames_and_counts_them() {
        let ch = LocalChannel::new("can0");
        let (mut a, mut b) = (ch.join(), ch.join());
        for k in 0..RECEIVE_QUEUE + 10 {
            a.send(&frame(1, k as u8)).expect("send");
        }
        assert_eq!(b.dropped(), 10);
        assert_eq!(a.dropped(), 0);
        // The oldest kept is the eleventh sent.
        assert_eq!(b.try_recv().expect("recv").map(|f| f.data()[0]), Some(10));
    }
}
