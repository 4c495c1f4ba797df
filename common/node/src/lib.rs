//! capstep's node model. Every service's logic is a value that implements [`Node`]: it declares
//! its input and output ports as topics of the one topic table ([`ports!`]), each input with its
//! freshness limit and whether its arrival triggers the step; it is configured by its
//! constructor from validated parameters, activated at its first tick, stepped once per period
//! with the samples its inputs received, and deactivated when its driver stops. A step has no
//! clock, no I/O and no globals of its own: time comes from the [`Context`], samples from the
//! driver.
//!
//! Drivers, written once for any node:
//! - [`lockstep::Lockstep`] (this crate): any set of nodes in one process, tick after tick, on
//!   in-process queues;
//! - the process driver (`capstep_bus::run_node`): one node in its own process on iceoryx2.
//!
//! Both deliver every sample through the same [`gate::Gate`] (non-finite and range checks,
//! freshness, sequence accounting) and stamp outputs the same way, so a node behaves alike under
//! both, start-up included.

pub mod gate;
pub mod lockstep;
pub mod port;
pub mod runner;

pub use gate::{Gate, ReceiveStats};
pub use port::{
    EveryTopic, Input, Offered, Output, Port, PortInfo, PortReader, PortVisitor, Ports, Read, Run,
    describe,
};
pub use runner::{Runner, Transport};

/// Length of one bus tick \[ns\]: the 1 kHz time base of every node.
pub const TICK_NS: u64 = 1_000_000;

/// The time of bus tick `tick` \[s\] (ticks of [`TICK_NS`], 1 ms).
pub fn tick_s(tick: u64) -> f64 {
    tick as f64 * 1e-3
}

/// A duration of `seconds` in whole bus ticks, rounded (a period or age limit from the
/// parameters).
pub fn ticks(seconds: f64) -> u64 {
    (seconds * 1e9 / TICK_NS as f64).round() as u64
}

/// A monotonic clock a driver hands its nodes: the system's in a process, simulated time in
/// lockstep (so that lockstep runs are the same bit for bit).
pub trait Clock {
    /// Now \[ns\].
    fn now_ns(&self) -> u64;
}

/// Simulated time: a tick lasts [`TICK_NS`] and no time passes within one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TickClock(pub u64);

impl Clock for TickClock {
    fn now_ns(&self) -> u64 {
        self.0 * TICK_NS
    }
}

/// What a step knows of time.
pub struct Context<'a> {
    /// The bus tick of this step.
    pub tick: u64,
    /// Periods the driver skipped because it was late, so far in this life of the node (0 in
    /// lockstep).
    pub missed_periods: u64,
    /// The driver's clock.
    pub clock: &'a dyn Clock,
}

impl std::fmt::Debug for Context<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Context")
            .field("tick", &self.tick)
            .field("missed_periods", &self.missed_periods)
            .finish_non_exhaustive()
    }
}

/// Why a step produced less than it should have; the driver counts it and reports it (rate
/// limited), and the node runs on.
pub type StepError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Where a node at a device stands in its read phase ([`Node::sense`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sensed {
    /// The period's reading is done (or the node has no device).
    Done,
    /// The device has not answered everything yet: read again when it may have.
    Waiting,
}

/// A node: ports, lifecycle and a pure step.
///
/// A node handed a device at construction (the CAN channels of can-io and of the simulated
/// robot) also has a read phase: [`Node::sense`] runs at the start of each period, before the
/// step, and is repeated while the device may still bring what the period needs.
pub trait Node {
    /// The input ports (a struct declared with [`ports!`], or `()`).
    type Inputs: Ports;
    /// The output ports.
    type Outputs: Ports;

    /// The node's name (its registry entry and its name on the bus).
    fn name(&self) -> &'static str;

    /// Its ports, as the driver should connect them.
    fn ports(&self) -> (Self::Inputs, Self::Outputs);

    /// Its period \[ticks\]; it steps at the ticks that are multiples of it.
    fn period_ticks(&self) -> u64 {
        1
    }

    /// Called once before the first step, at the tick of that step.
    fn activate(&mut self, tick: u64) {
        let _ = tick;
    }

    /// One step: `inputs` holds what arrived since the last one (each input's samples passed its
    /// gate); whatever is pushed to `outputs` is published, stamped with the step's tick.
    ///
    /// # Errors
    /// What kept the step from producing its outputs (the node runs on).
    fn step(
        &mut self,
        ctx: &Context<'_>,
        inputs: &Self::Inputs,
        outputs: &mut Self::Outputs,
    ) -> Result<(), StepError>;

    /// Whether the node has a device read phase ([`Node::sense`]).
    fn senses(&self) -> bool {
        false
    }

    /// How long into its period the read phase may last \[ns\]: the process driver reads until
    /// [`Sensed::Done`] or this long, waiting on the device ([`Node::wait_device`]) between reads.
    fn sense_window_ns(&self) -> u64 {
        0
    }

    /// The read phase of the period at `ctx.tick`: takes what the device brought and publishes
    /// what it makes of it (pushed to `outputs`, published at once). `last` says the window is
    /// over (or, in lockstep, that no other node will bring anything more this tick): the node
    /// then finishes with what it has.
    ///
    /// # Errors
    /// What kept the read from producing its outputs (counted; the node runs on).
    fn sense(
        &mut self,
        ctx: &Context<'_>,
        last: bool,
        outputs: &mut Self::Outputs,
    ) -> Result<Sensed, StepError> {
        let _ = (ctx, last, outputs);
        Ok(Sensed::Done)
    }

    /// Sleeps until the device may have brought something, at most `timeout`.
    ///
    /// # Errors
    /// The device's wait failed.
    fn wait_device(&mut self, timeout: std::time::Duration) -> Result<(), StepError> {
        let _ = timeout;
        Ok(())
    }

    /// Called once when the driver stops, with the samples that arrived since the last step
    /// (through the gates as ever): a node that must lose nothing, such as the recorder, takes
    /// them; the others ignore them.
    fn deactivate(&mut self, last: &Self::Inputs) {
        let _ = last;
    }

    /// In a replay, before the step that published `recorded` in the run: a node whose outputs
    /// depend on more than its inputs (a solve its time budget cut short) takes that decision
    /// from what it published. Nodes that depend on their inputs alone ignore it.
    fn recall(&mut self, recorded: &Self::Outputs) {
        let _ = recorded;
    }
}

/// Step errors of one node: counted, and reported through `tracing` at the 1st, 2nd, 4th, 8th,
/// ... occurrence, so that a node failing every tick does not flood the log.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ErrorCount(pub u64);

impl ErrorCount {
    /// Counts `err` of `node` at `tick` and reports it if its count is a power of two.
    pub fn report(&mut self, node: &str, tick: u64, err: &StepError) {
        self.0 += 1;
        if self.0.is_power_of_two() {
            tracing::warn!(node, tick, errors = self.0, "{err}");
        }
    }
}
