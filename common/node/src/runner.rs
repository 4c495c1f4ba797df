//! One node on a transport: what every driver does each step, written once. The transport
//! carries samples (in-process queues, the iceoryx2 bus); the [`Runner`] connects the node's
//! ports to it, hands each input the samples that arrived through its gate, steps the node and
//! publishes what it pushed.

use capstep_msg::topics::{NODE_STEPS, Topic, TopicMessage};
use capstep_msg::{MAX_PORTS, MAX_RUNS, NodeStep, name_bytes};

use crate::port::{Input, Offered, Output, PortVisitor, Ports, Run};
use crate::{Clock, Context, ErrorCount, Node, PortInfo, Sensed, describe};

/// What carries samples between nodes. Ports are numbered by the transport when they are
/// created.
pub trait Transport {
    /// Why a port could not be created or a sample not carried.
    type Error: std::error::Error;
    /// A subscription to `topic` that buffers `buffer` samples (a full buffer loses its oldest).
    ///
    /// # Errors
    /// The subscription cannot be made.
    fn subscribe<T: TopicMessage>(
        &mut self,
        topic: &'static Topic<T>,
        buffer: usize,
    ) -> Result<usize, Self::Error>;
    /// A publisher on `topic`.
    ///
    /// # Errors
    /// The topic has its publishers, or the publisher cannot be made.
    fn advertise<T: TopicMessage>(
        &mut self,
        topic: &'static Topic<T>,
    ) -> Result<usize, Self::Error>;
    /// The next sample of subscription `sub` as it arrived (the runner's gates check it).
    ///
    /// # Errors
    /// The transfer failed.
    fn receive<T: TopicMessage>(&mut self, sub: usize) -> Result<Option<T>, Self::Error>;
    /// Publishes `msg` on publisher `port` for bus tick `tick`: the transport stamps its header
    /// (tick, time, the publisher's next sequence number).
    ///
    /// # Errors
    /// The transfer failed.
    fn publish<T: TopicMessage>(
        &mut self,
        port: usize,
        tick: u64,
        msg: T,
    ) -> Result<(), Self::Error>;
}

struct Connect<'a, X: Transport> {
    transport: &'a mut X,
    subs: Vec<usize>,
    pubs: Vec<usize>,
    err: Option<X::Error>,
}

impl<X: Transport> PortVisitor for Connect<'_, X> {
    fn input<T: TopicMessage>(&mut self, port: &mut Input<T>) {
        match self.transport.subscribe(port.topic, port.buffer) {
            Ok(s) => self.subs.push(s),
            Err(e) => self.err = self.err.take().or(Some(e)),
        }
    }
    fn output<T: TopicMessage>(&mut self, port: &mut Output<T>) {
        match self.transport.advertise(port.topic) {
            Ok(p) => self.pubs.push(p),
            Err(e) => self.err = self.err.take().or(Some(e)),
        }
    }
}

/// Moves the samples of one port set: inputs take what arrived (through their gates), outputs
/// publish what the node pushed. `ports` are the transport's numbers of the set's ports, in
/// visiting order.
struct Carry<'a, X: Transport> {
    transport: &'a mut X,
    ports: &'a [usize],
    next: usize,
    tick: u64,
    /// Samples published per output port.
    published: [u32; MAX_PORTS],
    err: Option<X::Error>,
}

impl<X: Transport> Carry<'_, X> {
    fn port(&mut self) -> usize {
        self.next += 1;
        self.ports[self.next - 1]
    }
}

impl<X: Transport> PortVisitor for Carry<'_, X> {
    fn input<T: TopicMessage>(&mut self, port: &mut Input<T>) {
        let sub = self.port();
        loop {
            match self.transport.receive::<T>(sub) {
                Ok(Some(m)) => port.offer(m, self.tick),
                Ok(None) => break,
                Err(e) => {
                    self.err = self.err.take().or(Some(e));
                    break;
                }
            }
        }
    }
    fn output<T: TopicMessage>(&mut self, port: &mut Output<T>) {
        let p = self.port();
        let mut n = 0;
        for (tick, m) in port.drain(self.tick) {
            match self.transport.publish(p, tick, m) {
                Ok(()) => n += 1,
                Err(e) => self.err = self.err.take().or(Some(e)),
            }
        }
        if let Some(c) = self.published.get_mut(self.next - 1) {
            *c = n;
        }
    }
}

/// Carries the samples of the port set `set`, whose ports the transport numbered `ports`;
/// returns how many each output published.
fn carry<X: Transport, P: Ports>(
    transport: &mut X,
    ports: &[usize],
    set: &mut P,
    tick: u64,
) -> Result<[u32; MAX_PORTS], X::Error> {
    let mut c = Carry {
        transport,
        ports,
        next: 0,
        tick,
        published: [0; MAX_PORTS],
        err: None,
    };
    set.visit(&mut c);
    c.err.map_or(Ok(c.published), Err)
}

