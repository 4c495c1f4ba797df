//! The process driver: one [`Node`] in its own process on the bus. Each period (the node's, on
//! the bus's tick grid) its [`Runner`] hands it every sample that arrived on its inputs, through
//! the ports' gates, steps it and publishes what it pushed, stamped by the bus: the same runner
//! as the lockstep driver's, on the iceoryx2 transport ([`BusTransport`]).

use std::any::Any;
use std::time::Duration;

use capstep_msg::topics::{self, Topic, TopicMessage};
use capstep_node::{Clock, Node, Runner, TICK_NS, Transport};
use iceoryx2::prelude::*;

use crate::{
    Bus, BusConfig, BusError, Periodic, Publisher, Subscriber, TERMINATION_REQUESTED,
    TopicListener, monotonic_ns,
};

/// The system's monotonic clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
}

/// How long into its tick a node with trigger inputs waits for one of them before it steps
/// without \[ns\]: most of the tick (the chain's stages share two cores with the simulator's
/// physics), leaving the rest for the step, so that a late input never delays it past the tick.
pub const TRIGGER_WAIT_NS: u64 = TICK_NS * 17 / 20;

/// Environment variable choosing how nodes with trigger inputs wake: `trigger` (the default: on
/// their inputs, within the tick) or `deadline` (every node at its period's deadline, taking
/// what arrived; each hop of the chain then costs a tick), for comparisons.
pub const ENV_WAKE: &str = "CAPSTEP_WAKE";

/// Whether nodes wake on their trigger inputs ([`ENV_WAKE`]).
///
/// # Errors
/// The variable is set to something else than `trigger` or `deadline`.
pub fn wake_on_triggers_from_env() -> Result<bool, BusError> {
    match std::env::var(ENV_WAKE).as_deref() {
        Err(_) | Ok("trigger") => Ok(true),
        Ok("deadline") => Ok(false),
        Ok(other) => Err(BusError::Config(format!(
            "{ENV_WAKE}={other}: expected trigger or deadline"
        ))),
    }
}

/// How the process driver runs a node.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverOptions {
    /// Stop after this many ticks of the bus (None: until asked to stop).
    pub max_ticks: Option<u64>,
    /// Fault injection for tests: sleep this long \[ms\] before every `stall_every`-th step.
    pub stall_ms: u64,
    /// See `stall_ms` (0: never).
    pub stall_every: u64,
}

/// The iceoryx2 bus as a node's transport: a subscriber or publisher per port.
pub struct BusTransport<'a> {
    bus: &'a Bus,
    subs: Vec<(&'static str, Box<dyn Any>)>,
    pubs: Vec<(&'static str, Box<dyn Any>)>,
}

impl std::fmt::Debug for BusTransport<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BusTransport")
            .field("bus", &self.bus.name())
            .field("subscribers", &self.subs.len())
            .field("publishers", &self.pubs.len())
            .finish()
    }
}

impl<'a> BusTransport<'a> {
    /// No ports yet.
    pub fn new(bus: &'a Bus) -> Self {
        Self {
            bus,
            subs: Vec::new(),
            pubs: Vec::new(),
        }
    }
}

fn wrong_port(topic: &'static str) -> BusError {
    BusError::Transfer {
        topic,
        message: "port used with another payload type".into(),
    }
}

impl Transport for BusTransport<'_> {
    type Error = BusError;

    fn subscribe<T: TopicMessage>(
        &mut self,
        topic: &'static Topic<T>,
        buffer: usize,
    ) -> Result<usize, BusError> {
        let sub = self.bus.subscriber_with_buffer(topic, buffer)?;
        self.subs.push((topic.spec.name, Box::new(sub)));
        Ok(self.subs.len() - 1)
    }

    fn advertise<T: TopicMessage>(&mut self, topic: &'static Topic<T>) -> Result<usize, BusError> {
        let publisher = self.bus.publisher(topic)?;
        self.pubs.push((topic.spec.name, Box::new(publisher)));
        Ok(self.pubs.len() - 1)
    }

    fn receive<T: TopicMessage>(&mut self, sub: usize) -> Result<Option<T>, BusError> {
        let Some((name, s)) = self.subs.get_mut(sub) else {
            return Err(wrong_port("(no such subscriber)"));
        };
        match s.downcast_mut::<Subscriber<T>>() {
            Some(s) => s.receive_unchecked(),
            None => Err(wrong_port(name)),
        }
    }

    fn publish<T: TopicMessage>(&mut self, port: usize, tick: u64, msg: T) -> Result<(), BusError> {
        let Some((name, p)) = self.pubs.get_mut(port) else {
            return Err(wrong_port("(no such publisher)"));
        };
        match p.downcast_mut::<Publisher<T>>() {
            Some(p) => p.publish(tick, msg).map(|_| ()),
            None => Err(wrong_port(name)),
        }
    }
}

