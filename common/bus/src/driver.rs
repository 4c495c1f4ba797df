//! The process driver: one [`Node`] in its own process on the bus. Each period (the node's, on
//! the bus's tick grid) it hands the node every sample that arrived on its inputs, through the
//! ports' gates, steps it and publishes what it pushed, stamped by the bus.

use std::any::Any;
use std::time::Duration;

use capstep_msg::topics::TopicMessage;
use capstep_node::{Clock, Context, ErrorCount, Input, Node, Output, PortVisitor, Ports, TICK_NS};

use crate::{Bus, BusConfig, BusError, Periodic, Publisher, Subscriber, monotonic_ns};

/// The system's monotonic clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
}

/// How the process driver runs a node.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverOptions {
    /// Stop after this many ticks of the bus (None: until asked to stop).
    pub max_ticks: Option<u64>,
    /// Fault injection for tests: sleep this long [ms] before every `stall_every`-th step.
    pub stall_ms: u64,
    /// See `stall_ms` (0: never).
    pub stall_every: u64,
}

struct Connect<'a> {
    bus: &'a Bus,
    subs: Vec<Box<dyn Any>>,
    pubs: Vec<Box<dyn Any>>,
    err: Option<BusError>,
}

impl PortVisitor for Connect<'_> {
    fn input<T: TopicMessage>(&mut self, port: &mut Input<T>) {
        match self.bus.subscriber(port.topic) {
            Ok(s) => self.subs.push(Box::new(s)),
            Err(e) => self.err = self.err.take().or(Some(e)),
        }
    }
    fn output<T: TopicMessage>(&mut self, port: &mut Output<T>) {
        match self.bus.publisher(port.topic) {
            Ok(p) => self.pubs.push(Box::new(p)),
            Err(e) => self.err = self.err.take().or(Some(e)),
        }
    }
}

struct Fill<'a> {
    next: usize,
    subs: &'a mut [Box<dyn Any>],
    tick: u64,
    err: Option<BusError>,
}

impl PortVisitor for Fill<'_> {
    fn input<T: TopicMessage>(&mut self, port: &mut Input<T>) {
        let index = self.next;
        self.next += 1;
        let Some(sub) = self.subs[index].downcast_mut::<Subscriber<T>>() else {
            return;
        };
        loop {
            match sub.receive_unchecked() {
                Ok(Some(m)) => port.offer(m, self.tick),
                Ok(None) => break,
                Err(e) => {
                    self.err = self.err.take().or(Some(e));
                    break;
                }
            }
        }
    }
}

struct Publish<'a> {
    next: usize,
    pubs: &'a mut [Box<dyn Any>],
    tick: u64,
    err: Option<BusError>,
}

impl PortVisitor for Publish<'_> {
    fn output<T: TopicMessage>(&mut self, port: &mut Output<T>) {
        let index = self.next;
        self.next += 1;
        let Some(p) = self.pubs[index].downcast_mut::<Publisher<T>>() else {
            return;
        };
        for (tick, m) in port.drain(self.tick) {
            if let Err(e) = p.publish(tick, m) {
                self.err = self.err.take().or(Some(e));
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

/// Runs `node` on `bus` until the process is asked to stop (or for `options.max_ticks`): each of
/// its periods on the bus's tick grid, the samples that arrived go through its input ports'
/// gates, it steps, and its outputs are published with the step's tick.
///
/// # Errors
/// [`BusError`]: a port could not be created, or a transfer failed.
pub fn run_node<N: Node>(
    bus: &Bus,
    config: &BusConfig,
    node: &mut N,
    options: DriverOptions,
) -> Result<(), BusError> {
    let (mut inputs, mut outputs) = node.ports();
    let mut c = Connect {
        bus,
        subs: Vec::new(),
        pubs: Vec::new(),
        err: None,
    };
    inputs.visit(&mut c);
    outputs.visit(&mut c);
    if let Some(e) = c.err {
        return Err(e);
    }
    let (mut subs, mut pubs) = (c.subs, c.pubs);
    crate::realtime_setup_from_env();
    crate::signal_ready();
    let period = node.period_ticks().max(1);
    let mut lp = Periodic::aligned(config.epoch_ns(), Duration::from_nanos(TICK_NS * period));
    let start = config.tick_now();
    let mut errors = ErrorCount::default();
    let mut active = false;
    let _span = tracing::info_span!("node", name = node.name()).entered();
    while bus.wait(Duration::ZERO) {
        let k = lp.wait();
        let tick = k * period;
        if options
            .max_ticks
            .is_some_and(|m| tick.saturating_sub(start) >= m)
        {
            break;
        }
        let mut fill = Fill {
            next: 0,
            subs: &mut subs,
            tick,
            err: None,
        };
        inputs.visit(&mut fill);
        if let Some(e) = fill.err {
            return Err(e);
        }
        if !active {
            node.activate(tick);
            active = true;
        }
        if options.stall_ms > 0 && options.stall_every > 0 && k.is_multiple_of(options.stall_every)
        {
            std::thread::sleep(Duration::from_millis(options.stall_ms));
        }
        let ctx = Context {
            tick,
            missed_periods: lp.missed(),
            clock: &MonotonicClock,
        };
        if let Err(e) = node.step(&ctx, &inputs, &mut outputs) {
            errors.report(node.name(), tick, &e);
        }
        let mut publish = Publish {
            next: 0,
            pubs: &mut pubs,
            tick,
            err: None,
        };
        outputs.visit(&mut publish);
        if let Some(e) = publish.err {
            return Err(e);
        }
        inputs.visit(&mut Clear);
    }
    if active {
        node.deactivate();
    }
    Ok(())
}
