//! The lockstep driver: any set of nodes in one process, tick after tick, on in-process queues.
//!
//! Each topic has one queue per subscribing port, as long as the topic's buffer (a full queue
//! loses its oldest sample, as a subscriber of the bus does). Nodes step in the order they were
//! added, each at the ticks that are multiples of its period, so within one tick a node sees what
//! the nodes before it published in that tick. Samples are stamped with simulated time (tick *
//! [`TICK_NS`]) and numbered per topic, and pass the same [`Gate`] as on the bus: a run gives the
//! same samples bit for bit every time.
//!
//! What is not a node (a plant stepped by hand, an operator's requests) publishes and subscribes
//! through [`Lockstep::publisher`] and [`Lockstep::subscriber`], with the same stamping and checks.

use std::any::Any;
use std::collections::VecDeque;
use std::marker::PhantomData;

use capstep_msg::Header;
use capstep_msg::topics::{Topic, TopicMessage};

use crate::gate::Gate;
use crate::runner::{Runner, Transport};
use crate::{Node, Sensed, TICK_NS, TickClock};

/// Why a node or port could not be connected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LockstepError {
    /// The topic already has as many publishers as the topic table allows.
    #[error("topic {topic}: already has its {max} publisher(s)")]
    TooManyPublishers {
        /// Topic name.
        topic: &'static str,
        /// Publishers allowed.
        max: usize,
    },
    /// Two ports name one topic with different payload types.
    #[error("topic {0}: connected with two payload types")]
    TypeMismatch(&'static str),
}

struct LocalTopic<T> {
    /// Each subscription's queue and its length.
    queues: Vec<(VecDeque<T>, usize)>,
}

impl<T: TopicMessage> LocalTopic<T> {
    /// Publishes `msg` as the `seq`-th sample of its publisher (each publisher numbers its own
    /// samples, as on the bus).
    fn publish(&mut self, tick: u64, seq: u64, mut msg: T) -> T {
        *msg.header_mut() = Header {
            tick,
            stamp_ns: tick * TICK_NS,
            seq,
        };
        for (q, len) in &mut self.queues {
            if q.len() >= *len {
                q.pop_front();
            }
            q.push_back(msg);
        }
        msg
    }
}

struct TopicSlot {
    name: &'static str,
    publishers: usize,
    topic: Box<dyn Any>,
}

/// The topics of a lockstep run: the transport of its nodes.
#[derive(Default)]
pub struct Topics {
    topics: Vec<TopicSlot>,
    /// Subscriptions: topic and queue.
    subs: Vec<(usize, usize)>,
    /// Publishers: topic, and the sequence number of the last sample.
    pubs: Vec<(usize, u64)>,
}

impl Topics {
    fn index<T: TopicMessage>(&mut self, topic: &Topic<T>) -> Result<usize, LockstepError> {
        let spec = topic.spec;
        if let Some(i) = self.topics.iter().position(|s| s.name == spec.name) {
            return if self.topics[i].topic.is::<LocalTopic<T>>() {
                Ok(i)
            } else {
                Err(LockstepError::TypeMismatch(spec.name))
            };
        }
        self.topics.push(TopicSlot {
            name: spec.name,
            publishers: 0,
            topic: Box::new(LocalTopic::<T> { queues: Vec::new() }),
        });
        Ok(self.topics.len() - 1)
    }

    fn get<T: TopicMessage>(&mut self, i: usize) -> Option<&mut LocalTopic<T>> {
        self.topics.get_mut(i)?.topic.downcast_mut()
    }
}

impl Topics {
    fn publish_stamped<T: TopicMessage>(&mut self, port: usize, tick: u64, msg: T) -> T {
        let Some((t, seq)) = self.pubs.get_mut(port) else {
            return msg;
        };
        *seq += 1;
        let (t, seq) = (*t, *seq);
        match self.get::<T>(t) {
            Some(topic) => topic.publish(tick, seq, msg),
            None => msg,
        }
    }
}

impl Transport for Topics {
    type Error = LockstepError;

    fn subscribe<T: TopicMessage>(
        &mut self,
        topic: &'static Topic<T>,
        buffer: usize,
    ) -> Result<usize, LockstepError> {
        let i = self.index(topic)?;
        let t = self
            .get::<T>(i)
            .ok_or(LockstepError::TypeMismatch(topic.spec.name))?;
        let buffer = buffer.max(1);
        t.queues.push((VecDeque::with_capacity(buffer), buffer));
        let q = t.queues.len() - 1;
        self.subs.push((i, q));
        Ok(self.subs.len() - 1)
    }

