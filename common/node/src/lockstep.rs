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
use std::time::Instant;

use capstep_msg::Header;
use capstep_msg::topics::{Topic, TopicMessage, TopicSpec};

use crate::gate::Gate;
use crate::port::{Input, Output, PortVisitor, Ports};
use crate::{Context, ErrorCount, Node, TICK_NS, TickClock};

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
    spec: TopicSpec,
    seq: u64,
    queues: Vec<VecDeque<T>>,
    published: Vec<T>,
}

impl<T: TopicMessage> LocalTopic<T> {
    fn publish(&mut self, tick: u64, mut msg: T) -> T {
        self.seq += 1;
        *msg.header_mut() = Header {
            tick,
            stamp_ns: tick * TICK_NS,
            seq: self.seq,
        };
        for q in &mut self.queues {
            if q.len() >= self.spec.buffer {
                q.pop_front();
            }
            q.push_back(msg);
        }
        self.published.push(msg);
        msg
    }
}

struct TopicSlot {
    name: &'static str,
    publishers: usize,
    topic: Box<dyn Any>,
    clear: fn(&mut dyn Any),
}

fn clear_published<T: TopicMessage>(t: &mut dyn Any) {
    if let Some(t) = t.downcast_mut::<LocalTopic<T>>() {
        t.published.clear();
    }
}

/// The topics of a lockstep run.
#[derive(Default)]
struct Topics(Vec<TopicSlot>);

impl Topics {
    fn index<T: TopicMessage>(&mut self, topic: &Topic<T>) -> Result<usize, LockstepError> {
        let spec = topic.spec;
        if let Some(i) = self.0.iter().position(|s| s.name == spec.name) {
            return if self.0[i].topic.is::<LocalTopic<T>>() {
                Ok(i)
            } else {
                Err(LockstepError::TypeMismatch(spec.name))
            };
        }
        self.0.push(TopicSlot {
            name: spec.name,
            publishers: 0,
            topic: Box::new(LocalTopic::<T> {
                spec,
                seq: 0,
                queues: Vec::new(),
                published: Vec::new(),
            }),
            clear: clear_published::<T>,
        });
        Ok(self.0.len() - 1)
    }

    fn get<T: TopicMessage>(&mut self, i: usize) -> Option<&mut LocalTopic<T>> {
        self.0.get_mut(i)?.topic.downcast_mut()
    }

    fn subscribe<T: TopicMessage>(
        &mut self,
        topic: &Topic<T>,
    ) -> Result<(usize, usize), LockstepError> {
        let i = self.index(topic)?;
        let t = self
            .get::<T>(i)
            .ok_or(LockstepError::TypeMismatch(topic.spec.name))?;
        t.queues
            .push(VecDeque::with_capacity(topic.spec.buffer.max(1)));
        Ok((i, t.queues.len() - 1))
    }

    fn advertise<T: TopicMessage>(&mut self, topic: &Topic<T>) -> Result<usize, LockstepError> {
        let i = self.index(topic)?;
        let slot = &mut self.0[i];
        if slot.publishers >= topic.spec.max_publishers {
            return Err(LockstepError::TooManyPublishers {
                topic: topic.spec.name,
                max: topic.spec.max_publishers,
            });
        }
        slot.publishers += 1;
        Ok(i)
    }
}

struct Connect<'a> {
    topics: &'a mut Topics,
    subs: Vec<(usize, usize)>,
    pubs: Vec<usize>,
    err: Option<LockstepError>,
}

impl PortVisitor for Connect<'_> {
    fn input<T: TopicMessage>(&mut self, port: &mut Input<T>) {
        match self.topics.subscribe(port.topic) {
            Ok(s) => self.subs.push(s),
            Err(e) => self.err = self.err.take().or(Some(e)),
        }
    }
    fn output<T: TopicMessage>(&mut self, port: &mut Output<T>) {
        match self.topics.advertise(port.topic) {
            Ok(p) => self.pubs.push(p),
            Err(e) => self.err = self.err.take().or(Some(e)),
        }
    }
}

struct Fill<'a> {
    next: usize,
    topics: &'a mut Topics,
    subs: &'a [(usize, usize)],
    tick: u64,
}

impl PortVisitor for Fill<'_> {
    fn input<T: TopicMessage>(&mut self, port: &mut Input<T>) {
        let index = self.next;
        self.next += 1;
        let (t, q) = self.subs[index];
        if let Some(topic) = self.topics.get::<T>(t) {
            while let Some(m) = topic.queues[q].pop_front() {
                port.offer(m, self.tick);
            }
        }
    }
}

struct Publish<'a> {
    next: usize,
    topics: &'a mut Topics,
    pubs: &'a [usize],
    tick: u64,
}

impl PortVisitor for Publish<'_> {
    fn output<T: TopicMessage>(&mut self, port: &mut Output<T>) {
        let index = self.next;
        self.next += 1;
        if let Some(topic) = self.topics.get::<T>(self.pubs[index]) {
            for (tick, m) in port.drain(self.tick) {
                topic.publish(tick, m);
            }
        }
    }
}

struct Clear;

impl PortVisitor for Clear {
    fn input<T: TopicMessage>(&mut self, port: &mut Input<T>) {
        port.clear();
    }
}