impl Offered {
    /// What input `port` was offered at the step `record` describes (nothing for a port beyond
    /// [`MAX_PORTS`]); runs the record could not hold are in its `runs_lost`, not here.
    pub fn of(record: &NodeStep, port: usize) -> Self {
        if port >= MAX_PORTS {
            return Self::default();
        }
        let n = (record.runs as usize).min(MAX_RUNS);
        let runs: Vec<Run> = (0..n)
            .filter(|&k| record.run_port[k] as usize == port)
            .map(|k| Run {
                count: record.run_count[k],
                first: (record.run_first_tick[k], record.run_first_seq[k]),
                last_tick: record.run_last_tick[k],
            })
            .collect();
        Self::of_runs(record.offered[port], &runs)
    }
}

/// Writes what each input was offered into a step's record: its count, and its runs while the
/// record has room (the others counted in `runs_lost`).
struct Account<'a>(&'a mut NodeStep);

impl PortVisitor for Account<'_> {
    fn input<T: TopicMessage>(&mut self, port: &mut Input<T>) {
        let i = self.0.inputs as usize;
        if i >= MAX_PORTS {
            return;
        }
        let o = port.offered();
        self.0.offered[i] = o.count;
        self.0.runs_lost += o.lost;
        for r in o.runs() {
            let k = self.0.runs as usize;
            if k < MAX_RUNS {
                self.0.run_port[k] = i as u32;
                self.0.run_count[k] = r.count;
                (self.0.run_first_tick[k], self.0.run_first_seq[k]) = r.first;
                self.0.run_last_tick[k] = r.last_tick;
                self.0.runs += 1;
            } else {
                self.0.runs_lost += 1;
            }
        }
        self.0.inputs += 1;
    }
}

struct Clear;

impl PortVisitor for Clear {
    fn input<T: TopicMessage>(&mut self, port: &mut Input<T>) {
        port.clear();
    }
}

/// A node with its ports connected to a transport.
#[derive(Debug)]
pub struct Runner<N: Node> {
    node: N,
    inputs: N::Inputs,
    outputs: N::Outputs,
    subs: Vec<usize>,
    pubs: Vec<usize>,
    /// The publisher of the steps' records ([`NODE_STEPS`]).
    steps: usize,
    active: bool,
    /// The tick of the last step.
    last_tick: u64,
    errors: ErrorCount,
    /// Wall time of each of the node's steps \[us\], when timed.
    step_us: Option<Vec<f64>>,
    /// What the read phases since the last step published, per output: part of the next step's
    /// record.
    sensed: [u32; MAX_PORTS],
}