/// Runs `node` on `bus` until the process is asked to stop (or for `options.max_ticks`): each of
/// its periods on the bus's tick grid, its device's read phase if it has one
/// ([`Runner::sense_until`], up to [`Node::sense_window_ns`] into the period), then one
/// [`Runner::step`] on the [`BusTransport`] with the system's clock. A node with trigger inputs steps as soon as one of them brings a sample after
/// the period's deadline (an iceoryx2 wait set over the topics' events), at the latest
/// [`TRIGGER_WAIT_NS`] after it: the 1 kHz chain runs within the tick it starts in, and a late
/// input never holds a node up past its tick.
///
/// # Errors
/// [`BusError`]: a port could not be created, or a transfer failed.
pub fn run_node<N: Node>(
    bus: &Bus,
    config: &BusConfig,
    node: N,
    options: DriverOptions,
) -> Result<N, BusError> {
    let mut transport = BusTransport::new(bus);
    let mut log = bus.publisher(&topics::LOG)?;
    let mut runner = Runner::new(node, &mut transport)?;
    let triggers = wake_on_triggers_from_env()?;
    let listeners = runner
        .inputs()
        .iter()
        .filter(|p| p.trigger && triggers)
        .filter_map(|p| topics::ALL.iter().find(|t| t.name == p.topic))
        .map(|spec| bus.listener(spec))
        .collect::<Result<Vec<TopicListener>, _>>()?;
    let waitset_err = |e: &dyn std::fmt::Debug| BusError::Node {
        name: bus.name().to_string(),
        message: format!("wait set: {e:?}"),
    };
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| waitset_err(&e))?;
    let _guards = listeners
        .iter()
        .map(|l| waitset.attach_notification(&l.inner))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| waitset_err(&e))?;
    crate::realtime_setup_from_env();
    crate::signal_ready();
    let period = runner.node().period_ticks().max(1);
    let mut lp = Periodic::aligned(config.epoch_ns(), Duration::from_nanos(TICK_NS * period));
    let start = config.tick_now();
    let _span = tracing::info_span!("node", name = runner.node().name()).entered();
    while bus.wait(Duration::ZERO) {
        let k = lp.wait();
        let tick = k * period;
        if options
            .max_ticks
            .is_some_and(|m| tick.saturating_sub(start) >= m)
        {
            break;
        }
        if runner.node().senses() {
            let window_end = lp.deadline_ns(k) + runner.node().sense_window_ns();
            runner.sense_until(&mut transport, tick, window_end, &MonotonicClock)?;
        }
        if !listeners.is_empty() {
            // The announcements only wake the loop; what it waits for is a trigger sample
            // published since the deadline (one published late in the previous tick was
            // announced then, and must not start this tick's step early).
            let deadline = lp.deadline_ns(k);
            let latest = deadline + TRIGGER_WAIT_NS;
            loop {
                for l in &listeners {
                    l.drain()?;
                }
                runner.pull(&mut transport, tick)?;
                let now = monotonic_ns();
                if runner.triggered_since(deadline) || now >= latest {
                    break;
                }
                let r = waitset
                    .wait_and_process_once_with_timeout(
                        |_| CallbackProgression::Stop,
                        Duration::from_nanos(latest - now),
                    )
                    .map_err(|e| waitset_err(&e))?;
                if r == iceoryx2::waitset::WaitSetRunResult::TerminationRequest {
                    TERMINATION_REQUESTED.store(true, std::sync::atomic::Ordering::Relaxed);
                    break;
                }
            }
        }
        if options.stall_ms > 0 && options.stall_every > 0 && k.is_multiple_of(options.stall_every)
        {
            std::thread::sleep(Duration::from_millis(options.stall_ms));
        }
        runner.step(&mut transport, tick, lp.missed(), &MonotonicClock)?;
        crate::diagnostics::publish_pending(&mut log, tick)?;
    }
    runner.deactivate(&mut transport)?;
    Ok(runner.into_node())
}