trait Slot {
    fn step(&mut self, tick: u64, topics: &mut Topics, timed: bool);
    fn period(&self) -> u64;
    fn deactivate(&mut self);
    fn times_us(&self) -> &[f64];
    fn as_any(&self) -> &dyn Any;
    fn as_any_mut(&mut self) -> &mut dyn Any;
}

struct NodeSlot<N: Node> {
    node: N,
    inputs: N::Inputs,
    outputs: N::Outputs,
    subs: Vec<(usize, usize)>,
    pubs: Vec<usize>,
    active: bool,
    errors: ErrorCount,
    times_us: Vec<f64>,
}

impl<N: Node + 'static> Slot for NodeSlot<N> {
    fn step(&mut self, tick: u64, topics: &mut Topics, timed: bool) {
        self.inputs.visit(&mut Fill {
            next: 0,
            topics,
            subs: &self.subs,
            tick,
        });
        if !self.active {
            self.node.activate(tick);
            self.active = true;
        }
        let clock = TickClock(tick);
        let ctx = Context {
            tick,
            missed_periods: 0,
            clock: &clock,
        };
        let started = timed.then(Instant::now);
        if let Err(e) = self.node.step(&ctx, &self.inputs, &mut self.outputs) {
            self.errors.report(self.node.name(), tick, &e);
        }
        if let Some(t0) = started {
            self.times_us.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        self.outputs.visit(&mut Publish {
            next: 0,
            topics,
            pubs: &self.pubs,
            tick,
        });
        self.inputs.visit(&mut Clear);
    }
    fn period(&self) -> u64 {
        self.node.period_ticks().max(1)
    }
    fn deactivate(&mut self) {
        if self.active {
            self.node.deactivate();
            self.active = false;
        }
    }
    fn times_us(&self) -> &[f64] {
        &self.times_us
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
    topic: usize,
    _payload: PhantomData<fn() -> T>,
}

/// A subscriber from outside the nodes, with its own gate.
#[derive(Debug)]
pub struct SubscriberId<T> {
    topic: usize,
    queue: usize,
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
                &self.topics.0.iter().map(|t| t.name).collect::<Vec<_>>(),
            )
            .field("nodes", &self.nodes.len())
            .finish()
    }
}

impl Lockstep {
    /// No nodes yet; with `timed`, every step's compute time is measured.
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
        let (mut inputs, mut outputs) = node.ports();
        let mut c = Connect {
            topics: &mut self.topics,
            subs: Vec::new(),
            pubs: Vec::new(),
            err: None,
        };
        inputs.visit(&mut c);
        outputs.visit(&mut c);
        if let Some(e) = c.err {
            return Err(e);
        }
        let (subs, pubs) = (c.subs, c.pubs);
        self.nodes.push(Box::new(NodeSlot {
            node,
            inputs,
            outputs,
            subs,
            pubs,
            active: false,
            errors: ErrorCount::default(),
            times_us: Vec::new(),
        }));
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
            topic: self.topics.advertise(topic)?,
            _payload: PhantomData,
        })
    }

    /// Publishes `msg` for `tick`: stamped and numbered as a node's output; returns it stamped.
    pub fn publish<T: TopicMessage>(&mut self, id: &PublisherId<T>, tick: u64, msg: T) -> T {
        match self.topics.get::<T>(id.topic) {
            Some(t) => t.publish(tick, msg),
            None => msg,
        }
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
        let (topic, queue) = self.topics.subscribe(topic)?;
        Ok(SubscriberId {
            topic,
            queue,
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
        let t = self.topics.get::<T>(id.topic)?;
        while let Some(m) = t.queues[id.queue].pop_front() {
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

    /// Steps every node whose period divides `tick`, in the order they were added.
    pub fn step(&mut self, tick: u64) {
        for n in &mut self.nodes {
            if tick.is_multiple_of(n.period()) {
                n.step(tick, &mut self.topics, self.timed);
            }
        }
    }

    /// The samples published on `topic` since [`Lockstep::clear_published`], in order.
    pub fn published<T: TopicMessage>(&mut self, topic: &Topic<T>) -> &[T] {
        match self.topics.index(topic) {
            Ok(i) => self.topics.get::<T>(i).map_or(&[], |t| &t.published),
            Err(_) => &[],
        }
    }

    /// Forgets what was published (after it was logged).
    pub fn clear_published(&mut self) {
        for t in &mut self.topics.0 {
            (t.clear)(t.topic.as_mut());
        }
    }

    /// The node `id`.
    pub fn node<N: Node + 'static>(&self, id: &NodeId<N>) -> &N {
        match self.nodes[id.index].as_any().downcast_ref::<NodeSlot<N>>() {
            Some(s) => &s.node,
            None => unreachable!("a NodeId names the node it was returned for"),
        }
    }

    /// The node `id`, to change.
    pub fn node_mut<N: Node + 'static>(&mut self, id: &NodeId<N>) -> &mut N {
        match self.nodes[id.index]
            .as_any_mut()
            .downcast_mut::<NodeSlot<N>>()
        {
            Some(s) => &mut s.node,
            None => unreachable!("a NodeId names the node it was returned for"),
        }
    }

    /// The compute time of each of the node's steps so far [us] (empty unless timed).
    pub fn step_times_us<N>(&self, id: &NodeId<N>) -> &[f64] {
        self.nodes[id.index].times_us()
    }

    /// Deactivates every node.
    pub fn finish(&mut self) {
        for n in &mut self.nodes {
            n.deactivate();
        }
    }
}