    fn advertise<T: TopicMessage>(
        &mut self,
        topic: &'static Topic<T>,
    ) -> Result<usize, LockstepError> {
        let i = self.index(topic)?;
        let slot = &mut self.topics[i];
        if slot.publishers >= topic.spec.max_publishers {
            return Err(LockstepError::TooManyPublishers {
                topic: topic.spec.name,
                max: topic.spec.max_publishers,
            });
        }
        slot.publishers += 1;
        self.pubs.push((i, 0));
        Ok(self.pubs.len() - 1)
    }

    fn receive<T: TopicMessage>(&mut self, sub: usize) -> Result<Option<T>, LockstepError> {
        let Some(&(t, q)) = self.subs.get(sub) else {
            return Ok(None);
        };
        Ok(self.get::<T>(t).and_then(|t| t.queues[q].0.pop_front()))
    }

    fn publish<T: TopicMessage>(
        &mut self,
        port: usize,
        tick: u64,
        msg: T,
    ) -> Result<(), LockstepError> {
        self.publish_stamped(port, tick, msg);
        Ok(())
    }
}

trait Slot {
    fn senses(&self) -> bool;
    fn sense(&mut self, tick: u64, last: bool, topics: &mut Topics) -> Sensed;
    fn step(&mut self, tick: u64, topics: &mut Topics);
    fn period(&self) -> u64;
    fn deactivate(&mut self, topics: &mut Topics);
    fn times_us(&self) -> &[f64];
    fn as_any(&self) -> &dyn Any;
    fn as_any_mut(&mut self) -> &mut dyn Any;
}

struct NodeSlot<N: Node> {
    runner: Runner<N>,
}

impl<N: Node + 'static> Slot for NodeSlot<N> {
    fn senses(&self) -> bool {
        self.runner.node().senses()
    }
    fn sense(&mut self, tick: u64, last: bool, topics: &mut Topics) -> Sensed {
        // The in-process transport cannot fail once connected.
        self.runner
            .sense(topics, tick, last, &TickClock(tick))
            .unwrap_or(Sensed::Done)
    }
    fn step(&mut self, tick: u64, topics: &mut Topics) {
        // The in-process transport cannot fail once connected.
        let _ = self.runner.step(topics, tick, 0, &TickClock(tick));
    }
    fn period(&self) -> u64 {
        self.runner.node().period_ticks().max(1)
    }
    fn deactivate(&mut self, topics: &mut Topics) {
        // The in-process transport cannot fail once connected.
        let _ = self.runner.deactivate(topics);
    }
    fn times_us(&self) -> &[f64] {
        self.runner.step_times_us()
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}

/// A node added to a [`Lockstep`] driver.
#[derive(Debug)]
pub struct NodeId<N> {
    index: usize,
    _node: PhantomData<fn() -> N>,
}

/// A publisher from outside the nodes.
#[derive(Debug)]
pub struct PublisherId<T> {
    port: usize,
    _payload: PhantomData<fn() -> T>,
}

/// A subscriber from outside the nodes, with its own gate.
#[derive(Debug)]
pub struct SubscriberId<T> {
    sub: usize,
    gate: Gate,
    _payload: PhantomData<fn() -> T>,
}

impl<T> SubscriberId<T> {
    /// What its gate saw.
    pub fn stats(&self) -> crate::ReceiveStats {
        self.gate.stats()
    }
}

/// Nodes in one process, stepped tick after tick.
#[derive(Default)]
pub struct Lockstep {
    topics: Topics,
    nodes: Vec<Box<dyn Slot>>,
    timed: bool,
}

impl std::fmt::Debug for Lockstep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Lockstep")
            .field(
                "topics",
                &self
                    .topics
                    .topics
                    .iter()
                    .map(|t| t.name)
                    .collect::<Vec<_>>(),
            )
            .field("nodes", &self.nodes.len())
            .finish()
    }
}

impl Lockstep {
    /// No nodes yet; with `timed`, the compute time of every node's step is measured (the node's
    /// own, without the driver's delivery and publishing).
    pub fn new(timed: bool) -> Self {
        Self {
            timed,
            ..Self::default()
        }
    }