impl<N: Node> Runner<N> {
    /// Connects `node`'s ports to `transport`.
    ///
    /// # Errors
    /// The transport's, for the first port that could not be created.
    pub fn new<X: Transport>(node: N, transport: &mut X) -> Result<Self, X::Error> {
        let (mut inputs, mut outputs) = node.ports();
        let mut c = Connect {
            transport,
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
        if subs.len() > MAX_PORTS || pubs.len() > MAX_PORTS {
            tracing::warn!(
                node = node.name(),
                "more than {MAX_PORTS} inputs or outputs: the steps' records name the first ones only"
            );
        }
        let steps = transport.advertise(&NODE_STEPS)?;
        Ok(Self {
            node,
            inputs,
            outputs,
            subs,
            pubs,
            steps,
            active: false,
            last_tick: 0,
            errors: ErrorCount::default(),
            step_us: None,
            sensed: [0; MAX_PORTS],
        })
    }

    /// From now on, measure the wall time of each of the node's own steps (not the runner's
    /// delivery and publishing around it).
    pub fn time_steps(&mut self) {
        self.step_us.get_or_insert_with(Vec::new);
    }

    /// The measured step times so far \[us\] (empty unless timed).
    pub fn step_times_us(&self) -> &[f64] {
        self.step_us.as_deref().unwrap_or(&[])
    }

    /// One step at bus tick `tick`: [`Runner::pull`], then [`Runner::step_pulled`].
    ///
    /// # Errors
    /// The transport's.
    pub fn step<X: Transport>(
        &mut self,
        transport: &mut X,
        tick: u64,
        missed_periods: u64,
        clock: &dyn Clock,
    ) -> Result<(), X::Error> {
        self.pull(transport, tick)?;
        self.step_pulled(transport, tick, missed_periods, clock)
    }

    /// Takes every sample that arrived so far into the input ports, through their gates (checked
    /// for the step at bus tick `tick`); they stay there until the next step.
    ///
    /// # Errors
    /// The transport's.
    pub fn pull<X: Transport>(&mut self, transport: &mut X, tick: u64) -> Result<(), X::Error> {
        carry(transport, &self.subs, &mut self.inputs, tick).map(|_| ())
    }

    /// Whether a trigger input holds a sample published at or after `stamp_ns` (on the
    /// transport's clock): what a node that wakes on its inputs waits for after its deadline.
    pub fn triggered_since(&mut self, stamp_ns: u64) -> bool {
        struct Since(u64, bool);
        impl PortVisitor for Since {
            fn input<T: TopicMessage>(&mut self, port: &mut Input<T>) {
                self.1 |=
                    port.trigger && port.latest().is_some_and(|m| m.header().stamp_ns >= self.0);
            }
        }
        let mut v = Since(stamp_ns, false);
        self.inputs.visit(&mut v);
        v.1
    }

    /// One read of the node's device phase at bus tick `tick` ([`Node::sense`]; the node is
    /// activated at its first read or step); what it pushed is published at once and counted in
    /// the next step's record. A read error is counted and reported and ends the phase.
    ///
    /// # Errors
    /// The transport's.
    pub fn sense<X: Transport>(
        &mut self,
        transport: &mut X,
        tick: u64,
        last: bool,
        clock: &dyn Clock,
    ) -> Result<Sensed, X::Error> {
        self.activate(tick);
        let ctx = Context {
            tick,
            missed_periods: 0,
            clock,
        };
        let sensed = match self.node.sense(&ctx, last, &mut self.outputs) {
            Ok(s) => s,
            Err(e) => {
                self.errors.report(self.node.name(), tick, &e);
                Sensed::Done
            }
        };
        let published = carry(transport, &self.pubs, &mut self.outputs, tick)?;
        for (total, n) in self.sensed.iter_mut().zip(published) {
            *total += n;
        }
        Ok(sensed)
    }

    /// The node's whole read phase as the process driver runs it: reads until the node is done
    /// or `window_end_ns` (on `clock`) has passed, waiting on the device in between.
    ///
    /// # Errors
    /// The transport's.
    pub fn sense_until<X: Transport>(
        &mut self,
        transport: &mut X,
        tick: u64,
        window_end_ns: u64,
        clock: &dyn Clock,
    ) -> Result<(), X::Error> {
        loop {
            let now = clock.now_ns();
            let last = now >= window_end_ns;
            if self.sense(transport, tick, last, clock)? == Sensed::Done || last {
                return Ok(());
            }
            let wait = std::time::Duration::from_nanos(window_end_ns.saturating_sub(now));
            if let Err(e) = self.node.wait_device(wait) {
                self.errors.report(self.node.name(), tick, &e);
                return Ok(());
            }
        }
    }

    fn activate(&mut self, tick: u64) {
        if !self.active {
            self.node.activate(tick);
            self.active = true;
        }
    }

    /// Steps the node at bus tick `tick` on the samples pulled since the last step (the node is
    /// activated at its first step) and publishes its outputs, then the step's record
    /// ([`NodeStep`] on [`NODE_STEPS`]). A step error is counted and reported; the node runs on.
    ///
    /// # Errors
    /// The transport's.
    pub fn step_pulled<X: Transport>(
        &mut self,
        transport: &mut X,
        tick: u64,
        missed_periods: u64,
        clock: &dyn Clock,
    ) -> Result<(), X::Error> {
        self.activate(tick);
        self.last_tick = tick;
        let ctx = Context {
            tick,
            missed_periods,
            clock,
        };
        let started = self.step_us.is_some().then(std::time::Instant::now);
        let result = self.node.step(&ctx, &self.inputs, &mut self.outputs);
        if let (Some(t0), Some(v)) = (started, self.step_us.as_mut()) {
            v.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        let mut record = NodeStep {
            node: name_bytes(self.node.name()),
            missed_periods,
            failed: result.is_err(),
            outputs: self.pubs.len().min(MAX_PORTS) as u32,
            ..NodeStep::default()
        };
        if let Err(e) = result {
            self.errors.report(self.node.name(), tick, &e);
        }
        self.inputs.visit(&mut Account(&mut record));
        self.inputs.visit(&mut Clear);
        record.published = carry(transport, &self.pubs, &mut self.outputs, tick)?;
        for (n, sensed) in record
            .published
            .iter_mut()
            .zip(std::mem::take(&mut self.sensed))
        {
            *n += sensed;
        }
        transport.publish(self.steps, tick, record)
    }

    /// In a replay: hands the node what its next step published in the run ([`Node::recall`]).
    pub fn recall(&mut self, recorded: &N::Outputs) {
        self.node.recall(recorded);
    }

    /// Deactivates the node if it was activated, with what arrived since its last step.
    ///
    /// # Errors
    /// The transport's (the node is deactivated all the same).
    pub fn deactivate<X: Transport>(&mut self, transport: &mut X) -> Result<(), X::Error> {
        if !self.active {
            return Ok(());
        }
        let pulled = self.pull(transport, self.last_tick);
        self.node.deactivate(&self.inputs);
        self.inputs.visit(&mut Clear);
        self.active = false;
        pulled
    }

    /// The node.
    pub fn node(&self) -> &N {
        &self.node
    }

    /// The node, to change.
    pub fn node_mut(&mut self) -> &mut N {
        &mut self.node
    }

    /// The node, taken back.
    pub fn into_node(self) -> N {
        self.node
    }

    /// Step errors so far.
    pub fn errors(&self) -> u64 {
        self.errors.0
    }

    /// The node's input ports as connected (topic, freshness limit, trigger).
    pub fn inputs(&mut self) -> Vec<PortInfo> {
        describe(&mut self.inputs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::TickClock;
    use crate::lockstep::Topics;
    use capstep_msg::JointState;
    use capstep_msg::topics::SENSORS_JOINTS;

    crate::ports! {
        struct In {
            joints: Input<JointState>,
        }
    }

    /// A node that takes every joint sample.
    struct Taker;

    impl Node for Taker {
        type Inputs = In;
        type Outputs = ();
        fn name(&self) -> &'static str {
            "taker"
        }
        fn ports(&self) -> (In, ()) {
            (
                In {
                    joints: Input::new(&SENSORS_JOINTS),
                },
                (),
            )
        }
        fn step(&mut self, _: &Context<'_>, _: &In, _: &mut ()) -> Result<(), crate::StepError> {
            Ok(())
        }
    }

    fn publish(t: &mut Topics, port: usize, ticks: std::ops::Range<u64>) {
        for tick in ticks {
            t.publish(port, tick, JointState::default())
                .expect("publish");
        }
    }

    #[test]
    fn a_step_whose_queue_dropped_many_samples_between_two_reads_names_them_in_two_runs() {
        let mut t = Topics::default();
        let records = t.subscribe(&NODE_STEPS, 8).expect("records");
        let sensor = t.advertise(&SENSORS_JOINTS).expect("sensor");
        let mut runner = Runner::new(Taker, &mut t).expect("runner");
        let buffer = SENSORS_JOINTS.spec.buffer as u64;
        // Three samples read early in the step, then a stall: a thousand more arrive, of which
        // the queue keeps its newest.
        publish(&mut t, sensor, 0..3);
        runner.pull(&mut t, 3).expect("pull");
        publish(&mut t, sensor, 3..1003);
        runner
            .step(&mut t, 1003, 0, &TickClock(1003))
            .expect("step");
        let r: NodeStep = t.receive(records).expect("rx").expect("a record");
        assert_eq!(r.offered[0] as u64, 3 + buffer);
        assert_eq!((r.runs, r.runs_lost), (2, 0), "{r:?}");
        let o = Offered::of(&r, 0);
        let first = o.runs()[0];
        assert_eq!(
            (first.count, first.first, first.last()),
            (3, (0, 1), (2, 3))
        );
        let second = o.runs()[1];
        let from = 1003 - buffer;
        assert_eq!(second.count as u64, buffer);
        assert_eq!(second.first, (from, from + 1));
        assert_eq!(second.last(), (1002, 1003));
        // The gate counted the dropped ones.
        assert_eq!(
            runner.inputs.joints.stats().missing,
            1000 - buffer,
            "{:?}",
            runner.inputs.joints.stats()
        );
    }

    #[test]
    fn runs_beyond_the_record_are_counted_not_named() {
        let mut t = Topics::default();
        let records = t.subscribe(&NODE_STEPS, 8).expect("records");
        let sensor = t.advertise(&SENSORS_JOINTS).expect("sensor");
        let mut runner = Runner::new(Taker, &mut t).expect("runner");
        // A run per read, the queue overflowing between every two reads.
        let reads = MAX_RUNS as u64 + 3;
        let mut tick = 0;
        for _ in 0..reads {
            publish(&mut t, sensor, tick..tick + 20);
            tick += 20;
            runner.pull(&mut t, tick).expect("pull");
        }
        runner
            .step(&mut t, tick, 0, &TickClock(tick))
            .expect("step");
        let r: NodeStep = t.receive(records).expect("rx").expect("a record");
        assert_eq!(r.runs as usize, MAX_RUNS);
        assert_eq!(r.runs_lost as u64, reads - MAX_RUNS as u64);
        assert_eq!(
            r.offered[0] as u64,
            reads * SENSORS_JOINTS.spec.buffer as u64
        );
        // The next step starts afresh.
        publish(&mut t, sensor, tick..tick + 2);
        runner
            .step(&mut t, tick + 2, 0, &TickClock(tick + 2))
            .expect("step");
        let r: NodeStep = t.receive(records).expect("rx").expect("a record");
        assert_eq!((r.runs, r.runs_lost, r.offered[0]), (1, 0, 2));
    }
}