    /// Adds `node`, its ports connected; it steps after the nodes added before it.
    ///
    /// # Errors
    /// [`LockstepError`]: an output would exceed its topic's publishers.
    pub fn add<N: Node + 'static>(&mut self, node: N) -> Result<NodeId<N>, LockstepError> {
        let mut runner = Runner::new(node, &mut self.topics)?;
        if self.timed {
            runner.time_steps();
        }
        self.nodes.push(Box::new(NodeSlot { runner }));
        Ok(NodeId {
            index: self.nodes.len() - 1,
            _node: PhantomData,
        })
    }

    /// A publisher on `topic` for what is not a node.
    ///
    /// # Errors
    /// [`LockstepError`]: the topic has its publishers.
    pub fn publisher<T: TopicMessage>(
        &mut self,
        topic: &'static Topic<T>,
    ) -> Result<PublisherId<T>, LockstepError> {
        Ok(PublisherId {
            port: self.topics.advertise(topic)?,
            _payload: PhantomData,
        })
    }

    /// Publishes `msg` for `tick`: stamped and numbered as a node's output; returns it stamped.
    pub fn publish<T: TopicMessage>(&mut self, id: &PublisherId<T>, tick: u64, msg: T) -> T {
        self.topics.publish_stamped(id.port, tick, msg)
    }

    /// A subscriber on `topic` for what is not a node, refusing samples more than
    /// `max_age_ticks` old.
    ///
    /// # Errors
    /// [`LockstepError::TypeMismatch`].
    pub fn subscriber<T: TopicMessage>(
        &mut self,
        topic: &'static Topic<T>,
        max_age_ticks: Option<u64>,
    ) -> Result<SubscriberId<T>, LockstepError> {
        Ok(SubscriberId {
            sub: self.topics.subscribe(topic, topic.spec.buffer)?,
            gate: Gate::new(max_age_ticks),
            _payload: PhantomData,
        })
    }

    /// The next sample for `id` that its gate admits at tick `now_tick`.
    pub fn receive<T: TopicMessage>(
        &mut self,
        id: &mut SubscriberId<T>,
        now_tick: u64,
    ) -> Option<T> {
        while let Ok(Some(m)) = self.topics.receive::<T>(id.sub) {
            if id.gate.admit(&m, now_tick) {
                return Some(m);
            }
        }
        None
    }

    /// The newest sample for `id` that its gate admits at `now_tick` (the queue is drained).
    pub fn latest<T: TopicMessage>(
        &mut self,
        id: &mut SubscriberId<T>,
        now_tick: u64,
    ) -> Option<T> {
        let mut last = None;
        while let Some(m) = self.receive(id, now_tick) {
            last = Some(m);
        }
        last
    }

    /// Runs the tick: first the read phase of the nodes at a device ([`Node::sense`]), in the
    /// order they were added, round after round while a round finishes one of them (what one
    /// node's device sends, another's reads in the next round: can-io's sync, the simulated
    /// robot's answers); those still waiting then finish with what they have. Then steps every
    /// node whose period divides `tick`, in the order they were added.
    pub fn step(&mut self, tick: u64) {
        let due = |n: &dyn Slot| tick.is_multiple_of(n.period());
        let mut waiting: Vec<usize> = (0..self.nodes.len())
            .filter(|&i| self.nodes[i].senses() && due(&*self.nodes[i]))
            .collect();
        while !waiting.is_empty() {
            let before = waiting.len();
            waiting
                .retain(|&i| self.nodes[i].sense(tick, false, &mut self.topics) == Sensed::Waiting);
            if waiting.len() == before {
                break;
            }
        }
        for i in waiting {
            self.nodes[i].sense(tick, true, &mut self.topics);
        }
        for n in &mut self.nodes {
            if tick.is_multiple_of(n.period()) {
                n.step(tick, &mut self.topics);
            }
        }
    }

    /// The node `id`.
    pub fn node<N: Node + 'static>(&self, id: &NodeId<N>) -> &N {
        match self.nodes[id.index].as_any().downcast_ref::<NodeSlot<N>>() {
            Some(s) => s.runner.node(),
            None => unreachable!("a NodeId names the node it was returned for"),
        }
    }

    /// The node `id`, to change (between steps).
    pub fn node_mut<N: Node + 'static>(&mut self, id: &NodeId<N>) -> &mut N {
        match self.nodes[id.index]
            .as_any_mut()
            .downcast_mut::<NodeSlot<N>>()
        {
            Some(s) => s.runner.node_mut(),
            None => unreachable!("a NodeId names the node it was returned for"),
        }
    }

    /// The compute time of each of the node's steps so far \[us\] (empty unless timed).
    pub fn step_times_us<N>(&self, id: &NodeId<N>) -> &[f64] {
        self.nodes[id.index].times_us()
    }

    /// Deactivates every node.
    pub fn finish(&mut self) {
        for n in &mut self.nodes {
            n.deactivate(&mut self.topics);
        }
    }
}
